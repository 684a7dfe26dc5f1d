"""Ground-truth contact formations from the cube's geometry (pure numpy, no PyBullet, no rclpy).

For each plane of the corner, count the cube vertices whose signed distance to the plane is
below ``tol_m`` — only while that plane really is in contact (a contact point with a positive
normal force), so a cube hovering 0.5 mm above the floor is still in free space. 1 vertex = a
vertex, 2 = an edge, 4 = a face. Raw PyBullet contact-point counts are not used: a face loses
points as the cube tilts by half a degree (docs/architecture.md, "Simulator facts").

=========  =====================================================
``fs``     no plane in contact
``v-f``    one plane, a vertex
``e-f``    one plane, an edge
``f-f``    one plane, a face
``ef-2f``  two planes, an edge on one and a face on the other
``2f-2f``  two planes, a face on each
``3f-3f``  three planes, a face on each
``other``  anything else: transitions (a vertex or edge on two planes, two edges, ...)
=========  =====================================================
"""
from __future__ import annotations

import numpy as np

from cf_recognition.names import OTHER

#: the simulator's vocabulary, in task order of appearance (not a constant of the recognizer)
CONTACT_FORMATIONS = ('fs', 'v-f', 'e-f', 'f-f', 'ef-2f', '2f-2f', '3f-3f')

#: default distance below which a vertex counts as touching a plane (m)
VERTEX_TOLERANCE_M = 1.0e-3

_FEATURE = {1: 'v', 2: 'e', 4: 'f'}

# vertex signs of a unit cube, shape (8, 3)
_VERTEX_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                         dtype=float)


def cube_vertices(center_m, rotation, side_m: float) -> np.ndarray:
    """World positions (8, 3) of a cube's vertices from its centre (3,) and rotation (3, 3)."""
    return np.asarray(center_m, dtype=float) + (0.5 * side_m * _VERTEX_SIGNS) @ np.asarray(
        rotation, dtype=float).T


def vertex_counts(vertices, plane_points, plane_normals, in_contact,
                  tol_m: float = VERTEX_TOLERANCE_M) -> np.ndarray:
    """Touching-vertex count per plane, shape (n_planes,); 0 for a plane not in contact.

    vertices (8, 3); plane_points (n_planes, 3) any point of each plane; plane_normals
    (n_planes, 3) unit normals pointing into free space; in_contact (n_planes,) bool.
    """
    v = np.asarray(vertices, dtype=float)
    pts = np.asarray(plane_points, dtype=float)
    nrm = np.asarray(plane_normals, dtype=float)
    distance = np.einsum('vpk,pk->vp', v[:, None, :] - pts[None, :, :], nrm)  # (8, n_planes)
    counts = (distance < tol_m).sum(axis=0)
    return np.where(np.asarray(in_contact, dtype=bool), counts, 0)


def cube_vertex_counts(center_m, rotation, side_m: float, plane_points, plane_normals,
                       in_contact, tol_m: float = VERTEX_TOLERANCE_M) -> list[int]:
    """``vertex_counts`` of a cube (centre (3,), rotation (3, 3), side) without making its
    vertices: per plane in contact, a vertex s (signs (3,)) is at signed distance
    n . (c - p) + (side / 2) s . (R^T n), eight sums of one offset and three terms; planes
    not in contact cost nothing. Plain floats, for the per-sample path."""
    counts = [0] * len(in_contact)
    h = 0.5 * side_m
    cx, cy, cz = (float(v) for v in center_m)
    r = np.asarray(rotation, dtype=float).tolist()
    for k, touching in enumerate(in_contact):
        if not touching:
            continue
        nx, ny, nz = (float(v) for v in plane_normals[k])
        px, py, pz = (float(v) for v in plane_points[k])
        d0 = nx * (cx - px) + ny * (cy - py) + nz * (cz - pz)
        # (R^T n)_j = sum_i R_ij n_i, times half the side
        a0 = h * (r[0][0] * nx + r[1][0] * ny + r[2][0] * nz)
        a1 = h * (r[0][1] * nx + r[1][1] * ny + r[2][1] * nz)
        a2 = h * (r[0][2] * nx + r[1][2] * ny + r[2][2] * nz)
        n = 0
        for s0 in (-a0, a0):
            for s1 in (-a1, a1):
                base = d0 + s0 + s1
                n += (base - a2 < tol_m) + (base + a2 < tol_m)
        counts[k] = n
    return counts


def label_from_counts(counts) -> str:
    """The CF named by per-plane touching-vertex counts (any order of planes)."""
    touching = sorted(int(n) for n in counts if n > 0)
    if not touching:
        return 'fs'
    if any(n not in _FEATURE for n in touching):
        return OTHER                     # 3 vertices: a face half-lifted; >4: impossible
    features = [_FEATURE[n] for n in touching]
    if len(features) == 1:
        return f'{features[0]}-f'
    if len(features) == 2:
        if features == ['e', 'f']:
            return 'ef-2f'
        if features == ['f', 'f']:
            return '2f-2f'
        return OTHER
    if len(features) == 3 and features == ['f', 'f', 'f']:
        return '3f-3f'
    return OTHER


def label_contact_formation(vertices, plane_points, plane_normals, in_contact,
                            tol_m: float = VERTEX_TOLERANCE_M) -> str:
    """The CF of a cube with vertices (8, 3) against planes (see ``vertex_counts``)."""
    return label_from_counts(vertex_counts(vertices, plane_points, plane_normals, in_contact,
                                           tol_m))

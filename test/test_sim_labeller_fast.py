"""The labeller's per-sample form (``cube_vertex_counts``, no vertices made) counts as
``vertex_counts`` does on the cube's vertices, on random poses near a moved, turned corner."""
from __future__ import annotations

import numpy as np

from cf_sim_bridge.labeller import (
    VERTEX_TOLERANCE_M,
    cube_vertex_counts,
    cube_vertices,
    vertex_counts,
)
from cf_sim_bridge.scene import PLANE_NORMALS, yaw_matrix
from cf_sim_bridge.tasks import tilt_matrix

SIDE_M = 0.07


def test_counts_without_vertices_equal_the_counts_of_the_vertices():
    rng = np.random.default_rng(4)
    corner = np.array([0.76, 0.44, 0.01])
    normals = PLANE_NORMALS @ yaw_matrix(5.0).T
    points = np.tile(corner, (3, 1))
    seen = set()
    for _ in range(3000):
        rot = tilt_matrix(rng.uniform(-25.0, 25.0, 3))
        # the centre within a few mm of touching each plane, so that counts 0..4 all occur
        extent = 0.5 * SIDE_M * np.abs(normals @ rot).sum(axis=1)
        gaps = rng.uniform(-0.002, 0.004, 3)
        centre = corner + normals.T @ (extent + gaps)
        in_contact = (rng.random(3) < 0.7).tolist()
        expected = vertex_counts(cube_vertices(centre, rot, SIDE_M), points, normals,
                                 in_contact, VERTEX_TOLERANCE_M)
        got = cube_vertex_counts(centre, rot, SIDE_M, points.tolist(), normals.tolist(),
                                 in_contact, VERTEX_TOLERANCE_M)
        assert got == expected.tolist()
        seen.update(got)
    assert {0, 1, 2, 4} <= seen

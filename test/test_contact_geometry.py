"""Contact-geometry features (core.contact_geometry): the object's vertices against the stand's
planes and the contact force along their normals, from the measured pose and the stated
geometry; a geometry the poses cannot fit is a clear error."""
from __future__ import annotations

import math

import numpy as np
import pytest

from cf_recognition.core.contact_geometry import (
    DEFAULT_CAP_M,
    ContactGeometryFeatures,
    GeometryError,
    ObjectGeometry,
)
from cf_recognition.core.fixture import yaw_quaternion

SIDE = 0.07
CORNER = np.array([0.75, 0.45, 0.0])
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def quat_x(deg: float) -> np.ndarray:
    h = math.radians(deg) / 2
    return np.array([math.sin(h), 0.0, 0.0, math.cos(h)])


def quat_multiply(a, b) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def features(position, quaternion, wrench=(0, 0, 0, 0, 0, 0), fixture=(CORNER, IDENTITY),
             geometry=None):
    """(3 planes, 4): per plane nearest, second, fourth vertex distance, normal force."""
    f = ContactGeometryFeatures(geometry or ObjectGeometry.cube(SIDE))
    x = f.transform(np.atleast_2d(wrench), np.atleast_2d(position),
                    np.atleast_2d(quaternion), *fixture)[0]
    return np.column_stack([x[3:].reshape(3, 3), x[:3]])


def test_face_edge_and_vertex_on_the_floor_and_far_planes():
    half = SIDE / 2
    far = CORNER + np.array([-0.05 - half, -0.05 - half, 0.0])
    face = features(far + [0, 0, half], IDENTITY, wrench=(0, 0, 12, 0, 0, 0))
    assert np.allclose(face[0], [0, 0, 0, 12], atol=1e-9)          # floor: a face, 12 N
    assert np.allclose(face[1:, :3], DEFAULT_CAP_M) and np.allclose(face[1:, 3], 0)  # far
    # tilted 16 deg about x: an edge on the floor (its lowest two vertices level)
    rise = half * (math.cos(math.radians(16)) + math.sin(math.radians(16)))
    edge = features(far + [0, 0, rise], quat_x(16))
    assert np.allclose(edge[0, :3], [0, 0, DEFAULT_CAP_M], atol=1e-9)
    # lifted 0.4 mm: the same edge at 0.4 mm, the rest far
    lifted = features(far + [0, 0, rise + 0.0004], quat_x(16))
    assert np.allclose(lifted[0, :3], [0.0004, 0.0004, DEFAULT_CAP_M], atol=1e-9)


def test_the_force_is_taken_along_each_planes_normal_in_the_stands_frame():
    # tool turned 90 deg about x: its y axis points up; a force along tool y presses the floor
    q = quat_x(90)
    out = features(CORNER + [-0.1, -0.1, 0.1], q, wrench=(0, 5, 0, 0, 0, 0))
    assert np.allclose(out[:, 3], [5, 0, 0], atol=1e-9)
    # a force into wall_x's free side (world -x) reads positive on wall_x
    out = features(CORNER + [-0.1, -0.1, 0.1], IDENTITY, wrench=(-3, 0, 0, 0, 0, 0))
    assert np.allclose(out[:, 3], [0, 3, 0], atol=1e-9)


def test_a_moved_and_turned_stand_gives_the_same_features():
    half = SIDE / 2
    pose = CORNER + [-0.03 - half, -0.04 - half, half + 0.0005]
    wrench = (1.0, -2.0, 12.0, 0.1, 0.0, 0.0)
    here = features(pose, quat_x(5), wrench)
    yaw, offset = 20.0, np.array([0.1, -0.05, 0.02])
    qf = np.array(yaw_quaternion(yaw))
    c = math.cos(math.radians(yaw))
    s = math.sin(math.radians(yaw))
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    corner2 = CORNER + offset
    pose2 = corner2 + rz @ (pose - CORNER)
    there = features(pose2, quat_multiply(qf, quat_x(5)), wrench, fixture=(corner2, qf))
    assert np.allclose(here, there, atol=1e-9)


def test_a_geometry_the_poses_cannot_fit_is_a_clear_error():
    half = SIDE / 2
    poses = np.array([CORNER + [-0.1, -0.1, half - 0.0002]])       # a face on the floor
    f = ContactGeometryFeatures(ObjectGeometry.cube(SIDE))
    f.check_fits(poses, IDENTITY[None, :], CORNER, IDENTITY)
    big = ContactGeometryFeatures(ObjectGeometry.cube(0.09))
    with pytest.raises(GeometryError, match=r'puts a vertex 10\.2 mm inside plane floor'):
        big.check_fits(poses, IDENTITY[None, :], CORNER, IDENTITY)
    small = ContactGeometryFeatures(ObjectGeometry.cube(0.05))
    with pytest.raises(GeometryError, match='no vertex ever comes within 4 mm of a plane'):
        small.check_fits(poses, IDENTITY[None, :], CORNER, IDENTITY)


@pytest.mark.parametrize('kwargs', [
    {'sides_m': (0.07, 0.0, 0.07)}, {'sides_m': (0.07, 0.07)},
    {'tool_to_object_quaternion_xyzw': (0, 0, 0, 2)},
    {'tool_to_object_position_m': (0, float('nan'), 0)}])
def test_an_invalid_object_geometry_is_refused(kwargs):
    with pytest.raises(GeometryError):
        ObjectGeometry(**kwargs)


def test_the_configuration_round_trips_through_a_dict():
    f = ContactGeometryFeatures(ObjectGeometry((0.06, 0.07, 0.08), (0.0, 0.0, 0.01)), cap_m=0.003)
    assert ContactGeometryFeatures.from_dict(f.to_dict()) == f
    with pytest.raises(GeometryError):
        ContactGeometryFeatures.from_dict({'planes': []})


def test_the_per_sample_path_gives_the_vectorised_features():
    from cf_recognition.core.contact_geometry import ContactGeometryExtractor
    from cf_recognition.core.fixture import FixturePose
    rng = np.random.default_rng(3)
    n = 50
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    p = CORNER + rng.uniform(-0.08, 0.0, (n, 3)) + [0, 0, 0.08]
    w = rng.normal(0, 5, (n, 6))
    fixture = FixturePose.from_offset_yaw(tuple(CORNER), (0.01, -0.02, 0.0), 12.0)
    ex = ContactGeometryExtractor(ContactGeometryFeatures(cap_m=0.05), fixture)
    batch = ex.transform(w, p, q)
    one = np.array([ex.transform_one(w[i], p[i], q[i]) for i in range(n)])
    assert np.allclose(batch, one, atol=1e-12)
    assert np.abs(batch[:, 3:]).max() <= 0.05 + 1e-12


def test_force_copies_scale_only_the_forces_of_contact_cfs():
    from cf_recognition.core.contact_geometry import force_copies
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(5, 10, 40), rng.normal(0, 1e-4, 40)])
    labels = np.array(['fs'] * 10 + ['v-f'] * 30)
    groups = np.zeros(40, dtype=int)
    Xc, lc, gc = force_copies(X, labels, groups, [0], 'fs', 1.0, (0.5, 1.5), 0.1, 3)
    again = force_copies(X, labels, groups, [0], 'fs', 1.0, (0.5, 1.5), 0.1, 3)
    assert np.array_equal(Xc, again[0])
    assert (lc == 'fs').sum() == 10 and (lc == 'v-f').sum() == 30 + 30 + 3
    new = Xc[40:]
    assert np.isin(new[:, 1], X[10:, 1]).all()                     # distances kept
    assert new[:, 0].max() <= 1.5 * X[10:, 0].max() and new[:, 0].min() >= 0.0
    assert np.array_equal(gc, np.zeros(len(lc), dtype=int))


def test_with_resolution_jitters_the_distances_only():
    from cf_recognition.core.contact_geometry import with_resolution
    X = np.ones((1000, 3))
    out = with_resolution(X, [1, 2], 5e-5, 0)
    assert np.array_equal(out[:, 0], X[:, 0]) and np.array_equal(X, np.ones((1000, 3)))
    assert np.allclose(out[:, 1:].std(axis=0), 5e-5, rtol=0.1)


def test_next_program_csr_re_classifies_with_scaled_forces():
    from cf_recognition.core.contact_geometry import next_program_csr

    class ByForce:
        """fs below 3 N, else v-f."""
        labels_ = ('fs', 'v-f')
        free_space_label_ = 'fs'

        def log_likelihoods(self, X):
            contact = X[:, 0] > 3.0
            return np.column_stack([np.where(contact, -1.0, 0.0), np.where(contact, 0.0, -1.0)])

    X = np.array([[0.0], [0.2], [10.0], [10.0]])
    labels = np.array(['fs', 'fs', 'v-f', 'v-f'])
    groups = np.zeros(4, dtype=int)
    assert next_program_csr(ByForce(), X, labels, groups, [0], (0.7, 1.3), 0.0) == 1.0
    # forces scaled down to a fifth: the contact reads as free space
    assert next_program_csr(ByForce(), X, labels, groups, [0], (0.2, 0.2), 0.0) == 0.5

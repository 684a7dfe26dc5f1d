"""Wrench and pose arrays -> the 12 features of the paper (no ROS messages here).

Features per sample, in this order (``FEATURE_NAMES``): force (N) and torque (N m) of the
wrench, position (m) and orientation (deg) of the tool pose. The orientation feature is the
rotation vector of ``R_ref^T R`` in degrees, where ``R_ref`` is a reference orientation (by
default the identity; :meth:`FeatureExtractor.fitted` takes the mean orientation of the
training data). Unlike Euler angles it is continuous wherever the tool stays within 180 deg
of the reference, e.g. through roll = +-180 deg of a tool pointing down, and a quaternion q
and -q give the same features.

The pose is taken in one of two frames (``pose_frame``): ``base``, the robot's base frame as
the FRI reports it (the paper's features), or ``fixture``, relative to the stand's pose
(:mod:`cf_recognition.core.fixture`), so that a model survives moving the stand. A
fixture-relative extractor needs the fixture pose: per call (``transform(..., fixture=)``) or
bound once for the per-sample path (:meth:`FeatureExtractor.bound`).
"""
from __future__ import annotations

import math

import numpy as np

from cf_recognition.core.fixture import FixturePose, relative_poses
from cf_recognition.errors import FeatureError

__all__ = ['FEATURE_BLOCKS', 'FEATURE_NAMES', 'POSE_FRAMES', 'FeatureExtractor',
           'quaternion_rotation_vector_deg', 'valid_sample_mask']

#: the frames the pose features can be taken in (see the module docstring)
POSE_FRAMES = ('base', 'fixture')

FEATURE_NAMES = ('fx_n', 'fy_n', 'fz_n', 'tx_nm', 'ty_nm', 'tz_nm', 'x_m', 'y_m', 'z_m',
                 'rx_deg', 'ry_deg', 'rz_deg')
#: the column indices of each block of FEATURE_NAMES: what the training steps that treat the
#: wrench or the pose on their own (load ramps, run offset, contact poses) and free space (the
#: CF of the weakest mean force) address
FEATURE_BLOCKS: dict[str, tuple[int, ...]] = {
    'force': (0, 1, 2), 'torque': (3, 4, 5), 'position': (6, 7, 8), 'orientation': (9, 10, 11),
    'wrench': tuple(range(6)), 'pose': tuple(range(6, 12))}
_RAD_TO_DEG = 180.0 / math.pi


def _check_shapes(wrench, position, quaternion_xyzw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        w = np.asarray(wrench, dtype=np.float64)
        p = np.asarray(position, dtype=np.float64)
        q = np.asarray(quaternion_xyzw, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise FeatureError(f'wrench/position/quaternion are not numeric arrays: {err}') from err
    for name, a, width in (('wrench', w, 6), ('position', p, 3), ('quaternion_xyzw', q, 4)):
        if a.ndim != 2 or a.shape[1] != width:
            raise FeatureError(f'{name} must have shape (n, {width}), got {a.shape}')
    if not w.shape[0] == p.shape[0] == q.shape[0]:
        raise FeatureError(f'wrench, position and quaternion_xyzw have different numbers of '
                           f'rows ({w.shape[0]}, {p.shape[0]}, {q.shape[0]}): pair them first')
    return w, p, q


def valid_sample_mask(wrench, position, quaternion_xyzw, norm_tol: float = 1e-3) -> np.ndarray:
    """Which samples can become features.

    wrench : (n, 6), position : (n, 3), quaternion_xyzw : (n, 4) -> bool (n,): every value
    finite and | |q| - 1 | <= norm_tol. Raises FeatureError on wrong shapes.
    """
    w, p, q = _check_shapes(wrench, position, quaternion_xyzw)
    finite = np.isfinite(w).all(axis=1) & np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1)
    with np.errstate(invalid='ignore'):
        norm_ok = np.abs(np.sqrt(np.einsum('ij,ij->i', q, q)) - 1.0) <= norm_tol
    return finite & norm_ok


def quaternion_product(a, b) -> tuple[float, float, float, float]:
    """Hamilton product a * b of two quaternions given as (x, y, z, w) scalars.

    The scalar form for per-sample paths (this extractor, the simulator's controller), where a
    numpy call would cost more than the arithmetic.
    """
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _quat_conj_multiply(ref: np.ndarray, q: np.ndarray) -> np.ndarray:
    """conj(ref) (x) q, Hamilton product of xyzw quaternions; ref (4,), q (n, 4) -> (n, 4)."""
    ax, ay, az, aw = -ref[0], -ref[1], -ref[2], ref[3]
    bx, by, bz, bw = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack((aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz), axis=1)


def quaternion_rotation_vector_deg(quaternion_xyzw: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, deg, angle in [0, 180]) of unit quaternions (n, 4) -> (n, 3).

    q and -q give the same vector.
    """
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    v = q[:, :3]
    w = q[:, 3]
    sign = np.where(w < 0.0, -1.0, 1.0)
    s = np.sqrt(np.einsum('ij,ij->i', v, v))
    aw = np.abs(w)
    with np.errstate(invalid='ignore', divide='ignore'):
        factor = np.where(s > 0.0, 2.0 * np.arctan2(s, aw) / s, 2.0 / aw)
    return v * (sign * factor * _RAD_TO_DEG)[:, None]


def _unit_quaternion(q, what: str) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise FeatureError(f'{what} must be 4 finite numbers (x, y, z, w), got {q!r}')
    norm = float(np.linalg.norm(q))
    if not norm > 1e-9:
        raise FeatureError(f'{what} is the zero quaternion: give a unit quaternion (x, y, z, w)')
    # Leave an already-unit quaternion bit-for-bit as is, so a saved reference reloads exactly.
    return q if abs(norm - 1.0) <= 1e-12 else q / norm


class FeatureExtractor:
    """Wrench + pose -> 12 features, orientation relative to a reference orientation.

    Parameters
    ----------
    reference_quaternion_xyzw : (4,), default identity. Normalised; q and -q alike. For a
        fixture-relative extractor it is an orientation in the fixture frame.
    pose_frame : 'base' (default) or 'fixture' (see the module docstring).
    fixture : FixturePose or None. The fixture the per-sample path (:meth:`transform_one`)
        and calls without ``fixture=`` use; only for pose_frame='fixture'.
    training_fixture : FixturePose or None. The fixture the model was trained on (a record,
        and the starting point of online registration).
    """

    def __init__(self, reference_quaternion_xyzw=(0.0, 0.0, 0.0, 1.0), pose_frame: str = 'base',
                 fixture: FixturePose | None = None,
                 training_fixture: FixturePose | None = None):
        ref = _unit_quaternion(reference_quaternion_xyzw, 'reference_quaternion_xyzw')
        if ref[3] < 0.0:
            ref = -ref
        if pose_frame not in POSE_FRAMES:
            raise FeatureError(f'pose_frame must be one of {POSE_FRAMES}, got {pose_frame!r}')
        if fixture is not None and pose_frame != 'fixture':
            raise FeatureError('a fixture pose is given, but this extractor takes the pose in the '
                               'base frame: it was trained without a fixture')
        self.reference_quaternion_xyzw = ref
        self.pose_frame = pose_frame
        self.fixture = fixture
        self.training_fixture = training_fixture
        r = (float(ref[0]), float(ref[1]), float(ref[2]), float(ref[3]))
        if fixture is not None:
            # conj(q_f (x) ref) (x) q = conj(ref) (x) conj(q_f) (x) q: one product per sample
            r = quaternion_product(fixture.quaternion_xyzw, r)
            self._rows = fixture.rotation.T.tolist()
            self._origin = fixture.position_m
        else:
            self._rows = None
        # conj of the combined reference as plain floats, for transform_one
        self._r = (-r[0], -r[1], -r[2], r[3])

    def __repr__(self) -> str:
        ref = self.reference_quaternion_xyzw.tolist()
        if self.pose_frame == 'base':
            return f'FeatureExtractor(reference_quaternion_xyzw={ref})'
        return (f'FeatureExtractor(reference_quaternion_xyzw={ref}, pose_frame=\'fixture\', '
                f'fixture={self.fixture})')

    def bound(self, fixture: FixturePose | None) -> FeatureExtractor:
        """The same extractor with ``fixture`` as the fixture of its per-sample path."""
        if self.pose_frame != 'fixture':
            if fixture is None:
                return self
            raise FeatureError('a fixture pose is given, but the model takes the pose in the '
                               'base frame (trained without a fixture pose)')
        return FeatureExtractor(self.reference_quaternion_xyzw, 'fixture', fixture,
                                self.training_fixture)

    @property
    def feature_names(self) -> tuple[str, ...]:
        """The 12 feature names, in column order."""
        return FEATURE_NAMES

    @property
    def blocks(self) -> dict[str, tuple[int, ...]]:
        """Block name ('force', 'torque', 'position', 'orientation', 'wrench', 'pose') -> its
        columns in :attr:`feature_names`."""
        return FEATURE_BLOCKS

    @classmethod
    def fitted(cls, quaternions_xyzw, pose_frame: str = 'base', fixture=None
               ) -> FeatureExtractor:
        """An extractor whose reference is the mean orientation of the given quaternions.

        quaternions_xyzw : (n, 4), n >= 1, non-zero and finite (normalised here). The mean is
        the principal eigenvector of sum q q^T (Markley et al. 2007), so q and -q count alike.
        With pose_frame='fixture' the quaternions are first taken into the fixture frame:
        ``fixture`` is a FixturePose or per-sample (positions (n, 3), quaternions (n, 4)); a
        single FixturePose is recorded as the training fixture.
        """
        q = np.asarray(quaternions_xyzw, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] == 0:
            raise FeatureError(f'quaternions must have shape (n>=1, 4), got {q.shape}')
        norms = np.linalg.norm(q, axis=1)
        if not np.all(np.isfinite(q)) or not np.all(norms > 1e-9):
            raise FeatureError('quaternions hold NaN/inf or zero rows: drop them with '
                               'valid_sample_mask before fitting the reference orientation')
        q = q / norms[:, None]
        training = fixture if isinstance(fixture, FixturePose) else None
        if pose_frame == 'fixture':
            q = _fixture_relative(np.zeros((q.shape[0], 3)), q, fixture)[1]
        _, vecs = np.linalg.eigh(q.T @ q)
        return cls(vecs[:, -1], pose_frame, training_fixture=training)

    def transform(self, wrench, position, quaternion_xyzw, fixture=None) -> np.ndarray:
        """Features of n samples.

        wrench : (n, 6) fx fy fz (N) tx ty tz (N m), position : (n, 3) (m),
        quaternion_xyzw : (n, 4) -> (n, 12) in FEATURE_NAMES order. Raises FeatureError on
        wrong shapes or invalid rows (NaN/inf, quaternion norm off 1 by more than 1e-3);
        drop those first with :func:`valid_sample_mask`. ``fixture`` (pose_frame='fixture'
        only; default: the bound one): a FixturePose, or per-sample (positions (n, 3),
        quaternions (n, 4)) when the stand moved during the recording.
        """
        w, p, q = _check_shapes(wrench, position, quaternion_xyzw)
        valid = valid_sample_mask(w, p, q)
        if not valid.all():
            bad = np.flatnonzero(~valid)
            raise FeatureError(
                f'{bad.size} of {valid.size} samples are invalid (NaN/inf or a quaternion that '
                f'is not unit length; first at row {int(bad[0])}): drop them with '
                'valid_sample_mask first')
        q = q / np.sqrt(np.einsum('ij,ij->i', q, q))[:, None]
        if self.pose_frame == 'fixture':
            p, q = _fixture_relative(p, q, self.fixture if fixture is None else fixture)
        elif fixture is not None:
            raise FeatureError('a fixture pose is given, but the model takes the pose in the '
                               'base frame (trained without a fixture pose)')
        out = np.empty((w.shape[0], 12))
        out[:, :6] = w
        out[:, 6:9] = p
        out[:, 9:] = quaternion_rotation_vector_deg(
            _quat_conj_multiply(self.reference_quaternion_xyzw, q))
        return out

    def transform_one(self, wrench6, position3, quaternion_xyzw4) -> np.ndarray:
        """Features of one sample (fast path for a node): (6,), (3,), (4,) -> (12,).

        Checks only that the quaternion is not zero (FeatureError); NaN propagates, so check
        the result (or the input) for finiteness. A fixture-relative extractor must be bound
        to a fixture (:meth:`bound`).
        """
        if self.pose_frame == 'fixture' and self._rows is None:
            raise FeatureError('fixture-relative model without a fixture pose: bind one first')
        bx, by, bz, bw = (float(v) for v in quaternion_xyzw4)
        norm = math.sqrt(bx * bx + by * by + bz * bz + bw * bw)
        if not norm > 1e-9:
            raise FeatureError('zero quaternion: the pose carries no orientation')
        x, y, z, w = quaternion_product(self._r, (bx, by, bz, bw))
        if w < 0.0:
            x, y, z, w = -x, -y, -z, -w
        s = math.sqrt(x * x + y * y + z * z)
        # norm cancels in atan2(s, w); the vector part is divided by it through s
        factor = (2.0 * math.atan2(s, w) / s if s > 0.0 else 2.0 / w) * _RAD_TO_DEG
        out = np.empty(12)
        out[:6] = wrench6
        rows = self._rows
        if rows is None:
            out[6:9] = position3
        else:
            cx, cy, cz = self._origin
            dx = float(position3[0]) - cx
            dy = float(position3[1]) - cy
            dz = float(position3[2]) - cz
            r0, r1, r2 = rows
            out[6] = r0[0] * dx + r0[1] * dy + r0[2] * dz
            out[7] = r1[0] * dx + r1[1] * dy + r1[2] * dz
            out[8] = r2[0] * dx + r2[1] * dy + r2[2] * dz
        out[9] = x * factor
        out[10] = y * factor
        out[11] = z * factor
        return out

    def to_dict(self) -> dict:
        """JSON-ready description: reference quaternion, feature names, pose frame and (if
        known) the training fixture."""
        out = {'reference_quaternion_xyzw': [float(v) for v in self.reference_quaternion_xyzw],
               'feature_names': list(FEATURE_NAMES), 'pose_frame': self.pose_frame}
        if self.training_fixture is not None:
            out['training_fixture_pose'] = self.training_fixture.values
        return out

    @classmethod
    def from_dict(cls, data: dict) -> FeatureExtractor:
        """Inverse of :meth:`to_dict`; raises FeatureError on a missing key or other features."""
        try:
            ref = data['reference_quaternion_xyzw']
        except (KeyError, TypeError) as err:
            raise FeatureError('feature extractor description lacks '
                               "'reference_quaternion_xyzw'") from err
        names = tuple(data.get('feature_names', FEATURE_NAMES))
        if names != FEATURE_NAMES:
            raise FeatureError(f'feature names {names} differ from this extractor\'s '
                               f'{FEATURE_NAMES}: retrain with this version')
        frame = data.get('pose_frame', 'base')
        training = data.get('training_fixture_pose')
        if training is not None:
            training = FixturePose.from_values(training, 'training_fixture_pose')
        return cls(ref, frame, training_fixture=training)


def _fixture_relative(position: np.ndarray, quaternion: np.ndarray, fixture
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Poses (n, 3)/(n, 4) in the fixture frame of a FixturePose or of per-sample arrays."""
    if fixture is None:
        raise FeatureError("fixture-relative model without a fixture pose: give one (the bag's "
                           "sim/fixture_pose, --fixture-pose, or the node's fixture_pose)")
    if isinstance(fixture, FixturePose):
        return fixture.relative(position, quaternion)
    fp, fq = (np.asarray(a, dtype=np.float64) for a in fixture)
    if fp.shape != position.shape or fq.shape != quaternion.shape:
        raise FeatureError(f'per-sample fixture poses have shapes {fp.shape}, {fq.shape}; '
                           f'expected {position.shape}, {quaternion.shape}')
    return relative_poses(position, quaternion, fp, fq)

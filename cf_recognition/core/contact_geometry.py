"""Features that the contact formation fixes and the program does not: the object against the
stand's planes, from the measured pose, the wrench and the object's stated geometry.

A CF is defined by which features of the object touch which plane (the simulator's labeller
counts the vertices within a tolerance of each plane in contact; docs/architecture.md,
"Contact geometry"). A program decides where along each contact's manifold it holds the
object: the tilt, the place on the plane, the force. The paper's features (wrench and tool
pose) see the program; these see the contact:

* per plane k of the stand (its normal n_k and a point c_k in the stand's frame), the signed
  distances of the object's vertices, sorted: d_1 <= d_2 <= ... The features are d_1 (the
  nearest vertex), d_2 (near too when an edge or a face touches) and d_4 (near too when a
  face touches), each clipped to [-cap, cap]: within ``cap_m`` of touching a distance is
  measured, beyond it only "far" is kept, so neither the approach's gaps nor the tilt of a
  contact (whatever it is beyond cap) enter;
* per plane, the contact force's component along its normal (N), from the wrench turned into
  the stand's frame: a plane in contact pushes along its normal, one at a gap does not.

The object's geometry is a stated input (``ObjectGeometry``: a box's sides and the
tool-to-object transform, as a lab knows its part's CAD), never a label: nothing here reads
the CF. ``check_fits`` tests it against recordings: in contact no vertex can lie deeper in a
plane than the contact's compliance allows.

Shapes: wrench (n, 6) in the tool frame (force N, torque N m), position (n, 3) and
quaternion_xyzw (n, 4) of the tool in the base frame, the stand's pose (c_f (3,) or (n, 3),
q_f (4,) or (n, 4)) in the base frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cf_recognition.errors import FeatureError

__all__ = ['CORNER_PLANES', 'DEFAULT_CAP_M', 'DEFAULT_RESOLUTION_M', 'PROGRAM_FORCE_SCALE',
           'ContactGeometryExtractor', 'ContactGeometryFeatures', 'GeometryError',
           'ObjectGeometry', 'force_copies', 'next_program_csr', 'with_resolution']

#: the stand of the shipped scene: a corner of three orthogonal planes through the stand's
#: origin, normals (pointing into free space) in the stand's frame: floor, wall_x, wall_y
CORNER_PLANES = (('floor', (0.0, 0.0, 1.0)), ('wall_x', (-1.0, 0.0, 0.0)),
                 ('wall_y', (0.0, -1.0, 0.0)))
#: within this of touching a distance is kept; beyond, only "far" (m): the tolerance within
#: which a vertex counts as touching a plane in the CF vocabulary
DEFAULT_CAP_M = 0.001
#: the pose's resolution at the object (an encoder step of 0.01 deg over about 0.3 m): what
#: the training distances are jittered by (``with_resolution``)
DEFAULT_RESOLUTION_M = 5.0e-5
#: the press-force factors another program of the same CFs is expected to use
#: (``next_program_csr``): the range of the simulator's program family
PROGRAM_FORCE_SCALE = (0.7, 1.3)
#: deepest a vertex may lie inside a plane in recordings that fit the geometry (m): far
#: beyond any contact's compliance, well below a wrong side's error
DEFAULT_FIT_TOLERANCE_M = 0.004


class GeometryError(FeatureError):
    """An object geometry that is invalid or contradicts the recordings."""


def _rotations(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of unit quaternions (n, 4) (x, y, z, w)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - z * w)
    r[:, 0, 2] = 2 * (x * z + y * w)
    r[:, 1, 0] = 2 * (x * y + z * w)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - x * w)
    r[:, 2, 0] = 2 * (x * z - y * w)
    r[:, 2, 1] = 2 * (y * z + x * w)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


@dataclass(frozen=True)
class ObjectGeometry:
    """A box held by the tool: its sides (m) and its centre's pose in the tool frame
    (``tool_to_object_position_m``, ``tool_to_object_quaternion_xyzw``: the box's axes along
    its faces' normals). The shipped scene's cube: side 0.07, the tool frame at its centre."""

    sides_m: tuple[float, float, float] = (0.07, 0.07, 0.07)
    tool_to_object_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tool_to_object_quaternion_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self):
        sides = tuple(float(s) for s in self.sides_m)
        if len(sides) != 3 or not all(math.isfinite(s) and s > 0 for s in sides):
            raise GeometryError(f'object sides_m must be three positive lengths (m), got '
                                f'{self.sides_m!r}')
        p = tuple(float(v) for v in self.tool_to_object_position_m)
        q = np.asarray(self.tool_to_object_quaternion_xyzw, dtype=float)
        if len(p) != 3 or not all(math.isfinite(v) for v in p):
            raise GeometryError('tool_to_object_position_m must be three finite numbers (m)')
        if q.shape != (4,) or not np.isfinite(q).all() or abs(np.linalg.norm(q) - 1.0) > 1e-3:
            raise GeometryError('tool_to_object_quaternion_xyzw must be a unit quaternion '
                                f'(x, y, z, w), got {self.tool_to_object_quaternion_xyzw!r}')
        object.__setattr__(self, 'sides_m', sides)
        object.__setattr__(self, 'tool_to_object_position_m', p)
        object.__setattr__(self, 'tool_to_object_quaternion_xyzw',
                           tuple(float(v) for v in q / np.linalg.norm(q)))

    @classmethod
    def cube(cls, side_m: float, **kwargs) -> ObjectGeometry:
        return cls((side_m, side_m, side_m), **kwargs)

    def vertices_in_tool(self) -> np.ndarray:
        """The box's 8 vertices (8, 3) in the tool frame (m)."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                         dtype=float)
        r = _rotations(np.asarray(self.tool_to_object_quaternion_xyzw)[None, :])[0]
        return np.asarray(self.tool_to_object_position_m) + (
            0.5 * signs * np.asarray(self.sides_m)) @ r.T

    def to_dict(self) -> dict:
        return {'sides_m': list(self.sides_m),
                'tool_to_object_position_m': list(self.tool_to_object_position_m),
                'tool_to_object_quaternion_xyzw': list(self.tool_to_object_quaternion_xyzw)}

    @classmethod
    def from_dict(cls, data: dict) -> ObjectGeometry:
        try:
            return cls(tuple(data['sides_m']), tuple(data['tool_to_object_position_m']),
                       tuple(data['tool_to_object_quaternion_xyzw']))
        except (KeyError, TypeError, ValueError) as err:
            raise GeometryError(f'object geometry: {err}') from err


@dataclass(frozen=True)
class ContactGeometryFeatures:
    """The features of the module docstring: first the force along each plane's normal
    (``<plane>_force_n``), then per plane ``<plane>_nearest_m``, ``_second_m`` and
    ``_fourth_m``; planes in ``planes`` order (name, unit normal in the stand's frame; every
    plane through the stand's origin). The forces come first, as the wrench does in the
    paper's features (``blocks``)."""

    geometry: ObjectGeometry = field(default_factory=ObjectGeometry)
    planes: tuple = CORNER_PLANES
    cap_m: float = DEFAULT_CAP_M

    @property
    def feature_names(self) -> tuple[str, ...]:
        return tuple(f'{name}_force_n' for name, _ in self.planes) + tuple(
            f'{name}_{what}' for name, _ in self.planes
            for what in ('nearest_m', 'second_m', 'fourth_m'))

    @property
    def blocks(self) -> dict[str, tuple[int, ...]]:
        """Block name -> columns: 'force' and 'wrench' the normal forces, 'pose' none (the
        distances are no pose: nothing of a contact's place along its manifold is in them),
        'distance' every distance and 'distance:<plane>' the three of one plane."""
        k = len(self.planes)
        return {'force': tuple(range(k)), 'wrench': tuple(range(k)), 'pose': (),
                'distance': tuple(range(k, 4 * k)),
                **{f'distance:{name}': (k + 3 * i, k + 3 * i + 1, k + 3 * i + 2)
                   for i, (name, _) in enumerate(self.planes)}}

    @property
    def n_features(self) -> int:
        return 4 * len(self.planes)

    def _normals(self) -> np.ndarray:
        return np.array([n for _, n in self.planes], dtype=float)              # (k, 3)

    def vertex_distances(self, position, quaternion_xyzw, fixture_position, fixture_quaternion
                         ) -> np.ndarray:
        """Signed distances (n, k, 8) of the object's vertices from each plane (m, positive
        in free space), sorted along the last axis."""
        p = np.asarray(position, dtype=float)
        r_tool = _rotations(np.asarray(quaternion_xyzw, dtype=float))           # (n, 3, 3)
        c_f, r_f = _fixture(fixture_position, fixture_quaternion, p.shape[0])
        v_tool = self.geometry.vertices_in_tool()                               # (8, 3)
        v_base = p[:, None, :] + np.einsum('nij,vj->nvi', r_tool, v_tool)      # (n, 8, 3)
        # in the stand's frame, then along each plane's normal
        normals_base = np.einsum('nij,kj->nki', r_f, self._normals())           # (n, k, 3)
        d = np.einsum('nvi,nki->nkv', v_base - c_f[:, None, :], normals_base)
        return np.sort(d, axis=2)

    def normal_forces(self, wrench, quaternion_xyzw, fixture_quaternion) -> np.ndarray:
        """(n, k) the contact force along each plane's normal (N)."""
        w = np.asarray(wrench, dtype=float)
        r_tool = _rotations(np.asarray(quaternion_xyzw, dtype=float))
        f_base = np.einsum('nij,nj->ni', r_tool, w[:, :3])
        _, r_f = _fixture(np.zeros(3), fixture_quaternion, w.shape[0])
        normals_base = np.einsum('nij,kj->nki', r_f, self._normals())
        return np.einsum('ni,nki->nk', f_base, normals_base)

    def transform(self, wrench, position, quaternion_xyzw, fixture_position,
                  fixture_quaternion) -> np.ndarray:
        """Features (n, 4 k)."""
        d = self.vertex_distances(position, quaternion_xyzw, fixture_position,
                                  fixture_quaternion)
        near = np.clip(d[:, :, [0, 1, 3]], -self.cap_m, self.cap_m)            # (n, k, 3)
        force = self.normal_forces(wrench, quaternion_xyzw, fixture_quaternion)
        return np.concatenate([force, near.reshape(near.shape[0], -1)], axis=1)

    def check_fits(self, position, quaternion_xyzw, fixture_position, fixture_quaternion,
                   tolerance_m: float = DEFAULT_FIT_TOLERANCE_M, where: str = 'recordings'
                   ) -> None:
        """Raise GeometryError when a recorded pose puts a vertex deeper than ``tolerance_m``
        inside a plane (the stated object is larger than the one recorded, or the tool-to-
        object transform is wrong), or when no recorded pose brings any vertex within the
        tolerance of any plane (smaller, or off: then no contact is ever seen as one)."""
        d = self.vertex_distances(position, quaternion_xyzw, fixture_position,
                                  fixture_quaternion)[:, :, 0]                  # (n, k)
        deepest = float(d.min())
        if deepest < -tolerance_m:
            n, k = np.unravel_index(int(np.argmin(d)), d.shape)
            raise GeometryError(
                f'{where}: the stated object (sides {list(self.geometry.sides_m)} m) puts a '
                f'vertex {1000 * -deepest:.1f} mm inside plane {self.planes[k][0]} at sample '
                f'{n}: the poses cannot fit it (more than {1000 * tolerance_m:g} mm); check the '
                'object sides and the tool-to-object transform')
        if float(np.abs(d).min()) > tolerance_m:
            raise GeometryError(
                f'{where}: with the stated object (sides {list(self.geometry.sides_m)} m) no '
                f'vertex ever comes within {1000 * tolerance_m:g} mm of a plane (closest '
                f'{1000 * float(np.abs(d).min()):.1f} mm): the poses cannot fit it; check the '
                'object sides and the tool-to-object transform')

    def to_dict(self) -> dict:
        return {'kind': 'contact_geometry', 'geometry': self.geometry.to_dict(),
                'planes': [[name, list(n)] for name, n in self.planes], 'cap_m': self.cap_m}

    @classmethod
    def from_dict(cls, data: dict) -> ContactGeometryFeatures:
        try:
            planes = tuple((str(name), tuple(float(v) for v in n)) for name, n in data['planes'])
            return cls(ObjectGeometry.from_dict(data['geometry']), planes, float(data['cap_m']))
        except (KeyError, TypeError, ValueError) as err:
            raise GeometryError(f'contact geometry features: {err}') from err


def _fixture(position, quaternion, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The stand's pose per sample: centres (n, 3) and rotations (n, 3, 3)."""
    c = np.asarray(position, dtype=float)
    q = np.asarray(quaternion, dtype=float)
    c = np.broadcast_to(c.reshape(-1, 3), (n, 3)) if c.size == 3 else c
    q = np.broadcast_to(q.reshape(-1, 4), (n, 4)) if q.size == 4 else q
    if c.shape != (n, 3) or q.shape != (n, 4):
        raise FeatureError(f'fixture pose must be (3,)/(4,) or one per sample ({n}), got '
                           f'{c.shape} and {q.shape}')
    return c, _rotations(np.ascontiguousarray(q))


class ContactGeometryExtractor:
    """The contact-geometry features behind the interface of ``features.FeatureExtractor``
    (``transform``, ``transform_one``, ``bound``, ``feature_names``, ``pose_frame``), so the
    pipeline, the dataset and the node use it unchanged. It needs the stand's pose
    (``pose_frame`` is 'fixture'): per call, or bound once for the per-sample path.

    The per-sample path turns the planes into the tool's frame with one 3x3 product and
    measures the 8 vertices against them with one (k, 3) x (3, 8) product.
    """

    pose_frame = 'fixture'
    #: the paper extractor's reference orientation; unused here, kept for the model file
    reference_quaternion_xyzw = np.array([0.0, 0.0, 0.0, 1.0])

    def __init__(self, features: ContactGeometryFeatures | None = None, fixture=None,
                 training_fixture=None):
        self.features = features or ContactGeometryFeatures()
        self.fixture = fixture
        self.training_fixture = training_fixture
        self._vertices_t = self.features.geometry.vertices_in_tool().T          # (3, 8)
        self._cap = self.features.cap_m
        if fixture is not None:
            r_f = _rotations(np.asarray(fixture.quaternion_xyzw, dtype=float)[None, :])[0]
            # the planes' normals in the base frame (k, 3) and their offsets n . c_f
            self._normals_base = self.features._normals() @ r_f.T
            self._offsets = self._normals_base @ np.asarray(fixture.position_m, dtype=float)
            self._planes_one = [(tuple(float(v) for v in n), float(o))
                                for n, o in zip(self._normals_base, self._offsets)]
        self._vertices_one = [tuple(float(c) for c in v) for v in self._vertices_t.T]

    def __repr__(self) -> str:
        return f'ContactGeometryExtractor({self.features}, fixture={self.fixture})'

    @property
    def feature_names(self) -> tuple[str, ...]:
        return self.features.feature_names

    @property
    def blocks(self) -> dict[str, tuple[int, ...]]:
        return self.features.blocks

    def bound(self, fixture) -> ContactGeometryExtractor:
        return ContactGeometryExtractor(self.features, fixture, self.training_fixture)

    def transform(self, wrench, position, quaternion_xyzw, fixture=None) -> np.ndarray:
        """Features (n, 4 k); ``fixture``: a FixturePose or per-sample (positions (n, 3),
        quaternions (n, 4)); default the bound one."""
        fixture = self.fixture if fixture is None else fixture
        if fixture is None:
            raise FeatureError('the contact-geometry features need the stand\'s pose: give a '
                               'fixture pose')
        if isinstance(fixture, tuple):
            fp, fq = fixture
        else:
            fp, fq = fixture.position_m, fixture.quaternion_xyzw
        q = np.asarray(quaternion_xyzw, dtype=float)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        return self.features.transform(wrench, position, q, fp, fq)

    def transform_one(self, wrench6, position3, quaternion_xyzw4) -> np.ndarray:
        """Features of one sample (the node's path): (6,), (3,), (4,) -> (4 k,).

        Plain float arithmetic (a small numpy call costs more than the arithmetic): per plane
        its normal in the tool frame, the 8 vertex distances, three of them sorted out."""
        if self.fixture is None:
            raise FeatureError('contact-geometry model without a fixture pose: bind one first')
        x, y, z, w = (float(v) for v in quaternion_xyzw4)
        n2 = x * x + y * y + z * z + w * w
        if not n2 > 1e-18:
            raise FeatureError('zero quaternion: the pose carries no orientation')
        s = 2.0 / n2
        r00, r01, r02 = 1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)
        r10, r11, r12 = s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)
        r20, r21, r22 = s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)
        px, py, pz = float(position3[0]), float(position3[1]), float(position3[2])
        fx, fy, fz = float(wrench6[0]), float(wrench6[1]), float(wrench6[2])
        cap = self._cap
        out, forces = [], []
        for (nx, ny, nz), off in self._planes_one:
            # the plane's normal in the tool frame: R^T n
            a0 = nx * r00 + ny * r10 + nz * r20
            a1 = nx * r01 + ny * r11 + nz * r21
            a2 = nx * r02 + ny * r12 + nz * r22
            base = nx * px + ny * py + nz * pz - off
            d = sorted([a0 * vx + a1 * vy + a2 * vz for vx, vy, vz in self._vertices_one])
            for j in (0, 1, 3):
                v = d[j] + base
                out.append(cap if v > cap else -cap if v < -cap else v)
            forces.append(a0 * fx + a1 * fy + a2 * fz)
        return np.array(forces + out)

    def to_dict(self) -> dict:
        out = {'feature_names': list(self.feature_names), 'pose_frame': 'fixture',
               'contact_geometry': self.features.to_dict()}
        if self.training_fixture is not None:
            out['training_fixture_pose'] = self.training_fixture.values
        return out


# -- training along each CF's manifold ------------------------------------------------------

def _visits(labels: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """Index (n,) of each sample's visit: a run of one label within one recording."""
    change = np.flatnonzero((labels[1:] != labels[:-1]) | (groups[1:] != groups[:-1])) + 1
    visit = np.zeros(len(labels), dtype=int)
    visit[change] = 1
    return np.cumsum(visit)


def force_copies(X: np.ndarray, labels: np.ndarray, groups: np.ndarray,
                 force_columns, free_space: str, share: float, scale: tuple[float, float],
                 ramp_share: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The samples plus copies along each contact CF's manifold in force: another program
    presses the same contact harder or softer, and every contact is made and broken through
    all loads (docs/architecture.md, "Load ramps").

    Per CF but ``free_space``: ``round(share n)`` copies of randomly picked samples with their
    ``force_columns`` times s ~ U(scale), and ``round(ramp_share n)`` with s ~ U(0, 1); the
    distances are kept (the contact's geometry does not change with its load). X (n, d),
    labels and groups (n,); returns the three with the copies appended (deterministic in
    ``seed``)."""
    rng = np.random.default_rng(seed)
    cols = list(force_columns)
    xs, ls, gs = [X], [labels], [groups]
    for cf in dict.fromkeys(labels.tolist()):
        if cf == free_space:
            continue
        idx = np.flatnonzero(labels == cf)
        for n, (lo, hi) in ((int(round(share * idx.size)), scale),
                            (int(round(ramp_share * idx.size)), (0.0, 1.0))):
            if n == 0:
                continue
            pick = rng.choice(idx, n)
            c = X[pick].copy()
            c[:, cols] *= rng.uniform(lo, hi, (n, 1))
            xs.append(c)
            ls.append(labels[pick])
            gs.append(groups[pick])
    return np.vstack(xs), np.concatenate(ls), np.concatenate(gs)


def with_resolution(X: np.ndarray, distance_columns, resolution_m: float, seed: int
                    ) -> np.ndarray:
    """X with N(0, resolution_m^2) added to the distance columns: a distance beyond the cap is
    exactly the cap, which no density can be fitted to; the pose measures it only to its
    resolution anyway."""
    out = np.array(X, dtype=float, copy=True)
    cols = list(distance_columns)
    out[:, cols] += np.random.default_rng(seed).normal(0.0, resolution_m, (len(out), len(cols)))
    return out


def next_program_csr(classifier, X: np.ndarray, labels: np.ndarray, groups: np.ndarray,
                     force_columns, scale: tuple[float, float], offset_std: float,
                     draws: int = 16, seed: int = 0) -> float:
    """The CSR to expect on another program of the same CFs: the (recorded, uncopied) training
    samples re-classified with every contact visit's normal forces times s ~ U(scale) (another
    program presses harder or softer; its tilts and places the features do not see) and a
    fresh run offset N(0, 2 offset_std^2) per recording on the forces, averaged over
    ``draws``. ``classifier``: fitted, with ``labels_``, ``free_space_label_`` and
    ``log_likelihoods``."""
    rng = np.random.default_rng(seed)
    cols = list(force_columns)
    visit = _visits(labels, groups)
    contact = labels != classifier.free_space_label_
    recordings = np.unique(groups, return_inverse=True)[1]
    names = np.asarray(classifier.labels_)
    known = np.isin(labels, names)
    out = []
    for _ in range(draws):
        Xd = np.array(X, dtype=float, copy=True)
        s = rng.uniform(scale[0], scale[1], visit.max() + 1)[visit]
        Xd[np.ix_(contact, cols)] *= s[contact, None]
        offset = rng.normal(0.0, math.sqrt(2.0) * offset_std, (recordings.max() + 1, len(cols)))
        Xd[:, cols] += offset[recordings]
        predicted = names[np.argmax(classifier.log_likelihoods(Xd[known]), axis=1)]
        out.append(float(np.mean(predicted == labels[known])))
    return float(np.mean(out))

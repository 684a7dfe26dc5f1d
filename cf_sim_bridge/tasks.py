"""Task scripts: YAML sequences of cube set-points that take the cube through contact formations.

A task file (``cf_sim_bridge/tasks/A.yaml`` is a full example)::

    name: A
    description: free text
    variation:                 # optional; how a seed varies a run (defaults: DEFAULT_VARIATION)
      corner_jitter_m: [0.03, 0.03, 0.02]
      ...
    waypoints:                 # the first one is the start pose (its move_s is ignored)
      - cf: fs                 # CF expected while holding (checks only; labels come from geometry)
        gap_m: {floor: 0.06, wall_x: 0.09, wall_y: 0.09}   # clearance of the cube from a plane
        tilt_deg: [0, 0, 0]    # cube rotation about the world x, y, z axes (applied in that order)
        hold_s: 2.0
      - gap_m: {floor: 0.004}  # no cf: a via point, passed without holding
        tilt_deg: [12, -14, 0]
        move_s: 2.0            # minimum-jerk move from the previous waypoint
      - cf: v-f
        press_n: {floor: 12}   # press into the plane: the set-point lies F/K beyond it
        move_s: 1.0
        hold_s: 3.0

Planes are ``floor``, ``wall_x``, ``wall_y`` (see ``scene``). Each plane is either at a gap or
pressed; a waypoint changes only what it names, the rest carries over from the waypoint before
(the first waypoint must name all three planes). A seed (``realise_task``) draws one run: corner
position, tilt angles (non-zero ones scaled, so flat stays flat), free-space gaps, move and hold
durations, contact-force set-points, friction.

This module imports no rclpy and no PyBullet.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from cf_recognition.errors import CFRecognitionError
from cf_sim_bridge.scene import PLANE_NAMES, PLANE_NORMALS, quaternion_from_matrix


class TaskError(CFRecognitionError, ValueError):
    """A task name or task file that cannot be loaded."""


#: how a seed varies a run when the task file does not say otherwise
DEFAULT_VARIATION: dict[str, object] = {
    'corner_jitter_m': [0.03, 0.03, 0.02],   # uniform +- per axis around the scene's corner
    'tilt_scale': [0.75, 1.25],              # factor on each non-zero tilt angle, per waypoint
    'free_tilt_jitter_deg': 2.0,             # +- on every angle of free-space holds
    'gap_scale': [0.8, 1.25],                # factor on each gap, per waypoint and plane
    'move_scale': [0.75, 1.35],              # factor on move durations, per waypoint
    'hold_scale': [0.8, 1.25],               # factor on hold durations, per waypoint
    'force_scale': [0.7, 1.4],               # factor on all force set-points of a run
    'force_jitter': 0.1,                     # +- fraction per waypoint and plane
    'friction': [0.25, 0.6],                  # Coulomb coefficient of the cube on the slabs
}

_WAYPOINT_KEYS = {'cf', 'gap_m', 'press_n', 'tilt_deg', 'move_s', 'hold_s'}


@dataclass(frozen=True)
class Waypoint:
    """One step of a task as written (before a seed varies it)."""

    cf: str | None
    gap_m: dict[str, float]
    press_n: dict[str, float]
    tilt_deg: tuple[float, float, float] | None
    move_s: float
    hold_s: float


@dataclass(frozen=True)
class Task:
    name: str
    description: str
    waypoints: tuple[Waypoint, ...]
    variation: dict[str, object] = field(default_factory=dict)

    @property
    def sequence(self) -> tuple[str, ...]:
        """The CFs held in order (consecutive repeats merged), e.g. ('fs', 'f-f', ..., 'fs')."""
        out: list[str] = []
        for w in self.waypoints:
            if w.cf is not None and w.hold_s > 0 and (not out or out[-1] != w.cf):
                out.append(w.cf)
        return tuple(out)


def available_tasks() -> list[str]:
    """Names of the tasks shipped with the package (``cf_sim_bridge/tasks/*.yaml``)."""
    folder = resources.files('cf_sim_bridge') / 'tasks'
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith('.yaml'))


def load_task(name_or_path: str | Path | Task) -> Task:
    """A shipped task by name ('A', 'B', 'short') or a task YAML file by path."""
    if isinstance(name_or_path, Task):
        return name_or_path
    text_name = str(name_or_path)
    shipped = resources.files('cf_sim_bridge') / 'tasks' / f'{text_name}.yaml'
    if '/' not in text_name and not text_name.endswith(('.yaml', '.yml')) and shipped.is_file():
        source, text = f'task {text_name!r}', shipped.read_text()
    else:
        path = Path(text_name)
        if not path.is_file():
            raise TaskError(f'no task {text_name!r}: give one of {available_tasks()} or the path '
                            'of a task YAML file')
        source, text = str(path), path.read_text()
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise TaskError(f'{source}: not valid YAML ({err})') from err
    return parse_task(data, source)


def parse_task(data: object, source: str = 'task') -> Task:
    """Validate a task's YAML mapping; every problem is named with where it is."""
    if not isinstance(data, dict) or not isinstance(data.get('waypoints'), list):
        raise TaskError(f'{source}: expected a mapping with a list "waypoints"')
    variation = data.get('variation') or {}
    if not isinstance(variation, dict) or set(variation) - set(DEFAULT_VARIATION):
        raise TaskError(f'{source}: "variation" keys must be among {sorted(DEFAULT_VARIATION)}')
    waypoints = []
    for i, raw in enumerate(data['waypoints']):
        where = f'{source}: waypoint {i}'
        if not isinstance(raw, dict) or set(raw) - _WAYPOINT_KEYS:
            raise TaskError(f'{where}: expected a mapping with keys among {sorted(_WAYPOINT_KEYS)}')
        gap = _plane_values(raw.get('gap_m'), where, 'gap_m', minimum=0.0)
        press = _plane_values(raw.get('press_n'), where, 'press_n', minimum=0.0)
        if set(gap) & set(press):
            raise TaskError(f'{where}: plane(s) {sorted(set(gap) & set(press))} both at a gap and '
                            'pressed: keep one')
        tilt = raw.get('tilt_deg')
        if tilt is not None:
            if not (isinstance(tilt, list) and len(tilt) == 3):
                raise TaskError(f'{where}: tilt_deg must be a list of 3 angles in degrees')
            tilt = tuple(float(a) for a in tilt)
        move_s, hold_s = float(raw.get('move_s', 0.0)), float(raw.get('hold_s', 0.0))
        if move_s < 0 or hold_s < 0 or (i > 0 and move_s == 0 and hold_s == 0):
            raise TaskError(f'{where}: move_s and hold_s must be >= 0 and not both 0')
        cf = raw.get('cf')
        if cf is not None and not isinstance(cf, str):
            raise TaskError(f'{where}: cf must be a string')
        waypoints.append(Waypoint(cf, gap, press, tilt, move_s, hold_s))
    if not waypoints:
        raise TaskError(f'{source}: no waypoints')
    first = waypoints[0]
    missing = set(PLANE_NAMES) - set(first.gap_m) - set(first.press_n)
    if missing or first.tilt_deg is None:
        raise TaskError(f'{source}: the first waypoint must give every plane ({sorted(missing)} '
                        'missing) and tilt_deg')
    return Task(str(data.get('name', source)), str(data.get('description', '')),
                tuple(waypoints), dict(variation))


def _plane_values(values, where: str, key: str, minimum: float) -> dict[str, float]:
    if values is None:
        return {}
    if not isinstance(values, dict) or set(values) - set(PLANE_NAMES):
        raise TaskError(f'{where}: {key} must map planes among {list(PLANE_NAMES)} to numbers')
    out = {k: float(v) for k, v in values.items()}
    if any(v < minimum for v in out.values()):
        raise TaskError(f'{where}: {key} values must be >= {minimum}')
    return out


# -- one run drawn from a seed ----------------------------------------------------------------

@dataclass(frozen=True)
class Segment:
    """Move from the previous pose to (position_m, quaternion_xyzw) over [t_start_s, t_reach_s],
    then hold it until t_end_s. ``cf`` is the CF expected while holding (None for via points)."""

    t_start_s: float
    t_reach_s: float
    t_end_s: float
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    cf: str | None
    force_n: tuple[float, float, float]     # commanded normal force per plane (0 = at a gap)


@dataclass
class Plan:
    """One realised run: where the corner is, the friction, and the timed set-points."""

    corner_m: tuple[float, float, float]
    lateral_friction: float
    segments: tuple[Segment, ...]
    _index: int = field(default=0, repr=False, compare=False)   # segment of the last lookup

    @property
    def duration_s(self) -> float:
        return self.segments[-1].t_end_s

    def setpoint(self, t_s: float) -> tuple[tuple, tuple, Segment]:
        """Set-point position (3,), quaternion (4,) and current segment at time t_s."""
        segs = self.segments
        k = self._index
        if not segs[k].t_start_s <= t_s < segs[k].t_end_s:
            k = 0
            while k < len(segs) - 1 and t_s >= segs[k].t_end_s:
                k += 1
            self._index = k
        seg = segs[k]
        if k == 0 or t_s >= seg.t_reach_s:
            return seg.position_m, seg.quaternion_xyzw, seg
        prev = segs[k - 1]
        tau = (t_s - seg.t_start_s) / (seg.t_reach_s - seg.t_start_s)
        s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau)     # minimum jerk
        p0, p1 = prev.position_m, seg.position_m
        pos = (p0[0] + s * (p1[0] - p0[0]), p0[1] + s * (p1[1] - p0[1]),
               p0[2] + s * (p1[2] - p0[2]))
        return pos, slerp(prev.quaternion_xyzw, seg.quaternion_xyzw, s), seg


def slerp(q0, q1, s: float) -> tuple[float, float, float, float]:
    """Spherical interpolation of unit quaternions (x, y, z, w), s in [0, 1]."""
    dot = sum(a * b for a, b in zip(q0, q1))
    if dot < 0.0:
        q1, dot = tuple(-b for b in q1), -dot
    if dot > 0.9995:
        q = [a + s * (b - a) for a, b in zip(q0, q1)]
    else:
        theta = math.acos(dot)
        w0 = math.sin((1.0 - s) * theta) / math.sin(theta)
        w1 = math.sin(s * theta) / math.sin(theta)
        q = [w0 * a + w1 * b for a, b in zip(q0, q1)]
    n = math.sqrt(sum(a * a for a in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def tilt_matrix(tilt_deg) -> np.ndarray:
    """Rotation (3, 3) about the world x, then y, then z axes by the given angles in degrees."""
    ax, ay, az = (math.radians(a) for a in tilt_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _uniform(rng: np.random.Generator, bounds) -> float:
    lo, hi = (float(b) for b in bounds)
    return float(rng.uniform(lo, hi))


def realise_task(task: Task, rng: np.random.Generator, corner_m, cube_side_m: float,
                 stiffness_n_per_m: float) -> Plan:
    """Draw one run of ``task``: a Plan of cube-centre set-points in the world frame.

    ``corner_m`` (3,) is the nominal corner; a pressed plane's set-point lies F/K beyond it
    (K = ``stiffness_n_per_m``, the controller's translational stiffness).
    """
    var = {**DEFAULT_VARIATION, **task.variation}
    jitter = np.asarray(var['corner_jitter_m'], dtype=float)
    corner = np.asarray(corner_m, dtype=float) + rng.uniform(-1.0, 1.0, 3) * jitter
    friction = _uniform(rng, var['friction'])
    force_scale = _uniform(rng, var['force_scale'])
    force_jitter = float(var['force_jitter'])
    half = 0.5 * cube_side_m
    state: dict[str, tuple[str, float]] = {}
    tilt = np.zeros(3)
    segments: list[Segment] = []
    t = 0.0
    for i, w in enumerate(task.waypoints):
        for plane, gap in w.gap_m.items():
            state[plane] = ('gap', gap * _uniform(rng, var['gap_scale']))
        for plane, force in w.press_n.items():
            state[plane] = ('press', force * force_scale
                            * (1.0 + force_jitter * float(rng.uniform(-1.0, 1.0))))
        if w.tilt_deg is not None:
            tilt = np.array([a * _uniform(rng, var['tilt_scale']) for a in w.tilt_deg])
        pose_tilt = tilt
        if w.hold_s > 0 and all(kind == 'gap' for kind, _ in state.values()):
            # a hold in free space: the hand is not aligned to anything (never carried over)
            pose_tilt = tilt + rng.uniform(-1.0, 1.0, 3) * float(var['free_tilt_jitter_deg'])
        rot = tilt_matrix(pose_tilt)
        # support extent of the cube along each world axis: half side times row sums of |R|
        extent = half * np.abs(rot).sum(axis=1)
        centre = np.empty(3)
        force = []
        for k, plane in enumerate(PLANE_NAMES):
            kind, value = state[plane]
            offset = value if kind == 'gap' else -value / stiffness_n_per_m
            force.append(value if kind == 'press' else 0.0)
            axis = int(np.flatnonzero(PLANE_NORMALS[k])[0])
            sign = PLANE_NORMALS[k][axis]
            centre[axis] = corner[axis] + sign * (extent[axis] + offset)
        move = 0.0 if i == 0 else w.move_s * _uniform(rng, var['move_scale'])
        hold = w.hold_s * _uniform(rng, var['hold_scale'])
        segments.append(Segment(t, t + move, t + move + hold, tuple(float(v) for v in centre),
                                quaternion_from_matrix(rot), w.cf if hold > 0 else None,
                                tuple(force)))
        t += move + hold
    return Plan(tuple(float(v) for v in corner), friction, tuple(segments))

"""Another program of the same CFs: a task's contact formations, programmed anew from a seed
(docs/architecture.md, "Programs of the same CFs").

A lab does not repeat one program: it writes the next one for the same part, with the same
contact formations approached from elsewhere, at another tilt, pressed harder or softer, in
another order. ``draw_program(task, seed)`` draws such a program from the task as written: a
new :class:`~cf_sim_bridge.tasks.Task` whose runs (``realise_task``, any run seed) hold the
same CFs. Per draw, from the task file's ``program:`` mapping (``PROGRAM_DEFAULTS`` for what
it does not name):

* ``force_scale`` [lo, hi]: every press force the task names, per waypoint and plane, times a
  factor drawn uniformly in the range;
* ``gap_scale`` [lo, hi]: every gap the task names times a factor, one per waypoint
  (approaches and hovers from elsewhere; a hover before pressing two planes at once keeps
  its two gaps in the task's ratio, so both are still reached together);
* ``tilt_deg`` t: every tilt the task names turned by uniform +-t deg about each axis the CF
  allows, found from the cube's geometry at the nominal pose of every waypoint the tilt
  carries over to: a rotation about an axis u keeps a pressed plane's contact feature (its
  1, 2 or 4 lowest vertices) level when u is orthogonal to e x n for every edge e between the
  feature's vertices (n the plane's normal). So a vertex on a plane may turn about any axis,
  an edge about itself and the plane's normal, a face about the normal only, ef-2f about the
  face's normal, 2f-2f and 3f-3f not at all;
* ``shuffle`` (bool): the independent visits (the waypoints from one free-space hold to the
  next, each starting and ending in free space) in a random order.

Every draw is checked before it is returned, as the labeller would label its nominal poses
(``cf_sim_bridge.labeller``): each hold's pressed planes give the task's CF, and the nearest
vertex that must not touch a pressed plane stays ``min_margin_m`` above it. A tilt draw that
fails is redrawn (at most ``max_redraws`` times; the report counts the redraws); a waypoint no
draw can hold is a ``TaskError`` naming it. ``simulate`` checks the run itself too: the CF
sequence its labels give must be the program's.

This module imports no rclpy and no PyBullet.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from cf_sim_bridge.labeller import VERTEX_TOLERANCE_M, cube_vertices, label_from_counts
from cf_sim_bridge.scene import PLANE_NAMES, PLANE_NORMALS
from cf_sim_bridge.tasks import (
    MAX_GAP_M,
    MAX_PRESS_N,
    Task,
    TaskError,
    Waypoint,
    program_settings,
    tilt_matrix,
)

#: the cube of the shipped scene (cf_sim_bridge.scene.SceneConfig.cube_side_m)
DEFAULT_CUBE_SIDE_M = 0.07

#: vertices within this depth of a plane's lowest one belong to its contact feature
_FEATURE_TOLERANCE_M = 1.0e-6


@dataclass(frozen=True)
class ProgramDraw:
    """What one draw changed. ``order``: for each waypoint of the drawn program, the index of
    the task's waypoint it comes from; ``force_factors``/``gap_factors``: per drawn waypoint,
    plane -> factor; ``tilt_changes_deg``: task waypoint index of a named tilt -> (the task's
    tilt, the drawn one, the number of allowed axes); ``redraws``: task waypoint index ->
    tilt draws refused before the one kept."""

    seed: int
    settings: dict
    order: tuple[int, ...]
    force_factors: tuple[dict, ...]
    gap_factors: tuple[dict, ...]
    tilt_changes_deg: dict
    redraws: dict

    def describe(self) -> list[str]:
        """Lines for a run's report."""
        s = self.settings
        lines = [f'program seed {self.seed}: another program of the same CFs (forces x'
                 f'{s["force_scale"][0]:g}-{s["force_scale"][1]:g}, gaps x{s["gap_scale"][0]:g}-'
                 f'{s["gap_scale"][1]:g}, tilts +-{s["tilt_deg"]:g} deg about the axes each CF '
                 f'allows, order {"shuffled" if s["shuffle"] else "kept"})']
        if list(self.order) != sorted(self.order):
            lines.append(f'  waypoint order (task indices): {list(self.order)}')
        for i, (old, new, axes) in sorted(self.tilt_changes_deg.items()):
            more = f', {self.redraws[i]} draw(s) refused' if self.redraws.get(i) else ''
            lines.append(f'  waypoint {i} tilt {_fmt(old)} -> {_fmt(new)} deg ({axes} axes '
                         f'allowed{more})')
        for k, factors in enumerate(self.force_factors):
            if factors:
                text = ', '.join(f'{p} x{f:.3f}' for p, f in factors.items())
                lines.append(f'  waypoint {self.order[k]} press {text}')
        return lines


def _fmt(angles) -> str:
    return '[' + ', '.join(f'{a:.2f}' for a in angles) + ']'


def euler_from_matrix(rot: np.ndarray) -> tuple[float, float, float]:
    """The tilt_deg (about world x, then y, then z) of a rotation: the inverse of
    ``tasks.tilt_matrix`` for |angle about y| < 90 deg."""
    ay = math.asin(max(-1.0, min(1.0, -float(rot[2, 0]))))
    ax = math.atan2(float(rot[2, 1]), float(rot[2, 2]))
    az = math.atan2(float(rot[1, 0]), float(rot[0, 0]))
    return (math.degrees(ax), math.degrees(ay), math.degrees(az))


def _rotation(vector_rad: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(vector_rad))
    if angle < 1e-15:
        return np.eye(3)
    k = vector_rad / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def resolved_states(waypoints) -> list[tuple[dict, tuple | None, int]]:
    """Per waypoint: plane -> ('gap' | 'press', value) after the carry-over, the tilt in force,
    and the index of the waypoint that named that tilt."""
    state: dict[str, tuple[str, float]] = {}
    tilt, named = None, -1
    out = []
    for i, w in enumerate(waypoints):
        state = {**state, **{p: ('gap', g) for p, g in w.gap_m.items()},
                 **{p: ('press', f) for p, f in w.press_n.items()}}
        if w.tilt_deg is not None:
            tilt, named = tuple(w.tilt_deg), i
        out.append((dict(state), tilt, named))
    return out


def _pressed(state: dict) -> list[int]:
    return [k for k, p in enumerate(PLANE_NAMES) if state[p][0] == 'press']


def _nominal_vertices(rot: np.ndarray, half: float) -> np.ndarray:
    """Vertices (8, 3) of the cube about its centre at rotation ``rot``."""
    return cube_vertices(np.zeros(3), rot, 2.0 * half)


def contact_check(rot: np.ndarray, pressed: list[int], half: float) -> tuple[str, float]:
    """(the CF the labeller gives the nominal pose, the smallest margin in m): each pressed
    plane touches its lowest vertices (within the labeller's tolerance), the margin is the
    height of the next vertex above a pressed plane (inf when nothing is pressed)."""
    v = _nominal_vertices(rot, half)
    counts, smallest = [], math.inf
    for k in pressed:
        depth = v @ PLANE_NORMALS[k]
        depth = depth - depth.min()
        touching = depth < VERTEX_TOLERANCE_M
        counts.append(int(touching.sum()))
        if (~touching).any():
            smallest = min(smallest, float(depth[~touching].min()))
    return label_from_counts(counts), smallest


def allowed_axes(rot: np.ndarray, pressed: list[int], half: float) -> np.ndarray:
    """Orthonormal rotation axes (k, 3), k in 0..3, that keep every pressed plane's contact
    feature level (see the module docstring)."""
    v = _nominal_vertices(rot, half)
    constraints = []
    for k in pressed:
        n = PLANE_NORMALS[k]
        depth = v @ n
        feature = v[depth < depth.min() + _FEATURE_TOLERANCE_M + 0.5 * VERTEX_TOLERANCE_M]
        for a in range(1, len(feature)):
            constraints.append(np.cross(feature[a] - feature[0], n))
    if not constraints:
        return np.eye(3)
    c = np.array(constraints)
    c = c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-300)
    _, sv, vt = np.linalg.svd(c)
    rank = int((sv > 1e-9).sum())
    return vt[rank:]


def draw_program(task: Task, seed: int, overrides: dict | None = None,
                 cube_side_m: float = DEFAULT_CUBE_SIDE_M) -> tuple[Task, ProgramDraw]:
    """Another program of ``task``'s CFs, drawn from ``seed`` (see the module docstring).

    Returns the drawn task (named ``<task>~p<seed>``) and what the draw changed. Raises
    TaskError when the settings are invalid or a named tilt cannot be drawn so that every
    waypoint it carries over to holds its CF (the message names the waypoint).
    """
    source = f'task {task.name!r}, program seed {seed}'
    settings = program_settings(task, overrides, source)
    rng = np.random.default_rng([int(seed), 0x70726F67])     # its own stream: 'prog'
    waypoints = list(task.waypoints)
    states = resolved_states(waypoints)
    half = 0.5 * cube_side_m
    margin = float(settings['min_margin_m'])
    _check_as_written(task, states, half)

    # -- tilts: one rotation per named tilt, about the axes every waypoint it reaches allows
    groups: dict[int, list[int]] = {}
    for i, (_, _, named) in enumerate(states):
        groups.setdefault(named, []).append(i)
    new_tilt: dict[int, tuple[float, float, float]] = {}
    changes, redraws = {}, {}
    t = math.radians(float(settings['tilt_deg']))
    for named, members in groups.items():
        base = tilt_matrix(states[named][1])
        axes = [allowed_axes(base, _pressed(states[i][0]), half) for i in members
                if _pressed(states[i][0])]
        basis = _intersect(axes)
        refused = 0
        while True:
            coeff = rng.uniform(-t, t, basis.shape[0])
            rot = _rotation(coeff @ basis) @ base if basis.shape[0] else base
            bad = _first_failure(waypoints, states, members, rot, half, margin)
            if bad is None:
                break
            refused += 1
            if refused > int(settings['max_redraws']):
                i, why = bad
                raise TaskError(f'{source}: waypoint {i} (cf {waypoints[i].cf}): no tilt within '
                                f'+-{settings["tilt_deg"]:g} deg about the {basis.shape[0]} '
                                f'axes it allows keeps its CF in {refused} draws ({why}): '
                                'lower program tilt_deg or min_margin_m')
        new_tilt[named] = euler_from_matrix(rot)
        if basis.shape[0] and t > 0:
            changes[named] = (tuple(states[named][1]), new_tilt[named], basis.shape[0])
            redraws[named] = refused

    # -- forces and gaps the task names, per waypoint and plane
    drawn: list[Waypoint] = []
    force_factors, gap_factors = [], []
    for i, w in enumerate(waypoints):
        ff = {p: float(rng.uniform(*settings['force_scale'])) for p in w.press_n}
        g = float(rng.uniform(*settings['gap_scale']))
        gf = {p: g for p in w.gap_m}
        for plane, f in w.press_n.items():
            if f * ff[plane] > MAX_PRESS_N:
                raise TaskError(f'{source}: waypoint {i} (cf {w.cf}): press on {plane} '
                                f'{f:g} N x{ff[plane]:.3g} = {f * ff[plane]:.0f} N is more than '
                                f'the arm presses with ({MAX_PRESS_N:g} N): lower the press or '
                                'the force_scale')
        for plane, gap in w.gap_m.items():
            if gap * gf[plane] > MAX_GAP_M:
                raise TaskError(f'{source}: waypoint {i} (cf {w.cf}): gap from {plane} '
                                f'{gap:g} m x{g:.3g} = {gap * g:.3f} m leaves the arm\'s '
                                f'workspace ({MAX_GAP_M:g} m): lower the gap or the gap_scale')
        force_factors.append(ff)
        gap_factors.append(gf)
        drawn.append(replace(w, press_n={p: f * ff[p] for p, f in w.press_n.items()},
                             gap_m={p: g * gf[p] for p, g in w.gap_m.items()},
                             tilt_deg=new_tilt[i] if w.tilt_deg is not None else None))

    # -- the order of the independent visits
    order = list(range(len(waypoints)))
    if settings['shuffle']:
        order = _shuffled_visits(drawn, rng)
        explicit = resolved_states(drawn)
        out = []
        for k, i in enumerate(order):
            w = drawn[i]
            if k > 0 and order[k - 1] != i - 1:
                # a visit moved: it starts from its own state, not from the one before it
                state, tilt, _ = explicit[i]
                w = replace(w, gap_m={p: v for p, (kind, v) in state.items() if kind == 'gap'},
                            press_n={p: v for p, (kind, v) in state.items() if kind == 'press'},
                            tilt_deg=tilt)
            out.append(w)
        drawn = out
    program = replace(task, name=f'{task.name}~p{seed}', waypoints=tuple(drawn),
                      description=f'another program of the CFs of task {task.name} '
                                  f'(program seed {seed})')
    if program.sequence != task.sequence and not settings['shuffle']:
        raise TaskError(f'{source}: the drawn program holds {program.sequence}, not the task\'s '
                        f'{task.sequence}')
    bad = _first_failure(list(program.waypoints), resolved_states(program.waypoints),
                         range(len(program.waypoints)), None, half, margin)
    if bad is not None:
        raise TaskError(f'{source}: waypoint {order[bad[0]]} of the task does not hold its CF '
                        f'in the drawn program ({bad[1]})')
    return program, ProgramDraw(int(seed), settings, tuple(order),
                                tuple(force_factors[i] for i in order),
                                tuple(gap_factors[i] for i in order), changes, redraws)


def _intersect(axes: list[np.ndarray]) -> np.ndarray:
    """Orthonormal basis (k, 3) of the intersection of the spans of ``axes`` (all 3 if none)."""
    if not axes:
        return np.eye(3)
    # the orthogonal complements' union, then its null space
    comp = [np.eye(3) - a.T @ a for a in axes]
    stacked = np.vstack(comp)
    _, sv, vt = np.linalg.svd(stacked)
    rank = int((sv > 1e-9).sum())
    return vt[rank:]


def _first_failure(waypoints, states, members, rot, half: float, margin: float
                   ) -> tuple[int, str] | None:
    """The first of ``members`` that holds a contact CF which the nominal pose (at ``rot``, or
    its own tilt when None) does not give, with why."""
    for i in members:
        w = waypoints[i]
        state, tilt, _ = states[i]
        pressed = _pressed(state)
        if not pressed or w.hold_s <= 0 or w.cf is None:
            continue
        r = rot if rot is not None else tilt_matrix(tilt)
        label, smallest = contact_check(r, pressed, half)
        if label != w.cf:
            return i, f'its nominal pose gives {label}'
        if smallest < margin:
            return i, (f'a vertex that must not touch is {1000 * smallest:.2f} mm above a '
                       f'pressed plane, less than {1000 * margin:.2f} mm')
    return None


def _check_as_written(task: Task, states, half: float) -> None:
    """The task itself must hold its CFs at its nominal poses (else no draw can)."""
    bad = _first_failure(list(task.waypoints), states, range(len(task.waypoints)), None, half,
                         0.0)
    if bad is not None:
        raise TaskError(f'task {task.name!r}: waypoint {bad[0]} (cf {task.waypoints[bad[0]].cf})'
                        f' does not hold its CF as written ({bad[1]}): no program of it can')


def visits(waypoints) -> list[list[int]]:
    """The independent visits: after the first waypoint, runs of waypoints each ending with a
    hold in free space (every plane at a gap); waypoints after the last such hold are a visit
    of their own that stays last."""
    states = resolved_states(waypoints)
    out, current = [], []
    for i in range(1, len(waypoints)):
        current.append(i)
        if waypoints[i].hold_s > 0 and not _pressed(states[i][0]):
            out.append(current)
            current = []
    if current:
        out.append(current)
    return out


def _shuffled_visits(waypoints, rng: np.random.Generator) -> list[int]:
    """Waypoint indices with the visits that end in free space in a random order."""
    blocks = visits(waypoints)
    states = resolved_states(waypoints)
    tail = [] if blocks and waypoints[blocks[-1][-1]].hold_s > 0 and \
        not _pressed(states[blocks[-1][-1]][0]) else blocks[-1:]
    movable = blocks[:len(blocks) - len(tail)]
    perm = rng.permutation(len(movable))
    return [0] + [i for b in perm for i in movable[b]] + [i for b in tail for i in b]


#: a label run shorter than this (samples, 0.25 s at 100 Hz) is a CF passed through during a
#: move (a hover pressing two planes touches one first), no visit of the sequence: every
#: visit of a shipped task holds for a second or more
MIN_VISIT_SAMPLES = 25


def labelled_sequence(label_runs, other: str = 'other',
                      min_samples: int = MIN_VISIT_SAMPLES) -> tuple[str, ...]:
    """The CF sequence a run's labels give: runs of (label, samples) in order, transitions
    (``other``) and runs shorter than ``min_samples`` left out, repeats merged."""
    return tuple(label for label, _ in _visits_of(label_runs, other, min_samples))


def _visits_of(label_runs, other: str, min_samples: int) -> list[tuple[str, int]]:
    """(label, index of its first run) per visit of labelled_sequence."""
    out: list[tuple[str, int]] = []
    for i, (label, n) in enumerate(label_runs):
        if label == other or n < min_samples:
            continue
        if not out or out[-1][0] != label:
            out.append((label, i))
    return out


def sequence_problem(label_runs, run_waypoints, expected, other: str = 'other',
                     min_samples: int = MIN_VISIT_SAMPLES) -> str | None:
    """None when the labels give the ``expected`` CF sequence, else where they first part:
    the visit that differs and the waypoint (``run_waypoints``: per label run, the index of
    the waypoint being moved to or held when it began)."""
    got = _visits_of(label_runs, other, min_samples)
    labels = tuple(label for label, _ in got)
    if labels == tuple(expected):
        return None
    k = next((i for i, (a, b) in enumerate(zip(labels, expected)) if a != b),
             min(len(labels), len(expected)))
    if k >= len(got):
        return (f'the labels end after {" ".join(labels)}: {" ".join(expected[k:])} never '
                'held')
    label, run = got[k]
    return (f'{label} for {label_runs[run][1]} samples while moving to or holding waypoint '
            f'{run_waypoints[run]}, where the program expects {expected[k]} '
            f'(labels {" ".join(labels)}; program {" ".join(expected)})')

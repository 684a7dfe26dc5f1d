"""Task scripts: YAML sequences of cube set-points that take the cube through contact formations.

A task file (``cf_sim_bridge/tasks/A.yaml`` is a full example)::

    name: A
    description: free text
    motion: programmed         # optional: programmed (default) or guided; see below
    variation:                 # optional; overrides the motion's defaults (MOTIONS)
      force_scale: [0.9, 1.1]
      ...
    program:                   # optional: the ranges of another program of the same CFs,
      force_scale: [0.7, 1.3]  # drawn only for a program seed (simulate --program-seed;
      tilt_deg: 5.0            # cf_sim_bridge.programs, PROGRAM_DEFAULTS)
      shuffle: true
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
(the first waypoint must name all three planes).

How a seed varies a run (``realise_task``; every number in ``MOTIONS``). The task's ``motion``
says who drives it:

* ``programmed`` (the default): the paper's runs. "The robot is programmed to move" through the
  script, and the experiment is repeated: the same program each time, so the set-points, gaps,
  tilts, durations and forces are the script's in every run. What differs between runs is
  hardware and physics: the robot's pose repeatability (+-0.05 mm, the LWR 4+ data sheet), the
  friction of the same surfaces (0.4 +- 0.04, as repeated friction tests of one pair
  spread), the FRI's sensor errors (``fri``: per-run torque-sensor offsets, noise) and the
  contact dynamics. Nothing wanders, no hand is on the tool (``PROGRAMMED_VARIATION``).
* ``guided``: an operator demonstrates the task by hand (hand guidance, a realistic extra on a
  robot that offers it) on the same fixed stand: ``GUIDED_VARIATION``, described next.

A guided run has two kinds of variation:

* Between runs, small: the corner is the same bolted stand (at most 0.2 mm per axis), the
  demonstrator reaches the same poses to about 0.95-1.05 times each tilt angle, presses
  0.85-1.2 times as hard overall (and 0.92-1.08 times per waypoint), leaves gaps of 0.9-1.1
  times the script's (aims at the same spots), moves and holds for 0.75-1.35 / 0.8-1.25 times
  the script's durations, and the friction of the same surfaces differs a little (0.3-0.5).
* Within each hold, the hand wanders (``Wander``): it never holds still the way a script does.
  Smooth, deterministic from the seed, a sum of ``wander_terms`` sinusoids per signal with
  random phases and periods drawn log-uniformly in ``wander_period_s`` (0.4-3 s), scaled so
  that each hold's wander peaks at (0.999 of) its bound, never beyond:

  - the press force of every pressed plane: 0.65-1.35 times its set-point (the set-point moves along
    the plane's normal by that fraction of F/K; K the controller's stiffness). The force never
    falls below 0.65 of the set-point, so a contact is never lost;
  - sliding along the pressed planes where the CF allows it: along every world axis whose plane
    is at a gap (such an axis is tangential to every pressed plane, since the planes are
    orthogonal), by at most min(0.3 of that gap, 15 mm). In 3f-3f nothing slides. Friction
    makes it stick-slip: the cube follows less than the set-point does;
  - tilt wobble only where it cannot change the CF, found from the cube's geometry at the
    nominal pose: free space (any axis, about the cube centre); a vertex on one plane (the two
    axes in the plane, about that vertex); an edge on one plane (about the edge); a face on
    one plane (about the plane's normal); a face on one plane and an edge parallel to its
    normal on another (ef-2f: about that edge). Never a tilt that would lift a face: the
    controller's rotational stiffness (100 N m/rad, ``ImpedanceGains``) turns 1 deg into
    1.7 N m, well above what a face contact can hold (F times half the side, about 0.5 N m at
    15 N), so it would tip the cube. At most 2 deg per axis, less if a vertex near a plane
    would come within half its height margin, or the wobble would move any vertex by more
    than 0.15 of a gap.

  Holds shorter than ``wander_full_hold_s`` (2 s) wander proportionally less (a brief touch),
  and no signal changes faster than ``wander_speed_max_m_s`` (0.08 m/s per axis) or
  ``wander_turn_rate_max_rad_s`` (0.3 rad/s per axis): its amplitude is lowered instead.
  Together a vertex never comes closer to a plane at a gap than 0.55 of that gap. The wander is
  blended in over the first and out over the last ``wander_blend_s`` (at most 0.3 of the hold)
  with the minimum-jerk profile, so every move starts and ends at rest on the nominal pose and
  the labels of the moves are those of the scripted path.

* All along, the operator's hand is on the tool (``guidance_*`` keys; the model is in
  ``cf_sim_bridge.guidance``, the simulator applies it): a push along the demonstrated motion,
  a slowly varying random force and torque, and a push into pressed planes, part of the FRI
  wrench. ``guidance_force_n: 0`` turns it off. It is drawn from its own stream of the seed.

Within one guided run each CF's signals are non-stationary and multimodal, as in the paper's
Figure 5; a programmed run gets its spread within a CF only from the moves the script makes in
contact and from the sensor.

This module imports no rclpy (PyBullet only through ``scene``, for the plane geometry).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from cf_recognition.core.bounded import read_text
from cf_recognition.core.schema import Field, Mapping, check, label_field
from cf_recognition.errors import CFRecognitionError
from cf_recognition.io import safe_yaml
from cf_sim_bridge.fri_torque import FRI_MODELS, parse_fri
from cf_sim_bridge.labeller import VERTEX_TOLERANCE_M
from cf_sim_bridge.scene import PLANE_NAMES, PLANE_NORMALS, quaternion_from_matrix


class TaskError(CFRecognitionError, ValueError):
    """A task name or task file that cannot be loaded."""


#: how a seed varies a run when the task file does not say otherwise (see the module docstring)
GUIDED_VARIATION: dict[str, object] = {
    # -- between runs: repeated demonstrations on one fixed test stand ------------------------
    # uniform +- per axis around the scene's corner: the same stand, bolted down; about the
    # pose noise. In a contact the cube's pinned coordinates move with the corner alone (their
    # spread within a run is the 0.2 mm pose noise)
    'corner_jitter_m': [0.0002, 0.0002, 0.0002],
    # factor on each non-zero tilt angle, per waypoint: +-5 % is +-0.8 deg on e-f's 16 deg, so
    # two runs differ by less than the +-2 deg wobble of one hold (a demonstrator returning to
    # a pose they have just shown)
    'tilt_scale': [0.95, 1.05],
    'free_tilt_jitter_deg': 1.5,             # +- on every angle of a free-space hold's pose
    # factor on each gap, per waypoint and plane: the same spots to +-5 mm at a 50-mm gap,
    # within the sliding of one hold (wander_slide_*)
    'gap_scale': [0.9, 1.1],
    'move_scale': [0.75, 1.35],              # factor on move durations, per waypoint
    'hold_scale': [0.8, 1.25],               # factor on hold durations, per waypoint
    'force_scale': [0.85, 1.2],              # factor on all force set-points of a run
    'force_jitter': 0.08,                    # +- fraction per waypoint and plane
    'friction': [0.3, 0.5],                  # Coulomb coefficient: the same surfaces each run
    # -- within a hold: the hand wanders (smooth, from the seed) -----------------------------
    'wander_force_fraction': 0.35,           # +- fraction of each pressed plane's force
    'wander_slide_gap_fraction': 0.3,        # slide at most this fraction of a free plane's gap
    'wander_slide_max_m': 0.015,             # ... and at most this far
    'wander_tilt_deg': 2.0,                  # +- per allowed axis (only where the CF survives)
    'wander_tilt_gap_fraction': 0.15,        # a wobble moves a vertex by <= this share of a gap
    # periods of the sinusoids, log-uniform, and how many per signal: a hand's band from
    # tremor-like wobble to slow drift; with fewer, longer terms one 3-s hold traces a thin
    # curve through a CF's pose (in v-f slide x, y and tilt are coupled by the pinned vertex)
    'wander_period_s': [0.4, 3.0],
    'wander_terms': 5,
    'wander_blend_s': 0.6,                   # blend in/out (minimum jerk), <= 0.3 of the hold
    # a hold shorter than this is a brief touch: every bound above shrinks by hold / this (a
    # full wander ramped in within a fraction of a second would shake a short hold loose)
    'wander_full_hold_s': 2.0,
    # and no faster than this, per axis: faster, a vertex contact slides, tips and lifts off;
    # a hand keeping a contact moves more carefully
    'wander_speed_max_m_s': 0.08,
    'wander_turn_rate_max_rad_s': 0.3,       # per axis, ~17 deg/s
    # -- the operator's hand on the tool (cf_sim_bridge.guidance): in the FRI wrench too ------
    # RMS per world axis of the hand's slow random force (peaks about 3x); 0 = hands off (no
    # operator wrench at all, the other guidance_* keys ignored)
    'guidance_force_n': 1.5,
    'guidance_torque_nm': 0.08,              # RMS per axis of the hand's random torque
    'guidance_push_n_s_per_m': 60.0,         # push along the set-point motion: 3 N at 5 cm/s
    'guidance_turn_nm_s_per_rad': 0.5,       # turn along the set-point rotation
    'guidance_press_fraction': 0.2,          # steady push into a pressed plane, of its set-point
    'guidance_period_s': [0.5, 3.0],         # periods of the random terms, log-uniform
    # -- where the stand is: a moved, re-placed or second stand (see Task.fixture) -----------
    # uniform +- per axis (m) and about the vertical (deg) around the task's fixture pose,
    # drawn per run from its own stream of the seed; 0 = the stand stays where the task puts it
    'fixture_offset_m': [0.0, 0.0, 0.0],
    'fixture_yaw_deg': 0.0,
}

#: ``motion: programmed`` (the default, the paper's runs): the robot runs the same program every
#: time, so nothing of the script varies between runs; what differs is physics and hardware.
#: Every key not named here is the guided one's (the guidance and wander keys are set to off).
PROGRAMMED_VARIATION: dict[str, object] = {
    **GUIDED_VARIATION,
    # the robot's pose repeatability: KUKA LWR 4+ data sheet, +-0.05 mm (ISO 9283); a run's
    # set-points relative to the bolted stand differ by that much
    'corner_jitter_m': [0.00005, 0.00005, 0.00005],
    # the same program: the same tilts, gaps, durations and force set-points every run
    'tilt_scale': [1.0, 1.0],
    'free_tilt_jitter_deg': 0.0,
    'gap_scale': [1.0, 1.0],
    'move_scale': [1.0, 1.0],
    'hold_scale': [1.0, 1.0],
    'force_scale': [1.0, 1.0],
    'force_jitter': 0.0,
    # the same surfaces: the friction coefficient of one material pair varies by about
    # +-0.1 of itself between repeated tests (Blau, "The significance and use of the friction
    # coefficient", Tribology International 34, 2001), around the guided range's middle (0.4)
    'friction': [0.36, 0.44],
    # a program holds its set-point: no hand wanders, none is on the tool
    'wander_force_fraction': 0.0,
    'wander_slide_gap_fraction': 0.0,
    'wander_slide_max_m': 0.0,
    'wander_tilt_deg': 0.0,
    'guidance_force_n': 0.0,
}

#: how a run is driven (a task's ``motion``) -> its default variation
MOTIONS: dict[str, dict[str, object]] = {'programmed': PROGRAMMED_VARIATION,
                                         'guided': GUIDED_VARIATION}
DEFAULT_MOTION = 'programmed'
#: the variation of a task that names no motion
DEFAULT_VARIATION = MOTIONS[DEFAULT_MOTION]

#: the variation keys that are per-axis values, not ranges
_PER_AXIS_KEYS = ('corner_jitter_m', 'fixture_offset_m')

#: longest task a plan may take by default (its longest draw: every move and hold at the top
#: of move_scale/hold_scale). Planning evaluates each hold's wander on a 2-ms grid and the bag
#: takes about 100 KB per simulated second, so an hour is ~40 MB of plan and ~0.4 GB of bag;
#: ``cf-recognition simulate --max-duration-s`` raises it.
MAX_TASK_DURATION_S = 3600.0
#: a whole task file is small (A.yaml is 2 KB)
MAX_TASK_FILE_BYTES = 1024 * 1024
#: clearance of a plane: beyond half a metre the cube leaves the arm's workspace (the iiwa 7's
#: reach is 0.8 m from its base, which stands about 0.5 m from the corner)
MAX_GAP_M = 0.5
#: press force: the iiwa 7's strongest joints hold 176 N m, so no plane is pressed with kN
MAX_PRESS_N = 1000.0
#: terms of one wander sinusoid sum: each costs a 2-ms grid over every hold
MAX_WANDER_TERMS = 50


#: the family's ranges when a task file's ``program:`` does not name them
PROGRAM_DEFAULTS: dict[str, object] = {
    'force_scale': [0.7, 1.3],      # factor on each named press force, per waypoint and plane
    'gap_scale': [0.8, 1.25],       # factor on each named gap, per waypoint and plane
    'tilt_deg': 5.0,                # +- per axis the CF allows, per named tilt
    'shuffle': False,               # the order of the independent visits
    # a contact's nearest vertex that must not touch stays this far above its plane: three
    # times the labeller's tolerance, so the compliance of a loaded contact cannot lift it in
    'min_margin_m': 3.0 * VERTEX_TOLERANCE_M,
    'max_redraws': 50,              # tilt draws per named tilt before the draw is refused
}

_PROGRAM_RANGE = Field('list', length=2, items=Field('number', above=0.0))
#: a task file's ``program:`` mapping
PROGRAM_SCHEMA = Mapping({
    'force_scale': _PROGRAM_RANGE,
    'gap_scale': _PROGRAM_RANGE,
    'tilt_deg': Field('number', low=0.0, high=45.0),
    'shuffle': Field('bool'),
    'min_margin_m': Field('number', low=0.0, high=0.05),
    'max_redraws': Field('int', low=0, high=10_000),
})


def program_settings(task: Task, overrides: dict | None = None, source: str = 'program'
                     ) -> dict[str, object]:
    """The family's settings: PROGRAM_DEFAULTS, the task's ``program:``, then ``overrides``
    (e.g. simulate's options; None values ignored), checked."""
    given = {k: v for k, v in (overrides or {}).items() if v is not None}
    settings = check({**PROGRAM_DEFAULTS, **task.program, **given}, PROGRAM_SCHEMA, '',
                     TaskError, where=source)
    for key in ('force_scale', 'gap_scale'):
        lo, hi = settings[key]
        if lo > hi:
            raise TaskError(f'{source}: program {key} must be a range [lo, hi] with 0 < lo <= '
                            f'hi, got {[lo, hi]}')
    return settings


def _plane_field(high: float) -> Field:
    return Field('mapping', key_choices=PLANE_NAMES, values=Field('number', low=0.0, high=high))


#: one waypoint (see the module docstring); a new key is one more line here
WAYPOINT_SCHEMA = Mapping({
    'cf': label_field(),
    'gap_m': _plane_field(MAX_GAP_M),
    'press_n': _plane_field(MAX_PRESS_N),
    'tilt_deg': Field('list', length=3, items=Field('number', low=-180.0, high=180.0)),
    'move_s': Field('number', low=0.0, high=MAX_TASK_DURATION_S),
    'hold_s': Field('number', low=0.0, high=MAX_TASK_DURATION_S),
})


def _variation_field(key: str, default) -> Field:
    """A variation value has the default's shape: numbers >= 0 (wander_terms a whole number
    in [1, MAX_WANDER_TERMS], wander_full_hold_s > 0); ranges are checked further in
    _check_variation."""
    if isinstance(default, list):
        return Field('list', length=len(default), items=Field('number', low=0.0))
    if key == 'wander_terms':
        return Field('int', low=1, high=MAX_WANDER_TERMS)
    if key == 'wander_full_hold_s':
        return Field('number', above=0.0)
    return Field('number', low=0.0)


VARIATION_SCHEMA = Mapping({key: _variation_field(key, default)
                            for key, default in GUIDED_VARIATION.items()})

#: a task file
TASK_SCHEMA = Mapping({
    'name': Field('str', max_chars=200),
    'description': Field('str'),
    'variation': Field('mapping', keys=VARIATION_SCHEMA, nullable=True),
    # who drives the run: the robot's program (the default) or an operator's hand
    'motion': Field('str', choices=tuple(MOTIONS)),
    # where the stand stands: an offset in m and a yaw in degrees (both optional)
    'fixture': Field('mapping', nullable=True, keys=Mapping({
        'offset_m': Field('list', length=3, items=Field('number')),
        'yaw_deg': Field('number', low=-45.0, high=45.0)})),
    # the FRI wrench model and its settings (cf_sim_bridge.fri_torque.parse_fri checks 'fri')
    'fri_model': Field('str', choices=FRI_MODELS),
    'fri': Field('any'),
    # the ranges of another program of the same CFs (cf_sim_bridge.programs; drawn only for a
    # program seed, simulate --program-seed)
    'program': Field('mapping', nullable=True, keys=PROGRAM_SCHEMA),
    'waypoints': Field('list', min_len=1, max_len=10_000,
                       items=Field('mapping', keys=WAYPOINT_SCHEMA)),
}, required=('waypoints',))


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
    """A task as written. ``fixture_offset_m`` and ``fixture_yaw_deg`` place the stand: its
    corner moved by the offset (m) from the scene's and turned by the yaw (deg) about the
    vertical axis through the corner; every waypoint is relative to the stand, so the planes,
    the plan, the labels and the wander all move with it."""

    name: str
    description: str
    waypoints: tuple[Waypoint, ...]
    variation: dict[str, object] = field(default_factory=dict)
    fixture_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fixture_yaw_deg: float = 0.0
    #: how the FRI measures (``fri_model``: 'torque' or 'ideal') and its parameters (the
    #: ``fri`` mapping, parsed: fri_torque.TorqueFriModel or fri.FriNoiseModel)
    fri_model: str = FRI_MODELS[0]
    fri: object = None
    #: 'programmed' (the robot runs the script; only physics and hardware vary) or 'guided'
    #: (an operator demonstrates it: the between-run changes and the wander of GUIDED_VARIATION)
    motion: str = DEFAULT_MOTION
    #: the task file's ``program:`` ranges (see PROGRAM_DEFAULTS and cf_sim_bridge.programs)
    program: dict = field(default_factory=dict)

    def variation_settings(self) -> dict[str, object]:
        """Every variation key: the motion's defaults, overridden by the task's ``variation``."""
        return {**MOTIONS[self.motion], **self.variation}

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


def load_task(name_or_path: str | Path | Task,
              max_duration_s: float = MAX_TASK_DURATION_S) -> Task:
    """A shipped task by name ('A', 'B', 'short') or a task YAML file by path (read with the
    package's bounded YAML loader, checked against TASK_SCHEMA and ``max_duration_s``)."""
    if isinstance(name_or_path, Task):
        return name_or_path
    text_name = str(name_or_path)
    shipped = resources.files('cf_sim_bridge') / 'tasks' / f'{text_name}.yaml'
    if '/' not in text_name and not text_name.endswith(('.yaml', '.yml')) and shipped.is_file():
        source, text = f'task {text_name!r}', shipped.read_text()
    else:
        path = Path(text_name)
        if not path.exists():
            raise TaskError(f'no task {text_name!r}: give one of {available_tasks()} or the path '
                            'of a task YAML file')
        source = str(path)
        text = read_text(path, 'task file', TaskError, MAX_TASK_FILE_BYTES)
    data = safe_yaml.loads(text, source, TaskError)
    return parse_task(data, source, max_duration_s)


def parse_task(data: object, source: str = 'task',
               max_duration_s: float = MAX_TASK_DURATION_S) -> Task:
    """Validate a task's YAML mapping; every problem is named with where it is."""
    if not isinstance(data, dict):
        raise TaskError(f'{source}: expected a mapping with a list "waypoints", got '
                        f'{type(data).__name__}')
    data = check(data, TASK_SCHEMA, '', TaskError, where=source)
    variation = data.get('variation') or {}
    for key, value in variation.items():
        _check_variation(key, value, GUIDED_VARIATION[key], source)
    waypoints = []
    for i, raw in enumerate(data['waypoints']):
        where = f'{source}: waypoints[{i}]'
        gap, press = raw.get('gap_m') or {}, raw.get('press_n') or {}
        if set(gap) & set(press):
            raise TaskError(f'{where}: plane(s) {sorted(set(gap) & set(press))} both at a gap and '
                            'pressed: keep one')
        tilt = raw.get('tilt_deg')
        tilt = tuple(tilt) if tilt is not None else None
        move_s, hold_s = raw.get('move_s') or 0.0, raw.get('hold_s') or 0.0
        if i > 0 and move_s == 0 and hold_s == 0:
            raise TaskError(f'{where}: move_s and hold_s are both 0: give one of them')
        waypoints.append(Waypoint(raw.get('cf'), gap, press, tilt, move_s, hold_s))
    first = waypoints[0]
    missing = set(PLANE_NAMES) - set(first.gap_m) - set(first.press_n)
    if missing or first.tilt_deg is None:
        raise TaskError(f'{source}: the first waypoint must give every plane ({sorted(missing)} '
                        'missing) and tilt_deg')
    offset, yaw = _fixture_placement(data.get('fixture'))
    fri_model = data.get('fri_model', FRI_MODELS[0])
    try:
        fri = parse_fri(fri_model, data.get('fri'), source)
    except ValueError as err:
        raise TaskError(str(err)) from err
    task = Task(str(data.get('name', source)), str(data.get('description', '')),
                tuple(waypoints), dict(variation), offset, yaw, fri_model, fri,
                str(data.get('motion', DEFAULT_MOTION)), dict(data.get('program') or {}))
    program_settings(task, source=source)
    longest = longest_duration_s(task)
    if longest > max_duration_s:
        raise TaskError(f'{source}: the task may last {longest:.0f} s (every move and hold at '
                        f'the top of move_scale/hold_scale), more than the {max_duration_s:g} s '
                        'allowed: shorten it, or raise the limit (simulate --max-duration-s)')
    return task


def _fixture_placement(raw) -> tuple[tuple[float, float, float], float]:
    """A task's ``fixture: {offset_m: [x, y, z], yaw_deg: a}`` (both optional; TASK_SCHEMA
    checked them)."""
    if raw is None:
        return (0.0, 0.0, 0.0), 0.0
    offset = raw.get('offset_m', [0.0, 0.0, 0.0])
    return tuple(float(v) for v in offset), float(raw.get('yaw_deg', 0.0))


def longest_duration_s(task: Task) -> float:
    """The longest a run of ``task`` can last: every move and hold at its largest draw (the
    first waypoint's move is skipped, as realise_task does)."""
    var = task.variation_settings()
    move_top, hold_top = float(var['move_scale'][1]), float(var['hold_scale'][1])
    return sum((w.move_s * move_top if i else 0.0) + w.hold_s * hold_top
               for i, w in enumerate(task.waypoints))


def _check_variation(key: str, value, default, source: str) -> None:
    """What VARIATION_SCHEMA cannot say: a range [lo, hi] needs lo <= hi (a period lo > 0);
    corner_jitter_m and fixture_offset_m are one distance per axis, not ranges."""
    if not isinstance(default, list) or key in _PER_AXIS_KEYS:
        return
    if not (value[0] <= value[1] and (not key.endswith('_period_s') or value[0] > 0)):
        raise TaskError(f'{source}: variation.{key} must be a range [lo, hi] with '
                        f'{"0 < lo" if key.endswith("_period_s") else "0 <= lo"} <= hi '
                        f'(default {default}), got {value!r}')


# -- one run drawn from a seed ----------------------------------------------------------------

def _min_jerk(x: float) -> float:
    """The minimum-jerk profile 10x^3 - 15x^4 + 6x^5 on [0, 1] (0 and 1 with zero slope and
    curvature at both ends)."""
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


@dataclass(frozen=True)
class Wander:
    """The hand's wandering during one hold: offsets added to the segment's nominal pose.

    Over [t_start_s, t_end_s] (the hold), blended in and out over ``blend_s`` with the
    minimum-jerk profile b(t), the set-point is

        position(t) = p0 + b(t) d(t) + (R_w(t) r - r)      r = p0 - pivot (the lever, (3,))
        R(t)        = R_w(t) R0                            R_w the rotation vector b(t) w(t)

    with d_i(t) = sum_j a_ij sin(omega_ij tau + phi_ij) per world axis i and w(t) = sum_j u_j
    sin(omega_j tau + phi_j) (u_j (3,) an allowed axis times its amplitude), tau = t -
    t_start_s. Turning about the pivot keeps the contact features where they are.
    Bounds (what ``realise_task`` guaranteed when drawing the terms): ``position_bound_m`` (3,)
    per axis, ``tilt_bound_rad`` per allowed axis, ``tilt_axes`` the allowed unit axes (k, 3).
    """

    t_start_s: float
    t_end_s: float
    blend_s: float
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    pivot_lever_m: tuple[float, float, float]
    x_terms: tuple[tuple[float, float, float], ...]      # (amplitude m, omega rad/s, phase rad)
    y_terms: tuple[tuple[float, float, float], ...]
    z_terms: tuple[tuple[float, float, float], ...]
    rotation_terms: tuple[tuple[float, float, float, float, float], ...]   # (ux, uy, uz, om, ph)
    position_bound_m: tuple[float, float, float]
    tilt_bound_rad: float
    tilt_axes: tuple[tuple[float, float, float], ...]

    def blend(self, t_s: float) -> float:
        """b(t) in [0, 1]: 0 outside the hold, 1 away from its ends."""
        tau_in = t_s - self.t_start_s
        tau_out = self.t_end_s - t_s
        if tau_in <= 0.0 or tau_out <= 0.0:
            return 0.0
        b = 1.0
        if tau_in < self.blend_s:
            b = _min_jerk(tau_in / self.blend_s)
        if tau_out < self.blend_s:
            b *= _min_jerk(tau_out / self.blend_s)
        return b

    def pose(self, t_s: float) -> tuple[tuple, tuple]:
        """Set-point position (3,) and quaternion (x, y, z, w) at t_s (plain floats, no numpy)."""
        b = self.blend(t_s)
        if b == 0.0:
            return self.position_m, self.quaternion_xyzw
        tau = t_s - self.t_start_s
        sin = math.sin
        dx = dy = dz = 0.0
        for a, om, ph in self.x_terms:
            dx += a * sin(om * tau + ph)
        for a, om, ph in self.y_terms:
            dy += a * sin(om * tau + ph)
        for a, om, ph in self.z_terms:
            dz += a * sin(om * tau + ph)
        px, py, pz = self.position_m
        px += b * dx
        py += b * dy
        pz += b * dz
        if not self.rotation_terms:
            return (px, py, pz), self.quaternion_xyzw
        wx = wy = wz = 0.0
        for ux, uy, uz, om, ph in self.rotation_terms:
            s = sin(om * tau + ph)
            wx += ux * s
            wy += uy * s
            wz += uz * s
        wx *= b
        wy *= b
        wz *= b
        angle = math.sqrt(wx * wx + wy * wy + wz * wz)
        if angle < 1e-12:
            return (px, py, pz), self.quaternion_xyzw
        f = sin(0.5 * angle) / angle
        qx, qy, qz, qw = wx * f, wy * f, wz * f, math.cos(0.5 * angle)
        # the lever turned by q: r' = r + qw t + q_v x t with t = 2 q_v x r
        rx, ry, rz = self.pivot_lever_m
        tx = 2.0 * (qy * rz - qz * ry)
        ty = 2.0 * (qz * rx - qx * rz)
        tz = 2.0 * (qx * ry - qy * rx)
        px += qw * tx + (qy * tz - qz * ty)
        py += qw * ty + (qz * tx - qx * tz)
        pz += qw * tz + (qx * ty - qy * tx)
        # q_w * q0 (the wobble turns the nominal orientation in the world frame)
        x0, y0, z0, w0 = self.quaternion_xyzw
        quat = (qw * x0 + qx * w0 + qy * z0 - qz * y0,
                qw * y0 - qx * z0 + qy * w0 + qz * x0,
                qw * z0 + qx * y0 - qy * x0 + qz * w0,
                qw * w0 - qx * x0 - qy * y0 - qz * z0)
        return (px, py, pz), quat


@dataclass(frozen=True)
class Segment:
    """Move from the previous pose to (position_m, quaternion_xyzw) over [t_start_s, t_reach_s],
    then hold it until t_end_s. ``cf`` is the CF expected while holding (None for via points).
    ``position_m``/``quaternion_xyzw`` are the nominal pose; during the hold ``wander`` (None for
    via points) moves the set-point around it."""

    t_start_s: float
    t_reach_s: float
    t_end_s: float
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    cf: str | None
    force_n: tuple[float, float, float]     # nominal normal force per plane (0 = at a gap)
    gap_m: tuple[float, float, float] = (0.0, 0.0, 0.0)   # nominal clearance (0 = pressed)
    wander: Wander | None = None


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
        """Set-point position (3,), quaternion (4,) and current segment at time t_s.

        Cheap (called at the control rate): a segment lookup that starts from the last one, the
        minimum-jerk move, or the hold's wander (a few math.sin calls, no numpy)."""
        segs = self.segments
        k = self._index
        if not segs[k].t_start_s <= t_s < segs[k].t_end_s:
            k = 0
            while k < len(segs) - 1 and t_s >= segs[k].t_end_s:
                k += 1
            self._index = k
        seg = segs[k]
        if k == 0 or t_s >= seg.t_reach_s:
            if seg.wander is None:
                return seg.position_m, seg.quaternion_xyzw, seg
            pos, quat = seg.wander.pose(t_s)
            return pos, quat, seg
        prev = segs[k - 1]
        tau = (t_s - seg.t_start_s) / (seg.t_reach_s - seg.t_start_s)
        s = _min_jerk(tau)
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


# vertex signs of a unit cube (8, 3), as in the labeller
_VERTEX_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                         dtype=float)
#: vertices within this depth of a plane's deepest one form its contact feature (1, 2 or 4)
FEATURE_TOLERANCE_M = 1.0e-4


def contact_features(vertices: np.ndarray, corner, pressed: list[int]
                     ) -> dict[int, tuple[np.ndarray, float]]:
    """Per pressed plane index: (indices of the vertices of its contact feature, height margin
    in m = how far the next vertex is from that feature along the plane's normal).

    vertices (8, 3) of the cube at a nominal set-point pose; corner (3,) a point of every plane.
    """
    out = {}
    for k in pressed:
        depth = (vertices - np.asarray(corner)) @ PLANE_NORMALS[k]             # (8,)
        touching = np.flatnonzero(depth < depth.min() + FEATURE_TOLERANCE_M)
        others = np.delete(depth, touching)
        out[k] = (touching, float(others.min() - depth.min()) if others.size else math.inf)
    return out


def wobble_axes(vertices: np.ndarray, centre: np.ndarray, corner, pressed: list[int]
                ) -> tuple[np.ndarray, np.ndarray, float]:
    """The rotations that keep every contact feature of the pressed planes in place.

    Returns (axes (k, 3) unit vectors in the world frame, k = 0 when none is safe; pivot (3,),
    the point they turn about; height margin in m of the features, inf when turning cannot
    change a vertex's height over a pressed plane). Cases, from the geometry alone (the task's
    cf names are not used): nothing pressed - any axis about the centre; a vertex on one
    plane - the two axes in the plane, about the vertex; an edge on one plane - about the
    edge; a face on one plane - about its normal; a face on one plane and an edge parallel
    to that normal on another (ef-2f) - about the edge; anything else (2f-2f, 3f-3f, ...) - none.
    """
    none = (np.zeros((0, 3)), centre, 0.0)
    if not pressed:
        return np.eye(3), centre, math.inf
    feats = contact_features(vertices, corner, pressed)
    if len(pressed) == 1:
        k = pressed[0]
        touching, margin = feats[k]
        if touching.size == 1:
            # tilting about the two axes in the plane (turning about its normal adds nothing
            # the other runs need, and one dimension less is far better covered by one hold)
            tangential = np.eye(3)[np.abs(PLANE_NORMALS[k]) < 0.5]
            return tangential, vertices[touching[0]], margin
        if touching.size == 2:
            edge = vertices[touching[1]] - vertices[touching[0]]
            return (edge / np.linalg.norm(edge))[None, :], vertices[touching].mean(axis=0), margin
        if touching.size == 4:
            return PLANE_NORMALS[k][None, :], centre, math.inf
        return none
    if len(pressed) == 2:
        counts = {k: feats[k][0].size for k in pressed}
        faces = [k for k in pressed if counts[k] == 4]
        edges = [k for k in pressed if counts[k] == 2]
        if len(faces) == 1 and len(edges) == 1:
            face, edge_plane = faces[0], edges[0]
            touching, margin = feats[edge_plane]
            edge = vertices[touching[1]] - vertices[touching[0]]
            edge = edge / np.linalg.norm(edge)
            if abs(float(edge @ PLANE_NORMALS[face])) > 0.9999:
                return PLANE_NORMALS[face][None, :], vertices[touching].mean(axis=0), margin
    return none


def _sinusoids(rng: np.random.Generator, n_terms: int, period_s) -> list:
    """n_terms (amplitude share, omega rad/s, phase rad): periods log-uniform in period_s,
    phases uniform, amplitudes proportional to the period times a random 0.5-1 (a hand drifts
    far slowly and trembles little fast: every term adds about the same speed), adding up to 1.
    """
    lo, hi = (math.log(float(p)) for p in period_s)
    periods = np.exp(rng.uniform(lo, hi, n_terms))
    weights = rng.uniform(0.5, 1.0, n_terms)
    weights = weights / weights.sum()
    phases = rng.uniform(0.0, 2.0 * math.pi, n_terms)
    return [(float(w), float(2.0 * math.pi / p), float(ph))
            for w, p, ph in zip(weights, periods, phases)]


def _scaled_to_peak(terms: list, bound: float, tau_s: np.ndarray, blend: np.ndarray,
                    speed_max: float) -> list:
    """The terms scaled so that max |b(t) sum(...)| over the hold's grid tau_s (2 ms steps) is
    0.999 of ``bound``: every hold reaches its bound whatever the phases, and between grid
    points a sum of periods >= 0.4 s overshoots the grid's peak by < 2e-4 of it. Then, if the
    signal would change faster than ``speed_max`` (per s), scaled down to that speed."""
    if bound <= 0.0 or not terms:
        return []
    a, om, ph = (np.array(v) for v in zip(*terms))
    signal = blend * (np.sin(np.outer(tau_s, om) + ph) @ a)
    peak = float(np.abs(signal).max())
    scale = 0.999 * bound / peak if peak > 1e-12 else 0.0
    speed = scale * float(np.abs(np.diff(signal)).max()) / float(tau_s[1] - tau_s[0])
    if speed > speed_max:
        scale *= speed_max / speed
    return [(float(ai * scale), float(oi), float(pi)) for ai, oi, pi in zip(a, om, ph)]


def _draw_wander(rng: np.random.Generator, var: dict, t_start_s: float, t_end_s: float,
                 centre: np.ndarray, rot: np.ndarray, corner: np.ndarray, half_side_m: float,
                 force_n: list[float], gap_m: list[float], pressed: list[int],
                 stiffness_n_per_m: float) -> Wander:
    """The wander of one hold (see the module docstring for the bounds)."""
    n_terms = int(var['wander_terms'])
    period_s = var['wander_period_s']
    vertices = centre + (half_side_m * _VERTEX_SIGNS) @ rot.T                  # (8, 3)
    axes, pivot, margin_m = wobble_axes(vertices, centre, corner, pressed)
    gaps = [gap_m[k] for k in range(3) if k not in pressed]
    tilt = math.radians(float(var['wander_tilt_deg']))
    if axes.shape[0]:
        lever = float(np.linalg.norm(vertices - pivot, axis=1).max())   # farthest vertex
        # |w| <= sqrt(k) * per-axis bound moves a vertex by at most lever |w|
        reach = lever * math.sqrt(axes.shape[0])
        if math.isfinite(margin_m):
            tilt = min(tilt, 0.5 * margin_m / reach)
        if gaps:
            tilt = min(tilt, float(var['wander_tilt_gap_fraction']) * min(gaps) / reach)
    else:
        tilt = 0.0
    hold = t_end_s - t_start_s
    short = min(1.0, hold / float(var['wander_full_hold_s']))
    tilt *= short
    bound = [0.0, 0.0, 0.0]
    for k in range(3):
        axis = int(np.flatnonzero(PLANE_NORMALS[k])[0])
        if k in pressed:
            bound[axis] = float(var['wander_force_fraction']) * force_n[k] / stiffness_n_per_m
        else:
            bound[axis] = min(float(var['wander_slide_gap_fraction']) * gap_m[k],
                              float(var['wander_slide_max_m']))
        bound[axis] *= short
    blend_s = min(float(var['wander_blend_s']), 0.3 * hold)
    tau = np.arange(0.0, hold, 0.002)
    x_in = np.clip(tau / blend_s, 0.0, 1.0) if blend_s > 0 else np.ones_like(tau)
    x_out = np.clip((hold - tau) / blend_s, 0.0, 1.0) if blend_s > 0 else np.ones_like(tau)
    blend = _min_jerk(x_in) * _min_jerk(x_out)
    speed, turn_rate = float(var['wander_speed_max_m_s']), float(var['wander_turn_rate_max_rad_s'])
    terms = [tuple(_scaled_to_peak(_sinusoids(rng, n_terms, period_s), bound[i], tau, blend,
                                   speed)) for i in range(3)]
    rotation_terms = []
    for u in axes if tilt > 0.0 else ():
        for a, om, ph in _scaled_to_peak(_sinusoids(rng, n_terms, period_s), tilt, tau, blend,
                                         turn_rate):
            rotation_terms.append((float(a * u[0]), float(a * u[1]), float(a * u[2]), om, ph))
    return Wander(
        t_start_s, t_end_s, blend_s,
        tuple(float(v) for v in centre), quaternion_from_matrix(rot),
        tuple(float(v) for v in centre - pivot), terms[0], terms[1], terms[2],
        tuple(rotation_terms), tuple(bound), tilt if rotation_terms else 0.0,
        tuple(tuple(float(v) for v in u) for u in axes) if rotation_terms else ())


def realise_task(task: Task, rng: np.random.Generator, corner_m, cube_side_m: float,
                 stiffness_n_per_m: float) -> Plan:
    """Draw one run of ``task``: a Plan of cube-centre set-points in the world frame.

    ``corner_m`` (3,) is the nominal corner; a pressed plane's set-point lies F/K beyond it
    (K = ``stiffness_n_per_m``, the controller's translational stiffness). The holds' wander is
    drawn from its own generator (seeded from ``rng`` first), so the between-run draws do not
    depend on the wander settings.
    """
    var = task.variation_settings()
    wander_rng = np.random.default_rng(int(rng.integers(0, 2**63)))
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
        force, gaps, pressed = [], [], []
        for k, plane in enumerate(PLANE_NAMES):
            kind, value = state[plane]
            offset = value if kind == 'gap' else -value / stiffness_n_per_m
            force.append(value if kind == 'press' else 0.0)
            gaps.append(value if kind == 'gap' else 0.0)
            if kind == 'press':
                pressed.append(k)
            axis = int(np.flatnonzero(PLANE_NORMALS[k])[0])
            sign = PLANE_NORMALS[k][axis]
            centre[axis] = corner[axis] + sign * (extent[axis] + offset)
        move = 0.0 if i == 0 else w.move_s * _uniform(rng, var['move_scale'])
        hold = w.hold_s * _uniform(rng, var['hold_scale'])
        t_reach, t_end = t + move, t + move + hold
        wander = None
        if hold > 0:
            wander = _draw_wander(wander_rng, var, t_reach, t_end, centre, rot, corner, half,
                                  force, gaps, pressed, stiffness_n_per_m)
        segments.append(Segment(t, t_reach, t_end, tuple(float(v) for v in centre),
                                quaternion_from_matrix(rot), w.cf if hold > 0 else None,
                                tuple(force), tuple(gaps), wander))
        t = t_end
    return Plan(tuple(float(v) for v in corner), friction, tuple(segments))

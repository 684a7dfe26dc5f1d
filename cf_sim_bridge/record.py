"""``cf-recognition simulate``: run a task headless, as fast as it goes, into a rosbag2.

    cf-recognition simulate --task A --seed 7 --out run_a7 [--storage mcap|sqlite3] [--no-progress]

    cf-recognition simulate ... [--fri-model torque|ideal] [--motion programmed|guided]

    cf-recognition simulate ... --program-seed N [--program-force-scale LO,HI]
        [--program-gap-scale LO,HI] [--program-tilt-deg D] [--program-shuffle]

``--program-seed`` runs another program of the same CFs (:mod:`cf_sim_bridge.programs`): the
task's press forces, gaps and tilts (about the axes each CF allows) drawn anew within the
task file's ``program:`` ranges or the options, the independent visits optionally reordered;
``--seed`` still draws the run (physics, sensor) of that program. The run is checked: the CF
sequence its labels give must be the program's, else the run fails naming the first waypoint
that did not hold its CF (the bag is kept for a look).

The bag holds ``/fri/wrench`` (geometry_msgs/WrenchStamped, frame ``tool``: the FRI's estimate),
``/fri/pose`` (geometry_msgs/PoseStamped, frame ``base``), ``/sim/contact_formation``
(std_msgs/String) and ``/sim/true_wrench`` (WrenchStamped, frame ``tool``: the true contact +
hand wrench the estimate is of), one of each per 10 ms sample, all with log time = the sample's
stamp (simulated time from 0), and once at the start ``/sim/fixture_pose``
(geometry_msgs/PoseStamped, frame ``base``: the stand's pose, for fixture-relative models). A
sample whose estimate is not finite has no ``/fri/wrench`` message (counted in the summary);
it never reaches the bag.

``--wrench-rate-hz``/``--pose-rate-hz``/``--independent-stamps`` (and the clock offsets and
jitter) record streams as a wrist F/T sensor and a pose driver send them
(:mod:`cf_sim_bridge.streams`): then every message's log time is the sample's true time and
its stamp that of its own stream's clock.
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cf_recognition.cli.argtypes import nonnegative_int, positive_float
from cf_recognition.errors import CFRecognitionError
from cf_recognition.io.bagio import (
    FIXTURE_TOPIC,
    LABEL_TOPIC,
    LABEL_TYPE,
    LATCHED_QOS,
    POSE_TOPIC,
    POSE_TYPE,
    STORAGES,
    TRUE_WRENCH_TOPIC,
    WRENCH_TOPIC,
    WRENCH_TYPE,
    BagWriter,
    label_cdr,
    pose_cdr,
    wrench_cdr,
)
from cf_recognition.io.outputs import check_output_path, check_replaceable
from cf_sim_bridge.fri_torque import FRI_MODELS
from cf_sim_bridge.programs import draw_program, labelled_sequence, sequence_problem
from cf_sim_bridge.sim import LwrCornerSim
from cf_sim_bridge.streams import STAMP_STREAM, StreamSettings, StreamTiming, control_hz
from cf_sim_bridge.tasks import (
    DEFAULT_MOTION,
    MAX_TASK_DURATION_S,
    MOTIONS,
    available_tasks,
    load_task,
)

HELP = 'simulate a task (A, B, short or a task YAML) headless and record it to a rosbag2'


@dataclass
class RecordStats:
    """What ``simulate_to_bag`` wrote and how fast."""

    path: Path
    task: str
    seed: int
    samples: int
    sim_s: float
    wall_s: float
    arm_contact_samples: int
    max_true_force_n: float
    fri_model: str = FRI_MODELS[0]
    dropped_wrench_samples: int = 0
    label_counts: dict[str, int] = field(default_factory=dict)
    #: the labels as (label, number of consecutive samples), in order
    label_runs: list[tuple[str, int]] = field(default_factory=list)
    #: holds whose geometry contradicts the task's cf: (waypoint index, cf expected, label
    #: the geometry gave most, samples with that label, samples of the hold)
    mismatches: list[tuple[int, str, str, int, int]] = field(default_factory=list)
    motion: str = DEFAULT_MOTION
    #: the program draw's report lines (empty for the task's own program)
    program: list[str] = field(default_factory=list)
    #: the CF sequence the task (or the drawn program) holds, and the one the labels gave
    expected_sequence: tuple[str, ...] = ()
    labelled_sequence: tuple[str, ...] = ()
    #: None, or where the labelled sequence first departs from the expected one
    sequence_problem: str | None = None

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float('inf')


class _Progress:
    """A one-line progress bar on stderr, redrawn at most 5 times a second."""

    def __init__(self, total: int, stream=None, width: int = 30):
        self.total, self.width = max(total, 1), width
        self.stream = sys.stderr if stream is None else stream
        self.t0 = time.perf_counter()
        self._last = 0.0

    def update(self, done: int, sim_s: float, final: bool = False) -> None:
        now = time.perf_counter()
        if not final and now - self._last < 0.2:
            return
        self._last = now
        frac = min(done / self.total, 1.0)
        filled = int(round(frac * self.width))
        wall = now - self.t0
        rate = sim_s / wall if wall > 0 else 0.0
        self.stream.write(f'\r[{"#" * filled}{"." * (self.width - filled)}] {100 * frac:5.1f}% '
                          f'{sim_s:6.1f} s simulated, {rate:4.1f}x real time')
        if final:
            self.stream.write('\n')
        self.stream.flush()


def simulate_to_bag(task, seed: int, out, storage: str = 'mcap', progress: bool = False,
                    overwrite: bool = False, fri_model: str | None = None,
                    streams: StreamSettings | None = None,
                    max_duration_s: float = MAX_TASK_DURATION_S,
                    motion: str | None = None, program_seed: int | None = None,
                    program: dict | None = None) -> RecordStats:
    """Simulate one run of ``task`` with ``seed`` into the rosbag2 directory ``out``;
    ``fri_model`` ('torque', 'ideal') and ``motion`` ('programmed', 'guided') override the
    task's; ``streams``: rates and clocks of
    wrench and pose (default: the FRI, 100 Hz, one stamp). ``program_seed``: run another
    program of the task's CFs (``programs.draw_program``; ``program`` overrides the task
    file's ``program:`` ranges).

    Checked before the simulation starts: the task (schema, planned duration at most
    ``max_duration_s``) and the output (an existing ``out`` needs ``overwrite`` and must be a
    rosbag2 directory; a leftover ``out.partial/`` is refused unless ``overwrite``).
    """
    out = Path(out)
    check_output_path(out, [])
    check_replaceable(out, overwrite)
    task = load_task(task, max_duration_s=max_duration_s)
    program_lines: list[str] = []
    if program_seed is not None:
        task, draw = draw_program(task, program_seed, program)
        program_lines = draw.describe()
    t0 = time.perf_counter()
    labels: list[str] = []
    sample_waypoints: list[int] = []
    streams = streams or StreamSettings()
    timing = StreamTiming(streams, np.random.default_rng([int(seed), STAMP_STREAM]))
    fri = streams == StreamSettings()
    sample_hz = streams.base_rate_hz
    #: waypoint index -> Counter of the labels sampled while it holds (its cf is expected)
    held: dict[int, Counter] = {}
    with LwrCornerSim(task, seed, fri_model=fri_model, sample_hz=sample_hz,
                      control_hz=control_hz(sample_hz), motion=motion) as sim:
        waypoint_of = {id(seg): i for i, seg in enumerate(sim.plan.segments)}
        bar = _Progress(sim.n_samples) if progress else None
        with BagWriter(out, storage=storage, overwrite=overwrite) as bag:
            if bag.discarded_partial:
                print(f'discarded the unfinished recording in {bag.partial_root} '
                      '(--overwrite)', file=sys.stderr)
            f = sim.fixture
            bag.write(FIXTURE_TOPIC, POSE_TYPE, 0,
                      pose_cdr(0, f.position_m, f.quaternion_xyzw), qos=LATCHED_QOS)
            try:
                while (sample := sim.step_sample()) is not None:
                    if fri:
                        bag.write_fri_sample(sample.stamp_ns,
                                             sample.wrench if sample.wrench_valid else None,
                                             sample.position, sample.quaternion_xyzw,
                                             sample.contact_formation)
                        bag.write(TRUE_WRENCH_TOPIC, WRENCH_TYPE, sample.stamp_ns,
                                  wrench_cdr(sample.stamp_ns, sample.true_wrench))
                    else:
                        _write_streams(bag, timing, len(labels), sample)
                    labels.append(sample.contact_formation)
                    seg = sim.plan.setpoint(max(sim.time_s - 1e-9, 0.0))[2]
                    sample_waypoints.append(waypoint_of[id(seg)])
                    if seg.cf is not None and sim.time_s >= seg.t_reach_s:
                        held.setdefault(waypoint_of[id(seg)], Counter())[
                            sample.contact_formation] += 1
                    if bar is not None:
                        bar.update(len(labels), sim.time_s)
            except KeyboardInterrupt:
                # a stopped run is not the task: keep what it has, readable, under the
                # .partial name, and say where it is
                partial = bag.close_partial()
                if bar is not None:
                    sys.stderr.write('\n')
                print(f'interrupted after {len(labels)} of {sim.n_samples} samples: the '
                      f'partial recording ({sim.time_s:.1f} s) is at {partial}', file=sys.stderr)
                raise
        if bar is not None:
            bar.update(len(labels), sim.time_s, final=True)
        st = sim.stats
        stats = RecordStats(out, sim.task.name, int(seed), st.samples, sim.time_s,
                            time.perf_counter() - t0, st.arm_contact_samples,
                            st.max_true_force_n, sim.fri_model, st.dropped_wrench_samples,
                            dict(st.label_counts),
                            [(k, len(list(g))) for k, g in itertools.groupby(labels)],
                            _mismatches(sim.plan.segments, held), sim.task.motion,
                            program_lines, task.sequence)
    stats.labelled_sequence = labelled_sequence(stats.label_runs)
    starts = np.cumsum([0] + [n for _, n in stats.label_runs])[:-1]
    stats.sequence_problem = sequence_problem(
        stats.label_runs, [sample_waypoints[int(i)] for i in starts], task.sequence)
    return stats


def _write_streams(bag: BagWriter, timing: StreamTiming, k: int, sample) -> None:
    """Sample k as separate streams: label and wrench when due, pose when due."""
    wrench_due, pose_due = timing.due(k)
    true_ns = sample.stamp_ns
    if wrench_due:
        stamp_ns = timing.stamp_ns(0, true_ns)
        bag.write(LABEL_TOPIC, LABEL_TYPE, true_ns, label_cdr(sample.contact_formation))
        if sample.wrench_valid:  # a non-finite estimate never reaches the bag
            bag.write(WRENCH_TOPIC, WRENCH_TYPE, true_ns, wrench_cdr(stamp_ns, sample.wrench))
        bag.write(TRUE_WRENCH_TOPIC, WRENCH_TYPE, true_ns, wrench_cdr(stamp_ns, sample.true_wrench))
    if pose_due:
        bag.write(POSE_TOPIC, POSE_TYPE, true_ns,
                  pose_cdr(timing.stamp_ns(1, true_ns), sample.position,
                           sample.quaternion_xyzw))


def _mismatches(segments, held: dict[int, Counter]) -> list[tuple[int, str, str, int, int]]:
    """Holds whose most frequent label is not the cf the task names for them."""
    out = []
    for index, counts in sorted(held.items()):
        expected = segments[index].cf
        label, n = counts.most_common(1)[0]
        if label != expected:
            out.append((index, expected, label, n, sum(counts.values())))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--task', default='A',
                        help=f'a shipped task ({", ".join(available_tasks())}) or a task YAML '
                             'path (default: A)')
    parser.add_argument('--seed', type=nonnegative_int, default=0,
                        help='run variation and noise (default 0)')
    parser.add_argument('--out', required=True, help='rosbag2 directory to write')
    parser.add_argument('--storage', choices=sorted(STORAGES), default='mcap',
                        help='rosbag2 storage plugin (default: mcap)')
    parser.add_argument('--fri-model', choices=FRI_MODELS, default=None,
                        help="how the FRI measures: 'torque' (wrench estimated from joint "
                             "torques, pose from encoders) or 'ideal' (true values + noise); "
                             "default: the task's (torque unless it says otherwise)")
    parser.add_argument('--motion', choices=tuple(MOTIONS), default=None,
                        help="who drives the run: 'programmed' (the robot runs the script; the "
                             "paper's runs) or 'guided' (an operator demonstrates it by hand: "
                             "between-run changes and a wandering hand); default: the task's "
                             '(programmed unless it says otherwise)')
    program = parser.add_argument_group(
        'another program of the same CFs (default: the task as written; see '
        'cf_sim_bridge/programs.py)')
    program.add_argument('--program-seed', type=nonnegative_int, default=None, metavar='N',
                         help="draw another program of the task's CFs from N: press forces, "
                              'gaps and tilts (about the axes each CF allows) within the ranges '
                              "below or the task file's program: mapping")
    program.add_argument('--program-force-scale', type=_range, default=None, metavar='LO,HI',
                         help='factor range on every press force (default 0.7,1.3)')
    program.add_argument('--program-gap-scale', type=_range, default=None, metavar='LO,HI',
                         help='factor range on every gap (default 0.8,1.25)')
    program.add_argument('--program-tilt-deg', type=float, default=None, metavar='D',
                         help='+- D deg about each axis a CF allows (default 5)')
    program.add_argument('--program-shuffle', action='store_true', default=None,
                         help='reorder the independent visits (free space to free space)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar on stderr')
    streams = parser.add_argument_group('sensor streams (default: the FRI, 100 Hz, one stamp)')
    streams.add_argument('--wrench-rate-hz', type=float, default=100.0, metavar='HZ')
    streams.add_argument('--pose-rate-hz', type=float, default=100.0, metavar='HZ',
                         help='the slower rate must divide the faster, which must divide 1000')
    streams.add_argument('--independent-stamps', action='store_true',
                         help='stamp each stream by its own clock (offset + jitter below)')
    streams.add_argument('--wrench-stamp-offset-s', type=float, default=0.0, metavar='S')
    streams.add_argument('--pose-stamp-offset-s', type=float, default=0.0, metavar='S')
    streams.add_argument('--stamp-jitter-s', type=float, default=0.0, metavar='S',
                         help='per-message stamp jitter, uniform in +-S (at most 0.001)')
    parser.add_argument('--max-duration-s', type=positive_float, default=MAX_TASK_DURATION_S,
                        metavar='S', help='refuse a task planned longer than this (its longest '
                        f'draw; default {MAX_TASK_DURATION_S:g} s): raise it for a long task')


def _range(text: str) -> list[float]:
    """'LO,HI' -> [lo, hi] (checked further by the program's schema)."""
    try:
        lo, hi = (float(v) for v in text.split(','))
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected LO,HI (two numbers), got {text!r}') from None
    return [lo, hi]


def program_overrides(args: argparse.Namespace) -> dict:
    """simulate's --program-* options as overrides of the task file's ``program:``."""
    return {'force_scale': args.program_force_scale, 'gap_scale': args.program_gap_scale,
            'tilt_deg': args.program_tilt_deg, 'shuffle': args.program_shuffle}


def run(args: argparse.Namespace) -> int:
    streams = StreamSettings(args.wrench_rate_hz, args.pose_rate_hz, args.independent_stamps,
                             args.wrench_stamp_offset_s, args.pose_stamp_offset_s,
                             args.stamp_jitter_s)
    try:
        streams.check()
    except ValueError as err:
        raise CFRecognitionError(str(err)) from None
    stats = simulate_to_bag(args.task, args.seed, args.out, storage=args.storage,
                            progress=not args.no_progress, overwrite=args.overwrite,
                            fri_model=args.fri_model, streams=streams,
                            max_duration_s=args.max_duration_s, motion=args.motion,
                            program_seed=args.program_seed, program=program_overrides(args))
    for line in stats.program:
        print(line)
    runs = ' '.join(f'{label}:{n}' for label, n in stats.label_runs)
    print(f'wrote {stats.path}: task {stats.task}, seed {stats.seed}, {stats.samples} samples, '
          f'{stats.sim_s:.1f} s simulated in {stats.wall_s:.1f} s '
          f'({stats.realtime_factor:.1f}x real time), fri_model {stats.fri_model}, '
          f'motion {stats.motion}')
    if stats.dropped_wrench_samples:
        print(f'dropped {stats.dropped_wrench_samples} non-finite wrench estimate(s) '
              '(no /fri/wrench message for those samples)')
    print(f'max contact force {stats.max_true_force_n:.1f} N; arm-slab contact in '
          f'{stats.arm_contact_samples} samples')
    print(f'labels (samples of {1000.0 / streams.base_rate_hz:g} ms, in order): {runs}')
    for index, expected, label, n, total in stats.mismatches:
        print(f'warning: waypoint {index} of the task expects cf {expected}, but its geometry '
              f'gave {label} in {n} of its {total} hold samples (the labels follow the '
              'geometry): check its gap_m/press_n/tilt_deg', file=sys.stderr)
    if stats.sequence_problem is not None:
        what = 'error' if stats.program else 'warning'
        print(f'{what}: the run is no valid run of the {"program" if stats.program else "task"}'
              f"'s CFs: {stats.sequence_problem} (the bag {stats.path} is kept)",
              file=sys.stderr)
        if stats.program:
            return 1
    return 0

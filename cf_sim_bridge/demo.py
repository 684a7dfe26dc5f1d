"""``cf-recognition demo``: the main job end to end, for real.

1. simulate a training run headless (PyBullet, faster than real time) into a rosbag2;
2. train the EM-GMM model from that bag;
3. start the simulator node (a new seed, real time), the recognizer node and the recorder
   as **separate processes talking over DDS**, and show the recognized CF live beside the
   ground truth on one status line;
4. stop every process, then print the live run's classification success rate (CSR), the
   offline evaluation of the recorded live bag, and where the bags, the model and the plots are.

Ctrl-C at any point stops every process it started; the bags stay readable (the recorder
closes its bag on SIGINT).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from cf_recognition.cli.argtypes import nonnegative_int, positive_float
from cf_recognition.errors import CFRecognitionError
from cf_recognition.io.cdr import stamp_ns
from cf_recognition.io.outputs import (
    atomic_file,
    check_leftover_partial,
    check_output_file,
    os_error_reason,
    remove_bag,
    starts_with,
)
from cf_recognition.names import (
    CF_OUTPUT,
    LABEL_TOPIC,
    OTHER,
    POSTERIOR_OUTPUT,
    RECOGNIZER_NODE,
    WRENCH_TOPIC,
)
from cf_recognition.ros.signals import StopOnSignal


class DemoError(CFRecognitionError):
    """The live part of the demo could not run (a node died, no sample arrived)."""


HELP = ('the main job end to end: simulate a training run, train, then run the simulator '
        'and recognizer nodes live over DDS and report the live CSR')

#: seconds to wait for the first live sample (DDS discovery across processes takes a few)
FIRST_SAMPLE_TIMEOUT_S = 45.0
#: the live run is over when the ground truth has been silent this long
END_OF_STREAM_S = 2.0
#: seconds a child gets to exit after SIGINT before it is terminated
STOP_TIMEOUT_S = 15.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--out', type=Path, default=Path('out/demo'),
                        help='folder for bags, model, plots and logs (default: %(default)s)')
    parser.add_argument('--train-task', default='A', help='task of the training run (default: A)')
    parser.add_argument('--train-seeds', type=nonnegative_int, nargs='+', default=[1, 6, 7],
                        metavar='SEED',
                        help='seeds of the training runs (default: 1 6 7, three '
                        'demonstrations; one, e.g. 1, as the paper)')
    parser.add_argument('--live-task', default='A', help='task of the live run (default: A)')
    parser.add_argument('--live-seed', type=nonnegative_int, default=2,
                        help='seed of the live run (a different run from the training one)')
    parser.add_argument('--live-seconds', type=positive_float, default=None,
                        help='stop the live run after this many seconds (default: the whole task)')
    parser.add_argument('--components', default='auto',
                        help="Gaussian components per CF: 'auto' (default, train's default: "
                             'chosen per CF by cross-validation across the training runs) or a '
                             "number (3 = the paper's)")
    parser.add_argument('--smoothing', choices=['none', 'hmm'], default='none',
                        help='temporal smoothing in the recognizer (default: %(default)s)')
    parser.add_argument('--quick', action='store_true',
                        help='short version for tests: task B for training and a 20 s live run')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG plots')


@dataclass
class LiveScore:
    """Live CSR bookkeeping: ground truth by the wrench stamp it came with, outputs by stamp."""

    truth_by_stamp: dict = field(default_factory=dict)
    current_truth: str | None = None
    current_output: str = '-'
    n_scored: int = 0
    n_correct: int = 0
    n_other: int = 0
    n_outputs: int = 0
    last_truth_wall: float | None = None
    first_truth_wall: float | None = None
    per_cf: dict = field(default_factory=dict)

    def on_truth(self, label: str, now: float) -> None:
        self.current_truth = label
        self.last_truth_wall = now
        if self.first_truth_wall is None:
            self.first_truth_wall = now

    def on_wrench(self, stamp_ns: int) -> None:
        if self.current_truth is not None:
            self.truth_by_stamp[stamp_ns] = self.current_truth

    def on_output(self, stamp_ns: int, winner: str) -> None:
        self.n_outputs += 1
        truth = self.truth_by_stamp.pop(stamp_ns, None)
        if truth is None:
            return
        if truth == OTHER:
            self.n_other += 1
            return
        self.n_scored += 1
        ok = winner == truth
        self.n_correct += ok
        hits, total = self.per_cf.get(truth, (0, 0))
        self.per_cf[truth] = (hits + ok, total + 1)

    @property
    def csr(self) -> float:
        return self.n_correct / self.n_scored if self.n_scored else float('nan')


def _winner(diagnostic_array) -> str | None:
    """The CF with the highest value in a recognizer posterior message."""
    best, best_value = None, float('-inf')
    for status in diagnostic_array.status:
        for kv in status.values:
            try:
                value = float(kv.value)
            except ValueError:
                continue
            if value > best_value:
                best, best_value = kv.key, value
    return best


class _Children:
    """The node processes the demo started, stopped in the reverse order of starting."""

    def __init__(self, log_dir: Path, env: dict):
        self.log_dir = log_dir
        self.env = env
        self.procs: list[tuple[str, subprocess.Popen, object]] = []
        self.pids: dict[str, int] = {}

    def start(self, name: str, module: str, params: dict) -> subprocess.Popen:
        cmd = [sys.executable, '-m', module, '--ros-args']
        for key, value in params.items():
            cmd += ['-p', f'{key}:={value}']
        log = open(self.log_dir / f'{name}.log', 'w')  # noqa: SIM115 (closed in stop_all)
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                start_new_session=True)
        self.procs.append((name, proc, log))
        self.pids[name] = proc.pid
        return proc

    def dead(self) -> list[str]:
        return [name for name, proc, _ in self.procs if proc.poll() is not None]

    def stop_all(self) -> dict[str, int]:
        """SIGINT each child (newest first), wait, escalate; returns the exit codes."""
        codes = {}
        # A second Ctrl-C must not leave children behind half-stopped: finish the shutdown.
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            self._stop_each(codes)
        finally:
            signal.signal(signal.SIGINT, previous)
        self.procs.clear()
        return codes

    def _stop_each(self, codes: dict) -> None:
        for name, proc, log in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    proc.terminate()
                    try:
                        proc.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.wait()
            codes[name] = proc.returncode
            log.close()


def _run_subcommand(module_name: str, argv: list[str]) -> int:
    """Run another ``cf-recognition`` subcommand in-process through its own argument parser."""
    import importlib

    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f'cf-recognition {module_name.rsplit(".", 1)[-1]}')
    module.add_arguments(parser)
    return int(module.run(parser.parse_args(argv)) or 0)


def object_options() -> list[str]:
    """train's options stating the part the simulated arm holds (the scene's cube, the tool
    frame at its centre): the simulator knows its part, so the demo trains the geometry
    recipe, as a lab that states its part's CAD would."""
    from cf_sim_bridge.scene import SceneConfig
    side = SceneConfig().cube_side_m
    return ['--object-sides', f'{side:g}', '--tool-to-object', '0,0,0,0,0,0,1']


def _step(text: str) -> None:
    print(f'\n== {text}', flush=True)


def _live(args, model: Path, live_bag: Path, logs: Path) -> tuple[LiveScore, dict, dict, bool]:
    """Run the three nodes and score them; returns (score, exit codes, pids, interrupted)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import String

    env = dict(os.environ)
    children = _Children(logs, env)
    score = LiveScore()
    context = rclpy.context.Context()
    # Ctrl-C sets a flag the loop polls (cf_recognition.ros.signals) so the children are
    # stopped in order; neither rclpy's handler nor a KeyboardInterrupt in its C calls.
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('cf_demo_monitor', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    clock = time.monotonic
    node.create_subscription(String, LABEL_TOPIC,
                             lambda m: score.on_truth(m.data, clock()), 100)
    node.create_subscription(WrenchStamped, WRENCH_TOPIC,
                             lambda m: score.on_wrench(stamp_ns(m.header.stamp)),
                             qos_profile_sensor_data)

    def on_posterior(msg) -> None:
        winner = _winner(msg)
        if winner is not None:
            score.on_output(stamp_ns(msg.header.stamp), winner)

    def on_output(msg) -> None:
        score.current_output = msg.data

    node.create_subscription(DiagnosticArray, f'{RECOGNIZER_NODE}/{POSTERIOR_OUTPUT}',
                             on_posterior, 100)
    node.create_subscription(String, f'{RECOGNIZER_NODE}/{CF_OUTPUT}', on_output, 100)

    codes: dict = {}
    interrupted = False
    tty = sys.stderr.isatty()
    with StopOnSignal((signal.SIGINT,)) as stop:
        try:
            children.start('recorder', 'cf_recognition.ros.recorder_node',
                           {'output_path': str(live_bag)})
            children.start('recognizer', 'cf_recognition.ros.recognizer_node',
                           {'model_path': str(model), 'smoothing': args.smoothing})
            # The simulator holds the task at its start until the recognizer, the recorder and this
            # monitor are matched on fri/wrench, so no sample is lost to discovery.
            children.start('lwr_sim', 'cf_sim_bridge.sim_node',
                           {'task': args.live_task, 'seed': args.live_seed,
                            'end_of_task': 'stop', 'wait_for_subscribers': 3,
                            'wait_timeout_s': FIRST_SAMPLE_TIMEOUT_S - 5})
            start = clock()
            last_print = 0.0
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.02)
                now = clock()
                dead = children.dead()
                if dead:
                    raise DemoError(f'{", ".join(dead)} exited early: see {logs}')
                if score.first_truth_wall is None:
                    if now - start > FIRST_SAMPLE_TIMEOUT_S:
                        raise DemoError(
                            f'no sample from the simulator within {FIRST_SAMPLE_TIMEOUT_S:.0f} s: '
                            f'see {logs} (DDS discovery: check ROS_DOMAIN_ID and '
                            'ROS_AUTOMATIC_DISCOVERY_RANGE)')
                    continue
                elapsed = now - score.first_truth_wall
                if now - score.last_truth_wall > END_OF_STREAM_S:
                    break
                if args.live_seconds is not None and elapsed > args.live_seconds:
                    break
                if now - last_print > (0.1 if tty else 5.0):
                    last_print = now
                    line = (f't={elapsed:6.1f} s  truth: {score.current_truth or "-":6s} '
                            f'recognized: {score.current_output:8s} '
                            f'CSR {100 * score.csr:5.1f}% over {score.n_scored} samples')
                    if tty:
                        print('\r' + line, end='', file=sys.stderr, flush=True)
                    else:
                        print(line, file=sys.stderr, flush=True)
            interrupted = stop.is_set()
        finally:
            if tty:
                print(file=sys.stderr)
            # Let outputs in flight arrive before the recognizer goes.
            end = clock()
            while clock() - end < 0.5:
                executor.spin_once(timeout_sec=0.05)
            codes = children.stop_all()
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
    return score, codes, children.pids, interrupted


def check_demo_folder(out: Path) -> None:
    """Before any work: what the demo replaces in ``out`` (its model and summary of an
    earlier run) must be of that kind; a file of another kind under those names is refused."""
    from cf_recognition.core.model_io import is_model_file

    if os.path.lexists(out) and not out.is_dir():
        raise DemoError(f'--out {out} exists and is not a folder: name a folder for the demo')
    if not out.is_dir():
        return
    check_output_file(out / 'model.npz', [], '--out', kind=is_model_file,
                      kind_name='a model file (an earlier demo\'s)')
    check_output_file(out / 'summary.json', [], '--out', kind=starts_with(b'{'),
                      kind_name='a demo summary')


def run(args: argparse.Namespace) -> int:
    from cf_sim_bridge.record import simulate_to_bag
    from cf_sim_bridge.tasks import load_task

    if args.quick:
        args.train_task, args.live_task = 'B', 'B'
        args.live_seconds = 20.0 if args.live_seconds is None else args.live_seconds
    out = args.out.resolve()
    logs, plots = out / 'logs', out / 'plots'
    check_demo_folder(out)
    try:
        for folder in (out, logs, plots):
            folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DemoError(f'--out {out} cannot be created: {os_error_reason(err)}') from err
    train_bags = [out / f'train_{args.train_task}_seed{seed}' for seed in args.train_seeds]
    if args.live_seed in args.train_seeds:
        raise DemoError(f'--live-seed {args.live_seed} is also a training seed: the live run '
                        'must be a run the model has not seen')
    live_bag = out / f'live_{args.live_task}_seed{args.live_seed}'
    model = out / 'model.npz'
    t0 = time.monotonic()

    seeds = ', '.join(str(seed) for seed in args.train_seeds)
    _step(f'1/4 simulating {len(train_bags)} training run(s) of task {args.train_task} '
          f'(seed {seeds}), headless')
    for seed, train_bag in zip(args.train_seeds, train_bags):
        # the demo's own bags of an earlier run are replaced; anything else there is refused
        simulate_to_bag(load_task(args.train_task), seed, train_bag, progress=True,
                        overwrite=True)

    _step('2/4 training the EM-GMM model')
    model.unlink(missing_ok=True)
    status = _run_subcommand('cf_recognition.cli.trainer',
                             [*map(str, train_bags), '--out', str(model),
                              '--components', str(args.components), *object_options()])
    if status:
        return status

    _step(f'3/4 live: simulator (task {args.live_task}, seed {args.live_seed}) -> DDS -> '
          'recognizer, recorded by the recorder')
    if os.path.lexists(live_bag):
        remove_bag(live_bag)           # only a rosbag2 directory (an earlier demo's)
    check_leftover_partial(live_bag.with_name(live_bag.name + '.partial'), live_bag.name,
                           overwrite=True)
    try:
        score, codes, pids, interrupted = _live(args, model, live_bag, logs)
    except DemoError as err:
        print(f'demo: {err}', file=sys.stderr)
        return 1

    _step('4/4 results')
    if interrupted:
        print('interrupted: every process was stopped; the live bag keeps what it recorded')
    if score.n_scored:
        print(f'live CSR: {100 * score.csr:.1f}% over {score.n_scored} samples '
              f'({score.n_other} transition samples labelled "other" not scored; '
              f'{score.n_outputs} recognizer outputs received)')
        for cf, (hits, total) in sorted(score.per_cf.items()):
            print(f'  {cf:6s} {100 * hits / total:5.1f}% of {total}')
        print('processes exited with: ' + ', '.join(f'{k}={v}' for k, v in codes.items()))
    summary = {
        'live_csr': score.csr if score.n_scored else None,
        'live_samples_scored': score.n_scored, 'live_outputs': score.n_outputs,
        'live_other': score.n_other,
        'live_per_cf': {cf: hits / total for cf, (hits, total) in score.per_cf.items()},
        'exit_codes': codes, 'pids': pids, 'interrupted': interrupted,
        'train_bags': [str(b) for b in train_bags], 'live_bag': str(live_bag), 'model': str(model),
    }
    with atomic_file(out / 'summary.json', '--out', 'w', encoding='utf-8') as fh:
        fh.write(json.dumps(summary, indent=2) + '\n')
    if live_bag.exists():
        eval_args = [str(model), str(live_bag)]
        if not args.no_plots:
            eval_args += ['--plots', str(plots)]
        _run_subcommand('cf_recognition.cli.evaluator', eval_args)
    if not args.no_plots:
        _run_subcommand('cf_sim_bridge.plot_run',
                        [str(train_bags[0]), '--out', str(plots / 'training_run.png')])
    print(f'\ntraining bag: {", ".join(map(str, train_bags))}\nlive bag:     {live_bag}\n'
          f'model:        {model}\n'
          f'plots:        {plots}\nlogs:         {logs}\nsummary:      {out / "summary.json"}\n'
          f'took {time.monotonic() - t0:.0f} s\n'
          'watch it live: run `make demo` (or the nodes) and, with ROS 2 sourced, '
          '`ros2 topic echo /recognizer/contact_formation` or `/recognizer/posterior`')
    if interrupted:
        return 130
    bad = {k: v for k, v in codes.items() if v not in (0, -signal.SIGINT, 130)}
    if bad:
        print(f'demo: processes did not exit cleanly: {bad}; see {logs}', file=sys.stderr)
        return 1
    return 0

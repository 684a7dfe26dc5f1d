#!/usr/bin/env python3
"""The recognizer fed by ``cf-recognition play``: decisions per paired sample, and agreement
with ``evaluate`` on the same bag.

Three processes over real DDS: ``cf-recognition play BAG --topics /fri/wrench /fri/pose
/sim/fixture_pose --wait-for-subscribers 1 --rate R`` (the stand's pose, latched, for a
fixture-relative model: ``train``'s default on simulated bags), the recognizer node (``python -m
cf_recognition.ros.recognizer_node``, smoothing off, rejection off) and this one, which
subscribes to ``recognizer/posterior`` (reliable, deep queue: one message per decision, its
header stamp the input's stamp). Per rate it prints:

- decisions: distinct input stamps with a decision / the bag's paired valid samples
  (``io.dataset.load_recording``, the recognizer's pair tolerance);
- agreement: the share of those decisions whose CF (the posterior's argmax) equals
  ``evaluate``'s prediction for the same stamp (``cli.evaluator.predict_dataset``);
- the recognizer's own count of processed samples, unpaired and invalid messages (its last
  ``/diagnostics`` report; invalid includes samples before the stand's pose arrived), which
  tells losses before it from losses after it;
- the wall time of the play and the messages it reports late.

    .venv/bin/python bench/bench_play.py [--bag BAG --model MODEL] [--rates 1 5] [--out DIR]

Without ``--bag``/``--model`` it simulates task A seed 110 (the bag) and seed 100 (the
training run) into ``--out`` (default: a temporary directory) and trains the model with
``train``'s defaults. Set ROS_DOMAIN_ID to a domain of your own (default: one from the pid).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 90))
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from cf_recognition.cli.evaluator import predict_dataset  # noqa: E402
from cf_recognition.core.model_io import load_model  # noqa: E402
from cf_recognition.io.dataset import load_recording  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402

PAIR_TOLERANCE_S = 0.0005     # the recognizer's default pair_tolerance_s
QUIET_S = 2.0                 # after play exits, wait this long without a decision


def _prepare(out: Path) -> tuple[Path, Path]:
    from cf_recognition.cli import main as cli_main
    from cf_sim_bridge.record import simulate_to_bag

    bags = {}
    for seed in (100, 110):
        bag = out / f'a{seed}'
        if not (bag / 'metadata.yaml').exists():
            simulate_to_bag('A', seed, bag, overwrite=True)
        bags[seed] = bag
    model = out / 'model_a100.npz'
    if not model.exists():
        assert cli_main(['train', str(bags[100]), '--out', str(model)]) == 0
    return bags[110], model


def _measure(bag: Path, model_path: Path, rate: float, log_dir: Path) -> dict:
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_play_listener', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    raws: list[bytes] = []
    last = [time.monotonic()]
    recognizer_counts: dict[str, str] = {}

    def on_posterior(raw: bytes) -> None:
        # Keep the bytes only (decoded after the run): a slow listener would lose messages
        # of the recognizer's reliable keep-last publisher and count them against it.
        raws.append(raw)
        last[0] = time.monotonic()

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if 'processed' in values and 'unpaired' in values:
                recognizer_counts.update(values)

    node.create_subscription(DiagnosticArray, '/recognizer/posterior', on_posterior,
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
                             raw=True)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 50)
    env = os.environ.copy()
    recognizer = subprocess.Popen(
        [sys.executable, '-m', 'cf_recognition.ros.recognizer_node', '--ros-args', '-p',
         f'model_path:={model_path}', '-p', 'qos_depth:=100'],
        stdout=(log_dir / f'recognizer_x{rate:g}.log').open('w'), stderr=subprocess.STDOUT,
        env=env)
    try:
        # Wait (bounded) for the recognizer's output to reach us before playing.
        deadline = time.monotonic() + 30
        while not node.count_publishers('/recognizer/posterior'):
            executor.spin_once(timeout_sec=0.1)
            if time.monotonic() > deadline or recognizer.poll() is not None:
                raise RuntimeError(f'recognizer not up: see {log_dir}')
        play_log = (log_dir / f'play_x{rate:g}.log').open('w')
        t0 = time.monotonic()
        player = subprocess.Popen(
            [sys.executable, '-m', 'cf_recognition.cli', 'play', str(bag), '--topics',
             '/fri/wrench', '/fri/pose', '/sim/fixture_pose', '--wait-for-subscribers', '1',
             '--rate', str(rate),
             '--no-progress'], stdout=play_log, stderr=subprocess.STDOUT, env=env)
        while player.poll() is None or time.monotonic() - last[0] < QUIET_S:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - t0 > 600:
                player.kill()
                raise RuntimeError('play did not finish within 600 s')
        wall_s = time.monotonic() - t0
        # one more diagnostics report after the last decision (bounded)
        seen = recognizer_counts.get('processed')
        deadline = time.monotonic() + 5
        while recognizer_counts.get('processed') == seen and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
    finally:
        recognizer.terminate()
        recognizer.wait(timeout=10)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    from rclpy.serialization import deserialize_message

    decisions: dict[int, str] = {}
    for raw in raws:
        msg = deserialize_message(raw, DiagnosticArray)
        values = {kv.key: float(kv.value) for kv in msg.status[0].values}
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        decisions[stamp] = max(values, key=values.get)
    summary = (log_dir / f'play_x{rate:g}.log').read_text()
    return {'decisions': decisions, 'wall_s': wall_s, 'play_summary': summary,
            'player_status': player.returncode, 'recognizer': recognizer_counts}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--bag', type=Path)
    parser.add_argument('--model', type=Path)
    parser.add_argument('--rates', type=float, nargs='+', default=[1.0, 5.0])
    parser.add_argument('--out', type=Path, default=None)
    docs.add_docs_argument(parser, 'benchmarks')
    args = parser.parse_args()
    printed_out = docs.capture_stdout() if args.docs else None
    out = args.out or Path(tempfile.mkdtemp(prefix='bench_play_'))
    out.mkdir(parents=True, exist_ok=True)
    if (args.bag is None) != (args.model is None):
        parser.error('give both --bag and --model, or neither')
    bag, model_path = (args.bag, args.model) if args.bag else _prepare(out)
    model = load_model(model_path)
    recording, _ = load_recording(bag, pair_tolerance_s=PAIR_TOLERANCE_S)
    predicted, _ = predict_dataset(model, recording)
    expected = dict(zip(recording.stamps_ns.tolist(), predicted.tolist()))
    print(f'bag {bag}: {len(expected)} paired samples; model {model.model_id}; ROS_DOMAIN_ID '
          f'{os.environ["ROS_DOMAIN_ID"]}')
    print(f'{"rate":>5} {"decisions":>10} {"of paired":>10} {"agree with evaluate":>20} '
          f'{"disagree":>8} {"recognizer processed":>20} {"unpaired":>8} {"invalid":>7} '
          f'{"wall s":>7}  play summary')
    for rate in args.rates:
        result = _measure(bag, model_path, rate, out)
        got = result['decisions']
        common = [s for s in got if s in expected]
        agree = sum(got[s] == expected[s] for s in common)
        first = result['play_summary'].strip().splitlines()[0] if result['play_summary'] else ''
        print(f'{rate:>5g} {len(common):>10d} {100 * len(common) / len(expected):>9.2f}% '
              f'{100 * agree / max(len(common), 1):>19.3f}% {len(common) - agree:>8d} '
              f'{result["recognizer"].get("processed", "?"):>20} '
              f'{result["recognizer"].get("unpaired", "?"):>8} '
              f'{result["recognizer"].get("invalid", "?"):>7} '
              f'{result["wall_s"]:>7.1f}  {first}', flush=True)
    print(f'logs in {out}')
    if printed_out is not None:
        rates = None if args.rates == [1.0, 5.0] else 'rates-' + '-'.join(
            f'{r:g}' for r in args.rates)
        name = docs.section_name('bench-play', None if args.bag is None else 'bag', rates)
        docs.write_section('benchmarks', name,
                           'Playing a bag into the live node (`bench/bench_play.py`)',
                           docs.fenced(printed_out.getvalue()))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

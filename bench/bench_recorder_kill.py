"""SIGKILL the recorder at random moments of a live simulator run; count what reindex recovers.

Processes (real DDS on one ROS domain): the simulator node (``lwr_sim``, 100 Hz, task A,
looping), this script's witness node subscribed to ``fri/wrench`` and ``fri/pose``, and a
recorder started afresh for each kill. After the recorder's subscription is matched, the
script waits a random time, SIGKILLs it, runs ``reindex`` on ``<out>.partial`` and compares:

- expected: wrench and pose messages the witness received more than 1 s before the kill and
  not before the first message of the rebuilt bag (discovery between the simulator and a new
  recorder takes a variable time under load; if the bag is empty, from the time of the
  recorder's log line "first message on /fri/wrench", and nothing if it never logged one);
- recovered: those of them present (by stamp) in the rebuilt bag.

The recorder subscribes every topic reliably here (``sensor_topics`` names none of them), as
the witness does, so a message the witness got was delivered to the recorder too.

Run: ``nice .venv/bin/python bench/bench_recorder_kill.py --kills 20`` (ROS_DOMAIN_ID from the
environment; about 10 s per kill on a loaded 2-core machine).
"""
from __future__ import annotations

import argparse
import math
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader

from cf_recognition.io.bagio import TYPESTORE
from cf_recognition.io.reindex import reindex

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


class Witness:
    """Receive times (monotonic s) of every wrench and pose message, by stamp."""

    def __init__(self, node):
        self.node = node
        self.lock = threading.Lock()
        self.received: dict[str, dict[int, float]] = {'/fri/wrench': {}, '/fri/pose': {}}
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(WrenchStamped, 'fri/wrench',
                                 lambda m: self._on('/fri/wrench', m), qos)
        node.create_subscription(PoseStamped, 'fri/pose', lambda m: self._on('/fri/pose', m), qos)

    def _on(self, topic: str, msg) -> None:
        now = time.monotonic()
        with self.lock:
            self.received[topic][_stamp_ns(msg.header)] = now

    def window(self, start_s: float, end_s: float) -> dict[str, set[int]]:
        with self.lock:
            return {t: {s for s, r in rec.items() if start_s <= r < end_s}
                    for t, rec in self.received.items()}


def _bag_stamps(bag: Path) -> dict[str, set[int]]:
    out: dict[str, set[int]] = {'/fri/wrench': set(), '/fri/pose': set()}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic in out]
        for conn, _, raw in reader.messages(connections=conns):
            out[conn.topic].add(_stamp_ns(reader.deserialize(raw, conn.msgtype).header))
    return out


def _first_message_s(log: Path, topic: str) -> float:
    """Monotonic time of the recorder's first message on ``topic``, from its log (inf: none)."""
    wall_minus_mono = time.time() - time.monotonic()
    found = re.search(r'\[INFO\] \[(\d+\.\d+)\] \[recorder\]: first message on '
                      + re.escape(topic) + r'\b', log.read_text())
    return float(found.group(1)) - wall_minus_mono if found else math.inf


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--kills', type=int, default=20)
    parser.add_argument('--seed', type=int, default=1515, help='seed of the kill times')
    parser.add_argument('--min-s', type=float, default=1.5, help='earliest kill after match')
    parser.add_argument('--max-s', type=float, default=8.0, help='latest kill after match')
    parser.add_argument('--storage', default='mcap', choices=['mcap', 'sqlite3'])
    docs.add_docs_argument(parser, 'benchmarks')
    args = parser.parse_args()
    printed_out = docs.capture_stdout() if args.docs else None
    rng = np.random.default_rng(args.seed)
    work = Path(tempfile.mkdtemp(prefix='cf_kill_bench_'))
    env = os.environ.copy()
    sim = subprocess.Popen([sys.executable, '-m', 'cf_sim_bridge.sim_node', '--ros-args',
                            '-p', 'task:=A', '-p', 'seed:=1515', '-p', 'end_of_task:=loop'],
                           stdout=(work / 'sim.log').open('w'), stderr=subprocess.STDOUT,
                           env=env)
    rclpy.init()
    node = rclpy.create_node('kill_bench_witness')
    witness = Witness(node)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    rows = []
    try:
        deadline = time.monotonic() + 120
        while not witness.received['/fri/wrench']:
            if time.monotonic() > deadline or sim.poll() is not None:
                raise SystemExit(f'the simulator did not start: see {work / "sim.log"}')
            time.sleep(0.1)
        for k in range(args.kills):
            out = work / f'kill{k:02d}'
            rec = subprocess.Popen(
                [sys.executable, '-m', 'cf_recognition.ros.recorder_node', '--ros-args',
                 '-p', f'output_path:={out}', '-p', f'storage:={args.storage}',
                 '-p', 'sensor_topics:=[none]'],
                stdout=(work / f'rec{k:02d}.log').open('w'), stderr=subprocess.STDOUT, env=env)
            deadline = time.monotonic() + 60
            while node.count_subscribers('fri/wrench') < 2:
                if time.monotonic() > deadline or rec.poll() is not None:
                    raise SystemExit(f'recorder {k} did not subscribe: {work}/rec{k:02d}.log')
                time.sleep(0.02)
            matched_s = time.monotonic()
            delay_s = float(rng.uniform(args.min_s, args.max_s))
            time.sleep(max(0.0, matched_s + delay_s - time.monotonic()))
            kill_s = time.monotonic()
            rec.send_signal(signal.SIGKILL)
            rec.wait()
            try:
                bag, found = reindex(work / f'kill{k:02d}.partial')
                stamps = _bag_stamps(bag)
            except Exception as err:  # noqa: BLE001 - a bench reports every failure
                print(f'kill {k}: reindex failed: {err}', file=sys.stderr)
                stamps = {t: set() for t in witness.received}
            # Per topic (the recorder's two subscriptions are matched independently): from the
            # first message of that topic in the rebuilt bag, or its "first message" log line.
            expected, late = {}, {}
            for topic, got in stamps.items():
                with witness.lock:
                    start_s = witness.received[topic].get(min(got)) if got else None
                if start_s is None:
                    start_s = _first_message_s(work / f'rec{k:02d}.log', topic)
                expected[topic] = witness.window(start_s, kill_s - 1.0)[topic]
                late[topic] = witness.window(max(start_s, kill_s - 1.0), kill_s)[topic]
            n_exp = sum(len(v) for v in expected.values())
            n_rec = sum(len(expected[t] & stamps[t]) for t in expected)
            n_late = sum(len(late[t] & stamps[t]) for t in late)
            n_late_all = sum(len(v) for v in late.values())
            rows.append((k, delay_s, n_exp, n_rec, n_late, n_late_all))
            print(f'kill {k:2d} at {delay_s:5.2f} s: received >1 s before kill {n_exp:5d}, '
                  f'recovered {n_rec:5d} ({n_exp - n_rec} lost); of the last 1 s: '
                  f'{n_late}/{n_late_all}', flush=True)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        sim.send_signal(signal.SIGINT)
        try:
            sim.wait(timeout=20)
        except subprocess.TimeoutExpired:
            sim.kill()
    if not rows:
        return 1
    lost = [r[2] - r[3] for r in rows]
    frac = [r[3] / r[2] for r in rows if r[2]] or [math.nan]
    late = [r[4] / r[5] for r in rows if r[5]] or [math.nan]
    print(f'\n{len(rows)} kills ({args.storage}), kill {args.min_s:g}-{args.max_s:g} s after '
          f'the recorder matched; messages = wrench + pose')
    print('| | received > 1 s before kill | recovered | lost | recovered % |')
    print('|---|---:|---:|---:|---:|')
    print(f'| total | {sum(r[2] for r in rows)} | {sum(r[3] for r in rows)} | {sum(lost)} | '
          f'{100 * sum(r[3] for r in rows) / max(1, sum(r[2] for r in rows)):.2f} |')
    print(f'| median per kill | {statistics.median(r[2] for r in rows):g} | '
          f'{statistics.median(r[3] for r in rows):g} | {statistics.median(lost):g} | '
          f'{100 * statistics.median(frac):.2f} |')
    print(f'| worst kill | | | {max(lost)} | {100 * min(frac):.2f} |')
    print(f'messages of the last second before the kill also recovered: median '
          f'{100 * statistics.median(late):.1f} %, worst {100 * min(late):.1f} %')
    print(f'(files in {work})')
    if printed_out is not None:
        name = docs.section_name('bench-recorder-kill',
                                 None if args.storage == 'mcap' else args.storage)
        docs.write_section('benchmarks', name, 'Killed recorder (`bench/bench_recorder_kill.py`)',
                           docs.printed(printed_out.getvalue()))
    return 0 if sum(lost) == 0 else 1


if __name__ == '__main__':
    raise SystemExit(main())

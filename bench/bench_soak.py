"""Soak: the recognizer at 1 kHz for 20 minutes beside the relay floor; RSS curve and loss.

    nice .venv/bin/python bench/bench_soak.py [--minutes 20] [--rate 1000] [--model MODEL]

One source (this process) publishes fri/pose then fri/wrench (one stamp, FRI-like) at
``--rate``; the recognizer and the relay of ``bench_recognizer.py`` (the floor: it
republishes each wrench, no work) run at the same time as separate processes on the same
input, so machine load hits both alike. This process also counts their answers
(recognizer/contact_formation, relay/wrench). Every ``--every-s`` it prints elapsed time,
RSS (VmRSS) of both processes, and samples sent / answered by each. At the end: RSS growth of
the recognizer from the first sample after warm-up (1 min) to the last, and the loss of each.
"""
from __future__ import annotations

import argparse
import os
import signal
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
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import String

from cf_recognition.ros.ros_convert import pose_stamped, wrench_stamped

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402

HERE = Path(__file__).resolve().parent


def rss_mb(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def _row(row: tuple) -> str:
    minute, rss_rec, rss_relay, sent, cf, relay = row
    return f'| {minute:.1f} | {rss_rec:.2f} | {rss_relay:.2f} | {sent} | {cf} | {relay} |'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--minutes', type=float, default=20.0)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--every-s', type=float, default=60.0)
    parser.add_argument('--model', type=Path, default=None)
    docs.add_docs_argument(parser, 'benchmarks')
    args = parser.parse_args()
    printed_out = docs.capture_stdout() if args.docs else None
    sys.path.insert(0, str(HERE))
    from bench_recognizer import synthetic_model
    work = Path(tempfile.mkdtemp(prefix='cf_soak_'))
    model = args.model or synthetic_model(work / 'model.npz')
    env = os.environ.copy()
    recognizer = subprocess.Popen(
        [sys.executable, '-m', 'cf_recognition.ros.recognizer_node', '--ros-args', '-p',
         f'model_path:={model}', '-p', 'publish_values:=false', '--log-level', 'warn'],
        env=env)
    relay = subprocess.Popen([sys.executable, str(HERE / 'bench_recognizer.py'), '--relay'],
                             env=env)
    rclpy.init()
    node = rclpy.create_node('soak_source')
    counts = {'cf': 0, 'relay': 0}

    def count(key):
        def on(_buf):
            counts[key] += 1
        return on
    node.create_subscription(String, 'recognizer/contact_formation', count('cf'), 1000,
                             raw=True)
    node.create_subscription(WrenchStamped, 'relay/wrench', count('relay'), 1000, raw=True)
    wrench_pub = node.create_publisher(WrenchStamped, 'fri/wrench', qos_profile_sensor_data)
    pose_pub = node.create_publisher(PoseStamped, 'fri/pose', qos_profile_sensor_data)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    deadline = time.monotonic() + 60
    while (wrench_pub.get_subscription_count() < 2 or node.count_publishers(
            'recognizer/contact_formation') < 1) and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)
    rng = np.random.default_rng(1508)
    forces = rng.normal([3.0, -3.0, -9.0], 2.0, (4096, 3))
    w = wrench_stamped(0, [1.0, -1.0, -3.0, 0.1, 0.0, 0.0])
    p = pose_stamped(0, [0.75, 0.45, 0.3], [1.0, 0.0, 0.0, 0.0])
    period_ns = int(1e9 / args.rate)
    stamp0 = 1_900_000_000_000_000_000
    sent = 0
    t0 = time.monotonic_ns()
    end_ns = t0 + int(args.minutes * 60e9)
    next_report = t0
    rows = []
    print('| minute | recognizer RSS MB | relay RSS MB | sent | recognizer answered | '
          'relay answered |', flush=True)
    print('|---:|---:|---:|---:|---:|---:|', flush=True)
    try:
        while True:
            now = time.monotonic_ns()
            if now >= next_report:
                rows.append(((now - t0) / 60e9, rss_mb(recognizer.pid), rss_mb(relay.pid), sent,
                             counts['cf'], counts['relay']))
                print(_row(rows[-1]), flush=True)
                next_report += int(args.every_s * 1e9)
            if now >= end_ns:
                break
            target = t0 + sent * period_ns
            if target > now:
                time.sleep((target - now) * 1e-9)
            stamp_ns = stamp0 + sent * period_ns
            w.header.stamp.sec, w.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            p.header.stamp = w.header.stamp
            w.wrench.force.x, w.wrench.force.y, w.wrench.force.z = forces[sent % 4096]
            pose_pub.publish(p)
            wrench_pub.publish(w)
            sent += 1
        time.sleep(2.0)
        rows.append(((time.monotonic_ns() - t0) / 60e9, rss_mb(recognizer.pid),
                     rss_mb(relay.pid), sent, counts['cf'], counts['relay']))
        print(_row(rows[-1]), flush=True)
    finally:
        for child in (recognizer, relay):
            child.send_signal(signal.SIGINT)
            try:
                child.wait(timeout=20)
            except subprocess.TimeoutExpired:
                child.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    warm = next((r for r in rows if r[0] >= 1.0), rows[0])
    last = rows[-1]
    print(f'\n{args.minutes:g} min at {args.rate:g} Hz, load average {os.getloadavg()[0]:.2f}: '
          f'recognizer RSS {warm[1]:.2f} MB at {warm[0]:.1f} min -> {last[1]:.2f} MB '
          f'(growth {last[1] - warm[1]:+.2f} MB; target <= 5 MB), '
          f'max {max(r[1] for r in rows):.2f} MB; '
          f'relay {warm[2]:.2f} -> {last[2]:.2f} MB')
    print(f'lost: recognizer {sent - counts["cf"]} of {sent} '
          f'({100.0 * (sent - counts["cf"]) / max(sent, 1):.3f} %), relay floor '
          f'{sent - counts["relay"]} ({100.0 * (sent - counts["relay"]) / max(sent, 1):.3f} %)')
    if printed_out is not None:
        name = docs.section_name('bench-soak', None if args.rate == 1000.0 else f'{args.rate:g}hz',
                                 None if args.model is None else 'model')
        docs.write_section('benchmarks', name, 'Soak (`bench/bench_soak.py`)',
                           docs.printed(printed_out.getvalue()))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

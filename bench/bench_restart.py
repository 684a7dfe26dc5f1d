"""Restart timings of the recognizer: a killed recognizer started again, a driver restarted.

    nice .venv/bin/python bench/bench_restart.py [--cycles 5]

This script is the driver: it publishes FRI-like wrench and pose (one stamp, 100 Hz; values
from a short simulated run, the recognizer's model trained on another seed of it) and
subscribes ``recognizer/contact_formation``. Measured, over ``--cycles`` cycles each:

- recognizer restart: SIGKILL the recognizer, start it again; time from the new process's
  start (Popen) to its first output;
- driver restart: the driver's stamps jump back by 100 s with no pause (a driver or simulator
  restarted at once, its clock or sim time starting over); time from the first message with
  the earlier stamps to the first output carrying one (matched by the ~/log_likelihoods
  stamp).

Printed: every cycle, then median and worst. ROS_DOMAIN_ID from the environment.
"""
from __future__ import annotations

import argparse
import os
import signal
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import String

from cf_recognition.io.dataset import load_dataset
from cf_recognition.ros.ros_convert import pose_stamped, wrench_stamped

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402

PERIOD_NS = 10_000_000


def cli(*argv: str) -> None:
    subprocess.run([sys.executable, '-m', 'cf_recognition.cli', *argv], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


class Driver:
    """Publishes samples at 100 Hz from a thread; stamps from ``base_ns`` (changeable)."""

    def __init__(self, node, samples) -> None:
        self.wrench_pub = node.create_publisher(WrenchStamped, 'fri/wrench',
                                                qos_profile_sensor_data)
        self.pose_pub = node.create_publisher(PoseStamped, 'fri/pose', qos_profile_sensor_data)
        self.samples = samples
        self.base_ns = 1_800_000_000_000_000_000
        self.k = 0
        self.jumped_at: tuple[float, int] | None = None   # (monotonic s, first earlier stamp)
        self._jumping = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def jump_back(self, by_ns: int) -> None:
        with self._lock:
            self.base_ns -= by_ns
            self.jumped_at = None
            self._jumping = True

    def _run(self) -> None:
        wrench, position, quaternion = self.samples
        t0 = time.monotonic()
        n = 0
        while not self._stop.is_set():
            n += 1
            time.sleep(max(0.0, t0 + n * PERIOD_NS * 1e-9 - time.monotonic()))
            with self._lock:
                stamp = self.base_ns + self.k * PERIOD_NS
                i = self.k % len(wrench)
                self.k += 1
                if self._jumping:
                    self.jumped_at = (time.monotonic(), stamp)
                    self._jumping = False
            self.pose_pub.publish(pose_stamped(stamp, position[i], quaternion[i], 'base'))
            self.wrench_pub.publish(wrench_stamped(stamp, wrench[i], 'tool'))

    def stop(self) -> None:
        self._stop.set()
        self.thread.join()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--cycles', type=int, default=5)
    docs.add_docs_argument(parser, 'benchmarks')
    args = parser.parse_args()
    printed_out = docs.capture_stdout() if args.docs else None
    work = Path(tempfile.mkdtemp(prefix='cf_restart_'))
    cli('simulate', '--task', 'short', '--seed', '1516', '--out', str(work / 'train'),
        '--no-progress')
    cli('simulate', '--task', 'short', '--seed', '1517', '--out', str(work / 'drive'),
        '--no-progress')
    # base-frame pose features (the paper's): this driver publishes no fixture pose
    cli('train', str(work / 'train'), '--out', str(work / 'model.npz'), '--pose-frame', 'base')
    data = load_dataset(work / 'drive')
    rclpy.init()
    node = rclpy.create_node('restart_bench_driver')
    outputs: list[float] = []
    ll_stamps: list[tuple[float, int]] = []
    node.create_subscription(String, 'recognizer/contact_formation',
                             lambda _m: outputs.append(time.monotonic()), 100)

    def on_ll(buf: bytes) -> None:
        sec, nanosec = struct.unpack_from('<iI', buf, 4)
        ll_stamps.append((time.monotonic(), sec * 1_000_000_000 + nanosec))
    node.create_subscription(DiagnosticArray, 'recognizer/log_likelihoods', on_ll, 100,
                             raw=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    driver = Driver(node, (data.wrench, data.position, data.quaternion))
    driver.thread.start()
    command = [sys.executable, '-m', 'cf_recognition.ros.recognizer_node', '--ros-args',
               '-p', f'model_path:={work / "model.npz"}', '--log-level', 'warn']
    env = os.environ.copy()

    def wait(predicate, timeout_s: float = 60.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.002)
        return True

    start_s, jump_s = [], []
    proc = None
    try:
        for cycle in range(args.cycles):
            if proc is not None:
                proc.send_signal(signal.SIGKILL)
                proc.wait()
            n_before = len(outputs)
            t0 = time.monotonic()
            proc = subprocess.Popen(command, env=env, stderr=subprocess.DEVNULL)
            if not wait(lambda: len(outputs) > n_before):
                print(f'cycle {cycle}: no output within 60 s of the start', flush=True)
                continue
            start_s.append(outputs[n_before] - t0)
            time.sleep(1.0)
            ll_stamps.clear()
            driver.jump_back(100 * 10 ** 9)
            assert wait(lambda: driver.jumped_at is not None, 5.0)
            jumped_s, first_stamp = driver.jumped_at

            def resumed_at():
                # the first output stamped by the restarted clock (old stamps are >= 100 s on)
                return next((t for t, s in list(ll_stamps)
                             if first_stamp <= s < first_stamp + 50 * 10 ** 9), None)
            if not wait(lambda: resumed_at() is not None, 10.0):
                print(f'cycle {cycle}: no output after the stamps jumped back', flush=True)
                continue
            resumed = resumed_at()
            jump_s.append(resumed - jumped_s)
            print(f'cycle {cycle}: first output {start_s[-1]:.2f} s after the recognizer '
                  f'started; resumed {jump_s[-1]:.3f} s after the stamps jumped back',
                  flush=True)
    finally:
        if proc is not None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        driver.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    load = os.getloadavg()[0]
    print(f'\n{args.cycles} cycles, 2 cores, load average {load:.2f}')
    print('| | median s | worst s | target s |')
    print('|---|---:|---:|---:|')
    if start_s:
        print(f'| recognizer killed and started: first output after start | '
              f'{statistics.median(start_s):.2f} | {max(start_s):.2f} | 3 |')
    if jump_s:
        print(f'| driver restarted (stamps 100 s back, no pause): output resumes after | '
              f'{statistics.median(jump_s):.3f} | {max(jump_s):.3f} | 1 |')
    if printed_out is not None:
        docs.write_section('benchmarks', docs.section_name('bench-restart'),
                           'Restarts (`bench/bench_restart.py`)',
                           docs.printed(printed_out.getvalue()))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

"""Start and stop the recognizer many times; catch a crash at shutdown with faulthandler.

    nice .venv/bin/python bench/hunt_shutdown_crash.py MODEL.npz [--cycles 450]

Each cycle starts ``python -X faulthandler -m cf_recognition.ros.recognizer_node`` with the
model under a node name of its own (``hunt_<cycle>``), waits until that node has published
on /diagnostics (it is up and spinning), sends SIGINT and
waits for it to exit. A negative exit status (a signal: -11 is SIGSEGV) is a crash: its
stderr, which holds faulthandler's Python traceback of every thread, is kept in the work
folder. Printed: cycles, crashes by signal, and where each crash's traceback points.
"""
from __future__ import annotations

import argparse
import collections
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('model', type=Path)
    parser.add_argument('--cycles', type=int, default=450)
    docs.add_docs_argument(parser, 'benchmarks')
    args = parser.parse_args()
    printed_out = docs.capture_stdout() if args.docs else None
    work = Path(tempfile.mkdtemp(prefix='cf_shutdown_hunt_'))
    rclpy.init()
    node = rclpy.create_node('shutdown_hunt')
    seen = []
    node.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda m: seen.append(m.status[0].name if m.status else ''), 10)
    command = [sys.executable, '-X', 'faulthandler', '-m', 'cf_recognition.ros.recognizer_node',
               '--ros-args', '-p', f'model_path:={args.model}', '-p',
               'diagnostics_period_s:=0.1', '--log-level', 'warn']
    up = []
    crashes: collections.Counter = collections.Counter()
    where: list[str] = []
    t_start = time.monotonic()
    for cycle in range(args.cycles):
        seen.clear()
        err = work / f'cycle{cycle:04d}.stderr'
        name = f'hunt_{cycle}'
        with err.open('w') as stream:
            proc = subprocess.Popen(command + ['-r', f'__node:={name}'], stderr=stream,
                                    env=os.environ.copy())
            deadline = time.monotonic() + 60
            while not any(s.startswith(f'/{name}:') for s in seen) and \
                    time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.05)
                if proc.poll() is not None:
                    break
            up.append(any(s.startswith(f'/{name}:') for s in seen))
            proc.send_signal(signal.SIGINT)
            try:
                status = proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                status = 'hung'
        if (cycle + 1) % 50 == 0:
            print(f'{cycle + 1} cycles, {sum(crashes.values())} crash(es), '
                  f'{time.monotonic() - t_start:.0f} s', flush=True)
        if status == 0:
            err.unlink()
            continue
        crashes[status] += 1
        text = err.read_text(errors='replace')
        frames = [line.strip() for line in text.splitlines() if line.strip().startswith('File')]
        where.append(f'cycle {cycle}: status {status}: ' + (frames[0] if frames else
                                                            text.strip()[-200:]))
        print(where[-1], flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    print(f'{args.cycles} start/stop cycles in {time.monotonic() - t_start:.0f} s: '
          f'{sum(crashes.values())} non-zero exit(s) {dict(crashes)}; {up.count(False)} never '
          f'came up; stderr of each in {work}')
    if printed_out is not None:
        docs.write_section('benchmarks', docs.section_name('hunt-shutdown-crash'),
                           'Start/stop cycles (`bench/hunt_shutdown_crash.py`)',
                           docs.fenced(printed_out.getvalue()))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

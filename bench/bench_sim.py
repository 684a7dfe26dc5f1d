#!/usr/bin/env python3
"""The simulator's speed beside its physics floor: headless real-time factors, and the live node.

1. Headless: simulated time / wall time and / CPU time of whole runs (median over runs with
   different seeds), side by side: the default (control at 500 Hz, each torque held for two
   1 kHz physics steps, the joint-torque FRI model), the same with the ideal FRI model (the
   estimator's cost), control at 1 kHz, and ``simulate_to_bag`` (sim + mcap). Beside each:
   the physics floor (the peer), a plain PyBullet loop run in the same minutes for the same
   simulated time: pybullet_data's 7-joint iiwa and a small cube resting on a plane, stepped
   at 1 kHz, with joint states, ``calculateJacobian`` and torque commands at 500 Hz
   (``physics_floor``); and the ratio CPU factor / floor CPU factor. CPU time, not wall: on
   a shared machine the wall-clock figures fall with the load, these much less.
2. Live: the ``lwr_sim`` node in its own process (unique ROS domain, discovery on localhost)
   at ``--live-wrench-hz`` / ``--live-pose-hz`` with the joint-torque model, and beside it
   the recognizer (``pairing: hold``, bench_recognizer's synthetic 7-CF model) unless
   ``--no-recognizer``; a subscriber in this process counts ``fri/wrench`` and the
   recognizer's answers over the window: achieved rate against the nominal, the share of
   samples answered, the node's own /diagnostics (rate, ``behind_s``), stamps off the
   simulated time grid, inter-arrival times, and each process's CPU share of one core.

Usage: bench/bench_sim.py [--task A] [--runs 3] [--live-s 20] [--quick] [--no-live]
       [--live-wrench-hz 1000] [--live-pose-hz 250] [--no-recognizer] [--docs]
"""
from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cf_sim_bridge.record import simulate_to_bag
from cf_sim_bridge.sim import LwrCornerSim

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_page import markdown_table, write_section  # noqa: E402

CLK_TCK = os.sysconf('SC_CLK_TCK')
#: the section of docs/benchmarks.md that --docs writes
TITLE = 'Simulation speed (`bench/bench_sim.py`)'

#: CPU-time real-time factors of the headless runs (sim time / this process's CPU time), per
#: setting: on a shared machine the wall-clock figure falls with the load, this one much less
CPU_RATIOS: dict[str, list[float]] = {}
#: simulated time of each run, per setting (the floor runs the same)
SIM_S: dict[str, list[float]] = {}


def headless_ratio(task: str, seed: int, control_hz: float, fri_model: str | None = None,
                   label: str = '', sample_hz: float = 100.0) -> float:
    t0, c0 = time.perf_counter(), time.process_time()
    with LwrCornerSim(task, seed, control_hz=control_hz, fri_model=fri_model,
                      sample_hz=sample_hz) as sim:
        while sim.step_sample() is not None:
            pass
        sim_s = sim.time_s
    CPU_RATIOS.setdefault(label, []).append(sim_s / (time.process_time() - c0))
    SIM_S.setdefault(label, []).append(sim_s)
    return sim_s / (time.perf_counter() - t0)


def physics_floor(sim_s: float, control_hz: float = 500.0) -> float:
    """CPU-time real-time factor of the plain PyBullet loop of the module docstring: the
    iiwa of pybullet_data (7 joints, fixed base, velocity motors released) and a small cube
    resting on a plane, stepped at 1 kHz for ``sim_s``; at ``control_hz`` the joint states
    are read, ``calculateJacobian`` evaluated at the flange and joint PD torques sent."""
    import pybullet as pb
    import pybullet_data
    c0 = time.process_time()
    c = pb.connect(pb.DIRECT)
    try:
        data = pybullet_data.getDataPath()
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(1e-3, physicsClientId=c)
        pb.loadURDF(f'{data}/plane.urdf', physicsClientId=c)
        pb.loadURDF(f'{data}/cube_small.urdf', [0.6, 0.4, 0.025], physicsClientId=c)
        robot = pb.loadURDF(f'{data}/kuka_iiwa/model.urdf', [0, 0, 0], useFixedBase=True,
                            physicsClientId=c)
        joints = list(range(pb.getNumJoints(robot, physicsClientId=c)))
        q0 = [0.4, 0.8, 0.0, -1.2, 0.0, 0.9, 0.0]
        for j, qj in zip(joints, q0):
            pb.resetJointState(robot, j, qj, 0.0, physicsClientId=c)
        pb.setJointMotorControlArray(robot, joints, pb.VELOCITY_CONTROL, forces=[0.0] * 7,
                                     physicsClientId=c)
        zeros = [0.0] * 7
        per_control = int(round(1000.0 / control_hz))
        for _ in range(int(round(sim_s * control_hz))):
            states = pb.getJointStates(robot, joints, physicsClientId=c)
            q = [s[0] for s in states]
            pb.calculateJacobian(robot, 6, [0.0, 0.0, 0.0], q, zeros, zeros,
                                 physicsClientId=c)
            tau = [300.0 * (a - s[0]) - 20.0 * s[1] for a, s in zip(q0, states)]
            pb.setJointMotorControlArray(robot, joints, pb.TORQUE_CONTROL, forces=tau,
                                         physicsClientId=c)
            for _ in range(per_control):
                pb.stepSimulation(physicsClientId=c)
    finally:
        pb.disconnect(c)
    return sim_s / (time.process_time() - c0)


def bag_ratio(task: str, seed: int, label: str = '') -> float:
    c0 = time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        stats = simulate_to_bag(task, seed, Path(tmp) / 'run')
    CPU_RATIOS.setdefault(label, []).append(stats.sim_s / (time.process_time() - c0))
    return stats.realtime_factor


def cpu_ticks(pid: int) -> int:
    """utime + stime of a process in clock ticks (fields 14 and 15 of /proc/<pid>/stat)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return int(fields[11]) + int(fields[12])


def live(seconds: float, task: str, wrench_hz: float, pose_hz: float,
         recognizer: bool) -> dict[str, float]:
    """The lwr_sim node (and the recognizer, pairing hold, on bench_recognizer's synthetic
    model) in processes of their own; this process counts what arrives over the window."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    os.environ['ROS_DOMAIN_ID'] = str(150 + os.getpid() % 50)
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from std_msgs.msg import String

    tmp = tempfile.TemporaryDirectory()
    procs = {'sim': subprocess.Popen(
        [sys.executable, '-m', 'cf_sim_bridge.sim_node', '--ros-args', '-p', f'task:={task}',
         '-p', 'end_of_task:=loop', '-p', f'wrench_rate_hz:={wrench_hz}',
         '-p', f'pose_rate_hz:={pose_hz}', '-p', 'fri_model:=torque'],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)}
    if recognizer:
        from bench_recognizer import synthetic_model
        model = synthetic_model(Path(tmp.name) / 'model.npz')
        procs['recognizer'] = subprocess.Popen(
            [sys.executable, '-m', 'cf_recognition.ros.recognizer_node', '--ros-args',
             '-p', f'model_path:={model}', '-p', 'pairing:=hold', '-p', 'qos_depth:=100',
             '-p', 'publish_values:=false', '--log-level', 'warn'],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_sim_probe', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    arrivals: list[float] = []
    stamps: list[int] = []
    answers: list[float] = []
    diag: list[dict[str, str]] = []
    depth = QoSProfile(history=qos_profile_sensor_data.history, depth=1000,
                       reliability=qos_profile_sensor_data.reliability,
                       durability=qos_profile_sensor_data.durability)

    def on_wrench(m) -> None:
        arrivals.append(time.monotonic())
        stamps.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)

    node.create_subscription(WrenchStamped, 'fri/wrench', on_wrench, depth)
    node.create_subscription(String, 'recognizer/contact_formation',
                             lambda m: answers.append(time.monotonic()), 1000)
    node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: diag.extend({kv.key: kv.value for kv in s.values} for s in m.status
                              if s.name.endswith('lwr_sim: simulator')), 10)
    try:
        deadline = time.monotonic() + 60.0
        while (not arrivals or (recognizer and not answers)) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not arrivals or (recognizer and not answers):
            raise SystemExit('bench_sim: no wrench (or no recognizer answer) within 60 s')
        end = time.monotonic() + 2.0                 # let discovery and the start settle
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        ticks0 = {name: cpu_ticks(p.pid) for name, p in procs.items()}
        arrivals.clear()
        stamps.clear()
        answers.clear()
        diag.clear()
        t0 = time.monotonic()
        end = t0 + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        window = time.monotonic() - t0
        cpu = {name: (cpu_ticks(p.pid) - ticks0[name]) / CLK_TCK / window
               for name, p in procs.items()}
    finally:
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        tmp.cleanup()
    t = np.array(arrivals)
    period_ms = 1e3 / wrench_hz
    intervals_ms = np.diff(t) * 1e3
    stamp_steps = np.diff(np.array(stamps, dtype=np.int64))
    med = statistics.median
    return {
        'messages': len(t), 'rate_hz': len(t) / window, 'nominal_hz': wrench_hz,
        'answers': len(answers), 'answered': len(answers) / max(len(t), 1),
        'interval_p50_ms': float(np.percentile(intervals_ms, 50)),
        'interval_p99_ms': float(np.percentile(intervals_ms, 99)),
        'jitter_p99_ms': float(np.percentile(np.abs(intervals_ms - period_ms), 99)),
        'off_grid_stamps': int(np.count_nonzero(stamp_steps % int(round(period_ms * 1e6)))),
        'node_rate_hz': med(float(d['rate_hz']) for d in diag),
        'node_behind_s': max(float(d.get('behind_s', 'nan')) for d in diag),
        'node_warnings': sum(1 for d in diag if float(d['rate_hz']) < 0.99 * wrench_hz),
        'node_reports': len(diag),
        'cpu_sim': cpu['sim'], 'cpu_recognizer': cpu.get('recognizer', float('nan')),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--task', default='A')
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--live-s', type=float, default=20.0)
    parser.add_argument('--live-wrench-hz', type=float, default=1000.0)
    parser.add_argument('--live-pose-hz', type=float, default=250.0)
    parser.add_argument('--no-recognizer', action='store_true',
                        help='the live node alone, without the recognizer beside it')
    parser.add_argument('--quick', action='store_true', help="task 'short', 1 run, 5 s live")
    parser.add_argument('--no-live', action='store_true', help='headless figures only')
    parser.add_argument('--docs', action='store_true',
                        help='also write the tables into docs/benchmarks.md')
    args = parser.parse_args(argv)
    task, runs, live_s = args.task, args.runs, args.live_s
    if args.quick:
        task, runs, live_s = 'short', 1, 5.0
    print(f'headless real-time factor, task {task}, median of {runs} runs (seeds 0..{runs - 1}); '
          f'load average before: {os.getloadavg()[0]:.2f}')
    default, ideal = 'sim, control 500 Hz (ours, default)', 'sim, fri_model ideal (no estimator)'
    peer, bag = 'sim, control 1 kHz', 'simulate_to_bag (sim + mcap)'
    configs = [(default, lambda s: headless_ratio(task, s, 500.0, label=default)),
               (ideal, lambda s: headless_ratio(task, s, 500.0, 'ideal', label=ideal)),
               (peer, lambda s: headless_ratio(task, s, 1000.0, label=peer)),
               (bag, lambda s: bag_ratio(task, s, bag))]
    ratios: dict[str, list[float]] = {label: [] for label, _ in configs}
    floors: list[float] = []
    for seed in range(runs):
        for label, fn in configs:        # interleaved, so every setting sees the same load
            ratios[label].append(fn(seed))
            if label == default:         # the floor for the same simulated time, beside it
                floors.append(physics_floor(SIM_S[default][-1]))
    med = statistics.median
    floor = med(floors)
    header = ('setting', 'wall median', 'wall min', 'wall max', 'CPU median', 'floor CPU',
              'CPU / floor')
    rows = []
    for label, values in ratios.items():
        cpu = med(CPU_RATIOS[label]) if label in CPU_RATIOS else None
        rows.append((label, f'{med(values):.1f}x', f'{min(values):.1f}x', f'{max(values):.1f}x',
                     f'{cpu:.1f}x' if cpu else '-', f'{floor:.1f}x',
                     f'{cpu / floor:.2f}' if cpu else '-'))
    rows.append(('physics floor (PyBullet loop, peer)', '-', '-', '-', f'{floor:.1f}x',
                 f'{floor:.1f}x', '1.00'))
    widths = [max(len(str(r[i])) for r in (header, *rows)) for i in range(len(header))]
    for r in (header, *rows):
        print('  ' + '  '.join(str(c).ljust(w) if i == 0 else str(c).rjust(w)
                               for i, (c, w) in enumerate(zip(r, widths))))
    print(f'  joint-torque estimator: {med(ratios[default]) / med(ratios[ideal]):.2f} x the '
          f'speed without it (wall), {med(CPU_RATIOS[default]) / med(CPU_RATIOS[ideal]):.2f} x '
          '(CPU)')
    print(f'  load average after: {os.getloadavg()[0]:.2f}')
    tables = [f'Headless, task {task}, median of {runs} runs (real-time factors: simulated '
              'time / wall or CPU time; the floor is the plain PyBullet loop of the same '
              'simulated time, run beside them).\n\n' + markdown_table(header, rows)]
    if args.no_live:
        if args.docs:
            write_section('benchmarks', 'bench-sim', TITLE, '\n'.join(tables))
        return 0
    print()
    print(f'live lwr_sim node, task {task}, fri_model torque, wrench {args.live_wrench_hz:g} Hz / '
          f'pose {args.live_pose_hz:g} Hz, {live_s:.0f} s window'
          f'{", recognizer beside it (pairing hold)" if not args.no_recognizer else ""}; '
          f'load average before: {os.getloadavg()[0]:.2f}')
    r = live(live_s, task, args.live_wrench_hz, args.live_pose_hz, not args.no_recognizer)
    live_rows = [
        ('fri/wrench received', f'{r["messages"]} in {live_s:.0f} s: {r["rate_hz"]:.1f} Hz, '
         f'{100 * r["rate_hz"] / r["nominal_hz"]:.1f} % of nominal {r["nominal_hz"]:g} Hz'),
        ('node /diagnostics rate (median)', f'{r["node_rate_hz"]:.1f} Hz; reports below 99 %: '
         f'{r["node_warnings"]} of {r["node_reports"]}; max behind_s {r["node_behind_s"]:.3f}'),
        ('stamps off the simulated grid', f'{r["off_grid_stamps"]}'),
        ('inter-arrival p50 / p99', f'{r["interval_p50_ms"]:.3f} / {r["interval_p99_ms"]:.3f} ms '
         f'(jitter p99 {r["jitter_p99_ms"]:.3f} ms)'),
        ('CPU share of one core', f'sim {100 * r["cpu_sim"]:.0f} %, recognizer '
         f'{100 * r["cpu_recognizer"]:.0f} %'),
    ]
    if not args.no_recognizer:
        live_rows.insert(1, ('recognizer answers', f'{r["answers"]}: {100 * r["answered"]:.1f} % '
                             'of the wrench samples received'))
    for name, value in live_rows:
        print(f'  {name:34s} {value}')
    print(f'  load average after: {os.getloadavg()[0]:.2f}')
    tables.append(f'Live, task {task}, wrench {args.live_wrench_hz:g} Hz / pose '
                  f'{args.live_pose_hz:g} Hz, {live_s:.0f} s window.\n\n'
                  + markdown_table(('measure', 'value'), live_rows))
    if args.docs:
        write_section('benchmarks', 'bench-sim', TITLE, '\n'.join(tables))
    return 0


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""The simulator's speed: headless real-time factor, and the live node's rate and jitter.

1. Headless: simulated time / wall time of whole runs (median over runs with different seeds),
   side by side: the default (control at 500 Hz, each torque held for two 1 kHz physics
   steps, the joint-torque FRI model) vs the same with the ideal FRI model (the older,
   cheaper measurement: the estimator's cost), vs control at 1 kHz (the peer: the prototype of
   docs/architecture.md, "Simulator facts", reached 3.3x at 1 kHz and 4.9x at 500 Hz), and the
   sim alone vs ``simulate_to_bag`` (sim + mcap, with sim/true_wrench).
2. Live: the ``lwr_sim`` node in its own process (unique ROS domain, discovery on localhost),
   a subscriber in this process counting ``fri/wrench`` for a window: achieved rate, and the
   inter-message interval and its jitter |interval - 10 ms| (p50/p99), beside the node's own
   tick jitter from /diagnostics. The peer figures are the rclpy transport latency of
   docs/architecture.md, "Simulator facts"
   (p50 0.70 ms, p99 1.3 ms at 100 Hz between processes).

Usage: bench/bench_sim.py [--task A] [--runs 3] [--live-s 20] [--quick] [--no-live]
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


def live(seconds: float, task: str) -> dict[str, float]:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    os.environ['ROS_DOMAIN_ID'] = str(150 + os.getpid() % 50)
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import qos_profile_sensor_data

    proc = subprocess.Popen([sys.executable, '-m', 'cf_sim_bridge.sim_node', '--ros-args',
                             '-p', f'task:={task}', '-p', 'end_of_task:=loop'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_sim_probe', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    arrivals: list[float] = []
    diag: list[dict[str, str]] = []
    node.create_subscription(WrenchStamped, 'fri/wrench',
                             lambda m: arrivals.append(time.monotonic()), qos_profile_sensor_data)
    node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: diag.extend({kv.key: kv.value for kv in s.values} for s in m.status
                              if s.name.startswith('lwr_sim')), 10)
    try:
        deadline = time.monotonic() + 30.0
        while not arrivals and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not arrivals:
            raise SystemExit('bench_sim: the node published nothing within 30 s')
        end = time.monotonic() + 1.0                 # let discovery settle
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        arrivals.clear()
        diag.clear()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    t = np.array(arrivals)
    intervals_ms = np.diff(t) * 1e3
    jitter_ms = np.abs(intervals_ms - 10.0)
    return {
        'messages': len(t), 'rate_hz': (len(t) - 1) / (t[-1] - t[0]),
        'interval_p50_ms': float(np.percentile(intervals_ms, 50)),
        'interval_p99_ms': float(np.percentile(intervals_ms, 99)),
        'jitter_p50_ms': float(np.percentile(jitter_ms, 50)),
        'jitter_p99_ms': float(np.percentile(jitter_ms, 99)),
        'node_jitter_p50_ms': statistics.median(float(d['jitter_p50_ms']) for d in diag),
        'node_jitter_p99_ms': statistics.median(float(d['jitter_p99_ms']) for d in diag),
        'node_rate_hz': statistics.median(float(d['rate_hz']) for d in diag),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--task', default='A')
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--live-s', type=float, default=20.0)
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
            write_section('benchmarks', 'bench-sim', 'Simulator speed', '\n'.join(tables))
        return 0
    print()
    print(f'live lwr_sim node, task {task}, {live_s:.0f} s window, subscriber in another process; '
          f'load average before: {os.getloadavg()[0]:.2f}')
    r = live(live_s, task)
    print(f'  messages {r["messages"]}, rate {r["rate_hz"]:.2f} Hz (node reports '
          f'{r["node_rate_hz"]:.2f} Hz)')
    print(f'  inter-message interval p50 {r["interval_p50_ms"]:.3f} ms, '
          f'p99 {r["interval_p99_ms"]:.3f} ms')
    print(f'  {"jitter |interval - 10 ms|":38s} {"p50 ms":>8s} {"p99 ms":>8s}')
    print(f'  {"subscriber (ours, end to end)":38s} {r["jitter_p50_ms"]:8.3f} '
          f'{r["jitter_p99_ms"]:8.3f}')
    print(f'  {"node timer ticks (ours, /diagnostics)":38s} {r["node_jitter_p50_ms"]:8.3f} '
          f'{r["node_jitter_p99_ms"]:8.3f}')
    print(f'  {"rclpy transport latency (peer)":38s} {0.70:8.3f} {1.3:8.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

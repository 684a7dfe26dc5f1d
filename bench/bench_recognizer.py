"""End-to-end latency of the recognizer next to the transport floor, separate processes.

    .venv/bin/python bench/bench_recognizer.py [--model MODEL.npz] [--seconds 10] [--rounds 2]

Three processes per target: this one publishes fri/pose then fri/wrench (same stamp, the
FRI's order: the wrench completes the pair) at a fixed rate; the target answers; a sink
process receives the answers. Latency = wrench published -> answer received, both taken
with CLOCK_MONOTONIC (``time.monotonic_ns``, one clock for every process on Linux).

- ``relay``: a plain rclpy node that republishes each WrenchStamped on relay/wrench (two
  transport hops, no work: the floor); it also subscribes fri/pose, as the recognizer does;
- ``recognizer``: ``python -m cf_recognition.ros.recognizer_node``; the answer is
  ~/contact_formation. A String has no stamp: CFs arrive reliably and in order, so the k-th
  CF of a phase belongs to the k-th sample sent, exact when none was lost (a phase with loss
  reports the loss, no latency). ``--stamps-from-ll`` aligns by the stamps of
  ~/log_likelihoods instead (then the sink takes two messages per sample from it).

``--pose-every 4 --own-clocks --pairing hold`` (with ``--rates 1000``) streams as a wrist F/T
sensor and a pose driver send them: the pose on every 4th tick only (250 Hz), the wrench
stamped +2 ms (jitter +-0.4 ms, under half its period so its clock never runs backwards) and
the pose -1 ms (jitter +-1 ms) off the tick; the recognizer pairs by ``--pairing``. Its
outputs are then counted against the wrench samples sent; give ``--stamps-from-ll`` to align
them (a wrench with no pose around it has no output).

Relay and recognizer alternate for ``--rounds`` rounds (machine drift hits both) and the
rounds are pooled. Printed per target, round and rate: p50/p99 latency, messages lost, the
target's CPU share of one core (utime + stime from /proc/<pid>/stat over the measured
window) and the recognizer's own callback processing p50/p99 (its /diagnostics, last 4096
samples). Targets: the recognizer adds <= 0.2 ms at p50 over the relay; no loss at 1 kHz;
<= 10 % of a core at 100 Hz. Without --model it fits a 7-CF model on synthetic data (12-D,
3 components, full covariances).
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 90))
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.qos import QoSProfile, qos_profile_sensor_data  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from cf_recognition.io.cdr import header_stamp_ns, split_ns  # noqa: E402
from cf_recognition.ros.ros_convert import pose_stamped, wrench_stamped  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402

CLK_TCK = os.sysconf('SC_CLK_TCK')
#: subscription depth of relay and recognizer alike (the recognizer's qos_depth)
QOS_DEPTH = 100
SENSOR_QOS = QoSProfile(history=qos_profile_sensor_data.history, depth=QOS_DEPTH,
                        reliability=qos_profile_sensor_data.reliability,
                        durability=qos_profile_sensor_data.durability)
LABELS = ('fs', 'v-f', 'e-f', 'f-f', 'ef-2f', '2f-2f', '3f-3f')
ANSWER_TOPIC = {'relay': 'relay/wrench', 'recognizer': 'recognizer/contact_formation'}


def synthetic_model(path: Path) -> Path:
    """A 7-CF model fitted on synthetic wrench/pose data, saved with model_io."""
    from scipy.spatial.transform import Rotation
    from threadpoolctl import threadpool_limits

    from cf_recognition.core import model_io
    from cf_recognition.core.features import FeatureExtractor
    from cf_recognition.training import PAPER, fit_classifier

    rng = np.random.default_rng(0)
    n = 1000
    w, p, q, labels = [], [], [], []
    for k, label in enumerate(LABELS):
        w.append(rng.normal([k, -k, -3 * k, 0.1, 0, 0], [1, 1, 2, .05, .05, .02], (n, 6)))
        p.append(rng.normal([0.75, 0.45, 0.3 - 0.003 * k], 0.002, (n, 3)))
        q.append((Rotation.from_euler('x', 180, degrees=True)
                  * Rotation.from_rotvec(np.deg2rad(rng.normal([0, 2 * k, 0], 1.5, (n, 3))))
                  ).as_quat())
        labels += [label] * n
    w, p, q = np.vstack(w), np.vstack(p), np.vstack(q)
    extractor = FeatureExtractor.fitted(q)
    with threadpool_limits(1):
        classifier = fit_classifier(extractor.transform(w, p, q), np.array(labels),
                                    recipe=PAPER.replace(rejection_quantile=None))
    model_io.save_model(model_io.CFModel(classifier=classifier, extractor=extractor,
                                         metadata={'source': 'bench_recognizer'}), path)
    return path


def _spin(node) -> None:
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def run_relay() -> int:
    """The floor: republish every wrench on relay/wrench (pose taken and dropped)."""
    rclpy.init()
    node = rclpy.create_node('relay')
    out = node.create_publisher(WrenchStamped, 'relay/wrench', 10)
    node.create_subscription(WrenchStamped, 'fri/wrench', out.publish, SENSOR_QOS)
    node.create_subscription(PoseStamped, 'fri/pose', lambda msg: None, SENSOR_QOS)
    _spin(node)
    return 0


def run_sink(out: Path, with_ll: bool) -> int:
    """Record answer arrival times (and stamps) until SIGINT, then write them to ``out``."""
    rclpy.init()
    node = rclpy.create_node('bench_sink')
    relay_ns, relay_stamp, cf_ns, ll_stamp = [], [], [], []

    # Raw subscriptions: the sink only needs arrival times and stamps (header.stamp sits right
    # after the 4-byte CDR header), so its cost is the same small one for both targets.
    def on_relay(buf: bytes) -> None:
        relay_ns.append(time.monotonic_ns())
        relay_stamp.append(header_stamp_ns(buf))

    def on_cf(buf: bytes) -> None:
        cf_ns.append(time.monotonic_ns())

    def on_ll(buf: bytes) -> None:
        ll_stamp.append(header_stamp_ns(buf))

    node.create_subscription(WrenchStamped, 'relay/wrench', on_relay, 1000, raw=True)
    node.create_subscription(String, 'recognizer/contact_formation', on_cf, 1000, raw=True)
    if with_ll:
        node.create_subscription(DiagnosticArray, 'recognizer/log_likelihoods', on_ll, 1000,
                                 raw=True)
    # The recognizer's own view: callback processing p50/p99 (last LATENCY_WINDOW samples).
    in_node: list[tuple[int, float, float]] = []

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if 'latency_p50_ms' in values and values['latency_p50_ms'] != 'nan':
                in_node.append((time.monotonic_ns(), float(values['latency_p50_ms']),
                                float(values['latency_p99_ms']), float(values['processed']),
                                float(values['unpaired']), float(values['invalid'])))

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    _spin(node)
    np.savez(out, relay_ns=np.array(relay_ns, np.int64), relay_stamp=np.array(relay_stamp,
             np.int64), cf_ns=np.array(cf_ns, np.int64), ll_stamp=np.array(ll_stamp, np.int64),
             in_node=np.array(in_node, dtype=float).reshape(-1, 6))
    return 0


def cpu_ticks(pid: int) -> int:
    """utime + stime of a process in clock ticks (fields 14 and 15 of /proc/<pid>/stat)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return int(fields[11]) + int(fields[12])


class Source:
    """Publishes the FRI streams at a fixed rate and remembers when each wrench left."""

    def __init__(self, node) -> None:
        self.node = node
        self.wrench_pub = node.create_publisher(WrenchStamped, 'fri/wrench', 10)
        self.pose_pub = node.create_publisher(PoseStamped, 'fri/pose', 10)
        self.sent_ns: dict[int, int] = {}
        self.late = 0
        self.w = wrench_stamped(0, [1.0, -1.0, -3.0, 0.1, 0.0, 0.0])
        self.p = pose_stamped(0, [0.75, 0.45, 0.3], [1.0, 0.0, 0.0, 0.0])

    def stream(self, rate_hz: float, n: int, stamp0_ns: int, pose_every: int = 1,
               own_clocks: bool = False) -> dict[int, int]:
        """Publish n samples on absolute deadlines; return {wrench stamp_ns: publish time}."""
        rng = np.random.default_rng(1)
        forces = rng.normal([3.0, -3.0, -9.0], 2.0, (n, 3)).tolist()
        jitter = np.random.default_rng(1507)
        period_ns = int(1e9 / rate_hz)
        sent: dict[int, int] = {}
        t0 = time.monotonic_ns() + 1_000_000
        for k in range(n):
            left = t0 + k * period_ns - time.monotonic_ns()
            if left > 0:
                time.sleep(left * 1e-9)
            elif left < -period_ns:
                self.late += 1
            stamp_ns = stamp0_ns + k * period_ns
            pose_ns = stamp_ns
            if own_clocks:
                stamp_ns += 2_000_000 + int(jitter.uniform(-0.4, 0.4) * period_ns)
                pose_ns += -1_000_000 + int(jitter.uniform(-1_000_000, 1_000_000))
            stamp = self.w.header.stamp
            stamp.sec, stamp.nanosec = split_ns(stamp_ns)
            f = self.w.wrench.force
            f.x, f.y, f.z = forces[k]
            if k % pose_every == 0:
                pose_stamp = self.p.header.stamp
                pose_stamp.sec, pose_stamp.nanosec = split_ns(pose_ns)
                self.pose_pub.publish(self.p)
            sent[stamp_ns] = time.monotonic_ns()
            self.wrench_pub.publish(self.w)
        return sent

    def wait_for(self, target: str, timeout_s: float = 30.0) -> None:
        topic = ANSWER_TOPIC[target]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if (self.wrench_pub.get_subscription_count() >= 1
                    and self.pose_pub.get_subscription_count() >= 1
                    and self.node.count_publishers(topic) >= 1
                    and self.node.count_subscribers(topic) >= 1):
                time.sleep(1.0)  # let the sink's readers match the target's writers
                return
            time.sleep(0.05)
        raise RuntimeError(f'{target} or the sink never appeared on {topic}')


def latencies_ms(target: str, data, sent: dict[int, int], begin_ns: int, end_ns: int,
                 stamps_from_ll: bool) -> tuple[np.ndarray, int, str]:
    """Latencies (ms) of one phase's answers, the number received, and a note.

    relay: by stamp. recognizer: the k-th CF of the phase (CFs arrive reliably and in order)
    belongs to the k-th sample sent, which is exact when none was lost; with loss the CFs
    cannot be aligned (note says so) unless the sink also took ~/log_likelihoods' stamps.
    """
    if target == 'relay' or stamps_from_ll:
        if target == 'relay':
            stamps, arrived = data['relay_stamp'], data['relay_ns']
            note = ''
        else:
            k = min(len(data['cf_ns']), len(data['ll_stamp']))
            stamps, arrived = data['ll_stamp'][:k], data['cf_ns'][:k]
            note = '' if len(data['cf_ns']) == len(data['ll_stamp']) else 'CF/ll counts differ'
        lat = np.array([(t - sent[s]) * 1e-6 for s, t in zip(stamps.tolist(), arrived.tolist())
                        if s in sent])
        return lat, lat.size, note
    arrived = data['cf_ns'][(data['cf_ns'] >= begin_ns) & (data['cf_ns'] < end_ns)]
    if arrived.size != len(sent):
        return np.full(1, np.nan), int(arrived.size), 'lost: CFs not aligned'
    return (arrived - np.fromiter(sent.values(), np.int64)) * 1e-6, int(arrived.size), ''


def measure_target(source: Source, target: str, command: list[str], args, round_: int,
                   sink_file: Path) -> list[dict]:
    """Start the target and a sink, stream at every rate, return one row per rate."""
    sink = subprocess.Popen([sys.executable, __file__, '--sink', str(sink_file)]
                            + (['--sink-ll'] if args.stamps_from_ll else []))
    process = subprocess.Popen(command)
    phases = []
    stamp0 = (1 + round_) * 10 ** 15 + (10 ** 14 if target == 'recognizer' else 0)
    try:
        source.wait_for(target)
        source.stream(100.0, 200, stamp0, args.pose_every, args.own_clocks)  # warm-up
        time.sleep(1.2)  # its answers in, and a /diagnostics after it
        for k, rate in enumerate(args.rates):
            n = int(rate * args.seconds)
            begin_ns = time.monotonic_ns()
            ticks0, wall0 = cpu_ticks(process.pid), time.monotonic()
            sent = source.stream(rate, n, stamp0 + (k + 1) * 10 ** 12, args.pose_every,
                                 args.own_clocks)
            ticks1, wall1 = cpu_ticks(process.pid), time.monotonic()
            time.sleep(1.2)  # answers in flight, and one /diagnostics covering this phase
            phases.append((rate, sent, 100.0 * (ticks1 - ticks0) / CLK_TCK / (wall1 - wall0),
                           begin_ns, time.monotonic_ns()))
    finally:
        for child in (process, sink):
            child.send_signal(signal.SIGINT)
            child.wait(timeout=20)
    data = np.load(sink_file)
    in_node = data['in_node']
    rows = []
    for rate, sent, cpu, begin_ns, end_ns in phases:
        before = in_node[in_node[:, 0] <= end_ns] if in_node.size else in_node
        at_begin = in_node[in_node[:, 0] <= begin_ns] if in_node.size else in_node
        node_p50, node_p99 = (before[-1, 1], before[-1, 2]) if len(before) else (np.nan,) * 2
        if len(before) and len(at_begin):
            # what the recognizer itself counted in this phase (for lost samples: where)
            processed, unpaired, invalid = before[-1, 3:] - at_begin[-1, 3:]
            node_counts = f'processed {processed:.0f}, unpaired {unpaired:.0f}, ' \
                f'invalid {invalid:.0f}'
        else:
            node_counts = ''

        lat_ms, received, note = latencies_ms(target, data, sent, begin_ns, end_ns,
                                              args.stamps_from_ll)
        if note and node_counts:
            note += f'; recognizer: {node_counts}'
        rows.append({'target': target, 'round': round_ + 1, 'rate_hz': rate,
                     'sent': len(sent), 'received': received, 'lost': len(sent) - received,
                     'p50_ms': float(np.percentile(lat_ms, 50)),
                     'p99_ms': float(np.percentile(lat_ms, 99)),
                     'cpu_pct': cpu, 'note': note, 'latency_ms': lat_ms,
                     'node_p50_ms': node_p50, 'node_p99_ms': node_p99})
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--model', type=Path, help='model file (default: a synthetic 7-CF one)')
    parser.add_argument('--seconds', type=float, default=10.0,
                        help='measured seconds per target and rate (default: %(default)s)')
    parser.add_argument('--rates', type=float, nargs='+', default=[100.0, 1000.0])
    parser.add_argument('--rounds', type=int, default=2,
                        help='relay/recognizer alternations, pooled (default: %(default)s)')
    parser.add_argument('--relay', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--stamps-from-ll', action='store_true',
                        help='align CFs with samples by ~/log_likelihoods stamps (the sink '
                        'subscribes it too, so the recognizer sends two messages per sample '
                        'to it); default: by order, exact when nothing is lost')
    parser.add_argument('--pose-every', type=int, default=1,
                        help='publish the pose on every N-th tick only (default 1: the FRI)')
    parser.add_argument('--own-clocks', action='store_true',
                        help='stamp wrench and pose by clocks of their own (see above)')
    parser.add_argument('--pairing', default='exact', choices=['exact', 'nearest', 'hold'],
                        help="the recognizer's pairing parameter (default exact)")
    parser.add_argument('--sink', type=Path, help=argparse.SUPPRESS)
    parser.add_argument('--sink-ll', action='store_true', help=argparse.SUPPRESS)
    docs.add_docs_argument(parser, 'benchmarks')
    args = parser.parse_args()
    printed_out = docs.capture_stdout() if args.docs else None
    if args.relay:
        return run_relay()
    if args.sink:
        return run_sink(args.sink, args.sink_ll)

    tmp = tempfile.TemporaryDirectory()
    model = args.model or synthetic_model(Path(tmp.name) / 'bench_model.npz')
    targets = {
        'relay': [sys.executable, __file__, '--relay'],
        'recognizer': [sys.executable, '-m', 'cf_recognition.ros.recognizer_node', '--ros-args',
                       '-p', f'model_path:={model}', '-p', f'qos_depth:={QOS_DEPTH}',
                       '-p', f'pairing:={args.pairing}', '--log-level', 'warn'],
    }
    rclpy.init()
    node = rclpy.create_node('bench_source')
    source = Source(node)
    rows: list[dict] = []
    try:
        for round_ in range(args.rounds):  # relay, recognizer, relay, ...: drift hits both
            for target, command in targets.items():
                rows += measure_target(source, target, command, args, round_,
                                       Path(tmp.name) / f'{target}_{round_}_sink.npz')
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        tmp.cleanup()

    load = os.getloadavg()
    print(f'model: {"synthetic 7-CF" if args.model is None else model}; {args.rounds} rounds '
          f'x {args.seconds:g} s per target and rate; separate processes, Fast DDS, '
          f'{os.cpu_count()} cores, load average {load[0]:.2f}; publisher late {source.late} '
          f'times; pose every {args.pose_every} tick(s), '
          f'{"own clocks" if args.own_clocks else "one stamp"}, pairing {args.pairing}')
    print(f'{"target":<11} {"round":>5} {"rate_hz":>8} {"sent":>6} {"recv":>6} {"lost":>5} '
          f'{"p50_ms":>7} {"p99_ms":>7} {"cpu_%core":>9}  in-node p50/p99 ms')
    pooled = []
    for rate in args.rates:
        for target in targets:
            mine = [r for r in rows if r['target'] == target and r['rate_hz'] == rate]
            lat = np.concatenate([r['latency_ms'] for r in mine if not r['note']] or [[np.nan]])
            pooled.append({'target': target, 'round': 'all', 'rate_hz': rate,
                           'sent': sum(r['sent'] for r in mine),
                           'received': sum(r['received'] for r in mine),
                           'lost': sum(r['lost'] for r in mine),
                           'p50_ms': float(np.percentile(lat, 50)),
                           'p99_ms': float(np.percentile(lat, 99)),
                           'cpu_pct': float(np.median([r['cpu_pct'] for r in mine])),
                           'node_p50_ms': float(np.median([r['node_p50_ms'] for r in mine])),
                           'node_p99_ms': float(np.median([r['node_p99_ms'] for r in mine])),
                           'note': '; '.join(sorted({r['note'] for r in mine} - {''}))})
            for r in mine + [pooled[-1]]:
                flag = f'  ({r["note"]})' if r['note'] else ''
                node = ('' if np.isnan(r['node_p50_ms'])
                        else f'  {r["node_p50_ms"]:.3f}/{r["node_p99_ms"]:.3f}')
                print(f'{r["target"]:<11} {r["round"]:>5} {r["rate_hz"]:>8.0f} {r["sent"]:>6} '
                      f'{r["received"]:>6} {r["lost"]:>5} {r["p50_ms"]:>7.3f} '
                      f'{r["p99_ms"]:>7.3f} {r["cpu_pct"]:>9.1f}{node}{flag}')
    print('all rounds pooled (CPU: median of the rounds):')
    for rate in args.rates:
        relay, rec = (next(r for r in pooled if r['target'] == t and r['rate_hz'] == rate)
                      for t in ('relay', 'recognizer'))
        print(f'{rate:>6.0f} Hz: recognizer adds {rec["p50_ms"] - relay["p50_ms"]:+.3f} ms '
              f'at p50, {rec["p99_ms"] - relay["p99_ms"]:+.3f} ms at p99 over the relay '
              f'(target <= +0.2 ms at p50); lost {rec["lost"]} of {rec["sent"]} (target 0 at '
              f'1 kHz); CPU {rec["cpu_pct"]:.1f} % of a core (relay {relay["cpu_pct"]:.1f} %; '
              'target <= 10 % at 100 Hz)')
    if printed_out is not None:
        rates = None if args.rates == [100.0, 1000.0] else 'rates-' + '-'.join(
            f'{r:g}' for r in args.rates)
        name = docs.section_name(
            'bench-recognizer', None if args.model is None else 'model', rates,
            None if args.pairing == 'exact' else args.pairing,
            None if args.pose_every == 1 else f'pose-every{args.pose_every}',
            'own-clocks' if args.own_clocks else None,
            'stamps-from-ll' if args.stamps_from_ll else None)
        docs.write_section('benchmarks', name,
                           'Recognizer latency and CPU (`bench/bench_recognizer.py`)',
                           docs.fenced(printed_out.getvalue()))
    return 0


if __name__ == '__main__':
    sys.exit(main())

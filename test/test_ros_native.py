"""ROS-native behaviour across processes: shipped params files in namespaces, a warning for a
params file keyed for another node, diagnostics by convention, two robots side by side.

Every node here is a separate process (``python -m <module> --ros-args ...``, as ``ros2 run``
starts it) in the test's own ROS domain; the test talks to it through the parameter service,
its topics and /diagnostics.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from cf_recognition import cli  # noqa: E402
from cf_recognition.ros.params_files import (  # noqa: E402
    foreign_params_warnings,
    key_matches,
    node_keys,
    params_files,
)

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'
MODULES = {'recognizer': 'cf_recognition.ros.recognizer_node',
           'recorder': 'cf_recognition.ros.recorder_node',
           'lwr_sim': 'cf_sim_bridge.sim_node'}
#: lowest accepted agreement of a live recognizer with its own simulator's ground truth
AGREEMENT_FLOOR = 0.90


# ------------------------------------------------------------------------------- helpers
class NodeProcess:
    """One node as a separate process; its log (stdout + stderr) goes to a file."""

    def __init__(self, name: str, log_dir: Path, *ros_args: str) -> None:
        self.log = log_dir / f'{name}_{time.monotonic_ns()}.log'
        self._fh = open(self.log, 'w')  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen([sys.executable, '-m', MODULES[name], '--ros-args',
                                      *ros_args], stdout=self._fh, stderr=subprocess.STDOUT,
                                     env=dict(os.environ))

    def text(self) -> str:
        return self.log.read_text()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._fh.close()
        return self.proc.returncode


class Probe:
    """A test node: spins its own executor until a condition holds (bounded)."""

    def __init__(self, context) -> None:
        self.node = rclpy.create_node('ros_native_probe', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def get_parameter(self, node_name: str, name: str):
        client = AsyncParameterClient(self.node, node_name)
        assert client.wait_for_services(timeout_sec=20.0), f'no parameter service {node_name}'
        future = client.get_parameters([name])
        assert self.spin_until(future.done, 10.0)
        value = future.result().values[0]
        return {1: value.bool_value, 2: value.integer_value, 3: value.double_value,
                4: value.string_value}[value.type]

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def probe(rclpy_context):
    made = Probe(rclpy_context)
    yield made
    made.close()


@pytest.fixture(scope='module')
def sim_model(tmp_path_factory) -> Path:
    """A model trained on two headless runs of the short task (seeds of this file's own).

    The ideal FRI model, here and in the live simulators: the tests are about namespaces and
    diagnostics, and the 90 % agreement floor is a check that each recognizer follows its own
    simulator, which the joint-torque model's run-specific wrench bias would blur (a model of
    two short runs reads v-f as fs on a third under it).
    """
    from cf_sim_bridge.record import simulate_to_bag

    folder = tmp_path_factory.mktemp('sim_model')
    bags = [simulate_to_bag('short', seed, folder / f'train_short_{seed}',
                            fri_model='ideal') and
            folder / f'train_short_{seed}' for seed in (31, 32)]
    model = folder / 'model.npz'
    assert cli.main(['train', *map(str, bags), '--out', str(model)]) == 0
    return model


# ------------------------------------------------------------------ params files: matching
@pytest.mark.parametrize('key,fqn,matches', [
    ('/**/recognizer', '/recognizer', True),
    ('/**/recognizer', '/robot1/recognizer', True),
    ('/**/recognizer', '/lab/robot1/recognizer', True),
    ('/**', '/robot1/recognizer', True),
    ('recognizer', '/recognizer', True),
    ('recognizer', '/robot1/recognizer', False),
    ('/robot1/recognizer', '/robot1/recognizer', True),
    ('/robot1/recognizer', '/robot2/recognizer', False),
    ('/*/recognizer', '/robot1/recognizer', True),
    ('/*/recognizer', '/recognizer', False),
    ('/**/recorder', '/robot1/recognizer', False),
])
def test_keys_match_as_rcl_matches_them(key, fqn, matches):
    assert key_matches(key, fqn) is matches


def test_nested_keys_join_and_params_files_are_read_from_the_ros_args():
    assert node_keys({'robot1': {'recognizer': {'ros__parameters': {'a': 1}}},
                      '/**/recorder': {'ros__parameters': {}}}) == ['/robot1/recognizer',
                                                                    '/**/recorder']
    argv = ['prog', '--params-file', 'not_ros.yaml', '--ros-args', '-p', 'x:=1',
            '--params-file', 'a.yaml', '--', '--ros-args', '--params-file', 'b.yaml']
    assert params_files(argv) == ['a.yaml', 'b.yaml']


def test_a_file_for_other_nodes_is_named_with_its_keys(tmp_path):
    plain = tmp_path / 'plain.yaml'
    plain.write_text(yaml.safe_dump({'recognizer': {'ros__parameters': {'smoothing': 'hmm'}},
                                     'lwr_sim': {'ros__parameters': {'seed': 3}}},
                                    sort_keys=False))
    (warning,) = foreign_params_warnings(['--ros-args', '--params-file', str(plain)],
                                         '/robot1/recognizer')
    assert "'/recognizer', '/lwr_sim'" in warning and '/robot1/recognizer' in warning
    assert "'/**/recognizer:'" in warning
    # the same file at the root, and the shipped one anywhere: nothing to say
    assert foreign_params_warnings(['--ros-args', '--params-file', str(plain)],
                                   '/recognizer') == []
    assert foreign_params_warnings(['--ros-args', '--params-file',
                                    str(CONFIG / 'recognizer.yaml')], '/a/b/recognizer') == []


# ------------------------------------------------------ params files: real nodes, namespaced
#: per node: (parameter changed in a copy of its shipped file, the new value, extra ros-args)
CHANGED = {
    'recognizer': ('stale_timeout_s', 0.75),
    'recorder': ('queue_depth', 77),
    'lwr_sim': ('seed', 12),
}


def _extra_args(name: str, tmp_path: Path, sim_model: Path) -> list[str]:
    return {'recognizer': ['-p', f'model_path:={sim_model}'],
            'recorder': ['-p', f'output_path:={tmp_path / "bag"}'],
            'lwr_sim': ['-p', 'task:=short']}[name]


@pytest.mark.parametrize('name', sorted(MODULES))
def test_shipped_params_file_applies_in_a_namespace(name, probe, tmp_path, sim_model):
    """The shipped file's keys reach /robot7/<node>: a copy with one value changed is read
    back through the parameter service; the shipped file itself draws no warning."""
    shipped = yaml.safe_load((CONFIG / f'{name}.yaml').read_text())
    (key,) = shipped
    param, value = CHANGED[name]
    assert shipped[key]['ros__parameters'][param] != value
    shipped[key]['ros__parameters'][param] = value
    copy = tmp_path / f'{name}.yaml'
    copy.write_text(yaml.safe_dump(shipped))
    node = NodeProcess(name, tmp_path, '-r', '__ns:=/robot7', '--params-file',
                       str(CONFIG / f'{name}.yaml'), '--params-file', str(copy),
                       *_extra_args(name, tmp_path, sim_model))
    try:
        assert probe.get_parameter(f'/robot7/{name}', param) == value
    finally:
        assert node.stop() == 0, node.text()
    assert 'has no parameters for' not in node.text()


def test_params_file_keyed_for_another_node_warns_with_its_keys(probe, tmp_path, sim_model):
    plain = tmp_path / 'plain.yaml'
    plain.write_text('recognizer:\n  ros__parameters:\n    stale_timeout_s: 0.75\n')
    node = NodeProcess('recognizer', tmp_path, '-r', '__ns:=/robot7', '--params-file',
                       str(plain), '-p', f'model_path:={sim_model}')
    try:
        # the file did not apply (rcl skips its key), and the node says why
        assert probe.get_parameter('/robot7/recognizer', 'stale_timeout_s') == 0.5
    finally:
        assert node.stop() == 0, node.text()
    assert (f"params file {plain} has no parameters for /robot7/recognizer: its keys "
            "'/recognizer' match other nodes") in node.text()


# ------------------------------------------------------------------- two robots side by side
def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def test_two_namespaced_robots_run_side_by_side(probe, tmp_path, sim_model):
    """Two simulators and two recognizers with their shipped params files in /robot1 and
    /robot2: distinct topics, distinct diagnostics, and each recognizer scores exactly its
    own simulator's samples (matched by stamp) and agrees with its ground truth."""
    from cf_sim_bridge.demo import LiveScore, _winner

    robots = {'/robot1': 41, '/robot2': 42}
    scores = {ns: LiveScore() for ns in robots}
    wrench_stamps: dict[str, set[int]] = {ns: set() for ns in robots}
    output_stamps: dict[str, list[int]] = {ns: [] for ns in robots}
    # reliable and deep: this probe must see every sample even on a loaded machine (the
    # simulator publishes reliably; only the recognizer reads best-effort, by design)
    every_sample = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
    statuses: dict[str, dict] = {}
    node = probe.node

    def on_diagnostics(msg) -> None:
        for status in msg.status:
            statuses[status.name] = {'hardware_id': status.hardware_id,
                                     **{kv.key: kv.value for kv in status.values}}

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 100)
    for ns, score in scores.items():
        node.create_subscription(String, f'{ns}/sim/contact_formation',
                                 lambda m, s=score: s.on_truth(m.data, time.monotonic()), 1000)
        def on_wrench(msg, s=score, seen=wrench_stamps[ns]) -> None:
            seen.add(_stamp_ns(msg.header))
            s.on_wrench(_stamp_ns(msg.header))

        def on_posterior(msg, s=score, out=output_stamps[ns]) -> None:
            out.append(_stamp_ns(msg.header))
            winner = _winner(msg)
            if winner is not None:
                s.on_output(_stamp_ns(msg.header), winner)
        node.create_subscription(WrenchStamped, f'{ns}/fri/wrench', on_wrench, every_sample)
        node.create_subscription(DiagnosticArray, f'{ns}/recognizer/posterior', on_posterior,
                                 every_sample)

    processes = []
    try:
        for ns, seed in robots.items():
            processes.append(NodeProcess(
                'recognizer', tmp_path, '-r', f'__ns:={ns}', '--params-file',
                str(CONFIG / 'recognizer.yaml'), '-p', f'model_path:={sim_model}',
                '-p', 'diagnostics_period_s:=0.5'))
            # held at the start until the recognizer and this probe read fri/wrench
            processes.append(NodeProcess(
                'lwr_sim', tmp_path, '-r', f'__ns:={ns}', '--params-file',
                str(CONFIG / 'lwr_sim.yaml'), '-p', 'task:=short', '-p', f'seed:={seed}',
                '-p', 'fri_model:=ideal',
                '-p', 'end_of_task:=stop', '-p', 'wait_for_subscribers:=2',
                '-p', 'diagnostics_period_s:=0.5'))
        expected_status = {f'{ns}/{name}: {task}' for ns in robots
                           for name, task in (('recognizer', 'contact formation'),
                                              ('lwr_sim', 'simulator'))}
        # both tasks over: the simulators stopped publishing (end_of_task stop) 2 s ago
        finished = probe.spin_until(
            lambda: all(s.last_truth_wall is not None
                        and time.monotonic() - s.last_truth_wall > 2.0
                        for s in scores.values()), timeout_s=120.0)
        assert finished, {ns: s.n_scored for ns, s in scores.items()}
        assert probe.spin_until(lambda: expected_status <= set(statuses), timeout_s=5.0)
        topics = {name for name, _ in node.get_topic_names_and_types()}
    finally:
        codes = [p.stop() for p in processes]
    assert codes == [0] * len(processes), [p.text()[-2000:] for p in processes]

    for ns in robots:
        for suffix in ('fri/wrench', 'fri/pose', 'sim/contact_formation',
                       'recognizer/contact_formation', 'recognizer/posterior'):
            assert f'{ns}/{suffix}' in topics
    assert not {'/fri/wrench', '/recognizer/contact_formation'} & topics
    rows = []
    for ns, score in scores.items():
        (other,) = set(robots) - {ns}
        own = set(output_stamps[ns]) & wrench_stamps[ns]
        # a stamp both simulators put on a sample (two wall clocks can agree to the tick)
        # tells nothing: only one the other robot alone published is crosstalk
        crossed = (set(output_stamps[ns]) & wrench_stamps[other]) - wrench_stamps[ns]
        recognizer = statuses[f'{ns}/recognizer: contact formation']
        simulator = statuses[f'{ns}/lwr_sim: simulator']
        # one robot, one hardware_id: the FRI stream in its namespace
        assert recognizer['hardware_id'] == simulator['hardware_id'] == f'{ns}/fri'
        assert recognizer['model_id'] and recognizer['lifecycle'] == 'active'
        samples = int(simulator['samples'])
        rows.append(f'{ns}: simulator samples {samples}, recognizer outputs {score.n_outputs}, '
                    f'of them stamped like its own simulator\'s samples {len(own)}, like the '
                    f'other one\'s {len(crossed)}; scored (ground truth not other) '
                    f'{score.n_scored}, agreement '
                    f'{100 * score.csr:.1f}%, per CF ' + ', '.join(
                        f'{cf} {100 * h / n:.0f}% of {n}' for cf, (h, n) in
                        sorted(score.per_cf.items())))
        # each recognizer answers its own simulator's samples (by stamp), never the other's
        assert not crossed and len(own) >= 0.99 * len(output_stamps[ns]), rows
        # enough of them to judge, every CF of the task among them: the recognizer reads
        # best-effort (sensor data), so a loaded machine may cost it samples, never the order
        assert score.n_scored >= 0.5 * samples, rows
        assert set(score.per_cf) == {'fs', 'v-f', 'f-f', '2f-2f'}, rows
        assert score.csr >= AGREEMENT_FLOOR, rows
    print('\n' + '\n'.join(rows))

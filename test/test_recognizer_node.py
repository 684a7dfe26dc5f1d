"""The recognizer node over real DDS: in-process (own Context) and as a separate process.

Models are real: a CFClassifier fitted on synthetic wrench/pose data and saved with
model_io into tmp_path. The node's outputs are compared sample for sample with the core's
offline predictions on the same samples.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from cf_recognition.core import model_io  # noqa: E402
from cf_recognition.core.classifier import UNKNOWN  # noqa: E402
from cf_recognition.core.features import FeatureExtractor  # noqa: E402
from cf_recognition.core.pipeline import RecognitionPipeline  # noqa: E402
from cf_recognition.errors import CFRecognitionError  # noqa: E402
from cf_recognition.io.cdr import LabelledValuesCdr, string_cdr  # noqa: E402
from cf_recognition.io.cdr import stamp_ns as stamp_to_ns  # noqa: E402
from cf_recognition.ros.recognizer_node import PARAMETER_DEFAULTS, PARAMETERS, RecognizerNode  # noqa: E402
from cf_recognition.ros.ros_convert import (  # noqa: E402
    labelled_values_to_dict,
    pose_stamped,
    read_pose_cdr,
    read_wrench_cdr,
    wrench_stamped,
)
from cf_recognition.training import PAPER, Fixed, fit_classifier  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 10_000_000
WAIT_S = 5.0


# --------------------------------------------------------------------------- synthetic data
@dataclass
class Stream:
    """Samples in time order: wrench (n, 6), position (n, 3), quaternion_xyzw (n, 4)."""

    wrench: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    labels: np.ndarray

    def __len__(self) -> int:
        return len(self.labels)


def synthetic_stream(labels: tuple[str, ...], n_per_segment: int, n_segments: int,
                     seed: int) -> Stream:
    """Segments cycling through ``labels``; neighbouring CFs overlap, so the classifier errs
    sometimes (the node must reproduce its errors too). Tool pointing down (roll ~180 deg),
    random quaternion signs."""
    rng = np.random.default_rng(seed)
    base = Rotation.from_euler('x', 180.0, degrees=True)
    w, p, q, lab = [], [], [], []
    for segment in range(n_segments):
        k = segment % len(labels)
        n = n_per_segment
        force = np.array([1.0 * k, -0.5 * k, -3.0 * k, 0.05 * k, -0.02 * k, 0.01 * k])
        w.append(force + rng.normal(scale=[1.0, 1.0, 2.0, 0.04, 0.04, 0.02], size=(n, 6)))
        p.append(np.array([0.75, 0.45, 0.30 - 0.004 * k])
                 + rng.normal(scale=0.002, size=(n, 3)))
        tilt = Rotation.from_rotvec(np.deg2rad(np.array([0.0, 2.0 * k, 0.0])
                                               + rng.normal(scale=1.5, size=(n, 3))))
        quat = (base * tilt).as_quat()
        quat[rng.random(n) < 0.3] *= -1.0
        q.append(quat)
        lab += [labels[k]] * n
    return Stream(np.vstack(w), np.vstack(p), np.vstack(q), np.array(lab))


def fit_and_save(path: Path, labels: tuple[str, ...], seed: int,
                 rejection_quantile: float | None = None) -> Path:
    """Fit a CFClassifier on synthetic data and save it (the way the trainer does)."""
    train = synthetic_stream(labels, 120, 2 * len(labels), seed)
    extractor = FeatureExtractor.fitted(train.quaternion)
    features = extractor.transform(train.wrench, train.position, train.quaternion)
    classifier = fit_classifier(features, train.labels, recipe=PAPER.replace(
        selection=Fixed(2), seed=seed, rejection_quantile=rejection_quantile))
    model_io.save_model(model_io.CFModel(classifier=classifier, extractor=extractor,
                                         metadata={'source': 'test_recognizer_node',
                                                   'seed': seed, 'dwell_time_s': 0.3}), path)
    return path


def offline(path: Path, stream: Stream):
    """The core's offline answer: (predicted labels, log-likelihoods (n, n_cf), model)."""
    model = model_io.load_model(path)
    features = model.extractor.transform(stream.wrench, stream.position, stream.quaternion)
    return (model.classifier.predict(features), model.classifier.log_likelihoods(features),
            model)


LABELS_A = ('fs', 'v-f', 'e-f', 'f-f')
LABELS_B = ('fs', 'f-f', '2f-2f')


@pytest.fixture(scope='module')
def models(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp('models')
    return {'a': fit_and_save(folder / 'a.npz', LABELS_A, seed=3),
            'b': fit_and_save(folder / 'b.npz', LABELS_B, seed=4)}


@pytest.fixture(scope='module')
def stream_a() -> Stream:
    return synthetic_stream(LABELS_A, 25, 8, seed=11)


# ------------------------------------------------------------------------ in-process harness
class Peer:
    """A test node in the recognizer's Context: publishes the inputs, collects the outputs."""

    def __init__(self, context, node: RecognizerNode | None, namespace: str = '/') -> None:
        self.node = node
        self.peer = rclpy.create_node('recognizer_test_peer', context=context,
                                      namespace=namespace)
        self.executor = SingleThreadedExecutor(context=context)
        if node is not None:
            self.executor.add_node(node)
        self.executor.add_node(self.peer)
        self.wrench_pub = self.peer.create_publisher(WrenchStamped, 'fri/wrench', 10)
        self.pose_pub = self.peer.create_publisher(PoseStamped, 'fri/pose', 10)
        self.cfs: list[str] = []
        self.log_likelihoods: list[DiagnosticArray] = []
        self.posteriors: list[DiagnosticArray] = []
        self.diagnostics: list[DiagnosticStatus] = []
        self.output_subs = [
            self.peer.create_subscription(String, 'recognizer/contact_formation',
                                          lambda m: self.cfs.append(m.data), 100),
            self.peer.create_subscription(DiagnosticArray, 'recognizer/log_likelihoods',
                                          self.log_likelihoods.append, 100),
            self.peer.create_subscription(DiagnosticArray, 'recognizer/posterior',
                                          self.posteriors.append, 100)]
        self.peer.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)
        self.reload = self.peer.create_client(Trigger, 'recognizer/reload_model')
        self._first_unconfirmed = False

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.diagnostics += [s for s in msg.status if 'recognizer' in s.name]

    def spin_until(self, predicate, timeout_s: float = WAIT_S) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def wait_connected(self) -> None:
        """Until every input writer and output reader is matched with its peer (the
        matched counts of the DDS endpoints, not the graph's: a discovered but unmatched
        best-effort endpoint loses the first messages)."""
        def matched() -> bool:
            ours = (self.wrench_pub.get_subscription_count() >= 1
                    and self.pose_pub.get_subscription_count() >= 1
                    and all(sub.get_publisher_count() >= 1 for sub in self.output_subs))
            if self.node is None:  # another process: its side is checked by feed's retry
                return ours
            theirs = (self.node._wrench_sub.get_publisher_count() >= 1
                      and self.node._pose_sub.get_publisher_count() >= 1)
            return ours and theirs
        assert self.spin_until(matched, timeout_s=10.0), 'recognizer and test peer never matched'
        self._first_unconfirmed = self.node is None

    def send(self, stamp_ns: int, stream: Stream, i: int, *, wrench_frame: str = 'tool',
             pose_frame: str = 'base', wrench=None, position=None, quaternion=None) -> None:
        """Publish sample i (pose first, then the wrench that completes the pair)."""
        self.pose_pub.publish(pose_stamped(
            stamp_ns, stream.position[i] if position is None else position,
            stream.quaternion[i] if quaternion is None else quaternion, pose_frame))
        self.wrench_pub.publish(wrench_stamped(
            stamp_ns, stream.wrench[i] if wrench is None else wrench, wrench_frame))

    def feed(self, stream: Stream, indices, start_ns: int = START_NS) -> list[str]:
        """Send samples in lockstep (each waits for its CF and posterior); return the CFs."""
        first, first_posterior = len(self.cfs), len(self.posteriors)
        for n, i in enumerate(indices):
            self.send(start_ns + n * PERIOD_NS, stream, i)
            if self._first_unconfirmed:
                # A node in another process may match our writers a little after we matched
                # its reader: repeat the first sample until an answer proves the path (a
                # repeat that arrives after all is dropped there as a repeated stamp). 20 s
                # at most: a node started beside two busy cores once needed more than 10.
                for _ in range(40):
                    if self.spin_until(lambda: len(self.cfs) > first, timeout_s=0.5):
                        break
                    self.send(start_ns, stream, i)
                self._first_unconfirmed = False
            assert self.spin_until(lambda: len(self.cfs) > first + n
                                   and len(self.posteriors) > first_posterior + n), \
                f'no output for sample {i}'
        return self.cfs[first:]

    def latest_diagnostics(self, predicate=lambda s: True, timeout_s: float = 3.0) -> dict:
        """Values of the next /diagnostics status that satisfies ``predicate``."""
        start = len(self.diagnostics)
        found: list[DiagnosticStatus] = []

        def arrived() -> bool:
            found[:] = [s for s in self.diagnostics[start:] if predicate(s)]
            return bool(found)
        assert self.spin_until(arrived, timeout_s), 'no matching /diagnostics status'
        status = found[-1]
        return {'level': status.level, 'message': status.message,
                **{kv.key: kv.value for kv in status.values}}

    def close(self) -> None:
        self.executor.shutdown()
        self.peer.destroy_node()
        if self.node is not None:
            self.node.destroy_node()


def start(context, model_path: Path, **params) -> Peer:
    overrides = [Parameter('model_path', value=str(model_path)),
                 Parameter('diagnostics_period_s', value=0.2)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    node = RecognizerNode(context=context, parameter_overrides=overrides)
    peer = Peer(context, node)
    peer.wait_connected()
    return peer


# ------------------------------------------------------------------------------------ tests
@pytest.mark.parametrize('frame_id', ['', 'a', 'tool', 'base_link', 'tool0_frame'])
def test_serialized_inputs_read_like_the_messages(frame_id):
    """The raw-CDR fast path reads what rclpy serialized, for every frame_id padding."""
    wrench = [1.5, -2.25, 3e-3, -4.0, 5.5, -6e5]
    out = np.zeros(6)
    buf = serialize_message(wrench_stamped(START_NS + 123, wrench, frame_id))
    assert read_wrench_cdr(buf, out) == (START_NS + 123, frame_id.encode(), None)
    assert out.tolist() == wrench
    pose_out = np.zeros(7)
    q = [0.5, -0.5, 0.5, 0.5]
    buf = serialize_message(pose_stamped(-3 * PERIOD_NS, [0.1, 0.2, -0.3], q, frame_id))
    assert read_pose_cdr(buf, pose_out, 1e-3) == (-3 * PERIOD_NS, frame_id.encode(), None)
    assert pose_out.tolist() == [0.1, 0.2, -0.3] + q
    for quaternion, reason in (([0, 0, 0, 0], 'zero_quaternion'),
                               ([0, 0, 0, 1.01], 'unnormalised_quaternion'),
                               ([0, 0, math.nan, 1], 'non_finite')):
        buf = serialize_message(pose_stamped(0, [0, 0, 0], quaternion, frame_id))
        assert read_pose_cdr(buf, pose_out, 1e-3)[2] == reason
    buf = serialize_message(wrench_stamped(0, [0, 0, 0, 0, math.inf, 0], frame_id))
    assert read_wrench_cdr(buf, out)[2] == 'non_finite' and out.tolist() == wrench
    assert read_wrench_cdr(b'\x00\x01\x00\x00\x01', out)[2] == 'malformed'


def test_serialized_outputs_deserialize_to_the_labelled_messages():
    labels = ('fs', 'v-f', 'ef-2f', '2f-2f', 'a-much-longer-label')
    for name, values in (('posterior', [0.5, 1e-300, 0.125, 0.0, 1.0 / 3.0]),
                         ('log_likelihoods', [-1.5, -1e6, 3.25, -math.inf, math.nan])):
        buf = LabelledValuesCdr(name, labels, 'model123').serialize(START_NS + 7, values)
        msg = deserialize_message(buf, DiagnosticArray)
        assert stamp_to_ns(msg.header.stamp) == START_NS + 7 and msg.header.frame_id == ''
        (status,) = msg.status
        assert (status.level, status.name, status.message, status.hardware_id) == (
            DiagnosticStatus.OK, name, '', 'model123')
        assert [kv.key for kv in status.values] == list(labels)
        assert [kv.value for kv in status.values] == [f'{v:.6g}' for v in values]
    for label in labels + ('unknown', ''):
        assert deserialize_message(string_cdr(label), String).data == label


def test_yaml_defaults_equal_the_declared_ones_and_descriptors_say_what_is_live():
    config = yaml.safe_load((REPO / 'config' / 'recognizer.yaml').read_text())
    # a double-array parameter is declared from an empty tuple, written [] in YAML
    assert config['/**/recognizer']['ros__parameters'] == {
        k: list(v) if isinstance(v, tuple) else v for k, v in PARAMETER_DEFAULTS.items()}
    read_only = {p.name for p in PARAMETERS if p.descriptor().read_only}
    assert read_only == {'max_pending', 'qos_depth', 'diagnostics_period_s', 'fixture_topic',
                         'fixture_estimation', 'fixture_wait_s', 'managed'}
    assert all(p.descriptor().description for p in PARAMETERS)
    tol = next(p for p in PARAMETERS if p.name == 'pair_tolerance_s').descriptor()
    assert tol.floating_point_range[0].from_value == 0.0


def test_stream_gives_the_offline_predictions_sample_for_sample(harness, models, stream_a):
    predicted, log_likelihoods, model = offline(models['a'], stream_a)
    assert len(set(predicted)) >= 3, 'the test stream should exercise several CFs'
    assert (predicted != stream_a.labels).any(), 'overlapping CFs: some offline errors expected'
    # A generous stale timeout: the OK level checked below must not depend on how soon the
    # next /diagnostics comes on a busy machine.
    peer = harness(models['a'], stale_timeout_s=10.0)
    cfs = peer.feed(stream_a, range(len(stream_a)))
    assert cfs == list(predicted)
    # Per-CF values, labelled, stamped with the input stamp; posterior sums to one.
    assert len(peer.log_likelihoods) == len(peer.posteriors) == len(stream_a)
    for n, (ll_msg, post_msg) in enumerate(zip(peer.log_likelihoods, peer.posteriors)):
        assert stamp_to_ns(ll_msg.header.stamp) == START_NS + n * PERIOD_NS
        assert stamp_to_ns(post_msg.header.stamp) == START_NS + n * PERIOD_NS
        values = labelled_values_to_dict(ll_msg)
        assert list(values) == list(model.labels)
        np.testing.assert_allclose(list(values.values()), log_likelihoods[n], rtol=1e-5,
                                   atol=1e-5)
        posterior = labelled_values_to_dict(post_msg)
        assert sum(posterior.values()) == pytest.approx(1.0, abs=1e-5)
        assert max(posterior, key=posterior.get) == predicted[n]
    diag = peer.latest_diagnostics(lambda s: s.values and any(
        kv.key == 'processed' and kv.value == str(len(stream_a)) for kv in s.values))
    assert diag['model_id'] == model.model_id
    assert diag['contact_formation'] == predicted[-1]
    assert diag['invalid'] == '0' and diag['unpaired'] == '0'
    assert diag['level'] == DiagnosticStatus.OK
    assert float(diag['latency_p50_ms']) > 0.0
    assert peer.node.processed == len(stream_a)


# The NaN-score sample makes numpy warn (overflow, invalid value) in the core's scoring.
@pytest.mark.filterwarnings('ignore::RuntimeWarning')
def test_bad_messages_are_counted_and_the_node_keeps_going(harness, models, stream_a):
    predicted, _, _ = offline(models['a'], stream_a)
    peer = harness(models['a'], expected_wrench_frame='tool', expected_pose_frame='base',
                   warn_throttle_s=60.0)
    stamp = START_NS
    peer.send(stamp, stream_a, 0)
    assert peer.spin_until(lambda: len(peer.cfs) == 1)
    bad = [
        dict(wrench=[math.nan, 0, 0, 0, 0, 0]),                 # wrench non_finite
        dict(position=[0.5, math.inf, 0.2]),                   # pose non_finite
        dict(quaternion=[0.0, 0.0, 0.0, 0.0]),                 # zero_quaternion
        dict(quaternion=[0.0, 0.0, 0.0, 1.2]),                 # unnormalised_quaternion
        dict(wrench_frame='world'),                            # unexpected_frame_id
    ]
    # Paced (a burst of best-effort messages may lose some in transit, which is not the
    # point here): each bad message is counted before the next goes out.
    for k, broken in enumerate(bad):
        peer.send(stamp + (k + 1) * PERIOD_NS, stream_a, 0, **broken)
        assert peer.spin_until(lambda: peer.node.invalid_total() == k + 1), broken
    peer.send(stamp - PERIOD_NS, stream_a, 0)                  # both streams go backwards
    assert peer.spin_until(lambda: peer.node.invalid_total() == len(bad) + 2)
    counts = {reason: list(c) for reason, c in peer.node.invalid.items()}
    # Per reason, per stream (wrench, pose).
    assert counts == {'non_finite_score': [0, 0], 'non_finite': [1, 1], 'zero_quaternion': [0, 1],
                      'unnormalised_quaternion': [0, 1], 'unexpected_frame_id': [1, 0],
                      'stamp_backwards': [1, 1], 'stamp_repeated': [0, 0], 'malformed': [0, 0],
                      'no_fixture_pose': [0, 0]}
    # Nothing was published for them: the node is alive and continues with good samples.
    cfs = peer.feed(stream_a, range(1, 40), start_ns=stamp + 100 * PERIOD_NS)
    assert [peer.cfs[0]] + cfs == list(predicted[:40])
    # A finite sample far outside every CF (-inf for all) is a decision, not a bad message:
    # 'unknown', with or without rejection (as CFClassifier.predict and the evaluator).
    peer.send(stamp + 200 * PERIOD_NS, stream_a, 0, position=[1e200, 0.0, 0.0])
    assert peer.spin_until(lambda: len(peer.cfs) == 41)
    assert peer.cfs[-1] == UNKNOWN
    diag = peer.latest_diagnostics(lambda s: any(kv.key == 'processed' and kv.value == '41'
                                                 for kv in s.values))
    assert diag['invalid'] == '7' and diag['invalid_non_finite_score'] == '0'
    assert diag['invalid_non_finite'] == '2' and diag['invalid_stamp_backwards'] == '2'
    assert diag['invalid_unexpected_frame_id'] == '1'
    # Unpaired partners of the dropped messages (the good halves) are counted as such.
    assert int(diag['unpaired']) >= 1


def test_stale_pose_stops_publishing_and_is_reported(harness, models, stream_a):
    peer = harness(models['a'], stale_timeout_s=0.2, pair_tolerance_s=0.05)
    peer.feed(stream_a, range(10))
    n_before = len(peer.cfs)
    # The pose stream stops; wrenches go on (stamps close to the last pose) until the node
    # reports the pose stale (bounded).
    k = 10
    start = len(peer.diagnostics)

    def pose_stale_statuses() -> list[DiagnosticStatus]:
        return [s for s in peer.diagnostics[start:]
                if any(kv.key == 'stale' and kv.value == 'pose' for kv in s.values)]
    deadline = time.monotonic() + WAIT_S
    while not pose_stale_statuses():
        assert time.monotonic() < deadline, 'the silent pose stream was never reported stale'
        peer.wrench_pub.publish(wrench_stamped(START_NS + k * PERIOD_NS, stream_a.wrench[k]))
        k += 1
        peer.spin_until(pose_stale_statuses, timeout_s=0.01)
    status = pose_stale_statuses()[0]
    diag = {'level': status.level, 'message': status.message}
    assert diag['level'] == DiagnosticStatus.WARN
    assert 'stale' in diag['message']
    # At most the wrench right after the last pose (within the 50 ms tolerance, received
    # before the timeout) was paired; nothing after the pose went stale.
    assert len(peer.cfs) - n_before <= 1
    assert peer.node.pairer.stale_streams() == ('pose',)
    # The pose stream comes back: outputs resume.
    peer.feed(stream_a, range(20, 25), start_ns=START_NS + (k + 10) * PERIOD_NS)
    diag = peer.latest_diagnostics(lambda s: any(kv.key == 'stale' and kv.value == ''
                                                 for kv in s.values))
    assert diag['level'] == DiagnosticStatus.OK


def _call_reload(peer: Peer) -> Trigger.Response:
    assert peer.reload.wait_for_service(timeout_sec=5.0)
    future = peer.reload.call_async(Trigger.Request())
    assert peer.spin_until(future.done)
    return future.result()


def test_reload_service_swaps_a_good_model_and_keeps_the_old_on_failure(
        harness, models, stream_a, tmp_path):
    path = tmp_path / 'live.npz'
    path.write_bytes(models['a'].read_bytes())
    peer = harness(path)
    id_a = peer.node.engine.model_id
    peer.feed(stream_a, range(5))

    # A good new model at the same path.
    path.write_bytes(models['b'].read_bytes())
    response = _call_reload(peer)
    predicted_b, _, model_b = offline(path, stream_a)
    assert response.success, response.message
    assert model_b.model_id in response.message and model_b.model_id != id_a
    assert peer.node.engine.labels == tuple(model_b.labels)
    assert peer.feed(stream_a, range(30), start_ns=START_NS + 100 * PERIOD_NS) == list(
        predicted_b[:30])

    # A broken file: refused, the old (model b) stays and keeps working, failure reported.
    path.write_bytes(b'this is not a model file')
    response = _call_reload(peer)
    assert not response.success
    assert model_b.model_id in response.message and str(path) in response.message
    assert peer.node.engine.model_id == model_b.model_id
    assert peer.feed(stream_a, range(30, 40), start_ns=START_NS + 200 * PERIOD_NS) == list(
        predicted_b[30:40])
    diag = peer.latest_diagnostics(lambda s: any(kv.key == 'reload_failures' and kv.value == '1'
                                                 for kv in s.values))
    assert diag['model_id'] == model_b.model_id and str(path) in diag['last_reload_error']
    assert diag['level'] == DiagnosticStatus.WARN


def test_model_path_parameter_reloads_or_is_refused(harness, models, stream_a, tmp_path):
    peer = harness(models['a'])
    id_a = peer.node.engine.model_id
    missing = tmp_path / 'nope.npz'
    result = peer.node.set_parameters([Parameter('model_path', value=str(missing))])[0]
    assert not result.successful and 'nope.npz' in result.reason
    assert peer.node.get_parameter('model_path').value == str(models['a'])
    assert peer.node.engine.model_id == id_a and peer.node.reload_failures == 1

    result = peer.node.set_parameters([Parameter('model_path', value=str(models['b']))])[0]
    assert result.successful, result.reason
    predicted_b, _, model_b = offline(models['b'], stream_a)
    assert peer.node.engine.model_id == model_b.model_id
    assert peer.feed(stream_a, range(20)) == list(predicted_b[:20])


def test_live_parameter_changes_take_effect(harness, models, stream_a):
    peer = harness(models['a'])
    peer.send(START_NS, stream_a, 0, pose_frame='world')
    assert peer.spin_until(lambda: len(peer.cfs) == 1)  # any frame accepted by default
    assert peer.node.set_parameters([Parameter('expected_pose_frame', value='base'),
                                     Parameter('publish_values', value=False)])[0].successful
    peer.send(START_NS + PERIOD_NS, stream_a, 1, pose_frame='world')
    assert peer.spin_until(lambda: peer.node.invalid['unexpected_frame_id'] == [0, 1])
    n_posteriors = len(peer.posteriors)
    peer.send(START_NS + 2 * PERIOD_NS, stream_a, 2, pose_frame='base')
    assert peer.spin_until(lambda: len(peer.cfs) == 2)
    # Values back on: the next sample's posterior arrives, and it is the first since the
    # change (the outputs are reliable and in order), so sample 2 published only its CF.
    assert peer.node.set_parameters([Parameter('publish_values', value=True)])[0].successful
    peer.send(START_NS + 3 * PERIOD_NS, stream_a, 3, pose_frame='base')
    assert peer.spin_until(lambda: len(peer.cfs) == 3 and len(peer.posteriors) > n_posteriors)
    assert [stamp_to_ns(m.header.stamp) for m in peer.posteriors[n_posteriors:]] == \
        [START_NS + 3 * PERIOD_NS]


def test_post_processing_changes_are_not_reloads(harness, models):
    """smoothing / dwell_time_s rebuild the post-processing of the same model: no reload is
    counted, and the log says what changed instead of 'model X -> X'."""
    peer = harness(models['a'])
    model_id = peer.node.engine.model_id
    logged: list[str] = []
    logger = peer.node.get_logger()
    info = logger.info
    logger.info = lambda text, **kw: (logged.append(text), info(text, **kw))[1]
    try:
        assert peer.node.set_parameters_atomically(
            [Parameter('smoothing', value='hmm'), Parameter('dwell_time_s', value=0.5)]
        ).successful
    finally:
        logger.info = info
    assert peer.node.engine.smoother is not None and peer.node.engine.model_id == model_id
    assert peer.node.reloads == 0
    assert logged == [f"model {model_id} kept; smoothing 'none' -> 'hmm', "
                      'dwell_time_s 0.0 -> 0.5']
    diag = peer.latest_diagnostics(lambda s: any(kv.key == 'smoothing' and kv.value == 'hmm'
                                                 for kv in s.values))
    assert diag['reloads'] == '0' and diag['model_id'] == model_id
    # a real reload still counts
    assert _call_reload(peer).success and peer.node.reloads == 1


@pytest.mark.parametrize('name,value,message', [
    ('smoothing', 'kalman', 'one of'),
    ('pair_tolerance_s', -0.1, 'pair_tolerance_s out of range Min: 0.0, Max: 0.5'),
    ('dwell_time_s', math.nan, 'dwell_time_s out of range'),
    ('qos_depth', 20, 'read-only'),
])
def test_bad_parameter_changes_are_refused(harness, models, name, value, message):
    peer = harness(models['a'])
    before = peer.node.get_parameter(name).value
    result = peer.node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    assert message in result.reason
    assert peer.node.get_parameter(name).value == before


@pytest.mark.parametrize('dwell_time_s', [0.0, 0.05])
def test_hmm_smoothing_follows_the_offline_filter(harness, models, stream_a, dwell_time_s):
    """0 takes the model's dwell time (the trainer's metadata), as the evaluator does."""
    smoothing = pytest.importorskip('cf_recognition.core.smoothing')
    _, log_likelihoods, model = offline(models['a'], stream_a)
    assert model.metadata['dwell_time_s'] == 0.3
    hmm = smoothing.StickyHMM(len(model.labels), dwell_time_s=dwell_time_s or 0.3,
                              sample_rate_hz=100.0, initial=model.classifier.log_priors_)
    log_post = hmm.filter(log_likelihoods)
    expected = [model.labels[i] for i in log_post.argmax(axis=1)]
    assert expected != list(offline(models['a'], stream_a)[0]), 'smoothing should matter'
    peer = harness(models['a'], smoothing='hmm', dwell_time_s=dwell_time_s)
    assert peer.feed(stream_a, range(len(stream_a))) == expected
    posterior = np.array([list(labelled_values_to_dict(m).values()) for m in peer.posteriors])
    np.testing.assert_allclose(posterior, np.exp(log_post), rtol=1e-5, atol=1e-6)


def test_unknown_rejection_follows_the_pipeline(harness, models, stream_a, tmp_path):
    path = fit_and_save(tmp_path / 'reject.npz', LABELS_A, seed=3, rejection_quantile=0.01)
    # The stream plus samples no CF explains (a 60 N push sideways).
    odd = Stream(stream_a.wrench.copy(), stream_a.position, stream_a.quaternion,
                 stream_a.labels)
    odd.wrench[::7, 0] += 60.0
    model = model_io.load_model(path)
    # the pipeline's rejection (thresholds and the switch hold), as evaluate decides
    expected = RecognitionPipeline(model, reject_unknown=True).run(
        np.arange(len(odd)), odd.wrench, odd.position, odd.quaternion).labels.tolist()
    assert expected.count(UNKNOWN) >= len(odd) // 7
    features = model.extractor.transform(odd.wrench, odd.position, odd.quaternion)
    by_thresholds = list(model.classifier.predict(features, reject_unknown=True))
    assert model.classifier.switch_hold_['samples'] >= 1
    assert expected.count(UNKNOWN) > by_thresholds.count(UNKNOWN)  # the hold after switches
    peer = harness(path, reject_unknown=True)
    assert peer.feed(odd, range(len(odd))) == expected
    diag = peer.latest_diagnostics(lambda s: any(kv.key == 'switch_hold_samples'
                                                 for kv in s.values))
    assert diag['switch_hold_samples'] == str(model.classifier.switch_hold_['samples'])


def test_unknown_rejection_needs_a_model_with_thresholds(rclpy_context, models):
    with pytest.raises(CFRecognitionError, match='rejection thresholds'):
        RecognizerNode(context=rclpy_context, parameter_overrides=[
            Parameter('model_path', value=str(models['a'])),
            Parameter('reject_unknown', value=True)])


def test_turning_rejection_on_for_a_model_without_thresholds_is_refused_live(harness, models,
                                                                           stream_a):
    peer = harness(models['a'])
    result = peer.node.set_parameters([Parameter('reject_unknown', value=True)])[0]
    assert not result.successful and 'no rejection thresholds' in result.reason
    assert peer.node.get_parameter('reject_unknown').value is False
    # the node keeps recognising with its model as before
    assert peer.feed(stream_a, range(20)) == list(offline(models['a'], stream_a)[0][:20])


# --------------------------------------------------------------------------- cross-process
def _node_command(*ros_args: str) -> list[str]:
    return [sys.executable, '-m', 'cf_recognition.ros.recognizer_node', '--ros-args', *ros_args]


@pytest.mark.parametrize('case', ['missing', 'empty', 'garbage'])
def test_no_usable_model_exits_non_zero_with_one_line(case, ros_domain_id, tmp_path):
    args = {'missing': ['-p', f'model_path:={tmp_path / "absent.npz"}'],
            'empty': [],
            'garbage': ['-p', f'model_path:={tmp_path / "garbage.npz"}']}[case]
    (tmp_path / 'garbage.npz').write_bytes(b'not a zip')
    done = subprocess.run(_node_command(*args), capture_output=True, text=True, timeout=30,
                          env=dict(os.environ))
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith('recognizer: error: ')
    assert {'missing': 'absent.npz', 'empty': 'model_path:=',
            'garbage': 'garbage.npz'}[case] in lines[0]


def test_separate_process_over_dds(rclpy_context, models, stream_a):
    predicted, _, model = offline(models['a'], stream_a)
    process = subprocess.Popen(
        _node_command('--params-file', str(REPO / 'config' / 'recognizer.yaml'),
                      '-p', f'model_path:={models["a"]}', '-p', 'diagnostics_period_s:=0.2'),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    peer = Peer(rclpy_context, None)
    try:
        peer.wait_connected()
        assert peer.feed(stream_a, range(len(stream_a))) == list(predicted)
        diag = peer.latest_diagnostics(lambda s: any(
            kv.key == 'processed' and kv.value == str(len(stream_a)) for kv in s.values))
        assert diag['model_id'] == model.model_id
        # Reload and a refused model_path change, through the real services.
        assert _call_reload(peer).success
        params = AsyncParameterClient(peer.peer, 'recognizer')
        assert params.wait_for_services(timeout_sec=5.0)
        future = params.set_parameters([Parameter('model_path', value='/nonexistent.npz')])
        assert peer.spin_until(future.done)
        (result,) = future.result().results
        assert not result.successful and '/nonexistent.npz' in result.reason
        future = params.get_parameters(['model_path'])
        assert peer.spin_until(future.done)
        assert future.result().values[0].string_value == str(models['a'])
    finally:
        peer.close()
        process.send_signal(signal.SIGINT)
        try:
            _, stderr = process.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            raise
    assert process.returncode == 0, stderr


def test_param_checks_follow_the_declared_constraints():
    """One validation from Param for both nodes: every range and choice is enforced, the
    defaults pass (what rclpy does not check itself: choices, NaN at start-up)."""
    from cf_recognition.ros.node_params import ParameterError, check_settings

    sim_node = pytest.importorskip('cf_sim_bridge.sim_node')
    for params in (PARAMETERS, sim_node.PARAMETERS):
        check_settings(params, {p.name: p.default for p in params})
        for spec in params:
            bad = []
            if spec.range is not None:
                low, high = spec.range
                bad += [low - 1, high + 1] + ([math.nan] if isinstance(spec.default, float)
                                              else [])
            if spec.choices:
                bad.append('not-a-choice')
            for value in bad:
                with pytest.raises(ParameterError, match=spec.name):
                    spec.check(value)

"""The stand's pose of a fixture-relative model in the recognizer: no silent node, and a
registration that follows the model on every reload.

- a recognizer process fed without any stand pose assumes the training stand recorded in
  the model after ``fixture_wait_s``, says so once in its log and as a WARN in /diagnostics,
  and answers; a pose that arrives later wins from the next sample on;
- with ``fixture_estimation`` every reload rebuilds the registration with the new model.

Models are fitted on synthetic samples given in the stand's frame and moved onto a stand in
the base frame (test_recognizer_node's stream, two stands).
"""
from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from test_recognizer_node import (  # noqa: E402
    LABELS_A,
    LABELS_B,
    START_NS,
    Peer,
    Stream,
    start,
    synthetic_stream,
)

from cf_recognition.core import model_io  # noqa: E402
from cf_recognition.core.features import FeatureExtractor, quaternion_product  # noqa: E402
from cf_recognition.core.fixture import FixturePose  # noqa: E402
from cf_recognition.training import PAPER, Fixed, fit_classifier  # noqa: E402

CORNER = (0.75, 0.45, 0.0)
HOME = FixturePose.from_offset_yaw(CORNER)
#: a stand moved far enough that the training stand gives other decisions on its samples
MOVED = FixturePose.from_offset_yaw(CORNER, (0.03, -0.02, 0.004), 8.0)
WAIT_S = 1.0


def _on_stand(stream: Stream, stand: FixturePose) -> Stream:
    """A stream whose poses are given in the stand's frame, put into the base frame."""
    rotation = stand.rotation
    position = stream.position @ rotation.T + np.asarray(stand.position_m)
    quaternion = np.array([quaternion_product(stand.quaternion_xyzw, q)
                           for q in stream.quaternion])
    return Stream(stream.wrench, position, quaternion, stream.labels)


def _in_stand_frame(stream: Stream) -> Stream:
    """Samples relative to a stand at the origin: the synthetic stream around (0, 0, 0.3)."""
    return Stream(stream.wrench, stream.position - np.array([0.75, 0.45, 0.0]),
                  stream.quaternion, stream.labels)


def fit_fixture_model(path, labels, seed: int, stand: FixturePose):
    """A fixture-relative model trained on ``stand`` (recorded as its training stand)."""
    train = _on_stand(_in_stand_frame(synthetic_stream(labels, 120, 2 * len(labels), seed)),
                      stand)
    extractor = FeatureExtractor.fitted(train.quaternion, 'fixture', stand)
    features = extractor.transform(train.wrench, train.position, train.quaternion,
                                   fixture=stand)
    classifier = fit_classifier(features, train.labels, recipe=PAPER.replace(
        selection=Fixed(2), seed=seed, rejection_quantile=None))
    return model_io.save_model(model_io.CFModel(classifier=classifier, extractor=extractor,
                                                metadata={'source': 'test_recognizer_stand'}),
                               path)


def _drain(peer: Peer, quiet_s: float = 0.5, limit_s: float = 5.0) -> None:
    """Spin until no new answer has come for ``quiet_s`` (at most ``limit_s``)."""
    deadline = time.monotonic() + limit_s
    count = -1
    while count != len(peer.cfs) and time.monotonic() < deadline:
        count = len(peer.cfs)
        peer.spin_until(lambda: len(peer.cfs) > count, timeout_s=quiet_s)


def _predict(path, stream: Stream, stand: FixturePose) -> list[str]:
    model = model_io.load_model(path)
    return list(model.classifier.predict(model.extractor.transform(
        stream.wrench, stream.position, stream.quaternion, fixture=stand)))


@pytest.fixture(scope='module')
def fixture_model(tmp_path_factory):
    return fit_fixture_model(tmp_path_factory.mktemp('stand') / 'home.npz', LABELS_A, 3, HOME)


def test_a_node_without_a_stand_pose_assumes_the_training_stand_then_takes_a_late_pose(
        rclpy_context, fixture_model):
    stream = _on_stand(_in_stand_frame(synthetic_stream(LABELS_A, 6, 4, seed=11)), MOVED)
    at_home, on_moved = _predict(fixture_model, stream, HOME), _predict(fixture_model, stream,
                                                                       MOVED)
    assert at_home != on_moved     # the two stands are told apart by the outputs below
    process = subprocess.Popen(
        [sys.executable, '-m', 'cf_recognition.ros.recognizer_node', '--ros-args',
         '-p', f'model_path:={fixture_model}', '-p', 'diagnostics_period_s:=0.2',
         '-p', f'fixture_wait_s:={WAIT_S}'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
    peer = Peer(rclpy_context, None)
    stamped: list[JointState] = []
    peer.peer.create_subscription(JointState, 'recognizer/contact_formation_stamped',
                                  stamped.append, 100)
    try:
        peer.wait_connected()
        # Samples at 100 Hz from now on, none with a stand pose: an answer within the wait
        # plus one second.
        sent_at = time.monotonic()
        n = 0
        while not peer.cfs and time.monotonic() - sent_at < WAIT_S + 1.0:
            peer.send(START_NS + n * 10_000_000, stream, n % len(stream))
            n += 1
            peer.spin_until(lambda: bool(peer.cfs), timeout_s=0.01)
        answered_s = time.monotonic() - sent_at
        assert peer.cfs, f'no answer {answered_s:.2f} s after the first sample'
        diag = peer.latest_diagnostics(lambda s: 'training stand' in s.message)
        assert diag['level'] == b'\x01'
        assert diag['fixture_source'] == 'training stand' and diag['fixture_assumed'] == 'True'
        # the answers are the training stand's (once the answers to the samples sent while
        # waiting have all arrived: feed counts the answers that come after it starts)
        _drain(peer)
        later = START_NS + 10_000_000_000
        assert peer.feed(stream, range(len(stream)), start_ns=later) == at_home
        assert stamped and stamped[-1].name[0] == at_home[-1]
        # a stand pose that arrives now wins from the next sample on
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pub = peer.peer.create_publisher(PoseStamped, 'sim/fixture_pose', qos)
        msg = PoseStamped()
        msg.header.frame_id = 'base'
        p, q = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z = MOVED.position_m
        q.x, q.y, q.z, q.w = MOVED.quaternion_xyzw
        pub.publish(msg)
        diag = peer.latest_diagnostics(lambda s: any(
            kv.key == 'fixture_source' and kv.value == 'topic' for kv in s.values))
        assert diag['level'] == b'\x00' and 'training stand' not in diag['message']
        assert peer.feed(stream, range(len(stream)), start_ns=later + 10_000_000_000) == on_moved
    finally:
        peer.close()
        process.terminate()
        try:
            output, _ = process.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            raise
    assert process.returncode == 0, output
    assert output.count('assuming the training stand') == 1, output


def test_a_pose_within_the_wait_is_used_and_no_stand_is_assumed(rclpy_context, fixture_model):
    stream = _on_stand(_in_stand_frame(synthetic_stream(LABELS_A, 6, 2, seed=12)), MOVED)
    peer = start(rclpy_context, fixture_model, fixture_wait_s=WAIT_S)
    try:
        assert peer.node.set_parameters([Parameter('fixture_pose', value=MOVED.values)])[
            0].successful
        time.sleep(WAIT_S)
        peer.spin_until(lambda: False, timeout_s=0.3)   # the wait's timer, if any, fires
        assert peer.feed(stream, range(len(stream))) == _predict(fixture_model, stream, MOVED)
        assert peer.node.fixture_source == 'parameter' and not peer.node.stand.assumed
    finally:
        peer.close()


def test_a_reload_rebuilds_the_registration_and_the_assumed_stand(rclpy_context, tmp_path,
                                                                  fixture_model):
    elsewhere = FixturePose.from_offset_yaw(CORNER, (-0.02, 0.01, 0.0), -5.0)
    other = fit_fixture_model(tmp_path / 'other.npz', LABELS_B, 4, elsewhere)
    peer = start(rclpy_context, fixture_model, fixture_estimation=True, fixture_topic='')
    try:
        node = peer.node
        before = node.stand.registration
        assert before is not None and before.initial == HOME
        assert '/recognizer/fixture_estimate' in dict(
            node.get_publisher_names_and_types_by_node('recognizer', '/'))
        assert node.set_parameters([Parameter('model_path', value=str(other))])[0].successful
        after = node.stand.registration
        assert after is not before and after.initial == elsewhere
        assert node.engine.fixture == elsewhere and node.fixture_source == 'training stand'
        stream = _on_stand(_in_stand_frame(synthetic_stream(LABELS_B, 6, 3, seed=13)),
                           elsewhere)
        assert peer.feed(stream, range(len(stream))) == _predict(other, stream, elsewhere)
        assert before.updates == 0 and node.reloads == 1
    finally:
        peer.close()
    # without registration: an assumed training stand is the new model's own
    peer = start(rclpy_context, fixture_model, fixture_topic='')
    try:
        node = peer.node
        assert node.stand.assumed and node.engine.fixture == HOME
        node._settings['model_path'] = str(other)
        response = node._on_reload(Trigger.Request(), Trigger.Response())
        assert response.success, response.message
        assert node.engine.fixture == elsewhere and node.fixture_source == 'training stand'
    finally:
        peer.close()

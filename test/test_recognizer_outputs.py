"""The recognizer's numeric outputs, its status read without side effects, and parameter sets
the model's pipeline cannot take (refused, the node goes on).

Real nodes in their own Context and ROS domain (conftest.py), a real model fitted on
synthetic data (test_recognizer_node's helpers).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from test_recognizer_node import (  # noqa: E402
    LABELS_A,
    START_NS,
    fit_and_save,
    offline,
    synthetic_stream,
)

from cf_recognition.io.cdr import NamedValuesCdr  # noqa: E402
from cf_recognition.io.cdr import stamp_ns as stamp_to_ns  # noqa: E402
from cf_recognition.ros.ros_convert import labelled_values_to_dict  # noqa: E402


@pytest.fixture(scope='module')
def model_a(tmp_path_factory):
    return fit_and_save(tmp_path_factory.mktemp('outputs') / 'a.npz', LABELS_A, seed=3)


@pytest.fixture(scope='module')
def stream():
    return synthetic_stream(LABELS_A, 6, 4, seed=11)


def _collect(peer, topic: str) -> list[JointState]:
    got: list[JointState] = []
    sub = peer.peer.create_subscription(JointState, f'recognizer/{topic}', got.append, 100)
    assert peer.spin_until(lambda: sub.get_publisher_count() >= 1, timeout_s=10.0)
    return got


@pytest.mark.parametrize('names', [(), ('a',), ('fs', 'v-f', 'e-f'), ('ab', 'abcd', 'x' * 7)])
@pytest.mark.parametrize('frame_id', ['', 'base'])
def test_named_values_deserialize_to_the_joint_state(names, frame_id):
    values = [math.pi * i - 1e300 for i in range(len(names))]
    stamp = 1_700_000_000_123_456_789
    raw = NamedValuesCdr(names, frame_id).serialize(stamp, values)
    msg = deserialize_message(raw, JointState)
    assert stamp_to_ns(msg.header.stamp) == stamp and msg.header.frame_id == frame_id
    assert list(msg.name) == list(names) and list(msg.position) == values
    assert list(msg.velocity) == [] and list(msg.effort) == []
    # what a bag reader (rosbags) makes of the bytes, and writes back byte for byte
    store = get_typestore(Stores.ROS2_JAZZY)
    back = store.deserialize_cdr(raw, 'sensor_msgs/msg/JointState')
    assert list(back.name) == list(names)
    assert store.serialize_cdr(back, 'sensor_msgs/msg/JointState') == raw


def test_numeric_outputs_carry_the_values_names_and_stamp_of_each_sample(harness, model_a,
                                                                         stream):
    predicted, log_likelihoods, model = offline(model_a, stream)
    peer = harness(model_a)
    posterior = _collect(peer, 'posterior_values')
    scores = _collect(peer, 'log_likelihood_values')
    winners = _collect(peer, 'contact_formation_stamped')
    n = len(stream)
    assert peer.feed(stream, range(n)) == list(predicted)
    assert peer.spin_until(lambda: min(len(posterior), len(scores), len(winners)) == n)
    stamps = [START_NS + i * 10_000_000 for i in range(n)]
    labels = list(model.labels)
    for i in range(n):
        for msg in (posterior[i], scores[i], winners[i]):
            assert stamp_to_ns(msg.header.stamp) == stamps[i]
        assert list(posterior[i].name) == labels == list(scores[i].name)
        np.testing.assert_allclose(scores[i].position, log_likelihoods[i], rtol=1e-12)
        # the same numbers as the labelled text outputs (to their 6 digits)
        text = labelled_values_to_dict(peer.posteriors[i])
        np.testing.assert_allclose(posterior[i].position, [text[c] for c in labels],
                                   rtol=1e-5, atol=1e-300)
        assert math.isclose(sum(posterior[i].position), 1.0, rel_tol=1e-9)
        assert list(winners[i].name) == [predicted[i]]
        assert winners[i].position[0] == labels.index(predicted[i])


def test_the_status_is_read_without_side_effects(harness, model_a, stream):
    """Asking for the status does not restart the rate window: the report after it still
    counts the samples before it (the published report alone moves the window on)."""
    peer = harness(model_a, diagnostics_period_s=60.0)
    node = peer.node
    peer.feed(stream, range(len(stream)))
    first = node.diagnostic_status()
    again = [node.diagnostic_status() for _ in range(3)]
    for status in [first] + again:
        values = {kv.key: kv.value for kv in status.values}
        assert values['processed'] == str(len(stream))
        assert float(values['output_rate_hz']) > 0.0
        assert float(values['wrench_rate_hz']) > 0.0
    assert node.processed == len(stream) and node.invalid_total() == 0
    node._publish_diagnostics()     # a report: the next window starts empty
    values = {kv.key: kv.value for kv in node.diagnostic_status().values}
    assert values['output_rate_hz'] == '0.0' and values['processed'] == str(len(stream))


@pytest.mark.parametrize('bad_dwell', ['abc', -1.0, [1.0, 2.0]])
def test_a_pipeline_the_model_cannot_run_is_refused_and_the_node_goes_on(harness, model_a,
                                                                        stream, bad_dwell):
    """A model whose metadata holds a dwell time the HMM cannot take: switching smoothing to
    hmm, or dwell_time_s to 0 (= the model's) while hmm is on, is refused with the reason."""
    peer = harness(model_a, smoothing='hmm', dwell_time_s=0.5)
    node = peer.node
    node.engine.model.metadata['dwell_time_s'] = bad_dwell
    (result,) = node.set_parameters([Parameter('dwell_time_s', value=0.0)])
    assert not result.successful and 'dwell_time_s' in result.reason
    assert node.get_parameter('dwell_time_s').value == 0.5
    assert node.set_parameters([Parameter('smoothing', value='none')])[0].successful
    assert node.set_parameters([Parameter('dwell_time_s', value=0.0)])[0].successful
    (result,) = node.set_parameters([Parameter('smoothing', value='hmm')])
    assert not result.successful and "smoothing='hmm'" in result.reason
    assert node.get_parameter('smoothing').value == 'none'
    assert node.engine.smoother is None and node.reloads == 0
    # still recognizing, with the settings in force
    predicted, _, _ = offline(model_a, stream)
    assert peer.feed(stream, range(3)) == list(predicted[:3])


def test_the_readable_outputs_stay_beside_the_numeric_ones(harness, model_a):
    """Every output topic of the previous release is still offered, with its type."""
    node = harness(model_a).node
    offered = dict(node.get_publisher_names_and_types_by_node('recognizer', '/'))
    assert {name: offered.get(name) for name in (
        '/recognizer/contact_formation', '/recognizer/log_likelihoods', '/recognizer/posterior',
        '/recognizer/contact_formation_stamped', '/recognizer/posterior_values',
        '/recognizer/log_likelihood_values', '/diagnostics')} == {
        '/recognizer/contact_formation': ['std_msgs/msg/String'],
        '/recognizer/log_likelihoods': ['diagnostic_msgs/msg/DiagnosticArray'],
        '/recognizer/posterior': ['diagnostic_msgs/msg/DiagnosticArray'],
        '/recognizer/contact_formation_stamped': ['sensor_msgs/msg/JointState'],
        '/recognizer/posterior_values': ['sensor_msgs/msg/JointState'],
        '/recognizer/log_likelihood_values': ['sensor_msgs/msg/JointState'],
        '/diagnostics': ['diagnostic_msgs/msg/DiagnosticArray']}

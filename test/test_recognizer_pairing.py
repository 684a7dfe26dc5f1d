"""The recognizer's pairing modes over real DDS: a 1 kHz wrench and a 250 Hz pose, own clocks."""
from __future__ import annotations

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.parameter import Parameter  # noqa: E402
from test_recognizer_node import START_NS, models, stream_a  # noqa: E402,F401

from cf_recognition.core import model_io  # noqa: E402
from cf_recognition.core.pairing import sample_poses  # noqa: E402
from cf_recognition.ros.recognizer_node import ParameterError, RecognizerNode  # noqa: E402
from cf_recognition.ros.ros_convert import pose_stamped, wrench_stamped  # noqa: E402

MS = 1_000_000


def _mixed_stamps(n_wrench: int, seed: int):
    """Wrench stamps at 1 kHz, pose stamps at 250 Hz offset by 0.3 ms, both jittered +-1 ms."""
    rng = np.random.default_rng(seed)
    wrench = START_NS + np.arange(n_wrench) * MS + rng.integers(-MS // 2, MS // 2, n_wrench)
    n_pose = n_wrench // 4 + 2
    pose = (START_NS - 2 * MS + 300_000 + np.arange(n_pose) * 4 * MS
            + rng.integers(-MS // 2, MS // 2, n_pose))
    return np.sort(wrench), np.sort(pose)


def test_hold_recognizes_every_wrench_with_the_interpolated_pose(harness, models, stream_a):  # noqa: F811
    n = 4 * (len(stream_a) // 4)
    wrench_ns, pose_ns = _mixed_stamps(n, seed=1505)
    # The pose stream is the test stream's poses at its own stamps.
    pose_index = np.arange(pose_ns.size) % len(stream_a)
    poses = np.hstack([stream_a.position[pose_index], stream_a.quaternion[pose_index]])
    index_w, pose_at_w, _, counts = sample_poses('hold', wrench_ns, pose_ns, poses, 0, 50 * MS)
    assert index_w.tolist() == list(range(n)) and counts['stale_pose'] == 0
    model = model_io.load_model(models['a'])
    features = model.extractor.transform(stream_a.wrench[:n], pose_at_w[:, :3], pose_at_w[:, 3:])
    expected = list(model.classifier.predict(features))

    peer = harness(models['a'], pairing='hold', stale_timeout_s=10.0)
    events = sorted([(int(s), 1, k) for k, s in enumerate(pose_ns)]
                    + [(int(s), 0, k) for k, s in enumerate(wrench_ns)])
    sent_wrench = 0
    for stamp, is_pose, k in events:
        if is_pose:
            peer.pose_pub.publish(pose_stamped(stamp, poses[k, :3], poses[k, 3:], 'base'))
            # Lockstep per pose: every wrench before it is decided now.
            assert peer.spin_until(lambda: len(peer.cfs) >= sent_wrench), \
                f'{len(peer.cfs)} outputs for {sent_wrench} wrench samples'
        else:
            peer.wrench_pub.publish(wrench_stamped(stamp, stream_a.wrench[k], 'tool'))
            sent_wrench += 1
            assert peer.spin_until(lambda: peer.node.pairer.received[0] == sent_wrench)
    assert peer.cfs == expected
    diag = peer.latest_diagnostics(lambda s: any(kv.key == 'processed' and kv.value == str(n)
                                                 for kv in s.values))
    assert diag['pairing'] == 'hold' and diag['stale_pose'] == '0' and diag['unpaired'] == '0'


def test_hold_counts_a_stale_pose_stream_and_publishes_nothing(harness, models, stream_a):  # noqa: F811
    peer = harness(models['a'], pairing='hold', max_pose_age_s=0.02, stale_timeout_s=10.0)
    peer.pose_pub.publish(pose_stamped(START_NS, stream_a.position[0], stream_a.quaternion[0],
                                       'base'))
    assert peer.spin_until(lambda: peer.node.pairer.received[1] == 1)
    for k in range(1, 6):  # 30..70 ms after the only pose: all stale
        peer.wrench_pub.publish(wrench_stamped(START_NS + (20 + 10 * k) * MS,
                                               stream_a.wrench[k], 'tool'))
    assert peer.spin_until(lambda: peer.node.pairer.stale_pose == 5)
    assert peer.cfs == []


def test_unknown_pairing_is_refused_at_start_and_on_a_live_change(rclpy_context, harness,  # noqa: F811
                                                                  models, stream_a):  # noqa: F811
    with pytest.raises(ParameterError, match="pairing='closest' is not one of exact, nearest"):
        RecognizerNode(context=rclpy_context, parameter_overrides=[
            Parameter('model_path', value=str(models['a'])),
            Parameter('pairing', value='closest')])
    peer = harness(models['a'])
    result = peer.node.set_parameters([Parameter('pairing', value='closest')])[0]
    assert not result.successful and 'one of' in result.reason
    assert peer.node.get_parameter('pairing').value == 'exact'
    # A good live change takes effect: a wrench 2 ms from the pose pairs in nearest mode only.
    assert peer.node.set_parameters([Parameter('pairing', value='nearest'),
                                     Parameter('pair_tolerance_s', value=0.003)])[0].successful
    peer.pose_pub.publish(pose_stamped(START_NS, stream_a.position[0], stream_a.quaternion[0],
                                       'base'))
    peer.spin_until(lambda: peer.node.pairer.received[1] == 1)
    peer.wrench_pub.publish(wrench_stamped(START_NS - 2 * MS, stream_a.wrench[0], 'tool'))
    assert peer.spin_until(lambda: len(peer.cfs) == 1)


def test_samples_arriving_during_a_model_reload_are_all_recognized(harness, models, stream_a):  # noqa: F811
    """A reload blocks the node for 10-30 ms (up to 30 samples at 1 kHz): they wait in the
    subscriptions' queue (qos_depth) and none is lost."""
    from std_srvs.srv import Trigger
    peer = harness(models['a'], stale_timeout_s=10.0)
    peer.feed(stream_a, range(3))
    assert peer.reload.wait_for_service(timeout_sec=10.0)
    before = peer.node.processed
    future = peer.reload.call_async(Trigger.Request())
    n = 60
    for k in range(n):  # sent while the reload request is on its way and being served
        peer.send(START_NS + (1000 + k) * MS, stream_a, k % len(stream_a))
    assert peer.spin_until(lambda: future.done() and peer.node.processed == before + n,
                           timeout_s=20.0), (peer.node.processed - before, future.done())
    assert future.result().success and peer.node.reloads == 1
    assert peer.node.pairer.unpaired == [0, 0]

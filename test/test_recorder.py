"""The recorder node as a separate process over real DDS: publish, signal, read the bag back."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from cf_recognition.io.bagio import TYPESTORE
from cf_recognition.io.dataset import load_dataset

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from std_msgs.msg import String  # noqa: E402

N_TICKS = 120          # 1.2 s of a 100 Hz stream
RECOGNIZER_EVERY = 4   # the recognizer outputs on every 4th tick
LABELS = ('fs', 'v-f', 'e-f')


def _start_recorder(out: Path, storage: str, log: Path) -> subprocess.Popen:
    cmd = [sys.executable, '-m', 'cf_recognition.ros.recorder_node', '--ros-args',
           '-p', f'output_path:={out}', '-p', f'storage:={storage}']
    return subprocess.Popen(cmd, stdout=log.open('w'), stderr=subprocess.STDOUT,
                            env=os.environ.copy())


def _wait_for(condition, timeout_s: float, what: str, proc: subprocess.Popen, log: Path):
    deadline = time.monotonic() + timeout_s
    while not condition():
        if proc.poll() is not None:
            pytest.fail(f'recorder exited ({proc.returncode}) while waiting for {what}:\n'
                        f'{log.read_text()}')
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f'timed out waiting for {what}:\n{log.read_text()}')
        time.sleep(0.02)


def _wait_until_it_hears_us(node, proc: subprocess.Popen, log: Path) -> None:
    """Until the recorder process has matched every writer ``node`` created so far.

    A writer matched from our side (``get_subscription_count``) may not be matched from the
    recorder's yet; messages before that are lost even on reliable topics (a volatile reader
    acknowledges what it never wanted). The recorder answering a parameter request proves it:
    our service client was announced after our writers, and discovery delivers the
    announcements in order.
    """
    client = AsyncParameterClient(node, 'recorder')
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        _wait_for(lambda: client.services_are_ready(), 20.0, 'the recorder\'s parameter services',
                  proc, log)
        # The client's readiness says only that the server's request reader is matched; a
        # server that has not yet matched our reply reader drops its reply (rmw_fastrtps waits
        # for it 100 ms), which a loaded machine can exceed: ask again every 2 s and take the
        # first answer to any request, 20 s at most.
        futures = []
        deadline = time.monotonic() + 20.0
        while not any(f.done() for f in futures) and time.monotonic() < deadline:
            futures.append(client.get_parameters(['storage']))
            retry = min(deadline, time.monotonic() + 2.0)
            while not any(f.done() for f in futures) and time.monotonic() < retry:
                executor.spin_once(timeout_sec=0.05)
        answered = [f for f in futures if f.done()]
        assert answered and answered[0].result().values, 'the recorder never answered'
    finally:
        executor.remove_node(node)
        executor.shutdown()


def _label_of_tick(k: int) -> str:
    return LABELS[(k * len(LABELS)) // N_TICKS]


@pytest.mark.parametrize('storage, signum', [
    pytest.param('mcap', signal.SIGINT, id='mcap-SIGINT'),
    pytest.param('sqlite3', signal.SIGTERM, id='sqlite3-SIGTERM')])
def test_recorder_keeps_everything_published_before_the_signal(
        tmp_path: Path, rclpy_context, storage: str, signum: int):
    out, log = tmp_path / 'recording', tmp_path / 'recorder.log'
    proc = _start_recorder(out, storage, log)
    node = rclpy.create_node('test_publisher', context=rclpy_context)
    try:
        wrench_pub = node.create_publisher(WrenchStamped, 'fri/wrench', 10)
        pose_pub = node.create_publisher(PoseStamped, 'fri/pose', 10)
        label_pub = node.create_publisher(String, 'sim/contact_formation', 10)
        cf_pub = node.create_publisher(String, 'recognizer/contact_formation', 10)
        post_pub = node.create_publisher(DiagnosticArray, 'recognizer/posterior', 10)
        pubs = [wrench_pub, pose_pub, label_pub, cf_pub, post_pub]
        _wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs), 20.0,
                  'the recorder to subscribe every topic', proc, log)
        _wait_until_it_hears_us(node, proc, log)
        published_stamps = []
        for k in range(N_TICKS):
            stamp = node.get_clock().now().to_msg()
            label = _label_of_tick(k)
            label_pub.publish(String(data=label))
            w = WrenchStamped()
            w.header.stamp, w.header.frame_id = stamp, 'tool'
            w.wrench.force.x, w.wrench.force.z, w.wrench.torque.y = float(k), -5.0, 0.25 * k
            wrench_pub.publish(w)
            p = PoseStamped()
            p.header.stamp, p.header.frame_id = stamp, 'base'
            p.pose.position.x, p.pose.position.y = 0.5 + 1e-4 * k, 0.1
            p.pose.orientation.w = 1.0
            pose_pub.publish(p)
            if k % RECOGNIZER_EVERY == 0:
                cf_pub.publish(String(data=label))
                status = DiagnosticStatus(name='posterior', values=[
                    KeyValue(key=cf, value='%.6g' % (1.0 if cf == label else 0.0))
                    for cf in LABELS])
                post_pub.publish(DiagnosticArray(header=w.header, status=[status]))
            published_stamps.append(stamp.sec * 1_000_000_000 + stamp.nanosec)
            time.sleep(0.01)  # the pace of a 100 Hz stream
        # Reliable topics: every message acknowledged by the recorder before the signal
        # (best-effort ones have no acknowledgement: what is still in flight may be lost).
        for pub in (label_pub, cf_pub, post_pub):
            assert pub.wait_for_all_acked(Duration(seconds=20.0)), pub.topic_name
        proc.send_signal(signum)
        try:
            returncode = proc.wait(timeout=20.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail(f'recorder did not exit after the signal:\n{log.read_text()}')
    finally:
        node.destroy_node()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert returncode == 0, log.read_text()
    assert out.is_dir() and not (tmp_path / 'recording.partial').exists(), log.read_text()

    n_recognizer = len(range(0, N_TICKS, RECOGNIZER_EVERY))
    expected = {'/fri/wrench': N_TICKS, '/fri/pose': N_TICKS, '/sim/contact_formation': N_TICKS,
                '/recognizer/contact_formation': n_recognizer,
                '/recognizer/posterior': n_recognizer}
    with AnyReader([out], default_typestore=TYPESTORE) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        # /diagnostics is a default topic: it holds the recorder's own status at least
        assert counts.pop('/diagnostics', 0) >= 1, counts
        assert set(counts) == set(expected), counts
        # Everything the node received is in the bag: its own closing count equals the file's.
        closing = re.search(r'closed \S+: (.*)', log.read_text())
        assert closing, log.read_text()
        logged = dict(item.split(': ') for item in closing.group(1).strip().split(', '))
        logged.pop('/diagnostics', None)
        assert {t: int(n) for t, n in logged.items() if int(n)} == counts
        # as rosbag2 records: each topic with its publishers' offered QoS from the graph
        # (this test's publishers: reliable, volatile; discovery carries no history)
        for conn in reader.connections:
            if conn.topic in expected:
                offered = [(q.reliability.name, q.durability.name)
                           for q in conn.ext.offered_qos_profiles]
                assert offered and set(offered) == {('RELIABLE', 'VOLATILE')}, (conn.topic,
                                                                                offered)
        meta = yaml.safe_load((out / 'metadata.yaml').read_text())
        assert meta['rosbag2_bagfile_information']['ros_distro'] == (
            os.environ.get('ROS_DISTRO') or 'jazzy')
        # Reliable topics lose nothing (the bag's own counts), best-effort ones may lose a few
        # in transit on a loaded machine.
        for topic in ('/sim/contact_formation', '/recognizer/contact_formation',
                      '/recognizer/posterior'):
            assert counts[topic] == expected[topic], (topic, counts[topic], expected[topic])
        for topic in ('/fri/wrench', '/fri/pose'):
            assert 0.9 * expected[topic] <= counts[topic] <= expected[topic], (topic, counts)
        forces, stamps, log_minus_stamp_ns, posteriors = [], [], [], []
        for conn, log_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == '/fri/wrench':
                forces.append(msg.wrench.force.x)
                stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                stamps.append(stamp_ns)
                log_minus_stamp_ns.append(log_ns - stamp_ns)
            elif conn.topic == '/recognizer/posterior':
                posteriors.append({kv.key: float(kv.value) for kv in msg.status[0].values})
    # What arrived is exactly what was sent (values and stamps), and log time = receive time.
    ticks = np.array(forces).astype(int)
    assert np.array_equal(np.array(forces), ticks.astype(float))
    assert len(set(ticks)) == len(ticks)
    assert np.array_equal(np.array(stamps), np.array(published_stamps)[ticks])
    assert all(0 <= d < 2_000_000_000 for d in log_minus_stamp_ns)
    assert all(set(p) == set(LABELS) and sum(p.values()) == 1.0 for p in posteriors)

    # The trainer's reader pairs the recording and labels it by zero-order hold.
    data = load_dataset(out)
    assert data.report['unpaired'] <= 0.2 * N_TICKS
    assert len(data) >= 0.8 * N_TICKS
    tick_of_sample = np.rint(data.wrench[:, 0]).astype(int)
    truth = np.array([_label_of_tick(k) for k in tick_of_sample])
    # Labels and wrenches travel on different topics: a label may arrive just after its tick's
    # wrench, so only the two boundaries may be off, by a few samples.
    assert np.count_nonzero(data.labels != truth) <= 6


def test_recorder_refuses_an_existing_output_and_a_bad_storage(tmp_path: Path, ros_domain_id):
    out = tmp_path / 'exists'
    out.mkdir()
    for extra, message in [([f'output_path:={out}'], 'exists'),
                           ([f'output_path:={tmp_path / "new"}', 'storage:=zip'], 'storage')]:
        cmd = [sys.executable, '-m', 'cf_recognition.ros.recorder_node', '--ros-args']
        for param in extra:
            cmd += ['-p', param]
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
        assert result.returncode == 1, result.stderr
        assert message in result.stderr
    assert not (tmp_path / 'new').exists() and not (tmp_path / 'new.partial').exists()
    assert list(out.iterdir()) == []


def test_recorder_finds_the_type_of_a_topic_it_does_not_know(tmp_path: Path, rclpy_context):
    out, log = tmp_path / 'recording', tmp_path / 'recorder.log'
    cmd = [sys.executable, '-m', 'cf_recognition.ros.recorder_node', '--ros-args',
           '-p', f'output_path:={out}', '-p', 'topics:=[extra/chatter, fri/wrench]',
           '-p', 'discovery_period_s:=0.2']
    proc = subprocess.Popen(cmd, stdout=log.open('w'), stderr=subprocess.STDOUT,
                            env=os.environ.copy())
    node = rclpy.create_node('test_chatter', context=rclpy_context)
    try:
        pub = node.create_publisher(String, 'extra/chatter', 10)
        _wait_for(lambda: pub.get_subscription_count() >= 1, 20.0,
                  'the recorder to discover extra/chatter', proc, log)
        _wait_until_it_hears_us(node, proc, log)
        for k in range(20):
            pub.publish(String(data=f'message {k}'))
        # reliable (the default QoS): acknowledged by the recorder before the signal
        assert pub.wait_for_all_acked(Duration(seconds=20.0))
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20.0) == 0, log.read_text()
    finally:
        node.destroy_node()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert 'found /extra/chatter [std_msgs/msg/String]' in log.read_text()
    with AnyReader([out], default_typestore=TYPESTORE) as reader:
        (conn,) = reader.connections  # nothing published on fri/wrench: not in the bag
        assert (conn.topic, conn.msgtype) == ('/extra/chatter', 'std_msgs/msg/String')
        texts = [reader.deserialize(raw, conn.msgtype).data for _, _, raw in reader.messages()]
    assert texts == [f'message {k}' for k in range(20)]



def test_a_sigkilled_recorder_leaves_a_bag_that_reindex_rebuilds(tmp_path: Path,
                                                                   rclpy_context):
    """The flush timer writes out a stream that stopped; SIGKILL then loses none of it."""
    from cf_recognition.io.reindex import recover
    out, log = tmp_path / 'recording', tmp_path / 'recorder.log'
    n = 150
    # A history deep enough for every message (reliable): a busy recorder loses none.
    proc = subprocess.Popen(
        [sys.executable, '-m', 'cf_recognition.ros.recorder_node', '--ros-args',
         '-p', f'output_path:={out}', '-p', f'queue_depth:={2 * n}'],
        stdout=log.open('w'), stderr=subprocess.STDOUT, env=os.environ.copy())
    node = rclpy.create_node('test_label_publisher', context=rclpy_context)
    try:
        pub = node.create_publisher(String, 'sim/contact_formation', n)
        _wait_for(lambda: pub.get_subscription_count() >= 1, 20.0,
                  'the recorder to subscribe', proc, log)
        for k in range(n):
            pub.publish(String(data=f'cf {k}'))
            time.sleep(0.002)
        storage = tmp_path / 'recording.partial' / 'recording' / 'recording.mcap'

        def all_on_disk() -> bool:
            return storage.exists() and recover(storage.parent).counts().get(
                '/sim/contact_formation') == n
        # No close, no signal the recorder could catch: only its periodic flush writes them.
        _wait_for(all_on_disk, 20.0, 'the recorder to flush every message', proc, log)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=20.0) == -signal.SIGKILL
    finally:
        node.destroy_node()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not out.exists()
    result = subprocess.run([sys.executable, '-m', 'cf_recognition.cli', 'reindex',
                             str(tmp_path / 'recording.partial')],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    with AnyReader([out], default_typestore=TYPESTORE) as reader:
        texts = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()
                 if c.topic == '/sim/contact_formation']
    assert texts == [f'cf {k}' for k in range(n)]


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_full_disk_stops_the_recording_cleanly_and_keeps_what_was_flushed(
        tmp_path: Path, rclpy_context, storage: str):
    """On a real full file system (a tiny tmpfs): the node keeps running, says so in its log
    and on /diagnostics, exits 1 when stopped, and every flushed message is a readable bag
    under the .partial name whose metadata.yaml counts exactly what it holds."""
    from fs_limits import tiny_filesystem

    from cf_recognition.io.bagread import open_bag
    log = tmp_path / 'recorder.log'
    with tiny_filesystem(tmp_path / 'full', 400) as full:
        out = full / 'recording'
        proc = subprocess.Popen(
            [sys.executable, '-m', 'cf_recognition.ros.recorder_node', '--ros-args',
             '-p', f'output_path:={out}', '-p', f'storage:={storage}',
             '-p', 'flush_period_s:=0.1'],
            stdout=log.open('w'), stderr=subprocess.STDOUT, env=os.environ.copy())
        node = rclpy.create_node('test_filler', context=rclpy_context)
        statuses = []
        node.create_subscription(DiagnosticArray, '/diagnostics',
                                 lambda m: statuses.extend(m.status), 10)
        executor = SingleThreadedExecutor(context=rclpy_context)
        executor.add_node(node)
        try:
            pub = node.create_publisher(String, 'sim/contact_formation', 100)
            _wait_for(lambda: pub.get_subscription_count() >= 1, 20.0,
                      'the recorder to subscribe', proc, log)
            for k in range(10):           # a few messages flushed before the disk fills
                pub.publish(String(data=f'cf {k}'))
            time.sleep(1.0)
            payload = 'x' * 4000
            deadline = time.monotonic() + 60.0
            while 'recording stopped' not in log.read_text():
                assert time.monotonic() < deadline, log.read_text()
                assert proc.poll() is None, log.read_text()   # the node never dies of it
                for _ in range(20):
                    pub.publish(String(data=payload))
                executor.spin_once(timeout_sec=0.01)
            deadline = time.monotonic() + 10.0
            while not any(s.level == DiagnosticStatus.ERROR and 'disk is full' in s.message
                          for s in statuses):
                assert time.monotonic() < deadline, [s.message for s in statuses]
                executor.spin_once(timeout_sec=0.05)
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=20.0) == 1, log.read_text()
        finally:
            executor.shutdown()
            node.destroy_node()
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        text = log.read_text()
        assert 'kept as a readable, incomplete bag' in text, text
        assert 'Traceback' not in text, text
        assert not out.exists()
        partial = full / 'recording.partial' / 'recording'
        meta = yaml.safe_load((partial / 'metadata.yaml').read_text())
        info = meta['rosbag2_bagfile_information']
        with open_bag(partial) as reader:
            held = sum(1 for _ in reader.messages())
            listed = {c.topic: c.msgcount for c in reader.connections}
        assert held == info['message_count'] == sum(listed.values()) > 0
        assert listed['/sim/contact_formation'] > 0

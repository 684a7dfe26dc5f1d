"""The fixture frame: a model that survives moving the stand.

Core maths (FixturePose, fixture-relative features, registration by EM) on synthetic data;
the simulator on a moved stand (real PyBullet, task 'short'); bags with /sim/fixture_pose
read back with rosbags; train and evaluate on them; the recognizer node with a given pose,
a fixture topic and the start error of a fixture-relative model that can get no pose.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cf_recognition.core.features import FeatureExtractor, quaternion_product
from cf_recognition.core.fixture import FixturePose, relative_poses
from cf_recognition.core.model_io import CFModel, load_model, save_model
from cf_recognition.core.registration import LOCKED, FixtureRegistration
from cf_recognition.errors import DatasetError, FeatureError
from cf_recognition.training import PAPER, Fixed, fit_classifier

CORNER = (0.75, 0.45, 0.0)


def _moved(fixture: FixturePose, position, quaternion):
    """Tool poses given in a fixture frame -> base frame of ``fixture``."""
    R = fixture.rotation
    p = np.asarray(position) @ R.T + np.asarray(fixture.position_m)
    q = np.array([quaternion_product(fixture.quaternion_xyzw, row) for row in quaternion])
    return p, q


# ------------------------------------------------------------------------------ core maths
@pytest.mark.parametrize('values, message', [
    ([0, 0, 0, 0, 0, 0, 0], 'zero'),
    ([0, 0, 0, 0, 0, 0, 2.0], 'norm 2'),
    ([0, 0, math.nan, 0, 0, 0, 1], 'NaN'),
    ([0, 0, 0, 1], '7 numbers'),
])
def test_fixture_pose_refuses_bad_values(values, message):
    with pytest.raises(FeatureError, match=message):
        FixturePose.from_values(values)


def test_features_in_the_fixture_frame_do_not_move_with_the_stand():
    rng = np.random.default_rng(5)
    n = 40
    q = Rotation.random(n, random_state=6).as_quat()
    p = rng.normal(scale=0.1, size=(n, 3))
    w = rng.normal(size=(n, 6))
    home = FixturePose.from_offset_yaw(CORNER)
    fe = FeatureExtractor.fitted(q, 'fixture', home)
    base_p, base_q = _moved(home, p, q)
    x_home = fe.transform(w, base_p, base_q, fixture=home)
    # the same tool poses relative to a stand moved 2 cm and turned 5 deg
    away = FixturePose.from_offset_yaw(CORNER, (0.02, -0.015, 0.003), 5.0)
    moved_p, moved_q = _moved(away, p, q)
    np.testing.assert_allclose(fe.transform(w, moved_p, moved_q, fixture=away), x_home,
                               atol=1e-9)
    # per-sample fixture arrays and the bound per-sample path agree
    per_sample = (np.tile(away.position_m, (n, 1)), np.tile(away.quaternion_xyzw, (n, 1)))
    np.testing.assert_allclose(fe.transform(w, moved_p, moved_q, fixture=per_sample), x_home,
                               atol=1e-9)
    one = fe.bound(away)
    np.testing.assert_allclose([one.transform_one(w[i], moved_p[i], moved_q[i])
                                for i in range(n)], x_home, atol=1e-9)
    # in the base frame the same move changes the position features by centimetres
    base = FeatureExtractor.fitted(q)
    shift = base.transform(w, moved_p, moved_q) - base.transform(w, base_p, base_q)
    assert np.abs(shift[:, 6:9]).max() > 0.01
    rel_p, rel_q = relative_poses(moved_p, moved_q, away.position_m, away.quaternion_xyzw)
    np.testing.assert_allclose(rel_p, p, atol=1e-12)


def test_frames_are_refused_where_they_do_not_apply():
    q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    home = FixturePose.from_offset_yaw(CORNER)
    with pytest.raises(FeatureError, match='without a fixture pose'):
        FeatureExtractor.fitted(q, 'fixture', home).transform(np.zeros((3, 6)), np.zeros((3, 3)), q)
    with pytest.raises(FeatureError, match='base frame'):
        FeatureExtractor.fitted(q).transform(np.zeros((3, 6)), np.zeros((3, 3)), q, fixture=home)
    with pytest.raises(FeatureError, match='bind one'):
        FeatureExtractor.fitted(q, 'fixture', home).transform_one(np.zeros(6), np.zeros(3), q[0])


def _synthetic(n_per_cf: int, seed: int):
    """Three CFs in the fixture frame: distinct wrenches, spots and tilts, with spread."""
    rng = np.random.default_rng(seed)
    spots = np.array([[-0.05, -0.05, 0.04], [-0.02, -0.04, 0.0], [0.0, 0.0, 0.0]])
    forces = np.array([[0, 0, 1.0], [0, 0, 12.0], [-6.0, -6.0, 12.0]])
    w, p, q, labels = [], [], [], []
    for k, name in enumerate(('fs', 'f-f', '3f-3f')):
        w.append(np.hstack([forces[k] + rng.normal(scale=1.0, size=(n_per_cf, 3)),
                            rng.normal(scale=0.05, size=(n_per_cf, 3))]))
        p.append(spots[k] + rng.normal(scale=[0.004, 0.004, 0.0005], size=(n_per_cf, 3)))
        q.append(Rotation.from_rotvec(np.deg2rad(rng.normal(scale=1.0, size=(n_per_cf, 3))
                                                 + [0, 0, 4.0 * k])).as_quat())
        labels += [name] * n_per_cf
    return np.vstack(w), np.vstack(p), np.vstack(q), np.array(labels)


def _synthetic_model(home: FixturePose):
    w, p, q, labels = _synthetic(400, 1)
    bp, bq = _moved(home, p, q)
    fe = FeatureExtractor.fitted(bq, 'fixture', home)
    clf = fit_classifier(fe.transform(w, bp, bq, fixture=home), labels,
                         recipe=PAPER.replace(selection=Fixed(2), rejection_quantile=None))
    return clf, fe


AWAY = FixturePose.from_offset_yaw(CORNER, (0.012, -0.009, 0.002), 3.0)


def _registration_on_a_moved_stand():
    """A registration from the home stand, and samples (shuffled) taken on AWAY."""
    home = FixturePose.from_offset_yaw(CORNER)
    clf, fe = _synthetic_model(home)
    w, p, q, labels = _synthetic(600, 2)
    order = np.random.default_rng(3).permutation(len(labels))
    bp, bq = _moved(AWAY, p[order], q[order])
    return FixtureRegistration(clf, fe), home, (w[order], bp, bq)


def test_registration_recovers_a_moved_stand_and_locks():
    reg, home, samples = _registration_on_a_moved_stand()
    away = AWAY
    assert reg.initial == home and reg.state == 'converging'
    fp, fq, states = reg.track(*samples)
    assert reg.state == LOCKED and reg.updates > 0
    dp, da = reg.estimate.distance_to(away)
    assert dp < 0.001 and da < 0.3, (dp, da)
    # before the lock the caller is told to use the starting pose, afterwards the estimate
    first_lock = states.index(LOCKED)
    np.testing.assert_allclose(fp[:first_lock], np.tile(home.position_m, (first_lock, 1)))
    np.testing.assert_allclose(fp[-1], reg.estimate.position_m)
    # free-space samples never enter the window
    assert not reg.in_contact(np.array([[0, 0, 1.0, 0, 0, 0]]))[0]
    assert reg.in_contact(np.array([[-6.0, -6.0, 12.0, 0, 0, 0]]))[0]


def test_a_locked_estimate_is_kept_and_a_real_move_is_lost_then_found():
    """The stand does not move during a run: once locked, updates only check the estimate
    (it stays exactly where it locked); a jump that the samples strongly support is a move."""
    reg, _, samples = _registration_on_a_moved_stand()
    away = AWAY
    reg.track(*samples)
    assert reg.state == LOCKED
    locked = reg.estimate
    w2, p2, q2, _ = _synthetic(600, 4)
    order2 = np.random.default_rng(5).permutation(len(w2))
    bp2, bq2 = _moved(away, p2[order2], q2[order2])
    reg.track(w2[order2], bp2, bq2)
    assert reg.state == LOCKED and reg.estimate == locked and reg.check_m < 0.005
    # the stand is moved 3 cm: lost, then locked again there
    farther = FixturePose.from_offset_yaw(CORNER, (0.042, -0.009, 0.002), 3.0)
    bp3, bq3 = _moved(farther, p2[order2], q2[order2])
    _, _, states = reg.track(w2[order2], bp3, bq3)
    assert 'lost' in states and reg.state == LOCKED
    assert reg.estimate.distance_to(farther)[0] < 0.002


def test_registration_needs_a_fixture_relative_joint_model():
    home = FixturePose.from_offset_yaw(CORNER)
    clf, fe = _synthetic_model(home)
    with pytest.raises(FeatureError, match='fixture-relative'):
        FixtureRegistration(clf, FeatureExtractor())
    with pytest.raises(FeatureError, match='starting fixture pose'):
        FixtureRegistration(clf, FeatureExtractor(fe.reference_quaternion_xyzw, 'fixture'))


def test_model_file_keeps_the_pose_frame_and_training_stand(tmp_path):
    home = FixturePose.from_offset_yaw(CORNER, (0.01, 0, 0), 2.0)
    clf, fe = _synthetic_model(home)
    path = save_model(CFModel(clf, fe, {}), tmp_path / 'm.npz')
    loaded = load_model(path)
    assert loaded.extractor.pose_frame == 'fixture'
    assert loaded.extractor.training_fixture.distance_to(home) < (1e-12, 1e-9)
    base = save_model(CFModel(clf, FeatureExtractor(fe.reference_quaternion_xyzw), {}),
                      tmp_path / 'b.npz')
    assert load_model(base).extractor.pose_frame == 'base'


# ------------------------------------------------------------- simulator, bags, train/evaluate
def _moved_task(offset, yaw_deg):
    from cf_sim_bridge.tasks import load_task
    return dataclasses.replace(load_task('short'), fixture_offset_m=tuple(offset),
                               fixture_yaw_deg=yaw_deg)


@pytest.fixture(scope='module')
def short_bags(tmp_path_factory):
    """Task 'short': a training run on the stand where it is, a test run on a moved stand.
    The ideal FRI model: these tests are about the pose features' frame; the joint-torque
    model's wrench error depends on the arm's configuration, which a moved stand changes, and
    would mix a second effect into the CSR comparison below."""
    pytest.importorskip('pybullet')
    from cf_sim_bridge.record import simulate_to_bag
    folder = tmp_path_factory.mktemp('fixture_bags')
    train = simulate_to_bag('short', 21, folder / 'train', fri_model='ideal')
    moved = simulate_to_bag(_moved_task((0.02, -0.02, 0.003), 5.0), 22, folder / 'moved',
                            fri_model='ideal')
    # the same run, stand unmoved
    same = simulate_to_bag('short', 22, folder / 'unmoved', fri_model='ideal')
    return {'train': train, 'moved': moved, 'unmoved': same, 'folder': folder}


def test_a_moved_stand_moves_planes_plan_and_labels_together(short_bags):
    train, moved = short_bags['train'], short_bags['moved']
    # the same CFs in the same order on the moved stand, the arm never on a slab
    assert [cf for cf, _ in moved.label_runs if _ > 20] == \
        [cf for cf, _ in train.label_runs if _ > 20]
    assert moved.arm_contact_samples == 0
    from cf_recognition.io.dataset import load_dataset
    data = load_dataset(moved.path)
    fixture = FixturePose.from_values(np.concatenate([data.fixture_position[0],
                                                      data.fixture_quaternion[0]]))
    expected = FixturePose.from_offset_yaw(CORNER, (0.02, -0.02, 0.003), 5.0)
    assert fixture.distance_to(expected) < (1e-9, 1e-6)
    # in 2f-2f the cube's centre is pinned by the floor and wall_x: relative to the stand, x
    # and z are where the unmoved run has them (y slides along the wall)
    home = load_dataset(train.path)
    def corner_pose(d, f):
        rel, _ = f.relative(d.position[d.labels == '2f-2f'], d.quaternion[d.labels == '2f-2f'])
        return np.median(rel, axis=0)
    home_f = FixturePose.from_offset_yaw(CORNER)
    np.testing.assert_allclose(corner_pose(data, fixture)[[0, 2]],
                               corner_pose(home, home_f)[[0, 2]], atol=0.001)


def test_a_fixture_relative_model_recognizes_a_moved_stand(short_bags, tmp_path, capsys):
    from cf_recognition import cli
    fix, base = tmp_path / 'fix.npz', tmp_path / 'base.npz'
    assert cli.main(['train', str(short_bags['train'].path), '--out', str(fix)]) == 0
    assert 'fixture frame' in capsys.readouterr().out
    assert cli.main(['train', str(short_bags['train'].path), '--out', str(base),
                     '--pose-frame', 'base']) == 0
    capsys.readouterr()
    import json
    csr = {}
    for name, model, bag in (('fixture', fix, 'moved'), ('base', base, 'moved'),
                             ('unmoved', base, 'unmoved')):
        assert cli.main(['evaluate', str(model), str(short_bags[bag].path), '--json']) == 0
        csr[name] = json.loads(capsys.readouterr().out)['csr']
    # on the moved stand the fixture-relative model does about as well as the paper's features
    # on the unmoved one; the paper's features on the moved stand do much worse
    assert csr['fixture'] > csr['unmoved'] - 0.03 and csr['base'] < csr['unmoved'] - 0.1, csr
    # the wrong stand given on purpose: the bag's own topic wins, so nothing changes
    assert cli.main(['evaluate', str(fix), str(short_bags['moved'].path), '--json',
                     '--fixture-pose', '0,0,0,0,0,0,1']) == 0
    assert json.loads(capsys.readouterr().out)['csr'] == csr['fixture']
    # a base-frame model has nothing to register
    assert cli.main(['evaluate', str(base), str(short_bags['moved'].path),
                     '--fixture-pose', 'auto']) == 2
    assert 'base frame' in capsys.readouterr().err


def _fri_bag(path, fixtures, frame='base'):
    """A small bag: 60 samples of 10 ms and fixture poses (stamp_ns, 7 values)."""
    from cf_recognition.io.bagio import FIXTURE_TOPIC, POSE_TYPE, BagWriter, pose_cdr
    with BagWriter(path) as bag:
        for stamp_ns, values in fixtures:
            bag.write(FIXTURE_TOPIC, POSE_TYPE, stamp_ns,
                      pose_cdr(stamp_ns, values[:3], values[3:], frame))
        for k in range(60):
            stamp = (k + 1) * 10_000_000
            bag.write_fri_sample(stamp, [0, 0, k % 7, 0, 0, 0], [0.7, 0.4, 0.05],
                                 [0, 0, 0, 1], 'fs' if k < 30 else 'f-f')
    return path


def test_a_bag_whose_stand_moved_mid_run_honours_each_pose_from_its_stamp(tmp_path):
    from cf_recognition.io.dataset import load_dataset
    first, second = [0.75, 0.45, 0, 0, 0, 0, 1], [0.76, 0.45, 0, 0, 0, 0, 1]
    data = load_dataset(_fri_bag(tmp_path / 'b', [(0, first), (305_000_000, second)]))
    x = data.fixture_position[:, 0]
    assert np.all(x[data.stamps_ns < 305_000_000] == 0.75)
    assert np.all(x[data.stamps_ns >= 305_000_000] == 0.76)
    with pytest.raises(DatasetError, match="frame 'tool'"):
        load_dataset(_fri_bag(tmp_path / 'c', [(0, first)], frame='tool'))
    with pytest.raises(DatasetError, match='zero'):
        load_dataset(_fri_bag(tmp_path / 'd', [(0, [0.75, 0.45, 0, 0, 0, 0, 0])]))
    # a bag with a stand and one without cannot be mixed unless the stand is given
    plain = tmp_path / 'plain'
    _fri_bag(plain, [])
    with pytest.raises(DatasetError, match='no fixture pose'):
        load_dataset([tmp_path / 'b', plain])
    both = load_dataset([tmp_path / 'b', plain], fixture=FixturePose.from_values(first))
    assert both.report['fixture'] and both.fixture_position.shape == (len(both), 3)


def test_task_files_place_and_vary_the_stand(tmp_path):
    from cf_sim_bridge.tasks import TaskError, load_task, parse_task
    raw = {'waypoints': [{'cf': 'fs', 'gap_m': {'floor': 0.05, 'wall_x': 0.05, 'wall_y': 0.05},
                          'tilt_deg': [0, 0, 0], 'hold_s': 1.0}]}
    task = parse_task({**raw, 'fixture': {'offset_m': [0.01, 0, 0], 'yaw_deg': 3}})
    assert task.fixture_offset_m == (0.01, 0.0, 0.0) and task.fixture_yaw_deg == 3.0
    for bad, match in (({'offset_m': [0.01, 0]}, 'offset_m'), ({'yaw_deg': 90}, 'yaw_deg'),
                       ({'shift': 1}, "in fixture: unknown key 'shift'")):
        with pytest.raises(TaskError, match=match):
            parse_task({**raw, 'fixture': bad})
    with pytest.raises(TaskError, match='fixture_offset_m'):
        parse_task({**raw, 'variation': {'fixture_offset_m': [0.01, 0.01]}})
    assert load_task('A').fixture_offset_m == (0.0, 0.0, 0.0)


# ------------------------------------------------------------------------ the recognizer node
@pytest.fixture
def fixture_model(tmp_path):
    home = FixturePose.from_offset_yaw(CORNER)
    clf, fe = _synthetic_model(home)
    return save_model(CFModel(clf, fe, {}), tmp_path / 'fixture_model.npz')


def _node_stream(fixture: FixturePose, n_per_cf: int = 8):
    from test_recognizer_node import Stream
    w, p, q, labels = _synthetic(n_per_cf, 7)
    bp, bq = _moved(fixture, p, q)
    return Stream(w, bp, bq, labels)


def test_node_refuses_a_fixture_relative_model_without_any_pose(rclpy_context, tmp_path):
    """No parameter, no topic and no training stand recorded in the model: nothing could
    ever give the stand's pose (with a training stand the node assumes it:
    test_recognizer_stand.py)."""
    from rclpy.parameter import Parameter

    from cf_recognition.ros.recognizer_node import RecognizerNode
    home = FixturePose.from_offset_yaw(CORNER)
    clf, fe = _synthetic_model(home)
    fe.training_fixture = None
    path = save_model(CFModel(clf, fe, {}), tmp_path / 'no_stand.npz')
    with pytest.raises(FeatureError.__mro__[1], match='records no training stand'):
        RecognizerNode(context=rclpy_context, parameter_overrides=[
            Parameter('model_path', value=str(path)),
            Parameter('fixture_topic', value='')])


def test_node_takes_the_pose_from_the_parameter_and_the_topic(rclpy_context, fixture_model):
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from test_recognizer_node import start

    away = FixturePose.from_offset_yaw(CORNER, (0.015, 0.01, -0.002), -4.0)
    stream = _node_stream(away)
    model = load_model(fixture_model)
    expected = model.classifier.predict(model.extractor.transform(
        stream.wrench, stream.position, stream.quaternion, fixture=away))
    peer = start(rclpy_context, fixture_model, fixture_pose=away.values,
                 expected_pose_frame='base')
    try:
        assert list(peer.feed(stream, range(len(stream)))) == list(expected)
        diag = peer.latest_diagnostics(lambda s: s.values and any(
            kv.key == 'fixture_source' for kv in s.values))
        assert diag['fixture_source'] == 'parameter' and diag['pose_frame'] == 'fixture'
        # the latched topic overrides the parameter from its arrival on; another frame is not
        # taken (counted instead)
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pub = peer.peer.create_publisher(PoseStamped, 'sim/fixture_pose', qos)
        msg = PoseStamped()
        msg.header.frame_id = 'tool'
        msg.pose.orientation.w = 1.0
        pub.publish(msg)
        assert peer.spin_until(lambda: peer.node.fixture_rejected == 1)
        home = FixturePose.from_offset_yaw(CORNER)
        msg.header.frame_id = 'base'
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = home.position_m
        pub.publish(msg)
        assert peer.spin_until(lambda: peer.node.fixture_source == 'topic')
        at_home = _node_stream(home)
        later = 1_700_000_100_000_000_000       # stamps go on after the first feed's
        assert list(peer.feed(at_home, range(len(at_home)), start_ns=later)) == list(
            model.classifier.predict(
            model.extractor.transform(at_home.wrench, at_home.position, at_home.quaternion,
                                      fixture=home)))
        # a live parameter change takes effect on the next sample
        near = FixturePose.from_offset_yaw(CORNER, (0.016, 0.01, -0.002), -4.0)
        assert peer.node.set_parameters([Parameter('fixture_pose', value=near.values)])[
            0].successful
        assert peer.node.fixture_source == 'parameter'
        fed = peer.feed(stream, range(len(stream)), start_ns=later + 100_000_000_000)
        assert list(fed) == list(
            model.classifier.predict(model.extractor.transform(
                stream.wrench, stream.position, stream.quaternion, fixture=near)))
        bad = peer.node.set_parameters([Parameter('fixture_pose', value=[0.0] * 7)])
        assert not bad[0].successful and 'zero' in bad[0].reason
    finally:
        peer.close()


def test_node_waits_for_the_fixture_topic_and_counts_what_it_drops(rclpy_context,
                                                                   fixture_model):
    from test_recognizer_node import start

    stream = _node_stream(FixturePose.from_offset_yaw(CORNER))
    peer = start(rclpy_context, fixture_model, fixture_wait_s=600.0)
    try:
        for i in range(5):
            peer.send(1_700_000_000_000_000_000 + i * 10_000_000, stream, i)
        assert peer.spin_until(lambda: peer.node.invalid['no_fixture_pose'][0] +
                               peer.node.invalid['no_fixture_pose'][1] == 5)
        diag = peer.latest_diagnostics(lambda s: 'waiting for the fixture pose' in s.message)
        assert diag['level'] == b'\x01'
        assert peer.cfs == []
    finally:
        peer.close()

"""The joint-torque FRI model: kinematics, the damped inverse, its errors, its checks, fri-error."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cf_recognition import cli
from cf_sim_bridge.fri import FriNoiseModel
from cf_sim_bridge.fri_error import error_statistics, read_pairs
from cf_sim_bridge.fri_torque import Kinematics, TorqueFriEstimator, TorqueFriModel, urdf_chain
from cf_sim_bridge.record import simulate_to_bag
from cf_sim_bridge.scene import CornerScene, SceneConfig
from cf_sim_bridge.sim import LwrCornerSim
from cf_sim_bridge.tasks import TaskError, load_task, parse_task

SEED = 31


@pytest.fixture(scope='module')
def scene():
    sc = CornerScene(SceneConfig())
    yield sc
    sc.close()


def test_forward_kinematics_is_pybullets_without_calibration_error(scene):
    exact = Kinematics(urdf_chain(scene.urdf_text))
    rng = np.random.default_rng(SEED)
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, 7)
        scene.reset_joints(q)
        position, quaternion = scene.cube_pose()
        p, r = exact.tool_pose(q)
        np.testing.assert_allclose(p, position, atol=1e-7)
        from cf_sim_bridge.scene import matrix_from_quaternion
        np.testing.assert_allclose(r, matrix_from_quaternion(quaternion), atol=1e-7)
    # the calibration error moves the tool by a fraction of a millimetre, the same for one
    # robot seed and different for another
    m = TorqueFriModel()
    one = Kinematics(urdf_chain(scene.urdf_text), np.random.default_rng(1),
                     m.link_position_error_m, m.link_orientation_error_rad,
                     m.joint_offset_error_rad)
    q = np.full(7, 0.4)
    shift_mm = 1e3 * np.linalg.norm(one.tool_pose(q)[0] - exact.tool_pose(q)[0])
    assert 0.01 < shift_mm < 2.0


def test_damped_inverse_is_exact_away_from_singularities_and_bounded_near_them():
    est = TorqueFriEstimator(TorqueFriModel(), np.random.default_rng(0), [], 0.4, 5)
    rng = np.random.default_rng(SEED)
    jac = rng.standard_normal((6, 7))
    np.testing.assert_allclose(est.pseudo_inverse(jac) @ jac.T, np.eye(6), atol=1e-9)
    assert est.last_damping == 0.0
    # make the Jacobian nearly singular: one singular value 1e-4
    u, s, vt = np.linalg.svd(jac, full_matrices=False)
    s[-1] = 1e-4
    near = (u * s) @ vt
    inverse = est.pseudo_inverse(near)
    gain = np.linalg.norm(inverse, 2)
    # undamped the gain would be 1e4; damped it stays below 1 / (2 lambda)
    assert est.last_damping == pytest.approx(0.05, rel=1e-3)
    assert gain <= 1.0 / (2 * est.last_damping) + 1e-9 and np.isfinite(inverse).all()


def test_torque_estimate_error_on_a_run(tmp_path):
    """On the short task: the error against the true wrench is newtons, not tenths, and
    mostly slow (most of its power still there 1 s later: offsets, load, configuration),
    where the ideal model's is mostly its white noise. Same seed, same numbers."""
    out = tmp_path / 'torque'
    stats = simulate_to_bag('short', SEED, out)
    assert stats.fri_model == 'torque' and stats.dropped_wrench_samples == 0
    rows = {r['cf']: r for r in error_statistics([read_pairs(out)])}
    overall = rows['all']
    assert 0.5 < overall['rms_force_n'] < 8.0
    # in free space the error is the sensor's alone (in contact the estimate's 15-ms lag also
    # turns impacts, such as the programmed approach into 2f-2f, into short error spikes)
    assert rows['fs']['autocorr_force'] > 0.3 and overall['autocorr_torque'] > 0.3
    assert rows['fs']['samples'] > 100 and rows['f-f']['samples'] > 100
    ideal = tmp_path / 'ideal'
    simulate_to_bag('short', SEED, ideal, fri_model='ideal')
    ideal_all = error_statistics([read_pairs(ideal)])[-1]
    assert ideal_all['autocorr_torque'] < overall['autocorr_torque'] - 0.2
    with LwrCornerSim('short', SEED) as a, LwrCornerSim('short', SEED) as b:
        for _ in range(30):
            sa, sb = a.step_sample(), b.step_sample()
            np.testing.assert_array_equal(sa.wrench, sb.wrench)
            np.testing.assert_array_equal(sa.position, sb.position)


def test_pose_comes_from_the_encoders_not_the_link_pose():
    with LwrCornerSim('short', SEED) as sim:
        for _ in range(20):
            sample = sim.step_sample()
        offset_mm = 1e3 * np.linalg.norm(sample.position - np.array(sim._position))
    # calibration error + 0.01-deg encoder steps: off by a little, never by much
    assert 1e-3 < offset_mm < 2.0
    q = sample.quaternion_xyzw
    assert math.isclose(float(np.dot(q, q)), 1.0, rel_tol=1e-12) and q[3] >= 0


def _task(**top):
    base = {'waypoints': [{'cf': 'fs', 'gap_m': {'floor': 0.05, 'wall_x': 0.05,
                                                 'wall_y': 0.05},
                           'tilt_deg': [0, 0, 0], 'hold_s': 1.0}]}
    return parse_task({**base, **top}, 'mytask')


def test_task_chooses_and_overrides_the_fri_model():
    assert load_task('A').fri_model == 'torque' and isinstance(load_task('A').fri,
                                                               TorqueFriModel)
    task = _task(fri_model='ideal', fri={'force_noise_n': 0.5})
    assert task.fri == FriNoiseModel(force_noise_n=0.5)
    task = _task(fri={'coulomb_friction_nm': [0.2] * 7, 'robot_seed': 3})
    assert task.fri.coulomb_friction_nm == (0.2,) * 7 and task.fri.robot_seed == 3
    with LwrCornerSim(task, 0) as sim:
        assert sim.fri_model == 'torque' and sim.fri.model.robot_seed == 3
    with LwrCornerSim(task, 0, fri_model='ideal') as sim:      # the override: ideal defaults
        assert sim.fri_model == 'ideal' and sim.fri.model == FriNoiseModel()


@pytest.mark.parametrize('top, message', [
    ({'fri_model': 'perfect'}, "fri_model must be one of torque, ideal, got 'perfect'"),
    ({'fri': {'torque_noise_nm': -0.1}}, 'fri torque_noise_nm must be >= 0'),
    ({'fri': {'coulomb_friction_nm': [0.1] * 6 + [-0.1]}}, 'fri coulomb_friction_nm must be'),
    ({'fri': {'viscous_friction_nm_s_per_rad': [0.1] * 3}}, 'list of 7 numbers'),
    ({'fri': {'load_mass_error_kg': float('inf')}}, 'fri load_mass_error_kg must be finite'),
    ({'fri': {'load_mass_error_kg': 1e300}}, 'fri load_mass_error_kg=1e\\+300 is beyond'),
    ({'fri': {'load_com_error_m': [0.0, float('nan'), 0.0]}}, 'fri load_com_error_m must be'),
    ({'fri': {'damping_max': 0.0}}, 'fri damping_max must be > 0'),
    ({'fri': {'frobnicate': 1}}, "unknown fri key\\(s\\) \\['frobnicate'\\]"),
    ({'fri_model': 'ideal', 'fri': {'force_noise_n': -1}}, 'fri force_noise_n must be'),
    ({'fri_model': 'ideal', 'fri': {'coulomb_friction_nm': [0] * 7}}, 'for fri_model ideal'),
    ({'fri': [1, 2]}, 'fri must be a mapping'),
])
def test_bad_fri_settings_name_the_key(top, message):
    with pytest.raises(TaskError, match=message):
        _task(**top)


def test_fri_error_command_prints_per_cf_and_refuses_bags_without_truth(tmp_path, capsys):
    out = tmp_path / 'run'
    simulate_to_bag('short', SEED + 1, out)
    assert cli.main(['fri-error', str(out)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert 'RMS dF N' in lines[1] and lines[2].startswith('fs ') and lines[-2].startswith('all ')
    assert lines[-1].startswith('run-to-run bias (RMS of ') and '--wrench-bias-std' in lines[-1]
    # --docs: the same lines into a section of the page named after the bags
    page = tmp_path / 'results.md'
    assert cli.main(['fri-error', str(out), '--docs', str(page)]) == 0
    written = page.read_text(encoding='utf-8')
    assert '<!-- BEGIN fri-error-run -->' in written and lines[-1] in written
    assert f'Command: `cf-recognition fri-error {out} --docs {page}`' in written
    capsys.readouterr()
    # a bag without the ground truth (the old simulator's): one clear line, status 2
    from cf_recognition.io.bagio import BagWriter
    old = tmp_path / 'old'
    with BagWriter(old) as bag:
        for k in range(5):
            bag.write_fri_sample(k * 10_000_000, [0.0] * 6, [0.0] * 3, [0, 0, 0, 1.0], 'fs')
    assert cli.main(['fri-error', str(old)]) == 2
    assert 'no /sim/true_wrench messages' in capsys.readouterr().err
    assert cli.main(['fri-error', str(out), '--lag-s', '0']) == 2


def test_statistics_of_a_known_error():
    """A constant error is all bias; white noise has no 1-s memory; a slow sinusoid has."""
    t = np.arange(2000) * 10_000_000
    true = np.zeros((2000, 6))
    labels = np.array(['fs'] * 1000 + ['f-f'] * 1000, dtype=object)
    rng = np.random.default_rng(SEED)
    est = true.copy()
    est[:, 0] = 2.0
    rows = error_statistics([(t, est, true, labels)])
    assert rows[-1]['rms_force_n'] == pytest.approx(2.0) and rows[-1]['bias_force_n'] == \
        pytest.approx(2.0)
    assert rows[-1]['autocorr_force'] == pytest.approx(1.0)     # all of it persists
    est = true + rng.standard_normal((2000, 6))
    row = error_statistics([(t, est, true, labels)])[-1]
    assert abs(row['autocorr_force']) < 0.1 and abs(row['autocorr_force_centred']) < 0.1
    est = true.copy()
    est[:, :3] = np.sin(2 * np.pi * t[:, None] * 1e-9 / 10.0)      # 10-s period
    row = error_statistics([(t, est, true, labels)])[-1]
    assert row['autocorr_force_centred'] == pytest.approx(math.cos(2 * np.pi / 10.0), abs=0.1)


def test_model_dataclass_defaults_are_valid():
    # every default passes the task-file checks (the checks and the defaults agree)
    from cf_sim_bridge.fri_torque import torque_model_from_mapping
    defaults = {f.name: getattr(TorqueFriModel(), f.name)
                for f in dataclasses.fields(TorqueFriModel)}
    values = {k: list(v) if isinstance(v, tuple) else v for k, v in defaults.items()}
    assert torque_model_from_mapping(values, 'defaults') == TorqueFriModel()

"""The run-to-run wrench offset (the recipe's ``RunOffset`` step / ``train --wrench-bias-std``):
every component
widened by it, exactly, in the validation too; what it buys on a run with another offset."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from cf_recognition import cli
from cf_recognition.core.mixture import GaussianMixture
from cf_recognition.core.model_io import load_model
from cf_recognition.errors import TrainingError
from cf_recognition.training import PAPER, CrossValidation, Fixed, RunOffset, fit_classifier
from cf_recognition.training.recipe import DEFAULT_WRENCH_BIAS_STD
from cf_sim_bridge.fri_error import run_to_run_bias

SEED = 47


@pytest.mark.parametrize('kind', ['full', 'tied', 'diag', 'spherical'])
def test_added_variance_is_the_convolution_with_a_gaussian(kind):
    X = np.random.default_rng(SEED).normal(size=(400, 3)) * [1.0, 2.0, 0.5]
    mix = GaussianMixture(2, covariance_type=kind, random_state=0).fit(X)
    add = np.array([0.3, 0.0, 1.2])
    wide = mix.with_added_variance(add)
    assert wide.covariance_type == ('diag' if kind == 'spherical' else kind)
    full = {'full': lambda c: c, 'tied': lambda c: np.stack([c, c]),
            'diag': lambda c: np.stack([np.diag(v) for v in c]),
            'spherical': lambda c: np.stack([np.eye(3) * v for v in c])}
    covs = full[kind](mix.covariances_)
    x = X[:5]
    density = sum(w * multivariate_normal(m, c + np.diag(add)).pdf(x)
                  for w, m, c in zip(mix.weights_, mix.means_, covs))
    np.testing.assert_allclose(wide.score_samples(x), np.log(density), rtol=1e-10)
    np.testing.assert_array_equal(wide.means_, mix.means_)
    np.testing.assert_allclose(mix.with_added_variance(np.zeros(3)).score_samples(x),
                               mix.score_samples(x), rtol=1e-12)
    for bad in ([1.0, 2.0], [-1.0, 0.0, 0.0], [np.nan, 0.0, 0.0]):
        with pytest.raises(TrainingError, match='variance must be 3 finite non-negative'):
            mix.with_added_variance(bad)


@pytest.mark.parametrize('kind', ['full', 'tied', 'diag', 'spherical'])
def test_added_covariance_per_component_is_the_convolution_with_a_gaussian(kind):
    X = np.random.default_rng(SEED).normal(size=(400, 3)) * [1.0, 2.0, 0.5]
    mix = GaussianMixture(2, covariance_type=kind, random_state=0).fit(X)
    u = np.array([[0.5, 0.5, 0.0], [0.0, 0.0, 0.0]])       # a shared shift, first component
    add = u[:, :, None] * u[:, None, :]
    wide = mix.with_added_covariance(add)
    assert wide.covariance_type == 'full'
    full = {'full': lambda c: c, 'tied': lambda c: np.stack([c, c]),
            'diag': lambda c: np.stack([np.diag(v) for v in c]),
            'spherical': lambda c: np.stack([np.eye(3) * v for v in c])}
    x = X[:5]
    density = sum(w * multivariate_normal(m, c + a).pdf(x) for w, m, c, a in
                  zip(mix.weights_, mix.means_, full[kind](mix.covariances_), add))
    np.testing.assert_allclose(wide.score_samples(x), np.log(density), rtol=1e-10)
    assert mix.with_added_covariance(np.zeros((2, 3, 3))) is mix
    with pytest.raises(TrainingError, match='symmetric'):
        mix.with_added_covariance(np.ones((2, 3, 3)) * np.arange(3))


def _offset(n_components, std=None, covariance_type: str = 'full', **changes):
    """The paper's recipe with ``n_components`` ('auto': cross-validated) and a RunOffset of
    ``std`` (6,) (None: none)."""
    selection = CrossValidation() if n_components == 'auto' else \
        Fixed(n_components, covariance_type)
    return PAPER.replace(selection=selection, rejection_quantile=None,
                         widen=() if std is None else (RunOffset(tuple(std)),), **changes)


def _run(rng, offset, n=300):
    """One recording, 12 features: CF 'tight' (a contact: small spread) and CF 'broad' (free
    space) apart in the first wrench feature; the whole recording shifted by ``offset``."""
    tight = rng.normal(0.0, 0.1, (n, 12))
    broad = rng.normal(0.0, 1.0, (n, 12))
    broad[:, 0] += 2.0
    X = np.vstack([tight, broad]) + offset
    return X, np.array(['tight'] * n + ['broad'] * n)


def test_a_model_widened_by_the_offset_recognises_a_run_with_another_offset():
    rng = np.random.default_rng(SEED)
    X, y = _run(rng, np.zeros(12))
    shift = np.zeros(12)
    shift[:6] = [0.6, -0.4, 0.3, 0.1, -0.1, 0.05]     # another run: the sensor drifted
    Xn, yn = _run(rng, shift)
    for k in (1, 'auto'):
        plain = fit_classifier(X, y, recipe=_offset(k))
        wide = fit_classifier(X, y, recipe=_offset(k, [0.5] * 6))
        assert plain.score(X, y) > 0.99 and wide.score(X, y) > 0.99
        assert plain.score(Xn, yn) < 0.7            # 'tight' falls to the broad model
        assert wide.score(Xn, yn) > 0.97


@pytest.mark.parametrize('structure, kind', [('joint', 'full'), ('joint', 'diag'),
                                             ('per_signal', 'full')])
def test_every_component_gets_exactly_the_bias_variance(structure, kind):
    rng = np.random.default_rng(SEED + 1)
    X, y = _run(rng, np.zeros(12), n=200)
    bias = np.r_[np.linspace(0.2, 0.7, 6), np.zeros(6)]
    # one recording: 2 s^2 (the training run's offset and the next run's, independent);
    # K recordings: 2 s^2 / K (their scatter is already in the fit)
    for groups, k in ((None, 1), (np.tile(np.repeat(np.arange(4), 50), 2), 4)):
        plain = fit_classifier(X, y, groups, _offset(2, None, kind, structure=structure))
        wide = fit_classifier(X, y, groups, _offset(2, bias[:6], kind, structure=structure))
        add = 2.0 / k * (bias / plain.feature_scale_) ** 2
        for p, w in zip(plain.mixtures_, wide.mixtures_):
            if structure == 'joint':
                expect = p.covariances_ + (np.diag(add) if kind == 'full' else add)
                np.testing.assert_allclose(w.covariances_, expect, rtol=1e-12)
            else:
                for j, (pj, wj) in enumerate(zip(p, w)):
                    np.testing.assert_allclose(wj.covariances_, pj.covariances_ + add[j],
                                               rtol=1e-12)


@pytest.mark.parametrize('bad, match', [((0.1,) * 5, 'needs 6 values'),
                                        ((-0.1,) * 6, r'must be >= 0'),
                                        ((np.nan,) * 6, 'finite number'),
                                        (('big',) * 6, 'finite number')])
def test_a_bad_offset_is_refused(bad, match):
    with pytest.raises(TrainingError, match=match):
        RunOffset(bad)


def _train(capsys, bag, out, *extra):
    try:
        status = cli.main(['train', str(bag), '--out', str(out), '--json', *map(str, extra)])
    except SystemExit as stop:           # argparse refusing a value
        status = stop.code
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_train_widens_by_default_and_says_so(tmp_path, capsys, bag):
    status, out, err = _train(capsys, bag, tmp_path / 'd.npz')
    assert status == 0, err
    assert json.loads(out)['wrench_bias_std'] == list(DEFAULT_WRENCH_BIAS_STD)
    assert 'wrench widened for the run-to-run offset: std F 0.87 0.87 0.87 N' in err
    assert load_model(tmp_path / 'd.npz').metadata['recipe']['widen'][0] == {
        'step': 'run_offset', 'wrench_std': list(DEFAULT_WRENCH_BIAS_STD), 'distance_std': 0.0}
    status, out, err = _train(capsys, bag, tmp_path / 't.npz', '--wrench-bias-std', '1.5,0.2')
    assert status == 0 and json.loads(out)['wrench_bias_std'] == [1.5] * 3 + [0.2] * 3
    status, out, err = _train(capsys, bag, tmp_path / 'z.npz', '--wrench-bias-std', '0')
    assert status == 0 and json.loads(out)['wrench_bias_std'] is None
    assert 'no run-to-run wrench offset modelled' in err
    status, out, err = _train(capsys, bag, tmp_path / 'p.npz', '--preset', 'paper')
    assert status == 0 and json.loads(out)['wrench_bias_std'] is None


@pytest.mark.parametrize('value, message', [('1,2,3', 'expected F,T (two numbers), six'),
                                            ('a,b', 'expected F,T or six'),
                                            ('-1,0', 'finite numbers >= 0'),
                                            ('inf,1', 'finite numbers >= 0')])
def test_bad_wrench_bias_std_is_refused(tmp_path, capsys, bag, value, message):
    status, out, err = _train(capsys, bag, tmp_path / 'x.npz', f'--wrench-bias-std={value}')
    assert status == 2 and message in err and not (tmp_path / 'x.npz').exists()


def test_preset_paper_refuses_a_wrench_bias(tmp_path, capsys, bag):
    status, _, err = _train(capsys, bag, tmp_path / 'x.npz', '--preset', 'paper',
                            '--wrench-bias-std', '1,0.5')
    assert status == 2 and 'cannot be combined with --wrench-bias-std' in err


def test_run_to_run_bias_is_the_rms_of_the_per_run_per_cf_means():
    t = np.arange(400) * 10_000_000
    labels = np.array(['fs'] * 200 + ['other'] * 20 + ['f-f'] * 180, dtype=object)
    true = np.zeros((400, 6))
    rng = np.random.default_rng(SEED)
    bags = []
    for offset in ([1.0, 0, 0, 0.2, 0, 0], [-1.0, 0, 0, 0.2, 0, 0]):
        est = true + offset + 0.01 * rng.standard_normal((400, 6))
        est[200:220] += 50.0                    # transitions are left out
        bags.append((t, est, true, labels))
    bias = run_to_run_bias(bags)
    assert bias['means'] == 4
    np.testing.assert_allclose(bias['force_n'], [1.0, 0.0, 0.0], atol=2e-3)
    np.testing.assert_allclose(bias['torque_nm'], [0.2, 0.0, 0.0], atol=2e-3)
    assert bias['force_axis_n'] == pytest.approx(1.0 / np.sqrt(3), abs=2e-3)


def test_the_next_run_estimate_of_one_recording_matches_runs_with_new_offsets():
    """One recording: no copy to hold out, so the expected CSR of a repeat is the training
    samples re-classified with the offset drawn anew. In a world whose offsets are what the
    model assumes, it matches the mean CSR of new runs, and a larger offset lowers it."""
    rng = np.random.default_rng(SEED)

    def run(offset, n=300):     # two CFs apart in the first force only, the same poses
        X = rng.normal(0.0, 1.0, (2 * n, 12))
        X[:n, :6] *= 0.3
        X[n:, 0] += 3.0
        return X + offset, np.array(['contact'] * n + ['free'] * n)

    X, y = run(np.zeros(12))
    s = 0.6
    bias = [s] * 6 + [0.0] * 6
    clf = fit_classifier(X, y, recipe=_offset('auto', bias[:6]))
    estimate = clf.cv_report_['next_run']
    assert 'simulated run-to-run wrench offsets' in estimate['method']
    runs = []
    for _ in range(100):    # the next run's offset against the training run's: N(0, 2 s^2)
        shift = np.zeros(12)
        shift[:6] = rng.normal(0.0, s * np.sqrt(2.0), 6)
        Xn, yn = run(shift)
        runs.append(clf.score(Xn, yn))
    assert 0.6 < np.mean(runs) < 0.99                    # the offset matters here
    # both are means over random offsets (the runs' standard error here about 0.01, the
    # estimate's 16 draws of two CFs' offsets about 0.02)
    assert abs(estimate['csr'] - np.mean(runs)) < 0.05
    again = fit_classifier(X, y, recipe=_offset('auto', bias[:6]))
    assert again.cv_report_['next_run'] == estimate       # deterministic
    small = fit_classifier(X, y, recipe=_offset('auto', [0.1] * 6))
    assert small.cv_report_['next_run']['csr'] > estimate['csr'] + 0.05
    plain = fit_classifier(X, y, recipe=_offset('auto'))
    assert plain.cv_report_['next_run']['csr'] == plain.score(X, y)
    assert 'no run-to-run offset assumed' in plain.cv_report_['next_run']['method']


def test_the_next_run_estimate_of_several_recordings_leaves_one_out():
    rng = np.random.default_rng(SEED)
    runs = [_run(rng, np.r_[rng.normal(0.0, 0.3, 6), np.zeros(6)]) for _ in range(3)]
    X = np.vstack([r[0] for r in runs])
    y = np.concatenate([r[1] for r in runs])
    groups = np.repeat(np.arange(3), len(runs[0][1]))
    clf = fit_classifier(X, y, groups, _offset('auto', [0.3] * 6))
    report = clf.cv_report_
    assert report['next_run'] == {'csr': report['cv_csr_by_folds']['recordings'],
                                  'method': 'leave one recording out'}


def test_train_prints_the_next_run_estimate(tmp_path, capsys, bag):
    status, out, err = _train(capsys, bag, tmp_path / 'd.npz')
    assert status == 0, err
    result = json.loads(out)
    assert 0.0 < result['next_run_csr'] <= 1.0
    assert f'expected CSR on a repeat of the demonstrations: {100 * result["next_run_csr"]:.2f} %' \
        in err
    assert load_model(tmp_path / 'd.npz').classifier.cv_report_['next_run']['csr'] == \
        result['next_run_csr']


def test_the_pose_offset_widens_the_distances_a_component_holds_as_one_shift_per_plane():
    from cf_recognition.core.contact_geometry import ContactGeometryFeatures
    from cf_recognition.training.fit import FitContext
    blocks = ContactGeometryFeatures().blocks
    rng = np.random.default_rng(SEED)
    X = rng.normal(0.0, 1e-5, (300, 12))
    X[:, 6:12] += 0.001                       # wall_x and wall_y: clipped to "far"
    X[:, :3] += rng.normal(0.0, 1.0, (300, 3))
    mean, scale = X.mean(axis=0), X.std(axis=0)
    mix = GaussianMixture(1, random_state=0).fit((X - mean) / scale)
    context = FitContext(scale, blocks, 0, np.zeros(12), mean, 0.001)
    s = 1e-4
    wide = RunOffset((0.0,) * 6, distance_std=s).widen(mix, 2, 1, context)
    added = (wide.covariances_ - mix.covariances_)[0] * np.outer(scale, scale)
    floor = list(blocks['distance:floor'])
    expected = np.zeros((12, 12))
    expected[np.ix_(floor, floor)] = 2 * s ** 2 / 2
    np.testing.assert_allclose(added, expected, atol=1e-18)

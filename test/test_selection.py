"""Cross-validated per-CF model selection, the inverse-Wishart MAP prior, and train's options
(--preset paper, --json) built on them."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import invwishart, multivariate_normal
from test_dataset import synthetic_samples, write_bag

from cf_recognition import cli
from cf_recognition.core.covariance_prior import (
    inverse_wishart_mode,
    map_covariances,
    prior_parameters,
)
from cf_recognition.core.features import FeatureExtractor
from cf_recognition.core.mixture import GaussianMixture
from cf_recognition.core.model_io import (
    HASH_KEY,
    CFModel,
    content_sha256,
    load_model,
    model_to_arrays,
    save_model,
    write_arrays,
)
from cf_recognition.errors import TrainingError
from cf_recognition.training import PAPER, CrossValidation, Fixed, fit_classifier
from cf_recognition.training.selection import (
    component_parameters,
    make_folds,
    supported_components,
)

#: the selection without anything added or widened
CV = PAPER.replace(selection=CrossValidation(), rejection_quantile=None)

# ------------------------------------------------------------------ the prior's maths

def test_map_covariance_is_the_inverse_wishart_posterior_mode_of_scipy():
    rng = np.random.default_rng(101)
    d, n, n0 = 4, 30, 12.0
    X = rng.normal(size=(n, d)) @ rng.normal(size=(d, d))
    mu = X.mean(axis=0)
    scatter = (X - mu).T @ (X - mu)
    target = np.diag(rng.uniform(0.5, 2.0, d))
    psi, nu = prior_parameters(target, n0)
    assert nu == n0 - d - 1
    ours = map_covariances((scatter / n)[None], np.array([float(n)]), target, n0)[0]
    # the posterior of the covariance given the mean is IW(psi + S, nu + n)
    reference = invwishart(df=nu + n, scale=psi + scatter).mode()
    np.testing.assert_allclose(ours, reference, rtol=1e-12)
    np.testing.assert_allclose(inverse_wishart_mode(psi + scatter, nu + n), reference,
                               rtol=1e-12)
    # and it maximises likelihood x prior: any symmetric perturbation lowers it
    def log_posterior(cov):
        return (multivariate_normal(mu, cov).logpdf(X).sum()
                + invwishart(df=nu, scale=psi).logpdf(cov))
    best = log_posterior(ours)
    for _ in range(20):
        e = rng.normal(size=(d, d)) * 1e-3
        assert log_posterior(ours + e + e.T) < best


def test_map_diag_is_entrywise_and_zero_strength_is_maximum_likelihood():
    cov = np.array([[1.0, 4.0], [0.5, 2.0]])
    nk = np.array([10.0, 30.0])
    out = map_covariances(cov, nk, np.array([2.0, 2.0]), 10.0)
    np.testing.assert_allclose(out, [[1.5, 3.0], [0.875, 2.0]])
    np.testing.assert_allclose(map_covariances(cov, nk, np.eye(2) * 2.0, 0.0), cov)


def test_map_em_with_one_component_is_the_closed_form():
    rng = np.random.default_rng(102)
    X = rng.normal(size=(200, 3)) * [1.0, 2.0, 0.5]
    target = np.array([4.0, 4.0, 4.0])
    gm = GaussianMixture(1, covariance_prior=target, prior_strength=50.0, reg_covar=0.0,
                         random_state=0).fit(X)
    ml = np.cov(X.T, bias=True)
    np.testing.assert_allclose(gm.covariances_[0], (200 * ml + 50 * np.diag(target)) / 250,
                               rtol=1e-9)
    with pytest.raises(TrainingError, match='covariance_prior'):
        GaussianMixture(1, prior_strength=1.0).fit(X)


# ------------------------------------------------------------------ folds

def test_folds_leave_one_recording_out_with_two_recordings():
    labels = np.array(['a'] * 50 + ['b'] * 50 + ['a'] * 40 + ['b'] * 40)
    groups = np.array([0] * 100 + [1] * 80)
    plan = make_folds(labels, groups)
    assert plan.n_folds == 2
    np.testing.assert_array_equal(plan.fold, groups)
    assert plan.scheme == {'a': 'leave one recording out', 'b': 'leave one recording out'}


def test_folds_one_recording_visits_blocks_guards_and_fallback():
    # a visited twice, b once (long enough for blocks), c once with too few samples
    labels = np.array(['a'] * 60 + ['b'] * 300 + ['a'] * 60 + ['c'] * 40)
    plan = make_folds(labels, None, n_blocks=3, guard=10, min_block=26, block_len=50)
    assert plan.n_folds == 3
    assert set(plan.fold[:60]) == {0} and set(plan.fold[360:420]) == {1}
    assert plan.scheme['a'] == 'leave one visit out (2 visits)'
    b = plan.fold[60:360]
    assert set(b.tolist()) == {-2, 0, 1, 2}
    assert np.sum(b == -2) == 2 * 10 * 5        # 6 blocks, 5 inner edges, 10 each side
    # a held-out block never touches a training sample of the same CF: guards between
    runs = np.flatnonzero(np.diff(b) != 0)
    for i in runs:
        assert -2 in (b[i], b[i + 1])
    assert plan.fallback == ['c'] and 'fallback: 1 full-covariance component' in plan.notes[0]
    assert set(plan.fold[420:].tolist()) == {-1}


def test_folds_parts_hold_out_the_same_part_of_every_recording_and_both_adds_them():
    # two copies of one program: a visited twice, b once (blocks), c once and short
    one = ['a'] * 60 + ['b'] * 300 + ['a'] * 60 + ['c'] * 40
    labels = np.array(one + one)
    groups = np.repeat([0, 1], len(one))
    parts = make_folds(labels, groups, n_blocks=3, guard=10, min_block=26, block_len=50,
                       scheme='parts')
    assert parts.n_folds == 3
    first, second = parts.fold[:len(one)], parts.fold[len(one):]
    np.testing.assert_array_equal(first, second)      # fold k: part k of every recording
    assert parts.scheme['a'] == 'leave one visit out (2 visits) of each of 2 recordings'
    assert parts.fallback == ['c']
    both = make_folds(labels, groups, n_blocks=3, guard=10, min_block=26, block_len=50,
                      scheme='both')
    assert both.n_folds == 2 + 3 and both.fallback == [] and both.notes == []
    assert both.scheme['b'].startswith('leave one recording out + 6 time blocks in 3 folds')
    np.testing.assert_array_equal(both.held(1), groups == 1)
    np.testing.assert_array_equal(both.held(2 + 1), parts.held(1))
    np.testing.assert_array_equal(both.training(2 + 1), parts.training(1))
    assert not np.any(both.training(3) & both.held(3))
    # one recording: 'both' is the one-recording plan
    single = make_folds(np.array(one), None, scheme='both')
    assert single.n_folds == 3 and single.fallback == ['c']
    with pytest.raises(TrainingError, match="fold scheme must be one of"):
        make_folds(labels, groups, scheme='runs')


def test_component_support():
    assert component_parameters(12, 'full') == 91 and component_parameters(12, 'diag') == 25
    ten = {'samples_per_parameter': 10.0}   # the usual rule of thumb for independent samples
    assert supported_components(1000, 12, 'tied', **ten) == 1      # the shared 78 count once
    assert supported_components(1300, 12, 'tied', **ten) == 4      # 10 x (4 x 13 + 78) = 1300
    assert supported_components(342, 12, 'full', **ten) == 1       # never below one
    assert supported_components(1711, 12, 'diag', **ten) == 6
    assert supported_components(2000, 12, 'full', **ten) == 2
    # the default asks 20 per parameter (samples at 100 Hz are not independent)
    assert supported_components(2600, 12, 'tied') == 4
    assert supported_components(2599, 12, 'tied') == 3
    assert supported_components(2000, 12, 'full') == 1
    assert supported_components(3640, 12, 'full') == 2


# ------------------------------------------------------------------ the classifier

def _runs(seed: int, n_runs: int = 2):
    """Runs of three 12-D CFs; each run shifts every CF a little (as demonstrations do)."""
    rng = np.random.default_rng(seed)
    centres = {'fs': 0.0, 'v-f': 3.0, 'f-f': -3.0}
    X, y, g = [], [], []
    for r in range(n_runs):
        for cf in ('fs', 'v-f', 'fs', 'f-f'):
            n = 150
            X.append(rng.normal(centres[cf], 1.0, (n, 12)) + rng.normal(0.0, 0.3, 12))
            y += [cf] * n
            g += [r] * n
    return np.vstack(X), np.array(y), np.array(g)


def test_cv_selection_report_and_determinism():
    X, y, g = _runs(103)
    clf = fit_classifier(X, y, g, CV)
    cv = clf.cv_report_
    assert cv['criterion'] == 'csr' and 0.9 < cv['cv_csr'] <= 1.0
    # the default scheme 'both': two leave-one-recording-out folds, then three of the parts
    assert [f['fold'] for f in cv['folds']] == [0, 1, 2, 3, 4]
    assert cv['scheme']['fs'].startswith('leave one recording out + leave one visit out')
    # the CSR of each plan's folds; held-out counts weigh them into cv_csr
    by = cv['cv_csr_by_folds']
    assert set(by) == {'recordings', 'parts'}
    held = [sum(f['held_out'] for f in cv['folds'] if lo <= f['fold'] < hi)
            for lo, hi in ((0, 2), (2, 5))]
    assert cv['cv_csr'] == pytest.approx((by['recordings'] * held[0] + by['parts'] * held[1])
                                         / sum(held))
    assert set(cv['selected']) == {'f-f', 'fs', 'v-f'}
    for cf, sel in cv['selected'].items():
        assert sel['covariance_type'] in ('full', 'tied', 'diag', 'spherical')
        assert 1 <= sel['n_components'] <= 8 and sel['reg_covar'] > 0
        assert clf.n_components_[cf] == sel['n_components']
        assert clf.covariance_types_[cf] == sel['covariance_type']
    assert all(r['selected'] == cv['selected'][r['label']] for r in clf.fit_report_)
    again = fit_classifier(X, y, g, CV)
    assert again.cv_report_['selected'] == cv['selected']
    np.testing.assert_array_equal(again.log_likelihoods(X[:50]), clf.log_likelihoods(X[:50]))
    by_ll = fit_classifier(X, y, g, CV.replace(selection=CrossValidation(criterion='loglik')))
    assert by_ll.cv_report_['criterion'] == 'loglik'
    one_out = fit_classifier(X, y, g, CV.replace(selection=CrossValidation(folds='recordings')))
    assert [f['fold'] for f in one_out.cv_report_['folds']] == [0, 1]
    with pytest.raises(TrainingError, match="folds must be a non-empty list of"):
        CrossValidation(folds='runs')


def test_cv_fallback_and_guards():
    X, y, _ = _runs(104, n_runs=1)
    keep = np.flatnonzero(y != 'v-f')
    few_vf = np.flatnonzero(y == 'v-f')[:40]
    idx = np.sort(np.concatenate([keep, few_vf]))
    clf = fit_classifier(X[idx], y[idx], recipe=CV)
    assert clf.cv_report_['scheme']['v-f'] == 'not validated'
    assert clf.cv_report_['selected']['v-f'] == {'n_components': 1, 'covariance_type': 'full',
                                                 'reg_covar': 1e-6, 'prior_strength': 0.0}
    assert clf.cv_report_['cv_per_cf']['v-f'] is None
    assert "CF 'v-f' is visited once with 40 samples" in clf.cv_report_['notes'][0]
    with pytest.raises(TrainingError, match="CF 'v-f' has 5 samples, fewer than the 13"):
        fit_classifier(X[np.concatenate([keep, few_vf[:5]])],
                       y[np.concatenate([keep, few_vf[:5]])], recipe=CV)
    with pytest.raises(TrainingError, match="cross-validation chooses joint mixtures"):
        CV.replace(structure='per_signal')
    fixed = fit_classifier(X, y, recipe=CV.replace(selection=Fixed(3)))
    assert 'fewer than 20 samples per parameter' in fixed.support_warnings_[0]


def test_model_file_keeps_per_cf_types_and_old_files_load(tmp_path: Path):
    X, y, g = _runs(105)
    clf = fit_classifier(X, y, g, CV.replace(selection=CrossValidation(covariance_types=('diag',))))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    model = CFModel(clf, FeatureExtractor.fitted(q), {})
    path = save_model(model, tmp_path / 'm.npz')
    loaded = load_model(path)
    assert loaded.classifier.covariance_types_ == clf.covariance_types_
    assert loaded.classifier.cv_report_['selected'] == clf.cv_report_['selected']
    np.testing.assert_allclose(loaded.classifier.log_likelihoods(X[:20]),
                               clf.log_likelihoods(X[:20]))
    # a version-1 file from before per-CF selection: one covariance_type, no cv, no free
    # space, the classifier's constructor arguments of its day
    old = fit_classifier(X, y, recipe=CV.replace(selection=Fixed(3)))
    arrays = model_to_arrays(CFModel(old, FeatureExtractor.fitted(q), {}))
    meta = json.loads(str(arrays['metadata_json']))
    del meta['covariance_types'], meta['free_space']
    meta.update(format_version=1, covariance_type='full',
                training={'n_components': 3, 'selection': 'bic', 'random_state': 0})
    arrays['metadata_json'] = np.array(json.dumps(meta), dtype=np.str_)
    arrays[HASH_KEY] = np.array(content_sha256(arrays), dtype=np.str_)
    write_arrays(arrays, tmp_path / 'old.npz')
    back = load_model(tmp_path / 'old.npz')
    assert back.classifier.covariance_types_ == {cf: 'full' for cf in old.labels_}
    assert back.classifier.free_space_label_ == 'fs'   # the weakest mixture mean force
    np.testing.assert_allclose(back.classifier.log_likelihoods(X[:20]),
                               old.log_likelihoods(X[:20]))


# ------------------------------------------------------------------ train's options

@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    root = tmp_path_factory.mktemp('selection_bags')
    segments = (('fs', 120), ('v-f', 150), ('fs', 120), ('f-f', 150), ('fs', 120))
    return write_bag(root / 'train', synthetic_samples(segments, seed=106))


def _cli(capsys, *argv):
    status = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_train_json_is_one_object_with_the_validation(tmp_path, capsys, bag):
    status, out, err = _cli(capsys, 'train', bag, '--out', tmp_path / 'm.npz', '--json')
    assert status == 0, err
    result = json.loads(out)  # the whole of stdout is one JSON object
    assert 0.0 <= result['cv_csr'] <= 1.0 and result['cv_criterion'] == 'csr'
    assert set(result['cv_per_cf']) == set(result['selected']) == {'fs', 'v-f', 'f-f'}
    assert all(0.0 <= f['csr'] <= 1.0 for f in result['folds'])
    assert result['cv_scheme']['fs'].startswith('leave one visit out')
    assert result['train_s'] == pytest.approx(result['read_s'] + result['fit_s'])
    assert 'cross-validated CSR' in err and 'cross-validated CSR' not in out
    model = load_model(tmp_path / 'm.npz')
    assert model.metadata['recipe']['selection']['method'] == 'cv'
    assert model.classifier.cv_report_['selected'] == result['selected']


def test_preset_paper_is_the_papers_model_and_refuses_selection_options(tmp_path, capsys, bag):
    status, out, err = _cli(capsys, 'train', bag, '--out', tmp_path / 'p.npz', '--preset',
                            'paper', '--json')
    assert status == 0, err
    result = json.loads(out)
    assert result['cv_csr'] is None and result['preset'] == 'paper'
    assert all(s == {'n_components': 3, 'covariance_type': 'full', 'reg_covar': 1e-6,
                     'prior_strength': 0.0} for s in result['selected'].values())
    assert 'fewer than 20 samples per parameter' in result['warnings'][0]
    for extra in (['--components', '2'], ['--selection', 'bic'], ['--reg-covar', '0.1'],
                  ['--covariance', 'diag'], ['--cv-score', 'loglik']):
        status, out, err = _cli(capsys, 'train', bag, '--out', tmp_path / 'x.npz',
                                '--preset', 'paper', *extra)
        assert status == 2 and f'cannot be combined with {extra[0]}' in err
        assert 'Traceback' not in err and not (tmp_path / 'x.npz').exists()
    status, out, err = _cli(capsys, 'train', bag, '--out', tmp_path / 'x.npz',
                            '--components', '3', '--selection', 'cv')
    assert status == 2 and 'nothing to choose' in err


def test_cv_folds_option(tmp_path, capsys, bag):
    status, out, err = _cli(capsys, 'train', bag, bag, '--out', tmp_path / 'r.npz', '--json',
                            '--cv-folds', 'recordings')
    assert status == 0, err
    assert load_model(tmp_path / 'r.npz').metadata['recipe']['selection']['folds'] == \
        'recordings'
    assert all(s == 'leave one recording out' for s in json.loads(out)['cv_scheme'].values())
    assert json.loads(out)['cv_csr_by_folds'] is None      # one plan: nothing to split
    status, out, err = _cli(capsys, 'train', bag, bag, '--out', tmp_path / 'b.npz', '--json')
    assert set(json.loads(out)['cv_csr_by_folds']) == {'recordings', 'parts'}
    assert 'of which leaving one bag out (a repeat of a demonstration)' in err
    status, out, err = _cli(capsys, 'train', bag, '--out', tmp_path / 'x.npz', '--preset',
                            'paper', '--cv-folds', 'parts')
    assert status == 2 and 'cannot be combined with --cv-folds' in err
    status, out, err = _cli(capsys, 'train', bag, '--out', tmp_path / 'x.npz', '--selection',
                            'bic', '--cv-folds', 'parts')
    assert status == 2 and '--cv-folds are for --selection cv' in err


def test_the_floor_is_chosen_only_when_the_recipe_lists_floors(tmp_path, capsys, bag):
    from cf_recognition.io.dataset import load_dataset
    from cf_recognition.training import DEFAULT, CrossValidation, train
    status, out, err = _cli(capsys, 'train', bag, '--out', tmp_path / 'd.npz', '--json')
    assert status == 0, err
    tried = {row[0]['reg_covar'] for rows in
             load_model(tmp_path / 'd.npz').classifier.cv_report_['scores'].values()
             for row in rows}
    assert tried == {1e-6}                       # the default: no floor beyond the base
    floors = (1e-6, 1e-3, 1e-2)
    model, _ = train(load_dataset(bag), DEFAULT.replace(
        selection=CrossValidation(reg_covars=floors)))
    report = model.classifier.cv_report_
    tried = {row[0]['reg_covar'] for rows in report['scores'].values() for row in rows}
    assert tried == set(floors)
    assert {s['reg_covar'] for s in report['selected'].values()} <= tried
    with pytest.raises(SystemExit) as stop:
        cli.main(['train', str(bag), '--out', str(tmp_path / 'x.npz'), '--reg-covar', 'auto'])
    assert stop.value.code == 2 and "got 'auto'" in capsys.readouterr().err

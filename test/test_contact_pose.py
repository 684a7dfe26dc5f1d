"""Contact poses widened along their manifold (the recipe's ``ContactPoses`` step /
``train --contact-pose-spread``): every contact CF's pose block is multiplied by 1 + c, so
a contact held further along its plane than the demonstration went is still that contact,
free space is left as it is, and ``GaussianMixture.with_block_inflated`` does the arithmetic."""
from __future__ import annotations

import json

import numpy as np
import pytest
from test_wrench_bias import _train

from cf_recognition.core.mixture.gaussian import GaussianMixture
from cf_recognition.core.model_io import load_model
from cf_recognition.errors import TrainingError
from cf_recognition.training import PAPER, ContactPoses, CrossValidation, Fixed, fit_classifier
from cf_recognition.training.recipe import DEFAULT_CONTACT_POSE_SPREAD


def _spread(n_components, spread: float = 0.0, **changes):
    """The paper's recipe with ``n_components`` ('auto': cross-validated) and a ContactPoses
    step of ``spread`` (0: none)."""
    selection = CrossValidation() if n_components == 'auto' else Fixed(n_components)
    return PAPER.replace(selection=selection, rejection_quantile=None,
                         widen=(ContactPoses(spread),) if spread else (), **changes)

SEED = 61


def _recording(rng, n=500, lo=-0.2, hi=0.2):
    """12 features: free space (the operator's hand adds a few N; poses all around) and a
    contact ('slide', 10 N along z at the plane, pose feature 8 = 1) whose pose feature 6 runs
    over [lo, hi]: the part of the plane the demonstration slid over."""
    fs = np.zeros((n, 12))
    fs[:, :6] = rng.normal(0.0, 0.8, (n, 6))
    fs[:, :3] += rng.normal(0.0, 3.0, (n, 3))
    fs[:, 6:] = rng.normal(0.0, 1.0, (n, 6))
    slide = np.zeros((n, 12))
    slide[:, :6] = rng.normal(0.0, 0.8, (n, 6))
    slide[:, 2] += 10.0
    slide[:, 6:] = rng.normal(0.0, 0.05, (n, 6))
    slide[:, 6] = rng.uniform(lo, hi, n)
    slide[:, 8] += 1.0
    return np.vstack([fs, slide]), np.array(['fs'] * n + ['slide'] * n)


def test_a_contact_further_along_its_plane_is_still_that_contact():
    X, y = _recording(np.random.default_rng(SEED))
    test, truth = _recording(np.random.default_rng(SEED + 1))
    further, _ = _recording(np.random.default_rng(SEED + 2), lo=0.8, hi=0.9)
    further = further[500:]                      # the slide, beyond the demonstrated part
    plain = fit_classifier(X, y, recipe=_spread('auto'))
    wide = fit_classifier(X, y, recipe=_spread('auto', 1.0))
    assert np.mean(plain.predict(further) == 'slide') < 0.2
    assert np.mean(wide.predict(further) == 'slide') > 0.95
    for clf in (plain, wide):                    # the demonstrated poses as before
        assert np.mean(clf.predict(test) == truth) > 0.99


@pytest.mark.parametrize('n_recordings', [1, 2])
def test_the_contact_pose_block_is_multiplied_and_free_space_is_left(n_recordings):
    # the same factor on one recording and on two: repeats do not narrow it
    X, y = _recording(np.random.default_rng(SEED))
    groups = np.arange(len(y)) % n_recordings
    plain = fit_classifier(X, y, groups, _spread(2))
    wide = fit_classifier(X, y, groups, _spread(2, 0.5))
    fs, slide = wide.labels_.index('fs'), wide.labels_.index('slide')
    assert wide.free_space_label_ == 'fs'
    np.testing.assert_array_equal(wide.mixtures_[fs].covariances_,
                                  plain.mixtures_[fs].covariances_)
    a, b = plain.mixtures_[slide].covariances_, wide.mixtures_[slide].covariances_
    np.testing.assert_allclose(b[:, 6:, 6:], a[:, 6:, 6:] * (1 + 0.5), rtol=1e-12)
    np.testing.assert_array_equal(b[:, :6, :], a[:, :6, :])     # wrench and cross terms
    np.testing.assert_array_equal(wide.mixtures_[slide].means_, plain.mixtures_[slide].means_)


def test_per_signal_mixtures_widen_the_pose_signals_only():
    X, y = _recording(np.random.default_rng(SEED))
    plain = fit_classifier(X, y, recipe=_spread(1, structure='per_signal'))
    wide = fit_classifier(X, y, recipe=_spread(1, 1.0, structure='per_signal'))
    slide = wide.labels_.index('slide')
    for j in range(12):
        ratio = (wide.mixtures_[slide][j].covariances_ / plain.mixtures_[slide][j].covariances_)
        np.testing.assert_allclose(ratio, 2.0 if j >= 6 else 1.0, rtol=1e-12)


def test_the_validation_chooses_among_widened_contacts():
    X, y = _recording(np.random.default_rng(SEED))
    clf = fit_classifier(X, y, recipe=_spread('auto', 1.0))
    plain = fit_classifier(X, y, recipe=_spread('auto'))
    # the held-out folds are the same; their scores differ: the candidates were widened
    assert [f['held_out'] for f in clf.cv_report_['folds']] == \
        [f['held_out'] for f in plain.cv_report_['folds']]
    assert clf.cv_report_['scores']['slide'] != plain.cv_report_['scores']['slide']


@pytest.mark.parametrize('value', [-0.5, float('inf'), float('nan'), 'wide', True])
def test_a_bad_spread_is_refused(value):
    with pytest.raises(TrainingError, match='contact_poses spread must be'):
        ContactPoses(value)


@pytest.mark.parametrize('kind', ['full', 'tied', 'diag', 'spherical'])
def test_with_block_inflated_multiplies_the_block_only(kind):
    X = np.random.default_rng(SEED).normal(size=(300, 4)) @ np.triu(np.ones((4, 4)))
    mix = GaussianMixture(2, covariance_type=kind, random_state=0).fit(X)
    wide = mix.with_block_inflated([2, 3], 3.0)

    def dense(m):
        cov = np.asarray(m.covariances_)
        return {'full': lambda: cov, 'tied': lambda: np.stack([cov] * 2),
                'diag': lambda: np.stack([np.diag(c) for c in cov]),
                'spherical': lambda: np.stack([c * np.eye(4) for c in cov])}[
            m.covariance_type]()

    before, after = dense(mix), dense(wide)
    assert wide.covariance_type == ('diag' if kind == 'spherical' else kind)
    np.testing.assert_allclose(after[:, 2:, 2:], 3.0 * before[:, 2:, 2:], rtol=1e-12)
    np.testing.assert_array_equal(after[:, :2, :], before[:, :2, :])
    np.testing.assert_array_equal(wide.means_, mix.means_)
    # a convolution: every sample's density under the wider mixture is defined and finite
    assert np.all(np.isfinite(wide.score_samples(X)))
    with pytest.raises(TrainingError, match='factor must be a finite number >= 1'):
        mix.with_block_inflated([0], 0.5)
    with pytest.raises(TrainingError, match='features must be indices'):
        mix.with_block_inflated([4], 2.0)


def test_train_widens_the_contacts_by_default_and_says_so(tmp_path, capsys, bag):
    status, out, err = _train(capsys, bag, tmp_path / 'd.npz')
    assert status == 0, err
    assert json.loads(out)['contact_pose_spread'] == DEFAULT_CONTACT_POSE_SPREAD == 1.0
    assert 'contact CFs (all but fs) widened in pose: covariance times 1 + 1 ' in err
    assert load_model(tmp_path / 'd.npz').metadata['recipe']['widen'][1] == {
        'step': 'contact_poses', 'spread': 1.0}
    status, out, err = _train(capsys, bag, tmp_path / 'z.npz', '--contact-pose-spread', '0')
    assert status == 0 and json.loads(out)['contact_pose_spread'] == 0.0
    assert 'contact poses not widened' in err
    status, out, err = _train(capsys, bag, tmp_path / 'p.npz', '--preset', 'paper')
    assert status == 0 and json.loads(out)['contact_pose_spread'] == 0.0


@pytest.mark.parametrize('extra, message', [
    (['--contact-pose-spread', '-1'], '>= 0'),
    (['--preset', 'paper', '--contact-pose-spread', '1'],
     'cannot be combined with --contact-pose-spread')])
def test_bad_contact_pose_options_are_refused(tmp_path, capsys, bag, extra, message):
    status, _, err = _train(capsys, bag, tmp_path / 'x.npz', *extra)
    assert status == 2 and message in err and not (tmp_path / 'x.npz').exists()

"""Load-ramp copies (the recipe's ``LoadRamp`` step / ``train --load-ramp``): a contact CF
fitted on its samples plus copies at a lower load recognises the same contact while its load
builds up, free space is left as it is, and the validation holds out real samples only."""
from __future__ import annotations

import json

import numpy as np
import pytest
from test_wrench_bias import _train

from cf_recognition.core.features import FEATURE_BLOCKS
from cf_recognition.core.model_io import load_model
from cf_recognition.errors import TrainingError
from cf_recognition.training import (
    PAPER,
    ContactPoses,
    CrossValidation,
    Fixed,
    LoadRamp,
    fit_classifier,
    train,
)
from cf_recognition.training.fit import FitContext
from cf_recognition.training.recipe import DEFAULT_LOAD_RAMP

SEED = 53
#: the contact's held load (fz, N) and where it holds it
LOAD = 14.0


def _recording(rng, n=400):
    """12 features: free space ('fs', no load, poses spread along the approach) and one contact
    ('press', LOAD N along z at one pose, held tightly, as a demonstration that enters it at
    full load shows it)."""
    fs = np.zeros((n, 12))
    fs[:, :6] = rng.normal(0.0, 0.8, (n, 6))
    fs[:, 6:] = rng.normal(0.0, 1.0, (n, 6))
    press = np.zeros((n, 12))
    press[:, :6] = rng.normal(0.0, 0.3, (n, 6))
    press[:, 2] += LOAD
    press[:, 6:] = rng.normal(0.0, 0.05, (n, 6))
    press[:, 8] += 1.0                           # the contact pose: at the plane
    return np.vstack([fs, press]), np.array(['fs'] * n + ['press'] * n)


def _ramped(n_components, share: float):
    """The paper's recipe with ``n_components`` ('auto': cross-validated) and a LoadRamp."""
    selection = CrossValidation() if n_components == 'auto' else Fixed(n_components)
    return PAPER.replace(selection=selection, rejection_quantile=None,
                         augment=(LoadRamp(share),) if share else ())


def _onset(rng, n=200):
    """The same contact while its load builds up: its pose, 25-60 % of its load."""
    X = np.zeros((n, 12))
    X[:, :6] = rng.normal(0.0, 0.3, (n, 6))
    X[:, 2] += LOAD * rng.uniform(0.25, 0.6, n)
    X[:, 6:] = rng.normal(0.0, 0.05, (n, 6))
    X[:, 8] += 1.0
    return X


@pytest.mark.parametrize('n_components', ['auto', 1])
def test_the_copies_let_a_contact_be_recognised_while_its_load_builds(n_components):
    rng = np.random.default_rng(SEED)
    X, y = _recording(rng)
    onset = _onset(rng)
    fs_test, _ = _recording(np.random.default_rng(SEED + 1))
    plain = fit_classifier(X, y, recipe=_ramped(n_components, 0.0))
    ramped = fit_classifier(X, y, recipe=_ramped(n_components, 0.1))
    assert np.mean(plain.predict(onset) == 'press') < 0.1
    assert np.mean(ramped.predict(onset) == 'press') > 0.95
    # free space away from the contact pose stays free space
    assert np.mean(ramped.predict(fs_test[:400]) == 'fs') > 0.99


def test_free_space_is_not_ramped_and_the_fit_is_deterministic():
    X, y = _recording(np.random.default_rng(SEED))
    plain = fit_classifier(X, y, recipe=_ramped(2, 0.0))
    a = fit_classifier(X, y, recipe=_ramped(2, 0.2))
    b = fit_classifier(X, y, recipe=_ramped(2, 0.2))
    fs, press = a.labels_.index('fs'), a.labels_.index('press')
    np.testing.assert_array_equal(a.mixtures_[fs].means_, plain.mixtures_[fs].means_)
    np.testing.assert_array_equal(a.mixtures_[press].means_, b.mixtures_[press].means_)
    # the copies pull the contact's load toward free space's, and leave its pose
    load = a.mixtures_[press].weights_ @ a.mixtures_[press].means_
    held = plain.mixtures_[press].weights_ @ plain.mixtures_[press].means_
    assert load[2] < held[2]
    np.testing.assert_allclose(load[6:], held[6:], atol=0.05)


def test_the_copies_are_on_the_segments_to_free_space_and_their_share_is_kept():
    X, y = _recording(np.random.default_rng(SEED))
    clf = fit_classifier(X, y, recipe=_ramped(1, 0.25))
    Z = (X - clf.feature_mean_) / clf.feature_scale_
    press, free_index = clf.labels_.index('press'), clf.labels_.index('fs')
    context = FitContext(clf.feature_scale_, FEATURE_BLOCKS, free_index,
                         Z[y == 'fs'].mean(axis=0))
    step = LoadRamp(0.25)
    Zc = Z[y == 'press']
    out = step.augment(Zc, press, 7, context)
    assert out.shape == (Zc.shape[0] + 100, 12)
    np.testing.assert_array_equal(out[:Zc.shape[0]], Zc)
    np.testing.assert_array_equal(out, step.augment(Zc, press, 7, context))
    w0 = Z[y == 'fs', :6].mean(axis=0)
    for row in out[Zc.shape[0]:]:
        original = Zc[np.flatnonzero(np.all(Zc[:, 6:] == row[6:], axis=1))[0]]
        s = (row[:6] - w0) / (original[:6] - w0)
        assert np.ptp(s) < 1e-9 and 0.0 <= s[0] <= 1.0
    free = Z[y == 'fs']
    assert step.augment(free, free_index, 7, context) is free      # free space: no copies


def test_the_validation_holds_out_real_samples_only():
    X, y = _recording(np.random.default_rng(SEED))
    folds = [fit_classifier(X, y, recipe=_ramped('auto', share)).cv_report_['folds']
             for share in (0.0, 0.5)]
    assert [f['held_out'] for f in folds[0]] == [f['held_out'] for f in folds[1]]


@pytest.mark.parametrize('share', [-0.1, 1.5, 'a lot', float('nan')])
def test_a_bad_share_is_refused(share):
    X, y = _recording(np.random.default_rng(SEED))
    with pytest.raises(TrainingError, match='load_ramp share must be'):
        fit_classifier(X, y, recipe=_ramped(1, share))


@pytest.mark.parametrize('kind, step, block', [('augment', LoadRamp(0.1), 'wrench'),
                                               ('widen', ContactPoses(1.0), 'pose')])
def test_the_copies_and_the_contact_poses_need_their_feature_block(kind, step, block):
    rng = np.random.default_rng(SEED)
    X = rng.normal(size=(200, 4))
    X[100:, 0] += 5.0
    y = np.array(['a'] * 100 + ['b'] * 100)
    recipe = PAPER.replace(selection=Fixed(1), rejection_quantile=None)
    with pytest.raises(TrainingError, match=f"needs the '{block}' features"):
        fit_classifier(X, y, recipe=recipe.replace(**{kind: (step,)}))
    fit_classifier(X, y, recipe=recipe.replace(**{kind: (type(step)(0.0),)}))


def test_the_model_file_keeps_the_recipe_with_its_share(tmp_path, bag):
    from cf_recognition.core.model_io import save_model
    from cf_recognition.io.dataset import load_dataset
    data = load_dataset(bag)
    model, _ = train(data, _ramped(1, 0.1))
    save_model(model, tmp_path / 'm.npz')
    back = load_model(tmp_path / 'm.npz')
    assert back.metadata['recipe']['augment'] == [{'step': 'load_ramp', 'share': 0.1}]
    X = data.features(model.extractor)[:5]
    np.testing.assert_allclose(back.classifier.log_likelihoods(X),
                               model.classifier.log_likelihoods(X))


def test_train_adds_the_copies_by_default_and_says_so(tmp_path, capsys, bag):
    status, out, err = _train(capsys, bag, tmp_path / 'd.npz')
    assert status == 0, err
    assert json.loads(out)['load_ramp'] == DEFAULT_LOAD_RAMP
    assert f'{DEFAULT_LOAD_RAMP:g} times their samples as load-ramp copies' in err
    assert load_model(tmp_path / 'd.npz').metadata['recipe']['augment'] == [
        {'step': 'load_ramp', 'share': DEFAULT_LOAD_RAMP}]
    status, out, err = _train(capsys, bag, tmp_path / 'z.npz', '--load-ramp', '0')
    assert status == 0 and json.loads(out)['load_ramp'] == 0.0
    assert 'no load-ramp copies' in err
    status, out, err = _train(capsys, bag, tmp_path / 'p.npz', '--preset', 'paper')
    assert status == 0 and json.loads(out)['load_ramp'] == 0.0


@pytest.mark.parametrize('extra, message', [(['--load-ramp', '2'], 'expected a share in [0, 1]'),
                                            (['--load-ramp', '-1'], '>= 0'),
                                            (['--preset', 'paper', '--load-ramp', '0.1'],
                                             'cannot be combined with --load-ramp')])
def test_bad_load_ramp_options_are_refused(tmp_path, capsys, bag, extra, message):
    status, _, err = _train(capsys, bag, tmp_path / 'x.npz', *extra)
    assert status == 2 and message in err and not (tmp_path / 'x.npz').exists()


def test_the_measured_share_counts_the_ramps_of_contacts_next_to_free_space():
    from cf_recognition.training.estimates import measured_load_ramp_share
    ramp = np.linspace(0.0, 8.0, 10)           # 10 samples below 90 % of the held 10 N
    force = np.concatenate([np.full(100, 0.5), ramp, np.full(90, 10.0),   # fs, then press
                            np.full(50, 20.0),                            # push (from press)
                            np.full(100, 0.5)])                           # fs
    labels = ['fs'] * 100 + ['press'] * 100 + ['push'] * 50 + ['fs'] * 100
    F = np.zeros((force.size, 3))
    F[:, 2] = force
    # 'push' ends in free space too (no ramp of its own); 'press' holds the 10 ramp samples
    assert measured_load_ramp_share(F, labels) == pytest.approx(10 / 150)
    # without the last free space 'push' has no free neighbour; 'press' is still counted
    assert measured_load_ramp_share(F[:250], labels[:250]) == pytest.approx(10 / 100)
    # a recording boundary is not a neighbour: 'press' opens the second recording
    groups = np.array([0] * 100 + [1] * 150)
    assert measured_load_ramp_share(F[:250], labels[:250], groups) is None
    assert measured_load_ramp_share(F[:100], labels[:100]) is None      # free space only
    with pytest.raises(TrainingError, match='must describe the same'):
        measured_load_ramp_share(F[:10], labels)


def test_train_prints_the_share_its_bags_show(tmp_path, capsys, bag):
    status, out, err = _train(capsys, bag, tmp_path / 'd.npz')
    assert status == 0, err
    measured = json.loads(out)['load_ramp_measured']
    assert measured is not None and 0.0 <= measured < 1.0
    assert f'in these bags {100 * measured:.1f} % of the samples of contacts next to free ' \
        'space lie below 0.9 of their held load' in err

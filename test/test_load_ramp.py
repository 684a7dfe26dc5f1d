"""Load-ramp copies (``CFClassifier(load_ramp=...)`` / ``train --load-ramp``): a contact CF
fitted on its samples plus copies at a lower load recognises the same contact while its load
builds up, free space is left as it is, and the validation holds out real samples only."""
from __future__ import annotations

import json

import numpy as np
import pytest
from test_wrench_bias import _train, bag  # noqa: F401  (bag: the fixture _train uses)

from cf_recognition.cli.trainer import DEFAULT_LOAD_RAMP
from cf_recognition.core.classifier import CFClassifier
from cf_recognition.core.model_io import load_model, save_model
from cf_recognition.errors import TrainingError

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
    plain = CFClassifier(n_components=n_components, load_ramp=0.0).fit(X, y)
    ramped = CFClassifier(n_components=n_components, load_ramp=0.1).fit(X, y)
    assert np.mean(plain.predict(onset) == 'press') < 0.1
    assert np.mean(ramped.predict(onset) == 'press') > 0.95
    # free space away from the contact pose stays free space
    assert np.mean(ramped.predict(fs_test[:400]) == 'fs') > 0.99


def test_free_space_is_not_ramped_and_the_fit_is_deterministic():
    X, y = _recording(np.random.default_rng(SEED))
    plain = CFClassifier(n_components=2, load_ramp=0.0).fit(X, y)
    a = CFClassifier(n_components=2, load_ramp=0.2).fit(X, y)
    b = CFClassifier(n_components=2, load_ramp=0.2).fit(X, y)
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
    clf = CFClassifier(n_components=1, load_ramp=0.25).fit(X, y)
    Z = (X - clf.feature_mean_) / clf.feature_scale_
    press = clf.labels_.index('press')
    Zc = Z[y == 'press']
    out = clf._ramped(Zc, press, 7)
    assert out.shape == (Zc.shape[0] + 100, 12)
    np.testing.assert_array_equal(out[:Zc.shape[0]], Zc)
    np.testing.assert_array_equal(out, clf._ramped(Zc, press, 7))
    w0 = Z[y == 'fs', :6].mean(axis=0)
    for row in out[Zc.shape[0]:]:
        original = Zc[np.flatnonzero(np.all(Zc[:, 6:] == row[6:], axis=1))[0]]
        s = (row[:6] - w0) / (original[:6] - w0)
        assert np.ptp(s) < 1e-9 and 0.0 <= s[0] <= 1.0
    free = Z[y == 'fs']
    assert clf._ramped(free, clf.labels_.index('fs'), 7) is free      # free space: no copies


def test_the_validation_holds_out_real_samples_only():
    X, y = _recording(np.random.default_rng(SEED))
    folds = [CFClassifier(n_components='auto', load_ramp=share).fit(X, y).cv_report_['folds']
             for share in (0.0, 0.5)]
    assert [f['held_out'] for f in folds[0]] == [f['held_out'] for f in folds[1]]


@pytest.mark.parametrize('share', [-0.1, 1.5, 'a lot', float('nan')])
def test_a_bad_share_is_refused(share):
    X, y = _recording(np.random.default_rng(SEED))
    with pytest.raises(TrainingError, match='load_ramp must be a number in'):
        CFClassifier(n_components=1, load_ramp=share).fit(X, y)


@pytest.mark.parametrize('option, value', [('load_ramp', 0.1), ('contact_pose_spread', 1.0)])
def test_the_copies_and_the_contact_poses_need_the_12_features(option, value):
    rng = np.random.default_rng(SEED)
    X = rng.normal(size=(200, 4))
    X[100:, 0] += 5.0
    y = np.array(['a'] * 100 + ['b'] * 100)
    with pytest.raises(TrainingError, match=f'{option} needs the 12 features'):
        CFClassifier(n_components=1, **{option: value}).fit(X, y)
    CFClassifier(n_components=1, **{option: 0.0}).fit(X, y)


def test_the_model_file_keeps_the_share(tmp_path):
    X, y = _recording(np.random.default_rng(SEED))
    clf = CFClassifier(n_components=1, load_ramp=0.1).fit(X, y)
    from cf_recognition.core.features import FeatureExtractor
    from cf_recognition.core.model_io import CFModel
    model = CFModel(classifier=clf, extractor=FeatureExtractor())
    save_model(model, tmp_path / 'm.npz')
    back = load_model(tmp_path / 'm.npz').classifier
    assert back.load_ramp == 0.1
    np.testing.assert_allclose(back.log_likelihoods(X[:5]), clf.log_likelihoods(X[:5]))


def test_train_adds_the_copies_by_default_and_says_so(tmp_path, capsys, bag):  # noqa: F811
    status, out, err = _train(capsys, bag, tmp_path / 'd.npz')
    assert status == 0, err
    assert json.loads(out)['load_ramp'] == DEFAULT_LOAD_RAMP
    assert f'{DEFAULT_LOAD_RAMP:g} times their samples as load-ramp copies' in err
    assert load_model(tmp_path / 'd.npz').classifier.load_ramp == DEFAULT_LOAD_RAMP
    status, out, err = _train(capsys, bag, tmp_path / 'z.npz', '--load-ramp', '0')
    assert status == 0 and json.loads(out)['load_ramp'] == 0.0
    assert 'no load-ramp copies' in err
    status, out, err = _train(capsys, bag, tmp_path / 'p.npz', '--preset', 'paper')
    assert status == 0 and json.loads(out)['load_ramp'] == 0.0


@pytest.mark.parametrize('extra, message', [(['--load-ramp', '2'], 'expected a share in [0, 1]'),
                                            (['--load-ramp', '-1'], '>= 0'),
                                            (['--preset', 'paper', '--load-ramp', '0.1'],
                                             'cannot be combined with --load-ramp')])
def test_bad_load_ramp_options_are_refused(tmp_path, capsys, bag, extra, message):  # noqa: F811
    status, _, err = _train(capsys, bag, tmp_path / 'x.npz', *extra)
    assert status == 2 and message in err and not (tmp_path / 'x.npz').exists()


def test_the_measured_share_counts_the_ramps_of_contacts_next_to_free_space():
    from cf_recognition.core.classifier import measured_load_ramp_share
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


def test_train_prints_the_share_its_bags_show(tmp_path, capsys, bag):  # noqa: F811
    status, out, err = _train(capsys, bag, tmp_path / 'd.npz')
    assert status == 0, err
    measured = json.loads(out)['load_ramp_measured']
    assert measured is not None and 0.0 <= measured < 1.0
    assert f'in these bags {100 * measured:.1f} % of the samples of contacts next to free ' \
        'space lie below 90 % of their held load' in err

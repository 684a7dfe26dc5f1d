"""Unknown-rejection thresholds calibrated on a held-out normal recording.

CFClassifier.calibrate_rejection on synthetic 12-D data, the model file round trip of the
calibrated thresholds and their record, and ``cf-recognition train --calibration`` end to end
on small rosbag2 files written into tmp_path.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_dataset import CF_MEANS, SEQUENCE, synthetic_samples, write_bag

from cf_recognition import cli
from cf_recognition.core.classifier import UNKNOWN, CFClassifier
from cf_recognition.core.features import FeatureExtractor
from cf_recognition.core.model_io import CFModel, load_model, save_model
from cf_recognition.errors import TrainingError
from cf_recognition.training import PAPER, fit_classifier

UNITS = np.array([10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 0.01, 0.01, 0.01, 5.0, 5.0, 5.0])
CFS = ('fs', 'v-f', 'f-f')


def run(seed: int, n_per_cf: int = 600, shift_sigma: float = 0.0, shift_seed: int = 100,
        with_other: int = 0):
    """One synthetic "run": (X (3n [+ other], 12), labels). Each CF is a 12-D Gaussian around
    its own centre; ``shift_sigma`` moves every CF's centre by a fixed random offset (drawn
    from ``shift_seed``, the same for every run with that seed) of that many standard
    deviations per signal: a normal run that differs systematically from the training run."""
    rng = np.random.default_rng(seed)
    offsets = np.random.default_rng(shift_seed).normal(0.0, shift_sigma, (len(CFS), 12))
    parts, labels = [], []
    for i, cf in enumerate(CFS):
        parts.append((rng.normal(0.0, 1.0, (n_per_cf, 12)) + 4.0 * i + offsets[i]) * UNITS)
        labels += [cf] * n_per_cf
    if with_other:
        parts.append(rng.normal(2.0, 3.0, (with_other, 12)) * UNITS)
        labels += ['other'] * with_other
    return np.vstack(parts), np.array(labels)


@pytest.fixture(scope='module')
def trained():
    X, y = run(seed=1)
    return fit_classifier(X, y, recipe=PAPER)


def _fresh(trained: CFClassifier) -> CFClassifier:
    """A copy of the fitted classifier (calibration changes it in place)."""
    fresh = CFClassifier(trained.labels_, trained.feature_mean_, trained.feature_scale_,
                         trained.log_priors_, trained.mixtures_, trained.structure,
                         trained.rejection_thresholds_, trained.free_space_label_)
    fresh.rejection_quantile_ = trained.rejection_quantile_
    return fresh


def test_thresholds_are_the_calibration_quantile(trained):
    clf = _fresh(trained)
    assert clf.rejection_calibration_ is None
    X_cal, y_cal = run(seed=2, n_per_cf=400, shift_sigma=0.7, with_other=50)
    record = clf.calibrate_rejection(X_cal, y_cal, 0.005, sources=['cal.mcap'])
    ll = clf.log_likelihoods(X_cal)
    for i, cf in enumerate(clf.labels_):
        expected = np.quantile(ll[y_cal == cf, i], 0.005)
        assert clf.rejection_thresholds_[i] == pytest.approx(expected, rel=0, abs=1e-12)
        assert record['thresholds'][cf] == pytest.approx(expected, rel=0, abs=1e-12)
        assert record['n_samples'][cf] == 400
        unknown = np.all(ll[y_cal == cf] < clf.rejection_thresholds_, axis=1).mean()
        assert record['unknown_fraction'][cf] == pytest.approx(unknown)
        before = np.all(ll[y_cal == cf] < trained.rejection_thresholds_, axis=1).mean()
        assert record['unknown_fraction_before'][cf] == pytest.approx(before)
    assert record['quantile'] == 0.005 and record['training_quantile'] == 0.001
    assert record['sources'] == ['cal.mcap'] and record['n_ignored'] == 50
    assert record['calibrated'] == list(clf.labels_) and record['kept_training'] == []
    assert clf.rejection_calibration_ is record
    json.dumps(record, allow_nan=False)  # JSON-ready for the model file
    # a new fit starts from training thresholds: the calibration no longer applies
    X, y = run(seed=1, n_per_cf=200)
    assert fit_classifier(X, y, recipe=PAPER).rejection_calibration_ is None


def test_shifted_normal_run_less_unknown_far_samples_still_unknown(trained):
    clf = _fresh(trained)
    X_cal, y_cal = run(seed=3, shift_sigma=0.7)    # a validation run of the shifted setting
    X_test, y_test = run(seed=4, shift_sigma=0.7)  # another run of it, never used to calibrate
    before = trained.is_unknown(trained.log_likelihoods(X_test)).mean()
    clf.calibrate_rejection(X_cal, y_cal, 0.005)
    after = clf.is_unknown(clf.log_likelihoods(X_test)).mean()
    assert before > 0.10            # training thresholds: optimistic for another run
    assert after < 0.03 and after < before / 4
    assert np.all(clf.rejection_thresholds_ < trained.rejection_thresholds_)
    # every signal 8 sigma away from every CF (alternating signs: off the line of the CF
    # centres), e.g. an unmodelled contact
    far = X_test + 8.0 * UNITS * np.where(np.arange(12) % 2 == 0, 1.0, -1.0)
    assert clf.is_unknown(clf.log_likelihoods(far)).mean() > 0.99
    predicted = clf.predict(np.vstack([X_test[:200], far[:200]]), reject_unknown=True)
    assert np.mean(predicted[200:] == UNKNOWN) > 0.99
    assert np.mean(predicted[:200] == y_test[:200]) > 0.95


def test_absent_cfs_keep_training_thresholds_and_errors(trained):
    clf = _fresh(trained)
    X_cal, y_cal = run(seed=5, shift_sigma=0.7)
    some = y_cal != 'f-f'
    record = clf.calibrate_rejection(X_cal[some], y_cal[some], 0.01)
    i = clf.labels_.index('f-f')
    assert record['kept_training'] == ['f-f'] and 'f-f' not in record['n_samples']
    assert clf.rejection_thresholds_[i] == trained.rejection_thresholds_[i]
    assert record['thresholds']['f-f'] == trained.rejection_thresholds_[i]

    with pytest.raises(TrainingError, match='no calibration sample has a CF of the model'):
        _fresh(trained).calibrate_rejection(X_cal[:10], np.array(['x-y'] * 10), 0.01)
    for q in (0.0, 0.5, -1.0, None):
        with pytest.raises(TrainingError, match=r'quantile must be in \(0, 0.5\)'):
            _fresh(trained).calibrate_rejection(X_cal, y_cal, q)
    X, y = run(seed=1, n_per_cf=200)
    # no training thresholds to keep for an absent CF
    plain = fit_classifier(X, y, recipe=PAPER.replace(rejection_quantile=None))
    with pytest.raises(TrainingError, match=r"CF\(s\) \['f-f'\] have no calibration samples"):
        plain.calibrate_rejection(X_cal[some], y_cal[some], 0.01)
    plain.calibrate_rejection(X_cal, y_cal, 0.01)  # with every CF it works
    assert plain.rejection_thresholds_.shape == (3,)
    assert plain.rejection_calibration_['unknown_fraction_before'] == {cf: None for cf in CFS}


def test_model_file_keeps_calibrated_thresholds_and_record(tmp_path, trained):
    clf = _fresh(trained)
    X_cal, y_cal = run(seed=6, shift_sigma=0.7)
    clf.calibrate_rejection(X_cal, y_cal, 0.005, sources=['/data/validation_run'])
    quats = np.random.default_rng(1).normal(size=(20, 4))
    model = CFModel(clf, FeatureExtractor.fitted(quats), {'note': 'calibrated'})
    save_model(model, tmp_path / 'm.npz')
    loaded = load_model(tmp_path / 'm.npz')
    assert np.array_equal(loaded.classifier.rejection_thresholds_, clf.rejection_thresholds_)
    assert loaded.classifier.rejection_calibration_ == clf.rejection_calibration_
    assert loaded.model_id == model.model_id
    X_test, _ = run(seed=7, shift_sigma=0.7)
    assert np.array_equal(loaded.classifier.predict(X_test, reject_unknown=True),
                          clf.predict(X_test, reject_unknown=True))
    save_model(CFModel(_fresh(trained), model.extractor, {}), tmp_path / 'plain.npz')
    assert load_model(tmp_path / 'plain.npz').classifier.rejection_calibration_ is None


# ------------------------------------------------------------------------------------ CLI

def _cli(capsys, *argv) -> tuple[int, str, str]:
    status = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_train_with_calibration_bag_end_to_end(tmp_path: Path, capsys):
    sequence = tuple((cf, 2 * n) for cf, n in SEQUENCE)
    train = write_bag(tmp_path / 'train', synthetic_samples(sequence, seed=21))
    # a normal run a little noisier than the training run, without 2f-2f
    cal_samples = synthetic_samples(tuple(s for s in sequence if s[0] != '2f-2f'), seed=22,
                                    noise=1.5)
    calibration = write_bag(tmp_path / 'validation', cal_samples, storage='sqlite3')
    model_path = tmp_path / 'model.npz'
    status, out, err = _cli(capsys, 'train', train, '--out', model_path, '--calibration',
                            calibration, '--rejection-quantile', '0.01')
    assert status == 0, err
    assert 'read 1 calibration bag(s)' in out
    assert 'rejection thresholds calibrated at quantile 0.01 on 1 bag(s)' in out
    model = load_model(model_path)
    clf = model.classifier
    record = clf.rejection_calibration_
    assert record['sources'] == [str(calibration.resolve())]
    assert record['quantile'] == 0.01 and record['training_quantile'] == 0.01
    assert record['kept_training'] == ['2f-2f']
    assert record['n_samples'] == {'fs': 260, 'v-f': 100, 'f-f': 140}
    assert model.metadata['settings']['calibration'] == [str(calibration.resolve())]
    assert model.metadata['calibration_dataset']['kept'] == 500
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith('rejection thresholds'))
    table = {line.split()[0]: line.split() for line in lines[start + 2:start + 6]}
    for i, cf in enumerate(clf.labels_):
        assert float(table[cf][2]) == pytest.approx(clf.rejection_thresholds_[i], abs=1e-3)
        if cf != '2f-2f':
            assert float(table[cf][3]) == pytest.approx(100 * record['unknown_fraction'][cf],
                                                        abs=0.01)
    assert 'training threshold kept' in ' '.join(table['2f-2f'])
    assert 'note:' not in out  # every calibrated CF has >= 1/q = 100 samples
    status, out, err = _cli(capsys, 'train', train, '--out', tmp_path / 'q0001.npz',
                            '--calibration', calibration, '--rejection-quantile', '0.001')
    assert status == 0, err
    assert ('note: f-f, fs, v-f have fewer than 1/q = 1000 calibration samples: their '
            'threshold is about their lowest calibration log-likelihood') in out

    # the thresholds are those of the calibration samples under this model's features
    ll = clf.log_likelihoods(model.extractor.transform(cal_samples['wrench'],
                                                       cal_samples['position'],
                                                       cal_samples['quaternion']))
    for i, cf in enumerate(clf.labels_):
        if cf != '2f-2f':
            assert clf.rejection_thresholds_[i] == pytest.approx(
                np.quantile(ll[cal_samples['labels'] == cf, i], 0.01), abs=1e-9)

    # another noisier run: fewer unknowns than with the training thresholds alone
    test = write_bag(tmp_path / 'test', synthetic_samples(sequence, seed=23, noise=1.5))
    status, _, err = _cli(capsys, 'train', train, '--out', tmp_path / 'uncalibrated.npz',
                          '--rejection-quantile', '0.01')
    assert status == 0, err
    fractions = []
    for path in (model_path, tmp_path / 'uncalibrated.npz'):
        status, out, err = _cli(capsys, 'evaluate', path, test, '--json', '--reject-unknown')
        assert status == 0, err
        fractions.append(json.loads(out)['unknown']['fraction'])
    assert fractions[0] < fractions[1] / 2


def test_calibration_refusals_leave_no_model(tmp_path: Path, capsys):
    train = write_bag(tmp_path / 'train', synthetic_samples(SEQUENCE, seed=31))
    renamed = {f'x{k}': v for k, v in CF_MEANS.items()}  # CFs the model never saw
    foreign = write_bag(tmp_path / 'foreign', synthetic_samples(
        (('xfs', 50), ('xv-f', 50)), seed=32, means=renamed))
    good = write_bag(tmp_path / 'good', synthetic_samples(SEQUENCE, seed=33))
    model_path = tmp_path / 'model.npz'
    cases = [
        ((train, '--calibration', good, foreign),
         f'calibration bag {foreign} has no labelled sample of a trained CF'),
        ((train, '--calibration', good, '--rejection-quantile', 'none'),
         '--calibration needs a --rejection-quantile'),
        ((train, '--labels', tmp_path / 'seg.csv', '--calibration', good),
         '--calibration-labels FILE'),
    ]
    (tmp_path / 'seg.csv').write_text('0.0, 1.0, fs\n1.0, 3.1, f-f\n')
    for argv, message in cases:
        status, out, err = _cli(capsys, 'train', *argv, '--out', model_path)
        assert status == 2, (out, err)
        assert message in err and 'Traceback' not in err
        assert not model_path.exists()
        assert [p.name for p in tmp_path.iterdir() if 'partial' in p.name] == []

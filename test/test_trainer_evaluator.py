"""`cf-recognition train` and `evaluate` end to end on small real bags written into tmp_path."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_dataset import CF_MEANS, SEQUENCE, synthetic_samples, write_bag

from cf_recognition import cli
from cf_recognition.cli.evaluator import evaluate_model, summarise
from cf_recognition.core.model_io import load_model
from cf_recognition.io.dataset import load_dataset

LONG = tuple((cf, 3 * n) for cf, n in SEQUENCE)  # 930 samples, 4 CFs


def _cli(capsys, *argv) -> tuple[int, str, str]:
    status = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def _with_transitions(samples: dict, width: int = 4) -> dict:
    """Label the samples around every CF change 'other' (as the simulator's labeller does)."""
    labels = samples['labels'].copy()
    changes = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    for c in changes:
        labels[max(0, c - width // 2):c + width // 2] = 'other'
    samples['labels'] = labels
    return samples


@pytest.fixture(scope='module')
def bags(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp('bags')
    out = {}
    for storage in ('mcap', 'sqlite3'):
        out[f'train_{storage}'] = write_bag(root / f'train_{storage}',
                                            _with_transitions(synthetic_samples(LONG, seed=1)),
                                            storage=storage)
        out[f'test_{storage}'] = write_bag(root / f'test_{storage}',
                                           _with_transitions(synthetic_samples(LONG, seed=2)),
                                           storage=storage)
    return out


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_train_then_evaluate_well_separated_cfs(tmp_path: Path, capsys, bags, storage: str):
    model_path = tmp_path / 'model.npz'
    status, out, err = _cli(capsys, 'train', bags[f'train_{storage}'], '--out', model_path)
    assert status == 0, err
    for cf in ('fs', 'v-f', 'f-f', '2f-2f'):
        assert any(line.split()[0] == cf for line in out.splitlines() if line.strip())
    assert 'training time: read' in out and 'reading train_' in err
    model = load_model(model_path)
    assert model.labels == ('2f-2f', 'f-f', 'fs', 'v-f')
    meta = model.metadata
    assert meta['sources'] == [str(bags[f'train_{storage}'].resolve())]
    assert meta['recipe']['name'] == 'default' and meta['recipe']['structure'] == 'joint'
    assert meta['recipe']['selection']['method'] == 'cv' and 'cross-validated CSR' in out
    assert meta['dataset']['other'] == 5 * 4 and meta['dataset']['kept'] == 930 - 20
    assert set(meta['timing_s']) >= {'read_s', 'fit_s', 'features_s', 'total_s'}

    status, out, err = _cli(capsys, 'evaluate', model_path, bags[f'test_{storage}'], '--json')
    assert status == 0, err
    result = json.loads(out)
    assert result['labels'] == list(model.labels)
    assert result['n_samples'] == 910 and np.sum(result['confusion']) == 910
    assert result['csr'] >= 0.99
    assert all(r['csr'] >= 0.97 for r in result['per_cf'].values())
    assert result['other']['n_samples'] == 20
    assert sum(result['other']['classified_as'].values()) == 20

    status, out, err = _cli(capsys, 'evaluate', model_path, bags[f'test_{storage}'])
    assert status == 0, err
    assert 'confusion matrix' in out and "'other' (transition) samples" in out


def test_confusable_cfs_score_lower(tmp_path: Path, capsys):
    means = dict(CF_MEANS)
    means['e-f'] = means['f-f']  # two CFs the signals cannot tell apart
    sequence = (('fs', 200), ('f-f', 200), ('e-f', 200), ('fs', 100))
    train = write_bag(tmp_path / 'train', synthetic_samples(sequence, seed=3, means=means))
    test = write_bag(tmp_path / 'test', synthetic_samples(sequence, seed=4, means=means))
    status, _, err = _cli(capsys, 'train', train, '--out', tmp_path / 'm.npz')
    assert status == 0, err
    status, out, err = _cli(capsys, 'evaluate', tmp_path / 'm.npz', test, '--json')
    result = json.loads(out)
    pair = result['per_cf']['e-f']['n_correct'] + result['per_cf']['f-f']['n_correct']
    assert 0.3 * 400 <= pair <= 0.7 * 400  # chance level between the twins
    assert result['per_cf']['fs']['csr'] >= 0.99
    assert result['csr'] < 0.85
    confusion = np.array(result['confusion'])
    labels = result['labels']
    assert confusion[labels.index('e-f'), labels.index('f-f')] > 50


def test_train_and_evaluate_from_segmentation_files(tmp_path: Path, capsys):
    sequence = (('fs', 150), ('v-f', 150), ('f-f', 150), ('fs', 100))
    segmentation = '0.0, 1.5, fs\n1.5, 3.0, v-f\n3.0, 4.5, f-f\n4.5, 5.5, fs\n'
    for name, seed in (('robot1', 5), ('robot2', 6)):
        write_bag(tmp_path / name, synthetic_samples(sequence, seed=seed), with_labels=False)
        (tmp_path / f'{name}.csv').write_text(segmentation)
    status, out, err = _cli(capsys, 'train', tmp_path / 'robot1', '--labels',
                            tmp_path / 'robot1.csv', '--out', tmp_path / 'm.npz',
                            '--vocabulary', 'fs,v-f,f-f')
    assert status == 0, err
    assert load_model(tmp_path / 'm.npz').labels == ('f-f', 'fs', 'v-f')
    status, out, err = _cli(capsys, 'evaluate', tmp_path / 'm.npz', tmp_path / 'robot2',
                            '--labels', tmp_path / 'robot2.csv', '--json')
    assert status == 0, err
    result = json.loads(out)
    assert result['n_samples'] == 550 and result['csr'] >= 0.99


def _assert_refused(capsys, model_path: Path, before: bytes, *argv, message: str):
    status, out, err = _cli(capsys, 'train', *argv, '--out', model_path)
    assert status == 2, (out, err)
    assert message in err
    assert 'Traceback' not in err
    assert model_path.read_bytes() == before, 'a failed run must not touch the existing model'
    assert sorted(p.name for p in model_path.parent.iterdir() if 'partial' in p.name) == []


def test_bad_inputs_never_write_a_model(tmp_path: Path, capsys, bags):
    model_path = tmp_path / 'models' / 'good.npz'
    model_path.parent.mkdir()
    status, _, err = _cli(capsys, 'train', bags['train_mcap'], '--out', model_path)
    assert status == 0, err
    good = model_path.read_bytes()

    truncated = tmp_path / 'truncated'
    shutil.copytree(bags['train_mcap'], truncated)
    (data_file,) = truncated.glob('*.mcap')
    data_file.write_bytes(data_file.read_bytes()[:5000])
    _assert_refused(capsys, model_path, good, truncated, message='cannot read bag')

    _assert_refused(capsys, model_path, good, bags['train_mcap'], '--pose-topic', '/robot/pose',
                    message="no pose topic '/robot/pose'; topics there: /fri/pose")

    unlabelled = write_bag(tmp_path / 'unlabelled', synthetic_samples(SEQUENCE, seed=7),
                           with_labels=False)
    _assert_refused(capsys, model_path, good, unlabelled, message='no labels')

    few = write_bag(tmp_path / 'few', synthetic_samples((('fs', 100), ('v-f', 2), ('f-f', 100)),
                                                        seed=8))
    _assert_refused(capsys, model_path, good, few, message="CF 'v-f' has 2 samples")
    _assert_refused(capsys, model_path, good, few, message='--components')

    one_cf = write_bag(tmp_path / 'one', synthetic_samples((('fs', 100),), seed=9))
    _assert_refused(capsys, model_path, good, one_cf, message='only one CF')

    seg = tmp_path / 'overlap.csv'
    seg.write_text('0, 2, fs\n1, 3, f-f\n')
    _assert_refused(capsys, model_path, good, unlabelled, '--labels', seg, message='overlap')
    _assert_refused(capsys, model_path, good, unlabelled, '--labels', tmp_path / 'missing.yaml',
                    message='does not exist')

    # And with a lower --components the few-sample CF trains: the good model is replaced whole.
    status, out, err = _cli(capsys, 'train', few, '--components', '1', '--out', model_path)
    assert status == 0, err
    assert 'replaced the previous file' in out
    assert load_model(model_path).labels == ('f-f', 'fs', 'v-f')


def test_nan_rows_are_dropped_counted_and_reported(tmp_path: Path, capsys):
    samples = synthetic_samples(SEQUENCE, seed=10)
    samples['wrench'][[3, 70, 71], 0] = np.nan
    samples['quaternion'][100] = (0.0, 0.0, 0.0, 2.0)
    bag = write_bag(tmp_path / 'run', samples)
    status, out, err = _cli(capsys, 'train', bag, '--out', tmp_path / 'm.npz')
    assert status == 0, err
    assert '4 invalid' in out and 'skipped 4 invalid' in err
    assert load_model(tmp_path / 'm.npz').metadata['dataset']['invalid'] == 4


def test_evaluate_model_function_smoothing_and_summary(tmp_path: Path, capsys):
    # Noisy CFs: per-sample decisions err now and then, the sticky HMM removes most of it.
    train = write_bag(tmp_path / 'train', synthetic_samples(LONG, seed=11, noise=15.0))
    test = write_bag(tmp_path / 'test', synthetic_samples(LONG, seed=12, noise=15.0))
    status, _, err = _cli(capsys, 'train', train, '--out', tmp_path / 'm.npz')
    assert status == 0, err
    model = load_model(tmp_path / 'm.npz')
    data = load_dataset(test, keep_other=True)
    plain, predicted = evaluate_model(model, data, return_predictions=True)
    assert np.array_equal(predicted, model.classifier.predict(
        model.extractor.transform(data.wrench, data.position, data.quaternion)))
    smoothed = evaluate_model(model, data, smoothing='hmm', dwell_time_s=1.0)
    assert smoothed['settings']['smoothing'] == 'hmm'
    # the switch probability per nominal period follows from the dwell time (the result
    # does not depend on that period: the filter steps over the real stamp gaps)
    from cf_recognition.core.smoothing import switch_probability_from_dwell_time
    settings = smoothed['settings']
    assert settings['dwell_time_s'] == 1.0
    assert settings['switch_probability'] == switch_probability_from_dwell_time(
        1.0, settings['nominal_rate_hz'], len(model.labels))
    assert plain['csr'] < 0.95 and smoothed['csr'] > plain['csr'] + 0.05
    assert {'csr', 'per_cf', 'confusion', 'labels', 'n_samples'} <= set(plain)

    truth = np.array(['a', 'a', 'b', 'b', 'other', 'c'])
    guess = np.array(['a', 'b', 'b', 'unknown', 'a', 'a'])
    s = summarise(truth, guess, ('a', 'b'), with_unknown=True)
    assert s['confusion'] == [[1, 1, 0], [0, 1, 1]] and s['csr'] == 0.5
    assert s['other'] == {'n_samples': 1, 'classified_as': {'a': 1}}
    assert s['not_in_model'] == {'c': {'n_samples': 1, 'classified_as': {'a': 1}}}
    assert s['unknown']['n_samples'] == 1


def test_plots_rejection_and_auto_components(tmp_path: Path, capsys, bags):
    model_path = tmp_path / 'auto.npz'
    status, out, err = _cli(capsys, 'train', bags['train_sqlite3'], '--components', 'auto',
                            '--out', model_path)
    assert status == 0, err
    model = load_model(model_path)
    assert model.metadata['recipe']['selection']['method'] == 'cv'
    counts = [r['n_components'] for r in model.classifier.fit_report_]
    assert all(1 <= k <= 8 for k in counts)

    plots = tmp_path / 'plots'
    status, out, err = _cli(capsys, 'evaluate', model_path, bags['test_mcap'], '--plots', plots,
                            '--json', '--reject-unknown')
    assert status == 0, err
    result = json.loads(out)
    assert result['unknown']['fraction'] < 0.05
    assert sorted(p.name for p in plots.iterdir()) == ['figure4_cf_outputs.png',
                                                      'figure5_histograms_2f-2f.png']
    for png in plots.iterdir():
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 20_000

    # Forces ten times what the model saw: almost every sample is unknown.
    strange = synthetic_samples(LONG, seed=13)
    strange['wrench'] *= 10.0
    strange['wrench'] += 40.0
    odd = write_bag(tmp_path / 'odd', strange)
    status, out, err = _cli(capsys, 'evaluate', model_path, odd, '--json', '--reject-unknown')
    assert status == 0, err
    assert json.loads(out)['unknown']['fraction'] > 0.9

    status, _, err = _cli(capsys, 'evaluate', model_path, bags['test_mcap'], '--plots', plots,
                          '--fig5-cf', 'x-y')
    assert status == 2 and "--fig5-cf 'x-y' is not a CF of the model" in err
    status, _, err = _cli(capsys, 'train', bags['train_mcap'], '--rejection-quantile', 'none',
                          '--out', tmp_path / 'plain.npz')
    assert status == 0, err
    status, _, err = _cli(capsys, 'evaluate', tmp_path / 'plain.npz', bags['test_mcap'],
                          '--reject-unknown')
    assert status == 2 and 'no rejection thresholds' in err


def test_summary_counts_unknown_without_rejection_when_no_cf_explains_a_sample():
    """predict() names 'unknown' for a sample no CF gives any likelihood; the summary must
    count it (an 'unknown' column) instead of failing on a label it has no column for."""
    from cf_recognition.cli.evaluator import summarise

    truth = np.array(['a', 'a', 'b', 'b'])
    predicted = np.array(['a', 'unknown', 'b', 'a'])
    result = summarise(truth, predicted, ('a', 'b'))
    assert result['confusion_columns'] == ['a', 'b', 'unknown']
    assert result['confusion'] == [[1, 0, 1], [1, 1, 0]]
    assert result['csr'] == 0.5 and result['unknown']['n_samples'] == 1

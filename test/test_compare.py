"""``cf-recognition compare`` end to end on small real rosbag2 files written into tmp_path."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from cf_recognition import cli
from cf_recognition.cli.compare import method_factories
from cf_recognition.io.bagio import BagWriter
from cf_recognition.training import Fixed

#: the paper's Table 1 (CSR) and Table 2 (training time, s), copied from the paper's text;
#: the rivals the paper does not have are reported without figures
PAPER_TABLES = {
    'EM-GMM': (None, None),            # train's default (validated per CF): not the paper's
    'EM-GMM (paper)': (0.951, 55.384),
    'GS-FCA': (0.924, 692.758),
    'SGB': (0.812, 270.088),
    'CFC': (0.385, 0.003),
    'CFC (product)': (None, None),
    'Gaussian Bayes': (None, None),
}

#: per CF: mean force (N), mean position offset (m), mean rotation vector (rad) of the tool
_CF_MEANS = {
    'fs': ([0.0, 0.0, 0.0], [0.00, 0.00, 0.10], [0.00, 0.00, 0.00]),
    'v-f': ([0.0, 0.0, -4.0], [0.00, 0.00, 0.02], [0.10, 0.05, 0.00]),
    'f-f': ([0.0, 0.0, -12.0], [0.01, 0.01, 0.00], [0.00, 0.00, 0.00]),
    '2f-2f': ([-8.0, 0.0, -12.0], [0.03, 0.01, 0.00], [0.00, 0.00, 0.02]),
    'e-f': ([0.0, 3.0, -8.0], [0.00, 0.00, 0.01], [0.15, 0.00, 0.00]),   # never in training
}


def _write_run(path: Path, sequence: list[str], n_per_segment: int, seed: int) -> Path:
    """A bag of FRI-like samples whose CF follows ``sequence``; separable but noisy signals."""
    rng = np.random.default_rng(seed)
    stamp_ns = 1_000_000_000
    with BagWriter(path) as bag:
        for cf in sequence:
            force, offset, rotvec = (np.asarray(v) for v in _CF_MEANS[cf])
            for _ in range(n_per_segment):
                f = force + rng.normal(0.0, 0.6, 3)
                torque = 0.05 * np.cross([0.0, 0.0, -0.05], f) + rng.normal(0.0, 0.01, 3)
                position = np.array([0.75, 0.45, 0.05]) + offset + rng.normal(0.0, 0.002, 3)
                r = rotvec + rng.normal(0.0, 0.005, 3)
                angle = np.linalg.norm(r)
                axis = r / angle if angle > 0 else np.array([1.0, 0.0, 0.0])
                quat = np.r_[np.sin(angle / 2) * axis, np.cos(angle / 2)]
                bag.write_fri_sample(stamp_ns, np.r_[f, torque], position, quat, cf)
                stamp_ns += 10_000_000
    return path


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp('compare_bags')
    task_a = ['fs', 'v-f', 'fs', 'f-f', '2f-2f', 'f-f', 'fs']
    task_b = ['fs', 'f-f', '2f-2f', 'f-f', 'fs']
    return {'train': _write_run(root / 'train_a', task_a, 60, seed=1),
            'test': _write_run(root / 'test_a', task_a, 60, seed=2),
            'test_b': _write_run(root / 'test_b', task_b, 60, seed=3)}


def _compare(bags, *extra) -> list[str]:
    return ['compare', '--train', str(bags['train']), '--test', str(bags['test']),
            '--test-b', str(bags['test_b']), *extra]


def test_compare_json_has_every_method_trained_and_scored(bags, capsys):
    pytest.importorskip('sklearn')
    assert cli.main(_compare(bags, '--json', '--components', '2')) == 0
    results = json.loads(capsys.readouterr().out)
    assert list(results) == list(PAPER_TABLES)
    for method, row in results.items():
        assert row['error'] is None, (method, row['error'])
        assert row['train_s'] > 0
        assert 0.0 <= row['csr'] <= 1.0 and 0.0 <= row['csr_b'] <= 1.0
        assert (row['paper_csr'], row['paper_train_s']) == PAPER_TABLES[method]
    # Well-separated CFs: the mixture and the strong baselines recognise nearly everything.
    for method in ('EM-GMM', 'EM-GMM (paper)', 'GS-FCA', 'SGB', 'Gaussian Bayes'):
        assert results[method]['csr'] >= 0.95, (method, results[method])
        assert results[method]['csr_b'] >= 0.95, (method, results[method])


def test_compare_prints_tables_1_and_2_beside_the_papers_figures(bags, capsys):
    pytest.importorskip('sklearn')
    assert cli.main(_compare(bags, '--components', '2')) == 0
    out = capsys.readouterr().out
    assert 'Table 1: CSR (%)' in out and 'Table 2: training time (s)' in out
    assert 'train: 420 samples' in out and 'test-b: 300 samples' in out
    rows = {line.split('  ')[0].strip(): line for line in out.splitlines()}
    for method, paper in (('EM-GMM (paper)', ('95.1', '55.384')),
                          ('GS-FCA', ('92.4', '692.758')),
                          ('SGB', ('81.2', '270.088')), ('CFC', ('38.5', '0.003'))):
        cells = rows[method].split()
        assert paper[0] in cells and paper[1] in cells, rows[method]
        assert 'failed' not in cells
    assert 'Gaussian Bayes' in rows and 'failed' not in rows['EM-GMM']


def test_a_failing_method_is_reported_in_its_row_not_a_crash(bags, capsys, monkeypatch):
    # Hide scikit-learn: SGB cannot train, every other method must still be measured.
    monkeypatch.setitem(sys.modules, 'sklearn.ensemble', None)
    assert cli.main(_compare(bags, '--components', '2')) == 0
    out = capsys.readouterr().out
    sgb = next(line for line in out.splitlines() if line.startswith('SGB '))
    assert sgb.split()[1:4] == ['failed', '81.2', 'failed']
    assert 'SGB failed: TrainingError: the SGB baseline needs scikit-learn' in out
    em = next(line for line in out.splitlines() if line.startswith('EM-GMM '))
    assert 'failed' not in em
    assert cli.main(_compare(bags, '--json', '--components', '2')) == 0
    results = json.loads(capsys.readouterr().out)
    assert results['SGB']['csr'] is None and 'scikit-learn' in results['SGB']['error']
    assert results['EM-GMM']['csr'] >= 0.95


def test_compare_on_a_missing_bag_is_a_one_line_error(bags, tmp_path, capsys):
    code = cli.main(['compare', '--train', str(tmp_path / 'nothing'), '--test',
                     str(bags['test'])])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith('cf-recognition compare: error:') and err.count('\n') == 1


def test_test_cfs_unknown_to_training_are_left_out_of_csr_and_named(bags, capsys):
    unseen = _write_run(bags['train'].parent / 'unseen_cf', ['fs', 'e-f', 'f-f'], 60, seed=4)
    code = cli.main(['compare', '--train', str(bags['train']), '--test', str(bags['test']),
                     '--test-b', str(unseen), '--components', '2'])
    assert code == 0
    out = capsys.readouterr().out
    assert "note: test-b holds CFs the training data lacks, left out of its CSR: {'e-f': 60}" in out
    em = next(line for line in out.splitlines() if line.startswith('EM-GMM '))
    assert float(em.split()[3]) >= 95.0    # CSR over the 120 fs and f-f samples only


def test_reg_covar_is_the_same_variance_floor_for_every_density_method():
    factories = method_factories(n_components=2, reg_covar=0.25)
    for method in ('CFC', 'CFC (product)', 'Gaussian Bayes'):
        assert factories[method]().reg_covar == 0.25, method
    em = factories['EM-GMM']().recipe
    assert em.reg_covar == 0.25 and em.selection == Fixed(2)
    defaults = method_factories()
    assert defaults['Gaussian Bayes']().reg_covar == defaults['EM-GMM']().recipe.reg_covar


def test_the_em_gmm_row_is_what_train_and_evaluate_give(bags, capsys, tmp_path):
    pytest.importorskip('sklearn')
    assert cli.main(_compare(bags, '--json')) == 0
    row = json.loads(capsys.readouterr().out)['EM-GMM']
    model = tmp_path / 'm.npz'
    assert cli.main(['train', str(bags['train']), '--out', str(model)]) == 0
    capsys.readouterr()
    for bag, key in ((bags['test'], 'csr'), (bags['test_b'], 'csr_b')):
        assert cli.main(['evaluate', str(model), str(bag), '--json']) == 0
        assert json.loads(capsys.readouterr().out)['csr'] == row[key]
    paper = method_factories()['EM-GMM (paper)']().recipe
    assert paper.selection == Fixed(3) and not paper.augment and not paper.widen


def test_compare_docs_writes_its_own_section_of_a_page(bags, tmp_path, capsys):
    pytest.importorskip('sklearn')
    page = tmp_path / 'results.md'
    page.write_text('# Results\n\n<!-- BEGIN other -->\nkept\n<!-- END other -->\n',
                    encoding='utf-8')
    for _ in range(2):
        assert cli.main(_compare(bags, '--components', '2', '--docs', str(page))) == 0
    text = page.read_text(encoding='utf-8')
    name = 'compare-train-train-a-test-test-a-test-b-test-b'
    assert text.count(f'<!-- BEGIN {name} -->') == 1 and 'kept' in text
    assert 'Command: `cf-recognition compare --train' in text
    assert '| EM-GMM (paper) |' in text and '| 95.1 |' in text
    assert f'wrote section {name}' in capsys.readouterr().err

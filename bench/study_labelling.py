#!/usr/bin/env python3
"""``cf-recognition label`` on held-out simulated runs: label accuracy and boundary errors.

Runs of task A (PyBullet, ``cf_sim_bridge``), each its own seed:

- a training run (seed 100) with true labels trains the labelling models;
- a development run (seed 101) is where the labeller's choices were made (wrench-only change
  points for the bootstrap, one Gaussian per CF in re-estimation, the labelling model's
  component count); it is not in the tables;
- held-out test runs (seeds 102...) are labelled with their ground truth hidden: the labeller
  sees the bag's wrench and pose and the task's CF sequence only; the truth is read afterwards
  to score. The sequence is the task's nominal one (``fs v-f fs e-f fs ef-2f f-f 2f-2f 3f-3f f-f
  fs``): brief true runs it does not name (the cube's face touching the floor for a few
  samples on its way into ef-2f) count as errors.

Table 1: per labelling set-up (model trained on the training run, 1 or 3 components; or no
model: change points), 0, 1 and 3 re-estimation rounds: label accuracy (median and worst run),
boundary error (median over all boundaries of all runs, and the worst boundary). Boundary
errors are |proposed - true| where the true boundaries are the forced alignment of the true
labels themselves to the sequence (``cli.label.truth_in_sequence``).

Table 2: a model trained (``train``'s defaults) on one test run's auto-labels against one
trained on its true labels, both evaluated (CSR, per-sample, as ``evaluate``) on the next test
run's true labels.

Table 3: sequences that do not fit the recordings (a CF left out, two swapped, two too many)
and the right one: how many runs ``label`` refuses at the default ``--min-fit`` (chosen on
the development run: its right sequence's lowest segment fit was 0.87 with the 3-component
model, a sequence missing a CF 0.71 at most), with the lowest segment fit (median, range).
Without a model (3 rounds) the fit is judged by a model fitted on the proposed labels.

    .venv/bin/python bench/study_labelling.py [--out DIR] [--test-seeds 102 103 ...]

Bags go to ``--out`` (default: a fresh temporary directory; existing bags there are reused).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cf_recognition.cli.evaluator import evaluate_model
from cf_recognition.cli.label import DEFAULT_MIN_FIT, compare_with_truth, propose_labels
from cf_recognition.io.dataset import load_dataset, load_recording
from cf_recognition.training import DEFAULT, Fixed, train

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402

SEQUENCE = 'fs v-f fs e-f fs ef-2f f-f 2f-2f 3f-3f f-f fs'.split()
TRAIN_SEED = 100
DEV_SEED = 101
ROUNDS = (0, 1, 3)

# Targets of the labelling command.
TARGET_ACCURACY_MODEL = 0.995
TARGET_BOUNDARY_MS = 30.0
TARGET_ACCURACY_BOOTSTRAP = 0.97
TARGET_CSR_GAP_POINTS = 0.5


def simulated(out: Path, seed: int) -> Path:
    from cf_sim_bridge.record import simulate_to_bag

    bag = out / f'a{seed}'
    if not (bag / 'metadata.yaml').exists():
        stats = simulate_to_bag('A', seed, bag, overwrite=True)
        print(f'simulated {bag}: {stats.samples} samples in {stats.wall_s:.1f} s', flush=True)
    return bag


def truth_of(bag: Path, recording, labelling) -> np.ndarray:
    truth = load_dataset([bag], keep_other=True)
    by_stamp = dict(zip(truth.stamps_ns.tolist(), truth.labels.tolist()))
    return np.array([by_stamp.get(s, 'other')
                     for s in recording.stamps_ns[labelling.order].tolist()], dtype=str)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', type=Path, default=None)
    parser.add_argument('--test-seeds', type=int, nargs='+', default=list(range(102, 110)))
    docs.add_docs_argument(parser, 'results')
    args = parser.parse_args()
    printed_out = docs.capture_stdout() if args.docs else None
    out = args.out or Path(tempfile.mkdtemp(prefix='study_labelling_'))
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    train_bag = simulated(out, TRAIN_SEED)
    simulated(out, DEV_SEED)
    test_bags = [simulated(out, s) for s in args.test_seeds]
    train_set = load_dataset([train_bag])
    models = {f'model ({k} comp.)': train(train_set, DEFAULT.replace(selection=Fixed(k)))[0]
              for k in (1, 3)}
    models['no model (change points)'] = None

    recordings = {bag: load_recording(bag) for bag in test_bags}
    rows = []
    auto_labels: dict[tuple[str, int], dict] = {}
    for name, model in models.items():
        for rounds in ROUNDS:
            accuracies, errors = [], []
            for bag in test_bags:
                recording, start_ns = recordings[bag]
                labelling = propose_labels(recording, SEQUENCE, model=model, rounds=rounds,
                                           start_ns=start_ns)
                truth = truth_of(bag, recording, labelling)
                result = compare_with_truth(labelling, truth, 0.3)
                accuracies.append(result['accuracy'])
                errors += result['boundary_errors_s']
                auto_labels[(name, rounds, str(bag))] = labelling
            errors_ms = 1000 * np.asarray(errors)
            rows.append((name, rounds, float(np.median(accuracies)), float(np.min(accuracies)),
                         float(np.median(errors_ms)), float(np.max(errors_ms))))

    print(f'\nTable 1: labelling {len(test_bags)} held-out runs of task A (seeds '
          f'{", ".join(map(str, args.test_seeds))}); models trained on seed {TRAIN_SEED}')
    print(f'{"set-up":<26} {"rounds":>6} {"accuracy median":>16} {"worst run":>10} '
          f'{"boundary err median ms":>23} {"worst ms":>9}')
    for name, rounds, acc, worst, med_ms, max_ms in rows:
        print(f'{name:<26} {rounds:>6d} {100 * acc:>15.2f}% {100 * worst:>9.2f}% '
              f'{med_ms:>23.0f} {max_ms:>9.0f}')

    # Table 2: train on auto-labels of run i, test on run i + 1 (true labels).
    print('\nTable 2: CSR on the next test run of a model (train defaults: 3 components) '
          'trained on one test run\'s labels')
    print(f'{"labels from":<34} {"train run":>9} {"test run":>8} {"CSR auto":>9} '
          f'{"CSR true":>9} {"gap points":>10}')
    gaps: dict[str, list[float]] = {}
    for name, rounds in (('model (1 comp.)', 0), ('model (3 comp.)', 0),
                         ('no model (change points)', 3)):
        for train_run, test_run in zip(test_bags, test_bags[1:]):
            recording, _ = recordings[train_run]
            labelling = auto_labels[(name, rounds, str(train_run))]
            auto = recording.subset(labelling.order)
            auto.labels = labelling.labels
            true_set = load_dataset([train_run])
            test_set = load_dataset([test_run], keep_other=True)
            csr_auto = evaluate_model(train(auto)[0], test_set)['csr']
            csr_true = evaluate_model(train(true_set)[0], test_set)['csr']
            gap = 100 * (csr_true - csr_auto)
            gaps.setdefault(f'{name}, {rounds} rounds', []).append(gap)
            print(f'{name + f", {rounds} rounds":<34} {train_run.name:>9} {test_run.name:>8} '
                  f'{100 * csr_auto:>8.2f}% {100 * csr_true:>8.2f}% {gap:>10.2f}')
    for label, values in gaps.items():
        print(f'{label:<34} gap median {np.median(values):.2f}, worst {np.max(values):.2f} points')

    # Table 3: sequences that do not fit are refused (and the right one is not).
    from cf_recognition.cli.label import check_fit
    from cf_recognition.errors import CFRecognitionError

    wrong = {'the task\'s (right)': SEQUENCE,
             'missing 3f-3f': [cf for cf in SEQUENCE if cf != '3f-3f'],
             'missing e-f': SEQUENCE[:3] + SEQUENCE[5:],
             'f-f and 2f-2f swapped': SEQUENCE[:6] + ['2f-2f', 'f-f'] + SEQUENCE[8:],
             'one f-f fs too many': SEQUENCE + ['f-f', 'fs']}
    print(f'\nTable 3: refused at --min-fit {DEFAULT_MIN_FIT} (of {len(test_bags)} runs), '
          'lowest segment fit median / range')
    print(f'{"sequence":<24} ' + ' '.join(f'{name:>28}' for name in models))
    for label, sequence in wrong.items():
        cells = []
        for model in models.values():
            refused, fits = 0, []
            for bag in test_bags:
                recording, start_ns = recordings[bag]
                labelling = propose_labels(recording, sequence, model=model,
                                           rounds=0 if model is not None else 3,
                                           start_ns=start_ns)
                fits.append(float(labelling.fit.min()))
                try:
                    check_fit(labelling, DEFAULT_MIN_FIT)
                except CFRecognitionError:
                    refused += 1
            cells.append(f'{refused}/{len(test_bags)} ({np.median(fits):.2f}, '
                         f'{min(fits):.2f}-{max(fits):.2f})')
        print(f'{label:<24} ' + ' '.join(f'{c:>28}' for c in cells))

    print('\ntargets: with a model accuracy >= '
          f'{100 * TARGET_ACCURACY_MODEL:.1f}% and median boundary error <= '
          f'{TARGET_BOUNDARY_MS:.0f} ms; without >= {100 * TARGET_ACCURACY_BOOTSTRAP:.0f}%; '
          f'auto-label model within {TARGET_CSR_GAP_POINTS} points of the true-label model')
    print(f'bags in {out}; {time.perf_counter() - t0:.0f} s')
    if printed_out is not None:
        seeds = None if args.test_seeds == list(range(102, 110)) else 'seeds-' + '-'.join(
            map(str, args.test_seeds))
        docs.write_section('results', docs.section_name('study-labelling', seeds),
                           'Labelling a recording (`bench/study_labelling.py`)',
                           docs.fenced(printed_out.getvalue()))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

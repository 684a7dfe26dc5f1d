#!/usr/bin/env python3
"""Beyond the paper, measured: temporal smoothing, unknown rejection, BIC components.

On simulated runs (PyBullet, ``cf_sim_bridge``) this prints side by side the paper's plain
EM-GMM classifier (per-sample winner) and the same model followed by the sticky-HMM forward
filter (``cf_recognition.core.smoothing.StickyHMM``):

- CSR (classification success rate, over samples whose ground truth is a trained CF);
- the number of CF switches of the output against the ground truth's;
- the median detection delay at ground-truth transitions (ms);

then, for unknown-CF rejection, the fraction of samples called ``unknown`` on normal runs
against an out-of-distribution run (the cube pressed much harder than in training), with
thresholds from the training run's own log-likelihoods and with thresholds calibrated on a
validation run (A seed 5: neither the training run nor a test run), and the number of
components BIC chooses per CF.

Everything that is tuned is tuned on the training run or the validation run only: the dwell
time from the training labels' mean run length, the training-threshold quantile on a held-out
split of the training run, the calibration quantile on a held-out split of the validation
run. The test runs are only scored.

    .venv/bin/python bench/study_beyond_paper.py [--out DIR] [--reuse]

Bags go to ``--out`` (default: a fresh temporary directory), never into the repository.
"""
from __future__ import annotations

import argparse
import copy
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from cf_recognition.core.smoothing import StickyHMM, count_switches, mean_dwell_time_s
from cf_recognition.names import OTHER

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402

SAMPLE_RATE_HZ = 100.0

# Targets of the beyond-the-paper features (smoothing, rejection).
TARGET_CSR_SMOOTHED = 0.99
TARGET_SWITCH_RATIO = 1.2
TARGET_DELAY_MS = 50.0
TARGET_UNKNOWN_NORMAL = 0.01
TARGET_UNKNOWN_OOD = 0.90
#: wrong samples this soon after a ground-truth transition are counted as transition errors
NEAR_TRANSITION_MS = 300.0


@dataclass
class Run:
    """One simulated recording: what to simulate and where its bag goes."""
    name: str
    task: str        # 'A', 'B' or a task file path
    seed: int
    role: str        # 'train', 'validation', 'test' or 'ood'


@dataclass
class Scores:
    """The per-sample outputs of one method on one run, and its figures."""
    csr: float
    switches: int
    true_switches: int
    delays_ms: np.ndarray      # one per detected ground-truth transition
    missed: int                # transitions never detected before the next one
    n_transitions: int


# ---------------------------------------------------------------------- simulation


def _simulate(task: str, seed: int, bag: str) -> float:
    """Simulate one run into ``bag``; returns the wall time (s). Runs in a worker process."""
    from cf_sim_bridge.record import simulate_to_bag
    from cf_sim_bridge.tasks import load_task
    t0 = time.perf_counter()
    simulate_to_bag(load_task(task), seed, bag, progress=False)
    return time.perf_counter() - t0


def simulate_runs(runs: list[Run], out: Path, reuse: bool) -> dict[str, Path]:
    """Bags of every run (simulated in parallel on two workers unless reused)."""
    bags = {run.name: out / run.name for run in runs}
    todo = [run for run in runs if not (reuse and bags[run.name].exists())]
    if todo:
        with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
            futures = {run.name: pool.submit(_simulate, run.task, run.seed, str(bags[run.name]))
                       for run in todo}
            for name, future in futures.items():
                print(f'  simulated {name} in {future.result():.1f} s', file=sys.stderr)
    return bags


# ---------------------------------------------------------------------- metrics


def transition_onsets(truth: np.ndarray) -> list[int]:
    """Indices where a new trained CF begins (the first sample of its run).

    ``other`` samples (transitions) are skipped: fs, other, other, v-f has one onset, at the
    first v-f sample; a CF that resumes after ``other`` (fs, other, fs) is no transition.
    """
    onsets, previous = [], None
    for i, label in enumerate(truth):
        if label == OTHER:
            continue
        if previous is not None and label != previous:
            onsets.append(i)
        previous = label
    return onsets


def score(predicted: np.ndarray, truth: np.ndarray, stamps_ns: np.ndarray) -> Scores:
    """CSR, switches and detection delays of one output sequence against the ground truth.

    predicted, truth : str arrays (n,); stamps_ns : int64 (n,).
    Delay at a transition into CF c at onset i: time from sample i to the first sample
    j >= i (before the next onset) whose output is c; 0 when the output already is c.
    """
    known = truth != OTHER
    csr = float(np.mean(predicted[known] == truth[known]))
    onsets = transition_onsets(truth)
    ends = onsets[1:] + [truth.size]
    delays, missed = [], 0
    for start, end in zip(onsets, ends):
        hits = np.flatnonzero(predicted[start:end] == truth[start])
        if hits.size == 0:
            missed += 1
        else:
            delays.append((stamps_ns[start + hits[0]] - stamps_ns[start]) * 1e-6)
    return Scores(csr=csr, switches=count_switches(predicted),
                  true_switches=count_switches(truth[known]), delays_ms=np.array(delays),
                  missed=missed, n_transitions=len(onsets))


# ---------------------------------------------------------------------- study


@dataclass
class Recording:
    """One loaded run (or several concatenated): raw features, ground truth and stamps."""
    name: str
    features: np.ndarray     # (n, 12)
    truth: np.ndarray        # (n,) str
    stamps_ns: np.ndarray    # (n,) int64
    source: np.ndarray       # (n,) int: which run a sample comes from


def load_recordings(bags: dict[str, Path], train_names: list[str]):
    """(training Recording of ``train_names`` concatenated, {name: Recording} of the others).

    Features are relative to the mean orientation of the training runs (as the trainer does).
    """
    from cf_recognition.core.features import FeatureExtractor
    from cf_recognition.io.dataset import load_dataset
    train = load_dataset([bags[name] for name in train_names], keep_other=True)
    others = {name: load_dataset([bag], keep_other=True)
              for name, bag in bags.items() if name not in train_names}
    extractor = FeatureExtractor.fitted(train.quaternion)

    def recording(name, d):
        return Recording(name, extractor.transform(d.wrench, d.position, d.quaternion),
                         np.asarray(d.labels).astype(str), np.asarray(d.stamps_ns),
                         np.asarray(d.source))
    return (recording(' + '.join(train_names), train),
            {name: recording(name, d) for name, d in others.items()})


def training_rows(rec: Recording) -> np.ndarray:
    """Rows used for fitting: every sample with a CF label (``other`` left out)."""
    return rec.truth != OTHER


def winners(labels: tuple[str, ...], log_scores: np.ndarray) -> np.ndarray:
    """Column argmax of (n, C) scores as labels (n,)."""
    return np.asarray(labels)[np.argmax(log_scores, axis=1)]


def alternating_blocks(n: int, block: int) -> np.ndarray:
    """bool (n,): True on even blocks of ``block`` consecutive samples (the fitting half)."""
    return (np.arange(n) // block) % 2 == 0


def choose_rejection_quantile(recipe, rec: Recording, grid: list[float],
                              allowed_unknown: float, block: int):
    """Largest quantile whose held-out unknown fraction stays <= allowed_unknown.

    Fit on even blocks of ``block`` samples of the training run, thresholds at quantile q of
    the fitting half's own log-likelihoods, unknown fraction on the odd blocks.
    Returns (chosen q or the smallest of the grid, {q: held-out unknown fraction}).
    """
    from cf_recognition.training import fit_classifier
    rows = training_rows(rec)
    fit_half = alternating_blocks(rec.truth.size, block) & rows
    held_out = ~alternating_blocks(rec.truth.size, block) & rows
    held_out_unknown = {}
    for q in grid:
        clf = fit_classifier(rec.features[fit_half], rec.truth[fit_half],
                             recipe=recipe.replace(rejection_quantile=q))
        ll = clf.log_likelihoods(rec.features[held_out])
        held_out_unknown[q] = float(np.mean(clf.is_unknown(ll)))
    ok = [q for q in grid if held_out_unknown[q] <= allowed_unknown]
    return (max(ok) if ok else min(grid)), held_out_unknown


def choose_calibration_quantile(trained, rec: Recording, grid: list[float],
                                allowed_unknown: float, block: int):
    """Largest quantile whose held-out unknown fraction stays <= allowed_unknown, on the
    validation run only.

    ``trained`` (a fitted CFClassifier, left unchanged) is calibrated at quantile q on the
    even blocks of ``block`` samples of the validation run; the unknown fraction is taken on
    its odd blocks. Returns (chosen q or the smallest of the grid, {q: held-out fraction}).
    """
    rows = training_rows(rec)
    calibrate_half = alternating_blocks(rec.truth.size, block) & rows
    held_out = ~alternating_blocks(rec.truth.size, block) & rows
    ll_held_out = trained.log_likelihoods(rec.features[held_out])
    held_out_unknown = {}
    for q in grid:
        clf = copy.deepcopy(trained)
        clf.calibrate_rejection(rec.features[calibrate_half], rec.truth[calibrate_half], q)
        held_out_unknown[q] = float(np.mean(clf.is_unknown(ll_held_out)))
    ok = [q for q in grid if held_out_unknown[q] <= allowed_unknown]
    return (max(ok) if ok else min(grid)), held_out_unknown


def filter_speed_us(hmm: StickyHMM, log_likelihoods: np.ndarray) -> tuple[float, float]:
    """Median µs per sample of ``filter`` (batch) and of ``update`` (online), 5 repeats."""
    batch, online = [], []
    rows = log_likelihoods[:2000]
    for _ in range(5):
        t0 = time.perf_counter()
        hmm.filter(log_likelihoods)
        batch.append((time.perf_counter() - t0) / log_likelihoods.shape[0])
        hmm.reset()
        t0 = time.perf_counter()
        for row in rows:
            hmm.update(row)
        online.append((time.perf_counter() - t0) / rows.shape[0])
    hmm.reset()
    return float(np.median(batch)) * 1e6, float(np.median(online)) * 1e6


def _yes(ok: bool) -> str:
    return 'yes' if ok else 'NO'


def _delay(scores: Scores) -> str:
    return f'{np.median(scores.delays_ms):7.0f}' if scores.delays_ms.size else '      -'


def smoothing_table(models: dict, tests: list[Recording], dwell_time_s: float) -> list[str]:
    """Lines of the side-by-side table and of the target check."""
    lines = [f'{"run":<12} {"method":<22} {"CSR %":>7} {"switches":>8} {"true":>5} '
             f'{"ratio":>6} {"delay p50 ms":>12} {"settled p50 ms":>14} {"detected":>9}']
    checks = []
    for rec in tests:
        for model_name, clf in models.items():
            ll = clf.log_likelihoods(rec.features)
            hmm = StickyHMM(len(clf.labels_), dwell_time_s=dwell_time_s,
                            sample_rate_hz=SAMPLE_RATE_HZ)
            outputs = {model_name: winners(clf.labels_, ll + clf.log_priors_),
                       f'{model_name} + HMM': winners(clf.labels_, hmm.filter(ll))}
            for method, predicted in outputs.items():
                s = score(predicted, rec.truth, rec.stamps_ns)
                settled = score_settled(predicted, rec.truth, rec.stamps_ns)
                ratio = s.switches / max(s.true_switches, 1)
                lines.append(
                    f'{rec.name:<12} {method:<22} {100 * s.csr:7.2f} {s.switches:8d} '
                    f'{s.true_switches:5d} {ratio:6.2f} {_delay(s):>12} {_delay(settled):>14} '
                    f'{s.n_transitions - s.missed:>4d}/{s.n_transitions:<4d}')
                if method.endswith('+ HMM'):
                    near, errors = errors_after_transitions(predicted, rec.truth)
                    fast = s.delays_ms.size > 0 and np.median(s.delays_ms) <= TARGET_DELAY_MS
                    checks.append(
                        f'  {rec.name}, {method}: CSR >= 99 %: {_yes(s.csr >= TARGET_CSR_SMOOTHED)}'
                        f'; switches <= 1.2x true: {_yes(ratio <= TARGET_SWITCH_RATIO)}'
                        f'; median delay <= 50 ms: '
                        f'{_yes(fast)}'
                        f'; {near} of its {errors} wrong samples lie within '
                        f'{NEAR_TRANSITION_MS:.0f} ms after a ground-truth transition')
    return lines + ['targets met (smoothed):'] + checks


def errors_after_transitions(predicted: np.ndarray, truth: np.ndarray) -> tuple[int, int]:
    """(wrong samples within NEAR_TRANSITION_MS after an onset, all wrong samples), over
    samples with a trained-CF ground truth."""
    known = truth != OTHER
    wrong = np.flatnonzero(known & (predicted != truth))
    onsets = np.array(transition_onsets(truth), dtype=int)
    near_samples = int(round(NEAR_TRANSITION_MS * SAMPLE_RATE_HZ / 1000))
    if onsets.size == 0:
        return 0, int(wrong.size)
    last_onset = np.searchsorted(onsets, wrong, side='right') - 1
    near = (last_onset >= 0) & (wrong - onsets[np.maximum(last_onset, 0)] < near_samples)
    return int(near.sum()), int(wrong.size)


def score_settled(predicted: np.ndarray, truth: np.ndarray, stamps_ns: np.ndarray,
                  settle_samples: int = 10) -> Scores:
    """Like ``score``, but a transition counts as detected only once the output has been the
    new CF for ``settle_samples`` consecutive samples (100 ms at 100 Hz); the delay runs to
    the first sample of that stretch."""
    known = truth != OTHER
    onsets = transition_onsets(truth)
    ends = onsets[1:] + [truth.size]
    delays, missed = [], 0
    for start, end in zip(onsets, ends):
        hit = (predicted[start:end] == truth[start]).astype(int)
        if hit.size >= settle_samples:
            runs = np.convolve(hit, np.ones(settle_samples, int), mode='valid')
            full = np.flatnonzero(runs == settle_samples)
        else:
            full = np.array([], int)
        if full.size == 0:
            missed += 1
        else:
            delays.append((stamps_ns[start + full[0]] - stamps_ns[start]) * 1e-6)
    return Scores(csr=float(np.mean(predicted[known] == truth[known])),
                  switches=count_switches(predicted), true_switches=count_switches(truth[known]),
                  delays_ms=np.array(delays), missed=missed, n_transitions=len(onsets))


def main(argv: list[str] | None = None) -> int:
    from cf_recognition.training import BIC, PAPER, Fixed, fit_classifier
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=None,
                        help='directory for the bags (default: a new temporary directory)')
    parser.add_argument('--reuse', action='store_true',
                        help='reuse bags already in --out instead of simulating again')
    parser.add_argument('--components', type=int, default=3,
                        help='components per CF of the plain model (default 3, the paper)')
    parser.add_argument('--reg-covar', type=float,
                        default=PAPER.reg_covar,
                        help='variance floor of every mixture, standardised units (default: '
                             "the paper recipe's)")
    parser.add_argument('--train-seeds', type=int, nargs='+', default=[1], metavar='SEED',
                        help='task A seeds of the training runs (default: 1, as the paper: one '
                             'run); the test runs are A seed 2, B seed 3, the OOD run seed 4, '
                             'the validation run (rejection calibration) A seed 5')
    parser.add_argument('--ood-task', default='ood_heavy',
                        help='task of the out-of-distribution run (default ood_heavy: task B '
                             'pressed about 5x harder)')
    docs.add_docs_argument(parser, 'results')
    args = parser.parse_args(argv)
    printed_out = docs.capture_stdout() if args.docs else None

    out = args.out or Path(tempfile.mkdtemp(prefix='cf_study_'))
    out.mkdir(parents=True, exist_ok=True)
    if {2, 3, 4, 5} & set(args.train_seeds):
        parser.error('--train-seeds must not include 2, 3, 4 or 5 (the test, OOD and '
                     'validation runs)')
    train_seeds = list(dict.fromkeys(args.train_seeds))
    runs = [Run(f'A seed {seed}', 'A', seed, 'train') for seed in train_seeds] + [
        Run('A seed 2', 'A', 2, 'test'), Run('B seed 3', 'B', 3, 'test'),
        Run('OOD seed 4', args.ood_task, 4, 'ood'), Run('A seed 5', 'A', 5, 'validation')]
    print(f'bags in {out}', file=sys.stderr)
    bags = simulate_runs([Run(r.name.replace(' ', '_'), r.task, r.seed, r.role) for r in runs],
                         out, args.reuse)
    bags = {r.name: bags[r.name.replace(' ', '_')] for r in runs}
    train, recs = load_recordings(bags, [r.name for r in runs if r.role == 'train'])
    tests = [recs['A seed 2'], recs['B seed 3']]
    ood = recs['OOD seed 4']
    validation = recs['A seed 5']
    rows = training_rows(train)
    base = PAPER.replace(reg_covar=args.reg_covar, rejection_quantile=None)
    fixed = base.replace(selection=Fixed(args.components))

    # Dwell time from the training labels only: mean run length of the labelled CFs.
    dwell_time_s = mean_dwell_time_s(train.truth, SAMPLE_RATE_HZ, source=train.source,
                                     ignore=(OTHER,))
    with threadpool_limits(limits=1):
        t0 = time.perf_counter()
        plain = fit_classifier(train.features[rows], train.truth[rows], recipe=fixed)
        plain_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        auto = fit_classifier(train.features[rows], train.truth[rows],
                              recipe=base.replace(selection=BIC()))
        auto_s = time.perf_counter() - t0

    hmm = StickyHMM(len(plain.labels_), dwell_time_s=dwell_time_s, sample_rate_hz=SAMPLE_RATE_HZ)
    print(f'Study: train on {train.name} ({int(rows.sum())} labelled samples), test on '
          f'{", ".join(t.name for t in tests)}; EM-GMM full covariance, reg_covar='
          f'{args.reg_covar:g}')
    print(f'Smoothing: dwell time {dwell_time_s:.2f} s = mean CF run length of the training '
          f'labels -> switch probability {hmm.switch_probability:.5f} per 10 ms sample')
    print()
    models = {f'EM-GMM k={args.components}': plain, 'EM-GMM k=BIC': auto}
    for line in smoothing_table(models, tests, dwell_time_s):
        print(line)
    batch_us, online_us = filter_speed_us(hmm, plain.log_likelihoods(tests[0].features))
    print(f'filter cost ({len(plain.labels_)} CFs): batch {batch_us:.1f} µs/sample, online '
          f'update {online_us:.1f} µs/sample (median of 5)')
    print('delay: time from the first sample of a new ground-truth CF to the first output of '
          'it; settled: to the start of 100 ms of uninterrupted output of it. detected: '
          'transitions with such an output before the next one.')
    print()
    print(f'Dwell-time sensitivity of EM-GMM k={args.components} + HMM (for reference, not used '
          'for any choice): CSR % / switches / delay p50 ms')
    dwell_grid = sorted({0.2, 1.0, round(dwell_time_s, 2), 10.0})
    print(f'  {"dwell s":>8} ' + ' '.join(f'{rec.name:>22}' for rec in tests))
    for dwell in dwell_grid:
        cells = []
        for rec in tests:
            ll = plain.log_likelihoods(rec.features)
            smoothed = StickyHMM(len(plain.labels_), dwell_time_s=dwell,
                                 sample_rate_hz=SAMPLE_RATE_HZ).filter(ll)
            s = score(winners(plain.labels_, smoothed), rec.truth, rec.stamps_ns)
            cells.append(f'{100 * s.csr:6.2f} / {s.switches:4d} / {_delay(s).strip():>5}')
        print(f'  {dwell:8.2f} ' + ' '.join(f'{c:>22}' for c in cells))

    print()
    print(f'Components per CF chosen by BIC over 1-8 (fit {auto_s:.2f} s; '
          f'fixed k={args.components}: '
          f'{plain_s:.2f} s):')
    print(f'  {"CF":<8} {"samples":>8} {"BIC k":>6}')
    for entry in auto.fit_report_:
        print(f'  {entry["label"]:<8} {entry["n_samples"]:8d} {entry["n_components"]!s:>6}')

    print()
    grid = [0.0002, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02]
    allowed = TARGET_UNKNOWN_NORMAL / 2
    block = 50
    q, held_out = choose_rejection_quantile(fixed, train,
                                            grid, allowed, block)
    print(f'Unknown rejection: quantile q chosen on the training run only: fit on alternating '
          f'{block * 10} ms blocks, the largest q of the grid whose unknown fraction on the '
          f'other blocks is <= {100 * allowed:g} %:')
    print('  held-out unknown % by q: ' + ', '.join(
        f'{k:g}: {100 * v:.2f}' for k, v in held_out.items()) + f'  -> q = {q:g}'
        + ('' if held_out[q] <= allowed else ' (none met it: the smallest q of the grid)'))
    with threadpool_limits(limits=1):
        rejecting = fit_classifier(train.features[rows], train.truth[rows],
                                   recipe=fixed.replace(rejection_quantile=q))
    cal_q, cal_held_out = choose_calibration_quantile(rejecting, validation, grid, allowed,
                                                      block)
    calibrated = copy.deepcopy(rejecting)
    vrows = training_rows(validation)
    calibrated.calibrate_rejection(validation.features[vrows], validation.truth[vrows], cal_q,
                                   sources=[str(bags[validation.name])])
    print(f'  calibrated: thresholds of the same model reset to quantile q_cal of each CF\'s '
          f'log-likelihoods on the validation run {validation.name} ({int(vrows.sum())} '
          'labelled samples); q_cal chosen on that run only: calibrate on alternating '
          f'{block * 10} ms blocks, the largest q of the grid whose unknown fraction on the '
          f'other blocks is <= {100 * allowed:g} %:')
    print('  held-out unknown % by q_cal: ' + ', '.join(
        f'{k:g}: {100 * v:.2f}' for k, v in cal_held_out.items()) + f'  -> q_cal = {cal_q:g}'
        + ('' if cal_held_out[cal_q] <= allowed else ' (none met it: the smallest q)'))
    record = calibrated.rejection_calibration_
    print('  calibration samples per CF: ' + ', '.join(
        f'{cf} {n}' for cf, n in record['n_samples'].items())
        + (f'; kept training thresholds (absent): {", ".join(record["kept_training"])}'
           if record['kept_training'] else ''))
    methods = {f'training q={q:g}': rejecting, f'calibrated q={cal_q:g}': calibrated}
    print(f'  {"run / segment":<38} {"samples":>8} ' + ' '.join(
        f'{name + " unknown %":>26}' for name in methods) + f' {"target":>8} {"met":>9}')

    def unknown(clf, X):
        return clf.is_unknown(clf.log_likelihoods(X))

    by_cf = []
    for rec in tests:
        known = rec.truth != OTHER
        u = {name: unknown(clf, rec.features[known]) for name, clf in methods.items()}
        print(f'  {rec.name + " (normal run)":<38} {known.sum():8d} ' + ' '.join(
            f'{100 * v.mean():26.2f}' for v in u.values()) + f' {"<= 1":>8} ' + '/'.join(
            _yes(v.mean() <= TARGET_UNKNOWN_NORMAL) for v in u.values()).rjust(9))
        truth = rec.truth[known]
        for name, v in u.items():
            by_cf.append(f'  {rec.name}, {name}: ' + ', '.join(
                f'{cf} {100 * v[truth == cf].mean():.1f}' for cf in rejecting.labels_
                if np.any(truth == cf)))
    contact = (ood.truth != 'fs') & (ood.truth != OTHER)
    free = ood.truth == 'fs'
    u = {name: unknown(clf, ood.features) for name, clf in methods.items()}
    print(f'  {ood.name + " in contact (the OOD part)":<38} {contact.sum():8d} ' + ' '.join(
        f'{100 * v[contact].mean():26.2f}' for v in u.values()) + f' {">= 90":>8} ' + '/'.join(
        _yes(v[contact].mean() >= TARGET_UNKNOWN_OOD) for v in u.values()).rjust(9))
    print(f'  {ood.name + " free space (not OOD)":<38} {free.sum():8d} ' + ' '.join(
        f'{100 * v[free].mean():26.2f}' for v in u.values()) + f' {"-":>8} {"":>9}')
    print('  met: training / calibrated. unknown % by ground-truth CF on the normal runs:')
    for line in by_cf:
        print(line)
    print('  for reference, not used for any choice: unknown % over the whole q grid')
    print(f'  {"":>8} {"training thresholds":^35}  {"calibrated on " + validation.name:^35}')
    header = ' '.join(f'{r.name:>10}' for r in tests) + f' {"OOD contact":>12}'
    print(f'  {"q":>8} {header}  {header}')
    for qq in grid:
        with threadpool_limits(limits=1):
            clf = fit_classifier(train.features[rows], train.truth[rows],
                                 recipe=fixed.replace(rejection_quantile=qq))
        cal = copy.deepcopy(rejecting)
        cal.calibrate_rejection(validation.features[vrows], validation.truth[vrows], qq)
        cells = []
        for model in (clf, cal):
            for rec in tests:
                known = rec.truth != OTHER
                cells.append(f'{100 * unknown(model, rec.features[known]).mean():10.2f}')
            cells.append(f'{100 * unknown(model, ood.features[contact]).mean():12.2f}')
        print(f'  {qq:8g} ' + ' '.join(cells[:3]) + '  ' + ' '.join(cells[3:]))
    if printed_out is not None:
        name = docs.section_name(
            'study-beyond-paper', None if args.components == 3 else f'{args.components}components',
            None if args.reg_covar == parser.get_default('reg_covar') else f'reg{args.reg_covar:g}',
            None if args.train_seeds == [1] else 'train-' + '-'.join(map(str, args.train_seeds)),
            None if args.ood_task == 'ood_heavy' else args.ood_task)
        docs.write_section('results', name, 'Beyond the paper: smoothing, rejection, per-sample '
                           'cost (`bench/study_beyond_paper.py`)',
                           docs.fenced(printed_out.getvalue()))
    return 0


if __name__ == '__main__':
    sys.exit(main())

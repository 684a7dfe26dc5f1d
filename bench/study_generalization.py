#!/usr/bin/env python3
"""Does the model that ``train`` builds recognise the next run? Held-out simulated runs.

For each of ``--pairs`` (default 8) train/test pairs, train on one task A run (and, for "3
demos", on that run and two further task A runs), then test on another task A run and on a task
B run, none of them a training run of any pair. Methods, all on the same features:

* ``default``: what ``cf-recognition train`` does by default (per-CF selection by
  cross-validation across the demonstrations, held-out CSR, ``training.selection``; every
  component widened by the run-to-run wrench offset, ``--wrench-bias-std``; each contact CF
  fitted with load-ramp copies, ``--load-ramp``; each contact CF's pose covariance times 2,
  ``--contact-pose-spread``);
* ``--contact-pose-spread 0``: the same without the contact poses widened;
* ``--load-ramp 0``: the default without the load-ramp copies;
* ``--wrench-bias-std 0``: the same without the widening;
* ``--cv-folds recordings``: the default with the folds of leaving one recording out only
  (with one demonstration the same as the default);
* ``default, loglik``: the same, choosing by held-out log-likelihood (``--cv-score loglik``);
* ``default + tied, spherical``: the default with the tied and spherical covariance types
  among the candidates;
* ``--preset paper``: three full-covariance components per CF, fixed, not widened, no
  load-ramp copies;
* ``--components 1``: one Gaussian per CF, widened and with load-ramp copies as the default,
  and without any of it (single-Gaussian Bayes, ``--components 1 --wrench-bias-std 0
  --load-ramp 0 --contact-pose-spread 0``);
* ``SGB``: stochastic gradient boosting (``core.baselines.SGB``, scikit-learn);
* ``default + hmm``: the default model with the sticky-HMM filter (``--smoothing hmm``);
* ``--preset geometry``: the contact-geometry features (``core.contact_geometry``, the
  simulator's cube as train's defaults state it) under the default's selection and run-offset
  widening; ``--preset geometry --pose-offset-std``: the same with each plane's distances
  widened by the run-to-run pose offset of hand-guided runs (``GUIDED_POSE_OFFSET_STD_M``).

It prints median / worst CSR per method, demos and test task; the 3-demo minus 1-demo CSR of
the same test run; the ``cv_csr`` and the expected CSR on a repeat (``next_run_csr``) that
``train`` reports against the held-out CSR; what the selection chose per CF; and the
training time (bag reading included) beside scikit-learn's fit time of the paper's model.
Nothing is chosen on these runs: selection inside ``train`` sees only the training bags.

    nice .venv/bin/python bench/study_generalization.py [--cache DIR] [--pairs 8]
        [--seed-base 100[,B2,...]] [--motion programmed|guided] [--methods NAME,...]

Seeds (none used elsewhere in the repository): with ``--seed-base`` B (default 100), training
runs A B+1..B+8, test runs A B+11..B+18 and B B+21..B+28; pair p trains on A B+p (1 demo) or
A B+p and the next two training runs, cyclic (3 demos). Several bases (comma-separated) pool
their pairs. The README's table comes from bases 2000, 2100, 2200 and 2300 and from 1600,
1700, 1800 and 1900 (held-out runs; the README says which decisions they informed); its
default figures also from 1200-1500 and 2400-2700. Bags are cached in ``--cache`` (default
/tmp/cf_generalization_bags), never the repository.
"""
from __future__ import annotations

import argparse
import collections
import os
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402

OTHER = 'other'


def _simulate(task: str, seed: int, bag: str, motion: str | None = None) -> float:
    from cf_sim_bridge.record import simulate_to_bag
    from cf_sim_bridge.tasks import load_task
    t0 = time.perf_counter()
    simulate_to_bag(load_task(task), seed, bag, progress=False, overwrite=True, motion=motion)
    Path(bag + '.done').touch()
    return time.perf_counter() - t0


def ensure_bags(specs: list[tuple[str, int]], cache: Path, motion: str | None = None) -> dict:
    """Bag path per (task, seed), simulating the missing ones (two workers); ``motion``:
    the simulator's (None: the task's, programmed)."""
    cache.mkdir(parents=True, exist_ok=True)
    paths = {spec: cache / f'{spec[0]}_{spec[1]}' for spec in specs}
    todo = [s for s in specs if not Path(str(paths[s]) + '.done').exists()]
    if todo:
        with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
            futures = {s: pool.submit(_simulate, s[0], s[1], str(paths[s]), motion)
                       for s in todo}
            for s, f in futures.items():
                print(f'  simulated {s[0]} seed {s[1]} in {f.result():.1f} s', file=sys.stderr)
    return paths


def _latency_us(clf, test, model, n: int = 2000) -> float:
    """Median time of the recognizer's per-sample call over n samples of a test run."""
    X = test.features(model.extractor)[:n]
    times = []
    for x in X:
        t0 = time.perf_counter()
        clf.log_likelihoods_one(x)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def csr(predicted: np.ndarray, truth: np.ndarray, labels) -> float:
    known = np.isin(truth, list(labels))
    return float(np.mean(predicted[known] == truth[known]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--cache', type=Path, default=Path('/tmp/cf_generalization_bags'))
    parser.add_argument('--pairs', type=int, default=8)
    parser.add_argument('--seed-base', default='100',
                        type=lambda text: [int(b) for b in text.split(',')],
                        help='seeds: training base+1.., tests base+11.. (A) and base+21.. (B); '
                             'several bases, comma-separated, pool their pairs')
    parser.add_argument('--motion', choices=('programmed', 'guided'), default=None,
                        help="the simulator's motion (default: the tasks', programmed); use "
                             'a --cache of its own per motion')
    parser.add_argument('--methods', default=None,
                        type=lambda text: [m.strip() for m in text.split(',') if m.strip()],
                        help='only these rows, comma-separated (default: every row); '
                             "'default' is always trained")
    docs.add_docs_argument(parser, 'results')
    args = parser.parse_args()
    printed_out = docs.capture_stdout() if args.docs else None

    from threadpoolctl import threadpool_limits

    from cf_recognition.cli.evaluator import predict_dataset
    from cf_recognition.core.baselines import SGB
    from cf_recognition.io.dataset import load_dataset
    from cf_recognition.training import DEFAULT, GEOMETRY, PAPER, CrossValidation, Fixed, train
    from cf_recognition.training.recipe import GUIDED_POSE_OFFSET_STD_M, RunOffset
    from cf_recognition.training.train import fitted_extractor

    n = args.pairs
    pairs = [(base, p) for base in args.seed_base for p in range(1, n + 1)]
    specs = [spec for base, p in pairs
             for spec in (('A', base + p), ('A', base + 10 + p), ('B', base + 20 + p))]
    paths = ensure_bags(specs, args.cache, args.motion)
    cache: dict = {}

    def dataset(bags):
        key = tuple(bags)
        if key not in cache:
            cache[key] = load_dataset([str(paths[b]) for b in bags])
        return cache[key]

    cv = CrossValidation()
    methods = {
        'default': DEFAULT,
        '--contact-pose-spread 0': DEFAULT.without('contact_poses'),
        '--load-ramp 0': DEFAULT.without('load_ramp'),
        '--wrench-bias-std 0': DEFAULT.without('run_offset'),
        '--cv-folds recordings': DEFAULT.replace(selection=replace(cv, folds='recordings')),
        'default, loglik': DEFAULT.replace(selection=replace(cv, criterion='loglik')),
        'default + tied, spherical': DEFAULT.replace(selection=replace(
            cv, covariance_types=('full', 'tied', 'diag', 'spherical'))),
        '--preset paper': PAPER,
        '--components 1': DEFAULT.replace(selection=Fixed(1)),
        'single-Gaussian Bayes': PAPER.replace(selection=Fixed(1)),
        '--preset geometry': GEOMETRY,
        '--preset geometry --pose-offset-std': GEOMETRY.with_step(
            RunOffset(distance_std=GUIDED_POSE_OFFSET_STD_M)),
    }
    order = ['default', '--contact-pose-spread 0', '--load-ramp 0', '--wrench-bias-std 0',
             '--cv-folds recordings', 'default, loglik',
             'default + tied, spherical', '--preset paper', '--components 1',
             'single-Gaussian Bayes', 'SGB', 'default + hmm', '--preset geometry',
             '--preset geometry --pose-offset-std']
    if args.methods is not None:
        unknown = set(args.methods) - set(order)
        if unknown:
            parser.error(f'unknown --methods {sorted(unknown)}; choose from {order}')
        order = [m for m in order if m == 'default' or m in args.methods]
        methods = {name: recipe for name, recipe in methods.items() if name in order}
    rows = collections.defaultdict(list)       # (method, demos, task) -> [csr]
    by_run = {}                                # (method, demos, task, pair) -> csr
    cv_vs = collections.defaultdict(list)      # (method, demos, task) -> [cv - held-out]
    chosen = collections.defaultdict(collections.Counter)   # (demos, cf) -> Counter
    times = collections.defaultdict(list)      # demos -> [train s incl. reading]
    sk_times = collections.defaultdict(list)
    latency_us = collections.defaultdict(list)  # demos -> per-sample scoring, default model
    for pair in pairs:
        base, p = pair
        demo_sets = {1: [('A', base + p)],
                     3: [('A', base + 1 + (p - 1 + j) % n) for j in range(3)]}
        tests = {'A': ('A', base + 10 + p), 'B': ('B', base + 20 + p)}
        for demos, bags in demo_sets.items():
            for name, recipe in methods.items():
                t0 = time.perf_counter()
                if name == 'default':
                    cache.pop(tuple(bags), None)
                data = dataset(bags)  # read inside the timing for the default
                with warnings.catch_warnings():
                    warnings.simplefilter('ignore')
                    model, _ = train(data, recipe.replace(rejection_quantile=None))
                if name == 'default':
                    times[demos].append(time.perf_counter() - t0)
                clf = model.classifier
                cv = clf.cv_report_
                if name == 'default':
                    latency_us[demos].append(_latency_us(clf, dataset([tests['A']]), model))
                if name == 'default' and cv is not None:
                    for cf, sel in cv['selected'].items():
                        chosen[(demos, cf)][(sel['n_components'], sel['covariance_type'],
                                             sel['reg_covar'], sel['prior_strength'])] += 1
                for task, spec in tests.items():
                    test = dataset([spec])
                    predicted, _ = predict_dataset(model, test)
                    value = csr(predicted, test.labels, clf.labels_)
                    rows[(name, demos, task)].append(value)
                    by_run[(name, demos, task, pair)] = value
                    if cv is not None:
                        cv_vs[(name, demos, task)].append(cv['cv_csr'] - value)
                        nxt = cv.get('next_run')
                        if name in ('default', 'default, loglik') and nxt:
                            cv_vs[(name + ', next_run', demos, task)].append(nxt['csr'] - value)
                    if name == 'default':
                        predicted, _ = predict_dataset(model, test, smoothing='hmm')
                        value = csr(predicted, test.labels, clf.labels_)
                        rows[('default + hmm', demos, task)].append(value)
                        by_run[('default + hmm', demos, task, pair)] = value
                if name == '--preset paper':
                    try:
                        from sklearn.mixture import GaussianMixture as SkGMM
                        X = data.features(model.extractor)
                        Z = (X - clf.feature_mean_) / clf.feature_scale_
                        t1 = time.perf_counter()
                        with threadpool_limits(1, 'blas'):
                            for cf in clf.labels_:
                                SkGMM(3, covariance_type='full', random_state=0).fit(
                                    Z[data.labels == cf])
                        sk_times[demos].append(time.perf_counter() - t1)
                    except ImportError:
                        pass
            if 'SGB' not in order:
                continue
            # SGB on the same features as the default model
            data = dataset(bags)
            fe = fitted_extractor(data)
            sgb = SGB().fit(data.features(fe), data.labels)
            for task, spec in tests.items():
                test = dataset([spec])
                value = csr(sgb.predict(test.features(fe)), test.labels, sgb.labels_)
                rows[('SGB', demos, task)].append(value)
                by_run[('SGB', demos, task, pair)] = value
        print(f'  pair {pairs.index(pair) + 1}/{len(pairs)} done', file=sys.stderr, flush=True)

    print(f'CSR on held-out runs, median / worst over {len(pairs)} pairs (%)')
    print(f'{"train":<48} {"demos":>5}  {"task A":>15}  {"task B":>15}')
    table_rows = []
    for name in order:
        for demos in (1, 3):
            cells = []
            for task in ('A', 'B'):
                v = np.array(rows[(name, demos, task)]) * 100
                cells.append(f'{np.median(v):6.2f} / {v.min():6.2f}')
            print(f'{name:<48} {demos:>5}  {cells[0]:>15}  {cells[1]:>15}')
            table_rows.append([name, demos, *(' / '.join(c.split()[::2]) for c in cells)])
    print()
    if printed_out is not None:
        printed_out.seek(0)
        printed_out.truncate()
    print('3 demos minus 1 demo on the same test run (points), default: '
          + '; '.join(
              f'task {task}: median {np.median(d):+.2f}, worst {d.min():+.2f}'
              for task in ('A', 'B')
              for d in [np.array([by_run[('default', 3, task, pair)]
                                  - by_run[('default', 1, task, pair)]
                                  for pair in pairs]) * 100]))
    print()
    print('cv_csr, and the expected CSR on a repeat (next_run_csr: leave one bag out; with '
          'one bag the training run re-scored with simulated offsets), of train minus the '
          'held-out CSR (points), median [worst |diff|]:')
    for name in ('default', 'default, next_run', 'default, loglik', 'default, loglik, next_run'):
        for demos in (1, 3):
            if not cv_vs[(name, demos, 'A')]:
                continue
            parts = []
            for task in ('A', 'B'):
                d = np.array(cv_vs[(name, demos, task)]) * 100
                parts.append(f'task {task} {np.median(d):+.2f} [{np.abs(d).max():.2f}]')
            print(f'  {name:<26} {demos} demo(s): ' + ', '.join(parts))
    print()
    print('selected per CF by the default (n_components, covariance, reg_covar, prior '
          'strength: times chosen over the pairs):')
    for (demos, cf), counter in sorted(chosen.items()):
        print(f'  {demos} demo(s) {cf:<6} ' + ', '.join(
            f'{k}{t[0]} {r:.0e} {s:g}: {c}' for (k, t, r, s), c in counter.most_common()))
    print()
    for demos in (1, 3):
        line = (f'train time, default with cross-validation, {demos} run(s), bag reading '
                f'included: median {np.median(times[demos]):.2f} s, worst '
                f'{max(times[demos]):.2f} s')
        if sk_times[demos]:
            line += (f'; scikit-learn GaussianMixture fit of the paper\'s model (3 full per CF, '
                     f'no validation): median {np.median(sk_times[demos]):.2f} s')
        print(line)
    for demos in (1, 3):
        print(f'per-sample scoring (log_likelihoods_one, 7 CFs), default model, {demos} '
              f'run(s): median {np.median(latency_us[demos]):.1f} us, worst model '
              f'{max(latency_us[demos]):.1f} us')
    if printed_out is not None:
        name = docs.section_name(
            'study-generalization', None if args.motion in (None, 'programmed') else args.motion,
            None if args.seed_base == [100] else 'seed' + '-'.join(map(str, args.seed_base)),
            None if args.methods is None else 'methods-' + '-'.join(args.methods))
        seeds = ', '.join(f'{b + 1}-{b + 20 + n}' for b in args.seed_base)
        body = (f'CSR on held-out runs, median / worst over {len(pairs)} pairs (%); seed bases '
                f'{",".join(map(str, args.seed_base))} (seeds {seeds}), motion '
                f'{args.motion or "programmed"}.\n\n' +
                docs.markdown_table(['train', 'demos', 'task A', 'task B'], table_rows) + '\n' +
                docs.fenced(printed_out.getvalue()))
        bases = ','.join(map(str, args.seed_base))
        docs.write_section('results', name, 'Held-out runs (`bench/study_generalization.py`, '
                           f'seed bases {bases}, {args.motion or "programmed"})', body)
    return 0


if __name__ == '__main__':
    sys.exit(main())

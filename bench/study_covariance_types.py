#!/usr/bin/env python3
"""Do 'tied' or 'spherical' mixtures generalise better than 'full' and 'diag'? Held-out CSR.

On simulated runs (PyBullet, ``cf_sim_bridge``) this trains the paper's classifier (one joint
12-D mixture per CF, the recipe's structure 'joint') with each covariance type and
1-3 components on training runs of task A, and prints the classification success rate (CSR,
over samples whose ground truth is a trained CF) of every model on held-out runs of task A and
task B: a table per run, then the median and the worst run per model, and the fit time.

Nothing is chosen here: every model is scored on every held-out run, and the held-out runs
are only scored. Seeds are this study's own (41-46), not the ones the docs use (1-7).

    .venv/bin/python bench/study_covariance_types.py [--out DIR] [--reuse]

Bags go to ``--out`` (default: a fresh temporary directory), never into the repository.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402

OTHER = 'other'
TRAIN = [('A', 41), ('A', 42)]
HELD_OUT = [('A', 43), ('A', 44), ('B', 45), ('B', 46)]
COVARIANCE_TYPES = ('full', 'tied', 'diag', 'spherical')
COMPONENTS = (1, 2, 3)


def _simulate(task: str, seed: int, bag: str) -> float:
    """Simulate one run into ``bag``; returns the wall time (s). Runs in a worker process."""
    from cf_sim_bridge.record import simulate_to_bag
    from cf_sim_bridge.tasks import load_task
    t0 = time.perf_counter()
    simulate_to_bag(load_task(task), seed, bag, progress=False)
    return time.perf_counter() - t0


def simulate_runs(runs, out: Path, reuse: bool) -> dict:
    bags = {run: out / f'{run[0]}_seed_{run[1]}' for run in runs}
    todo = [run for run in runs if not (reuse and bags[run].exists())]
    if todo:
        with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
            futures = {run: pool.submit(_simulate, run[0], run[1], str(bags[run]))
                       for run in todo}
            for run, future in futures.items():
                print(f'  simulated {run[0]} seed {run[1]} in {future.result():.1f} s',
                      file=sys.stderr)
    return bags


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, help='directory for the bags (default: temporary)')
    parser.add_argument('--reuse', action='store_true', help='reuse bags already in --out')
    docs.add_docs_argument(parser, 'results')
    args = parser.parse_args(argv)
    printed_out = docs.capture_stdout() if args.docs else None

    from cf_recognition.core.features import FeatureExtractor
    from cf_recognition.core.mixture import ConvergenceWarning
    from cf_recognition.io.dataset import load_dataset
    from cf_recognition.training import PAPER, Fixed, fit_classifier

    out = args.out or Path(tempfile.mkdtemp(prefix='cf_study_cov_'))
    out.mkdir(parents=True, exist_ok=True)
    bags = simulate_runs(TRAIN + HELD_OUT, out, args.reuse)
    train = load_dataset([bags[run] for run in TRAIN], keep_other=True)
    extractor = FeatureExtractor.fitted(train.quaternion)

    def features(d):
        X = extractor.transform(d.wrench, d.position, d.quaternion)
        y = np.asarray(d.labels).astype(str)
        return X, y

    X, y = features(train)
    keep = y != OTHER
    X, y = X[keep], y[keep]
    held_out = {run: features(load_dataset([bags[run]], keep_other=True)) for run in HELD_OUT}
    print(f'# training: task A seeds {[s for _, s in TRAIN]}, {len(y)} samples, CFs '
          f'{sorted(set(y.tolist()))}; held out: {[f"{t} seed {s}" for t, s in HELD_OUT]}')
    print('# CSR = fraction of held-out samples of a trained CF classified as that CF')
    names = [f'{t} seed {s}' for t, s in HELD_OUT]
    print(f'{"model":<14} {"fit_s":>6} ' + ' '.join(f'{n:>10}' for n in names)
          + f' {"median":>7} {"worst":>7}')
    for k in COMPONENTS:
        for covariance_type in COVARIANCE_TYPES:
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter('ignore', ConvergenceWarning)
                clf = fit_classifier(X, y, recipe=PAPER.replace(
                    selection=Fixed(k, covariance_type), rejection_quantile=None))
            fit_s = time.perf_counter() - t0
            csr = []
            for run in HELD_OUT:
                Xh, yh = held_out[run]
                known = np.isin(yh, clf.labels_)
                csr.append(float(np.mean(clf.predict(Xh[known]) == yh[known])))
            print(f'{covariance_type + " k=" + str(k):<14} {fit_s:>6.2f} '
                  + ' '.join(f'{c:>10.4f}' for c in csr)
                  + f' {statistics.median(csr):>7.4f} {min(csr):>7.4f}', flush=True)
    print(f'# bags in {out}', file=sys.stderr)
    if printed_out is not None:
        docs.write_section('results', docs.section_name('study-covariance-types'),
                           'Covariance types (`bench/study_covariance_types.py`)',
                           docs.fenced(printed_out.getvalue()))
    return 0


if __name__ == '__main__':
    sys.exit(main())

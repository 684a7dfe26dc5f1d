#!/usr/bin/env python3
"""Ours vs scikit-learn, side by side in one run: EM-GMM fit time and final log-likelihood,
and the single-sample latency through all CF models.

Fits: 7 classes x N samples each (N in 1k, 10k, 100k) x 12-D x 3 components, each covariance
type ('full', 'tied', 'diag', 'spherical'), same settings for both libraries (tol 1e-3,
reg_covar 1e-6, max_iter 100, n_init 1, k-means initialisation, random_state = class index).
Each class is a random, overlapping 3-component mixture, so EM needs a realistic number of
iterations. Times are the median over repeats of fitting all 7 classes; ours and sklearn's
alternate within each repeat, so both see the same machine load. "LL" is the mean over classes
of the final mean log-likelihood per sample on the training data (score(X)); higher is better.

Latency: one 12-D sample through 7 CFs x 3 components ('full'): ours
``CFClassifier.log_likelihoods_one`` (standardisation folded into one stacked matmul +
logsumexp) vs scikit-learn ``score_samples`` of each of the 7 models, medians over many calls.

Both libraries run with BLAS limited to one thread (threadpoolctl) for fairness: on this
2-core machine OpenBLAS with 2 threads makes this small algebra several times slower.

Usage: bench/bench_gmm.py [--quick] [--repeats R] [--docs]

``--docs`` writes the tables into docs/benchmarks.md (section ``bench-gmm``).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from cf_recognition.core.features import FeatureExtractor
from cf_recognition.core.mixture import ConvergenceWarning, GaussianMixture
from cf_recognition.core.model_io import CFModel
from cf_recognition.core.pipeline import RecognitionPipeline
from cf_recognition.training import PAPER, Fixed, fit_classifier

N_CLASSES = 7
N_FEATURES = 12
N_COMPONENTS = 3


def class_data(n: int, seed: int) -> np.ndarray:
    """n samples (n, 12) of a random overlapping 3-component full-covariance mixture."""
    rng = np.random.default_rng(1000 + seed)
    means = rng.normal(0.0, 0.6, (N_COMPONENTS, N_FEATURES))
    factors = rng.normal(0.0, 1.0, (N_COMPONENTS, N_FEATURES, N_FEATURES)) / np.sqrt(N_FEATURES)
    weights = rng.dirichlet(np.full(N_COMPONENTS, 5.0))
    labels = rng.choice(N_COMPONENTS, size=n, p=weights)
    noise = rng.normal(size=(n, N_FEATURES))
    X = np.einsum('nd,nde->ne', noise, factors[labels] + 0.2 * np.eye(N_FEATURES)) + means[labels]
    # feature scales as in the CF data (N, N m, m, deg)
    return X * np.repeat([10.0, 1.0, 0.01, 5.0], 3)


def fit_all(make, datasets):
    """Fit one mixture per class; returns (seconds, mean final LL, mean n_iter, converged)."""
    t0 = time.perf_counter()
    models = [make(i).fit(X) for i, X in enumerate(datasets)]
    seconds = time.perf_counter() - t0
    ll = float(np.mean([m.score(X) for m, X in zip(models, datasets)]))
    return (seconds, ll, float(np.mean([m.n_iter_ for m in models])),
            sum(bool(m.converged_) for m in models))


def bench_fits(sizes, repeats_for, sk_mixture):
    rows = []
    for covariance_type in ('full', 'tied', 'diag', 'spherical'):
        for n in sizes:
            datasets = [class_data(n, i) for i in range(N_CLASSES)]
            settings = dict(n_components=N_COMPONENTS, covariance_type=covariance_type,
                            tol=1e-3, reg_covar=1e-6, max_iter=100, n_init=1,
                            init_params='kmeans')
            ours_t, sk_t = [], []
            for _ in range(repeats_for(n)):
                ours = fit_all(lambda i: GaussianMixture(random_state=i, **settings), datasets)
                theirs = fit_all(lambda i: sk_mixture.GaussianMixture(random_state=i, **settings),
                                 datasets)
                ours_t.append(ours[0])
                sk_t.append(theirs[0])
            rows.append((covariance_type, n, statistics.median(ours_t), statistics.median(sk_t),
                         ours[1], theirs[1], ours[2], theirs[2], ours[3], theirs[3],
                         len(ours_t)))
            print_fit_row(rows[-1])
    return rows


def print_fit_header():
    print(f'{"cov":9} {"N/class":>8} {"ours_s":>9} {"sklearn_s":>9} {"ratio":>6}  '
          f'{"ours_LL":>11} {"sklearn_LL":>11} {"dLL":>9}  {"iter o/s":>11} {"conv o/s":>8} '
          f'{"reps":>4}')


def print_fit_row(r):
    cov, n, ot, st, oll, sll, oit, sit, oc, sc, reps = r
    print(f'{cov:9} {n:>8} {ot:>9.4f} {st:>9.4f} {ot / st:>6.2f}  {oll:>11.5f} {sll:>11.5f} '
          f'{oll - sll:>+9.5f}  {oit:>5.1f}/{sit:<5.1f} {oc:>3}/{sc:<4} {reps:>4}', flush=True)


def median_call_us(fn, calls: int) -> float:
    for _ in range(min(200, calls)):
        fn()
    times = []
    perf = time.perf_counter
    for _ in range(calls):
        t0 = perf()
        fn()
        times.append(perf() - t0)
    return statistics.median(times) * 1e6


def bench_latency(calls: int, sk_mixture):
    rng = np.random.default_rng(0)
    X = np.vstack([class_data(3000, i) for i in range(N_CLASSES)])
    labels = np.repeat([f'cf{i}' for i in range(N_CLASSES)], 3000)
    results = {}
    for structure in ('joint', 'per_signal'):
        clf = fit_classifier(X, labels, recipe=PAPER.replace(
            structure=structure, selection=Fixed(N_COMPONENTS), rejection_quantile=None))
        x = X[rng.integers(X.shape[0])].copy()
        results[structure] = median_call_us(lambda: clf.log_likelihoods_one(x), calls)
        if structure == 'joint':
            joint, x_joint = clf, x
    # sklearn: the same 7 fitted mixtures (our parameters copied in), one score_samples each.
    sk_models = []
    for m in joint.mixtures_:
        s = sk_mixture.GaussianMixture(N_COMPONENTS, covariance_type='full')
        s.weights_, s.means_, s.covariances_ = m.weights_, m.means_, m.covariances_
        s.precisions_cholesky_ = m.precisions_cholesky_
        s.precisions_ = m.precisions_
        s.converged_, s.n_iter_, s.lower_bound_ = True, m.n_iter_, m.lower_bound_
        s.n_features_in_ = N_FEATURES
        sk_models.append(s)
    scale, shift = joint.feature_scale_, joint.feature_mean_
    log_jac = float(np.sum(np.log(scale)))

    def sklearn_one():
        z = ((x_joint - shift) / scale)[None, :]
        return [s.score_samples(z)[0] - log_jac for s in sk_models]

    agree = float(np.max(np.abs(np.array(sklearn_one()) - joint.log_likelihoods_one(x_joint))))
    sk_us = median_call_us(sklearn_one, max(200, calls // 20))
    return results, sk_us, agree


def bench_pipeline(calls: int) -> dict[str, float]:
    """One raw paired sample through the recognizer's path: features, scores, decision.

    A 7-CF joint/full model fitted on raw wrench/pose samples (tool pointing down, per-CF
    offsets); the floor is the two core calls the pipeline wraps.
    """
    rng = np.random.default_rng(1)
    n = 2000
    wrench, position, quaternion, labels = [], [], [], []
    for k in range(N_CLASSES):
        wrench.append(rng.normal(loc=[k, -k, -3.0 * k, 0.1 * k, 0.0, 0.05 * k], size=(n, 6)))
        position.append(rng.normal(loc=[0.7, 0.4, 0.3 - 0.01 * k], scale=0.003, size=(n, 3)))
        q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) + rng.normal(scale=0.02, size=(n, 4))
        quaternion.append(q / np.linalg.norm(q, axis=1, keepdims=True))
        labels += [f'cf{k}'] * n
    wrench, position, quaternion = np.vstack(wrench), np.vstack(position), np.vstack(quaternion)
    extractor = FeatureExtractor.fitted(quaternion)
    clf = fit_classifier(extractor.transform(wrench, position, quaternion), np.array(labels),
                         recipe=PAPER.replace(selection=Fixed(N_COMPONENTS),
                                              rejection_quantile=None))
    model = CFModel(classifier=clf, extractor=extractor)
    i = int(rng.integers(len(labels)))
    w, p, q = wrench[i].copy(), position[i].copy(), quaternion[i].copy()
    out = {'floor': median_call_us(
        lambda: clf.log_likelihoods_one(extractor.transform_one(w, p, q)), calls)}
    for smoothing in ('none', 'hmm'):
        pipeline = RecognitionPipeline(model, smoothing=smoothing, dwell_time_s=2.0)
        stamp = [0]

        def step(pipeline=pipeline, stamp=stamp):
            stamp[0] += 10_000_000  # 100 Hz stamps
            return pipeline.step(stamp[0], w, p, q)
        out[smoothing] = median_call_us(step, calls)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true',
                        help='N in 1k, 10k only, fewer repeats and calls (about 20 s)')
    parser.add_argument('--docs', action='store_true',
                        help="write the tables into docs/benchmarks.md (section 'bench-gmm')")
    parser.add_argument('--repeats', type=int, default=None,
                        help='repeats per fit row (default 5 for N <= 10k, 3 for 100k; '
                             'quick: 3)')
    args = parser.parse_args(argv)
    try:
        from sklearn import __version__ as sk_version
        from sklearn import mixture as sk_mixture
    except ImportError:
        print('scikit-learn is needed for the comparison: pip install -e ".[bench]"',
              file=sys.stderr)
        return 2
    warnings.simplefilter('ignore', ConvergenceWarning)
    warnings.filterwarnings('ignore', message='.*did not converge.*')
    sizes = (1000, 10000) if args.quick else (1000, 10000, 100000)

    def repeats_for(n):
        if args.repeats:
            return args.repeats
        return 3 if args.quick or n >= 100000 else 5

    calls = 3000 if args.quick else 20000
    import numpy
    print(f'# EM-GMM: cf_recognition.core.mixture vs scikit-learn {sk_version} '
          f'(numpy {numpy.__version__})')
    print(f'# {N_CLASSES} classes x N samples x {N_FEATURES}-D x {N_COMPONENTS} components; '
          'times = median over repeats of fitting all 7 classes')
    with threadpool_limits(limits=1):
        blas = ', '.join(f'{i["internal_api"]}:{i["num_threads"]}' for i in threadpool_info())
        print(f'# BLAS/OpenMP limited to 1 thread for BOTH libraries (threadpoolctl): {blas}')
        print_fit_header()
        fit_rows = bench_fits(sizes, repeats_for, sk_mixture)
        print()
        print('# single-sample latency, 7 CFs x 3 components, 12-D (median per call)')
        ours, sk_us, agree = bench_latency(calls, sk_mixture)
        print(f'{"ours joint/full (log_likelihoods_one)":44} {ours["joint"]:8.1f} us')
        print(f'{"ours per_signal (log_likelihoods_one)":44} {ours["per_signal"]:8.1f} us')
        print(f'{"sklearn score_samples x 7 models":44} {sk_us:8.1f} us   '
              f'ratio ours/sklearn {ours["joint"] / sk_us:.3f}')
        print(f'# same mixtures, both paths agree to {agree:.1e} (log-likelihood)')
        print()
        print('# one raw paired sample, the recognizer node\'s path (median per call)')
        steps = bench_pipeline(calls)
        print(f'{"transform_one + log_likelihoods_one":44} {steps["floor"]:8.1f} us')
        for smoothing in ('none', 'hmm'):
            print(f'{"RecognitionPipeline.step, smoothing=" + smoothing:44} '
                  f'{steps[smoothing]:8.1f} us   ratio to the two calls '
                  f'{steps[smoothing] / steps["floor"]:.2f}')
    if args.docs:
        write_docs(sk_version, blas, fit_rows, ours, sk_us, agree, steps)
    return 0


def write_docs(sk_version, blas, fit_rows, ours, sk_us, agree, steps) -> None:
    from results_page import markdown_table, write_section
    fits = markdown_table(
        ['covariance', 'N per class', 'ours s', 'scikit-learn s', 'ratio', 'ours LL',
         'scikit-learn LL', 'iterations ours / sklearn', 'repeats'],
        [[cov, n, f'{ot:.4f}', f'{st:.4f}', f'{ot / st:.2f}', f'{oll:.5f}', f'{sll:.5f}',
          f'{oit:.1f} / {sit:.1f}', reps]
         for cov, n, ot, st, oll, sll, oit, sit, _oc, _sc, reps in fit_rows])
    latency = markdown_table(
        ['single sample, 7 CFs x 3 components, 12-D', 'median us'],
        [['ours, joint/full (log_likelihoods_one)', f'{ours["joint"]:.1f}'],
         ['ours, per_signal (log_likelihoods_one)', f'{ours["per_signal"]:.1f}'],
         [f'scikit-learn {sk_version} score_samples x 7 models', f'{sk_us:.1f}'],
         ['transform_one + log_likelihoods_one (the node\'s path)', f'{steps["floor"]:.1f}'],
         ['RecognitionPipeline.step, smoothing none', f'{steps["none"]:.1f}'],
         ['RecognitionPipeline.step, smoothing hmm', f'{steps["hmm"]:.1f}']])
    body = (f'EM fits of 7 classes (median over repeats, both libraries with BLAS at one thread: '
            f'{blas}); LL is the mean final log-likelihood per sample.\n\n{fits}\n'
            f'Ratio ours / scikit-learn for one sample: {ours["joint"] / sk_us:.3f}; the two '
            f'paths agree to {agree:.1e} in log-likelihood.\n\n{latency}')
    path = write_section('benchmarks', 'bench-gmm',
                         'Scoring and fitting against scikit-learn (`bench/bench_gmm.py`)', body)
    print(f'# wrote {path}')


if __name__ == '__main__':
    sys.exit(main())

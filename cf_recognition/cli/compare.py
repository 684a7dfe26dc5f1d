"""``cf-recognition compare``: the paper's Tables 1 and 2, EM-GMM and its rivals on the same data.

Every method is trained on the same samples of ``--train`` (read once with
:func:`cf_recognition.io.dataset.load_dataset`, features from the extractor ``train`` fits,
``training.train.fitted_extractor``) and scored on ``--test`` (the paper's second run of task
A) and, optionally, on ``--test-b`` (task B, with models trained on task A only: the paper's
sequence-independence test, Figures 6-7).

* CSR (classification success rate) = share of test samples whose predicted CF equals the
  ground truth, over the samples of CFs the methods were trained on (as ``cf-recognition
  evaluate`` counts it); ``other`` samples are dropped by the reader as in training, and test
  samples of a CF the training data lacks are left out and named in the output.
* The 'EM-GMM' row is the classifier of the recipe ``train`` uses (``training.DEFAULT``), so
  its CSR is what ``train`` + ``evaluate`` give on the same bags.
* Training time = wall time of ``fit(X, labels)`` on the extracted features (reading and
  feature extraction excluded, the same for every method), BLAS limited to one thread.

The paper's own figures (Intel i5-2540, C++) are printed beside ours; single-Gaussian Bayes
(Eq. 8) and the product-t-norm CFC have no paper figure. A method that fails (scikit-learn
missing for SGB, a singular fit, ...) is reported in its row; the others still run.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cf_recognition.cli.argtypes import nonnegative_float
from cf_recognition.cli.inputs import overlap_warnings, print_warnings
from cf_recognition.core.blas import one_blas_thread
from cf_recognition.core.decision import classification_success_rate
from cf_recognition.errors import CFRecognitionError
from cf_recognition.training.recipe import DEFAULT, PAPER, CrossValidation, Fixed, Recipe
from cf_recognition.training.train import NOMINAL_SAMPLE_RATE_HZ

HELP = ('train EM-GMM and the paper\'s baselines (GS-FCA, SGB, CFC, single-Gaussian Bayes) on '
        'the same bags and print Table 1 (CSR) and Table 2 (training time) beside the paper\'s')

#: the paper's Table 1 (CSR, fraction) and Table 2 (training time, s), task A
PAPER_FIGURES: dict[str, tuple[float | None, float | None]] = {
    'EM-GMM': (None, None),
    'EM-GMM (paper)': (0.951, 55.384),
    'GS-FCA': (0.924, 692.758),
    'SGB': (0.812, 270.088),
    'CFC': (0.385, 0.003),
    'CFC (product)': (None, None),
    'Gaussian Bayes': (None, None),
}

#: what a method's fit or predict may raise that is reported in its row instead of aborting
METHOD_ERRORS = (CFRecognitionError, np.linalg.LinAlgError, ValueError)


@dataclass
class MethodResult:
    """One row of the comparison; ``csr``/``csr_b`` are fractions, None when not measured."""

    method: str
    csr: float | None = None
    csr_b: float | None = None
    train_s: float | None = None
    paper_csr: float | None = None
    paper_train_s: float | None = None
    error: str | None = None


def em_recipe(recipe: Recipe, n_components: int | str = 'auto',
              reg_covar: float | None = None) -> Recipe:
    """The recipe of the 'EM-GMM' row: ``recipe`` with ``--components`` and ``--reg-covar``
    (None: the recipe's own), without rejection thresholds (the tables do not reject)."""
    recipe = recipe.replace(rejection_quantile=None)
    if n_components != 'auto':
        recipe = recipe.replace(selection=Fixed(int(n_components), 'full'))
    if reg_covar is not None:
        recipe = recipe.replace(reg_covar=float(reg_covar))
        if isinstance(recipe.selection, CrossValidation):
            recipe = recipe.replace(selection=dataclasses.replace(
                recipe.selection, reg_covars=(float(reg_covar),)))
    return recipe


def method_factories(recipe: Recipe = DEFAULT, n_components: int | str = 'auto',
                     reg_covar: float | None = None,
                     sample_rate_hz: float = NOMINAL_SAMPLE_RATE_HZ
                     ) -> dict[str, Callable[[], object]]:
    """Method name -> zero-argument constructor of an unfitted classifier, in table order.

    'EM-GMM' is the classifier ``recipe`` fits (default :data:`~cf_recognition.training.DEFAULT`,
    what ``cf-recognition train`` builds) with ``n_components`` and ``reg_covar`` in place of
    its own (:func:`em_recipe`), 'EM-GMM (paper)' the paper's model
    (:data:`~cf_recognition.training.PAPER`, ``train --preset paper``), whose figures the
    paper's columns hold. ``sample_rate_hz``: the training data's (the recipe's times in
    samples).
    ``reg_covar`` (standardised units) is the variance floor of every density-based method
    (EM-GMM, CFC, Gaussian Bayes); None keeps each one's default (1e-6).
    """
    from cf_recognition.core.baselines import CFC, GSFCA, SGB, GaussianBayes
    from cf_recognition.training.train import RecipeEstimator
    reg = {} if reg_covar is None else {'reg_covar': float(reg_covar)}
    em = em_recipe(recipe, n_components, reg_covar)
    paper = PAPER.replace(rejection_quantile=None, seed=recipe.seed, **reg)
    return {
        'EM-GMM': lambda: RecipeEstimator(em, sample_rate_hz),
        'EM-GMM (paper)': lambda: RecipeEstimator(paper, sample_rate_hz),
        'GS-FCA': GSFCA,
        'SGB': SGB,
        'CFC': lambda: CFC(t_norm='min', **reg),
        'CFC (product)': lambda: CFC(t_norm='product', **reg),
        'Gaussian Bayes': lambda: GaussianBayes(**reg),
    }


def compare_methods(X: np.ndarray, labels: np.ndarray, tests: dict[str, tuple[np.ndarray,
                    np.ndarray]], factories: dict[str, Callable[[], object]],
                    groups: np.ndarray | None = None) -> list[MethodResult]:
    """Fit each method on (X, labels), time the fit, and score it on every test set.

    Args:
        X, labels: training features (n, n_features) and CF labels (n,).
        tests: ``{'csr': (X_test, labels_test), 'csr_b': (...)}`` — the keys name the
            MethodResult field that receives each CSR.
        factories: from :func:`method_factories` (or any subset of it).
        groups: (n,) training bag of each sample, for the cross-validation of a validated
            EM-GMM (whose fit time includes it).
    """
    from cf_recognition.training.train import RecipeEstimator
    results = []
    with one_blas_thread():
        for name, make in factories.items():
            paper_csr, paper_s = PAPER_FIGURES.get(name, (None, None))
            row = MethodResult(name, paper_csr=paper_csr, paper_train_s=paper_s)
            try:
                clf = make()
                start = time.perf_counter()
                if isinstance(clf, RecipeEstimator):
                    clf.fit(X, labels, groups=groups)
                else:
                    clf.fit(X, labels)
                row.train_s = time.perf_counter() - start
                for field, (X_test, labels_test) in tests.items():
                    setattr(row, field, classification_success_rate(
                        clf.predict(X_test), labels_test, clf.labels_))
            except METHOD_ERRORS as err:
                row.error = f'{type(err).__name__}: {err}'
            results.append(row)
    return results


def _fmt(value: float | None, spec: str, scale: float = 1.0) -> str:
    if value is None:
        return '-'
    return format(value * scale, spec)


def format_tables(results: Sequence[MethodResult], has_test_b: bool) -> str:
    """The paper's Table 1 (CSR, %) and Table 2 (training time, s) side by side, as text."""
    name_w = max(len('method'), *(len(r.method) for r in results))
    head2 = (f'{"method":<{name_w}}  {"test":>8}  {"paper":>7}  {"test-b":>8}'
             f'    {"ours":>9}  {"paper":>9}')
    head1 = f'{"":{name_w}}  {"Table 1: CSR (%)":<27}    Table 2: training time (s)'
    lines = [head1, head2, '-' * len(head2)]
    for r in results:
        if r.error is not None:
            ours_a = ours_b = ours_t = 'failed'
        else:
            ours_a = _fmt(r.csr, '.2f', 100)
            ours_b = _fmt(r.csr_b, '.2f', 100) if has_test_b else '-'
            ours_t = _fmt(r.train_s, '.3f')
        lines.append(f'{r.method:<{name_w}}  {ours_a:>8}  {_fmt(r.paper_csr, ".1f", 100):>7}  '
                     f'{ours_b:>8}    {ours_t:>9}  {_fmt(r.paper_train_s, ".3f"):>9}')
    lines += ["EM-GMM: train's default (per CF validated across the training bags); "
              'EM-GMM (paper): 3 full components per CF, fixed (train --preset paper)',
              'test: the --test bags (paper: a second run of task A)',
              'test-b: the --test-b bags, models trained on --train only (paper: task B, the '
              'sequence-independence test)',
              'paper: KUKA LWR data, Intel i5-2540 2.6 GHz, C++; ours: this machine, fit time '
              'only (features precomputed), 1 BLAS thread']
    for r in results:
        if r.error is not None:
            lines.append(f'{r.method} failed: {r.error}')
    return '\n'.join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--train', nargs='+', required=True, metavar='BAG',
                        help='bags to train every method on (e.g. a task A run)')
    parser.add_argument('--test', nargs='+', required=True, metavar='BAG',
                        help='bags to measure CSR on (e.g. a second task A run)')
    parser.add_argument('--test-b', nargs='+', metavar='BAG', default=None,
                        help='bags of another task sequence (task B): CSR of the models trained '
                             'on --train only (the sequence-independence test)')
    parser.add_argument('--components', type=_components, default='auto', metavar='N|auto',
                        help="Gaussian components per CF of the 'EM-GMM' row (default 'auto': "
                             "train's default, chosen per CF by cross-validation); the "
                             "'EM-GMM (paper)' row is always the paper's 3 full components")
    parser.add_argument('--reg-covar', type=nonnegative_float, default=None, metavar='VAR',
                        help='variance floor (standardised units) of EM-GMM, CFC and Gaussian '
                             'Bayes alike (default: their default, 1e-6)')
    parser.add_argument('--json', action='store_true',
                        help='print one JSON object: {method: {csr, csr_b, train_s, paper_csr, '
                             'paper_train_s, error}} (CSRs as fractions)')
    parser.add_argument('--docs', type=Path, default=None, metavar='PAGE',
                        help='also write the tables into a section of the Markdown page PAGE '
                             '(e.g. docs/results.md), named after the bags, with the commit, '
                             'date, machine and this command')


def _components(text: str) -> int | str:
    if text == 'auto':
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither an integer nor 'auto'") from None


def _unknown_labels(labels: np.ndarray, known: Sequence[str]) -> dict[str, int]:
    names, counts = np.unique(labels, return_counts=True)
    known = set(known)
    return {str(n): int(c) for n, c in zip(names, counts) if n not in known}


def run(args: argparse.Namespace) -> int:
    from cf_recognition.io.dataset import load_dataset
    from cf_recognition.training.train import estimate_sample_rate_hz, fitted_extractor

    progress = sys.stderr.isatty() and not args.json
    overlaps = overlap_warnings(
        [('training', args.train), ('test', args.test), ('test-b', args.test_b or [])],
        [('training', 'test'), ('training', 'test-b')])
    print_warnings(overlaps)
    train = load_dataset(args.train, progress=progress)
    recipe = DEFAULT
    # the features ``train`` fits on, for every method alike
    extractor = fitted_extractor(train, recipe.features.pose_frame)
    rate = estimate_sample_rate_hz(train.stamps_ns, train.source) or NOMINAL_SAMPLE_RATE_HZ

    def features(dataset):
        return dataset.features(extractor)

    tests = {}
    test = load_dataset(args.test, progress=progress)
    tests['csr'] = (features(test), test.labels)
    if args.test_b:
        test_b = load_dataset(args.test_b, progress=progress)
        tests['csr_b'] = (features(test_b), test_b.labels)
    X = features(train)
    train_labels = sorted(set(train.labels.tolist()))
    factories = method_factories(recipe, args.components, args.reg_covar, rate)
    results = compare_methods(X, train.labels, tests, factories, groups=train.source)

    if args.json:
        print(json.dumps({r.method: {k: v for k, v in asdict(r).items() if k != 'method'}
                          for r in results}, indent=2))
        return 0
    counts = ', '.join(f'{k} {v}' for k, v in sorted(train.label_counts().items()))
    print(f'train: {len(train)} samples from {len(args.train)} bag(s) ({counts})')
    print(f'test: {len(test)} samples' + (f'; test-b: {len(test_b)} samples' if args.test_b
                                          else ''))
    for name, (_, labels) in tests.items():
        unknown = _unknown_labels(labels, train_labels)
        if unknown:
            print(f'note: {"test-b" if name == "csr_b" else "test"} holds CFs the training data '
                  f'lacks, left out of its CSR: {unknown}')
    print()
    print(format_tables(results, bool(args.test_b)))
    print_warnings(overlaps, sys.stdout)
    if args.docs is not None:
        write_docs(args, results, len(train))
    return 0


def write_docs(args: argparse.Namespace, results: Sequence[MethodResult], n_train: int) -> None:
    """``format_tables``' figures as a Markdown section of the page ``args.docs``."""
    from cf_recognition.cli.docs_page import (
        cli_command,
        markdown_table,
        section_name,
        write_page_section,
    )

    def names(bags: Sequence[str] | None) -> list[str]:
        return [Path(b).name for b in bags or []]

    has_b = bool(args.test_b)
    rows = [[r.method,
             'failed' if r.error else _fmt(r.csr, '.2f', 100),
             ('failed' if r.error else _fmt(r.csr_b, '.2f', 100)) if has_b else '-',
             _fmt(r.paper_csr, '.1f', 100),
             'failed' if r.error else _fmt(r.train_s, '.3f'),
             _fmt(r.paper_train_s, '.3f')] for r in results]
    table = markdown_table(['method', 'CSR test %', 'CSR test-b %', 'paper CSR %',
                            'train s', 'paper train s'], rows)
    body = (f"Trained on {', '.join(names(args.train))} ({n_train} samples); test "
            f"{', '.join(names(args.test))}" +
            (f"; test-b {', '.join(names(args.test_b))}" if has_b else '') + '.\n\n' + table +
            "\nEM-GMM: train's default; EM-GMM (paper): 3 full components per CF, fixed. "
            'Training time: fit only (features precomputed), 1 BLAS thread; the paper\'s on its '
            'own machine, in C++.\n' +
            ''.join(f'\n{r.method} failed: {r.error}\n' for r in results if r.error))
    name = section_name('compare', 'train', *names(args.train), 'test', *names(args.test),
                        *(['test-b', *names(args.test_b)] if has_b else []))
    title = f"One pair: the paper's Table 1 (`cf-recognition compare`, {n_bags(args.train)})"
    path = write_page_section(args.docs, name, title, body, cli_command(args))
    print(f'wrote section {name} of {path}', file=sys.stderr)


def n_bags(bags: Sequence[str]) -> str:
    return f'{len(bags)} training bag' + ('s' if len(bags) != 1 else '')

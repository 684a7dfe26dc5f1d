"""Rejection measured at training: the per-CF log-likelihood thresholds and the switch hold
(docs/architecture.md, "The decision"; docs/training.md, "Unknown-CF rejection").

A CF's threshold is the recipe's ``rejection_quantile`` of log p(x | CF) over its training
samples. A mixture fits its training run's path tightly, and the next run differs from it by
the run-to-run wrench offset the recipe states (its RunOffset step): with one, the samples are
scored as a repeat would show them, each recording's samples of a CF moved by one drawn offset
(:func:`run_offset_copies`, also the one-recording next-run estimate's), and the quantile is
taken over those scores. The switch hold is measured on the training fit as it decides
(``CFClassifier.measure_switch_hold``).
"""
from __future__ import annotations

from collections.abc import Iterator

import numpy as np

__all__ = ['run_offset_copies', 'set_rejection', 'THRESHOLD_DRAWS']

#: offset draws of the rejection thresholds
THRESHOLD_DRAWS = 16


def run_offset_copies(X, labels, groups, cf_labels, wrench_std, wrench_columns, rng,
                      draws: int) -> Iterator[np.ndarray]:
    """``draws`` copies of X (n, d), each recording's samples of each CF moved by one offset
    ~ N(0, 2 s**2 / K) on the wrench columns (K: the recordings holding the CF; the training
    samples already carry their own offset, so the next run's differs by twice its variance
    over K). labels, groups : (n,) (groups None: one recording); cf_labels : the CFs;
    wrench_std : per wrench column s; rng : a numpy Generator, drawn from in order."""
    X = np.asarray(X, dtype=np.float64)
    truth = np.asarray(labels).astype(str)
    names = np.asarray(cf_labels)
    std = np.zeros(X.shape[1])
    std[list(wrench_columns)] = wrench_std[:len(wrench_columns)]
    rec = np.zeros(truth.shape[0], dtype=np.int64) if groups is None else \
        np.unique(np.asarray(groups), return_inverse=True)[1].ravel()
    cell = rec * len(names) + np.searchsorted(names, truth)
    cells, where = np.unique(cell, return_inverse=True)
    k_of_cf = np.array([max(1, np.unique(rec[truth == cf]).size) for cf in names])
    scale = std[None, :] * np.sqrt(2.0 / k_of_cf[cells % len(names)])[:, None]
    for _ in range(draws):
        yield X + (rng.standard_normal((cells.size, X.shape[1])) * scale)[where]


def set_rejection(classifier, X, labels, groups, train_ll, recipe, blocks: dict) -> None:
    """Set ``classifier``'s rejection thresholds (at ``recipe.rejection_quantile``) and switch
    hold from its training samples X (n, d) (rows in time order per recording), labels and
    groups (n,), and their scores ``train_ll`` (n, n_cf)."""
    quantile = recipe.rejection_quantile
    names = classifier.labels_
    truth = np.asarray(labels).astype(str)
    offset = recipe.step('run_offset')
    scored = [(train_ll, truth)]
    if offset is not None and any(offset.wrench_std):
        rng = np.random.default_rng([int(recipe.seed), 2])
        scored = [(classifier.log_likelihoods(copy), truth) for copy in run_offset_copies(
            X, truth, groups, names, offset.wrench_std, blocks['wrench'], rng,
            THRESHOLD_DRAWS)]
    ll = np.vstack([s for s, _ in scored])
    cfs = np.concatenate([t for _, t in scored])
    classifier.rejection_quantile_ = quantile
    classifier.rejection_thresholds_ = np.array(
        [np.quantile(ll[cfs == cf, i], quantile) for i, cf in enumerate(names)])
    classifier.measure_switch_hold(train_ll, truth, groups)

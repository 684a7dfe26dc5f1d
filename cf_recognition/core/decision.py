"""The decision: per-CF log-likelihoods, priors and rejection thresholds -> one CF per sample.

One rule for every consumer (the node's pipeline, ``evaluate``, ``CFClassifier.predict``, the
cross-validation and the training estimates), so an offline figure is what the node does
live (docs/architecture.md, "The decision"):

- the winner is the CF of the highest log posterior (log-likelihood + log prior, or the
  smoothing filter's posterior when one is given);
- a sample no CF gives any likelihood (log p = -inf for every CF: finite inputs far from every
  model) is :data:`~cf_recognition.names.UNKNOWN`: naming a CF for it would be a guess;
- with rejection thresholds, a sample below every CF's threshold is unknown too.

The CSR (classification success rate, the paper's metric) of decided samples is here as well.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ['decide', 'below_thresholds', 'classification_success_rate']


def below_thresholds(log_likelihoods: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """True where a sample is below every CF's rejection threshold.

    log_likelihoods : (n, n_cf), thresholds : (n_cf,) -> bool (n,).
    """
    return np.all(np.atleast_2d(log_likelihoods) < thresholds, axis=1)


def decide(log_likelihoods, log_priors, thresholds=None, log_posterior=None) -> np.ndarray:
    """The decided column per sample: (n,) int in 0..n_cf, n_cf meaning unknown.

    log_likelihoods : (n, n_cf) log p(x | CF); log_priors : (n_cf,); thresholds : (n_cf,) or
    None (no rejection); log_posterior : (n, n_cf) to take the winner from instead of
    log_likelihoods + log_priors (a smoothing filter's).
    """
    ll = np.atleast_2d(np.asarray(log_likelihoods, dtype=np.float64))
    post = ll + np.asarray(log_priors, dtype=np.float64) if log_posterior is None else \
        np.atleast_2d(np.asarray(log_posterior, dtype=np.float64))
    if ll.shape[0] == 0:
        return np.zeros(0, dtype=np.intp)
    unknown = np.all(ll == -np.inf, axis=1)
    if thresholds is not None:
        unknown |= below_thresholds(ll, thresholds)
    return np.where(unknown, ll.shape[1], np.argmax(post, axis=1))


def classification_success_rate(predicted, truth, labels: Sequence[str]) -> float | None:
    """Share of ``predicted == truth`` (both (n,) str) over the samples whose truth is one of
    ``labels`` (the model's CFs); None when there is none."""
    truth = np.asarray(truth)
    scored = np.isin(truth, list(labels))
    if not np.any(scored):
        return None
    return float(np.mean(np.asarray(predicted)[scored] == truth[scored]))

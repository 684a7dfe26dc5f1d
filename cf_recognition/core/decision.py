"""The decision: per-CF log-likelihoods, priors and rejection thresholds -> one CF per sample.

One rule for every consumer (the node's pipeline, ``evaluate``, ``CFClassifier.predict``, the
cross-validation and the training estimates), so an offline figure is what the node does
live (docs/architecture.md, "The decision"):

- the winner is the CF of the highest log posterior (log-likelihood + log prior, or the
  smoothing filter's posterior when one is given);
- a sample no CF gives any likelihood (log p = -inf for every CF: finite inputs far from every
  model) is :data:`~cf_recognition.names.UNKNOWN`: naming a CF for it would be a guess;
- with rejection thresholds, a sample below every CF's threshold is unknown too.

With rejection there is a second, causal rule over time, the switch hold (docs/architecture.md,
"The decision"): the first ``hold`` samples after the winner changed are unknown. At a change
of CF the recognizer and the labels disagree about where one CF ends and the next begins (the
contact's onset or release while the force ramps), and the first samples of a new winner are
where a confident wrong CF sits. ``hold`` is measured on the training data
(:func:`switch_hold_samples`): the fewest samples after a switch that cover ``coverage`` of the
training fit's own disagreements right after its switches. :func:`held_after_switch` (a whole
recording) and :class:`SwitchHold` (one sample at a time, the node's) are the same rule. It
needs the samples in time order, so the pipeline applies it; ``CFClassifier.predict``, on rows
in any order, applies the thresholds only.

The CSR (classification success rate, the paper's metric) of decided samples is here as well.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ['decide', 'below_thresholds', 'classification_success_rate', 'winners',
           'held_after_switch', 'switch_hold_samples', 'SwitchHold', 'DEFAULT_HOLD_COVERAGE',
           'MAX_HOLD_SAMPLES']

#: the share of the training fit's disagreements after a switch that the hold covers
DEFAULT_HOLD_COVERAGE = 0.9
#: the longest hold a model may state (samples)
MAX_HOLD_SAMPLES = 1000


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


def winners(log_posterior) -> np.ndarray:
    """The CF of the highest log posterior per sample (n, n_cf) -> (n,) int, -1 where every CF
    is -inf (no winner: such a sample neither starts nor ends a run of one winner)."""
    post = np.atleast_2d(np.asarray(log_posterior, dtype=np.float64))
    if post.shape[0] == 0:
        return np.zeros(0, dtype=np.intp)
    return np.where(np.all(post == -np.inf, axis=1), -1, np.argmax(post, axis=1))


def _starts(n: int, segments) -> np.ndarray:
    """(n,) bool, True at the first sample of each segment (``segments`` (n,) labels of the
    runs the rule restarts for, e.g. the recording; None: one)."""
    start = np.zeros(n, dtype=bool)
    if n:
        start[0] = True
    if segments is not None and n > 1:
        segments = np.asarray(segments)
        start[1:] = segments[1:] != segments[:-1]
    return start


def held_after_switch(winner, hold: int, segments=None) -> np.ndarray:
    """True for the first ``hold`` samples after the winner changed. (n,) bool.

    winner : (n,) int per sample (:func:`winners`; -1, no winner, keeps the last one);
    hold : samples (0: nothing held); segments : (n,) the run of each sample (the recording,
    or a restart within it), contiguous: the first sample of a segment has no previous winner
    and is never held. The samples are counted as they arrive, as :class:`SwitchHold` does.
    """
    winner = np.asarray(winner, dtype=np.intp)
    n = winner.shape[0]
    if hold <= 0 or n == 0:
        return np.zeros(n, dtype=bool)
    start = _starts(n, segments)
    index = np.arange(n)
    # the last winner known at each sample (no winner carries the last one), per segment
    seen = np.where((winner >= 0) | start, index, 0)
    np.maximum.accumulate(seen, out=seen)
    last = winner[seen]
    previous = np.empty(n, dtype=np.intp)
    previous[0] = -1
    previous[1:] = last[:-1]
    switch = (last >= 0) & (previous >= 0) & (last != previous) & ~start
    # the last event (a switch, or a segment's start, which resets the count) per sample
    event = np.maximum.accumulate(np.where(switch | start, index, 0))
    return switch[event] & (index - event < hold)


class SwitchHold:
    """:func:`held_after_switch` one sample at a time (the node's hot path).

    ``update(winner)`` with the sample's winner (int, -1 for none) returns True while the
    sample is within ``hold`` samples of the last switch; ``reset()`` starts a new segment.
    """

    __slots__ = ('hold', '_last', '_since')

    def __init__(self, hold: int) -> None:
        self.hold = int(hold)
        self._last = -1
        self._since = self.hold

    def reset(self) -> None:
        self._last = -1
        self._since = self.hold

    def update(self, winner: int) -> bool:
        if winner >= 0:
            if self._last >= 0 and winner != self._last:
                self._since = 0
            self._last = winner
        if self._since >= self.hold:
            return False
        self._since += 1
        return True


def switch_hold_samples(log_posterior, labels, cf_labels: Sequence[str], groups=None,
                        coverage: float = DEFAULT_HOLD_COVERAGE) -> dict:
    """The switch hold measured on the training fit: a JSON-ready record.

    log_posterior : (n, n_cf) of the training samples (rows in time order per recording);
    labels : (n,) str, their CFs; cf_labels : the columns' CFs; groups : (n,) the recording of
    each row (None: one). After every switch of the winner, the run of samples whose winner is
    the new CF while the label is another CF are the disagreements; ``samples`` is the fewest
    samples after a switch that hold ``coverage`` of them (0 when there is none). Also returns
    ``coverage``, ``n_switches`` and ``n_disagreeing``.
    """
    if not (isinstance(coverage, (float, int)) and 0.0 < coverage <= 1.0):
        raise ValueError(f'coverage must be in (0, 1], got {coverage!r}')
    winner = winners(log_posterior)
    labels = np.asarray(labels).astype(str)
    names = np.asarray(list(cf_labels) + ['\0'])
    start = _starts(winner.shape[0], groups)
    switch = np.flatnonzero(~start[1:] & (winner[1:] != winner[:-1]) & (winner[1:] >= 0)
                            & (winner[:-1] >= 0)) + 1
    offsets: list[int] = []
    for s in switch:
        i = s
        while i < winner.shape[0] and winner[i] == winner[s] and (i == s or not start[i]) \
                and labels[i] != names[winner[s]]:
            offsets.append(int(i - s))
            i += 1
    hold = 0
    if offsets:
        hold = int(np.quantile(np.asarray(offsets), coverage, method='inverted_cdf')) + 1
    return {'samples': hold, 'coverage': float(coverage), 'n_switches': int(switch.size),
            'n_disagreeing': len(offsets)}


def classification_success_rate(predicted, truth, labels: Sequence[str]) -> float | None:
    """Share of ``predicted == truth`` (both (n,) str) over the samples whose truth is one of
    ``labels`` (the model's CFs); None when there is none."""
    truth = np.asarray(truth)
    scored = np.isin(truth, list(labels))
    if not np.any(scored):
        return None
    return float(np.mean(np.asarray(predicted)[scored] == truth[scored]))

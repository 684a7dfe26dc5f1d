"""Temporal smoothing of per-sample CF scores: a forward filter with a "sticky" HMM.

The paper decides every sample on its own, so decisions flicker where two CFs explain a
sample about equally well (at transitions, in noise). ``StickyHMM`` treats the CF as the
hidden state of a Markov chain and the classifier's per-CF log-likelihoods as the emission
scores, and runs the HMM forward filter: the log posterior of the CF at sample t given the
samples up to t. It is causal (usable online) and needs no task sequence: the transition
matrix is the same for every pair of CFs,

    P[i, j] = 1 - eps          if i == j   (stay)
    P[i, j] = eps / (C - 1)    if i != j   (switch, uniformly to any other CF)

so the paper's sequence independence is kept: any CF may follow any other.

Choosing eps from an expected dwell time. ``dwell_time_s`` = tau is the mean time a CF
lasts. The matrix above at sample period dt = 1 / sample_rate_hz is the exact sampling of
the continuous-time chain that leaves its state at rate 1 / tau to a uniformly chosen other
state, which gives::

    eps = (C - 1) / C * (1 - exp(-C * dt / ((C - 1) * tau)))      (~ dt / tau when dt << tau)

This form (rather than ``1 - exp(-dt / tau)``) is consistent over any gap: the transition
over k periods is the same formula with k * dt, which ``update(..., elapsed_s=...)`` uses
for samples that arrive late or after a drop; and it never exceeds (C - 1) / C, the
memoryless limit where the filter reduces to the per-sample classifier.

Cost. Written as P = a I + (1 - a) / C * 1 1^T with a = 1 - eps * C / (C - 1), one
prediction step is ``a * posterior + (1 - a) / C``: O(C) per sample instead of the O(C^2)
of a general transition matrix. All arithmetic is in the log domain; a sample whose
log-likelihood is -inf (or hugely negative) for every CF carries no information and leaves
the prediction as the posterior, so nothing becomes NaN.

Pure numpy: no rclpy, no message packages.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cf_recognition.core.numeric import logsumexp
from cf_recognition.core.visits import visits
from cf_recognition.errors import CFRecognitionError

__all__ = ['SmoothingError', 'StickyHMM', 'switch_probability_from_dwell_time',
           'mean_dwell_time_s', 'count_switches']


#: log-likelihoods within +-this cannot overflow the normalisation (the fast, usual case)
_SAFE_MAGNITUDE = 1e300


class SmoothingError(CFRecognitionError, ValueError):
    """Settings or scores the smoothing filter cannot work with (shapes, NaN, bad eps)."""


def switch_probability_from_dwell_time(dwell_time_s: float, sample_rate_hz: float,
                                       n_states: int) -> float:
    """Per-sample switch probability eps for a mean CF dwell time (see the module docstring).

    eps = (C - 1) / C * (1 - exp(-C / ((C - 1) * dwell_time_s * sample_rate_hz)))

    Parameters
    ----------
    dwell_time_s : float > 0
        Expected time a CF lasts, in seconds.
    sample_rate_hz : float > 0
        Rate of the scored samples.
    n_states : int >= 2
        Number of CFs C.
    """
    _check_n_states(n_states)
    tau = _positive_finite(dwell_time_s, 'dwell_time_s',
                           'the expected time a CF lasts, e.g. 2.0')
    rate = _positive_finite(sample_rate_hz, 'sample_rate_hz', 'e.g. 100.0 for the FRI rate')
    c = n_states
    return (c - 1) / c * -math.expm1(-c / ((c - 1) * tau * rate))


def mean_dwell_time_s(labels: Sequence[str] | np.ndarray, sample_rate_hz: float,
                      source: Sequence[int] | np.ndarray | None = None,
                      ignore: Sequence[str] = ()) -> float:
    """Mean duration of the runs of equal consecutive labels, in seconds.

    The training data's answer to "how long does a CF last", to set ``dwell_time_s``.

    Parameters
    ----------
    labels : array of str, shape (n_samples,)
        Per-sample CF labels in time order.
    sample_rate_hz : float > 0
        Rate of the samples; a run of k samples lasts k / sample_rate_hz.
    source : array of int, shape (n_samples,), optional
        Recording each sample came from (``Dataset.source``): runs end where it changes.
    ignore : sequence of str
        Labels whose runs are left out of the mean (e.g. ``('other',)`` for transitions).
    """
    rate = _positive_finite(sample_rate_hz, 'sample_rate_hz', 'e.g. 100.0')
    labels = np.asarray(labels)
    if labels.ndim != 1 or labels.size == 0:
        raise SmoothingError(f'labels has shape {labels.shape}; expected a non-empty 1-D '
                             'sequence of per-sample CF labels')
    if source is not None:
        source = np.asarray(source)
        if source.shape != labels.shape:
            raise SmoothingError(f'source has shape {source.shape}; expected {labels.shape} '
                                 '(one recording index per label)')
    starts, ends = visits(labels, source)
    lengths = ends - starts
    keep = ~np.isin(labels[starts], list(ignore)) if ignore else np.ones(starts.size, bool)
    if not keep.any():
        raise SmoothingError(f'every run is labelled one of {tuple(ignore)}: '
                             'no dwell time to measure')
    return float(lengths[keep].mean()) / rate


def count_switches(labels: Sequence[str] | np.ndarray) -> int:
    """Number of changes between consecutive labels, shape (n_samples,) -> int."""
    labels = np.asarray(labels)
    return int(np.count_nonzero(labels[1:] != labels[:-1])) if labels.size > 1 else 0


class StickyHMM:
    """Forward filter over per-CF log-likelihoods with a sequence-agnostic sticky transition.

    Parameters
    ----------
    n_states : int >= 2
        Number of CFs C; column j of every log-likelihood input belongs to CF j (use the
        classifier's ``labels_`` order).
    switch_probability : float, optional
        eps: probability that the CF changes between two consecutive samples,
        0 < eps <= (C - 1) / C (the upper bound is memoryless: no smoothing).
    dwell_time_s : float, optional
        Expected time a CF lasts; eps follows from it and ``sample_rate_hz`` (module
        docstring). Give exactly one of ``switch_probability`` and ``dwell_time_s``.
    sample_rate_hz : float
        Nominal rate of the samples (100 Hz for the FRI).
    initial : array of shape (n_states,), optional
        Log prior probabilities of the CF at the first sample (unnormalised is fine, -inf
        excludes a CF); default uniform.

    Attributes
    ----------
    switch_probability : float
        eps per nominal sample period.
    dwell_time_s : float
        The mean dwell time this eps stands for (computed when eps was given).
    log_posterior : ndarray of shape (n_states,) or None
        Filtered log posterior after the last ``update`` (None right after a reset).
    """

    def __init__(self, n_states: int, switch_probability: float | None = None,
                 dwell_time_s: float | None = None, sample_rate_hz: float = 100.0,
                 initial: Sequence[float] | np.ndarray | None = None) -> None:
        self.n_states = _check_n_states(n_states)
        self.sample_rate_hz = _positive_finite(sample_rate_hz, 'sample_rate_hz',
                                               'e.g. 100.0 for the FRI rate')
        c = self.n_states
        if (switch_probability is None) == (dwell_time_s is None):
            raise SmoothingError('give exactly one of switch_probability (per sample) and '
                                 'dwell_time_s (expected time a CF lasts, e.g. 2.0)')
        memoryless = (c - 1) / c
        if dwell_time_s is not None:
            eps = switch_probability_from_dwell_time(dwell_time_s, self.sample_rate_hz, c)
            self.dwell_time_s = float(dwell_time_s)
        else:
            assert switch_probability is not None  # exactly one of the two was given
            eps = float(switch_probability)
            if not 0.0 < eps <= memoryless:
                raise SmoothingError(
                    f'switch_probability={switch_probability!r} is outside (0, {memoryless:.6g}]'
                    f' for {c} CFs: 0 never leaves the first CF, above (C-1)/C switching is '
                    'likelier than under no smoothing at all')
            # Invert the dwell-time formula (the memoryless end stands for tau -> 0).
            x = -math.log1p(-eps / memoryless) if eps < memoryless else math.inf
            self.dwell_time_s = c / ((c - 1) * x * self.sample_rate_hz)
        self.switch_probability = eps
        # P = a I + (1 - a)/C 11^T; keep a for one nominal period, in the log domain.
        self._stay_coefficient = 1.0 - eps / memoryless
        self._log_a, self._log_b = _log_coefficients(self._stay_coefficient, c)
        if initial is None:
            self._log_initial = np.full(c, -math.log(c))
        else:
            self._log_initial = self._normalised_log_prior(initial)
        self.log_posterior: np.ndarray | None = None

    # ------------------------------------------------------------------ public API

    def reset(self) -> None:
        """Forget the past: the next ``update`` starts again from the initial prior."""
        self.log_posterior = None

    def update(self, log_likelihood: Sequence[float] | np.ndarray,
               elapsed_s: float | None = None) -> np.ndarray:
        """One online step: fold in one sample's per-CF log-likelihoods.

        Parameters
        ----------
        log_likelihood : array of shape (n_states,)
            log p(x_t | CF j) for each CF j; -inf is allowed, NaN and +inf are not.
        elapsed_s : float >= 0, optional
            Time since the previous sample if it is not one nominal period (a dropped or
            late message): the transition is taken over that time. Ignored for the first
            sample after a reset.

        Returns
        -------
        ndarray of shape (n_states,)
            Filtered log posterior log p(CF_t = j | x_1..x_t); logsumexp is 0. A copy:
            the caller may keep or change it.
        """
        ll = np.asarray(log_likelihood, dtype=float)
        if ll.shape != (self.n_states,):
            raise SmoothingError(
                f'log_likelihood has shape {ll.shape}; expected ({self.n_states},), one value '
                "per CF in the classifier's labels_ order")
        highest = ll.max()  # NaN propagates: one reduction checks for NaN and +inf
        if not highest < math.inf:
            _check_values(ll, 'log_likelihood')
        if self.log_posterior is None:
            prediction = self._log_initial
        else:
            if elapsed_s is None:
                log_a, log_b = self._log_a, self._log_b
            else:
                elapsed = float(elapsed_s)
                if not (elapsed >= 0.0 and math.isfinite(elapsed)):
                    raise SmoothingError(f'elapsed_s={elapsed_s!r} must be finite and >= 0 '
                                         '(time since the previous sample, seconds)')
                a = self._stay_coefficient ** (elapsed * self.sample_rate_hz)
                log_a, log_b = _log_coefficients(a, self.n_states)
            prediction = np.logaddexp(log_a + self.log_posterior, log_b)
        if highest < _SAFE_MAGNITUDE and ll.min() > -_SAFE_MAGNITUDE:  # nothing can overflow
            self.log_posterior = _correct(prediction, ll)
        else:  # -inf, or a finite gap > 1.8e308 (a zero probability): silence the overflow
            with np.errstate(over='ignore'):
                self.log_posterior = _correct(prediction, ll)
        return self.log_posterior.copy()

    def filter(self, log_likelihoods: np.ndarray,
               elapsed_s: np.ndarray | None = None) -> np.ndarray:
        """Filter a whole sequence from the initial prior, as ``update`` row after row.

        Independent of (and leaves untouched) the online state of ``update``.

        Parameters
        ----------
        log_likelihoods : array of shape (n_samples, n_states)
            Row t: log p(x_t | CF j) per CF; -inf allowed, NaN and +inf not.
        elapsed_s : array of shape (n_samples,), optional
            Row t: time since row t-1 in seconds (>= 0), the transition is taken over it
            (``update``'s ``elapsed_s``); NaN starts again from the initial prior (row 0's
            value is not used). Default: one nominal period between rows.

        Returns
        -------
        ndarray of shape (n_samples, n_states)
            Row t: log p(CF_t = j | x_1..x_t), each row's logsumexp 0.
        """
        ll = np.asarray(log_likelihoods, dtype=float)
        if ll.ndim != 2 or ll.shape[1] != self.n_states:
            raise SmoothingError(
                f'log_likelihoods has shape {ll.shape}; expected (n_samples, '
                f'{self.n_states}), one column per CF in the classifier\'s labels_ order')
        _check_values(ll, 'log_likelihoods')
        out = np.empty_like(ll)
        if ll.shape[0] == 0:
            return out
        coefficients = None
        if elapsed_s is not None:
            coefficients = self._coefficients_over(elapsed_s, ll.shape[0])
        # Rows where every CF is -inf carry no information: replace them by zeros (the
        # same for every CF), which the correction step treats identically.
        ll = np.where(np.isneginf(ll).all(axis=1, keepdims=True), 0.0, ll)
        with np.errstate(over='ignore'):  # a finite gap > 1.8e308 is a zero probability
            _filter_rows(ll, out, self._log_initial, self._log_a, self._log_b, coefficients)
        return out

    def _coefficients_over(self, elapsed_s, n: int) -> list[tuple[float, float] | None]:
        """Per row, (log a, log b) of the transition over its gap, None = restart.

        Computed with the same scalar arithmetic as ``update`` (a Python float power per
        row), so that ``filter`` and a sequence of ``update`` calls agree to the bit.
        """
        gaps = np.asarray(elapsed_s, dtype=float)
        if gaps.shape != (n,):
            raise SmoothingError(f'elapsed_s has shape {gaps.shape}; expected ({n},), the '
                                 'time since the previous sample per row')
        if (gaps < 0.0).any() or np.isinf(gaps).any():
            raise SmoothingError('elapsed_s must be finite and >= 0 (NaN: start again)')
        c, stay, rate = self.n_states, self._stay_coefficient, self.sample_rate_hz
        return [None if (t == 0 or gap != gap) else _log_coefficients(stay ** (gap * rate), c)
                for t, gap in enumerate(gaps.tolist())]


    def transition_matrix(self, elapsed_s: float | None = None) -> np.ndarray:
        """The dense (n_states, n_states) transition matrix P[i, j] = p(j at t | i at t-1).

        For inspection and documentation; the filter never builds it.
        """
        a = self._stay_coefficient if elapsed_s is None else (
            self._stay_coefficient ** (float(elapsed_s) * self.sample_rate_hz))
        c = self.n_states
        return a * np.eye(c) + (1.0 - a) / c

    def __repr__(self) -> str:
        return (f'StickyHMM(n_states={self.n_states}, switch_probability='
                f'{self.switch_probability:.6g}, dwell_time_s={self.dwell_time_s:.6g}, '
                f'sample_rate_hz={self.sample_rate_hz:g})')

    # ------------------------------------------------------------------ helpers

    def _normalised_log_prior(self, initial) -> np.ndarray:
        prior = np.asarray(initial, dtype=float)
        if prior.shape != (self.n_states,):
            raise SmoothingError(f'initial has shape {prior.shape}; expected '
                                 f'({self.n_states},) log prior probabilities, one per CF')
        _check_values(prior, 'initial')
        if prior.max() == -math.inf:
            raise SmoothingError('initial is -inf for every CF: at least one CF must be '
                                 'possible at the first sample')
        return prior - logsumexp(prior)


def _filter_rows(ll: np.ndarray, out: np.ndarray, log_initial: np.ndarray,
                 log_a: float, log_b: float,
                 coefficients: list[tuple[float, float] | None] | None = None) -> None:
    """The forward recursion, ll (n, C) -> out (n, C) log posteriors, in place.

    ``coefficients[t]``: (log a, log b) of the transition into row t, None = start again
    from ``log_initial``; default the nominal (``log_a``, ``log_b``) for every row.
    Sequential by nature (each row's normalisation feeds the next prediction); each step
    is a handful of O(C) numpy operations.
    """
    prediction = log_initial
    joint = np.empty(ll.shape[1])
    for t in range(ll.shape[0]):
        if coefficients is not None and t > 0:
            step = coefficients[t]
            prediction = log_initial if step is None else \
                np.logaddexp(step[0] + out[t - 1], step[1])
        np.add(ll[t], prediction, out=joint)
        _normalise(joint, prediction, out[t])
        if coefficients is None:
            prediction = np.logaddexp(log_a + out[t], log_b)


def _correct(prediction: np.ndarray, ll: np.ndarray) -> np.ndarray:
    """Bayes step in the log domain: normalise prediction + ll, shape (C,) -> (C,)."""
    joint = prediction + ll
    _normalise(joint, prediction, joint)
    return joint


def _normalise(joint: np.ndarray, prediction: np.ndarray, out: np.ndarray) -> None:
    """out = joint - logsumexp(joint), shape (C,), in place (``joint`` is overwritten).

    When ``joint`` is -inf everywhere (no CF explains the sample, or none the prediction
    allows) the sample carries no information and the prediction is used. The online step
    and the whole-sequence filter both normalise here, so they agree to the bit; the scalar
    form (not :func:`~cf_recognition.core.numeric.logsumexp`) keeps a step at a few numpy
    calls.
    """
    m = joint.max()
    if m == -math.inf:
        joint[:] = prediction
        m = joint.max()
    joint -= m
    np.subtract(joint, math.log(np.exp(joint).sum()), out=out)


def _log_coefficients(a: float, n_states: int) -> tuple[float, float]:
    """log a and log((1 - a)/C) of P = a I + (1 - a)/C 11^T, with log 0 = -inf."""
    log_a = math.log(a) if a > 0.0 else -math.inf
    b = (1.0 - a) / n_states
    log_b = math.log(b) if b > 0.0 else -math.inf
    return log_a, log_b


def _check_values(values: np.ndarray, name: str) -> None:
    """Raise SmoothingError on NaN or +inf (where and what to check); -inf is allowed."""
    bad = np.isnan(values) | np.isposinf(values)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        where = index[0] if len(index) == 1 else index
        raise SmoothingError(
            f'{name}[{where}] is {values[index]}: log-likelihoods must be finite or -inf; '
            'check the features of that sample (valid_sample_mask) and the model file')


def _check_n_states(n_states) -> int:
    if isinstance(n_states, bool) or not isinstance(n_states, (int, np.integer)) \
            or n_states < 2:
        raise SmoothingError(f'n_states={n_states!r}: smoothing needs an int >= 2 (the '
                             'number of CFs of the model)')
    return int(n_states)


def _positive_finite(value, name: str, hint: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as err:
        raise SmoothingError(f'{name}={value!r} is not a number ({hint})') from err
    if not (x > 0.0 and math.isfinite(x)):
        raise SmoothingError(f'{name}={value!r} must be finite and > 0 ({hint})')
    return x

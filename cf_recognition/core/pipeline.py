"""The recognition pipeline: paired (wrench, pose) samples -> one CF decision per sample.

One object, built from a loaded model (:class:`~cf_recognition.core.model_io.CFModel`) and the
decision options, used by both consumers so they decide alike (docs/architecture.md, "The
pipeline"):

- the recognizer node calls :meth:`RecognitionPipeline.step` once per paired sample;
- ``cf-recognition evaluate`` scores a whole recording and calls
  :meth:`RecognitionPipeline.decide` (what :meth:`RecognitionPipeline.run` does after
  extracting the features).

The stages, in order:

1. features: ``extractor.transform_one`` / ``transform`` (wrench, position, quaternion -> x);
2. scores: ``classifier.log_likelihoods_one`` / ``log_likelihoods`` (x -> log p(x | CF));
3. smoothing (``smoothing='hmm'``): the sticky-HMM forward filter, stepped over the REAL time
   between consecutive samples (their stamps), so a dropped message widens the transition
   exactly as it did in time; a stamp going backwards (the source restarted) starts the filter
   again from the model's priors; without smoothing the posterior is scores + log priors;
4. decision: :func:`cf_recognition.core.decision.decide`, the one rule of
   ``CFClassifier.predict`` and the training estimates too: the CF of the highest posterior,
   or ``unknown`` when the sample is unexplained.

A sample is ``unknown`` when no CF gives it any likelihood (-inf for every CF: finite inputs
far outside every model), whatever ``reject_unknown`` says: naming an arbitrary CF would be a
guess. The HMM still steps over such a sample, which carries no information: its posterior is
the prediction from the samples before. With ``reject_unknown`` a sample below every CF's
rejection threshold is ``unknown`` too (the filter is updated with its scores all the same), and
so are the first samples after the winner changed, as many as the model's switch hold
(:func:`~cf_recognition.core.decision.held_after_switch`; the count starts afresh with each
recording and wherever a stamp goes backwards, as the filter does).
NaN or +inf scores are not a decision: both paths raise
:class:`~cf_recognition.errors.FeatureError` (the node counts and drops the sample, the
evaluator never sees one as its datasets hold valid samples only).

Pairing (which wrench goes with which pose) happens before the pipeline: online in
:mod:`cf_recognition.core.pairing`, offline in the dataset loader. The stand's pose of a
fixture-relative model is an input of the feature stage (:meth:`RecognitionPipeline.use_fixture`
online, ``fixture=`` of :meth:`RecognitionPipeline.run`). A new input stage belongs there or in
the extractor; a new post-processing stage is one more step in
:meth:`RecognitionPipeline.step` and :meth:`RecognitionPipeline.decide`, which must stay
equivalent (test_pipeline.py checks it).
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from cf_recognition.core.decision import SwitchHold, decide, held_after_switch, winners
from cf_recognition.core.visits import visits
from cf_recognition.errors import CFRecognitionError, FeatureError
from cf_recognition.names import DEFAULT_DWELL_TIME_S, SMOOTHING_CHOICES, UNKNOWN

__all__ = ['RecognitionPipeline', 'Decisions', 'PipelineError', 'HMM_NOMINAL_RATE_HZ']

#: the rate at which the HMM's switch probability is quoted. The result does not depend on it:
#: every step is taken over the real stamp gap, and the transition over a gap of t seconds
#: depends on t and the dwell time only.
HMM_NOMINAL_RATE_HZ = 100.0


class PipelineError(CFRecognitionError, ValueError):
    """Options the pipeline cannot work with (a bad smoothing name, rejection without
    thresholds, ...)."""


class Decisions(NamedTuple):
    """What :meth:`RecognitionPipeline.run` decided, one row per sample.

    labels : ndarray of str, shape (n_samples,)
        The CF per sample, or ``unknown``.
    log_likelihoods : ndarray of shape (n_samples, n_cf)
        log p(x | CF), columns in the model's label order.
    log_posterior : ndarray of shape (n_samples, n_cf)
        The unnormalised log posterior without smoothing (scores + log priors), the filtered
        log p(CF | x_1..x_t) with it.
    """

    labels: np.ndarray
    log_likelihoods: np.ndarray
    log_posterior: np.ndarray


class RecognitionPipeline:
    """Features -> per-CF log-likelihoods -> smoothing over stamp gaps -> rejection -> CF.

    Parameters
    ----------
    model : CFModel
        A loaded model (extractor + classifier + metadata).
    smoothing : {'none', 'hmm'}
        Per-sample decisions (the paper) or the sticky-HMM forward filter.
    dwell_time_s : float > 0, optional
        Expected time a CF lasts, for ``smoothing='hmm'``; None or 0 takes the model's
        (``metadata['dwell_time_s']``, the trainer's measurement), else
        :data:`~cf_recognition.names.DEFAULT_DWELL_TIME_S`.

    Raises PipelineError with the reason for settings it cannot work with (an unknown
    smoothing, a dwell time that is no positive finite number, rejection without thresholds),
    so a caller (the node's parameter callback) can refuse them and keep its pipeline.
    reject_unknown : bool
        Decide ``unknown`` for samples below every CF's rejection threshold (the model must
        have thresholds) and for the model's switch hold after each change of the winner.

    Attributes
    ----------
    labels : tuple of str
        The model's CFs, in column order.
    smoother : StickyHMM or None
        The filter of ``smoothing='hmm'``.
    log_likelihood : ndarray of shape (n_cf,)
        Scores of the last :meth:`step` (read by the node to publish them).
    log_posterior : list of float
        Posterior of the last :meth:`step`, as :class:`Decisions`.log_posterior.
    """

    def __init__(self, model, smoothing: str = 'none', dwell_time_s: float | None = None,
                 reject_unknown: bool = False) -> None:
        if smoothing not in SMOOTHING_CHOICES:
            raise PipelineError(f'smoothing={smoothing!r} is not one of '
                                f'{", ".join(SMOOTHING_CHOICES)}')
        self.model = model
        self.smoothing = smoothing
        self.reject_unknown = bool(reject_unknown)
        classifier = model.classifier
        self.labels: tuple[str, ...] = tuple(str(label) for label in model.labels)
        self._label_array = np.asarray(self.labels + (UNKNOWN,))
        self._log_prior = np.asarray(classifier.log_priors_, dtype=float)
        self._log_prior_list = self._log_prior.tolist()
        self._transform_one = model.extractor.transform_one
        self._log_likelihoods_one = classifier.log_likelihoods_one
        self._thresholds = _thresholds(classifier, len(self.labels)) if reject_unknown \
            else None
        self._threshold_list = None if self._thresholds is None else self._thresholds.tolist()
        #: samples held ``unknown`` after each change of the winner (0: none)
        self.switch_hold = _switch_hold(classifier) if reject_unknown else 0
        self._hold = SwitchHold(self.switch_hold) if self.switch_hold else None
        self.smoother = None
        self.dwell_time_s: float | None = None
        if smoothing == 'hmm':
            from cf_recognition.core.smoothing import StickyHMM

            self.dwell_time_s = _dwell_time_s(dwell_time_s, model.metadata.get('dwell_time_s'))
            self.smoother = StickyHMM(len(self.labels), dwell_time_s=self.dwell_time_s,
                                      sample_rate_hz=HMM_NOMINAL_RATE_HZ,
                                      initial=self._log_prior)
        #: stamp of the last sample :meth:`step` filtered (None: the next one starts afresh)
        self._last_stamp_ns: int | None = None
        self.log_likelihood: np.ndarray | None = None
        self.log_posterior: list[float] = []

    # --------------------------------------------------------------------------- per sample
    def step(self, stamp_ns: int, wrench, position, quaternion) -> str:
        """Decide one paired sample (the node's hot path; samples in arrival order).

        wrench (6,), position (3,), quaternion (4,) xyzw; stamp_ns the sample's stamp (int).
        Returns the CF label or ``unknown``; :attr:`log_likelihood` and :attr:`log_posterior`
        hold the sample's scores. Raises FeatureError for a sample that cannot be scored
        (non-finite features or NaN scores); the filter's state is then unchanged.
        """
        log_likelihood = self._log_likelihoods_one(
            self._transform_one(wrench, position, quaternion))
        ll = log_likelihood.tolist()
        top = max(ll)
        if top - top != 0.0 and top != -math.inf:  # NaN or +inf
            raise FeatureError('the sample scores NaN or +inf: it cannot be decided')
        last = self._last_stamp_ns
        elapsed_s = None if last is None else (stamp_ns - last) * 1e-9
        if elapsed_s is not None and elapsed_s < 0.0:  # the source restarted: start over
            self.reset()
            elapsed_s = None
        self._last_stamp_ns = stamp_ns
        if self.smoother is None:
            log_post = [a + b for a, b in zip(ll, self._log_prior_list)]
        else:
            log_post = self.smoother.update(log_likelihood, elapsed_s=elapsed_s).tolist()
        self.log_likelihood = log_likelihood
        self.log_posterior = log_post
        # decide()'s rule on one sample, in plain floats: no array per sample
        best = max(log_post)
        winner = log_post.index(best)
        held = self._hold is not None and self._hold.update(-1 if best == -math.inf else winner)
        thresholds = self._threshold_list
        if held or top == -math.inf or (
                thresholds is not None and all(a < t for a, t in zip(ll, thresholds))):
            return UNKNOWN
        return self.labels[winner]

    def use_fixture(self, fixture) -> None:
        """Take poses relative to ``fixture`` (a FixturePose) from the next :meth:`step` on.

        For a fixture-relative model (``extractor.pose_frame == 'fixture'``): the stand's pose
        is an input of the feature stage, not a stage of its own.
        """
        self._transform_one = self.model.extractor.bound(fixture).transform_one

    def reset(self) -> None:
        """Forget the past: the next :meth:`step` starts from the model's priors."""
        self._last_stamp_ns = None
        if self.smoother is not None:
            self.smoother.reset()
        if self._hold is not None:
            self._hold.reset()

    # ---------------------------------------------------------------------- whole recording
    def run(self, stamps_ns, wrench, position, quaternion, source=None,
            fixture=None) -> Decisions:
        """Decide every sample of a recording, as :meth:`step` would one after another.

        stamps_ns (n,) int, wrench (n, 6), position (n, 3), quaternion (n, 4) xyzw, in the
        order the samples arrived; ``source`` (n,) int: the recording each sample belongs
        to (the filter starts afresh for each, as the node does for each run it sees);
        ``fixture``: the stand's pose for a fixture-relative model (a FixturePose, or
        per-sample positions and quaternions, as ``FeatureExtractor.transform`` takes it).
        """
        features = self.model.extractor.transform(wrench, position, quaternion, fixture=fixture)
        return self.decide(self.model.classifier.log_likelihoods(features), stamps_ns, source)

    def decide(self, log_likelihoods, stamps_ns, source=None) -> Decisions:
        """Stages 3-4 of :meth:`run` on given scores (n, n_cf), stamps (n,), source (n,)."""
        ll = np.asarray(log_likelihoods, dtype=float)
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        if ll.ndim != 2 or ll.shape[1] != len(self.labels) or stamps.shape != ll.shape[:1]:
            raise PipelineError(f'log_likelihoods {ll.shape} and stamps_ns {stamps.shape} '
                                f'must be (n, {len(self.labels)}) and (n,)')
        if np.isnan(ll).any() or np.isposinf(ll).any():
            raise FeatureError('some samples score NaN or +inf: drop invalid samples '
                               '(features.valid_sample_mask) before deciding')
        starts, ends = (np.zeros(1, int), np.full(1, len(ll))) if source is None else \
            visits(np.asarray(source))
        if self.smoother is None:
            log_post = ll + self._log_prior
        else:
            log_post = np.empty_like(ll)
            for index in (np.arange(a, b) for a, b in zip(starts, ends)):
                elapsed_s = np.empty(index.size)
                elapsed_s[0] = math.nan
                elapsed_s[1:] = np.diff(stamps[index]) * 1e-9
                elapsed_s[elapsed_s < 0.0] = math.nan  # a restart: start over, as step does
                log_post[index] = self.smoother.filter(ll[index], elapsed_s=elapsed_s)
        winner = decide(ll, self._log_prior, self._thresholds, log_post)
        if self.switch_hold:
            # runs of the count: each recording, split where a stamp goes backwards
            restart = np.zeros(len(ll), dtype=bool)
            restart[starts] = True
            restart[1:] |= np.diff(stamps) < 0
            held = held_after_switch(winners(log_post), self.switch_hold, np.cumsum(restart))
            winner = np.where(held, len(self.labels), winner)
        return Decisions(self._label_array[winner], ll, log_post)

    # ------------------------------------------------------------------------------ report
    def settings(self) -> dict[str, Any]:
        """The options in use, JSON-ready (what ``evaluate --json`` reports)."""
        used: dict[str, Any] = {'smoothing': self.smoothing,
                                'reject_unknown': self.reject_unknown}
        if self.reject_unknown:
            used['switch_hold_samples'] = self.switch_hold
        if self.smoother is not None:
            used.update(dwell_time_s=self.dwell_time_s, nominal_rate_hz=HMM_NOMINAL_RATE_HZ,
                        switch_probability=self.smoother.switch_probability)
        return used


def _thresholds(classifier, n_cf: int) -> np.ndarray:
    """The classifier's rejection thresholds (n_cf,); PipelineError when it has none."""
    thresholds = getattr(classifier, 'rejection_thresholds_', None)
    if thresholds is None or np.shape(thresholds) != (n_cf,):
        raise PipelineError('reject_unknown cannot be used with this model: it has no '
                            'rejection thresholds (train with a rejection quantile, or '
                            'calibrate them)')
    return np.asarray(thresholds, dtype=float)


def _switch_hold(classifier) -> int:
    """The classifier's switch hold in samples (0 for a model without one)."""
    record = getattr(classifier, 'switch_hold_', None)
    return 0 if record is None else int(record['samples'])


def _dwell_time_s(given, stored) -> float:
    """The HMM's dwell time: ``given`` (None or 0: the model's ``stored``, None: the default);
    PipelineError unless it is a positive finite number."""
    value = given or stored or DEFAULT_DWELL_TIME_S
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or \
            not (math.isfinite(value) and value > 0.0):
        where = 'the model\'s metadata dwell_time_s' if not given else 'dwell_time_s'
        raise PipelineError(f'{where} must be a positive number of seconds, got {value!r}')
    return float(value)


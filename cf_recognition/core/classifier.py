"""The Bayesian contact-formation classifier, fitted: one Gaussian mixture per CF (paper 3.1).

A :class:`CFClassifier` holds what a fit produced and nothing of how: the CF labels (sorted,
the column order of every ``(n, n_cf)`` output), the standardisation of the features, the
log priors, one mixture per CF (``structure='joint'``: one 12-D mixture; ``'per_signal'``: one
1-D mixture per signal, multiplied, i.e. summed in logs, the paper's "three Gaussian mixtures
for the likelihood of each signal"), the CF taken for free space and, optionally, per CF a
log-likelihood threshold below which a sample is :data:`UNKNOWN`. How a classifier is
fitted is the training layer's (:func:`cf_recognition.training.train`, with a recipe).

Scoring reports log p(x | CF) in raw feature units (the standardisation's Jacobian
included), so values from models with different standardisations remain comparable. The
decision is :func:`cf_recognition.core.decision.decide`, the node's and ``evaluate``'s.

Thresholds from the training samples are optimistic for any other run (a full-covariance
mixture fits the one training run's path tightly). :meth:`CFClassifier.calibrate_rejection`
sets them instead from a held-out normal recording, the standard way to place a rejection
threshold; the model records that it did (``rejection_calibration_``). Rejection also holds
the first samples after each change of the winner ``unknown`` (``switch_hold_``, measured on
the training fit by :meth:`CFClassifier.measure_switch_hold`; the pipeline applies it, as it
needs the samples in time order).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cf_recognition.core.decision import (
    DEFAULT_HOLD_COVERAGE,
    below_thresholds,
    decide,
    switch_hold_samples,
)
from cf_recognition.core.mixture import StackedMixtures, StackedUnivariateMixtures
from cf_recognition.core.numeric import logsumexp
from cf_recognition.errors import FeatureError, TrainingError
from cf_recognition.names import UNKNOWN

__all__ = ['CFClassifier', 'UNKNOWN', 'STRUCTURES']

STRUCTURES = ('joint', 'per_signal')


class CFClassifier:
    """One Gaussian mixture per contact formation, combined by Bayes' rule.

    Parameters
    ----------
    labels : sequence of str (n_cf,), the CFs in column order.
    feature_mean, feature_scale : (d,) the standardisation (z = (x - mean) / scale).
    log_priors : (n_cf,).
    mixtures : list (n_cf) of GaussianMixture on standardised features ('joint'), or of lists
        (d) of 1-D GaussianMixture ('per_signal').
    structure : {'joint', 'per_signal'}.
    rejection_thresholds : (n_cf,) or None (no rejection).
    free_space_label : str or None, the CF of free space (the weakest mean force of the
        training samples): what the training steps leave alone and registration ignores.

    Attributes
    ----------
    labels_, feature_mean_, feature_scale_, log_priors_, mixtures_, rejection_thresholds_,
    free_space_label_ : the parameters above; n_features_in_ : d; n_components_ : dict CF ->
    int ('joint') or list of int per signal; covariance_types_ : dict CF -> str.
    Records of the fit, set by whoever fitted or loaded it: fit_report_ (list of dict per CF),
    cv_report_ (the cross-validated selection's, or None), support_warnings_ (list of str),
    rejection_quantile_ (the quantile of the CFs' training log-likelihoods the thresholds were
    set at, or None), rejection_calibration_ (see :meth:`calibrate_rejection`, or None),
    switch_hold_ (see :meth:`measure_switch_hold`, or None).
    """

    def __init__(self, labels: Sequence[str], feature_mean, feature_scale, log_priors,
                 mixtures: Sequence, structure: str = 'joint', rejection_thresholds=None,
                 free_space_label: str | None = None) -> None:
        if structure not in STRUCTURES:
            raise TrainingError(f'structure must be one of {STRUCTURES}, got {structure!r}')
        self.labels_ = tuple(str(label) for label in labels)
        self.structure = structure
        self.feature_mean_ = np.asarray(feature_mean, dtype=np.float64)
        self.feature_scale_ = np.asarray(feature_scale, dtype=np.float64)
        self.n_features_in_ = int(self.feature_mean_.shape[0])
        self.log_priors_ = np.asarray(log_priors, dtype=np.float64)
        self.mixtures_ = list(mixtures)
        if len(self.mixtures_) != len(self.labels_) or self.log_priors_.shape != \
                (len(self.labels_),):
            raise TrainingError(f'{len(self.labels_)} labels need as many mixtures and log '
                                f'priors, got {len(self.mixtures_)} and '
                                f'{self.log_priors_.shape}')
        if free_space_label is not None and free_space_label not in self.labels_:
            raise TrainingError(f'free space {free_space_label!r} is not one of the CFs '
                                f'{list(self.labels_)}')
        self.free_space_label_ = free_space_label
        self.rejection_thresholds_ = (None if rejection_thresholds is None
                                      else np.asarray(rejection_thresholds, dtype=np.float64))
        joint = structure == 'joint'
        self.n_components_: dict = {
            cf: int(m.n_components) if joint else [int(s.n_components) for s in m]
            for cf, m in zip(self.labels_, self.mixtures_)}
        self.covariance_types_ = {cf: (m.covariance_type if joint else 'full')
                                  for cf, m in zip(self.labels_, self.mixtures_)}
        self.fit_report_: list = []
        self.cv_report_: dict | None = None
        self.support_warnings_: list[str] = []
        self.rejection_quantile_: float | None = None
        self.rejection_calibration_: dict | None = None
        self.switch_hold_: dict | None = None
        self._stacked: StackedMixtures | StackedUnivariateMixtures = (
            StackedMixtures if joint else StackedUnivariateMixtures)(
                self.mixtures_, self.feature_mean_, self.feature_scale_)

    # -- scoring -----------------------------------------------------------------------------
    def _check_X(self, X) -> np.ndarray:
        try:
            X = np.asarray(X, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise FeatureError(f'X is not a numeric array: {err}') from err
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise FeatureError(f'X must have shape (n, {self.n_features_in_}), got {X.shape}')
        if not np.all(np.isfinite(X)):
            raise FeatureError('X holds NaN or inf: drop invalid samples '
                               '(features.valid_sample_mask) before scoring')
        return X

    def log_likelihoods(self, X) -> np.ndarray:
        """log p(x | CF) of raw feature rows X (n, d) -> (n, n_cf), columns in labels_ order."""
        return self._stacked.score(self._check_X(X))

    def log_likelihoods_one(self, x) -> np.ndarray:
        """Fast path for one raw sample x (d,) -> (n_cf,). Only a finiteness check."""
        if not np.isfinite(x).all():
            raise FeatureError('sample holds NaN or inf')
        return self._stacked.score_one(x)

    def log_posterior(self, X) -> np.ndarray:
        """log p(CF | x) of X (n, d) -> (n, n_cf)."""
        joint = self.log_likelihoods(X) + self.log_priors_
        return joint - logsumexp(joint)[:, None]

    def is_unknown(self, log_likelihoods) -> np.ndarray:
        """True where a sample is below every CF's rejection threshold. (n, n_cf) -> bool (n,).

        Raises TrainingError when the model has no rejection thresholds.
        """
        if self.rejection_thresholds_ is None:
            raise TrainingError('this model has no rejection thresholds: train with a '
                                'rejection quantile (e.g. 0.001) or calibrate_rejection on a '
                                'held-out normal recording to reject unknown samples')
        return below_thresholds(np.asarray(log_likelihoods, dtype=np.float64),
                                self.rejection_thresholds_)

    def predict(self, X, reject_unknown: bool = False) -> np.ndarray:
        """Most probable CF per row of X (n, d) -> ndarray (n,) of str (:func:`decide`).

        reject_unknown : label rows below every CF's threshold :data:`UNKNOWN` as well (rows
        no CF gives any likelihood are unknown either way).
        """
        if reject_unknown:
            self.is_unknown(np.zeros((1, len(self.labels_))))  # refuses without thresholds
        winner = decide(self.log_likelihoods(X), self.log_priors_,
                        self.rejection_thresholds_ if reject_unknown else None)
        return np.asarray(self.labels_ + (UNKNOWN,))[winner]

    def score(self, X, labels) -> float:
        """Mean accuracy of :meth:`predict` on X (n, d) against the true CF ``labels`` (n,)."""
        labels = np.asarray(labels).astype(str)
        predicted = self.predict(X)
        if labels.shape != predicted.shape:
            raise TrainingError(f'labels must have shape {predicted.shape} like the rows of X, '
                                f'got {labels.shape}')
        return float(np.mean(predicted == labels))

    # -- rejection ---------------------------------------------------------------------------
    def measure_switch_hold(self, log_likelihoods, labels, groups=None,
                            coverage: float = DEFAULT_HOLD_COVERAGE) -> dict:
        """Set the switch hold from the training samples' scores (rows in time order per
        recording): :func:`~cf_recognition.core.decision.switch_hold_samples` on log
        likelihood + log prior. log_likelihoods : (n, n_cf); labels, groups : (n,). Returns and
        stores the record as ``switch_hold_``."""
        ll = np.atleast_2d(np.asarray(log_likelihoods, dtype=np.float64))
        if ll.shape[1:] != (len(self.labels_),):
            raise TrainingError(f'log_likelihoods must have shape (n, {len(self.labels_)}), '
                                f'got {ll.shape}')
        try:
            record = switch_hold_samples(ll + self.log_priors_, labels, self.labels_, groups,
                                         coverage)
        except ValueError as err:
            raise TrainingError(str(err)) from err
        self.switch_hold_ = record
        return record

    def calibrate_rejection(self, X, labels, quantile: float,
                            sources: Sequence[str] = ()) -> dict:
        """Set rejection thresholds from a held-out normal recording (not the training data).

        X : (n, d) raw features of the calibration samples; labels : (n,) str, their CFs.
        Each CF present in ``labels`` gets as threshold the ``quantile`` of log p(x | CF) over
        its calibration samples; samples of labels the model does not know (e.g. ``other``)
        are ignored and counted. A CF absent from the calibration data keeps its training
        threshold (listed under ``kept_training``); without training thresholds every CF must
        be present. sources : where the calibration samples come from, recorded.

        Returns and stores as ``rejection_calibration_`` a JSON-ready dict: ``quantile``,
        ``training_quantile``, ``sources``, ``n_samples`` {CF: calibration samples},
        ``n_ignored``, ``calibrated`` and ``kept_training`` (lists of CF), ``thresholds`` {CF:
        threshold}, ``unknown_fraction`` {CF: fraction of its calibration samples called
        unknown with the new thresholds} and ``unknown_fraction_before`` (with the previous
        thresholds; None per CF without any). Raises TrainingError when no sample has a
        trained CF, the quantile is outside (0, 0.5) or a CF would be left without a threshold.
        """
        if not (isinstance(quantile, (float, int, np.floating)) and 0.0 < quantile < 0.5):
            raise TrainingError(f'calibration quantile must be in (0, 0.5), got {quantile!r}')
        X = self._check_X(X)
        labels = np.asarray(labels).astype(str)
        if labels.shape != (X.shape[0],):
            raise TrainingError(f'labels must have shape ({X.shape[0]},) like the rows of X, '
                                f'got {labels.shape}')
        masks = [labels == cf for cf in self.labels_]
        known = np.any(masks, axis=0) if masks else np.zeros(X.shape[0], bool)
        if not np.any(known):
            found = sorted(set(labels.tolist()))
            raise TrainingError(
                f'no calibration sample has a CF of the model {list(self.labels_)} (labels '
                f'found: {found[:10]}): calibrate on a normal recording of the trained CFs')
        present = [cf for cf, m in zip(self.labels_, masks) if m.any()]
        absent = [cf for cf in self.labels_ if cf not in present]
        before = self.rejection_thresholds_
        if absent and before is None:
            raise TrainingError(
                f'CF(s) {absent} have no calibration samples and the model has no training '
                'thresholds for them: calibrate on data holding every CF, or train with a '
                'rejection quantile to keep training thresholds for absent CFs')
        ll = self.log_likelihoods(X[known])
        kl = labels[known]
        thresholds = (np.array(before, dtype=np.float64) if before is not None
                      else np.full(len(self.labels_), np.nan))
        for i, cf in enumerate(self.labels_):
            if cf in present:
                thresholds[i] = float(np.quantile(ll[kl == cf, i], quantile))
        unknown_after = below_thresholds(ll, thresholds)
        unknown_before = None if before is None else below_thresholds(ll, before)
        record = {
            'quantile': float(quantile),
            'training_quantile': self.rejection_quantile_,
            'sources': [str(s) for s in sources],
            'n_samples': {cf: int(np.sum(kl == cf)) for cf in present},
            'n_ignored': int(np.sum(~known)),
            'calibrated': present,
            'kept_training': absent,
            'thresholds': {cf: float(t) for cf, t in zip(self.labels_, thresholds)},
            'unknown_fraction': {cf: float(np.mean(unknown_after[kl == cf])) for cf in present},
            'unknown_fraction_before': {
                cf: None if unknown_before is None else float(np.mean(unknown_before[kl == cf]))
                for cf in present},
        }
        self.rejection_thresholds_ = thresholds
        self.rejection_calibration_ = record
        return record

"""One training call: a dataset and a :class:`~cf_recognition.training.recipe.Recipe` -> a model.

``train(dataset, recipe)`` fits the feature extractor (reference = the training data's mean
orientation; the stand's frame when the recipe and the data say so), extracts the features,
fits the classifier as the recipe says and returns a
:class:`~cf_recognition.core.model_io.CFModel` whose metadata holds the recipe, the sample
rate and the mean dwell time of the training data. ``cf-recognition train``, ``compare``, the
studies and the Python API all come here, so the same recipe on the same bags gives the same
model.

``dataset`` is anything with the fields of :class:`cf_recognition.io.dataset.Dataset` that a
fit reads (``wrench``, ``position``, ``quaternion``, ``labels``, ``source``, ``stamps_ns``,
``fixture`` and ``features(extractor)``).
"""
from __future__ import annotations

import time

import numpy as np

from cf_recognition.core.classifier import CFClassifier
from cf_recognition.core.features import FeatureExtractor
from cf_recognition.core.fixture import FixturePose
from cf_recognition.core.model_io import CFModel
from cf_recognition.core.smoothing import mean_dwell_time_s
from cf_recognition.errors import DatasetError, TrainingError
from cf_recognition.names import OTHER
from cf_recognition.training.recipe import BIC, DEFAULT, CrossValidation, Fixed, Recipe

__all__ = ['train', 'fit_classifier', 'classifier_for', 'fitted_extractor',
           'estimate_sample_rate_hz', 'dwell_time_s', 'NOMINAL_SAMPLE_RATE_HZ']

#: the rate a recipe's times (``CrossValidation.guard_s``) are converted with when the data
#: cannot tell its own (a single sample per recording)
NOMINAL_SAMPLE_RATE_HZ = 100.0


def estimate_sample_rate_hz(stamps_ns: np.ndarray, source: np.ndarray) -> float | None:
    """Median sample rate over all recordings from consecutive stamps (None if it cannot
    tell). stamps_ns, source : (n,)."""
    parts = []
    for s in np.unique(source):
        d = np.diff(np.sort(stamps_ns[source == s]))
        parts.append(d[d > 0])
    steps = np.concatenate(parts) if parts else np.zeros(0)
    if steps.size == 0:
        return None
    return float(1e9 / np.median(steps))


def dwell_time_s(dataset, sample_rate_hz: float | None) -> float | None:
    """Mean time a CF lasts in the training data (the smoothing filter's default), transitions
    (``other``) left out; None without a sample rate."""
    if sample_rate_hz is None:
        return None
    return float(mean_dwell_time_s(dataset.labels, sample_rate_hz, source=dataset.source,
                                   ignore=(OTHER,)))


def fitted_extractor(dataset, pose_frame: str = 'auto') -> FeatureExtractor:
    """The feature extractor for a training set: reference = its mean orientation, in the
    fixture frame when asked (or, with 'auto', when the dataset carries fixture poses)."""
    fixture = dataset.fixture
    frame = pose_frame if pose_frame != 'auto' else ('fixture' if fixture else 'base')
    if frame == 'base':
        return FeatureExtractor.fitted(dataset.quaternion)
    if fixture is None:
        raise DatasetError('--pose-frame fixture: the bags carry no fixture pose (no '
                           '/sim/fixture_pose topic): give it with --fixture-pose')
    fp, fq = fixture
    # one stand throughout: record it (the starting point of registration)
    single = np.all(fp == fp[0]) and np.all(fq == fq[0])
    return FeatureExtractor.fitted(
        dataset.quaternion, 'fixture',
        FixturePose.from_values(np.concatenate([fp[0], fq[0]])) if single else fixture)


def classifier_for(recipe: Recipe, blocks: dict[str, tuple[int, ...]], n_features: int,
                   sample_rate_hz: float = NOMINAL_SAMPLE_RATE_HZ) -> CFClassifier:
    """The unfitted classifier that fits as ``recipe`` says, on ``n_features`` features whose
    blocks (``FeatureExtractor.blocks``) name the wrench and the pose."""
    sel = recipe.selection
    settings: dict = {'structure': recipe.structure, 'priors': recipe.priors,
                      'reg_covar': recipe.reg_covar, 'random_state': recipe.seed,
                      'rejection_quantile': recipe.rejection_quantile}
    if isinstance(sel, Fixed):
        settings.update(n_components=sel.n_components, covariance_type=sel.covariance_type)
    elif isinstance(sel, BIC):
        settings.update(n_components='auto', selection='bic', covariance_type=sel.covariance_type,
                        n_components_range=(1, sel.max_components))
    elif isinstance(sel, CrossValidation):
        types = sel.covariance_types
        settings.update(n_components='auto', selection='cv',
                        covariance_type=types[0] if len(types) == 1 else 'full',
                        n_components_range=(1, sel.max_components),
                        covariance_candidates=types, reg_covar_candidates=sel.reg_covars,
                        prior_strength_candidates=sel.prior_strengths,
                        cv_criterion=sel.criterion, cv_scheme=sel.folds,
                        cv_blocks=sel.time_blocks, cv_guard=sel.guard_samples(sample_rate_hz))
    ramp = recipe.step('load_ramp')
    offset = recipe.step('run_offset')
    poses = recipe.step('contact_poses')
    bias = None
    if offset is not None and any(offset.wrench_std):
        bias = [0.0] * n_features
        for column, std in zip(blocks['wrench'], offset.wrench_std):
            bias[column] = float(std)
    settings.update(load_ramp=0.0 if ramp is None else ramp.share, bias_std=bias,
                    contact_pose_spread=0.0 if poses is None else poses.spread)
    return CFClassifier(**settings)


def fit_classifier(X, labels, groups=None, recipe: Recipe = DEFAULT,
                   blocks: dict[str, tuple[int, ...]] | None = None,
                   sample_rate_hz: float = NOMINAL_SAMPLE_RATE_HZ) -> CFClassifier:
    """The classifier of ``recipe`` fitted on features X (n, d) (rows in time order per
    recording), CF ``labels`` (n,) and the recording of each row ``groups`` (n,) (None: one).
    ``blocks``: the extractor's (default: ``FeatureExtractor().blocks``)."""
    blocks = FeatureExtractor().blocks if blocks is None else blocks
    X = np.asarray(X)
    classifier = classifier_for(recipe, blocks, X.shape[1] if X.ndim == 2 else 0,
                                sample_rate_hz)
    return classifier.fit(X, labels, groups=groups)


def train(dataset, recipe: Recipe = DEFAULT, metadata: dict | None = None
          ) -> tuple[CFModel, dict]:
    """Fit a CFModel on a dataset as ``recipe`` says.

    Returns (model, timing) where timing holds ``features_s`` and ``fit_s``; the model's
    metadata is ``metadata`` plus ``recipe`` (:meth:`Recipe.to_dict`), ``sample_rate_hz`` and
    ``dwell_time_s`` of the training data. Raises TrainingError (too few samples for the
    components, a single CF, ...) and DatasetError (a fixture frame without fixture poses).
    """
    t0 = time.perf_counter()
    extractor = fitted_extractor(dataset, recipe.features.pose_frame)
    X = dataset.features(extractor)
    t1 = time.perf_counter()
    rate = estimate_sample_rate_hz(dataset.stamps_ns, dataset.source)
    try:
        classifier = fit_classifier(X, dataset.labels, dataset.source, recipe, extractor.blocks,
                                    rate or NOMINAL_SAMPLE_RATE_HZ)
    except TrainingError as err:
        hint = ' (--components sets n_components)' if 'n_components' in str(err) else ''
        raise TrainingError(f'{err}{hint}') from err
    t2 = time.perf_counter()
    meta = {'sample_rate_hz': rate, 'dwell_time_s': dwell_time_s(dataset, rate),
            **dict(metadata or {}), 'recipe': recipe.to_dict()}
    return (CFModel(classifier=classifier, extractor=extractor, metadata=meta),
            {'features_s': t1 - t0, 'fit_s': t2 - t1})

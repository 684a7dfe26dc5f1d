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
from cf_recognition.core.contact_geometry import (
    PROGRAM_FORCE_SCALE,
    ContactGeometryExtractor,
    ContactGeometryFeatures,
    ObjectGeometry,
    next_program_csr,
    with_resolution,
)
from cf_recognition.core.features import FEATURE_NAMES, FeatureExtractor
from cf_recognition.core.fixture import FixturePose
from cf_recognition.core.model_io import CFModel
from cf_recognition.core.params import ParamsMixin
from cf_recognition.core.smoothing import mean_dwell_time_s
from cf_recognition.errors import DatasetError, NotFittedError, TrainingError
from cf_recognition.names import OTHER
from cf_recognition.training.fit import fit_mixtures
from cf_recognition.training.recipe import DEFAULT, CrossValidation, Features, Recipe

__all__ = ['train', 'fit_classifier', 'RecipeEstimator', 'fitted_extractor',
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


def geometry_extractor(dataset, features: Features) -> ContactGeometryExtractor:
    """The contact-geometry extractor of ``features`` for a training set, checked against its
    poses (GeometryError when the stated object cannot fit them)."""
    fixture = dataset.fixture
    if fixture is None:
        raise DatasetError('the contact-geometry features need the stand\'s pose: the bags '
                           'carry no fixture pose (no /sim/fixture_pose topic): give it with '
                           '--fixture-pose')
    fp, fq = fixture
    t = features.tool_to_object
    s = features.object_sides_m
    geometry = ContactGeometryFeatures(
        ObjectGeometry((s[0], s[1], s[2]), (t[0], t[1], t[2]), (t[3], t[4], t[5], t[6])),
        cap_m=features.cap_m)
    geometry.check_fits(dataset.position, dataset.quaternion, fp, fq, where='the training bags')
    single = np.all(fp == fp[0]) and np.all(fq == fq[0])
    return ContactGeometryExtractor(
        geometry, training_fixture=FixturePose.from_values(np.concatenate([fp[0], fq[0]]))
        if single else None)


def fitted_extractor(dataset, pose_frame: str = 'auto', features: Features | None = None):
    """The feature extractor for a training set: with ``features.kind`` 'contact_geometry'
    :func:`geometry_extractor`; else reference = its mean orientation, in the fixture frame
    when asked (or, with 'auto', when the dataset carries fixture poses)."""
    if features is not None and features.kind == 'contact_geometry':
        return geometry_extractor(dataset, features)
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


def fit_classifier(X, labels, groups=None, recipe: Recipe = DEFAULT,
                   blocks: dict[str, tuple[int, ...]] | None = None,
                   sample_rate_hz: float = NOMINAL_SAMPLE_RATE_HZ) -> CFClassifier:
    """The classifier of ``recipe`` fitted on features X (n, d) (rows in time order per
    recording), CF ``labels`` (n,) and the recording of each row ``groups`` (n,) (None: one).
    ``blocks``: the extractor's feature blocks (default: ``FeatureExtractor().blocks``);
    ``sample_rate_hz``: the samples' rate (the recipe's times in samples)."""
    blocks = FeatureExtractor().blocks if blocks is None else blocks
    d = np.shape(X)[1] if np.ndim(X) == 2 else 0
    names = FEATURE_NAMES if d == len(FEATURE_NAMES) else [f'feature {j}' for j in range(d)]
    guard = (recipe.selection.guard_samples(sample_rate_hz)
             if isinstance(recipe.selection, CrossValidation) else 0)
    return fit_mixtures(X, labels, groups, recipe, blocks, names, guard)


class RecipeEstimator(ParamsMixin):
    """A recipe as a scikit-learn-style estimator: ``fit(X, labels, groups)`` fits the
    classifier (:func:`fit_classifier`, stored as ``classifier_``) and returns self;
    ``predict``, ``score``, ``log_likelihoods``, ``log_posterior``, ``labels_`` and
    ``n_features_in_`` are the fitted classifier's. ``get_params``/``set_params`` come from
    the constructor, so ``sklearn.base.clone`` and ``GridSearchCV`` over recipes work."""

    _estimator_type = 'classifier'

    def __init__(self, recipe: Recipe = DEFAULT,
                 sample_rate_hz: float = NOMINAL_SAMPLE_RATE_HZ) -> None:
        self.recipe = recipe
        self.sample_rate_hz = sample_rate_hz

    def fit(self, X, labels, groups=None) -> RecipeEstimator:
        self.classifier_ = fit_classifier(X, labels, groups, self.recipe,
                                          sample_rate_hz=self.sample_rate_hz)
        self.labels_ = self.classifier_.labels_
        self.n_features_in_ = self.classifier_.n_features_in_
        return self

    def _fitted(self) -> CFClassifier:
        if not hasattr(self, 'classifier_'):
            raise NotFittedError("This RecipeEstimator instance is not fitted yet. Call 'fit' "
                                 'with appropriate arguments before using this estimator.')
        return self.classifier_

    def predict(self, X) -> np.ndarray:
        return self._fitted().predict(X)

    def score(self, X, labels) -> float:
        return self._fitted().score(X, labels)

    def log_likelihoods(self, X) -> np.ndarray:
        return self._fitted().log_likelihoods(X)

    def log_posterior(self, X) -> np.ndarray:
        return self._fitted().log_posterior(X)


def train(dataset, recipe: Recipe = DEFAULT, metadata: dict | None = None
          ) -> tuple[CFModel, dict]:
    """Fit a CFModel on a dataset as ``recipe`` says.

    Returns (model, timing) where timing holds ``features_s`` and ``fit_s``; the model's
    metadata is ``metadata`` plus ``recipe`` (:meth:`Recipe.to_dict`), ``sample_rate_hz`` and
    ``dwell_time_s`` of the training data. Raises TrainingError (too few samples for the
    components, a single CF, ...) and DatasetError (a fixture frame without fixture poses).
    """
    t0 = time.perf_counter()
    extractor = fitted_extractor(dataset, recipe.features.pose_frame, recipe.features)
    X = dataset.features(extractor)
    t1 = time.perf_counter()
    rate = estimate_sample_rate_hz(dataset.stamps_ns, dataset.source)
    geometric = recipe.features.kind == 'contact_geometry'
    # the contact geometry's distances as the pose resolves them (beyond the cap exactly the
    # cap, which no density can be fitted to)
    X_fit = (with_resolution(X, extractor.blocks['distance'], recipe.features.resolution_m,
                             recipe.seed) if geometric else X)
    try:
        classifier = fit_classifier(X_fit, dataset.labels, dataset.source, recipe,
                                    extractor.blocks, rate or NOMINAL_SAMPLE_RATE_HZ)
    except TrainingError as err:
        hint = ' (--components sets n_components)' if 'n_components' in str(err) else ''
        raise TrainingError(f'{err}{hint}') from err
    t2 = time.perf_counter()
    meta = {'sample_rate_hz': rate, 'dwell_time_s': dwell_time_s(dataset, rate),
            **dict(metadata or {}), 'recipe': recipe.to_dict()}
    if geometric:
        offset = recipe.step('run_offset')
        known = np.isin(dataset.labels, classifier.labels_)
        meta['next_program_csr'] = next_program_csr(
            classifier, X[known], dataset.labels[known], dataset.source[known],
            extractor.blocks['force'], PROGRAM_FORCE_SCALE,
            offset.wrench_std[0] if offset is not None else 0.0, seed=recipe.seed)
        meta['next_program_force_scale'] = list(PROGRAM_FORCE_SCALE)
    return (CFModel(classifier=classifier, extractor=extractor, metadata=meta),
            {'features_s': t1 - t0, 'fit_s': t2 - t1})

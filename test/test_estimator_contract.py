"""One contract for the recipe's classifier (RecipeEstimator) and every baseline, in the
spirit of scikit-learn's estimator checks (``sklearn.utils.estimator_checks``): what a caller
of any of them may rely on.

Each check runs over every estimator of ``ESTIMATORS``. The scikit-learn API checks (clone,
get_params/set_params from the constructor signature) belong in the section marked below.
"""
from __future__ import annotations

import numpy as np
import pytest

from cf_recognition.core.baselines import CFC, GSFCA, SGB, GaussianBayes
from cf_recognition.errors import CFRecognitionError
from cf_recognition.training import PAPER, Fixed, RecipeEstimator

#: the paper's recipe with two components per CF
TWO = PAPER.replace(selection=Fixed(2), seed=5, rejection_quantile=None)

#: name -> a zero-argument constructor with a fixed seed where the estimator takes one
ESTIMATORS = {
    'EM-GMM': lambda: RecipeEstimator(TWO),
    'EM-GMM per_signal': lambda: RecipeEstimator(TWO.replace(structure='per_signal')),
    'GaussianBayes': GaussianBayes,
    'CFC min': lambda: CFC(t_norm='min'),
    'CFC product': lambda: CFC(t_norm='product'),
    'GSFCA': lambda: GSFCA(n_clusters=3, n_agents=4, random_state=5),
    'SGB': lambda: SGB(n_estimators=10, random_state=5),
}
#: CF names in no particular order (labels_ must come from the data, sorted)
NAMES = ('v-f', '2f-2f', 'fs')


def _data(seed: int, n_per_cf: int = 60, d: int = 4):
    """Three separated CFs in d features; shuffled rows."""
    rng = np.random.default_rng(seed)
    X = np.vstack([rng.normal(loc=3.0 * k, scale=1.0 + 0.2 * k, size=(n_per_cf, d))
                   + [10.0, -5.0, 0.0, 100.0][:d] for k in range(len(NAMES))])
    labels = np.repeat(NAMES, n_per_cf)
    order = rng.permutation(len(labels))
    return X[order], labels[order]


def _make(name):
    if name == 'SGB':
        pytest.importorskip('sklearn')
    return ESTIMATORS[name]()


def _scores(clf, X) -> np.ndarray:
    """The per-CF scores each estimator publishes: log-likelihoods or decision_function."""
    if hasattr(clf, 'log_likelihoods'):
        return clf.log_likelihoods(X)
    return clf.decision_function(X)


@pytest.fixture(params=list(ESTIMATORS), ids=list(ESTIMATORS))
def name(request):
    return request.param


def test_fit_returns_self_with_labels_from_the_data(name):
    X, labels = _data(seed=61)
    clf = _make(name)
    assert clf.fit(X, labels) is clf
    assert tuple(clf.labels_) == tuple(sorted(NAMES))
    assert clf.n_features_in_ == X.shape[1]


def test_outputs_have_the_documented_shapes_and_values(name):
    X, labels = _data(seed=62)
    clf = _make(name).fit(X, labels)
    test, truth = _data(seed=63, n_per_cf=25)
    predicted = clf.predict(test)
    assert predicted.shape == (len(test),)
    assert set(predicted) <= set(clf.labels_)
    scores = _scores(clf, test)
    assert scores.shape == (len(test), len(clf.labels_)) and not np.isnan(scores).any()
    # predict is the argmax of the scores (plus the priors, for a Bayes classifier)
    if hasattr(clf, 'log_posterior'):
        scores = clf.log_posterior(test)
    assert np.array_equal(predicted, np.asarray(clf.labels_)[np.argmax(scores, axis=1)])
    assert np.mean(predicted == truth) > 0.9  # separated CFs: it actually learned them
    single = clf.predict(test[:1])
    assert single.shape == (1,) and single[0] == predicted[0]


def test_fitting_is_deterministic(name):
    X, labels = _data(seed=64)
    a, b = _make(name).fit(X, labels), _make(name).fit(X, labels)
    test, _ = _data(seed=65, n_per_cf=20)
    np.testing.assert_array_equal(_scores(a, test), _scores(b, test))


@pytest.mark.parametrize('where', ['fit', 'predict'])
def test_nan_and_inf_are_refused_with_a_message(name, where):
    X, labels = _data(seed=66)
    bad = X.copy()
    bad[3, 1] = np.nan
    bad[7, 0] = np.inf
    clf = _make(name)
    if where == 'fit':
        with pytest.raises(CFRecognitionError, match='NaN'):
            clf.fit(bad, labels)
    else:
        clf.fit(X, labels)
        with pytest.raises(CFRecognitionError, match='NaN'):
            clf.predict(bad)


def test_wrong_shapes_and_one_cf_are_refused(name):
    X, labels = _data(seed=67)
    clf = _make(name)
    with pytest.raises(CFRecognitionError):
        clf.fit(X, labels[:-1])
    with pytest.raises(CFRecognitionError):
        _make(name).fit(X, np.full(len(X), 'fs'))  # a classifier needs two CFs at least
    clf = _make(name).fit(X, labels)
    with pytest.raises(CFRecognitionError):
        clf.predict(X[:, :-1])


def test_unfitted_use_is_refused(name):
    X, _ = _data(seed=68)
    with pytest.raises(CFRecognitionError, match='not fitted'):
        _make(name).predict(X)


# ------------------------------------------------------------------ scikit-learn API checks
# (clone, get_params/set_params derived from the constructor signature, repr) go here, run
# over the same ESTIMATORS.

"""CFClassifier fitted by a recipe: Bayes over per-CF mixtures, both structures, fast path, errors,
BIC, rejection."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from cf_recognition.core.classifier import UNKNOWN, CFClassifier
from cf_recognition.core.mixture import GaussianMixture
from cf_recognition.errors import FeatureError, NotFittedError, TrainingError
from cf_recognition.training import BIC, EM, PAPER, Fixed, RecipeEstimator, fit_classifier

#: the paper's model without rejection: 3 full-covariance components per CF, nothing added
PLAIN = PAPER.replace(rejection_quantile=None)

UNITS = np.array([10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 0.01, 0.01, 0.01, 5.0, 5.0, 5.0])
OFFSET = np.array([0.0, 0.0, -20.0, 0.0, 0.0, 0.0, 0.7, 0.4, 0.1, 0.0, 0.0, 0.0])


def non_gaussian_classes(n_per_class, seed):
    """Three 12-D classes with multimodal signals (a single Gaussian fits them badly)."""
    rng = np.random.default_rng(seed)
    parts, labels = [], []
    for label in ('v-f', 'fs', 'f-f'):
        X = rng.normal(0.0, 1.0, (n_per_class, 12))
        X[:, 0] *= 0.5
        X[:, 1] *= 0.5
        if label == 'v-f':      # three modes in signal 0
            X[:, 0] += rng.choice([-4.0, 0.0, 4.0], n_per_class)
        elif label == 'fs':     # two modes in signal 0, between those of v-f
            X[:, 0] += rng.choice([-2.0, 2.0], n_per_class)
        else:                   # two modes in signal 1
            X[:, 1] += rng.choice([-3.0, 3.0], n_per_class)
        parts.append(X * UNITS + OFFSET)
        labels += [label] * n_per_class
    return np.vstack(parts), np.array(labels)


def single_gaussian_bayes_accuracy(X, y, X_test, y_test):
    classes = sorted(set(y))
    ll = np.column_stack([multivariate_normal(X[y == c].mean(axis=0),
                                              np.cov(X[y == c].T)).logpdf(X_test)
                          for c in classes])
    return float(np.mean(np.asarray(classes)[ll.argmax(axis=1)] == y_test))


@pytest.mark.parametrize('seed', [0, 1])
def test_beats_single_gaussian_bayes_on_non_gaussian_classes(seed):
    X, y = non_gaussian_classes(600, seed)
    X_test, y_test = non_gaussian_classes(600, seed + 50)
    baseline = single_gaussian_bayes_accuracy(X, y, X_test, y_test)
    for structure in ('joint', 'per_signal'):
        clf = fit_classifier(X, y, recipe=PLAIN.replace(structure=structure, em=EM(n_init=3),
                                                        seed=seed))
        accuracy = float(np.mean(clf.predict(X_test) == y_test))
        assert accuracy > 0.9, (structure, accuracy)
        assert accuracy > baseline + 0.1, (structure, accuracy, baseline)


def test_labels_outputs_and_posterior():
    X, y = non_gaussian_classes(200, 3)
    # 200 v-f, 200 fs, 100 f-f
    clf = fit_classifier(X[:500], y[:500], recipe=PLAIN.replace(priors='empirical'))
    assert clf.labels_ == ('f-f', 'fs', 'v-f')
    assert_allclose(np.exp(clf.log_priors_), [0.2, 0.4, 0.4])
    ll = clf.log_likelihoods(X)
    assert ll.shape == (600, 3)
    post = clf.log_posterior(X)
    assert_allclose(logsumexp(post, axis=1), 0.0, atol=1e-12)
    assert_allclose(post, ll + clf.log_priors_ - logsumexp(ll + clf.log_priors_, axis=1,
                                                            keepdims=True), atol=1e-10)
    predicted = clf.predict(X)
    assert predicted.dtype.kind == 'U' and set(predicted.tolist()) <= set(clf.labels_)
    assert np.array_equal(predicted, np.asarray(clf.labels_)[post.argmax(axis=1)])
    uniform = fit_classifier(X[:500], y[:500], recipe=PLAIN)
    assert_allclose(uniform.log_priors_, np.log(1.0 / 3.0))


@pytest.mark.parametrize('structure,covariance_type',
                         [('joint', 'full'), ('joint', 'diag'), ('per_signal', 'full')])
def test_log_likelihood_is_the_mixture_density_in_raw_units(structure, covariance_type):
    X, y = non_gaussian_classes(300, 4)
    clf = fit_classifier(X, y, recipe=PLAIN.replace(structure=structure,
                                                    selection=Fixed(3, covariance_type)))
    Z = (X[:50] - clf.feature_mean_) / clf.feature_scale_
    log_jacobian = np.sum(np.log(clf.feature_scale_))
    for i, mixture in enumerate(clf.mixtures_):
        if structure == 'joint':
            expected = mixture.score_samples(Z)
        else:
            expected = sum(m.score_samples(Z[:, [j]]) for j, m in enumerate(mixture))
        assert_allclose(clf.log_likelihoods(X[:50])[:, i], expected - log_jacobian,
                        rtol=1e-10, atol=1e-9)
    for x, row in zip(X[:10], clf.log_likelihoods(X[:10])):
        assert_allclose(clf.log_likelihoods_one(x), row, rtol=1e-12, atol=1e-10)


def test_fit_report():
    X, y = non_gaussian_classes(300, 5)
    clf = fit_classifier(X, y, recipe=PLAIN)
    assert [r['label'] for r in clf.fit_report_] == list(clf.labels_)
    for row, label in zip(clf.fit_report_, clf.labels_):
        assert row['n_samples'] == 300 and row['n_components'] == 3
        assert row['converged'] is True and row['n_iter'] >= 1 and row['fit_s'] >= 0.0
        mask = y == label
        assert_allclose(row['mean_log_likelihood'],
                        clf.log_likelihoods(X[mask])[:, clf.labels_.index(label)].mean())


def test_too_few_samples_names_the_cf():
    X, y = non_gaussian_classes(50, 6)
    keep = np.ones(len(y), dtype=bool)
    keep[np.flatnonzero(y == 'v-f')[2:]] = False
    with pytest.raises(TrainingError) as info:
        fit_classifier(X[keep], y[keep], recipe=PLAIN)
    assert str(info.value) == ("CF 'v-f' has 2 samples, fewer than n_components=3: "
                               'record more or lower n_components')
    keep[np.flatnonzero(y == 'v-f')[1:]] = False
    with pytest.raises(TrainingError, match="CF 'v-f' has 1 sample, fewer than the 2"):
        fit_classifier(X[keep], y[keep], recipe=PLAIN.replace(selection=Fixed(1)))


def test_input_errors():
    X, y = non_gaussian_classes(50, 7)
    with pytest.raises(TrainingError, match="only one CF \\('fs'\\)"):
        fit_classifier(X[y == 'fs'], y[y == 'fs'], recipe=PLAIN)
    bad = X.copy()
    bad[3, 4] = np.nan
    with pytest.raises(TrainingError, match='NaN/inf in 1 rows'):
        fit_classifier(bad, y, recipe=PLAIN)
    with pytest.raises(TrainingError, match='labels must have shape'):
        fit_classifier(X, y[:-1], recipe=PLAIN)
    with pytest.raises(TrainingError, match='structure'):
        PLAIN.replace(structure='tree')
    with pytest.raises(NotFittedError, match='not fitted'):
        RecipeEstimator(PLAIN).predict(X)
    clf = fit_classifier(X, y, recipe=PLAIN)
    with pytest.raises(FeatureError, match=r'shape \(n, 12\)'):
        clf.predict(X[:, :11])
    with pytest.raises(FeatureError, match='NaN'):
        clf.log_likelihoods_one(bad[3])
    with pytest.raises(FeatureError, match='NaN'):
        clf.log_likelihoods(bad)


@pytest.mark.parametrize('structure', ['joint', 'per_signal'])
def test_signal_constant_over_all_data_is_harmless(structure):
    X, y = non_gaussian_classes(200, 8)
    X[:, 5] = 0.0           # a signal constant over all the data: no information, no harm
    clf = fit_classifier(X, y, recipe=PLAIN.replace(structure=structure, em=EM(n_init=3)))
    assert np.all(np.isfinite(clf.log_likelihoods(X)))
    assert np.mean(clf.predict(X) == y) > 0.85


@pytest.mark.parametrize('structure', ['joint', 'per_signal'])
def test_zero_variance_in_one_cf_is_an_error_naming_cf_and_signal(structure):
    X, y = non_gaussian_classes(200, 12)
    X[y == 'f-f', 8] = 0.1  # a stuck z in one CF: its density would be a spike
    with pytest.raises(TrainingError, match="CF 'f-f' has zero variance in signal 'z_m'"):
        fit_classifier(X, y, recipe=PLAIN.replace(structure=structure))


def _true_mixture_samples(k, n, seed, d=4):
    rng = np.random.default_rng(seed)
    means = rng.normal(0.0, 1.0, (k, d))
    means *= 8.0 / np.max(np.linalg.norm(means, axis=1))
    means = means if k > 1 else means * 0
    if k > 1:  # keep every pair of components apart
        for j in range(1, k):
            while np.min(np.linalg.norm(means[:j] - means[j], axis=1)) < 6.0:
                means[j] = rng.normal(0.0, 6.0, d)
    labels = rng.integers(0, k, n)
    return means[labels] + rng.normal(0.0, 1.0, (n, d))


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_auto_bic_recovers_true_component_counts(seed):
    counts = {'a': 1, 'b': 2, 'c': 4}
    X = np.vstack([_true_mixture_samples(k, 1200, seed * 10 + k) for k in counts.values()])
    y = np.repeat(list(counts), 1200)
    clf = fit_classifier(X, y, recipe=PLAIN.replace(selection=BIC(max_components=6), seed=seed,
                                                    em=EM(n_init=2)))
    assert clf.n_components_ == counts
    assert [r['n_components'] for r in clf.fit_report_] == [1, 2, 4]
    assert [m.n_components for m in clf.mixtures_] == [1, 2, 4]
    for row, k_true in zip(clf.fit_report_, counts.values()):
        ks, bics = zip(*row['selection']['scores'])
        # 1200 samples support 4 full components of 4 signals (SAMPLES_PER_PARAMETER)
        assert row['selection']['criterion'] == 'bic' and ks == tuple(range(1, 5))
        assert ks[int(np.argmin(bics))] == k_true


def test_bic_per_signal():
    X = np.vstack([_true_mixture_samples(k, 1500, 40 + k) for k in (1, 3)])
    y = np.repeat(['one', 'three'], 1500)
    per_signal = fit_classifier(X, y, recipe=PLAIN.replace(structure='per_signal',
                                                           selection=BIC(max_components=4)))
    assert per_signal.n_components_['one'] == [1, 1, 1, 1]
    assert max(per_signal.n_components_['three']) >= 2  # some signal shows the modes
    assert np.mean(per_signal.predict(X) == y) > 0.95


def test_rejection_flags_far_samples_and_few_normal_ones():
    X, y = non_gaussian_classes(1500, 9)
    X_test, y_test = non_gaussian_classes(1500, 10)
    clf = fit_classifier(X, y, recipe=PAPER.replace(structure='per_signal'))
    assert clf.rejection_thresholds_.shape == (3,)
    normal = clf.is_unknown(clf.log_likelihoods(X_test))
    assert normal.mean() < 0.01
    far = X_test[:500] + UNITS * 8.0  # every signal 8 sigma away, e.g. an unmodelled collision
    assert clf.is_unknown(clf.log_likelihoods(far)).mean() > 0.99
    predicted = clf.predict(np.vstack([X_test[:100], far[:100]]), reject_unknown=True)
    assert np.mean(predicted[100:] == UNKNOWN) > 0.99
    assert np.mean(predicted[:100] == y_test[:100]) > 0.95
    assert UNKNOWN not in clf.predict(far[:100]).tolist()  # only when asked
    with pytest.raises(TrainingError, match='no rejection thresholds'):
        fit_classifier(X, y, recipe=PLAIN).is_unknown(clf.log_likelihoods(far[:3]))


def test_deterministic_for_a_seed():
    X, y = non_gaussian_classes(300, 11)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        a = fit_classifier(X, y, recipe=PLAIN.replace(seed=3)).log_likelihoods(X)
        b = fit_classifier(X, y, recipe=PLAIN.replace(seed=3)).log_likelihoods(X)
    assert np.array_equal(a, b)


def test_the_fitted_parts_rebuild_the_same_scores():
    X, y = non_gaussian_classes(300, 12)
    clf = fit_classifier(X, y, recipe=PLAIN.replace(selection=Fixed(3, 'diag')))
    mixtures = [GaussianMixture.from_parameters(m.weights_, m.means_, m.covariances_, 'diag')
                for m in clf.mixtures_]
    again = CFClassifier(clf.labels_, clf.feature_mean_, clf.feature_scale_, clf.log_priors_,
                         mixtures, free_space_label=clf.free_space_label_)
    assert np.array_equal(again.log_likelihoods(X), clf.log_likelihoods(X))


def test_a_sample_absurdly_far_from_every_cf_is_unknown_not_an_arbitrary_cf():
    """Finite but huge values overflow inside the stacked matmul (inf - inf); that must give
    log p = -inf for every CF (no NaN) and the label 'unknown', in the batch and one-sample
    paths alike, while ordinary rows are untouched."""
    rng = np.random.default_rng(0)
    X = np.vstack([rng.normal(0.0, 1.0, (200, 12)), rng.normal(3.0, 1.0, (200, 12))])
    y = np.array(['a'] * 200 + ['b'] * 200)
    for structure in ('joint', 'per_signal'):
        clf = fit_classifier(X, y, recipe=PLAIN.replace(structure=structure,
                                                        selection=Fixed(2)))
        Z = X[:3].copy()
        Z[0, 6] = 1e200
        with np.errstate(over='ignore', invalid='ignore'):
            ll = clf.log_likelihoods(Z)
            one = clf.log_likelihoods_one(Z[0])
            winners = clf.predict(Z)
        assert not np.isnan(ll).any() and np.all(ll[0] == -np.inf)
        assert np.all(one == -np.inf)
        assert winners[0] == UNKNOWN
        assert list(winners[1:]) == list(clf.predict(X[1:3]))


def test_is_a_scikit_learn_estimator_clone_and_grid_search():
    base = pytest.importorskip('sklearn.base')
    model_selection = pytest.importorskip('sklearn.model_selection')
    estimator = RecipeEstimator(PLAIN.replace(selection=Fixed(2, 'tied'), seed=3))
    twin = base.clone(estimator)
    assert twin.get_params() == estimator.get_params() and not hasattr(twin, 'labels_')
    assert base.is_classifier(estimator)
    X, y = non_gaussian_classes(150, 4)
    X = X[:, :2]  # the two multimodal signals only: at 100 samples per fold 12-D is noisy
    grid = {(k, cov): PLAIN.replace(selection=Fixed(k, cov))
            for k in (1, 3) for cov in ('full', 'spherical')}
    search = model_selection.GridSearchCV(
        RecipeEstimator(), {'recipe': list(grid.values())}, cv=3).fit(X, y)
    # the classes are multimodal: one Gaussian per CF is the worse choice
    scores = dict(zip(grid, search.cv_results_['mean_test_score']))
    assert scores[(3, 'full')] > scores[(1, 'full')] + 0.1
    assert search.best_params_['recipe'].selection.n_components == 3
    assert search.best_estimator_.score(X, y) > 0.9


@pytest.mark.parametrize('covariance_type', ['tied', 'spherical'])
def test_tied_and_spherical_fast_path_equals_the_mixtures(covariance_type):
    X, y = non_gaussian_classes(200, 5)
    clf = fit_classifier(X, y, recipe=PLAIN.replace(selection=Fixed(3, covariance_type)))
    Z = (X[:30] - clf.feature_mean_) / clf.feature_scale_
    expected = np.column_stack([m.score_samples(Z) for m in clf.mixtures_])
    expected -= np.sum(np.log(clf.feature_scale_))
    assert_allclose(clf.log_likelihoods(X[:30]), expected, rtol=1e-10, atol=1e-10)
    assert_allclose(clf.log_likelihoods_one(X[3]), expected[3], rtol=1e-10, atol=1e-10)

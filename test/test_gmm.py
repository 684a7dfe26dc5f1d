"""GaussianMixture: against a naive reference, EM properties, ground truth, scikit-learn."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from cf_recognition.core.mixture import (
    ConvergenceWarning,
    GaussianMixture,
    StackedMixtures,
    StackedUnivariateMixtures,
    kmeans,
)
from cf_recognition.errors import FeatureError, TrainingError


def random_mixture_data(n, d=4, k=3, seed=0, separation=3.0):
    """Samples (n, d) of a random k-component full-covariance mixture, and its parameters."""
    rng = np.random.default_rng(seed)
    means = rng.normal(0.0, separation, (k, d))
    factors = rng.normal(0.0, 1.0, (k, d, d)) / np.sqrt(d) + 0.3 * np.eye(d)
    covariances = factors @ np.swapaxes(factors, 1, 2)
    weights = rng.dirichlet(np.full(k, 4.0))
    labels = rng.choice(k, size=n, p=weights)
    X = np.empty((n, d))
    for j in range(k):
        idx = labels == j
        X[idx] = rng.multivariate_normal(means[j], covariances[j], size=int(idx.sum()))
    return X, weights, means, covariances


def full_covariances(gm: GaussianMixture) -> np.ndarray:
    """The fitted covariances of any type as (k, d, d)."""
    k, d = gm.means_.shape
    covs = np.asarray(gm.covariances_, dtype=np.float64)
    return {'full': lambda: covs,
            'tied': lambda: np.broadcast_to(covs, (k, d, d)),
            'diag': lambda: np.array([np.diag(c) for c in covs]),
            'spherical': lambda: covs[:, None, None] * np.eye(d)}[gm.covariance_type]()


def naive_log_likelihood(gm: GaussianMixture, X: np.ndarray) -> np.ndarray:
    covs = full_covariances(gm)
    return logsumexp([np.log(w) + multivariate_normal(m, c).logpdf(X)
                      for w, m, c in zip(gm.weights_, gm.means_, covs)], axis=0)


COVARIANCE_TYPES = ['full', 'tied', 'diag', 'spherical']


@pytest.mark.parametrize('covariance_type', COVARIANCE_TYPES)
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_score_samples_matches_scipy(covariance_type, seed):
    X, *_ = random_mixture_data(1500, d=6, seed=seed, separation=1.0)
    X = X * [1.0, 10.0, 0.1, 1.0, 100.0, 1.0] + [0.0, 50.0, -3.0, 0.0, 1000.0, 0.0]
    gm = GaussianMixture(3, covariance_type=covariance_type, random_state=seed).fit(X)
    X_test = X[:200] + np.random.default_rng(seed).normal(0.0, 0.5, (200, 6))
    assert_allclose(gm.score_samples(X_test), naive_log_likelihood(gm, X_test),
                    rtol=1e-9, atol=1e-9)
    assert_allclose(gm.score(X_test), np.mean(naive_log_likelihood(gm, X_test)), rtol=1e-9)
    resp = gm.predict_proba(X_test)
    assert resp.shape == (200, 3)
    assert_allclose(resp.sum(axis=1), 1.0, rtol=1e-12)
    assert np.array_equal(gm.predict(X_test), resp.argmax(axis=1))


@pytest.mark.parametrize('covariance_type', COVARIANCE_TYPES)
@pytest.mark.parametrize('seed', range(5))
def test_em_never_lowers_log_likelihood(covariance_type, seed):
    X, *_ = random_mixture_data(800, d=5, k=4, seed=seed, separation=1.0)
    # 'random' responsibilities start every component near the data mean; with one shared
    # ('tied') covariance that is almost a fixed point of EM, which then barely moves in 60
    # iterations: start tied from random samples instead.
    init = 'random_from_data' if covariance_type == 'tied' else 'random'
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', ConvergenceWarning)
        # reg_covar=0: plain EM, monotone up to rounding
        exact = GaussianMixture(4, covariance_type=covariance_type, reg_covar=0.0, tol=0.0,
                                max_iter=60, init_params=init, random_state=seed).fit(X)
        # the default reg_covar perturbs the M-step by at most ~reg_covar
        regular = GaussianMixture(4, covariance_type=covariance_type, tol=0.0, max_iter=60,
                                  init_params=init, random_state=seed).fit(X)
    steps = np.diff(exact.lower_bounds_)
    assert len(exact.lower_bounds_) == 60
    assert steps.min() >= -1e-10, steps.min()
    assert np.diff(regular.lower_bounds_).min() >= -1e-5
    assert exact.lower_bounds_[-1] > exact.lower_bounds_[0] + 0.1


@pytest.mark.parametrize('covariance_type', ['full', 'diag'])
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_recovers_known_mixture(covariance_type, seed):
    rng = np.random.default_rng(seed)
    d, k, n = 3, 3, 9000
    means = np.array([[0.0, 0.0, 0.0], [8.0, 0.0, 2.0], [0.0, 9.0, -4.0]]) + rng.normal(0, 1, 3)
    weights = np.array([0.5, 0.3, 0.2])
    if covariance_type == 'full':
        covs = np.array([[[1.0, 0.5, 0.0], [0.5, 2.0, 0.3], [0.0, 0.3, 0.5]],
                         [[0.5, 0.0, 0.1], [0.0, 0.5, 0.0], [0.1, 0.0, 1.5]],
                         [[2.0, -0.6, 0.0], [-0.6, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    else:
        covs = np.array([[1.0, 2.0, 0.5], [0.5, 0.5, 1.5], [2.0, 1.0, 1.0]])
    labels = rng.choice(k, size=n, p=weights)
    X = np.empty((n, d))
    for j in range(k):
        idx = labels == j
        cov = covs[j] if covariance_type == 'full' else np.diag(covs[j])
        X[idx] = rng.multivariate_normal(means[j], cov, size=int(idx.sum()))
    gm = GaussianMixture(k, covariance_type=covariance_type, random_state=seed).fit(X)
    assert gm.converged_
    order = [int(np.argmin(np.linalg.norm(gm.means_ - m, axis=1))) for m in means]
    assert sorted(order) == [0, 1, 2]
    assert_allclose(gm.weights_[order], weights, atol=0.02)
    assert_allclose(gm.means_[order], means, atol=0.1)
    assert_allclose(gm.covariances_[order], covs, atol=0.15)


def _start_from_responsibilities(X, resp, covariance_type, reg_covar):
    """Weights, means, precisions from given responsibilities (the M-step, written naively)."""
    nk = resp.sum(axis=0)
    means = resp.T @ X / nk[:, None]
    d = X.shape[1]
    covs = []
    for j in range(resp.shape[1]):
        diff = X - means[j]
        covs.append((resp[:, j, None] * diff).T @ diff / nk[j] + reg_covar * np.eye(d))
    covs = np.array(covs)
    if covariance_type == 'full':
        precisions = np.linalg.inv(covs)
    elif covariance_type == 'tied':  # the responsibility-weighted average covariance
        precisions = np.linalg.inv(np.tensordot(nk, covs - reg_covar * np.eye(d), 1)
                                   / nk.sum() + reg_covar * np.eye(d))
    elif covariance_type == 'diag':
        precisions = 1.0 / np.diagonal(covs, axis1=1, axis2=2)
    else:
        precisions = 1.0 / np.diagonal(covs, axis1=1, axis2=2).mean(axis=1)
    return nk / X.shape[0], means, precisions


@pytest.mark.parametrize('covariance_type', COVARIANCE_TYPES)
@pytest.mark.parametrize('seed', [0, 1])
def test_same_start_same_result_as_sklearn(covariance_type, seed):
    sklearn_mixture = pytest.importorskip('sklearn.mixture')
    X, *_ = random_mixture_data(3000, d=6, k=3, seed=seed, separation=1.0)
    rng = np.random.default_rng(seed + 100)
    resp = np.zeros((X.shape[0], 3))
    resp[np.arange(X.shape[0]), rng.integers(0, 3, X.shape[0])] = 1.0
    weights, means, precisions = _start_from_responsibilities(X, resp, covariance_type, 1e-6)
    settings = dict(n_components=3, covariance_type=covariance_type, tol=1e-6, max_iter=500,
                    weights_init=weights, means_init=means, precisions_init=precisions)
    ours = GaussianMixture(**settings).fit(X)
    theirs = sklearn_mixture.GaussianMixture(**settings).fit(X)
    assert ours.converged_ and theirs.converged_
    assert abs(ours.n_iter_ - theirs.n_iter_) <= 1
    assert_allclose(ours.lower_bound_, theirs.lower_bound_, rtol=1e-9)
    assert_allclose(ours.score(X), theirs.score(X), rtol=1e-9)
    order = [int(np.argmin(np.linalg.norm(theirs.means_ - m, axis=1))) for m in ours.means_]
    assert_allclose(ours.means_, theirs.means_[order], rtol=1e-5, atol=1e-6)
    assert_allclose(ours.weights_, theirs.weights_[order], rtol=1e-5, atol=1e-7)


def test_best_of_n_init_is_at_least_the_first():
    X, *_ = random_mixture_data(1200, d=4, k=5, seed=3, separation=1.5)
    one = GaussianMixture(5, n_init=1, init_params='random', random_state=7, max_iter=300).fit(X)
    many = GaussianMixture(5, n_init=4, init_params='random', random_state=7,
                           max_iter=300).fit(X)
    assert many.lower_bound_ >= one.lower_bound_


@pytest.mark.parametrize('init_params', ['kmeans', 'k-means++', 'random', 'random_from_data'])
def test_every_init_fits(init_params):
    X, *_ = random_mixture_data(900, d=3, k=3, seed=4)
    gm = GaussianMixture(3, init_params=init_params, random_state=0, max_iter=300).fit(X)
    assert np.isfinite(gm.score(X))
    assert np.array_equal(gm.fit_predict(X), gm.predict(X))


def test_param_tol_is_the_papers_second_rule():
    X, *_ = random_mixture_data(2000, d=4, k=3, seed=5, separation=1.0)
    by_ll = GaussianMixture(3, tol=1e-10, max_iter=500, random_state=0).fit(X)
    by_param = GaussianMixture(3, tol=1e-10, param_tol=1e-2, max_iter=500, random_state=0).fit(X)
    assert by_ll.stop_rule_ == 'log_likelihood'
    assert by_param.stop_rule_ == 'parameters' and by_param.converged_
    assert by_param.n_iter_ < by_ll.n_iter_


def test_warns_when_not_converged():
    X, *_ = random_mixture_data(500, d=3, seed=6, separation=0.5)
    with pytest.warns(ConvergenceWarning, match='did not converge'):
        gm = GaussianMixture(3, max_iter=2, tol=1e-12, random_state=0).fit(X)
    assert not gm.converged_ and gm.n_iter_ == 2


@pytest.mark.parametrize('covariance_type', ['full', 'tied', 'diag'])
def test_constant_signal_does_not_break_it(covariance_type):
    rng = np.random.default_rng(0)
    X = rng.normal(size=(400, 4))
    X[:, 2] = 0.25  # e.g. z while a face lies on a plane
    gm = GaussianMixture(3, covariance_type=covariance_type, random_state=0).fit(X)
    assert np.all(np.isfinite(gm.score_samples(X)))
    var = full_covariances(gm)[:, 2, 2]
    assert_allclose(var, 1e-6, rtol=1e-3)


def test_clear_errors():
    X = np.random.default_rng(0).normal(size=(10, 3))
    with pytest.raises(TrainingError, match='n_components = 3, n_samples = 2'):
        GaussianMixture(3).fit(X[:2])
    with pytest.raises(TrainingError, match=r'1 sample\(s\).*minimum of 2'):
        GaussianMixture(1).fit(X[:1])
    bad = X.copy()
    bad[4, 1] = np.nan
    with pytest.raises(TrainingError, match='NaN or infinity in 1 row.*row 4'):
        GaussianMixture(2).fit(bad)
    with pytest.raises(TrainingError, match='Expected a 2-D array'):
        GaussianMixture(2).fit(X[:, 0])
    with pytest.raises(TrainingError, match="'covariance_type' parameter of GaussianMixture"):
        GaussianMixture(2, covariance_type='ball').fit(X)
    with pytest.raises(TrainingError, match=r"'tol' parameter .* range \[0.0, inf\)\. Got -1"):
        GaussianMixture(2, tol=-1).fit(X)
    with pytest.raises(TrainingError, match='not fitted'):
        GaussianMixture(2).score_samples(X)
    gm = GaussianMixture(2, random_state=0).fit(X)
    with pytest.raises(FeatureError, match=r'expecting 3 features.*\(n_samples, 3\)'):
        gm.score_samples(X[:, :2])
    with pytest.raises(FeatureError, match='Reshape your data'):
        gm.predict(X[0])
    with pytest.raises(TrainingError, match='Complex data not supported'):
        GaussianMixture(2).fit(X + 1j)  # never silently drop the imaginary part
    with pytest.raises(FeatureError, match='Complex data not supported'):
        gm.score_samples(X + 1j)
    sparse = pytest.importorskip('scipy.sparse')
    with pytest.raises(TrainingError, match=r'sparse input is not supported.*toarray'):
        GaussianMixture(2).fit(sparse.csr_matrix(X))
    with pytest.raises(TrainingError, match=r'0 feature\(s\)'):
        GaussianMixture(2).fit(np.empty((10, 0)))
    assert X.shape[0] >= 8 and gm.bic(X) > gm.aic(X)  # BIC's log(n) > AIC's 2 for n >= 8
    assert gm._n_parameters() == 2 * 6 + 2 * 3 + 1


def test_kmeans_finds_separated_clusters():
    rng = np.random.default_rng(1)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    X = np.vstack([rng.normal(c, 0.5, (100, 2)) for c in centres])
    labels, found = kmeans(X, 4, random_state=0)
    nearest = [int(np.argmin(np.linalg.norm(found - c, axis=1))) for c in centres]
    assert sorted(nearest) == [0, 1, 2, 3]
    for block in range(4):
        assert len(set(labels[block * 100:(block + 1) * 100].tolist())) == 1


@pytest.mark.parametrize('covariance_type', COVARIANCE_TYPES)
def test_stacked_fast_path_equals_each_mixture(covariance_type):
    rng = np.random.default_rng(2)
    mixtures = [GaussianMixture(k, covariance_type=covariance_type, random_state=0).fit(
        random_mixture_data(600, d=5, k=3, seed=s)[0]) for s, k in ((0, 3), (1, 2), (2, 1))]
    shift, scale = rng.normal(size=5), rng.uniform(0.5, 3.0, 5)
    stacked = StackedMixtures(mixtures, shift, scale)
    X_raw = rng.normal(size=(50, 5)) * scale + shift
    expected = np.column_stack([m.score_samples((X_raw - shift) / scale) for m in mixtures])
    expected -= np.sum(np.log(scale))
    assert_allclose(stacked.score(X_raw, chunk=16), expected, rtol=1e-10, atol=1e-10)
    for x, row in zip(X_raw[:5], expected[:5]):
        assert_allclose(stacked.score_one(x), row, rtol=1e-10, atol=1e-10)


def test_stacked_univariate_equals_sum_of_signals():
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.normal(size=500), rng.exponential(size=500)])
    groups = [[GaussianMixture(k, random_state=0).fit(X[:, [j]] + g) for j in range(2)]
              for g, k in ((0.0, 3), (1.0, 2))]
    shift, scale = np.array([1.0, -2.0]), np.array([2.0, 0.5])
    stacked = StackedUnivariateMixtures(groups, shift, scale)
    X_raw = X[:40] * scale + shift
    Z = (X_raw - shift) / scale
    expected = np.column_stack([sum(m.score_samples(Z[:, [j]]) for j, m in enumerate(row))
                                for row in groups]) - np.sum(np.log(scale))
    assert_allclose(stacked.score(X_raw), expected, rtol=1e-10, atol=1e-10)
    assert_allclose(stacked.score_one(X_raw[3]), expected[3], rtol=1e-10, atol=1e-10)


def test_from_parameters_refuses_non_positive_definite():
    with pytest.raises(TrainingError, match='not positive definite'):
        GaussianMixture.from_parameters([1.0], [[0.0, 0.0]], [[[1.0, 2.0], [2.0, 1.0]]])
    gm = GaussianMixture.from_parameters([0.4, 0.6], [[0.0], [3.0]], [[[1.0]], [[2.0]]])
    x = np.array([[0.5], [2.0]])
    expected = np.log(0.4 * multivariate_normal(0.0, 1.0).pdf(x[:, 0])
                      + 0.6 * multivariate_normal(3.0, 2.0).pdf(x[:, 0]))
    assert_allclose(gm.score_samples(x), expected, rtol=1e-12)


def test_max_iter_zero_keeps_the_given_precisions_with_an_upper_cholesky_factor():
    X, weights, means, covariances = random_mixture_data(400, d=3, k=3, seed=8)
    precisions = np.linalg.inv(covariances)
    for covariance_type, given in (('full', precisions), ('tied', precisions[0])):
        gm = GaussianMixture(3, covariance_type=covariance_type, max_iter=0,
                             precisions_init=given, random_state=0).fit(X)
        U = gm.precisions_cholesky_
        assert_allclose(np.tril(U, -1), 0.0, atol=0.0)  # upper triangular, as documented
        assert_allclose(U @ np.swapaxes(U, -1, -2), given, rtol=1e-12)
        assert_allclose(gm.precisions_, given, rtol=1e-12)
        assert_allclose(np.linalg.inv(gm.covariances_), given, rtol=1e-10)
        assert gm.n_iter_ == 0 and not gm.converged_


def test_all_three_inits_given_run_neither_kmeans_nor_an_extra_m_step(monkeypatch):
    import cf_recognition.core.mixture.base as base
    import cf_recognition.core.mixture.gaussian as gaussian
    X, weights, means, covariances = random_mixture_data(600, d=3, k=3, seed=9)
    calls = {'m_step': 0}
    m_step = gaussian.gaussian_parameters_T

    def counting(*args, **kwargs):
        calls['m_step'] += 1
        return m_step(*args, **kwargs)

    def no_kmeans(*args, **kwargs):
        raise AssertionError('k-means ran although every *_init was given')

    monkeypatch.setattr(gaussian, 'gaussian_parameters_T', counting)
    monkeypatch.setattr(base, '_kmeans_T', no_kmeans)
    gm = GaussianMixture(3, weights_init=weights, means_init=means,
                         precisions_init=np.linalg.inv(covariances), random_state=0).fit(X)
    assert calls['m_step'] == gm.n_iter_ > 0  # one M-step per EM iteration, none more
    calls['m_step'] = 0
    # with one of them missing, the initialisation runs: one M-step more
    with pytest.raises(AssertionError, match='k-means ran'):
        GaussianMixture(3, means_init=means, random_state=0).fit(X)


def test_not_fitted_error_is_value_and_attribute_error():
    from cf_recognition.errors import NotFittedError
    gm = GaussianMixture(2)
    for call in (lambda: gm.predict(np.zeros((2, 2))), lambda: gm.sample(3)):
        with pytest.raises(NotFittedError, match="not fitted yet. Call 'fit'") as info:
            call()
        assert isinstance(info.value, ValueError) and isinstance(info.value, AttributeError)
        assert isinstance(info.value, TrainingError)
    assert not hasattr(gm, 'precisions_')  # the property raises AttributeError: hasattr works
    assert issubclass(ConvergenceWarning, UserWarning)


def test_weights_init_checks():
    X, *_ = random_mixture_data(200, d=2, k=2, seed=10)
    with pytest.raises(TrainingError, match=r"'weights' should have the shape of \(2,\)"):
        GaussianMixture(2, weights_init=[0.2, 0.3, 0.5]).fit(X)
    with pytest.raises(TrainingError, match=r'min value -0\.50000, max value 1\.50000'):
        GaussianMixture(2, weights_init=[-0.5, 1.5]).fit(X)
    with pytest.raises(TrainingError, match=r'normalized, but got sum\(weights\) = 0\.90000'):
        GaussianMixture(2, weights_init=[0.4, 0.5]).fit(X)
    with pytest.raises(TrainingError, match="'tied precision' should be symmetric, positive"):
        GaussianMixture(2, covariance_type='tied', precisions_init=-np.eye(2)).fit(X)


@pytest.mark.parametrize('covariance_type', COVARIANCE_TYPES)
def test_float32_stays_float32_and_agrees_with_float64(covariance_type):
    X, *_ = random_mixture_data(1500, d=4, k=3, seed=11)
    gm64 = GaussianMixture(3, covariance_type=covariance_type, random_state=0).fit(X)
    gm32 = GaussianMixture(3, covariance_type=covariance_type, random_state=0).fit(
        X.astype(np.float32))
    for name in ('weights_', 'means_', 'covariances_', 'precisions_cholesky_', 'precisions_'):
        assert getattr(gm32, name).dtype == np.float32, name
    assert gm32.score_samples(X.astype(np.float32)).dtype == np.float32
    assert gm32.score_samples(X).dtype == np.float64  # float64 input scores in float64
    assert_allclose(gm32.means_, gm64.means_, rtol=1e-3, atol=1e-3)
    assert abs(gm32.score(X) - gm64.score(X)) < 1e-3
    # the fast path computes in float64 from the float32 parameters
    stacked = StackedMixtures([gm32, gm64])
    assert stacked.score(X[:5]).dtype == np.float64
    assert_allclose(stacked.score(X[:5])[:, 0], gm32.score_samples(X[:5]), rtol=1e-5)


def test_warm_start_continues_where_the_last_fit_stopped():
    X, *_ = random_mixture_data(800, d=3, k=3, seed=12, separation=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', ConvergenceWarning)
        five = GaussianMixture(3, max_iter=5, tol=0.0, random_state=1).fit(X)
        warm = GaussianMixture(3, max_iter=2, tol=0.0, random_state=1, warm_start=True)
        warm.fit(X)
        warm.set_params(max_iter=3).fit(X)
    assert_allclose(warm.means_, five.means_, rtol=1e-12)
    assert_allclose(warm.covariances_, five.covariances_, rtol=1e-12)


@pytest.mark.parametrize('covariance_type', COVARIANCE_TYPES)
def test_sample_draws_from_the_fitted_mixture(covariance_type):
    X, *_ = random_mixture_data(3000, d=2, k=2, seed=13, separation=6.0)
    gm = GaussianMixture(2, covariance_type=covariance_type, random_state=0).fit(X)
    S, y = gm.sample(40000)
    assert S.shape == (40000, 2) and y.shape == (40000,)
    assert_allclose(np.bincount(y) / 40000, gm.weights_, atol=0.01)
    covs = full_covariances(gm)
    for j in range(2):
        assert_allclose(S[y == j].mean(axis=0), gm.means_[j], atol=0.05 * np.sqrt(covs[j].max()))
        assert_allclose(np.cov(S[y == j].T), covs[j], atol=0.05 * covs[j].max())
    again, _ = gm.sample(5)
    assert_allclose(again, gm.sample(5)[0])  # an int random_state: the same draws each call
    with pytest.raises(TrainingError, match="Invalid value for 'n_samples'"):
        gm.sample(0)


def test_verbose_prints_scikit_learns_progress_lines(capsys):
    X, *_ = random_mixture_data(300, d=2, k=2, seed=14)
    with pytest.warns(ConvergenceWarning):
        GaussianMixture(2, verbose=2, verbose_interval=1, max_iter=3, tol=0.0,
                        random_state=0).fit(X)
    out = capsys.readouterr().out.splitlines()
    assert out[0] == 'Initialization 0'
    assert [line.split('\t')[0] for line in out[1:4]] == [
        '  Iteration 1', '  Iteration 2', '  Iteration 3']
    assert out[4].startswith('Initialization did not converge. time lapse')


def test_get_params_clone_and_grid_search():
    base = pytest.importorskip('sklearn.base')
    model_selection = pytest.importorskip('sklearn.model_selection')
    gm = GaussianMixture(2, covariance_type='tied', param_tol=1e-3, random_state=0)
    params = gm.get_params()
    assert params['covariance_type'] == 'tied' and params['param_tol'] == 1e-3
    assert set(params) == {'n_components', 'covariance_type', 'tol', 'reg_covar', 'max_iter',
                           'n_init', 'init_params', 'weights_init', 'means_init',
                           'precisions_init', 'random_state', 'warm_start', 'verbose',
                           'verbose_interval', 'param_tol', 'covariance_prior',
                           'prior_strength'}
    twin = base.clone(gm)
    assert twin is not gm and twin.get_params() == params and not hasattr(twin, 'means_')
    with pytest.raises(ValueError, match="Invalid parameter 'colour'"):
        gm.set_params(colour='red')
    X, *_ = random_mixture_data(600, d=2, k=3, seed=15)
    search = model_selection.GridSearchCV(
        GaussianMixture(random_state=0),
        {'n_components': [1, 3], 'covariance_type': ['full', 'spherical']}, cv=3).fit(X)
    assert search.best_params_['n_components'] == 3  # three components generated the data
    assert search.best_estimator_.means_.shape == (3, 2)
    pipeline = pytest.importorskip('sklearn.pipeline')
    preprocessing = pytest.importorskip('sklearn.preprocessing')
    pipe = pipeline.make_pipeline(preprocessing.StandardScaler(),
                                  GaussianMixture(random_state=0))
    pipe.set_params(gaussianmixture__n_components=3,
                    gaussianmixture__covariance_type='diag').fit(X)
    assert pipe[-1].covariances_.shape == (3, 2)
    assert np.isfinite(pipe.score(X))

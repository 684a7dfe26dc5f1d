"""Gaussian mixtures: the covariance maths of the four types, and :class:`GaussianMixture`.

As scikit-learn's ``_gaussian_mixture`` module: the functions below are the E- and M-step
maths per covariance type; the estimator at the end plugs them into the EM driver of
:mod:`cf_recognition.core.mixture.base`.

Shapes (n samples, d features, k components) per ``covariance_type``:

=========== ======================== =================================================
type        covariances / precisions precisions_cholesky
=========== ======================== =================================================
'full'      (k, d, d)                (k, d, d), upper triangular U, U U^T = precision
'tied'      (d, d), one for all k    (d, d), upper triangular
'diag'      (k, d)                   (k, d), 1 / standard deviation
'spherical' (k,), one variance per k (k,), 1 / standard deviation
=========== ======================== =================================================

Samples are handled as columns ``XT`` (d, n): every reduction over components is then a
contiguous row operation. ``cache`` is ``XT**2`` (d, n) for 'diag' and 'spherical' (computed
once per fit, reused by every E- and M-step), None for the others.
"""
from __future__ import annotations

import math

import numpy as np

from cf_recognition.core.covariance_prior import map_covariances
from cf_recognition.core.mixture.base import BaseMixture, _is_int
from cf_recognition.core.mixture.kmeans import as_generator
from cf_recognition.errors import TrainingError

__all__ = ['GaussianMixture', 'COVARIANCE_TYPES', 'covariance_shape', 'precision_cholesky',
           'precision_cholesky_from_precisions', 'log_det_cholesky', 'log_gaussian_prob_T',
           'gaussian_parameters_T', 'precisions_from_cholesky', 'full_precision_cholesky',
           'n_covariance_parameters', 'check_weights', 'check_means', 'check_precisions',
           'cache_for', 'ILL_DEFINED']

COVARIANCE_TYPES = ('full', 'tied', 'diag', 'spherical')
LOG_2PI = math.log(2.0 * math.pi)

ILL_DEFINED = ('Fitting the mixture model failed because some components have ill-defined '
               'empirical covariance (for instance caused by singleton or collapsed samples). '
               'Try to decrease the number of components, increase reg_covar, or scale the '
               'input data.')


def covariance_shape(covariance_type: str, k: int, d: int) -> tuple:
    """Shape of the covariances (and precisions) of k components in d features."""
    return {'full': (k, d, d), 'tied': (d, d), 'diag': (k, d), 'spherical': (k,)}[
        covariance_type]


def cache_for(XT: np.ndarray, covariance_type: str) -> np.ndarray | None:
    """What every E- and M-step of one fit reuses: XT**2 for 'diag' and 'spherical'."""
    return XT * XT if covariance_type in ('diag', 'spherical') else None


def _ill_defined(dtype) -> TrainingError:
    extra = (' The numerical accuracy can also be improved by passing float64 data instead '
             'of float32.') if dtype == np.float32 else ''
    return TrainingError(ILL_DEFINED + extra)


def precision_cholesky(covariances: np.ndarray, covariance_type: str) -> np.ndarray:
    """Upper-triangular U with U U^T = inverse covariance (scikit-learn's convention).

    Same shape as ``covariances``. Raises TrainingError (a ValueError) when a covariance is not
    positive definite.
    """
    if covariance_type in ('full', 'tied'):
        try:
            cov_chol = np.linalg.cholesky(covariances)  # lower L, batched for 'full'
        except np.linalg.LinAlgError as err:
            raise _ill_defined(covariances.dtype) from err
        eye = np.broadcast_to(np.eye(covariances.shape[-1], dtype=covariances.dtype),
                              covariances.shape)
        # inv(L)^T is upper, and inv(L)^T inv(L) = inv(L L^T)
        return np.swapaxes(np.linalg.solve(cov_chol, eye), -1, -2)
    if not np.all(covariances > 0.0):
        raise _ill_defined(covariances.dtype)
    return 1.0 / np.sqrt(covariances)


def precision_cholesky_from_precisions(precisions: np.ndarray,
                                       covariance_type: str) -> np.ndarray:
    """Upper-triangular U with U U^T = precision, from the precisions themselves.

    For 'full' / 'tied' the rows and columns are reversed around a lower Cholesky
    factorisation (J P J = L L^T gives U = J L J, upper, with U U^T = P; J the exchange
    matrix): the same factor :func:`precision_cholesky` gives from the covariances.
    """
    if covariance_type in ('full', 'tied'):
        flipped = precisions[..., ::-1, ::-1]
        return np.ascontiguousarray(np.linalg.cholesky(flipped)[..., ::-1, ::-1])
    return np.sqrt(precisions)


def precisions_from_cholesky(precisions_chol: np.ndarray, covariance_type: str) -> np.ndarray:
    """U U^T ('full', 'tied') or U**2 ('diag', 'spherical'), same shape."""
    if covariance_type in ('full', 'tied'):
        return precisions_chol @ np.swapaxes(precisions_chol, -1, -2)
    return precisions_chol ** 2


def log_det_cholesky(precisions_chol: np.ndarray, covariance_type: str,
                     n_features: int) -> np.ndarray | float:
    """log det of the precision Cholesky factor: (k,) per component, a scalar for 'tied'."""
    if covariance_type in ('full', 'tied'):
        return np.sum(np.log(np.diagonal(precisions_chol, axis1=-2, axis2=-1)), axis=-1)
    if covariance_type == 'diag':
        return np.sum(np.log(precisions_chol), axis=-1)
    return n_features * np.log(precisions_chol)


def full_precision_cholesky(precisions_chol: np.ndarray, covariance_type: str, k: int,
                            d: int) -> np.ndarray:
    """The precision Cholesky factors of any type as k full (d, d) factors, float64."""
    pc = np.asarray(precisions_chol, dtype=np.float64)
    if covariance_type == 'full':
        return pc
    if covariance_type == 'tied':
        return np.broadcast_to(pc, (k, d, d)).copy()
    if covariance_type == 'diag':
        return pc[:, :, None] * np.eye(d)[None]
    return pc[:, None, None] * np.eye(d)[None]


def log_gaussian_prob_T(XT: np.ndarray, means: np.ndarray, precisions_chol: np.ndarray,
                        covariance_type: str, cache: np.ndarray | None = None) -> np.ndarray:
    """log N(x_i; mu_k, Sigma_k) for every component and sample -> (k, n).

    XT : (d, n) samples as columns, means : (k, d), precisions_chol as in the module table,
    cache : XT**2 for 'diag' / 'spherical' (else computed here).
    """
    d, n = XT.shape
    k = means.shape[0]
    log_det = log_det_cholesky(precisions_chol, covariance_type, d)
    if covariance_type == 'full':
        # All components in one matmul: rows (k, e) of W XT are (x P_k)_e; minus (mu_k P_k)_e.
        W = np.swapaxes(precisions_chol, 1, 2).reshape(k * d, d)
        b = np.einsum('kd,kde->ke', means, precisions_chol).reshape(k * d, 1)
        Y = W @ XT
        Y -= b
        np.square(Y, out=Y)
        maha = Y.reshape(k, d, n).sum(axis=1)
    elif covariance_type == 'tied':
        Y = precisions_chol.T @ XT  # (d, n): x P
        b = means @ precisions_chol  # (k, d): mu_k P
        D = Y[None, :, :] - b[:, :, None]
        np.square(D, out=D)
        maha = D.sum(axis=1)
    else:
        if cache is None:
            cache = XT * XT
        if covariance_type == 'diag':
            precisions = precisions_chol ** 2
            maha = precisions @ cache
            maha -= (2.0 * means * precisions) @ XT
            maha += np.sum(means ** 2 * precisions, axis=1)[:, None]
        else:  # spherical: precision * |x - mu|^2
            precisions = precisions_chol ** 2
            maha = means @ XT
            maha *= -2.0
            maha += cache.sum(axis=0)[None, :]
            maha += np.sum(means ** 2, axis=1)[:, None]
            maha *= precisions[:, None]
    maha *= -0.5
    maha += np.reshape(log_det - 0.5 * d * LOG_2PI, (-1, 1))
    return maha


def gaussian_parameters_T(XT: np.ndarray, resp: np.ndarray, reg_covar: float,
                          covariance_type: str, cache: np.ndarray | None = None):
    """M-step from responsibilities, samples as columns.

    XT : (d, n), resp : (k, n) -> nk (k,), means (k, d), covariances (module table).
    """
    nk = resp.sum(axis=1) + 10.0 * np.finfo(resp.dtype).eps
    means = (resp @ XT.T) / nk[:, None]
    k, d = means.shape
    if covariance_type == 'full':
        covariances = np.empty((k, d, d), dtype=XT.dtype)
        for j in range(k):
            diff = XT - means[j][:, None]
            cov = (diff * resp[j]) @ diff.T
            cov /= nk[j]
            cov.flat[::d + 1] += reg_covar
            covariances[j] = cov
    elif covariance_type == 'tied':
        covariances = XT @ XT.T
        covariances -= (nk * means.T) @ means
        covariances /= nk.sum()
        covariances.flat[::d + 1] += reg_covar
    else:
        if cache is None:
            cache = XT * XT
        covariances = (resp @ cache.T) / nk[:, None] - means ** 2 + reg_covar
        if covariance_type == 'spherical':
            covariances = covariances.mean(axis=1)
    return nk, means, covariances


def n_covariance_parameters(covariance_type: str, k: int, d: int) -> int:
    """Free parameters of the covariances of k components in d features."""
    return {'full': k * d * (d + 1) // 2, 'tied': d * (d + 1) // 2, 'diag': k * d,
            'spherical': k}[covariance_type]


def _check_shape(value: np.ndarray, shape: tuple, name: str) -> None:
    if value.shape != shape:
        raise TrainingError(f"The parameter '{name}' should have the shape of {shape}, "
                            f'but got {value.shape}')


def check_weights(weights, k: int, dtype) -> np.ndarray:
    """User weights (k,) in [0, 1] summing to 1 (scikit-learn's checks and messages)."""
    w = _as_float(weights, 'weights', dtype)
    _check_shape(w, (k,), 'weights')
    if np.any(w < 0.0) or np.any(w > 1.0):
        # (scikit-learn's message prints the minimum as "max value" and the maximum as
        # "min value"; this one labels them as they are)
        raise TrainingError("The parameter 'weights' should be in the range [0, 1], but got "
                            f'min value {np.min(w):.5f}, max value {np.max(w):.5f}')
    atol = 1e-6 if w.dtype == np.float32 else 1e-8
    if not abs(1.0 - float(np.sum(w))) <= atol:
        raise TrainingError("The parameter 'weights' should be normalized, but got "
                            f'sum(weights) = {np.sum(w):.5f}')
    return w


def check_means(means, k: int, d: int, dtype) -> np.ndarray:
    """User means (k, d)."""
    m = _as_float(means, 'means', dtype)
    _check_shape(m, (k, d), 'means')
    return m


def check_precisions(precisions, covariance_type: str, k: int, d: int, dtype) -> np.ndarray:
    """User precisions of the type's shape: symmetric positive definite, or positive."""
    name = f'{covariance_type} precision'
    p = _as_float(precisions, name, dtype)
    _check_shape(p, covariance_shape(covariance_type, k, d), name)
    if covariance_type in ('full', 'tied'):
        mats = p.reshape(-1, d, d)
        if not (np.allclose(mats, np.swapaxes(mats, 1, 2))
                and np.all(np.linalg.eigvalsh(mats) > 0.0)):
            raise TrainingError(f"'{name}' should be symmetric, positive-definite")
    elif np.any(p <= 0.0):
        raise TrainingError(f"'{name}' should be positive")
    return p


def _as_float(value, name: str, dtype) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as err:
        raise TrainingError(f"The parameter '{name}' is not a numeric array: {err}") from err
    if not np.all(np.isfinite(a)):
        raise TrainingError(f"The parameter '{name}' holds NaN or inf")
    return a


# --------------------------------------------------------------------------------------------
# the estimator
# --------------------------------------------------------------------------------------------

class GaussianMixture(BaseMixture):
    """Gaussian mixture fitted by EM, with scikit-learn's API and semantics.

    Parameters
    ----------
    n_components : int, default 3 (scikit-learn's default is 1)
    covariance_type : {'full', 'tied', 'diag', 'spherical'}, default 'full'
    tol : float, default 1e-3
        Stop when the mean log-likelihood per sample changes by less than ``tol``.
    reg_covar : float, default 1e-6
        Added to the diagonal of every covariance, so a component in which a signal is
        (almost) constant stays positive definite.
    max_iter : int, default 100 (0: the initial parameters, unfitted)
    n_init : int, default 1
        Number of initialisations; the one with the highest final lower bound is kept.
    init_params : {'kmeans', 'k-means++', 'random', 'random_from_data'}
        'kmeans' is a small k-means, k-means++ seeded, written in numpy (scikit-learn runs
        its ``KMeans``: same algorithm, other random draws).
    weights_init : (k,), means_init : (k, d), precisions_init : shape as covariances, optional
        User-given starting point; each overrides what ``init_params`` gives, and with all
        three given no initialisation runs at all.
    random_state : None, int, numpy Generator or RandomState
    warm_start : bool, default False
        Start each fit from the previous fit's parameters (one run, ``n_init`` ignored).
    verbose : int, default 0 (1: per initialisation and iteration; 2: with times and changes)
    verbose_interval : int, default 10 (iterations between progress lines)
    param_tol : float or None, default None
        The paper's second stopping rule: also stop when no weight, mean or covariance entry
        changed by more than ``param_tol`` in the last iteration. None switches it off.
    covariance_prior : (d, d) or (d,), optional; prior_strength : float, default 0
        MAP EM ('full', 'diag'): an inverse-Wishart prior pulls every component's covariance
        towards ``covariance_prior`` with the weight of ``prior_strength`` pseudo-samples
        (:mod:`cf_recognition.core.covariance_prior`); 0 is maximum likelihood.

    Attributes
    ----------
    weights_ : (k,), means_ : (k, d), covariances_, precisions_, precisions_cholesky_ (shapes
    in the module table; the Cholesky factors upper triangular), converged_ : bool,
    n_iter_ : int, lower_bound_ : float (mean log-likelihood per sample of the parameters
    before the last M-step, scikit-learn's definition), lower_bounds_ : list of float (per
    iteration of the best initialisation), stop_rule_ : 'log_likelihood' | 'parameters' |
    'max_iter' | 'loaded', n_features_in_ : int. Float32 data gives float32 parameters.
    """

    def __init__(self, n_components: int = 3, *, covariance_type: str = 'full',
                 tol: float = 1e-3, reg_covar: float = 1e-6, max_iter: int = 100,
                 n_init: int = 1, init_params: str = 'kmeans', weights_init=None,
                 means_init=None, precisions_init=None, random_state=None,
                 warm_start: bool = False, verbose: int = 0, verbose_interval: int = 10,
                 param_tol: float | None = None, covariance_prior=None,
                 prior_strength: float = 0.0):
        self.n_components = n_components
        self.covariance_type = covariance_type
        self.tol = tol
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_init = n_init
        self.init_params = init_params
        self.weights_init = weights_init
        self.means_init = means_init
        self.precisions_init = precisions_init
        self.random_state = random_state
        self.warm_start = warm_start
        self.verbose = verbose
        self.verbose_interval = verbose_interval
        self.param_tol = param_tol
        self.covariance_prior = covariance_prior
        self.prior_strength = prior_strength

    def _check_parameters(self, X: np.ndarray) -> None:
        self._check_base_parameters()
        if self.covariance_type not in COVARIANCE_TYPES:
            raise self._invalid('covariance_type', f'a str among {set(COVARIANCE_TYPES)}')
        k, d = self.n_components, X.shape[1]
        if not (isinstance(self.prior_strength, (int, float, np.integer, np.floating))
                and self.prior_strength >= 0.0):
            raise self._invalid('prior_strength', 'a float in the range [0.0, inf)')
        if self.prior_strength > 0.0:
            if self.covariance_type not in ('full', 'diag'):
                raise TrainingError("prior_strength > 0 (the inverse-Wishart prior) is for "
                                    "covariance_type 'full' or 'diag'")
            if self.covariance_prior is None:
                raise TrainingError('prior_strength > 0 needs a covariance_prior (the target '
                                    'covariance)')
            target = np.asarray(self.covariance_prior, dtype=np.float64)
            if target.shape not in ((d,), (d, d)) or not np.all(np.isfinite(target)):
                raise TrainingError(f'covariance_prior must be a finite ({d},) or ({d}, {d}) '
                                    f'array, got {target.shape}')
        self._weights_init = (None if self.weights_init is None
                              else check_weights(self.weights_init, k, X.dtype))
        self._means_init = (None if self.means_init is None
                            else check_means(self.means_init, k, d, X.dtype))
        self._precisions_init = (None if self.precisions_init is None
                                 else check_precisions(self.precisions_init,
                                                       self.covariance_type, k, d, X.dtype))

    # -- the component maths the EM driver calls -------------------------------------------
    def _cache(self, XT):
        return cache_for(XT, self.covariance_type)

    def _log_prob_T(self, XT, means, precisions_chol, cache):
        return log_gaussian_prob_T(XT, means, precisions_chol, self.covariance_type, cache)

    def _m_step_T(self, XT, resp, cache):
        nk, means, covariances = gaussian_parameters_T(XT, resp, self.reg_covar,
                                                       self.covariance_type, cache)
        if self.prior_strength > 0.0:  # MAP M-step (core/covariance_prior.py)
            covariances = map_covariances(covariances, nk, self.covariance_prior,
                                          self.prior_strength).astype(covariances.dtype)
        return nk, means, covariances

    def _precision_cholesky(self, covariances):
        return precision_cholesky(covariances, self.covariance_type)

    def _initialize(self, XT: np.ndarray, cache, shift: np.ndarray, rng: np.random.Generator):
        """Starting parameters -> (weights, means, covariances, precisions_chol), centred.

        With all three ``*_init`` given, neither the initialisation nor an M-step runs.
        """
        w, m, p = self._weights_init, self._means_init, self._precisions_init
        cov_type = self.covariance_type
        if w is None or m is None or p is None:
            resp = self._initial_responsibilities(XT, rng)
            nk, means, covariances = gaussian_parameters_T(XT, resp, self.reg_covar,
                                                           cov_type, cache)
            weights = nk / XT.shape[1]
        if w is not None:
            weights = w.copy()
        if m is not None:
            means = m - shift
        if p is None:
            return weights, means, covariances, precision_cholesky(covariances, cov_type)
        if cov_type in ('full', 'tied'):
            covariances = np.linalg.inv(p)
        else:
            covariances = 1.0 / p
        return weights, means, covariances, precision_cholesky_from_precisions(p, cov_type)

    # -- construction from stored parameters ----------------------------------------------
    @classmethod
    def from_parameters(cls, weights, means, covariances, covariance_type: str = 'full',
                        **params) -> GaussianMixture:
        """A fitted mixture from stored parameters (e.g. a model file), float64.

        weights : (k,), means : (k, d), covariances : shape as in the module table.
        Raises TrainingError when shapes disagree or a covariance is not positive definite.
        """
        weights = np.array(weights, dtype=np.float64)
        means = np.array(means, dtype=np.float64)
        covariances = np.array(covariances, dtype=np.float64)
        if weights.ndim != 1 or means.ndim != 2 or means.shape[0] != weights.shape[0]:
            raise TrainingError(f'mixture shapes disagree: weights {weights.shape}, '
                                f'means {means.shape}')
        if covariance_type not in COVARIANCE_TYPES:
            raise TrainingError(f'covariance_type must be one of {COVARIANCE_TYPES}, '
                                f'got {covariance_type!r}')
        k, d = means.shape
        want = covariance_shape(covariance_type, k, d)
        if covariances.shape != want:
            raise TrainingError(f'covariances must have shape {want} for covariance_type='
                                f'{covariance_type!r}, got {covariances.shape}')
        gm = cls(n_components=k, covariance_type=covariance_type, **params)
        try:
            gm.precisions_cholesky_ = precision_cholesky(covariances, covariance_type)
        except TrainingError as err:
            raise TrainingError('a stored covariance is not positive definite') from err
        gm.weights_ = weights
        gm.means_ = means
        gm.covariances_ = covariances
        gm.converged_ = True
        gm.n_iter_ = 0
        gm.lower_bound_ = -np.inf
        gm.lower_bounds_ = []
        gm.stop_rule_ = 'loaded'
        gm.n_features_in_ = d
        return gm

    def with_added_variance(self, variance) -> GaussianMixture:
        """The mixture of ``x + b`` with ``b ~ N(0, diag(variance))`` independent of the
        component: every covariance plus ``diag(variance)`` (a Gaussian convolved with a
        Gaussian), means and weights unchanged. ``variance`` (d,) non-negative.

        Types stay where the sum is of the same form ('full', 'tied', 'diag'); 'spherical'
        becomes 'diag' unless ``variance`` is the same on every axis.
        """
        self._check_is_fitted()
        k, d = self.means_.shape
        add = np.asarray(variance, dtype=np.float64)
        if add.shape != (d,) or not np.all(np.isfinite(add)) or np.any(add < 0.0):
            raise TrainingError(f'variance must be {d} finite non-negative numbers, '
                                f'got {add!r}')
        kind, cov = self.covariance_type, np.array(self.covariances_, dtype=np.float64)
        if kind in ('full', 'tied'):
            cov = cov + np.diag(add)
        elif kind == 'diag':
            cov = cov + add
        elif np.all(add == add[0]):
            cov = cov + add[0]
        else:
            kind, cov = 'diag', cov[:, None] + add
        return self._with_covariances(cov, kind)

    def with_added_covariance(self, covariance) -> GaussianMixture:
        """The mixture of ``x + b`` with ``b ~ N(0, covariance[j])`` added to component j
        (a Gaussian convolved with a Gaussian per component), means and weights unchanged.
        ``covariance`` (k, d, d) symmetric positive semi-definite; the result is 'full'
        (the mixture itself when nothing is added)."""
        self._check_is_fitted()
        k, d = self.means_.shape
        add = np.asarray(covariance, dtype=np.float64)
        if add.shape != (k, d, d) or not np.all(np.isfinite(add)) or \
                not np.allclose(add, add.transpose(0, 2, 1)):
            raise TrainingError(f'covariance must be {k} symmetric {d} x {d} finite matrices, '
                                f'got shape {add.shape}')
        if not add.any():
            return self
        kind, cov = self.covariance_type, np.array(self.covariances_, dtype=np.float64)
        full = (cov if kind == 'full' else np.repeat(cov[None], k, axis=0) if kind == 'tied'
                else np.eye(d) * cov[:, :, None] if kind == 'diag'
                else np.eye(d) * cov[:, None, None])
        return self._with_covariances(full + add, 'full')

    def with_block_inflated(self, features, factor: float) -> GaussianMixture:
        """The mixture with every component convolved with a zero-mean Gaussian whose
        covariance is ``factor - 1`` times the component's own covariance on ``features``
        (indices): that block of every covariance times ``factor``, the rest (and the
        cross terms) unchanged, means and weights unchanged. ``factor`` >= 1.

        'spherical' becomes 'diag' unless ``features`` holds every feature.
        """
        self._check_is_fitted()
        d = self.means_.shape[1]
        idx = np.unique(np.asarray(features, dtype=np.int64).ravel())
        f = float(factor)
        if idx.size == 0 or idx.min() < 0 or idx.max() >= d:
            raise TrainingError(f'features must be indices in [0, {d}), got {features!r}')
        if not (np.isfinite(f) and f >= 1.0):
            raise TrainingError(f'factor must be a finite number >= 1, got {factor!r}')
        kind, cov = self.covariance_type, np.array(self.covariances_, dtype=np.float64)
        if kind == 'full':
            cov[:, idx[:, None], idx[None, :]] *= f
        elif kind == 'tied':
            cov[idx[:, None], idx[None, :]] *= f
        elif kind == 'diag':
            cov[:, idx] *= f
        elif idx.size == d:
            cov = cov * f
        else:
            kind, cov = 'diag', np.repeat(cov[:, None], d, axis=1)
            cov[:, idx] *= f
        return self._with_covariances(cov, kind)

    def _with_covariances(self, cov: np.ndarray, kind: str) -> GaussianMixture:
        """This fitted mixture with other covariances (of type ``kind``), the rest kept."""
        params = {key: value for key, value in self.get_params().items()
                  if key not in ('n_components', 'covariance_type')}
        mix = type(self).from_parameters(self.weights_, self.means_, cov, kind, **params)
        mix.converged_, mix.n_iter_ = self.converged_, self.n_iter_
        mix.lower_bound_ = self.lower_bound_
        mix.lower_bounds_ = list(getattr(self, 'lower_bounds_', []))
        mix.stop_rule_ = getattr(self, 'stop_rule_', 'loaded')
        return mix

    # -- what a fitted mixture offers ------------------------------------------------------
    @property
    def precisions_(self) -> np.ndarray:
        """Precisions (inverse covariances), shaped as ``covariances_``."""
        return precisions_from_cholesky(self.precisions_cholesky_, self.covariance_type)

    def sample(self, n_samples: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Draw samples from the fitted mixture -> X (n_samples, d) float64, y (n_samples,).

        Drawn with ``random_state`` (an int gives the same draws every call, as in
        scikit-learn); samples come grouped by component, y the component of each.
        """
        self._check_is_fitted()
        if not (_is_int(n_samples) and n_samples >= 1):
            raise TrainingError(f"Invalid value for 'n_samples': {n_samples!r} . The sampling "
                                'requires at least one sample.')
        rng = as_generator(self.random_state)
        weights = self.weights_.astype(np.float64)
        counts = rng.multinomial(n_samples, weights / weights.sum())
        means = self.means_.astype(np.float64)
        covariances = self.covariances_.astype(np.float64)
        k, d = means.shape
        parts = []
        for j in range(k):
            z = rng.standard_normal((int(counts[j]), d))
            if self.covariance_type in ('full', 'tied'):
                cov = covariances[j] if self.covariance_type == 'full' else covariances
                parts.append(means[j] + z @ np.linalg.cholesky(cov).T)
            else:
                parts.append(means[j] + z * np.sqrt(covariances[j]))
        return np.vstack(parts), np.repeat(np.arange(k), counts)

    def _n_parameters(self) -> int:
        k, d = self.means_.shape
        return int(n_covariance_parameters(self.covariance_type, k, d) + k * d + k - 1)

    def bic(self, X) -> float:
        """Bayesian information criterion on X (n, d); lower is better."""
        X = self._check_fitted_input(X)
        return float(-2.0 * self.score(X) * X.shape[0] + self._n_parameters() * np.log(X.shape[0]))

    def aic(self, X) -> float:
        """Akaike information criterion on X (n, d); lower is better."""
        X = self._check_fitted_input(X)
        return float(-2.0 * self.score(X) * X.shape[0] + 2 * self._n_parameters())

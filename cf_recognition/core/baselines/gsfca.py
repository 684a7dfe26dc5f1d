"""GS-FCA: Takagi-Sugeno fuzzy models on fuzzy clusters tuned by the Gravitational Search Algorithm.

The paper's strongest rival (its reference [17]; its figures are in the paper's Tables 1 and 2,
which ``cf-recognition compare`` prints beside ours).

Design, per CF c (one model per CF, the paper's Eq. 3 mapping x -> y_c):

1. **Antecedents** — fuzzy c-means (Bezdek 1981, fuzzifier ``m`` = 2) on all standardised
   training inputs gives ``n_clusters`` centres v_i; the rule weights are the FCM memberships
   u_i(x) = d_i(x)^(-2/(m-1)) / sum_l d_l(x)^(-2/(m-1)), d_i = ||x - v_i|| (they sum to one, so
   they are already the normalised firing strengths of a Takagi-Sugeno model).
2. **Consequents** — Takagi & Sugeno (1985): rule i says y_i = a_i^T x + b_i; the model output
   is y_c(x) = sum_i u_i(x) (a_i^T x + b_i). The (a_i, b_i) are the least-squares solution
   (tiny ridge ``ridge`` * n_samples for conditioning) to the target y = 1 for the CF's samples
   and 0 for every other CF's samples, over ALL training samples.
3. **GSA** — Rashedi, Nezamabadi-pour & Saryazdi (2009), "GSA: A Gravitational Search
   Algorithm", Information Sciences 179: ``n_agents`` agents, each a candidate set of cluster
   centres (a point in R^(n_clusters x n_features)); agent 0 is the FCM solution, the others
   are FCM centres plus Gaussian noise (``init_spread``). The objective to minimise is the CF's
   TS model's **training error** — the mean squared error to the Eq. 3 target after the
   least-squares consequents for those centres — evaluated on a fixed stratified subsample of
   at most ``n_objective_samples`` (the FCM objective would only re-find the FCM optimum and
   says nothing about classification). Masses m_i = (f_i - worst) / (best - worst) normalised
   to sum 1; gravitational constant G(t) = G0 exp(-alpha t / T) with G0 = ``g0`` times the
   mean width of the search box (each feature's training range); the Kbest attracting agents
   shrink linearly from all agents to one; acceleration a_i = sum_{j in Kbest} rand_j G M_j
   (x_j - x_i) / (R_ij + eps); velocity v_i <- rand * v_i + a_i; positions clipped to the box.
   The best centres ever seen are kept (``gsa_history_`` is the best-so-far objective before
   the first move and after each of the ``n_iterations`` moves).
4. **Decision** — the CF whose model output y_c(x) is highest wins.

Settings are bounded so that a task A run (about 10^4 samples, 7 CFs) trains in seconds.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, solve

from cf_recognition.core.baselines._base import BaselineClassifier
from cf_recognition.errors import TrainingError

# -- fuzzy c-means ------------------------------------------------------------------------

def _squared_distances(Z: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """||z_k - v_i||^2, (n_samples, n_clusters), for Z (n, d) and centres (c, d)."""
    d2 = (np.einsum('ij,ij->i', Z, Z)[:, None] - 2.0 * Z @ centres.T
          + np.einsum('ij,ij->i', centres, centres)[None, :])
    return np.maximum(d2, 1e-12)


def fcm_memberships(Z: np.ndarray, centres: np.ndarray, m: float = 2.0) -> np.ndarray:
    """FCM memberships u_ik for fixed centres, (n_samples, n_clusters), rows summing to 1."""
    d2 = _squared_distances(Z, centres)
    # u_ik ∝ d_ik^(-2/(m-1)); scale by the row minimum first so nothing overflows.
    w = (d2.min(axis=1, keepdims=True) / d2) ** (1.0 / (m - 1.0))
    return w / w.sum(axis=1, keepdims=True)


def fcm_objective(Z: np.ndarray, centres: np.ndarray, m: float = 2.0) -> float:
    """J_m = sum_k sum_i u_ik^m ||z_k - v_i||^2 with the optimal memberships for ``centres``."""
    u = fcm_memberships(Z, centres, m)
    return float(np.sum(u ** m * _squared_distances(Z, centres)))


def fuzzy_c_means(Z: np.ndarray, n_clusters: int, m: float = 2.0, max_iter: int = 100,
                  tol: float = 1e-5, rng: np.random.Generator | None = None) -> np.ndarray:
    """Bezdek's alternating optimisation; returns centres (n_clusters, n_features).

    Initial centres are ``n_clusters`` distinct samples drawn with ``rng``; stops when no
    centre moves more than ``tol`` or after ``max_iter`` iterations.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    centres = Z[rng.choice(len(Z), size=n_clusters, replace=False)].copy()
    for _ in range(max_iter):
        um = fcm_memberships(Z, centres, m) ** m
        new = (um.T @ Z) / um.sum(axis=0)[:, None]
        shift = np.max(np.abs(new - centres))
        centres = new
        if shift <= tol:
            break
    return centres


# -- Takagi-Sugeno model ------------------------------------------------------------------

def _ts_regressors(Z: np.ndarray, centres: np.ndarray, m: float) -> np.ndarray:
    """Rows [u_1 (z, 1), ..., u_c (z, 1)], (n_samples, n_clusters * (n_features + 1))."""
    u = fcm_memberships(Z, centres, m)
    z1 = np.hstack([Z, np.ones((len(Z), 1))])
    return (u[:, :, None] * z1[:, None, :]).reshape(len(Z), -1)


def fit_ts_consequents(Z: np.ndarray, target: np.ndarray, centres: np.ndarray, m: float,
                       ridge: float) -> tuple[np.ndarray, float]:
    """Least-squares consequents for fixed centres: (theta (c*(d+1),), mean squared error)."""
    phi = _ts_regressors(Z, centres, m)
    gram = phi.T @ phi
    gram.flat[::gram.shape[0] + 1] += ridge * len(Z)
    try:
        theta = solve(gram, phi.T @ target, assume_a='pos')
    except LinAlgError:
        theta = np.linalg.lstsq(phi, target, rcond=None)[0]
    residual = phi @ theta - target
    return theta, float(np.mean(residual * residual))


# -- Gravitational Search Algorithm -------------------------------------------------------

@dataclass
class GSAResult:
    """Outcome of :func:`gravitational_search`."""

    best_position: np.ndarray   #: (n_dims,) best point seen
    best_objective: float       #: its objective value
    history: np.ndarray         #: (n_iterations + 1,) best-so-far objective, non-increasing


def gravitational_search(objective: Callable[[np.ndarray], float], initial: np.ndarray,
                         lower: np.ndarray, upper: np.ndarray, n_iterations: int,
                         rng: np.random.Generator, g0: float = 0.1, alpha: float = 10.0,
                         eps: float = 1e-12) -> GSAResult:
    """Minimise ``objective`` with Rashedi et al.'s GSA.

    Parameters
    ----------
    objective : position (n_dims,) -> float, to minimise
    initial : (n_agents, n_dims) starting positions
    lower, upper : (n_dims,) bounds of the search box (positions are clipped to it)
    g0 : G0 as a fraction of the mean box width; alpha : decay rate of G(t)
    """
    X = np.clip(np.array(initial, dtype=np.float64), lower, upper)
    n_agents = len(X)
    V = np.zeros_like(X)
    G0 = g0 * float(np.mean(upper - lower))
    fit = np.array([objective(x) for x in X])
    best = int(np.argmin(fit))
    best_x, best_f = X[best].copy(), float(fit[best])
    history = [best_f]
    for t in range(n_iterations):
        f_best, f_worst = fit.min(), fit.max()
        if f_worst > f_best:
            mass = (fit - f_worst) / (f_best - f_worst)
        else:
            mass = np.ones(n_agents)
        mass = mass / mass.sum()
        G = G0 * np.exp(-alpha * t / n_iterations)
        k_best = max(1, int(round(n_agents - (n_agents - 1) * t / max(n_iterations - 1, 1))))
        heavy = np.argsort(fit)[:k_best]
        diff = X[heavy][None, :, :] - X[:, None, :]                  # (agents, k, dims)
        dist = np.sqrt(np.einsum('akd,akd->ak', diff, diff))
        pull = rng.random((n_agents, k_best)) * G * mass[heavy][None, :] / (dist + eps)
        acceleration = np.einsum('ak,akd->ad', pull, diff)
        V = rng.random(X.shape) * V + acceleration
        X = np.clip(X + V, lower, upper)
        fit = np.array([objective(x) for x in X])
        i = int(np.argmin(fit))
        if fit[i] < best_f:
            best_x, best_f = X[i].copy(), float(fit[i])
        history.append(best_f)
    return GSAResult(best_x, best_f, np.asarray(history))


# -- the classifier -----------------------------------------------------------------------

class GSFCA(BaselineClassifier):
    """Per-CF Takagi-Sugeno models on GSA-tuned fuzzy clusters; highest output wins.

    Parameters
    ----------
    n_clusters : int
        Fuzzy clusters (= TS rules) per CF model (default 6).
    m : float
        FCM fuzzifier (default 2).
    n_agents, n_iterations : int
        GSA population and number of moves per CF (defaults 10 and 20).
    n_objective_samples : int
        Stratified subsample on which GSA evaluates the training error (default 2000); the
        final consequents use all samples.
    g0, alpha : float
        GSA's G0 (fraction of the mean search-box width) and decay (defaults 0.1, 10).
    init_spread : float
        Std of the noise added to the FCM centres for agents 1..n-1, standardised units.
    ridge : float
        Ridge term of the consequent least squares, times n_samples (default 1e-6).
    random_state : int
        Seed of FCM's initial centres, the subsample and GSA (fixed: deterministic fits).

    Attributes after ``fit``: ``centres_`` (n_cf, n_clusters, n_features) GSA-tuned centres,
    ``consequents_`` (n_cf, n_clusters * (n_features + 1)), ``fcm_centres_`` (n_clusters,
    n_features), ``gsa_history_`` (n_cf, n_iterations + 1) best-so-far training error per CF.
    """

    def __init__(self, n_clusters: int = 6, m: float = 2.0, n_agents: int = 10,
                 n_iterations: int = 20, n_objective_samples: int = 2000, g0: float = 0.1,
                 alpha: float = 10.0, init_spread: float = 0.3, ridge: float = 1e-6,
                 random_state: int = 0):
        if int(n_clusters) < 1 or int(n_agents) < 2 or int(n_iterations) < 0:
            raise TrainingError(f'n_clusters={n_clusters}, n_agents={n_agents}, n_iterations='
                                f'{n_iterations}: need n_clusters >= 1, n_agents >= 2, '
                                'n_iterations >= 0')
        if not m > 1:
            raise TrainingError(f'm={m!r}: the FCM fuzzifier must be > 1')
        self.n_clusters = int(n_clusters)
        self.m = float(m)
        self.n_agents = int(n_agents)
        self.n_iterations = int(n_iterations)
        self.n_objective_samples = int(n_objective_samples)
        self.g0 = float(g0)
        self.alpha = float(alpha)
        self.init_spread = float(init_spread)
        self.ridge = float(ridge)
        self.random_state = random_state

    def _objective_subsample(self, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Indices of a stratified subsample of at most n_objective_samples (all if fewer)."""
        n = len(y)
        if n <= self.n_objective_samples:
            return np.arange(n)
        keep = []
        for k in np.unique(y):
            idx = np.flatnonzero(y == k)
            take = max(1, int(round(len(idx) * self.n_objective_samples / n)))
            keep.append(rng.choice(idx, size=min(take, len(idx)), replace=False))
        return np.sort(np.concatenate(keep))

    def _fit(self, Z: np.ndarray, y: np.ndarray) -> None:
        n_cf, d = len(self.labels_), Z.shape[1]
        c = self.n_clusters
        if c > len(Z):
            raise TrainingError(f'n_clusters={c} exceeds the {len(Z)} training samples: '
                                'lower n_clusters')
        rng = np.random.default_rng(self.random_state)
        self.fcm_centres_ = fuzzy_c_means(Z, c, self.m, rng=rng)
        sub = self._objective_subsample(y, rng)
        Zs = Z[sub]
        lower = np.tile(Z.min(axis=0), c)
        upper = np.tile(Z.max(axis=0), c)
        self.centres_ = np.empty((n_cf, c, d))
        self.consequents_ = np.empty((n_cf, c * (d + 1)))
        self.gsa_history_ = np.empty((n_cf, self.n_iterations + 1))
        for k in range(n_cf):
            target_s = (y[sub] == k).astype(np.float64)

            def training_error(position, target_s=target_s):
                return fit_ts_consequents(Zs, target_s, position.reshape(c, d), self.m,
                                          self.ridge)[1]

            start = self.fcm_centres_.ravel()
            initial = start + self.init_spread * rng.standard_normal((self.n_agents, c * d))
            initial[0] = start
            result = gravitational_search(training_error, initial, lower, upper,
                                          self.n_iterations, rng, self.g0, self.alpha)
            centres = result.best_position.reshape(c, d)
            theta, _ = fit_ts_consequents(Z, (y == k).astype(np.float64), centres, self.m,
                                          self.ridge)
            self.centres_[k] = centres
            self.consequents_[k] = theta
            self.gsa_history_[k] = result.history

    def _decision(self, Z: np.ndarray) -> np.ndarray:
        """Each CF's TS model output y_c(z), (n_samples, n_cf) (about 1 inside, 0 outside)."""
        out = np.empty((len(Z), len(self.labels_)))
        for k in range(len(self.labels_)):
            out[:, k] = _ts_regressors(Z, self.centres_[k], self.m) @ self.consequents_[k]
        return out

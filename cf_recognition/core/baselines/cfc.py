"""CFC: the conventional fuzzy classifier the paper compares against (its reference [7]).

Design: one fuzzy rule per CF, "IF x_1 is A_c1 AND ... AND x_D is A_cD THEN CF = c", where
A_cj is a Gaussian membership function of signal j built from that CF's training data,
mu_cj(x_j) = exp(-(x_j - m_cj)^2 / (2 s_cj^2)) with m_cj the CF's mean of the (standardised)
signal and s_cj^2 its variance plus ``reg_covar`` (the variance floor of CFClassifier and
GaussianBayes too, so a signal constant within a CF does not give a zero width). The AND is a
t-norm over the D signals; the rule with the highest firing strength wins. Training is only
means and variances, hence the paper's near-zero training time (Table 2).

t-norms (option ``t_norm``), both computed in the log domain so nothing underflows:

* ``'min'`` (default) — Mamdani's minimum, the classic conventional fuzzy classifier:
  log strength = min_j log mu_cj = -max_j z_cj^2 / 2. A CF is judged by its worst-fitting
  signal alone and the other signals are ignored; this discards most of the evidence, and it
  is the t-norm the paper's low CFC figure (Table 1) suggests.
* ``'product'`` — the algebraic product: log strength = -sum_j z_cj^2 / 2, i.e. a diagonal
  Gaussian naive Bayes without its normalisation term -sum_j log s_cj.

``cf-recognition compare`` prints both (rows ``CFC`` and ``CFC (product)``); with the default
variance floor on simulated runs, most samples fall to ``fs``, because the other CFs'
memberships are far narrower than the run-to-run change of pose (figures: docs/results.md).
"""
from __future__ import annotations

import numpy as np

from cf_recognition.core.baselines._base import BaselineClassifier
from cf_recognition.errors import TrainingError

T_NORMS = ('min', 'product')


class ConventionalFuzzyClassifier(BaselineClassifier):
    """One Gaussian-membership rule per CF, combined by a t-norm; highest strength wins.

    Parameters
    ----------
    t_norm : 'min' | 'product'
        How a rule combines its D signal memberships (see the module docstring).
    reg_covar : float
        Added to each membership function's variance s_cj^2, in standardised units (default
        1e-6, as CFClassifier), so a signal constant within a CF keeps a non-zero width.

    Attributes after ``fit``: ``centres_`` and ``widths_`` (n_cf, n_features), the membership
    functions' m_cj and s_cj in standardised feature space.
    """

    def __init__(self, t_norm: str = 'min', reg_covar: float = 1e-6):
        if t_norm not in T_NORMS:
            raise TrainingError(f't_norm={t_norm!r}: use one of {T_NORMS}')
        if not reg_covar > 0:
            raise TrainingError(f'reg_covar={reg_covar!r} must be > 0')
        self.t_norm = t_norm
        self.reg_covar = float(reg_covar)

    def _fit(self, Z: np.ndarray, y: np.ndarray) -> None:
        n_cf = len(self.labels_)
        self.centres_ = np.stack([Z[y == k].mean(axis=0) for k in range(n_cf)])
        var = np.stack([Z[y == k].var(axis=0) for k in range(n_cf)])
        self.widths_ = np.sqrt(var + self.reg_covar)

    def log_memberships(self, Z: np.ndarray) -> np.ndarray:
        """log mu_cj(z_j), (n_samples, n_cf, n_features), of standardised features ``Z``."""
        u = (Z[:, None, :] - self.centres_[None]) / self.widths_[None]
        return -0.5 * u * u

    def _decision(self, Z: np.ndarray) -> np.ndarray:
        """log firing strength of each CF's rule, (n_samples, n_cf)."""
        log_mu = self.log_memberships(Z)
        if self.t_norm == 'min':
            return log_mu.min(axis=2)
        return log_mu.sum(axis=2)

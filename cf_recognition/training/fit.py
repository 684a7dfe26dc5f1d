"""Fitting one Gaussian mixture per CF as a recipe says: the density estimator of the training
layer (docs/architecture.md, "The training layer").

:func:`fit_mixtures` standardises the features with statistics of all training samples,
takes free space (the CF of the weakest mean force), adds each CF's augmentation copies
(the recipe's ``augment`` steps), fits its mixture as the selection says (one fixed mixture,
the lowest BIC, or the candidate the cross-validation chose, :mod:`.selection`), widens it
(the ``widen`` steps) and returns the fitted :class:`~cf_recognition.core.classifier.CFClassifier`
with its fit report. The cross-validation fits every candidate through the same
:meth:`Fitter.candidate`, so it chooses among augmented and widened models.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from functools import partial

import numpy as np

from cf_recognition.core.classifier import CFClassifier
from cf_recognition.core.mixture import ConvergenceWarning, GaussianMixture, one_blas_thread
from cf_recognition.core.numeric import fit_standardisation
from cf_recognition.errors import TrainingError
from cf_recognition.training.estimates import next_run_estimate, weakest_force
from cf_recognition.training.recipe import BIC, CrossValidation, Fixed, Recipe
from cf_recognition.training.rejection import set_rejection
from cf_recognition.training.selection import (
    SAMPLES_PER_PARAMETER,
    Candidate,
    GroupedSearch,
    component_parameters,
    supported_components,
)

__all__ = ['FitContext', 'Fitter', 'fit_mixtures']


@dataclass(frozen=True)
class FitContext:
    """What the steps need to know of the training data, in standardised units.

    scale : (d,) the standardisation's scale; blocks : the extractor's block name -> columns;
    free_index : the column of free space; free_mean : (d,) free space's mean sample;
    mean : (d,) the standardisation's mean (raw units: raw = Z scale + mean); distance_cap :
    the contact geometry's clip of its distances (m), None for other features.
    """

    scale: np.ndarray
    blocks: dict
    free_index: int
    free_mean: np.ndarray
    mean: np.ndarray | None = None
    distance_cap: float | None = None

    def columns(self, block: str) -> list[int]:
        """The columns of feature block ``block``; TrainingError when the extractor has none."""
        columns = self.blocks.get(block)
        if columns is None or max(columns) >= self.scale.shape[0]:
            raise TrainingError(f'this step needs the {block!r} features, which the '
                                f'{self.scale.shape[0]} features given lack: drop the step')
        return list(columns)


class Fitter:
    """One CF's mixture as ``recipe`` says, on standardised samples (see the module doc)."""

    def __init__(self, recipe: Recipe, context: FitContext) -> None:
        self.recipe = recipe
        self.context = context

    def augmented(self, Zc: np.ndarray, cf_index: int, seed: int) -> np.ndarray:
        """Zc (n, d) with every augmentation step's copies appended."""
        for step in self.recipe.augment:
            Zc = step.augment(Zc, cf_index, seed, self.context)
        return Zc

    def widened(self, mix: GaussianMixture, n_recordings: int, cf_index: int,
                feature: int | None = None) -> GaussianMixture:
        """``mix`` through every widening step (``feature``: the signal of a 1-D mixture)."""
        for step in self.recipe.widen:
            mix = step.widen(mix, max(1, n_recordings), cf_index, self.context, feature)
        return mix

    def mixture(self, k: int, covariance_type: str, seed: int, reg_covar: float | None = None,
                **prior) -> GaussianMixture:
        em = self.recipe.em
        return GaussianMixture(k, covariance_type=covariance_type, random_state=seed,
                               reg_covar=self.recipe.reg_covar if reg_covar is None else
                               reg_covar, tol=em.tol, max_iter=em.max_iter, n_init=em.n_init,
                               init_params='kmeans', param_tol=None, **prior)

    def candidate(self, Z: np.ndarray, cand: Candidate, seed: int, n_recordings: int,
                  cf_index: int) -> GaussianMixture:
        """The widened mixture of candidate ``cand`` on augmented samples Z (n, d).

        The inverse-Wishart prior's target is the CF's own per-signal variance (a diagonal
        covariance), with n_0 = prior_strength * n / n_components pseudo-samples.
        """
        prior = {}
        if cand.prior_strength > 0.0:
            prior = {'covariance_prior': Z.var(axis=0) + cand.reg_covar,
                     'prior_strength': cand.prior_strength * Z.shape[0] / cand.n_components}
        mix = self.mixture(cand.n_components, cand.covariance_type, seed, cand.reg_covar,
                           **prior).fit(Z)
        return self.widened(mix, n_recordings, cf_index)

    def lowest_bic(self, Z: np.ndarray, covariance_type: str, seed: int
                   ) -> tuple[GaussianMixture, list]:
        """The mixture of 1..max_components components of lowest BIC on Z, and [[k, BIC]]."""
        n = Z.shape[0]
        hi = min(self.recipe.selection.max_components, n,
                 supported_components(n, Z.shape[1], covariance_type))
        best, best_bic, scores = None, np.inf, []
        for k in range(1, max(1, hi) + 1):
            try:
                mix = self.mixture(k, covariance_type, seed).fit(Z)
            except TrainingError:
                break  # too many components for these samples: stop growing
            bic = mix.bic(Z)
            scores.append([k, bic])
            if bic < best_bic:
                best, best_bic = mix, bic
        if best is None:
            raise TrainingError(f'no mixture could be fitted to {n} samples: record more')
        return best, scores

    def one(self, Z: np.ndarray, covariance_type: str, seed: int) -> tuple[GaussianMixture,
                                                                           list | None]:
        """A Fixed or BIC selection's mixture on Z, and the BIC scores (None for Fixed)."""
        selection = self.recipe.selection
        if isinstance(selection, BIC):
            return self.lowest_bic(Z, covariance_type, seed)
        return self.mixture(selection.n_components, covariance_type, seed).fit(Z), None


def _check_training_data(X, labels, groups) -> tuple[np.ndarray, np.ndarray, object]:
    try:
        X = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TrainingError(f'X is not a numeric array: {err}') from err
    labels = np.asarray(labels)
    if X.ndim != 2 or X.shape[0] == 0:
        raise TrainingError(f'X must have shape (n_samples, n_features), got {X.shape}')
    if labels.shape != (X.shape[0],):
        raise TrainingError(f'labels must have shape ({X.shape[0]},) like the rows of X, '
                            f'got {labels.shape}')
    if not np.all(np.isfinite(X)):
        bad = np.flatnonzero(~np.all(np.isfinite(X), axis=1))
        raise TrainingError(f'X holds NaN/inf in {bad.size} rows (first: row {int(bad[0])})'
                            ': drop invalid samples (features.valid_sample_mask) first')
    if groups is not None:
        groups = np.asarray(groups)
        if groups.shape != (X.shape[0],):
            raise TrainingError(f'groups must have shape ({X.shape[0]},) like the rows of '
                                f'X, got {groups.shape}')
    return X, labels.astype(str), groups


def _check_supports(recipe: Recipe, cf_labels, masks, X: np.ndarray, names) -> list[str]:
    """TrainingError for a CF a mixture cannot be fitted to; the notes of fixed mixtures with
    fewer than SAMPLES_PER_PARAMETER samples per free parameter."""
    selection = recipe.selection
    dim = X.shape[1] if recipe.structure == 'joint' else 1
    min_k = selection.n_components if isinstance(selection, Fixed) else 1
    varies = X.std(axis=0) > 0.0  # a feature constant over all training data: no information
    for cf, mask in zip(cf_labels, masks):
        n_cf = int(mask.sum())
        if n_cf < min_k:
            raise TrainingError(f'CF {cf!r} has {n_cf} samples, fewer than n_components='
                                f'{min_k}: record more or lower n_components')
        if n_cf < 2:
            raise TrainingError(f'CF {cf!r} has {n_cf} sample, fewer than the 2 a mixture '
                                'needs: record more of it')
        stuck = np.flatnonzero(varies & (np.ptp(X[mask], axis=0) == 0.0))
        if stuck.size:
            raise TrainingError(
                f'CF {cf!r} has zero variance in signal {names[int(stuck[0])]!r} (constant '
                f'at {X[mask][0, stuck[0]]:g} over its {n_cf} samples while it varies in the '
                'other CFs): a stuck or mislabelled stream; check the recording and its labels')
        if not isinstance(selection, Fixed) and n_cf < dim + 1:
            raise TrainingError(
                f'CF {cf!r} has {n_cf} samples, fewer than the {dim + 1} that one '
                f'full-covariance component of {dim} signals needs (a selection starts at '
                'n_components 1): record more of it')
    if not isinstance(selection, Fixed):
        return []
    cov = selection.covariance_type if recipe.structure == 'joint' else 'full'
    k, p = selection.n_components, component_parameters(dim, cov)
    short = [f'{cf} ({int(m.sum())} samples, {m.sum() / (k * p):.1f} per parameter)'
             for cf, m in zip(cf_labels, masks) if m.sum() < SAMPLES_PER_PARAMETER * k * p]
    if not short:
        return []
    return [f'{k} {cov}-covariance components per CF have fewer than '
            f'{SAMPLES_PER_PARAMETER:g} samples per parameter for {", ".join(short)}: the '
            'mixtures may trace the training path (a cross-validated selection caps them)']


def fit_mixtures(X, labels, groups, recipe: Recipe, blocks: dict, names,
                 guard_samples: int) -> CFClassifier:
    """The classifier of ``recipe`` fitted on X (n, d) raw features (rows in time order per
    recording), ``labels`` (n,) str and ``groups`` (n,) (the recording of each row; None:
    one). ``blocks``: the extractor's feature blocks; ``names``: (d,) feature names (for
    messages); ``guard_samples``: the cross-validation's time-block guard in samples.

    Raises TrainingError naming the CF and what to do when a CF has too few samples, and the
    CF and the signal when a signal is constant within a CF but not over all training data
    (a stuck or mislabelled stream: its density would be a spike).
    """
    X, labels, groups = _check_training_data(X, labels, groups)
    cf_labels = tuple(sorted(set(labels.tolist())))
    if len(cf_labels) < 2:
        raise TrainingError(f'only one CF ({cf_labels[0]!r}) in the training labels: a '
                            'classifier needs at least two; record the other CFs')
    masks = [labels == cf for cf in cf_labels]
    notes = _check_supports(recipe, cf_labels, masks, X, names)
    mean, scale = fit_standardisation(X)
    Z = (X - mean) / scale
    force = [c for c in blocks['force'] if c < X.shape[1]]
    free = weakest_force(np.linalg.norm(X[:, force], axis=1), masks)
    cap = recipe.features.cap_m if 'distance' in blocks else None
    fitter = Fitter(recipe, FitContext(scale, blocks, free, Z[masks[free]].mean(axis=0), mean,
                                       cap))
    counts = np.array([m.sum() for m in masks], dtype=np.float64)
    log_priors = (np.full(len(cf_labels), -np.log(len(cf_labels)))
                  if recipe.priors == 'uniform' else np.log(counts / counts.sum()))
    rng = np.random.default_rng(recipe.seed)
    seeds = [int(rng.integers(2**31)) for _ in cf_labels]
    joint = recipe.structure == 'joint'
    mixtures: list = []
    report = []
    search = None
    with one_blas_thread(), warnings.catch_warnings():
        # one summary warning below instead of one per mixture
        warnings.simplefilter('ignore', ConvergenceWarning)
        if isinstance(recipe.selection, CrossValidation):
            search = GroupedSearch(recipe.selection, recipe.reg_covar, guard_samples).fit(
                Z, labels, cf_labels, log_priors, groups,
                lambda Zc, cand, i, k: fitter.candidate(fitter.augmented(Zc, i, seeds[i]), cand,
                                                        seeds[i], k, i))
        for i, (cf, mask) in enumerate(zip(cf_labels, masks)):
            t0 = time.perf_counter()
            Zc = fitter.augmented(Z[mask], i, seeds[i])
            n_rec = 1 if groups is None else int(np.unique(groups[mask]).size)
            entry: dict = {'label': cf, 'n_samples': int(mask.sum())}
            if search is not None:
                mix = search.refit(cf, partial(fitter.candidate, Zc, seed=seeds[i],
                                               n_recordings=n_rec, cf_index=i))
                entry['selected'] = search.selected_[cf].as_dict()
            elif joint:
                cov = recipe.selection.covariance_type
                mix, scores = fitter.one(Zc, cov, seeds[i])
                mix = fitter.widened(mix, n_rec, i)
                if scores is not None:
                    entry['selection'] = {'criterion': 'bic', 'scores': scores}
            else:
                mix = [fitter.widened(fitter.one(Zc[:, [j]], 'full', seeds[i] + j)[0], n_rec, i,
                                      j) for j in range(X.shape[1])]
            mixtures.append(mix)
            row = [mix] if joint else mix
            entry.update(n_components=int(mix.n_components) if joint else
                         [int(m.n_components) for m in row],
                         converged=all(bool(m.converged_) for m in row),
                         n_iter=max(int(m.n_iter_) for m in row),
                         fit_s=time.perf_counter() - t0)
            report.append(entry)
    not_converged = [r['label'] for r in report if not r['converged']]
    if not_converged:
        warnings.warn(f'EM did not converge for CF(s) {not_converged}: increase max_iter '
                      'or tol', ConvergenceWarning, stacklevel=2)
    clf = CFClassifier(cf_labels, mean, scale, log_priors, mixtures, recipe.structure,
                       free_space_label=cf_labels[free])
    train_ll = clf.log_likelihoods(X)
    if search is not None:
        clf.cv_report_ = search.report_
        clf.cv_report_['next_run'] = next_run_estimate(clf, X, labels, groups, train_ll, recipe,
                                                     blocks)
    if recipe.rejection_quantile is not None:
        set_rejection(clf, X, labels, groups, train_ll, recipe, blocks)
    for i, (entry, m) in enumerate(zip(report, masks)):
        entry['mean_log_likelihood'] = float(np.mean(train_ll[m, i]))
    clf.fit_report_ = report
    clf.support_warnings_ = notes
    return clf

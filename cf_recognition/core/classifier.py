"""The Bayesian contact-formation classifier: one Gaussian mixture per CF (paper Section 3.1).

``CFClassifier.fit(X, labels)`` standardises the 12 raw features with statistics of all
training samples, then fits per CF either one 12-D mixture (``structure='joint'``) or one 1-D
mixture per signal (``structure='per_signal'``, the paper's "three Gaussian mixtures for the
likelihood of each signal", multiplied, i.e. summed in logs). Scoring reports log p(x | CF) in
raw feature units (the standardisation's Jacobian included), so values from models with
different standardisations remain comparable.

CF labels come from the training data (never a fixed list); ``labels_`` is their sorted order
(Python string order), the column order of every ``(n, n_cf)`` output.

Beyond the paper: ``n_components='auto'`` chooses the number of components per CF
(and per signal) by BIC or held-out log-likelihood, and ``rejection_quantile`` stores per CF a
log-likelihood threshold below which a sample is called :data:`UNKNOWN`.

Thresholds from the training samples are optimistic for any other run (a full-covariance
mixture fits the one training run's path tightly: measured, a second normal run of the same
task came out 33 % unknown). ``calibrate_rejection(X, labels, quantile)`` sets them instead
from a held-out normal recording, the standard way to place a rejection threshold; the model
records that it did (``rejection_calibration_``).
"""
from __future__ import annotations

import time
import warnings
from collections.abc import Sequence

import numpy as np

from cf_recognition.core.features import FEATURE_NAMES
from cf_recognition.core.gmm import (
    COVARIANCE_TYPES,
    ConvergenceWarning,
    GaussianMixture,
    StackedMixtures,
    StackedUnivariateMixtures,
    one_blas_thread,
)
from cf_recognition.core.numeric import fit_standardisation, logsumexp
from cf_recognition.core.params import ParamsMixin
from cf_recognition.core.selection import (
    DEFAULT_COVARIANCE_TYPES,
    DEFAULT_FOLD_SCHEME,
    DEFAULT_PRIOR_STRENGTHS,
    DEFAULT_REG_COVARS,
    FOLD_SCHEMES,
    SAMPLES_PER_PARAMETER,
    Candidate,
    component_parameters,
    cross_validate,
    make_folds,
    supported_components,
)
from cf_recognition.errors import FeatureError, NotFittedError, TrainingError
from cf_recognition.names import UNKNOWN

__all__ = ['CFClassifier', 'UNKNOWN', 'STRUCTURES', 'PRIORS']

STRUCTURES = ('joint', 'per_signal')
PRIORS = ('uniform', 'empirical')
SELECTIONS = ('cv', 'bic', 'holdout')
CV_CRITERIA = ('csr', 'loglik')


def _weakest_force(force: np.ndarray, masks) -> int:
    """Index of the mask whose samples have the weakest mean force (norms (n,))."""
    return int(np.argmin([float(np.mean(force[m])) for m in masks]))


def measured_load_ramp_share(force, labels, groups=None, fraction: float = 0.9) -> float | None:
    """The share of load-ramp samples in a recording: ``CFClassifier(load_ramp=...)``'s figure.

    force : (n, 3) forces, labels : (n,) CF per sample, groups : (n,) recording per sample (None:
    one), samples in time order per recording. Free space is the CF of the weakest mean force;
    a visit is a run of one CF in one recording. Over the visits of the other CFs that start
    or end in free space: the share of their samples whose force is below ``fraction`` of
    their visit's median force (docs/architecture.md, "Load ramps"). None when no visit
    starts or ends in free space.
    """
    norm = np.linalg.norm(np.asarray(force, dtype=np.float64).reshape(-1, 3), axis=1)
    labels = np.asarray(labels).astype(str)
    n = labels.shape[0]
    groups = np.zeros(n, dtype=np.int64) if groups is None else np.asarray(groups)
    if norm.shape[0] != n or groups.shape != (n,) or n == 0:
        raise TrainingError(f'force ({norm.shape[0]} rows), labels ({n}) and groups '
                            f'{groups.shape} must describe the same non-empty samples')
    cfs = sorted(set(labels.tolist()))
    free = cfs[_weakest_force(norm, [labels == cf for cf in cfs])]
    new = np.ones(n, dtype=bool)
    new[1:] = (labels[1:] != labels[:-1]) | (groups[1:] != groups[:-1])
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], n)

    def free_at(v: int, s: int) -> bool:
        return 0 <= v < starts.size and groups[starts[v]] == groups[s] and \
            labels[starts[v]] == free

    below = total = 0
    for v, (s, e) in enumerate(zip(starts.tolist(), ends.tolist())):
        if labels[s] != free and (free_at(v - 1, s) or free_at(v + 1, s)):
            f = norm[s:e]
            below += int(np.sum(f < fraction * np.median(f)))
            total += int(e - s)
    return below / total if total else None


class CFClassifier(ParamsMixin):
    """One Gaussian mixture per contact formation, combined by Bayes' rule.

    A scikit-learn-style classifier: ``get_params`` / ``set_params`` (from the constructor),
    ``fit(X, labels)``, ``predict``, ``score`` (accuracy), so ``sklearn.base.clone`` and
    ``GridSearchCV`` work on it.

    Parameters
    ----------
    n_components : int or 'auto', default 3
        Components per mixture; 'auto' chooses per CF (and per signal for 'per_signal') from
        ``n_components_range`` by ``selection``.
    structure : {'joint', 'per_signal'}
    covariance_type : {'full', 'tied', 'diag', 'spherical'} (only 'joint' uses it; 1-D
        mixtures are scalar)
    priors : {'uniform', 'empirical'} (empirical = CF sample fractions of the training data)
    reg_covar, tol, max_iter, n_init, init_params, random_state, param_tol :
        passed to every :class:`~cf_recognition.core.gmm.GaussianMixture` (on standardised data).
    n_components_range : (lo, hi), default (1, 8), inclusive, for 'auto'.
    selection : {'cv', 'bic', 'holdout'} for 'auto': 'cv' (default) chooses per CF the number
        of components, the covariance type among ``covariance_candidates`` and the
        regularisation (a floor among ``reg_covar_candidates``, an inverse-Wishart prior
        strength among ``prior_strength_candidates``) by cross-validation across
        demonstrations (:mod:`cf_recognition.core.selection`; ``fit``'s ``groups`` names the
        recording of each sample), scored by ``cv_criterion`` ('csr' or 'loglik'); 'bic':
        lowest BIC on the CF's samples; 'holdout': highest mean log-likelihood on a random
        held-out ``holdout_fraction`` (the final fit uses all).
    holdout_fraction : float, default 0.25
    cv_criterion, cv_blocks (folds with one recording), cv_guard (samples dropped at each
        time-block edge), cv_scheme (with several recordings: 'recordings' leaves one out,
        'parts' holds out the same part of every recording's path, 'both', the default,
        scores on the folds of the two together; ``selection.make_folds``),
        covariance_candidates, reg_covar_candidates, prior_strength_candidates : the 'cv'
        selection's settings.
    samples_per_parameter : float, default 20 (``selection.SAMPLES_PER_PARAMETER``). 'auto'
        tries no more components than give every component this many samples per free
        parameter (at least one); a fixed
        ``n_components`` beyond it is noted in ``support_warnings_`` (the trainer prints it).
    rejection_quantile : float in (0, 0.5) or None (off)
        Per CF threshold = this quantile of log p(x | CF) over the CF's own training samples.
    bias_std : (d,) floats or None (off), default None
        Per feature, in raw feature units, the standard deviation s of an offset that is
        constant within a recording and differs from one recording to the next,
        ``b ~ N(0, diag(s**2))`` (a sensor's bias, e.g. the drift of a robot's joint-torque
        sensors in its wrench estimate). A CF's mixture fitted on K recordings is centred on
        the mean of their K offsets and its spread holds their scatter, (K - 1) / K s**2 in
        expectation; the next run's offset differs from that mean by s**2 (1 + 1 / K). So
        every component's covariance gets the missing ``diag(2 s**2 / K)`` added (2 s**2 for
        one demonstration: two independent offsets), the next run's density as the training
        density convolved with it. K counts the recordings (``fit``'s ``groups``) holding
        the CF; the cross-validation widens each fold's fit by its own K, so the selection
        chooses among widened models.
    load_ramp : float in [0, 1], default 0 (off)
        Every contact is made and broken through all loads from none to the one it holds,
        and a demonstration shows that ramp only where it enters the CF from free space. Each
        CF but free space (the CF of the weakest mean force) is fitted on its samples plus
        ``load_ramp`` times as many copies of randomly picked ones (seeded) whose wrench
        (the first six features, ``FEATURE_NAMES``) is moved toward free space's mean wrench
        by a factor s ~ U(0, 1), the pose kept: ``w0 + s (w - w0)``. The cross-validation
        adds them to each fold's training part only (docs/architecture.md, "Load ramps").
    free_space_covariance_candidates : list of str or None (default: as every CF)
        The 'cv' selection's covariance types for free space (the CF of the weakest mean
        force) instead of ``covariance_candidates`` (docs/architecture.md, "Free space").
    contact_pose_spread : float >= 0, default 0 (off)
        A contact is held wherever its surfaces meet, along a manifold (a face on a plane
        slides and turns on it), and a demonstration shows only the part of it that its
        program visits. Every component of each CF but free space is convolved with
        ``contact_pose_spread`` times its own pose covariance (the last six features,
        ``FEATURE_NAMES``): its pose block times ``1 + contact_pose_spread``, so it stays
        tight across the manifold and widens along it. The factor does not shrink with the
        number of recordings: repeats of one program visit the same part of each manifold.
        Inside the cross-validation as well (docs/architecture.md, "Contact poses").

    Attributes (after fit)
    ----------------------
    labels_ : tuple of str, sorted; feature_mean_, feature_scale_ : (d,);
    log_priors_ : (n_cf,); mixtures_ : list (n_cf) of GaussianMixture ('joint') or of lists
    (d) of 1-D GaussianMixture ('per_signal'); n_components_ : dict label -> int ('joint') or
    list of int per signal ('per_signal'); rejection_thresholds_ : (n_cf,) or None;
    rejection_calibration_ : dict or None (see :meth:`calibrate_rejection`; None: thresholds,
    if any, from the training samples);
    fit_report_ : list of dict per CF (label, n_samples, n_components, converged, n_iter,
    fit_s, mean_log_likelihood; with 'auto' and 'joint' also selection = {criterion, scores:
    [[k, BIC or held-out mean log-likelihood], ...]}); n_features_in_ : int;
    free_space_label_ : str, the CF taken for free space (the weakest mean force; no load-ramp
    copies, no widened contact poses).
    """

    def __init__(self, n_components=3, structure: str = 'joint', covariance_type: str = 'full',
                 priors: str = 'uniform', reg_covar: float = 1e-6, tol: float = 1e-3,
                 max_iter: int = 100, n_init: int = 1, init_params: str = 'kmeans',
                 random_state=0, param_tol: float | None = None,
                 n_components_range: tuple[int, int] = (1, 8), selection: str = 'cv',
                 holdout_fraction: float = 0.25, rejection_quantile: float | None = None,
                 cv_criterion: str = 'csr', cv_blocks: int = 3, cv_guard: int = 10,
                 covariance_candidates: Sequence[str] = DEFAULT_COVARIANCE_TYPES,
                 reg_covar_candidates: Sequence[float] = DEFAULT_REG_COVARS,
                 prior_strength_candidates: Sequence[float] = DEFAULT_PRIOR_STRENGTHS,
                 samples_per_parameter: float = SAMPLES_PER_PARAMETER,
                 bias_std: Sequence[float] | None = None, cv_scheme: str = DEFAULT_FOLD_SCHEME,
                 load_ramp: float = 0.0,
                 free_space_covariance_candidates: Sequence[str] | None = None,
                 contact_pose_spread: float = 0.0):
        self.n_components = n_components
        self.structure = structure
        self.covariance_type = covariance_type
        self.priors = priors
        self.reg_covar = reg_covar
        self.tol = tol
        self.max_iter = max_iter
        self.n_init = n_init
        self.init_params = init_params
        self.random_state = random_state
        self.param_tol = param_tol
        self.n_components_range = n_components_range
        self.selection = selection
        self.holdout_fraction = holdout_fraction
        self.rejection_quantile = rejection_quantile
        self.cv_criterion = cv_criterion
        self.cv_blocks = cv_blocks
        self.cv_guard = cv_guard
        self.covariance_candidates = covariance_candidates
        self.reg_covar_candidates = reg_covar_candidates
        self.prior_strength_candidates = prior_strength_candidates
        self.samples_per_parameter = samples_per_parameter
        self.bias_std = bias_std
        self.cv_scheme = cv_scheme
        self.load_ramp = load_ramp
        self.free_space_covariance_candidates = free_space_covariance_candidates
        self.contact_pose_spread = contact_pose_spread

    _estimator_type = 'classifier'

    # -- checks ------------------------------------------------------------------------------
    def _check_params(self) -> None:
        if self.structure not in STRUCTURES:
            raise TrainingError(f'structure must be one of {STRUCTURES}, got {self.structure!r}')
        if self.priors not in PRIORS:
            raise TrainingError(f'priors must be one of {PRIORS}, got {self.priors!r}')
        if self.covariance_type not in COVARIANCE_TYPES:
            raise TrainingError(f'covariance_type must be one of {COVARIANCE_TYPES}, '
                                f'got {self.covariance_type!r}')
        if self.n_components == 'auto':
            lo, hi = self.n_components_range
            if not (isinstance(lo, (int, np.integer)) and isinstance(hi, (int, np.integer))
                    and 1 <= lo <= hi):
                raise TrainingError('n_components_range must be (lo, hi) integers with '
                                    f'1 <= lo <= hi, got {self.n_components_range!r}')
            if self.selection not in SELECTIONS:
                raise TrainingError(f'selection must be one of {SELECTIONS}, '
                                    f'got {self.selection!r}')
            if not 0.0 < self.holdout_fraction < 1.0:
                raise TrainingError('holdout_fraction must be in (0, 1), '
                                    f'got {self.holdout_fraction!r}')
            if self.selection == 'cv':
                if self.structure != 'joint':
                    raise TrainingError("selection 'cv' chooses joint mixtures: use "
                                        "structure 'joint', or selection 'bic' or 'holdout' "
                                        "with 'per_signal'")
                if self.cv_criterion not in CV_CRITERIA:
                    raise TrainingError(f'cv_criterion must be one of {CV_CRITERIA}, '
                                        f'got {self.cv_criterion!r}')
                if not (isinstance(self.cv_blocks, (int, np.integer)) and self.cv_blocks >= 2):
                    raise TrainingError(f'cv_blocks must be an integer >= 2, '
                                        f'got {self.cv_blocks!r}')
                if self.cv_scheme not in FOLD_SCHEMES:
                    raise TrainingError(f'cv_scheme must be one of {FOLD_SCHEMES}, '
                                        f'got {self.cv_scheme!r}')
                if not (isinstance(self.cv_guard, (int, np.integer)) and self.cv_guard >= 0):
                    raise TrainingError(f'cv_guard must be an integer >= 0, '
                                        f'got {self.cv_guard!r}')
                for name in ('covariance_candidates', 'free_space_covariance_candidates'):
                    value = getattr(self, name)
                    if value is None and name.startswith('free'):
                        continue
                    if isinstance(value, str) or not value or \
                            any(c not in COVARIANCE_TYPES for c in value):
                        raise TrainingError(f'{name} must be a non-empty list of '
                                            f'{COVARIANCE_TYPES}, got {value!r}')
                if not self.reg_covar_candidates or \
                        not all(r >= 0.0 for r in self.reg_covar_candidates):
                    raise TrainingError('reg_covar_candidates must be non-negative floats, '
                                        f'got {list(self.reg_covar_candidates)}')
                if not self.prior_strength_candidates or \
                        not all(s >= 0.0 for s in self.prior_strength_candidates):
                    raise TrainingError('prior_strength_candidates must be non-negative '
                                        f'floats, got {list(self.prior_strength_candidates)}')
        elif not (isinstance(self.n_components, (int, np.integer)) and self.n_components >= 1):
            raise TrainingError("n_components must be an integer >= 1 or 'auto', "
                                f'got {self.n_components!r}')
        if self.rejection_quantile is not None and not 0.0 < self.rejection_quantile < 0.5:
            raise TrainingError('rejection_quantile must be None or in (0, 0.5), '
                                f'got {self.rejection_quantile!r}')
        if self.bias_std is not None:
            try:
                std = np.asarray(self.bias_std, dtype=np.float64)
            except (TypeError, ValueError):
                std = np.full(1, np.nan)
            if std.ndim != 1 or not np.all(np.isfinite(std)) or np.any(std < 0.0):
                raise TrainingError('bias_std must be None or a list of finite non-negative '
                                    f'numbers (one per feature), got {self.bias_std!r}')
        if not (isinstance(self.load_ramp, (int, float, np.floating))
                and 0.0 <= float(self.load_ramp) <= 1.0):
            raise TrainingError(f'load_ramp must be a number in [0, 1], got {self.load_ramp!r}')
        spread = self.contact_pose_spread
        if isinstance(spread, bool) or not (isinstance(spread, (int, float, np.floating))
                                            and np.isfinite(spread) and spread >= 0.0):
            raise TrainingError('contact_pose_spread must be a finite number >= 0, '
                                f'got {spread!r}')
        if not self.samples_per_parameter > 0.0:
            raise TrainingError('samples_per_parameter must be > 0, '
                                f'got {self.samples_per_parameter!r}')

    def _mixture(self, n_components: int, covariance_type: str, seed) -> GaussianMixture:
        return GaussianMixture(n_components, covariance_type=covariance_type, tol=self.tol,
                               reg_covar=self.reg_covar, max_iter=self.max_iter,
                               n_init=self.n_init, init_params=self.init_params,
                               random_state=seed, param_tol=self.param_tol)

    # -- fitting -----------------------------------------------------------------------------
    def fit(self, X, labels, groups=None) -> CFClassifier:
        """Fit one mixture per CF.

        X : (n, d) raw features (e.g. FeatureExtractor.transform), finite, rows in time order
        within each recording; labels : (n,) str, the CF of each row (at least two distinct
        CFs); groups : (n,) int, the recording of each row (e.g. ``Dataset.source``), used by
        the 'cv' selection's folds (None: one recording).
        Raises TrainingError naming the CF and what to do when a CF has too few samples, and
        naming the CF and the signal when a signal is constant within a CF but not over all
        training data (a stuck or mislabelled stream: its density would be a spike).
        """
        self._check_params()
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
        labels = labels.astype(str)
        cf_labels = tuple(sorted(set(labels.tolist())))
        if len(cf_labels) < 2:
            raise TrainingError(f'only one CF ({cf_labels[0]!r}) in the training labels: a '
                                'classifier needs at least two; record the other CFs')
        d = X.shape[1]
        min_k = self.n_components_range[0] if self.n_components == 'auto' else self.n_components
        masks = [labels == cf for cf in cf_labels]
        for cf, mask in zip(cf_labels, masks):
            n_cf = int(mask.sum())
            if n_cf < min_k:
                raise TrainingError(
                    f'CF {cf!r} has {n_cf} samples, fewer than n_components={min_k}: '
                    'record more or lower n_components')
            if n_cf < 2:
                raise TrainingError(f'CF {cf!r} has {n_cf} sample, fewer than the 2 a mixture '
                                    'needs: record more of it')
        if groups is not None:
            groups = np.asarray(groups)
            if groups.shape != (X.shape[0],):
                raise TrainingError(f'groups must have shape ({X.shape[0]},) like the rows of '
                                    f'X, got {groups.shape}')
        mean, scale = fit_standardisation(X)
        if self.bias_std is not None and len(self.bias_std) != d:
            raise TrainingError(f'bias_std has {len(self.bias_std)} values for {d} features')
        #: bias_std as a variance in standardised units (None: no widening)
        self._bias_var_z = (None if self.bias_std is None or not np.any(self.bias_std)
                            else (np.asarray(self.bias_std, dtype=np.float64) / scale) ** 2)
        varies = X.std(axis=0) > 0.0  # a feature constant over all training data: no information
        Z = (X - mean) / scale
        #: the CF taken for free space (the weakest mean force): no load-ramp copies
        self._free_index = _weakest_force(np.linalg.norm(X[:, :3], axis=1), masks)
        self.free_space_label_ = cf_labels[self._free_index]
        self._ramp_setup(Z, masks, d)
        if self.contact_pose_spread and d != len(FEATURE_NAMES):
            raise TrainingError(f'contact_pose_spread needs the {len(FEATURE_NAMES)} features '
                                f'of FEATURE_NAMES (the pose last), got {d}: set it to 0')
        names = FEATURE_NAMES if d == len(FEATURE_NAMES) else [f'feature {j}' for j in range(d)]
        for cf, mask in zip(cf_labels, masks):
            stuck = np.flatnonzero(varies & (np.ptp(X[mask], axis=0) == 0.0))
            if stuck.size:
                raise TrainingError(
                    f'CF {cf!r} has zero variance in signal {names[int(stuck[0])]!r} (constant '
                    f'at {X[mask][0, stuck[0]]:g} over its {int(mask.sum())} samples while it '
                    'varies in the other CFs): a stuck or mislabelled stream; check the '
                    'recording and its labels')
        self._check_component_support(cf_labels, masks, d)

        self.labels_ = cf_labels
        self.n_features_in_ = d
        self.feature_mean_ = mean
        self.feature_scale_ = scale
        counts = np.array([m.sum() for m in masks], dtype=np.float64)
        if self.priors == 'uniform':
            self.log_priors_ = np.full(len(cf_labels), -np.log(len(cf_labels)))
        else:
            self.log_priors_ = np.log(counts / counts.sum())
        rng = np.random.default_rng(self.random_state)
        seeds = [int(rng.integers(2**31)) for _ in cf_labels]
        #: per CF a GaussianMixture (joint) or one per signal (per_signal)
        self.mixtures_: list = []
        self.n_components_: dict[str, int | list[int]] = {}
        self.covariance_types_: dict[str, str] = {}
        self.cv_report_: dict | None = None
        report = []
        with one_blas_thread(), warnings.catch_warnings():
            # one summary warning below instead of one per mixture
            warnings.simplefilter('ignore', ConvergenceWarning)
            selected = None
            if self.n_components == 'auto' and self.selection == 'cv':
                free_types = None
                if self.free_space_covariance_candidates is not None:
                    free = cf_labels[self._free_index]
                    free_types = {free: tuple(self.free_space_covariance_candidates)}
                selected = self._cross_validate(Z, labels, cf_labels, groups, seeds, free_types)
            for i, (cf, mask) in enumerate(zip(cf_labels, masks)):
                t0 = time.perf_counter()
                seed = seeds[i]
                Zc = self._ramped(Z[mask], i, seed)
                n_rec = 1 if groups is None else int(np.unique(groups[mask]).size)
                if selected is not None:
                    try:
                        mix = self._fit_candidate(Zc, selected[cf], seed, n_rec, i)
                    except TrainingError as err:  # validated on fewer samples; rare
                        fallback = Candidate(1, 'full', self.reg_covar, 0.0)
                        assert self.cv_report_ is not None  # set with selected
                        self.cv_report_['notes'].append(
                            f'CF {cf!r}: the chosen {selected[cf].as_dict()} failed on all its '
                            f'samples ({err}); fallback: 1 full-covariance component')
                        selected[cf] = fallback
                        self.cv_report_['selected'][cf] = fallback.as_dict()
                        mix = self._fit_candidate(Zc, fallback, seed, n_rec, i)
                    self.mixtures_.append(mix)
                    self.n_components_[cf] = int(mix.n_components)
                    converged, n_iter = bool(mix.converged_), int(mix.n_iter_)
                elif self.structure == 'joint':
                    mix = self._widened(self._fit_one(Zc, self.covariance_type, seed), n_rec,
                                        cf_index=i)
                    self.mixtures_.append(mix)
                    self.n_components_[cf] = int(mix.n_components)
                    converged, n_iter = bool(mix.converged_), int(mix.n_iter_)
                else:
                    row = [self._widened(self._fit_one(Zc[:, [j]], 'full', seed + j), n_rec, j,
                                         cf_index=i)
                           for j in range(d)]
                    self.mixtures_.append(row)
                    self.n_components_[cf] = [int(m.n_components) for m in row]
                    converged = all(bool(m.converged_) for m in row)
                    n_iter = max(int(m.n_iter_) for m in row)
                self.covariance_types_[cf] = (mix.covariance_type if self.structure == 'joint'
                                              else 'full')
                entry = {'label': cf, 'n_samples': int(mask.sum()),
                         'n_components': self.n_components_[cf], 'converged': converged,
                         'n_iter': n_iter, 'fit_s': time.perf_counter() - t0}
                if selected is not None:
                    entry['selected'] = selected[cf].as_dict()
                elif self.n_components == 'auto' and self.structure == 'joint':
                    scores = mix.selection_scores_  # type: ignore[attr-defined]
                    entry['selection'] = {'criterion': self.selection, 'scores': scores}
                report.append(entry)
        not_converged = [r['label'] for r in report if not r['converged']]
        if not_converged:
            warnings.warn(f'EM did not converge for CF(s) {not_converged}: increase max_iter '
                          'or tol', ConvergenceWarning, stacklevel=2)
        self._build_fast_path()
        train_ll = self.log_likelihoods(X)
        if self.cv_report_ is not None:
            self.cv_report_['next_run'] = self._next_run_estimate(X, labels, groups, train_ll)
        self.rejection_thresholds_: np.ndarray | None = None
        self.rejection_calibration_: dict | None = None
        if self.rejection_quantile is not None:
            self.rejection_thresholds_ = np.array(
                [np.quantile(train_ll[m, i], self.rejection_quantile)
                 for i, m in enumerate(masks)])
        for i, (entry, m) in enumerate(zip(report, masks)):
            entry['mean_log_likelihood'] = float(np.mean(train_ll[m, i]))
        self.fit_report_ = report
        return self

    #: simulated offset draws of the one-recording next-run estimate
    NEXT_RUN_DRAWS = 16

    def _next_run_estimate(self, X, labels, groups, train_ll) -> dict:
        """The CSR to expect on a repeat of the demonstrations: {'csr', 'method'}.

        With two or more recordings, the CSR of leaving one recording out (the 'recordings'
        folds of the cross-validation). With one (or with only the 'parts' folds), no copy
        can be held out; the held-out visits and time blocks stand for poses no recording
        shows, and are far below a repeat. The estimate is then the training samples
        re-classified by the final model with the run-to-run wrench offset the model assumes
        (``bias_std``) drawn anew: per recording and CF one offset ~ N(0, 2 s**2 / K) (the
        training samples already carry their own; docs/architecture.md, "Expected CSR on the
        next run"), ``NEXT_RUN_DRAWS`` draws, their mean. Its figures against held-out runs
        are in the README.
        """
        report = self.cv_report_ or {}
        n_rec = 1 if groups is None else int(np.unique(groups).size)
        by_folds = report.get('cv_csr_by_folds') or {}
        if n_rec >= 2 and 'recordings' in by_folds:
            return {'csr': by_folds['recordings'], 'method': 'leave one recording out'}
        if n_rec >= 2 and self.cv_scheme == 'recordings' and report.get('cv_csr') is not None:
            return {'csr': report['cv_csr'], 'method': 'leave one recording out'}
        names = np.asarray(self.labels_)
        truth = np.asarray(labels).astype(str)
        if self.bias_std is None or not np.any(self.bias_std):
            predicted = names[np.argmax(train_ll + self.log_priors_, axis=1)]
            return {'csr': float(np.mean(predicted == truth)),
                    'method': 'the training samples re-classified (no run-to-run offset '
                              'assumed: --wrench-bias-std 0)'}
        std = np.asarray(self.bias_std, dtype=np.float64)
        rec = np.zeros(truth.shape[0], dtype=np.int64) if groups is None else \
            np.unique(np.asarray(groups), return_inverse=True)[1].ravel()
        # one offset per (recording, CF), scaled by the recordings K holding the CF
        cf_index = np.searchsorted(names, truth)
        cell = rec * len(names) + cf_index
        cells, where = np.unique(cell, return_inverse=True)
        k_of_cf = np.array([max(1, np.unique(rec[truth == cf]).size) for cf in names])
        scale = std[None, :] * np.sqrt(2.0 / k_of_cf[cells % len(names)])[:, None]
        seed = self.random_state if isinstance(self.random_state, (int, np.integer)) else 0
        rng = np.random.default_rng([int(seed), 1])
        correct = 0.0
        for _ in range(self.NEXT_RUN_DRAWS):
            offsets = rng.standard_normal((cells.size, X.shape[1])) * scale
            ll = self._stacked.score(X + offsets[where])
            correct += float(np.mean(names[np.argmax(ll + self.log_priors_, axis=1)] == truth))
        return {'csr': correct / self.NEXT_RUN_DRAWS,
                'method': 'the training samples re-classified with simulated run-to-run '
                          f'wrench offsets ({self.NEXT_RUN_DRAWS} draws of --wrench-bias-std; '
                          'no copy to hold out)'}

    def _check_component_support(self, cf_labels, masks, d: int) -> None:
        """'auto': an error when a CF has fewer than d + 1 samples (what its smallest
        candidate, one full component, needs). Fixed components: a note in
        ``support_warnings_`` for CFs with fewer than ``samples_per_parameter`` samples per
        free parameter (the mixture then follows the recording's path, not the CF); fewer
        samples than components is an error above."""
        self.support_warnings_ = []
        dim = d if self.structure == 'joint' else 1
        if self.n_components == 'auto':
            # the smallest candidate, and the fallback, is one full-covariance component
            for cf, mask in zip(cf_labels, masks):
                n_cf = int(mask.sum())
                if n_cf < dim + 1:
                    raise TrainingError(
                        f'CF {cf!r} has {n_cf} samples, fewer than the {dim + 1} that one '
                        f'full-covariance component of {dim} signals needs (n_components '
                        "'auto' starts at 1): record more of it")
            return
        cov = self.covariance_type if self.structure == 'joint' else 'full'
        p = component_parameters(dim, cov)
        k = int(self.n_components)
        short = [f'{cf} ({int(m.sum())} samples, {m.sum() / (k * p):.1f} per parameter)'
                 for cf, m in zip(cf_labels, masks)
                 if m.sum() < self.samples_per_parameter * k * p]
        if short:
            self.support_warnings_.append(
                f'{k} {cov}-covariance components per CF have fewer than '
                f'{self.samples_per_parameter:g} samples per parameter for {", ".join(short)}: '
                "the mixtures may trace the training path ('auto' caps them)")

    def _fit_candidate(self, Z: np.ndarray, cand: Candidate, seed: int,
                       n_recordings: int = 1, cf_index: int | None = None) -> GaussianMixture:
        """The mixture of candidate ``cand`` for CF ``cf_index`` on its standardised samples
        Z (n, d) from ``n_recordings`` recordings.

        The inverse-Wishart prior's target is the CF's own per-signal variance (a diagonal
        covariance), with n_0 = prior_strength * n / n_components pseudo-samples.
        """
        k = cand.n_components
        prior = {}
        if cand.prior_strength > 0.0:
            prior = {'covariance_prior': Z.var(axis=0) + cand.reg_covar,
                     'prior_strength': cand.prior_strength * Z.shape[0] / k}
        return self._widened(GaussianMixture(
            k, covariance_type=cand.covariance_type, tol=self.tol, reg_covar=cand.reg_covar,
            max_iter=self.max_iter, n_init=self.n_init, init_params=self.init_params,
            random_state=seed, param_tol=self.param_tol, **prior).fit(Z), n_recordings,
            cf_index=cf_index)

    def _ramp_setup(self, Z: np.ndarray, masks, d: int) -> None:
        """The load ramp's reference: free space's index and mean wrench (standardised)."""
        self._ramp_ref: tuple[int, np.ndarray] | None = None
        if not self.load_ramp:
            return
        if d != len(FEATURE_NAMES):
            raise TrainingError(f'load_ramp needs the {len(FEATURE_NAMES)} features of '
                                f'FEATURE_NAMES (the wrench first), got {d}: set it to 0')
        free = self._free_index
        self._ramp_ref = (free, Z[masks[free], :6].mean(axis=0))

    def _ramped(self, Zc: np.ndarray, cf_index: int, seed: int) -> np.ndarray:
        """Zc (one CF's standardised samples) with its load-ramp copies appended (``load_ramp``);
        Zc itself for free space or with the ramp off. Deterministic in (seed, len(Zc))."""
        ref = getattr(self, '_ramp_ref', None)
        if ref is None or cf_index == ref[0]:
            return Zc
        n = Zc.shape[0]
        k = int(round(float(self.load_ramp) * n))
        if k == 0:
            return Zc
        rng = np.random.default_rng([int(seed), n, 2])
        copies = Zc[rng.choice(n, size=k, replace=False)].copy()
        w0 = ref[1]
        copies[:, :6] = w0 + rng.uniform(0.0, 1.0, (k, 1)) * (copies[:, :6] - w0)
        return np.concatenate([Zc, copies])

    def _widened(self, mix: GaussianMixture, n_recordings: int,
                 feature: int | None = None, cf_index: int | None = None) -> GaussianMixture:
        """``mix`` (standardised units, fitted on ``n_recordings`` = K recordings of CF
        ``cf_index``) with the recording-to-recording offset (``bias_std``) added, 2 s**2 / K
        to every covariance, and for a contact CF its pose block times
        ``1 + contact_pose_spread`` (whatever K). ``feature``: the one signal of a 1-D
        mixture."""
        k = max(1, n_recordings)
        wide = mix
        add = getattr(self, '_bias_var_z', None)
        if add is not None:
            add = add * (2.0 / k)
            wide = wide.with_added_variance(add if feature is None else add[[feature]])
        spread = float(self.contact_pose_spread or 0.0)
        if spread and cf_index is not None and cf_index != getattr(self, '_free_index', None):
            pose = np.arange(6, len(FEATURE_NAMES))
            if feature is None:
                wide = wide.with_block_inflated(pose, 1.0 + spread)
            elif feature in pose:
                wide = wide.with_block_inflated([0], 1.0 + spread)
        if wide is not mix and hasattr(mix, 'selection_scores_'):
            wide.selection_scores_ = mix.selection_scores_  # type: ignore[attr-defined]
        return wide

    def _cross_validate(self, Z, labels, cf_labels, groups, seeds, types_of=None) -> dict:
        """The 'cv' selection: CF -> chosen Candidate; stores ``cv_report_``."""
        plan = make_folds(labels, groups, n_blocks=int(self.cv_blocks),
                          guard=int(self.cv_guard), min_block=2 * (Z.shape[1] + 1),
                          scheme=self.cv_scheme)
        def fit(Zc, cand, i, n_recordings):
            return self._fit_candidate(self._ramped(Zc, i, seeds[i]), cand, seeds[i],
                                       n_recordings, i)

        hi = self.n_components_range[1]
        result, caps = cross_validate(
            Z, labels, cf_labels, self.log_priors_, plan, fit,
            covariance_types=tuple(self.covariance_candidates), max_components=int(hi),
            reg_covars=tuple(self.reg_covar_candidates),
            prior_strengths=tuple(self.prior_strength_candidates),
            base_reg_covar=self.reg_covar, criterion=self.cv_criterion,
            samples_per_parameter=self.samples_per_parameter,
            fallback=Candidate(1, 'full', self.reg_covar, 0.0), covariance_types_of=types_of)
        report = result.as_dict()
        report['caps'] = caps
        report['samples_per_parameter'] = self.samples_per_parameter
        if types_of:
            (free, types), = types_of.items()
            report['free_space'] = {'cf': free, 'covariance_types': list(types)}
        self.cv_report_ = report
        return result.selected

    def _fit_one(self, Z: np.ndarray, covariance_type: str, seed: int) -> GaussianMixture:
        """One mixture on standardised samples Z (n, d'), with 'auto' model selection."""
        if self.n_components != 'auto':
            return self._mixture(self.n_components, covariance_type, seed).fit(Z)
        n = Z.shape[0]
        lo, hi = self.n_components_range
        hi = min(hi, n, max(lo, supported_components(n, Z.shape[1], covariance_type,
                                                     self.samples_per_parameter)))
        candidates = range(lo, max(lo, hi) + 1)
        scores = []  # [k, BIC] or [k, held-out mean log-likelihood], for the fit report
        if self.selection == 'bic':
            best, best_bic = None, np.inf
            for k in candidates:
                try:
                    mix = self._mixture(k, covariance_type, seed).fit(Z)
                except TrainingError:
                    break  # too many components for these samples: stop growing
                bic = mix.bic(Z)
                scores.append([k, bic])
                if bic < best_bic:
                    best, best_bic = mix, bic
            if best is None:
                raise TrainingError(f'no mixture with {lo} or more components could be fitted '
                                    f'to {n} samples: lower n_components_range or record more')
            best.selection_scores_ = scores  # type: ignore[attr-defined]
            return best
        order = np.random.default_rng(seed).permutation(n)
        n_hold = max(1, int(round(self.holdout_fraction * n)))
        hold, train = Z[order[:n_hold]], Z[order[n_hold:]]
        best_k, best_ll = lo, -np.inf
        for k in candidates:
            if train.shape[0] < k:
                break
            try:
                ll = self._mixture(k, covariance_type, seed).fit(train).score(hold)
            except TrainingError:
                break
            scores.append([k, ll])
            if ll > best_ll:
                best_k, best_ll = k, ll
        best = self._mixture(best_k, covariance_type, seed).fit(Z)
        best.selection_scores_ = scores  # type: ignore[attr-defined]
        return best

    # -- restoring (model files) ------------------------------------------------------------
    @classmethod
    def from_fitted(cls, params: dict, labels: Sequence[str], feature_mean, feature_scale,
                    log_priors, mixtures, rejection_thresholds=None,
                    fit_report: list | None = None,
                    rejection_calibration: dict | None = None,
                    cv_report: dict | None = None) -> CFClassifier:
        """A fitted classifier from stored parts (what :mod:`cf_recognition.core.model_io` loads).

        mixtures : list (n_cf) of GaussianMixture, or of lists (d) of 1-D GaussianMixture for
        structure 'per_signal'. rejection_calibration : the record of
        :meth:`calibrate_rejection` (None: thresholds, if any, from training).
        cv_report : the 'cv' selection's record (``cv_report_``), if any.
        """
        params = dict(params)
        if isinstance(params.get('n_components_range'), list):  # JSON has no tuples
            params['n_components_range'] = tuple(params['n_components_range'])
        clf = cls(**params)
        clf.labels_ = tuple(str(label) for label in labels)
        clf.feature_mean_ = np.asarray(feature_mean, dtype=np.float64)
        clf.feature_scale_ = np.asarray(feature_scale, dtype=np.float64)
        clf.n_features_in_ = clf.feature_mean_.shape[0]
        clf.log_priors_ = np.asarray(log_priors, dtype=np.float64)
        clf.mixtures_ = list(mixtures)
        if clf.structure == 'joint':
            clf.n_components_ = {cf: int(m.n_components) for cf, m in zip(clf.labels_, mixtures)}
        else:
            clf.n_components_ = {cf: [int(m.n_components) for m in row]
                                 for cf, row in zip(clf.labels_, mixtures)}
        clf.rejection_thresholds_ = (None if rejection_thresholds is None
                                     else np.asarray(rejection_thresholds, dtype=np.float64))
        clf.rejection_calibration_ = (None if rejection_calibration is None
                                      else dict(rejection_calibration))
        clf.fit_report_ = list(fit_report or [])
        clf.covariance_types_ = {
            cf: (m.covariance_type if clf.structure == 'joint' else 'full')
            for cf, m in zip(clf.labels_, mixtures)}
        clf.cv_report_ = None if cv_report is None else dict(cv_report)
        clf._build_fast_path()
        return clf

    def _build_fast_path(self) -> None:
        self._stacked: StackedMixtures | StackedUnivariateMixtures
        if self.structure == 'joint':
            self._stacked = StackedMixtures(self.mixtures_, self.feature_mean_,
                                            self.feature_scale_)
        else:
            self._stacked = StackedUnivariateMixtures(self.mixtures_, self.feature_mean_,
                                                      self.feature_scale_)

    # -- scoring -----------------------------------------------------------------------------
    def _check_X(self, X) -> np.ndarray:
        if not hasattr(self, '_stacked'):
            raise NotFittedError("This CFClassifier instance is not fitted yet. Call 'fit' "
                                 'with appropriate arguments (or load a model file) before '
                                 'using this estimator.')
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
        X = self._check_X(X)
        return self._stacked.score(X)

    def log_likelihoods_one(self, x) -> np.ndarray:
        """Fast path for one raw sample x (d,) -> (n_cf,). Only a finiteness check."""
        if not np.isfinite(x).all():
            raise FeatureError('sample holds NaN or inf')
        return self._stacked.score_one(x)

    def log_posterior(self, X) -> np.ndarray:
        """log p(CF | x) of X (n, d) -> (n, n_cf)."""
        joint = self.log_likelihoods(X) + self.log_priors_
        return joint - logsumexp(joint)[:, None]

    def posterior_from_log_likelihoods(self, log_likelihoods) -> np.ndarray:
        """log p(CF | x) from log p(x | CF) (n, n_cf) -> (n, n_cf) (e.g. for a node)."""
        joint = np.atleast_2d(np.asarray(log_likelihoods, dtype=np.float64)) + self.log_priors_
        return joint - logsumexp(joint)[:, None]

    def is_unknown(self, log_likelihoods) -> np.ndarray:
        """True where a sample is below every CF's rejection threshold. (n, n_cf) -> bool (n,).

        Raises TrainingError when the classifier was fitted without rejection_quantile.
        """
        if self.rejection_thresholds_ is None:
            raise TrainingError('this model has no rejection thresholds: fit with '
                                'rejection_quantile (e.g. 0.001) or calibrate_rejection on a '
                                'held-out normal recording to reject unknown samples')
        ll = np.atleast_2d(np.asarray(log_likelihoods, dtype=np.float64))
        return np.all(ll < self.rejection_thresholds_, axis=1)

    def calibrate_rejection(self, X, labels, quantile: float,
                            sources: Sequence[str] = ()) -> dict:
        """Set rejection thresholds from a held-out normal recording (not the training data).

        X : (n, d) raw features of the calibration samples; labels : (n,) str, their CFs.
        Each CF present in ``labels`` gets as threshold the ``quantile`` of log p(x | CF) over
        its calibration samples; samples of labels the model does not know (e.g. ``other``)
        are ignored and counted. A CF absent from the calibration data keeps its training
        threshold (listed under ``kept_training``); without training thresholds (fitted with
        ``rejection_quantile=None``) every CF must be present.
        sources : where the calibration samples come from (e.g. bag paths), recorded.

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
                'thresholds for them: calibrate on data holding every CF, or fit with '
                'rejection_quantile to keep training thresholds for absent CFs')
        ll = self.log_likelihoods(X[known])
        kl = labels[known]
        thresholds = (np.array(before, dtype=np.float64) if before is not None
                      else np.full(len(self.labels_), np.nan))
        for i, cf in enumerate(self.labels_):
            if cf in present:
                thresholds[i] = float(np.quantile(ll[kl == cf, i], quantile))
        unknown_after = np.all(ll < thresholds, axis=1)
        unknown_before = None if before is None else np.all(ll < before, axis=1)
        record = {
            'quantile': float(quantile),
            'training_quantile': self.rejection_quantile,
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

    def predict(self, X, reject_unknown: bool = False) -> np.ndarray:
        """Most probable CF per row of X (n, d) -> ndarray (n,) of str.

        reject_unknown : label rows below every CF's threshold :data:`UNKNOWN` instead.

        A row that no CF gives any likelihood at all (log p = -inf for every CF: finite but
        absurdly far from every model) is :data:`UNKNOWN` whatever ``reject_unknown`` says:
        naming a CF for it would be arbitrary.
        """
        ll = self.log_likelihoods(X)
        scores = ll + self.log_priors_
        winner = np.argmax(scores, axis=1)
        winner[scores.max(axis=1) == -np.inf] = len(self.labels_)
        winners = np.asarray(self.labels_ + (UNKNOWN,))[winner]
        if reject_unknown:
            winners[self.is_unknown(ll)] = UNKNOWN
        return winners

    def score(self, X, labels) -> float:
        """Mean accuracy of :meth:`predict` on X (n, d) against the true CF ``labels`` (n,).

        scikit-learn's default score of a classifier (what ``GridSearchCV`` maximises).
        """
        labels = np.asarray(labels).astype(str)
        predicted = self.predict(X)
        if labels.shape != predicted.shape:
            raise TrainingError(f'labels must have shape {predicted.shape} like the rows of X, '
                                f'got {labels.shape}')
        return float(np.mean(predicted == labels))

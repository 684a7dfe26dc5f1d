"""Per-CF model selection by cross-validation across demonstrations: the meta-estimator.

:class:`GroupedSearch` is scikit-learn's ``GridSearchCV`` with grouped folds
(``LeaveOneGroupOut`` over recordings, and over visits or time blocks within them), run per
CF: it fits every candidate through a callback (the recipe's augmented and widened fit,
:class:`cf_recognition.training.fit.Fitter`), scores it on the held-out samples and keeps the
best; :meth:`GroupedSearch.refit` fits the chosen one on all of a CF's samples.

A model that fits its training samples well is not the model that recognises the next run: a
mixture of several full-covariance components traces the training path, and the next run's
samples, a little beside it, fall to another CF. What generalises is judged on samples the fit
has not seen, held out the way the next run differs from the training one:

* with two or more recordings (``groups``): leave one recording out;
* with one recording: leave one visit of a CF out where the CF is visited more than once (a
  visit = a contiguous run of its samples); a CF visited once is cut into contiguous time
  blocks, with ``guard`` samples dropped on both sides of every block edge so that the sensor
  filter's memory does not carry samples of one block into its neighbour;
* a CF visited once with too few samples for the blocks is not validated: it gets the
  fallback model (one component) and the report says so.

The folds are global (fold f holds out, for every CF, its part f), so each fold's held-out
samples can be classified by the models of all CFs trained without them: the validation gives
a CSR, not only a likelihood. Every CF's candidates (number of components, covariance type,
regularisation: the strength of an inverse-Wishart prior towards the CF's own per-signal
variances, :mod:`cf_recognition.core.covariance_prior`, and on request a covariance floor
``reg_covar`` among ``reg_covars``; by default only the base floor: CrossValidation) are
fitted on each fold's training part and scored on all its held-out samples. The choice is made
per CF, by

* ``'loglik'``: the mean held-out log-likelihood of the CF's own held-out samples, or
* ``'csr'``: the held-out CSR of all CFs with the other CFs at their current choice
  (coordinate ascent from the ``'loglik'`` choice; ties go to the higher held-out
  log-likelihood),

first over the structure (components x covariance type, base regularisation), then over the
floor and then the prior strength of the chosen structure. Candidates are capped by the
samples: a mixture needs SAMPLES_PER_PARAMETER samples per free parameter, and at least one
component is always a candidate.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from cf_recognition.core.decision import decide
from cf_recognition.core.visits import visits
from cf_recognition.errors import TrainingError
from cf_recognition.training.recipe import CRITERIA, FOLD_SCHEMES, CrossValidation

__all__ = ['Candidate', 'FoldPlan', 'CVResult', 'GroupedSearch', 'SAMPLES_PER_PARAMETER',
           'component_parameters', 'supported_components', 'make_folds', 'cross_validate']

#: the types the inverse-Wishart prior applies to (core/covariance_prior.py)
PRIOR_TYPES = ('full', 'diag')
#: samples per free parameter of a component below which more components are not candidates.
#: Samples at 100 Hz are not independent (the sensor filter and the slow motion make
#: neighbours near copies), so a count overstates what they support: twice the usual 10
#: (docs/training.md, "Model selection by cross-validation")
SAMPLES_PER_PARAMETER = 20.0


@dataclass(frozen=True)
class Candidate:
    """One model of one CF: a mixture and its regularisation."""

    n_components: int
    covariance_type: str
    reg_covar: float = 1e-6
    prior_strength: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)


def component_parameters(d: int, covariance_type: str) -> int:
    """Free parameters one component adds (weight, mean, covariance) in d dimensions
    ('tied': weight and mean; the shared covariance is counted once, in
    :func:`mixture_parameters`)."""
    cov = {'full': d * (d + 1) // 2, 'diag': d, 'spherical': 1, 'tied': 0}[covariance_type]
    return 1 + d + cov


def mixture_parameters(k: int, d: int, covariance_type: str) -> int:
    """Free parameters of a k-component mixture (weights sum to one)."""
    shared = d * (d + 1) // 2 if covariance_type == 'tied' else 0
    return k * component_parameters(d, covariance_type) + shared - 1


def supported_components(n: int, d: int, covariance_type: str,
                         samples_per_parameter: float = SAMPLES_PER_PARAMETER) -> int:
    """The most components n samples support: >= samples_per_parameter samples per free
    parameter of the mixture (always at least 1)."""
    k = 1
    while n >= samples_per_parameter * (mixture_parameters(k + 1, d, covariance_type) + 1):
        k += 1
    return k


@dataclass
class FoldPlan:
    """Which fold holds each sample out.

    fold : (n,) int, the fold in which the sample is held out; -1: never held out (a CF that
    is not validated, trained on all its samples in every fold); -2: a guard sample (used in
    neither the training nor the scoring of any fold). n_folds : int. scheme : CF -> how its
    samples were split. notes : what the report must repeat (fallbacks).
    """

    fold: np.ndarray
    n_folds: int
    scheme: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    fallback: list = field(default_factory=list)
    #: (n,) the recording of each sample (all 0 for one recording)
    groups: np.ndarray | None = None

    def n_recordings(self, mask: np.ndarray) -> int:
        """How many recordings the samples of ``mask`` come from (at least 1)."""
        if self.groups is None or not mask.any():
            return 1
        return int(np.unique(self.groups[mask]).size)

    def held(self, f: int) -> np.ndarray:
        """(n,) bool: the samples fold ``f`` holds out."""
        return self.fold == f

    def training(self, f: int) -> np.ndarray:
        """(n,) bool: the samples fold ``f`` trains on (neither held out nor a guard)."""
        return (self.fold != f) & (self.fold != -2)


@dataclass
class JointPlan:
    """Several fold plans over the same samples, scored together: fold f of the joint plan is
    fold f - (folds of the plans before) of its own plan, so a candidate's held-out counts add
    up over every plan. A CF falls back only where no plan validates it."""

    plans: list
    #: what each plan's folds hold out, in order (make_folds' scheme names)
    names: tuple = ('recordings', 'parts')

    def __post_init__(self) -> None:
        self.n_folds = sum(p.n_folds for p in self.plans)
        self.groups = self.plans[0].groups
        self.fallback = [cf for cf in self.plans[0].fallback
                         if all(cf in p.fallback for p in self.plans)]
        self.scheme = {cf: ' + '.join(dict.fromkeys(p.scheme[cf] for p in self.plans
                                                    if cf in p.scheme))
                       for cf in self.plans[0].scheme}
        self.notes = [note for note in dict.fromkeys(n for p in self.plans for n in p.notes)
                      if any(f"CF {cf!r}" in note for cf in self.fallback)]

    def _local(self, f: int) -> tuple[FoldPlan, int]:
        for plan in self.plans:
            if f < plan.n_folds:
                return plan, f
            f -= plan.n_folds
        raise IndexError(f)

    def n_recordings(self, mask: np.ndarray) -> int:
        return self.plans[0].n_recordings(mask)

    def held(self, f: int) -> np.ndarray:
        plan, local = self._local(f)
        return plan.held(local)

    def training(self, f: int) -> np.ndarray:
        plan, local = self._local(f)
        return plan.training(local)


def make_folds(labels: np.ndarray, groups: np.ndarray | None = None, n_blocks: int = 3,
               guard: int = 10, min_block: int = 26, block_len: int = 50,
               scheme: str = 'recordings') -> FoldPlan | JointPlan:
    """The cross-validation folds of a training set (samples in time order per group).

    labels : (n,) str CF per sample; groups : (n,) int recording per sample (None: one);
    n_blocks : folds with one recording; guard : samples dropped on each side of a time-block
    edge; min_block : the fewest samples a fold's share of a CF (after its guards) may hold;
    block_len : the length of a time block: a CF visited once is cut into blocks of about
    this many samples, dealt to the folds in turn, so a held-out block has training samples
    on both sides (as the next run's samples lie among the training run's, not beyond them).

    scheme : with two or more recordings, 'recordings' leaves one recording out (a CF found in
    one recording only is split as below); 'parts' splits every recording's share of a CF as
    one recording's is (leave one visit out, else time blocks), fold k holding out the k-th
    part of every recording at once: what is held out is a part of the CF's path that no
    training recording shows, as another task sequence's poses are (repeats of one program
    are near copies of each other, and leaving one out tests only the copy); 'both' scores
    every candidate on the folds of the two together (a JointPlan): the next run may be
    another copy or another sequence.
    """
    if scheme not in FOLD_SCHEMES:
        raise TrainingError(f'fold scheme must be one of {FOLD_SCHEMES}, got {scheme!r}')
    if scheme == 'both':
        settings = dict(n_blocks=n_blocks, guard=guard, min_block=min_block,
                        block_len=block_len)
        first = make_folds(labels, groups, scheme='recordings', **settings)
        if groups is None or len(set(np.asarray(groups).tolist())) < 2:
            return first
        return JointPlan([first, make_folds(labels, groups, scheme='parts', **settings)])
    labels = np.asarray(labels).astype(str)
    n = labels.shape[0]
    groups = np.zeros(n, dtype=np.int64) if groups is None else np.asarray(groups)
    group_ids = sorted(set(groups.tolist()))
    fold = np.full(n, -1, dtype=np.int64)
    by_recording = scheme == 'recordings' and len(group_ids) >= 2
    n_folds = len(group_ids) if by_recording else n_blocks
    plan = FoldPlan(fold, n_folds, groups=groups)
    for cf in sorted(set(labels.tolist())):
        mask = labels == cf
        in_groups = sorted(set(groups[mask].tolist()))
        if by_recording and len(in_groups) >= 2:
            for g in in_groups:
                fold[mask & (groups == g)] = group_ids.index(g)
            plan.scheme[cf] = 'leave one recording out'
            continue
        parts = [_split_parts(mask, groups == g, n_folds, guard, min_block, block_len)
                 for g in in_groups]
        if any(p is None for p in parts):
            m = int(min(np.sum(mask & (groups == g)) for g in in_groups))
            plan.scheme[cf] = 'not validated'
            plan.fallback.append(cf)
            plan.notes.append(
                f'CF {cf!r} is visited once with {m} samples, too few to split into '
                f'{n_folds} time blocks of >= {min_block} samples with {guard}-sample guards: '
                'not validated; fallback: 1 full-covariance component (record it again or '
                'longer to validate it)')
            continue
        for assigned, _ in parts:
            for index, value in assigned:
                fold[index] = value
        kinds = sorted({text for _, text in parts})
        where = f' of each of {len(in_groups)} recordings' if len(in_groups) >= 2 else ''
        plan.scheme[cf] = '; '.join(kinds) + where
    return plan


def _split_parts(mask: np.ndarray, in_group: np.ndarray, n_folds: int, guard: int,
                 min_block: int, block_len: int):
    """One recording's share of a CF cut into fold parts: ([(sample indices, fold), ...],
    description), or None when it is visited once and too short to cut."""
    idx_g = np.flatnonzero(in_group)
    starts, ends = visits(mask[idx_g])
    own = [(idx_g[a], idx_g[b - 1] + 1) for a, b in zip(starts.tolist(), ends.tolist())
           if mask[idx_g[a]]]
    if len(own) >= 2:
        out = []
        for v, (a, b) in enumerate(own):
            seg = np.arange(a, b)
            out.append((seg[mask[seg]], v % n_folds))
        return out, f'leave one visit out ({len(own)} visits)'
    idx = np.flatnonzero(mask & in_group)
    m = idx.size
    n_sub = max(n_folds, m // max(1, block_len))
    usable = m - 2 * guard * (n_sub - 1)
    if usable < n_folds * min_block:
        n_sub = n_folds
        usable = m - 2 * guard * (n_sub - 1)
    if usable < n_folds * min_block:
        return None
    edges = np.linspace(0, m, n_sub + 1).round().astype(int)
    out = [(idx, -2)]                 # guards first; the blocks' cores overwrite them
    for b in range(n_sub):
        lo = edges[b] + (guard if b > 0 else 0)
        hi = edges[b + 1] - (guard if b < n_sub - 1 else 0)
        out.append((idx[lo:hi], b % n_folds))
    return out, f'{n_sub} time blocks in {n_folds} folds, {guard}-sample guards'


@dataclass
class CVResult:
    """What :func:`cross_validate` chose and measured (JSON-ready via :meth:`as_dict`)."""

    selected: dict               # CF -> Candidate
    cv_csr: float | None         # fraction of held-out samples classified right
    cv_per_cf: dict              # CF -> fraction (None: never held out)
    folds: list                  # per fold: {fold, held_out, csr}
    criterion: str
    scheme: dict
    notes: list
    scores: dict                 # CF -> [[candidate dict, held-out mean log-lik, csr], ...]
    cv_s: float
    n_fits: int
    #: with a JointPlan, the CSR of each plan's folds ('recordings': the next repeat; 'parts':
    #: poses no training recording shows), else empty
    cv_csr_by_folds: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {'criterion': self.criterion, 'cv_csr': self.cv_csr, 'cv_per_cf': self.cv_per_cf,
                'folds': self.folds, 'scheme': self.scheme, 'notes': self.notes,
                'selected': {cf: c.as_dict() for cf, c in self.selected.items()},
                'scores': self.scores, 'cv_s': self.cv_s, 'n_fits': self.n_fits,
                'cv_csr_by_folds': self.cv_csr_by_folds}


#: fit(Z_cf, candidate, cf_index, n_recordings) -> fitted GaussianMixture (or raises
#: TrainingError); n_recordings: how many recordings Z_cf's samples come from
FitFunction = Callable[[np.ndarray, Candidate, int, int], object]


class _Tables:
    """Held-out log-likelihoods: per fold, per CF, per candidate -> (n_held,) or None."""

    def __init__(self, n_folds: int):
        self.ll: list[dict] = [dict() for _ in range(n_folds)]

    def fill_one(self, Z, labels, plan, cf, i, cand, fit, counter) -> None:
        """Fit candidate cand of CF cf (index i) in every fold, score all held-out samples."""
        own = labels == cf
        for f in range(plan.n_folds):
            held = plan.held(f)
            key = (cf, cand)
            if not held.any() or key in self.ll[f]:
                continue
            train = own & plan.training(f)
            try:
                mix = fit(Z[train], cand, i, plan.n_recordings(train))
                counter[0] += 1
                self.ll[f][key] = mix.score_samples(Z[held])
            except TrainingError:
                self.ll[f][key] = None

    def fill(self, Z, labels, plan, cf_labels, candidates, fit, counter, patience=None):
        """All candidates; with ``patience``, stop adding components of a covariance type
        after that many in a row did not raise the CF's held-out log-likelihood (the
        candidates of a type come in increasing n_components)."""
        for i, cf in enumerate(cf_labels):
            best: dict = {}
            worse: dict = {}
            for cand in candidates[cf]:
                t = cand.covariance_type
                if patience is not None and worse.get(t, 0) >= patience:
                    continue
                self.fill_one(Z, labels, plan, cf, i, cand, fit, counter)
                if patience is None:
                    continue
                ll = _own_loglik(self, plan, labels, cf, cand)
                if ll > best.get(t, -np.inf):
                    best[t], worse[t] = ll, 0
                else:
                    worse[t] = worse.get(t, 0) + 1

    def known(self, cf, cand) -> bool:
        return any((cf, cand) in table for table in self.ll)


def _evaluate(tables: _Tables, plan: FoldPlan | JointPlan, labels: np.ndarray, cf_labels,
              log_priors, choice: dict):
    """Correct counts per fold and per CF of the held-out samples under a choice."""
    correct_cf = {cf: 0 for cf in cf_labels}
    total_cf = {cf: 0 for cf in cf_labels}
    folds = []
    for f in range(plan.n_folds):
        held = plan.held(f)
        if not held.any():
            continue
        cols = []
        for cf in cf_labels:
            ll = tables.ll[f].get((cf, choice[cf]))
            cols.append(np.full(int(held.sum()), -np.inf) if ll is None else ll)
        pred = np.asarray(tuple(cf_labels) + ('',))[decide(np.column_stack(cols), log_priors)]
        truth = labels[held]
        ok = pred == truth
        for cf in cf_labels:
            m = truth == cf
            correct_cf[cf] += int(ok[m].sum())
            total_cf[cf] += int(m.sum())
        folds.append({'fold': f, 'held_out': int(held.sum()), 'csr': float(ok.mean())})
    return correct_cf, total_cf, folds


def _own_loglik(tables: _Tables, plan: FoldPlan | JointPlan, labels, cf, cand) -> float:
    """Mean held-out log-likelihood of CF cf's own held-out samples under candidate cand."""
    total, count = 0.0, 0
    for f in range(plan.n_folds):
        held = plan.held(f)
        if not held.any():
            continue
        own = labels[held] == cf
        if not own.any():
            continue
        ll = tables.ll[f].get((cf, cand))
        if ll is None:
            return -np.inf
        total += float(np.sum(ll[own]))
        count += int(own.sum())
    return total / count if count else -np.inf


def _choose(tables, plan, labels, cf_labels, log_priors, candidates, start, criterion,
            scores_out) -> dict:
    """Per CF choice among candidates[cf] (a dict CF -> list), from a starting choice."""
    choice = dict(start)
    own = {cf: {c: _own_loglik(tables, plan, labels, cf, c) for c in candidates[cf]}
           for cf in cf_labels}
    for cf in cf_labels:
        best = max(candidates[cf], key=lambda c: own[cf][c])
        if np.isfinite(own[cf][best]):
            choice[cf] = best
    if criterion == 'csr':
        for _ in range(3):  # coordinate ascent sweeps
            changed = False
            for cf in cf_labels:
                if len(candidates[cf]) < 2:
                    continue
                best, best_key = choice[cf], None
                for cand in candidates[cf]:
                    trial = dict(choice)
                    trial[cf] = cand
                    correct, total, _ = _evaluate(tables, plan, labels, cf_labels, log_priors,
                                                  trial)
                    key = (sum(correct.values()), own[cf][cand])
                    if best_key is None or key > best_key:
                        best, best_key = cand, key
                if best != choice[cf]:
                    choice[cf], changed = best, True
            if not changed:
                break
    for cf in cf_labels:
        rows = scores_out.setdefault(cf, [])
        for cand in candidates[cf]:
            trial = dict(choice)
            trial[cf] = cand
            correct, total, _ = _evaluate(tables, plan, labels, cf_labels, log_priors, trial)
            n_total = sum(total.values())
            rows.append([cand.as_dict(), own[cf][cand] if np.isfinite(own[cf][cand]) else None,
                         sum(correct.values()) / n_total if n_total else None])
    return choice


def cross_validate(Z: np.ndarray, labels: np.ndarray, cf_labels: Sequence[str],
                   log_priors: np.ndarray, plan: FoldPlan | JointPlan, fit: FitFunction,
                   covariance_types: Sequence[str] = ('full', 'diag'),
                   max_components: int = 8, reg_covars: Sequence[float] = (1e-6,),
                   prior_strengths: Sequence[float] = (0.0, 0.1, 0.3, 1.0),
                   base_reg_covar: float = 1e-6, criterion: str = 'csr',
                   fallback: Candidate | None = None) -> tuple[CVResult, dict]:
    """Choose every CF's model by the held-out folds of ``plan``.

    Z : (n, d) standardised features, labels : (n,) str, cf_labels : the CFs (column order),
    log_priors : (n_cf,), fit : fits one candidate on one CF's samples.
    Returns (CVResult, caps) where caps maps CF -> {covariance type: most components its
    samples support} for the types where that cut the candidates below ``max_components``.
    """
    if criterion not in CRITERIA:
        raise TrainingError(f'cv criterion must be one of {CRITERIA}, got {criterion!r}')
    t0 = time.perf_counter()
    labels = np.asarray(labels).astype(str)
    d = Z.shape[1]
    fallback = fallback or Candidate(1, 'full', base_reg_covar, 0.0)
    structure: dict = {}
    caps: dict = {}
    for cf in cf_labels:
        n_cf = int(np.sum(labels == cf))
        if cf in plan.fallback:
            structure[cf] = [fallback]
            continue
        cands = []
        types = covariance_types
        for cov in types:
            k_max = min(max_components, supported_components(n_cf, d, cov))
            if k_max < max_components:
                caps.setdefault(cf, {})[cov] = k_max
            # one tied component is one full component, one spherical one a diag model with
            # equal variances: tied starts at two components when full is a candidate
            first = 2 if (cov == 'tied' and 'full' in types) else 1
            cands += [Candidate(k, cov, base_reg_covar, 0.0) for k in range(first, k_max + 1)]
        structure[cf] = cands
    tables = _Tables(plan.n_folds)
    counter = [0]
    tables.fill(Z, labels, plan, cf_labels, structure, fit, counter, patience=2)
    structure = {cf: [c for c in cands if tables.known(cf, c)] or cands[:1]
                 for cf, cands in structure.items()}
    start = {cf: structure[cf][0] for cf in cf_labels}
    scores: dict = {}
    choice = _choose(tables, plan, labels, cf_labels, log_priors, structure, start, criterion,
                     scores)
    # second stage: the regularisation of each CF's chosen structure, one coordinate at a
    # time (the floor, then the prior's strength at the chosen floor): 4 + 4 candidates
    # instead of 16, most of the cost of the selection
    for step in ('floor', 'prior'):
        regs = {}
        for cf in cf_labels:
            c = choice[cf]
            if cf in plan.fallback:
                regs[cf] = [c]
                continue
            if step == 'floor':
                regs[cf] = [Candidate(c.n_components, c.covariance_type, r, c.prior_strength)
                            for r in reg_covars]
            else:
                # a one-component diag model is its own per-signal target: no prior to try
                strengths = (prior_strengths if c.covariance_type in PRIOR_TYPES and (
                    c.covariance_type == 'full' or c.n_components > 1) else (0.0,))
                regs[cf] = [Candidate(c.n_components, c.covariance_type, c.reg_covar, s)
                            for s in strengths]
            if c not in regs[cf]:
                regs[cf].insert(0, c)
        tables.fill(Z, labels, plan, cf_labels, regs, fit, counter)
        choice = _choose(tables, plan, labels, cf_labels, log_priors, regs, choice,
                         criterion, scores)
    correct, total, folds = _evaluate(tables, plan, labels, cf_labels, log_priors, choice)
    n_total = sum(total.values())
    by_folds: dict = {}
    if isinstance(plan, JointPlan):
        first_fold = 0
        for name, sub in zip(plan.names, plan.plans):
            mine = [f for f in folds if first_fold <= f['fold'] < first_fold + sub.n_folds]
            held = sum(f['held_out'] for f in mine)
            if held:
                by_folds[name] = sum(f['csr'] * f['held_out'] for f in mine) / held
            first_fold += sub.n_folds
    result = CVResult(
        selected=choice,
        cv_csr=sum(correct.values()) / n_total if n_total else None,
        cv_per_cf={cf: (correct[cf] / total[cf] if total[cf] else None) for cf in cf_labels},
        folds=folds, criterion=criterion, scheme=dict(plan.scheme), notes=list(plan.notes),
        scores=scores, cv_s=time.perf_counter() - t0, n_fits=counter[0],
        cv_csr_by_folds=by_folds)
    return result, caps


class GroupedSearch:
    """Per CF the candidate of best held-out score (the module docstring): a meta-estimator.

    selection : the recipe's CrossValidation; base_reg_covar : the recipe's floor (the
    candidates' before the floor stage, and the fallback's); guard_samples : samples dropped
    on each side of a time-block edge.

    After :meth:`fit`: ``selected_`` CF -> Candidate, ``report_`` the JSON-ready record
    (CVResult.as_dict plus ``caps`` and ``samples_per_parameter``).
    """

    def __init__(self, selection: CrossValidation, base_reg_covar: float,
                 guard_samples: int) -> None:
        self.selection = selection
        self.base_reg_covar = base_reg_covar
        self.guard_samples = guard_samples
        self.fallback = Candidate(1, 'full', base_reg_covar, 0.0)

    def fit(self, Z: np.ndarray, labels: np.ndarray, cf_labels: Sequence[str],
            log_priors: np.ndarray, groups: np.ndarray | None, fit: FitFunction
            ) -> GroupedSearch:
        """Choose on standardised features Z (n, d) with CF ``labels`` (n,) and recording
        ``groups`` (n,) (None: one); ``fit`` fits one candidate on one CF's samples."""
        sel = self.selection
        plan = make_folds(labels, groups, n_blocks=sel.time_blocks, guard=self.guard_samples,
                          min_block=2 * (Z.shape[1] + 1), scheme=sel.folds)
        result, caps = cross_validate(
            Z, labels, cf_labels, log_priors, plan, fit, covariance_types=sel.covariance_types,
            max_components=sel.max_components, reg_covars=sel.reg_covars,
            prior_strengths=sel.prior_strengths, base_reg_covar=self.base_reg_covar,
            criterion=sel.criterion, fallback=self.fallback)
        self.selected_ = dict(result.selected)
        self.report_ = {**result.as_dict(), 'caps': caps,
                        'samples_per_parameter': SAMPLES_PER_PARAMETER}
        return self

    def refit(self, cf: str, fit: Callable[[Candidate], object]):
        """The chosen candidate of ``cf`` fitted by ``fit`` on all its samples; when that fails
        (validated on fewer samples; rare), the fallback, noted in the report."""
        try:
            return fit(self.selected_[cf])
        except TrainingError as err:
            self.report_['notes'].append(
                f'CF {cf!r}: the chosen {self.selected_[cf].as_dict()} failed on all its '
                f'samples ({err}); fallback: 1 full-covariance component')
            self.selected_[cf] = self.fallback
            self.report_['selected'][cf] = self.fallback.as_dict()
            return fit(self.fallback)

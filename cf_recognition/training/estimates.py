"""What training measures beside the fit: free space, the load-ramp share of a recording and
the CSR to expect on the next run (docs/architecture.md, "Load ramps", "Expected CSR on the
next run")."""
from __future__ import annotations

import numpy as np

from cf_recognition.core.decision import decide
from cf_recognition.core.visits import visits
from cf_recognition.errors import TrainingError
from cf_recognition.names import UNKNOWN
from cf_recognition.training.rejection import run_offset_copies

__all__ = ['weakest_force', 'measured_load_ramp_share', 'next_run_estimate', 'NEXT_RUN_DRAWS']

#: simulated offset draws of the one-recording next-run estimate
NEXT_RUN_DRAWS = 16


def weakest_force(force: np.ndarray, masks) -> int:
    """Free space: the index of the mask whose samples have the weakest mean force (norms
    (n,)). The one rule: the trainer stores its answer in the model."""
    return int(np.argmin([float(np.mean(force[m])) for m in masks]))


def measured_load_ramp_share(force, labels, groups=None, fraction: float = 0.9) -> float | None:
    """The share of load-ramp samples in a recording: the figure of the LoadRamp step.

    force : (n, 3) forces, labels : (n,) CF per sample, groups : (n,) recording per sample
    (None: one), samples in time order per recording. Over the visits of the CFs but free
    space that start or end in free space: the share of their samples whose force is below
    ``fraction`` of their visit's median force. None when no visit starts or ends in free
    space.
    """
    norm = np.linalg.norm(np.asarray(force, dtype=np.float64).reshape(-1, 3), axis=1)
    labels = np.asarray(labels).astype(str)
    n = labels.shape[0]
    groups = np.zeros(n, dtype=np.int64) if groups is None else np.asarray(groups)
    if norm.shape[0] != n or groups.shape != (n,) or n == 0:
        raise TrainingError(f'force ({norm.shape[0]} rows), labels ({n}) and groups '
                            f'{groups.shape} must describe the same non-empty samples')
    cfs = sorted(set(labels.tolist()))
    free = cfs[weakest_force(norm, [labels == cf for cf in cfs])]
    starts, ends = visits(labels, groups)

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


def next_run_estimate(classifier, X, labels, groups, train_ll, recipe, blocks: dict) -> dict:
    """The CSR to expect on a repeat of the demonstrations: {'csr', 'method'}.

    With two or more recordings, the CSR of leaving one recording out (the 'recordings'
    folds of the cross-validation, ``classifier.cv_report_``). With one, no copy can be held
    out; the held-out visits and time blocks stand for poses no recording shows, and are far
    below a repeat. The estimate is then the training samples re-classified by the final model
    with the run-to-run wrench offset the recipe assumes (its RunOffset step) drawn anew: per
    recording and CF one offset ~ N(0, 2 s**2 / K) (the training samples already carry their
    own), ``NEXT_RUN_DRAWS`` draws, their mean. ``blocks``: the extractor's feature blocks.
    """
    report = classifier.cv_report_ or {}
    n_rec = 1 if groups is None else int(np.unique(groups).size)
    by_folds = report.get('cv_csr_by_folds') or {}
    if n_rec >= 2 and 'recordings' in by_folds:
        return {'csr': by_folds['recordings'], 'method': 'leave one recording out'}
    if n_rec >= 2 and recipe.selection.folds == 'recordings' and \
            report.get('cv_csr') is not None:
        return {'csr': report['cv_csr'], 'method': 'leave one recording out'}
    names = np.asarray(classifier.labels_)
    decided = np.asarray(classifier.labels_ + (UNKNOWN,))
    truth = np.asarray(labels).astype(str)
    priors = classifier.log_priors_
    offset = recipe.step('run_offset')
    if offset is None or not any(offset.wrench_std):
        predicted = decided[decide(train_ll, priors)]
        return {'csr': float(np.mean(predicted == truth)),
                'method': 'the training samples re-classified (no run-to-run offset '
                          'assumed: --wrench-bias-std 0)'}
    rng = np.random.default_rng([int(recipe.seed), 1])
    correct = 0.0
    # the wrench block: the forces only, for the contact geometry
    for copy in run_offset_copies(X, truth, groups, names, offset.wrench_std,
                                  blocks['wrench'], rng, NEXT_RUN_DRAWS):
        ll = classifier.log_likelihoods(copy)
        correct += float(np.mean(decided[decide(ll, priors)] == truth))
    return {'csr': correct / NEXT_RUN_DRAWS,
            'method': 'the training samples re-classified with simulated run-to-run '
                      f'wrench offsets ({NEXT_RUN_DRAWS} draws of --wrench-bias-std; '
                      'no copy to hold out)'}

"""Visits: the runs of one label within one recording (docs/architecture.md, "Visits").

A visit of a CF is a maximal run of consecutive samples with its label in one recording; the
training data's visits are what the cross-validation leaves out, what the load-ramp share and
the mean dwell time are measured on, and what the plots draw as bands.
"""
from __future__ import annotations

import numpy as np

__all__ = ['visits']


def visits(labels, groups=None) -> tuple[np.ndarray, np.ndarray]:
    """[start, end) of every visit, in sample order: (starts (v,), ends (v,)) int arrays.

    labels : (n,) per-sample labels in time order per recording; groups : (n,) the recording
    of each sample (None: one), samples of a recording contiguous.
    """
    labels = np.asarray(labels)
    n = labels.shape[0]
    new = np.ones(n, dtype=bool)
    new[1:] = labels[1:] != labels[:-1]
    if groups is not None:
        groups = np.asarray(groups)
        new[1:] |= groups[1:] != groups[:-1]
    starts = np.flatnonzero(new)
    return starts, np.append(starts[1:], n).astype(starts.dtype)

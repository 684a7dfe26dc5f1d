"""LAPACK on one small matrix without ``numpy.linalg``'s per-call checks, for per-step paths.

``numpy.linalg.solve``, ``inv`` and ``svd`` check types and shapes and set up error states
around the same LAPACK gufuncs on every call; on the simulator's 6x6 and 7x7 matrices that
costs more than the factorisation. These call the gufuncs directly, with the signatures
``numpy.linalg`` uses for float64, so the results are the same to the bit. A failure (a
singular matrix, no convergence) gives NaNs and numpy's RuntimeWarning instead of an
exception: the callers' estimates are then non-finite, which they already report as such.
When the private gufuncs are not there (another numpy), ``numpy.linalg`` is used.
"""
from __future__ import annotations

import numpy as np

try:
    from numpy.linalg import _umath_linalg as _gufuncs
    _solve, _inv, _svd_s = _gufuncs.solve, _gufuncs.inv, _gufuncs.svd_s
except (ImportError, AttributeError):       # pragma: no cover - another numpy's layout
    _gufuncs = None


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with a x = b, a (n, n) and b (n, k) float64 (as ``numpy.linalg.solve``)."""
    if _gufuncs is None:                    # pragma: no cover
        return np.linalg.solve(a, b)
    return _solve(a, b, signature='dd->d')


def inv(a: np.ndarray) -> np.ndarray:
    """The inverse of a (n, n) float64 (as ``numpy.linalg.inv``)."""
    if _gufuncs is None:                    # pragma: no cover
        return np.linalg.inv(a)
    return _inv(a, signature='d->d')


def svd(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """u, s, vt of a (m, n) float64, reduced (as ``numpy.linalg.svd(a, full_matrices=False)``)."""
    if _gufuncs is None:                    # pragma: no cover
        return tuple(np.linalg.svd(a, full_matrices=False))
    return _svd_s(a, signature='d->ddd')

"""One BLAS thread for the small dense algebra of fitting (12 x 12 matrices).

Two OpenBLAS threads are several times slower than one for matrices this small, and one
thread makes the sums' order, hence the fitted numbers, the same on every machine.
``threadpoolctl`` sets the limit at run time; it is optional (no rosdep key exists for it, so
a ROS-native install may lack it): without it the fits run with BLAS's own thread count,
which ``OPENBLAS_NUM_THREADS=1`` / ``OMP_NUM_THREADS=1`` set before the process starts.
"""
from __future__ import annotations

import contextlib

try:
    from threadpoolctl import ThreadpoolController
except ImportError:  # optional: see the module docstring
    ThreadpoolController = None

__all__ = ['HAVE_THREADPOOLCTL', 'one_blas_thread']

#: whether the BLAS thread limit is set at run time (threadpoolctl importable)
HAVE_THREADPOOLCTL = ThreadpoolController is not None

_CONTROLLER = None


def one_blas_thread():
    """Context manager that limits BLAS to one thread (a no-op without threadpoolctl).

    The ``ThreadpoolController`` is built once (building one scans the loaded libraries,
    the costly part); entering the returned context is cheap.
    """
    global _CONTROLLER
    if ThreadpoolController is None:
        return contextlib.nullcontext()
    if _CONTROLLER is None:
        import scipy.linalg  # noqa: F401  (load scipy's BLAS too, so it is limited as well)
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1, user_api='blas')

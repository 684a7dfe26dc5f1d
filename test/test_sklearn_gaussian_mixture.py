"""scikit-learn's own GaussianMixture tests, run against ``cf_recognition``'s GaussianMixture.

The test files are read from the installed scikit-learn wheel (a test dependency; nothing of
it is copied into this repository). Their source is compiled with three imports rewritten, so
every test body exercises our classes where it names scikit-learn's:

* ``GaussianMixture`` -> :class:`cf_recognition.core.mixture.GaussianMixture`;
* ``NotFittedError`` and ``ConvergenceWarning`` -> ours (each subclasses what scikit-learn's
  does: ``ValueError`` and ``AttributeError``; ``UserWarning``), because ``pytest.raises`` and
  ``pytest.warns`` test by class and ours cannot subclass scikit-learn's without depending on
  it at run time.

The tests are collected as this module's own. Skipped, each with its reason: the tests of
scikit-learn's private functions (they never touch an estimator), the tests that call or patch
scikit-learn's private methods, the array-API tests (this estimator is numpy only), and the
``BayesianGaussianMixture`` half of ``test_mixture.py`` (not ours). One test is expected to
fail (``XFAILS``, strict): it wants a message of scikit-learn's that states the wrong thing. The
fixtures
``global_dtype`` and ``global_random_seed`` come from scikit-learn's conftest, which is not
loaded here: they are defined below as scikit-learn defines them by default (float64, seed 42;
``SKLEARN_RUN_FLOAT32_TESTS=1`` adds float32, as in scikit-learn).

At the end, scikit-learn's generic estimator checks (``parametrize_with_checks``) run on our
GaussianMixture, two of them expected to fail, each with its reason.
"""
from __future__ import annotations

import os
import re
import types
from pathlib import Path

import numpy as np
import pytest

sklearn = pytest.importorskip('sklearn')
from sklearn.utils.estimator_checks import parametrize_with_checks  # noqa: E402

from cf_recognition.core.mixture import GaussianMixture  # noqa: E402

_TESTS_DIR = Path(sklearn.__file__).parent / 'mixture' / 'tests'

# (pattern in the file, replacement): the imports that name what we replace.
_REWRITES = (
    (r'^from sklearn\.mixture import GaussianMixture$',
     'from cf_recognition.core.mixture import GaussianMixture'),
    (r'^from sklearn\.mixture import BayesianGaussianMixture, GaussianMixture$',
     'from sklearn.mixture import BayesianGaussianMixture\n'
     'from cf_recognition.core.mixture import GaussianMixture'),
    (r'^from sklearn\.exceptions import ConvergenceWarning, NotFittedError$',
     'from cf_recognition.core.mixture import ConvergenceWarning, NotFittedError'),
    # warning filters in marks name the class by its dotted path
    (r'ignore::sklearn\.exceptions\.ConvergenceWarning',
     'ignore::cf_recognition.core.mixture.ConvergenceWarning'),
)

_PRIVATE_FUNCTIONS = "tests scikit-learn's private functions only, never an estimator"
_PRIVATE_METHODS = "calls or patches scikit-learn's private methods"
_ARRAY_API = 'array-API namespaces: this GaussianMixture is numpy only'
SKIPS = {
    'test_suffstat_sk_full': _PRIVATE_FUNCTIONS,
    'test_suffstat_sk_tied': _PRIVATE_FUNCTIONS,
    'test_suffstat_sk_diag': _PRIVATE_FUNCTIONS,
    'test_gaussian_suffstat_sk_spherical': _PRIVATE_FUNCTIONS,
    'test_compute_log_det_cholesky': _PRIVATE_FUNCTIONS,
    'test_gaussian_mixture_log_probabilities': _PRIVATE_FUNCTIONS,
    'test_gaussian_mixture_precisions_init': _PRIVATE_METHODS + ' (_set_parameters, '
                                              '_initialize)',
    'test_gaussian_mixture_all_init_does_not_estimate_gaussian_parameters':
        _PRIVATE_METHODS + ' (patches _estimate_gaussian_parameters; the behaviour is '
                           'tested in test_gmm.py)',
    'test_gaussian_mixture_array_api_compliance': _ARRAY_API,
    'test_gaussian_mixture_raises_where_array_api_not_implemented': _ARRAY_API,
}
# Run, expected to fail: scikit-learn's expected message is wrong, ours is right. strict, so
# a scikit-learn release that fixes its message turns this into a failure to revisit.
XFAILS = {
    'test_check_weights': "scikit-learn's message labels the smallest weight 'max value' and "
                          "the largest 'min value'; ours labels them as they are (the rest of "
                          'the weights checks are in test_gmm.py)',
}


def _load(filename: str) -> types.ModuleType:
    """The scikit-learn test file, compiled with the imports rewritten (see module doc)."""
    path = _TESTS_DIR / filename
    source = path.read_text(encoding='utf-8')
    for pattern, replacement in _REWRITES:
        source = re.sub(pattern, replacement, source, flags=re.MULTILINE)
    if 'cf_recognition.core.mixture import GaussianMixture' not in source:
        raise RuntimeError(f'{path}: the GaussianMixture import was not found to rewrite: '
                           'this scikit-learn version lays its tests out differently')
    module = types.ModuleType(f'sklearn_tests_{path.stem}')
    module.__file__ = str(path)
    exec(compile(source, str(path), 'exec'), module.__dict__)  # noqa: S102 (a test file)
    return module


def _collect(module: types.ModuleType) -> None:
    """Make the module's test functions this module's, with the skips applied."""
    for name, obj in vars(module).items():
        if not (name.startswith('test_') and callable(obj)):
            continue
        if name in SKIPS:
            if SKIPS[name] is _ARRAY_API:  # one skipped item, not one per namespace and dtype
                obj.pytestmark = [m for m in getattr(obj, 'pytestmark', [])
                                  if m.name != 'parametrize']
            obj = pytest.mark.skip(reason=SKIPS[name])(obj)
        elif name in XFAILS:
            obj = pytest.mark.xfail(reason=XFAILS[name], strict=True)(obj)
        globals()[name] = obj


_collect(_load('test_gaussian_mixture.py'))
_mixture_tests = _load('test_mixture.py')
for _name in ('test_gaussian_mixture_n_iter',
              'test_mixture_n_components_greater_than_n_samples_error'):
    _fn = getattr(_mixture_tests, _name)
    # The file parametrizes over instances of both mixtures; run ours only.
    _fn.pytestmark = [m for m in _fn.pytestmark if m.name != 'parametrize']
    globals()[_name] = pytest.mark.parametrize(
        'estimator', [_mixture_tests.GaussianMixture()], ids=['GaussianMixture'])(_fn)


@pytest.fixture(params=[np.float64] + ([np.float32]
                if os.environ.get('SKLEARN_RUN_FLOAT32_TESTS') == '1' else []),
                ids=lambda dtype: dtype.__name__)
def global_dtype(request):
    """scikit-learn's fixture: float64, and float32 when SKLEARN_RUN_FLOAT32_TESTS=1."""
    return request.param


@pytest.fixture
def global_random_seed():
    """scikit-learn's fixture at its default (SKLEARN_TESTS_GLOBAL_RANDOM_SEED unset): 42."""
    return int(os.environ.get('SKLEARN_TESTS_GLOBAL_RANDOM_SEED', '42'))


# scikit-learn's generic estimator checks (sklearn.utils.estimator_checks) on our mixture.
_EXPECTED_FAILED_CHECKS = {
    'check_estimators_unfitted': "wants scikit-learn's own NotFittedError class; ours is a "
                                 'ValueError and AttributeError like it, without the import',
    'check_dtype_object': 'wants a TypeError for a dict inside an object array; ours raises '
                          'the package\'s TrainingError (a ValueError) naming the bad value',
}


@parametrize_with_checks([GaussianMixture(random_state=0)],
                         expected_failed_checks=lambda _: _EXPECTED_FAILED_CHECKS)
def test_scikit_learn_estimator_checks(estimator, check):
    check(estimator)

"""Free space's covariance types (``CFClassifier(free_space_covariance_candidates=...)``,
``train_model(free_space_covariance=...)``; off by default): the CF of the weakest mean force
is chosen among them, every other CF among ``covariance_candidates``."""
from __future__ import annotations

import numpy as np
import pytest
from test_load_ramp import _recording
from test_wrench_bias import bag  # noqa: F401  (the fixture)

from cf_recognition.cli.trainer import train_model
from cf_recognition.core.classifier import CFClassifier
from cf_recognition.errors import TrainingError

SEED = 59


def _correlated(rng, n=600):
    """_recording's two CFs with strongly correlated signals in both, so the selection
    picks full covariances where it may."""
    X, y = _recording(rng, n)
    mix = np.eye(12) + 0.9 * np.eye(12, k=6) + 0.9 * np.eye(12, k=-6)
    X[y == 'fs'] = X[y == 'fs'] @ mix
    press = X[y == 'press']
    X[y == 'press'] = press.mean(axis=0) + (press - press.mean(axis=0)) @ mix
    return X, y


def test_free_space_is_chosen_among_its_own_types_only():
    X, y = _correlated(np.random.default_rng(SEED))
    free = CFClassifier(n_components='auto', free_space_covariance_candidates=['diag']).fit(X, y)
    plain = CFClassifier(n_components='auto').fit(X, y)
    assert plain.cv_report_['selected']['fs']['covariance_type'] == 'full'
    assert free.cv_report_['selected']['fs']['covariance_type'] == 'diag'
    assert free.covariance_types_['fs'] == 'diag'
    assert free.cv_report_['selected']['press'] == plain.cv_report_['selected']['press']
    assert free.cv_report_['free_space'] == {'cf': 'fs', 'covariance_types': ['diag']}
    assert 'free_space' not in plain.cv_report_


@pytest.mark.parametrize('value', [[], 'diag', ['diagonal'], [3]])
def test_bad_free_space_types_are_refused(value):
    X, y = _recording(np.random.default_rng(SEED))
    with pytest.raises(TrainingError, match='free_space_covariance_candidates must be a '
                                            'non-empty list'):
        CFClassifier(n_components='auto', free_space_covariance_candidates=value).fit(X, y)


def test_train_model_passes_the_types_and_chooses_as_every_cf_by_default(bag):  # noqa: F811
    from cf_recognition.io.dataset import load_dataset
    data = load_dataset(bag)
    default, _ = train_model(data, rejection_quantile=None)
    assert default.classifier.free_space_covariance_candidates is None
    assert 'free_space' not in default.classifier.cv_report_
    diag, _ = train_model(data, rejection_quantile=None, free_space_covariance=('diag',))
    assert diag.classifier.cv_report_['free_space'] == {'cf': 'fs', 'covariance_types': ['diag']}
    assert diag.classifier.covariance_types_['fs'] == 'diag'

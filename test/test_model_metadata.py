"""A model's metadata is checked at load as strictly as its arrays, and the pipeline refuses
settings it cannot work with by name, so no later parameter change meets a bad value."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_dataset import SEQUENCE, synthetic_samples, write_bag

from cf_recognition import cli
from cf_recognition.core.model_io import content_sha256, load_model, save_model, write_arrays
from cf_recognition.core.pipeline import PipelineError, RecognitionPipeline
from cf_recognition.errors import ModelFileError
from cf_recognition.io.dataset import load_dataset
from cf_recognition.training import PAPER, train


@pytest.fixture(scope='module')
def trained(tmp_path_factory):
    """(model path, bag) of a small model trained as ``train --preset paper`` would."""
    root = tmp_path_factory.mktemp('meta')
    bag = write_bag(root / 'run', synthetic_samples(SEQUENCE, seed=5))
    model, _ = train(load_dataset(bag), PAPER)
    return save_model(model, root / 'm.npz'), bag


def _rewritten(path, tmp_path, **metadata):
    """The model at ``path`` with ``metadata`` entries changed and the hash recomputed (as a
    careful hand edit would leave it)."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(str(arrays['metadata_json'][()]))
    meta['metadata'].update(metadata)
    arrays['metadata_json'] = np.array(json.dumps(meta), dtype=np.str_)
    arrays['content_sha256'] = np.array(content_sha256(arrays), dtype=np.str_)
    return write_arrays(arrays, tmp_path / 'edited.npz')


@pytest.mark.parametrize('value', ['abc', 0.0, -1.0, [1.0], True])
def test_a_bad_stored_dwell_time_is_refused_at_load(trained, tmp_path, value):
    path = _rewritten(trained[0], tmp_path, dwell_time_s=value)
    with pytest.raises(ModelFileError, match=r'metadata\.dwell_time_s must be a finite number'):
        load_model(path)


def test_the_stored_dwell_time_and_its_absence_load(trained, tmp_path):
    model = load_model(trained[0])
    assert model.metadata['dwell_time_s'] > 0.0 and 'recipe' in model.metadata
    absent = load_model(_rewritten(trained[0], tmp_path, dwell_time_s=None))
    assert RecognitionPipeline(absent, smoothing='hmm').dwell_time_s > 0.0   # the default


@pytest.mark.parametrize('settings, reason', [
    ({'smoothing': 'kalman'}, 'not one of'),
    ({'smoothing': 'hmm', 'dwell_time_s': -0.5}, 'dwell_time_s must be a positive number'),
    ({'smoothing': 'hmm', 'dwell_time_s': math.nan}, 'dwell_time_s must be a positive number'),
    ({'smoothing': 'hmm', 'dwell_time_s': 'abc'}, 'dwell_time_s must be a positive number'),
    ({'reject_unknown': True}, 'no rejection thresholds'),
])
def test_the_pipeline_refuses_settings_it_cannot_work_with(trained, settings, reason):
    model = load_model(trained[0])
    model.classifier.rejection_thresholds_ = None
    with pytest.raises(PipelineError, match=reason):
        RecognitionPipeline(model, **settings)


def test_evaluate_with_hmm_and_a_bad_dwell_time_says_so_in_one_line(trained, tmp_path, capsys):
    path, bag = trained
    status = cli.main(['evaluate', str(_rewritten(path, tmp_path, dwell_time_s='abc')),
                       str(bag), '--smoothing', 'hmm'])
    err = capsys.readouterr().err
    assert status != 0 and 'dwell_time_s must be a finite number' in err
    assert 'Traceback' not in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as stop:
        cli.main(['evaluate', str(path), str(bag), '--smoothing', 'hmm', '--dwell-time-s', '0'])
    assert stop.value.code == 2 and 'Traceback' not in capsys.readouterr().err

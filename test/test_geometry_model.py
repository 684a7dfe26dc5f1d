"""--preset geometry end to end: a simulated run of the short task trains a contact-geometry
model whose file loads and evaluates (the pipeline's per-sample path agreeing with the
vectorised one), that reports what it expects on another program, and an object the recorded
poses cannot fit is a clear error of train."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cf_recognition import cli
from cf_recognition.core.contact_geometry import ContactGeometryExtractor
from cf_recognition.core.model_io import load_model
from cf_recognition.core.pipeline import RecognitionPipeline
from cf_recognition.io.dataset import load_dataset


def run(argv, capsys) -> tuple[int, str, str]:
    status = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return status, out.out, out.err


@pytest.fixture(scope='module')
def short_bag(tmp_path_factory):
    from cf_sim_bridge.record import simulate_to_bag
    bag = tmp_path_factory.mktemp('geometry') / 'short_1'
    simulate_to_bag('short', 1, bag)
    return bag


def test_a_geometry_model_trains_loads_and_recognises(short_bag, tmp_path, capsys):
    model_path = tmp_path / 'geometry.npz'
    status, out, _ = run(['train', short_bag, '--out', model_path, '--preset', 'geometry',
                          '--json'], capsys)
    assert status == 0
    report = json.loads(out.strip().splitlines()[-1])
    assert report['recipe'] == 'geometry' and 0.9 < report['next_program_csr'] <= 1.0
    model = load_model(model_path)
    assert isinstance(model.extractor, ContactGeometryExtractor)
    assert model.extractor.feature_names[0] == 'floor_force_n'
    status, out, _ = run(['evaluate', model_path, short_bag, '--json'], capsys)
    assert status == 0 and json.loads(out.strip().splitlines()[-1])['csr'] > 0.95
    # the node's per-sample path gives the vectorised decisions
    ds = load_dataset([str(short_bag)])
    fixture = (ds.fixture_position, ds.fixture_quaternion)
    pipe = RecognitionPipeline(model)
    batch = pipe.run(ds.stamps_ns, ds.wrench, ds.position, ds.quaternion, fixture=fixture)
    from cf_recognition.core.fixture import FixturePose
    pipe = RecognitionPipeline(model)
    pipe.use_fixture(FixturePose.from_values([*ds.fixture_position[0],
                                              *ds.fixture_quaternion[0]]))
    one = [pipe.step(int(s), w, p, q) for s, w, p, q in
           zip(ds.stamps_ns[:300], ds.wrench[:300], ds.position[:300], ds.quaternion[:300])]
    assert list(np.asarray(batch.labels)[:300]) == one


@pytest.mark.parametrize('option, message', [
    (['--object-sides', '0.09'], 'inside plane'),
    (['--object-sides', '0.05'], 'no vertex ever comes within'),
])
def test_an_object_the_poses_cannot_fit_is_a_clear_error_of_train(short_bag, tmp_path, capsys,
                                                                   option, message):
    status, _, err = run(['train', short_bag, '--out', tmp_path / 'm.npz', '--preset',
                          'geometry', *option], capsys)
    assert status != 0 and message in err and 'Traceback' not in err
    assert not (tmp_path / 'm.npz').exists()


def test_object_options_need_the_geometry_preset(short_bag, tmp_path, capsys):
    status, _, err = run(['train', short_bag, '--out', tmp_path / 'm.npz', '--object-sides',
                          '0.07'], capsys)
    assert status != 0 and '--preset geometry' in err

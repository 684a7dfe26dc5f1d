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


def test_a_stated_object_makes_the_geometry_recipe_the_default(short_bag, tmp_path, capsys):
    (tmp_path / 'cube.yaml').write_text('sides_m: 0.07\ntool_to_object: [0, 0, 0, 0, 0, 0, 1]\n')
    status, out, _ = run(['train', short_bag, '--out', tmp_path / 'm.npz', '--object',
                          tmp_path / 'cube.yaml', '--json'], capsys)
    report = json.loads(out.strip().splitlines()[-1])
    assert status == 0 and report['recipe'] == 'geometry' and report['preset'] is None
    assert report['pose_offset_std'] == 0 and report['next_program_csr'] is not None
    assert not any('no object geometry' in w for w in report['warnings'])
    # the text report names the features the model has
    status, out, _ = run(['train', short_bag, '--out', tmp_path / 'm2.npz', '--object',
                          tmp_path / 'cube.yaml'], capsys)
    assert status == 0 and 'contact-geometry features in the fixture frame' in out
    assert 'pose features' not in out


def test_without_an_object_train_keeps_the_default_and_warns_once(short_bag, tmp_path, capsys):
    status, out, _ = run(['train', short_bag, '--out', tmp_path / 'm.npz'], capsys)
    assert status == 0
    warned = [line for line in out.splitlines() if 'no object geometry stated' in line]
    assert len(warned) == 1 and warned[0].startswith('warning:') and '--object' in warned[0]
    assert load_model(tmp_path / 'm.npz').metadata['recipe']['name'] == 'default'
    # chosen explicitly: the same model, without the warning
    status, out, _ = run(['train', short_bag, '--out', tmp_path / 'd.npz', '--preset',
                          'default'], capsys)
    assert status == 0 and 'no object geometry stated' not in out
    assert load_model(tmp_path / 'd.npz').metadata['recipe']['name'] == 'default'


@pytest.mark.parametrize('text, message', [
    ('side: 0.07\n', 'expected a mapping with sides_m'),
    ('sides_m: [0.07, -1, 0.07]\n', 'positive lengths'),
    ('sides_m: 0.07\ntool_to_object: [0, 0, 0]\n', '7 numbers'),
])
def test_a_bad_object_file_is_a_one_line_error(short_bag, tmp_path, capsys, text, message):
    (tmp_path / 'bad.yaml').write_text(text)
    status, _, err = run(['train', short_bag, '--out', tmp_path / 'm.npz', '--object',
                          tmp_path / 'bad.yaml'], capsys)
    assert status != 0 and message in err and 'Traceback' not in err
    assert not (tmp_path / 'm.npz').exists()


def test_an_object_with_a_preset_that_cannot_use_it_is_refused(short_bag, tmp_path, capsys):
    for preset in ('default', 'paper'):
        status, _, err = run(['train', short_bag, '--out', tmp_path / 'm.npz', '--preset',
                              preset, '--object-sides', '0.07'], capsys)
        assert status != 0 and f'--preset {preset} does not use it' in err


def test_the_shipped_object_file_and_the_demo_state_the_simulators_cube():
    from pathlib import Path

    from cf_recognition.cli.trainer import read_object_file
    from cf_sim_bridge.demo import object_options
    from cf_sim_bridge.scene import SceneConfig
    side = SceneConfig().cube_side_m
    shipped = read_object_file(Path(__file__).resolve().parent.parent / 'config' /
                               'sim_object.yaml')
    assert shipped == {'object_sides_m': (side, side, side),
                       'tool_to_object': (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)}
    options = object_options()
    assert options[options.index('--object-sides') + 1] == f'{side:g}'

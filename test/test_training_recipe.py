"""The training layer: one recipe for the command line, the Python API and the model file."""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np
import pytest
from test_dataset import SEQUENCE, synthetic_samples, write_bag

from cf_recognition import cli
from cf_recognition.cli import trainer
from cf_recognition.core.model_io import load_model
from cf_recognition.core.pipeline import RecognitionPipeline
from cf_recognition.errors import CFRecognitionError, TrainingError
from cf_recognition.training import (
    BIC,
    DEFAULT,
    GEOMETRY,
    PAPER,
    ContactPoses,
    CrossValidation,
    Fixed,
    LoadRamp,
    Recipe,
    RunOffset,
)

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).resolve().parent / 'fixtures'
LONG = tuple((cf, 3 * n) for cf, n in SEQUENCE)


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    trainer.add_arguments(parser)
    return parser.parse_args(['bag', '--out', 'm.npz', *argv])


def _fitted_arrays(path) -> dict:
    """A model file's arrays without its metadata and hash: what was fitted."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files if k not in ('metadata_json', 'content_sha256')}


def test_recipes_round_trip_through_their_stored_form():
    for recipe in (DEFAULT, PAPER, DEFAULT.without('load_ramp').replace(seed=3),
                   PAPER.replace(structure='per_signal', selection=BIC(max_components=4))):
        assert Recipe.from_dict(recipe.to_dict()) == recipe


def test_a_variant_changes_one_step_and_leaves_the_named_recipe_alone():
    wider = DEFAULT.with_step(ContactPoses(2.0))
    assert wider.step('contact_poses') == ContactPoses(2.0)
    assert DEFAULT.step('contact_poses') == ContactPoses()
    assert [s.name for s in wider.widen] == [s.name for s in DEFAULT.widen]
    assert DEFAULT.without('run_offset').step('run_offset') is None
    with pytest.raises(TrainingError, match='not a widen step'):
        DEFAULT.replace(widen=(LoadRamp(),))


@pytest.mark.parametrize('make, message', [
    (lambda: LoadRamp(1.5), r'load_ramp share must be in \[0, 1\]'),
    (lambda: RunOffset((1.0, 2.0)), 'needs 6 values'),
    (lambda: ContactPoses(float('nan')), 'finite number'),
    (lambda: Fixed(0), 'integer >= 1'),
    (lambda: CrossValidation(covariance_types=('round',)), 'covariance_types'),
    (lambda: DEFAULT.replace(structure='per_signal'), 'cross-validation chooses joint'),
    (lambda: DEFAULT.replace(rejection_quantile=0.7), r'\(0, 0.5\)'),
    (lambda: Recipe.from_dict({'name': 'x', 'selection': {'method': 'holdout'}}),
     'unknown selection'),
])
def test_a_bad_recipe_is_refused_with_what_is_wrong(make, message):
    with pytest.raises(TrainingError, match=message):
        make()


def test_flags_become_the_recipe():
    assert trainer.recipe_from_args(_args()) == DEFAULT
    assert trainer.recipe_from_args(_args('--preset', 'paper')) == PAPER
    recipe = trainer.recipe_from_args(_args('--load-ramp', '0', '--wrench-bias-std', '1,0.5',
                                            '--cv-score', 'loglik', '--reg-covar', '1e-3',
                                            '--seed', '4'))
    assert recipe.step('load_ramp') is None and recipe.seed == 4
    assert recipe.step('run_offset') == RunOffset((1.0, 1.0, 1.0, 0.5, 0.5, 0.5))
    assert recipe.selection == CrossValidation(criterion='loglik', reg_covars=(1e-3,))
    assert recipe.reg_covar == 1e-3
    assert trainer.recipe_from_args(_args('--components', '2')).selection == Fixed(2)
    assert trainer.recipe_from_args(_args('--structure', 'per_signal')).selection == BIC()
    with pytest.raises(CFRecognitionError, match='cannot be combined with --load-ramp'):
        trainer.recipe_from_args(_args('--preset', 'paper', '--load-ramp', '0.2'))


def test_a_stated_object_chooses_the_geometry_recipe_and_its_offsets():
    assert trainer.recipe_from_args(_args('--object-sides', '0.07')) == GEOMETRY
    recipe = trainer.recipe_from_args(_args('--object-sides', '0.07', '--pose-offset-std',
                                            '1e-4', '--wrench-bias-std', '0'))
    assert recipe.step('run_offset') == RunOffset((0.0,) * 6, distance_std=1e-4)
    assert trainer.recipe_from_args(_args('--preset', 'default')) == DEFAULT
    with pytest.raises(CFRecognitionError, match='--pose-offset-std widens'):
        trainer.recipe_from_args(_args('--pose-offset-std', '1e-4'))


def _readme_example() -> str:
    """The documented Python API example (README.md or docs/*.md): the Python block that
    trains with the recipe."""
    for page in [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]:
        blocks = re.findall(r'```python\n(.*?)```', page.read_text(), flags=re.S)
        found = [b for b in blocks if 'from cf_recognition.training import' in b
                 and 'train(data' in b]
        if found:
            return found[0]
    raise AssertionError('no documented Python example trains with cf_recognition.training')


def test_the_readme_example_trains_the_model_of_cf_recognition_train(tmp_path, monkeypatch,
                                                                     capsys):
    write_bag(tmp_path / 'run_a1', synthetic_samples(LONG, seed=1))
    monkeypatch.chdir(tmp_path)
    exec(compile(_readme_example(), 'README.md', 'exec'), {})   # writes model.npz
    assert cli.main(['train', 'run_a1', '--out', 'cli.npz']) == 0
    capsys.readouterr()
    example, command = _fitted_arrays('model.npz'), _fitted_arrays('cli.npz')
    assert sorted(example) == sorted(command)
    for key in command:
        np.testing.assert_array_equal(example[key], command[key], err_msg=key)
    assert load_model('model.npz').metadata['recipe'] == load_model('cli.npz').metadata['recipe']


def test_a_model_written_before_the_training_layer_predicts_as_it_did():
    """``model_3d78d93.npz`` is what ``cf-recognition train`` wrote at commit 3d78d93 (the
    default model, one simulated task A run, seed 2401); ``model_3d78d93_samples.npz`` holds
    every 8th sample of another run (task A, seed 2402) and the CF that commit's ``evaluate``
    decided for each. Every model a released version wrote must keep loading and deciding
    the same."""
    model = load_model(FIXTURES / 'model_3d78d93.npz')
    assert model.model_id == '5905ed4c02ea'
    with np.load(FIXTURES / 'model_3d78d93_samples.npz', allow_pickle=False) as s:
        features = model.extractor.transform(
            s['wrench'], s['position'], s['quaternion'],
            fixture=(s['fixture_position'], s['fixture_quaternion']))
        decided = RecognitionPipeline(model).decide(
            model.classifier.log_likelihoods(features), s['stamps_ns']).labels
        expected = s['predicted']
    assert decided.shape == expected.shape and expected.size > 500
    assert np.mean(decided == expected) >= 0.999

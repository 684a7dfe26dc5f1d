"""The switch hold of rejection: the first samples after a change of the winner are unknown.

The rule on hand-made winner sequences and against a naive reference, its measurement on the
training fit, its record in the model file, the pipeline's two forms and the node's
``reject_unknown`` path (test_recognizer_node.py; docs/architecture.md, "The decision")."""
from __future__ import annotations

import json

import numpy as np
import pytest
from test_recognizer_node import LABELS_A, fit_and_save, synthetic_stream

from cf_recognition.core import model_io
from cf_recognition.core.decision import (
    SwitchHold,
    held_after_switch,
    switch_hold_samples,
    winners,
)
from cf_recognition.core.pipeline import RecognitionPipeline
from cf_recognition.errors import ModelFileError, TrainingError
from cf_recognition.names import UNKNOWN

PERIOD_NS = 10_000_000


def _reference(winner, hold: int, segments) -> list[bool]:
    """The rule written out sample by sample: held while fewer than ``hold`` samples have
    passed since the winner last changed within the segment (no winner: -1, changes
    nothing)."""
    out, last, since = [], -1, hold
    for i, w in enumerate(winner):
        if i == 0 or segments[i] != segments[i - 1]:
            last, since = -1, hold
        if w >= 0 and last >= 0 and w != last:
            since = 0
        if w >= 0:
            last = w
        out.append(since < hold)
        since += 1
    return out


def test_the_hold_covers_the_samples_after_each_switch():
    w = [0, 0, 1, 1, 1, 1, 2, 0, 0, 0]
    assert held_after_switch(w, 2).tolist() == [False, False, True, True, False, False,
                                                True, True, True, False]
    assert held_after_switch(w, 0).tolist() == [False] * 10
    # no winner (-1) neither ends nor starts a run: 1 -> -1 -> 1 is no switch, 1 -> -1 -> 2 is
    assert held_after_switch([1, -1, 1, 1, -1, 2, 2], 1).tolist() == [
        False, False, False, False, False, True, False]
    # a new segment (recording, restart) starts afresh: its first winner is no switch
    assert held_after_switch([0, 0, 1, 1, 1], 3, segments=[0, 0, 1, 1, 1]).tolist() == \
        [False] * 5


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_vectorised_stepwise_and_reference_agree(seed):
    rng = np.random.default_rng(seed)
    for _ in range(100):
        n = int(rng.integers(1, 60))
        w = np.where(rng.random(n) < 0.8, 0, rng.integers(-1, 4, n))
        w = np.where(rng.random(n) < 0.5, np.roll(w, 1), w)
        segments = np.cumsum(rng.random(n) < 0.08)
        hold = int(rng.integers(0, 5))
        step, stepped = SwitchHold(hold), []
        for i in range(n):
            if i and segments[i] != segments[i - 1]:
                step.reset()
            stepped.append(step.update(int(w[i])))
        expected = _reference(w.tolist(), hold, segments.tolist())
        assert held_after_switch(w, hold, segments).tolist() == expected
        assert stepped == expected


def test_winners_mark_samples_without_any_likelihood():
    post = np.array([[0.0, 1.0], [-np.inf, -np.inf], [3.0, -np.inf]])
    assert winners(post).tolist() == [1, -1, 0]


def _posterior(winner, n_cf=3):
    post = np.full((len(winner), n_cf), -5.0)
    post[np.arange(len(winner)), winner] = 0.0
    return post


def test_the_hold_is_measured_from_the_training_fits_disagreements():
    cfs = ('a', 'b', 'c')
    # labels a*10 b*10 c*10 a*10; the fit switches 1, 3 and 2 samples before the labels do
    labels = np.repeat(['a', 'b', 'c', 'a'], 10)
    winner = np.repeat([0, 1, 2, 0], 10)
    for change, early in ((10, 1), (20, 3), (30, 2)):
        winner[change - early:change] = winner[change]
    record = switch_hold_samples(_posterior(winner), labels, cfs, coverage=1.0)
    assert record == {'samples': 3, 'coverage': 1.0, 'n_switches': 3, 'n_disagreeing': 6}
    # offsets 0,0,0,1,1,2: half of them are the first sample after a switch
    assert switch_hold_samples(_posterior(winner), labels, cfs, coverage=0.5)['samples'] == 1
    assert switch_hold_samples(_posterior(winner), labels, cfs, coverage=0.9)['samples'] == 3
    # a fit that switches with the labels or late needs no hold
    late = np.repeat([0, 1, 2, 0], 10)
    late[10:12] = 0
    assert switch_hold_samples(_posterior(late), labels, cfs)['samples'] == 0
    # each recording on its own: a group's first sample is no switch
    groups = np.repeat([0, 1], 20)
    winner2 = np.repeat([0, 1, 2, 0], 10)
    assert switch_hold_samples(_posterior(winner2), labels, cfs, groups)['n_switches'] == 2
    with pytest.raises(ValueError, match='coverage'):
        switch_hold_samples(_posterior(winner), labels, cfs, coverage=0.0)


def test_training_measures_and_the_model_file_keeps_the_hold(tmp_path):
    path = fit_and_save(tmp_path / 'r.npz', LABELS_A, seed=3, rejection_quantile=0.01)
    model = model_io.load_model(path)
    record = model.classifier.switch_hold_
    assert record is not None and record['coverage'] == 0.9 and record['samples'] >= 1
    assert record['n_disagreeing'] >= 1
    # round trip of a stated hold
    model.classifier.switch_hold_ = dict(record, samples=4)
    again = model_io.load_model(model_io.save_model(model, tmp_path / 'r4.npz'))
    assert again.classifier.switch_hold_ == dict(record, samples=4)
    assert RecognitionPipeline(again, reject_unknown=True).switch_hold == 4
    # without rejection thresholds training measures no hold, and the file has none
    plain = model_io.load_model(fit_and_save(tmp_path / 'p.npz', LABELS_A, seed=3))
    assert plain.classifier.switch_hold_ is None
    with pytest.raises(TrainingError, match='shape'):
        model.classifier.measure_switch_hold(np.zeros((3, 2)), ['a'] * 3)


def _edited(path, tmp_path, edit):
    """The model file at ``path`` with its metadata JSON changed by ``edit`` and the hash
    recomputed (as a careful hand edit, or an older writer, would leave it)."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(str(arrays['metadata_json'][()]))
    edit(meta)
    arrays['metadata_json'] = np.array(json.dumps(meta), dtype=np.str_)
    arrays['content_sha256'] = np.array(model_io.content_sha256(arrays), dtype=np.str_)
    return model_io.write_arrays(arrays, tmp_path / 'edited.npz')


@pytest.mark.parametrize('hold', [-1, 1.5, 'two', None])
def test_a_bad_stored_hold_is_refused_at_load(tmp_path, hold):
    path = fit_and_save(tmp_path / 'r.npz', LABELS_A, seed=3, rejection_quantile=0.01)
    edited = _edited(path, tmp_path, lambda meta: meta['switch_hold'].update(samples=hold))
    with pytest.raises(ModelFileError, match=r'switch_hold\.samples must be a whole number'):
        model_io.load_model(edited)


def test_a_file_with_thresholds_and_no_hold_rejects_by_the_thresholds_alone(tmp_path):
    """Model files written before the hold keep loading and deciding as they did."""
    path = fit_and_save(tmp_path / 'r.npz', LABELS_A, seed=3, rejection_quantile=0.05)
    model = model_io.load_model(_edited(path, tmp_path, lambda meta: meta.pop('switch_hold')))
    assert model.classifier.switch_hold_ is None
    stream = synthetic_stream(LABELS_A, 15, 6, seed=9)
    decided = RecognitionPipeline(model, reject_unknown=True).run(
        np.arange(len(stream)), stream.wrench, stream.position, stream.quaternion).labels
    features = model.extractor.transform(stream.wrench, stream.position, stream.quaternion)
    by_thresholds = model.classifier.predict(features, reject_unknown=True)
    assert decided.tolist() == by_thresholds.tolist() and UNKNOWN in decided


@pytest.fixture(scope='module')
def held_model(tmp_path_factory):
    path = fit_and_save(tmp_path_factory.mktemp('hold') / 'r.npz', LABELS_A, seed=5,
                        rejection_quantile=0.01)
    model = model_io.load_model(path)
    model.classifier.switch_hold_ = {'samples': 3}
    return model_io.save_model(model, path.with_name('r3.npz'))


@pytest.mark.parametrize('smoothing', ['none', 'hmm'])
def test_the_pipeline_holds_alike_per_sample_and_per_recording(held_model, smoothing):
    model = model_io.load_model(held_model)
    stream = synthetic_stream(LABELS_A, 25, 10, seed=8)
    n = len(stream)
    stamps = 1_000 * PERIOD_NS + np.arange(n) * PERIOD_NS
    stamps[n // 2:] -= 300 * PERIOD_NS  # a restart: the count starts afresh, as the filter
    options = dict(smoothing=smoothing, dwell_time_s=0.2, reject_unknown=True)
    batch = RecognitionPipeline(model, **options).run(stamps, stream.wrench, stream.position,
                                                      stream.quaternion)
    online = RecognitionPipeline(model, **options)
    stepped = [online.step(int(stamps[i]), stream.wrench[i], stream.position[i],
                           stream.quaternion[i]) for i in range(n)]
    assert stepped == batch.labels.tolist()
    # the hold is there: after every switch of the winner the next three samples are unknown
    w = winners(batch.log_posterior)
    switches = np.flatnonzero(w[1:] != w[:-1]) + 1
    switches = switches[switches != n // 2]
    assert switches.size >= 5
    for s in switches:
        assert set(batch.labels[s:s + 3]) == {UNKNOWN}
    # and only with rejection, and only as the model says
    model.classifier.switch_hold_ = {'samples': 0}
    thresholds_only = RecognitionPipeline(model, **options).run(
        stamps, stream.wrench, stream.position, stream.quaternion).labels
    assert np.sum(thresholds_only == UNKNOWN) < np.sum(batch.labels == UNKNOWN)
    assert RecognitionPipeline(model, smoothing=smoothing, dwell_time_s=0.2).switch_hold == 0


def test_thresholds_from_offset_copies_hold_on_a_run_with_another_offset():
    """With a run-to-run wrench offset in the recipe the thresholds are the quantile of the
    training samples as a repeat shows them (moved by a drawn offset): in a world whose
    offsets are what the model assumes, a new run's samples fall below them about as often as
    the quantile says, and below the training samples' own quantile far more often."""
    from cf_recognition.training import PAPER, Fixed, RunOffset, fit_classifier
    rng = np.random.default_rng(11)

    def run(offset, n=400):  # two CFs apart in the first force
        X = rng.normal(0.0, 1.0, (2 * n, 12))
        X[:n, :6] *= 0.3
        X[n:, 0] += 4.0
        return X + offset, np.array(['contact'] * n + ['free'] * n)

    s, q = 0.6, 0.01
    X, y = run(np.zeros(12))
    recipe = PAPER.replace(selection=Fixed(1, 'full'), rejection_quantile=q)
    offset = fit_classifier(X, y, recipe=recipe.replace(widen=(RunOffset((s,) * 6),)))
    own = fit_classifier(X, y, recipe=recipe.replace(widen=(RunOffset((s,) * 6),)))
    own_ll = own.log_likelihoods(X)
    own.rejection_thresholds_ = np.array([np.quantile(own_ll[y == cf, i], q)
                                          for i, cf in enumerate(own.labels_)])
    assert np.all(offset.rejection_thresholds_ < own.rejection_thresholds_)
    rejected = {'offset': [], 'own': []}
    for _ in range(40):
        shift = np.zeros(12)
        shift[:6] = rng.normal(0.0, s * np.sqrt(2.0), 6)
        Xn, yn = run(shift)
        ll = offset.log_likelihoods(Xn)
        rejected['offset'].append(np.mean(offset.is_unknown(ll)))
        rejected['own'].append(np.mean(own.is_unknown(ll)))
    assert np.mean(rejected['offset']) < 4 * q
    assert np.mean(rejected['own']) > 3 * np.mean(rejected['offset'])
    # without an offset in the recipe: the training samples' own quantile, as before
    plain = fit_classifier(X, y, recipe=recipe.replace(widen=()))
    plain_ll = plain.log_likelihoods(X)
    np.testing.assert_allclose(plain.rejection_thresholds_, [
        np.quantile(plain_ll[y == cf, i], q) for i, cf in enumerate(plain.labels_)])

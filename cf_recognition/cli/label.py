"""``cf-recognition label BAG --sequence "fs v-f ..." [--model MODEL] --out SEG.csv``.

Proposes the segmentation of a recording whose CF sequence is known (the task's), as forced
alignment does in speech recognition: a left-to-right HMM whose states are the sequence's CF
occurrences, each lasting at least ``--min-duration-s``, emitting with the per-CF
log-likelihoods of a model (``--model``: one trained on simulated runs or an earlier
demonstration); Viterbi decoding (``core.alignment.viterbi_align``) gives the boundaries.
``--rounds N`` re-estimates: fit a model on the proposed labels of this recording, realign,
and repeat until the boundaries stop moving (at most N times). Without ``--model`` the first
labels come from change points of the wrench (``core.alignment.change_point_segmentation``:
the least-squares piecewise-constant fit with as many segments as the sequence has CFs).

Writes the segmentation file (rows ``start,end,cf`` in seconds from the bag start, which
``train --labels`` reads; boundaries halfway between the last sample of one CF and the first of
the next), a Figure-2-style PNG with the proposed bands, and prints per boundary a confidence
(``core.alignment.boundary_confidence``) and per segment its fit to each judge of its CF:
the fraction of its samples that look like its CF (a model fitted on the proposed labels
would fit any sequence, so none judges itself):

- ``model`` (with ``--model``): the samples the model, over all its CFs, names as its CF;
- ``contact``: contact against free space, against the other segments' loads
  (:func:`held_out_fit`);
- ``planes`` (when the recording carries the stand's pose, or ``--fixture-pose``): how many
  of the stand's planes push the object, from the force along each plane's normal
  (:func:`plane_fit`; free space none, v-f/e-f/f-f one, ef-2f/2f-2f two, 3f-3f three);
- ``geometry`` (with ``--object-sides``/``--tool-to-object``, the part as ``train --preset
  geometry`` takes it): how many of its vertices lie on each plane, from the measured pose
  (:func:`geometry_fit`; a vertex, an edge, a face).

Without a model or geometry, CFs of one plane count (v-f, e-f, f-f; ef-2f, 2f-2f) cannot be
told apart. A segment whose fit to any judge is below its ``--min-fit`` means the sequence
does not fit the recording there: an error naming it, the judge and what its samples look
like, and nothing is written. ``--sequence`` may not name ``unknown``, ``other`` or a CF twice in a
row. ``--labels-topic`` compares with a ground-truth topic (label accuracy and
boundary errors).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from cf_recognition.errors import CFRecognitionError, DatasetError, FeatureError
from cf_recognition.io.outputs import atomic_file, check_output_file, is_png, starts_with
from cf_recognition.names import OTHER, UNKNOWN

HELP = 'propose the segmentation of a recording with a known CF sequence (forced alignment)'

DEFAULT_MIN_DURATION_S = 0.3
#: the default --min-fit of the model's judge and of contact against free space, as
#: bench/calibrate_label_fit.py calibrates them on simulated runs (the plane and geometry
#: judges' are below their functions)
DEFAULT_MIN_FIT = 0.9
DEFAULT_MIN_FIT_CONTACT = 0.88
DEFAULT_CONFIDENCE_WINDOW_S = 0.25
#: grid points of the change-point bootstrap (its cost is quadratic in them)
BOOTSTRAP_GRID_POINTS = 1000
DEFAULT_SAMPLE_RATE_HZ = 100.0


def parse_sequence(text: str) -> list[str]:
    """CF names of a ``--sequence`` value, separated by blanks or commas."""
    names = [name for name in re.split(r'[\s,]+', text.strip()) if name]
    if not names:
        raise CFRecognitionError('--sequence is empty: give the CFs in the order the recording '
                                 'visits them, e.g. "fs v-f fs"')
    repeated = [a for a, b in zip(names, names[1:]) if a == b]
    if repeated:
        raise CFRecognitionError(f'--sequence names {repeated[0]!r} twice in a row: one visit '
                                 'of a CF is one name (a CF cannot follow itself)')
    reserved = sorted({name for name in names if name in (OTHER, UNKNOWN)})
    if reserved:
        raise CFRecognitionError(
            f'--sequence names {", ".join(map(repr, reserved))}: {OTHER!r} marks transitions '
            f'and {UNKNOWN!r} rejected samples, neither is a CF train can learn; name the CFs '
            'the recording visits')
    return names


@dataclass
class Judge:
    """One way of judging whether each segment is the CF its name says.

    ``fit`` (K,): per segment the fraction of its samples that agree with its name (NaN where
    this judge cannot tell: a CF name it does not know); ``looks`` per segment what its samples
    look like to it (name -> samples); ``min_fit`` the default threshold.
    """

    name: str
    by: str
    fit: np.ndarray
    looks: list[dict]
    min_fit: float


@dataclass
class Labelling:
    """A proposed segmentation of one recording (samples in log-time order).

    ``order`` maps time order to the dataset's sample order; ``labels`` (T,) are in time order.
    """

    sequence: list[str]
    time_s: np.ndarray
    order: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    labels: np.ndarray
    boundary_confidence: np.ndarray
    fit: np.ndarray
    fit_by: str
    rounds_run: int
    boundary_shift_s: list[float] = field(default_factory=list)
    winners: list[dict] = field(default_factory=list)
    #: every judge of the segments' CFs (``fit``/``winners`` are the first one's)
    judges: list[Judge] = field(default_factory=list)

    def segments(self) -> list[tuple[float, float, str]]:
        """(start_s, end_s, cf) per occurrence: boundaries halfway between two samples."""
        t = self.time_s
        step = float(np.median(np.diff(t))) if t.size > 1 else 0.01
        cuts = [0.0] + [0.5 * (t[b - 1] + t[b]) for b in self.starts[1:]] + \
            [float(t[-1] + 0.5 * step)]
        return [(cuts[k], cuts[k + 1], cf) for k, cf in enumerate(self.sequence)]


def _min_samples(min_duration_s: float, rate_hz: float) -> int:
    return max(1, int(round(min_duration_s * rate_hz)))


def _contact_scale(wrench: np.ndarray) -> np.ndarray:
    """The wrench log-compressed above the sensor's error scale: sign(w) log(1 + |w| / s).

    Whether a contact carries force is what tells one CF from the next; how hard it presses
    varies inside a CF (the force overshoot on entering a corner). On the raw wrench the
    least-squares fit spends a boundary on such an overshoot and skips a short, light visit;
    on a log scale a contact's onset (from the sensor's error, s, to its load) outweighs a
    change of its load. s is the run-to-run wrench error of the trainer's default
    (``DEFAULT_WRENCH_BIAS_STD``): below it the wrench is the sensor's own error.
    """
    from cf_recognition.training.recipe import DEFAULT_WRENCH_BIAS_STD
    scale = np.asarray(DEFAULT_WRENCH_BIAS_STD, dtype=np.float64)
    return np.sign(wrench) * np.log1p(np.abs(wrench) / scale)


def _standardised(X: np.ndarray) -> np.ndarray:
    scale = X.std(axis=0)
    return (X - X.mean(axis=0)) / np.where(scale > 0, scale, 1.0)


#: a sample carries a contact when its force exceeds this many run-to-run force errors
CONTACT_FORCE_STDS = 3.0
#: the CF of no contact
FREE_SPACE = 'fs'


def contact_load(wrench: np.ndarray) -> np.ndarray:
    """Per sample, the log of 1 + the force's magnitude (N): contact or not, on a scale where
    the free-space error and a contact's load are far apart."""
    return np.log1p(np.linalg.norm(np.asarray(wrench, dtype=np.float64)[:, :3], axis=1))


def held_out_fit(wrench: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                 sequence: Sequence[str]) -> tuple[np.ndarray, list[dict]]:
    """Per segment, how well the recording agrees with its CF name (K,), and per segment what
    its samples look like ('fs' or 'contact').

    A model fitted on the proposed labels judges itself (any sequence fits the segments it
    cut); here a segment is judged by what its name says about the wrench whatever the
    segmentation: free space (``fs``) carries no contact force, every other CF does. A sample
    is a contact when its load (:func:`contact_load`) is above the midpoint between the median
    loads of the *other* free-space and contact segments (the estimate's free-space error
    varies between runs and poses, so the line is the recording's own), or, when the sequence
    has no other segment of one kind, above ``CONTACT_FORCE_STDS`` run-to-run force errors.
    The fit is the fraction of the segment's samples that agree with its name. Which contact
    CF a segment is cannot be told this way (:func:`plane_fit`, :func:`geometry_fit` and the
    model judge that).
    """
    from cf_recognition.training.recipe import DEFAULT_WRENCH_BIAS_STD

    load = contact_load(wrench)
    absolute = np.log1p(CONTACT_FORCE_STDS * float(np.linalg.norm(DEFAULT_WRENCH_BIAS_STD[:3])))
    labels = _labels_of(starts, ends, sequence)
    free = labels == FREE_SPACE
    fits, winners = [], []
    for k, (s, e) in enumerate(zip(starts, ends)):
        rest = np.ones(len(labels), dtype=bool)
        rest[s:e] = False
        free_rest, touch_rest = load[rest & free], load[rest & ~free]
        line = 0.5 * (np.median(free_rest) + np.median(touch_rest)) \
            if len(free_rest) and len(touch_rest) else absolute
        contact = load[s:e] > line
        agree = ~contact if sequence[k] == FREE_SPACE else contact
        fits.append(float(np.mean(agree)) if e > s else 0.0)
        n_contact = int(np.count_nonzero(contact))
        look = {'contact': n_contact, FREE_SPACE: int(e - s) - n_contact}
        winners.append({name: n for name, n in sorted(look.items(), key=lambda kv: -kv[1])
                        if n})
    return np.array(fits), winners


#: per CF the number of the object's vertices on each stand plane it touches, sorted (the
#: CF vocabulary of docs/architecture.md, as the simulator's labeller counts them): a vertex,
#: an edge or a face on one plane; an edge and a face, or a face on each of two planes; a
#: face on each of three
VERTICES_ON_PLANES = {FREE_SPACE: (), 'v-f': (1,), 'e-f': (2,), 'f-f': (4,), 'ef-2f': (2, 4),
                      '2f-2f': (4, 4), '3f-3f': (4, 4, 4)}
#: a plane of the stand pushes the object when the contact force along its normal (into free
#: space) exceeds this (N), as bench/calibrate_label_fit.py calibrates it on simulated runs
PLANE_FORCE_N = 3.5
#: the default --min-fit of the plane count and of the stated geometry, as
#: bench/calibrate_label_fit.py calibrates them
DEFAULT_MIN_FIT_PLANES = 0.78
DEFAULT_MIN_FIT_GEOMETRY = 0.8


def _plane_count(cf: str) -> int | None:
    counts = VERTICES_ON_PLANES.get(cf)
    return None if counts is None else len(counts)


def planes_pressed(wrench: np.ndarray, quaternion: np.ndarray, fixture_quaternion: np.ndarray,
                   bias=None, force_n: float = PLANE_FORCE_N) -> np.ndarray:
    """(n,) per sample how many of the stand's planes push the object: the measured force less
    ``bias`` (the wrench in free space, (6,); default none), turned into the stand's frame,
    along each plane's normal (``CORNER_PLANES``), above ``force_n``. Needs no training and no
    geometry: a CF's plane count is what it is named by (free space none, v-f/e-f/f-f one,
    ef-2f/2f-2f two, 3f-3f three)."""
    from cf_recognition.core.contact_geometry import ContactGeometryFeatures

    w = np.asarray(wrench, dtype=np.float64)
    if bias is not None:
        w = w - np.asarray(bias, dtype=np.float64)
    forces = ContactGeometryFeatures().normal_forces(w, quaternion, fixture_quaternion)
    return np.count_nonzero(forces > force_n, axis=1)


def geometry_cfs(features, position: np.ndarray, quaternion: np.ndarray,
                 fixture_position: np.ndarray, fixture_quaternion: np.ndarray) -> np.ndarray:
    """(n,) per sample the CF the stated object's pose names (``OTHER`` where the vertex
    counts name none): per plane of the stand, the vertices within ``features.cap_m`` of it
    (``core.contact_geometry``), against ``VERTICES_ON_PLANES``."""
    d = features.vertex_distances(position, quaternion, fixture_position, fixture_quaternion)
    counts = np.sort(np.count_nonzero(d < features.cap_m, axis=2), axis=1)       # (n, k)
    k = counts.shape[1]
    names = np.full(counts.shape[0], OTHER, dtype=object)
    for cf, on_planes in VERTICES_ON_PLANES.items():
        if len(on_planes) <= k:
            expected = np.array((0,) * (k - len(on_planes)) + on_planes)
            names[np.all(counts == expected, axis=1)] = cf
    return names.astype(str)


def _judged(per_sample: np.ndarray, starts, ends, sequence, expected) -> tuple[np.ndarray,
                                                                                list[dict]]:
    """Per segment the fraction of ``per_sample`` values equal to ``expected(cf)`` (NaN when
    it is None: a name the judge does not know), and the values' counts."""
    fits, looks = [], []
    for s, e, cf in zip(starts, ends, sequence):
        values, counts = np.unique(per_sample[s:e], return_counts=True)
        looks.append({str(v): int(c) for v, c in sorted(zip(values, counts),
                                                       key=lambda vc: -vc[1])})
        want = expected(cf)
        fits.append(np.nan if want is None or e <= s else float(np.mean(per_sample[s:e] == want)))
    return np.array(fits), looks


def plane_fit(wrench: np.ndarray, quaternion: np.ndarray, fixture_quaternion: np.ndarray,
              starts, ends, sequence, force_n: float = PLANE_FORCE_N
              ) -> tuple[np.ndarray, list[dict]]:
    """Per segment the fraction of its samples whose pressed-plane count
    (:func:`planes_pressed`) is its CF's (NaN for a CF name of no known plane count). The
    sensor's free-space wrench (its run offset) is the median over the *other* free-space
    segments, as :func:`held_out_fit` takes its line; none when the sequence has no other."""
    labels = _labels_of(starts, ends, sequence)
    free = labels == FREE_SPACE
    pressed = np.zeros(len(labels), dtype=np.intp)
    for s, e in zip(starts, ends):
        rest = free.copy()
        rest[s:e] = False
        bias = np.median(wrench[rest], axis=0) if rest.any() else None
        pressed[s:e] = planes_pressed(wrench[s:e], quaternion[s:e], fixture_quaternion[s:e],
                                      bias, force_n)
    words = ['no plane', '1 plane'] + [f'{n} planes' for n in range(2, 4)]
    fit, looks = _judged(pressed, starts, ends, sequence, _plane_count)
    return fit, [{words[int(v)] if int(v) < len(words) else f'{v} planes': c
                  for v, c in look.items()} for look in looks]


def geometry_fit(names: np.ndarray, starts, ends, sequence) -> tuple[np.ndarray, list[dict]]:
    """Per segment the fraction of its samples whose pose names its CF (:func:`geometry_cfs`;
    NaN for a CF name outside ``VERTICES_ON_PLANES``)."""
    return _judged(names, starts, ends, sequence,
                   lambda cf: cf if cf in VERTICES_ON_PLANES else None)


def _labels_of(starts: np.ndarray, ends: np.ndarray, sequence: Sequence[str]) -> np.ndarray:
    labels = np.empty(int(ends[-1]), dtype=object)
    for s, e, cf in zip(starts, ends, sequence):
        labels[s:e] = cf
    return labels.astype(str)


def propose_labels(dataset, sequence: Sequence[str], model=None, rounds: int = 0,
                   min_duration_s: float = DEFAULT_MIN_DURATION_S, components=1,
                   reg_covar: float = 1e-6, seed: int = 0,
                   confidence_window_s: float = DEFAULT_CONFIDENCE_WINDOW_S,
                   start_ns: int = 0, geometry=None) -> Labelling:
    """Forced alignment of ``dataset`` (one recording, from ``io.dataset.load_recording``).

    With ``model`` (a CFModel holding every CF of ``sequence``) the first alignment is the
    Viterbi path of its log-likelihoods; without, the change-point bootstrap. Each of ``rounds``
    re-estimation rounds fits a model (``components`` per CF) on the current labels and realigns;
    it stops early when no boundary moves. Confidence comes from the given model, or without
    one from the last model fitted (the change points' own fit when ``rounds`` is 0).

    Each segment's CF is judged (``Labelling.judges``, :data:`JUDGES`): by the given model
    (the fraction of its samples the model names as its CF); by contact against free space
    (:func:`held_out_fit`); when the recording carries the stand's pose, by how many planes
    push the object (:func:`plane_fit`); and with ``geometry`` (a
    ``core.contact_geometry.ContactGeometryFeatures`` of the stated object), by how many of
    its vertices lie on each plane (:func:`geometry_fit`; GeometryError when the recorded
    poses cannot fit the object).
    """
    from cf_recognition.core.alignment import (
        AlignmentError,
        boundary_confidence,
        change_point_segmentation,
        viterbi_align,
    )
    from cf_recognition.training import DEFAULT, Fixed, train
    from cf_recognition.training.train import estimate_sample_rate_hz

    sequence = list(sequence)
    if rounds < 0:
        raise CFRecognitionError(f'--rounds must be >= 0, got {rounds}')
    if not min_duration_s > 0:
        raise CFRecognitionError(f'--min-duration-s must be > 0, got {min_duration_s}')
    if model is not None:
        missing = [cf for cf in dict.fromkeys(sequence) if cf not in model.labels]
        if missing:
            raise CFRecognitionError(
                f'the sequence names CF(s) {missing} the model does not have (it has '
                f'{", ".join(model.labels)}): fix the sequence, use a model trained on those '
                'CFs, or leave out --model to bootstrap from change points')
    order = np.argsort(dataset.log_times_ns, kind='stable')
    ds = dataset.subset(order)
    time_s = (ds.log_times_ns - int(start_ns)) / 1e9
    rate_hz = estimate_sample_rate_hz(ds.stamps_ns, ds.source) or DEFAULT_SAMPLE_RATE_HZ
    d = _min_samples(min_duration_s, rate_hz)
    window = _min_samples(confidence_window_s, rate_hz)

    def emissions(m) -> tuple[np.ndarray, list[int]]:
        try:
            X = ds.features(m.extractor)      # a fixture-relative model: each sample's stand
        except FeatureError as err:
            raise CFRecognitionError(f'{dataset.paths[0]}: {err}') from err
        return m.classifier.log_likelihoods(X), [list(m.labels).index(cf) for cf in sequence]

    try:
        if model is not None:
            E, columns = emissions(model)
            alignment = viterbi_align(E, columns, d)
        else:
            # Change points of the wrench alone: a CF is which contacts carry force, while the
            # pose also moves inside one CF (every approach in free space), so pose change
            # points mark motions rather than contacts. The wrench is log-compressed first.
            step = max(1, int(np.ceil(len(ds) / BOOTSTRAP_GRID_POINTS)))
            alignment = change_point_segmentation(_standardised(_contact_scale(ds.wrench)),
                                                  len(sequence), d, step)
    except AlignmentError as err:
        raise CFRecognitionError(f'{dataset.paths[0]}: {err}') from err
    shifts: list[float] = []
    last_model = model
    rounds_run = 0
    fit_rounds = rounds if (rounds > 0 or model is not None) else 1
    for r in range(fit_rounds):
        labelled = ds.subset(np.arange(len(ds)))
        labelled.labels = _labels_of(alignment.starts, alignment.ends, sequence)
        last_model, _ = train(labelled, DEFAULT.replace(
            selection=Fixed(components), reg_covar=reg_covar, seed=seed,
            rejection_quantile=None))
        if r >= rounds:          # rounds == 0 without a model: fit only, to score the bootstrap
            break
        E, columns = emissions(last_model)
        new = viterbi_align(E, columns, d)
        rounds_run += 1
        shift = float(np.max(np.abs(new.starts - alignment.starts))) / rate_hz
        shifts.append(shift)
        alignment = new
        if shift == 0.0:
            break
    judge = model if model is not None else last_model
    E, columns = emissions(judge)
    labels = _labels_of(alignment.starts, alignment.ends, sequence)
    starts, ends = alignment.starts, alignment.ends
    judges = []
    if model is not None:
        winner = np.argmax(E, axis=1)
        names = np.asarray(judge.labels, dtype=str)
        fit, looks = _judged(names[winner], starts, ends, sequence,
                             lambda cf: cf if cf in names else None)
        judges.append(Judge('model', 'the given model', fit, looks, DEFAULT_MIN_FIT))
    fit, looks = held_out_fit(ds.wrench, starts, ends, sequence)
    judges.append(Judge('contact', 'contact or free space, against the other segments\' loads',
                        fit, looks, DEFAULT_MIN_FIT_CONTACT))
    fixture = ds.fixture
    if fixture is not None:
        fit, looks = plane_fit(ds.wrench, ds.quaternion, fixture[1], starts, ends, sequence)
        judges.append(Judge('planes', 'how many stand planes push the object (the force '
                            'along each plane\'s normal)', fit, looks, DEFAULT_MIN_FIT_PLANES))
    if geometry is not None:
        if fixture is None:
            raise CFRecognitionError(
                'the stated object geometry is judged against the stand\'s planes, but the '
                'recording has no fixture pose (no /sim/fixture_pose topic): give it with '
                '--fixture-pose')
        from cf_recognition.core.contact_geometry import GeometryError
        try:
            geometry.check_fits(ds.position, ds.quaternion, fixture[0], fixture[1],
                                where=str(dataset.paths[0]))
        except GeometryError as err:
            raise CFRecognitionError(str(err)) from err
        fit, looks = geometry_fit(geometry_cfs(geometry, ds.position, ds.quaternion,
                                               fixture[0], fixture[1]), starts, ends, sequence)
        judges.append(Judge('geometry', 'the object\'s vertices on each stand plane (the '
                            'stated geometry and the measured pose)', fit, looks,
                            DEFAULT_MIN_FIT_GEOMETRY))
    first = judges[0]
    return Labelling(sequence=sequence, time_s=time_s, order=order, starts=starts, ends=ends,
                     labels=labels,
                     boundary_confidence=boundary_confidence(E, alignment, columns, window),
                     fit=first.fit, fit_by=first.by, rounds_run=rounds_run,
                     boundary_shift_s=shifts, winners=first.looks, judges=judges)


def check_fit(labelling: Labelling, min_fit: float | None = None) -> None:
    """CFRecognitionError naming every segment a judge finds below its threshold (``min_fit``
    for every judge, default each judge's own), and why: what its samples look like."""
    parts = []
    segments = labelling.segments()
    for judge in labelling.judges:
        line = judge.min_fit if min_fit is None else min_fit
        for k in np.flatnonzero(np.nan_to_num(judge.fit, nan=1.0) < line):
            start, end, cf = segments[k]
            n = int(labelling.ends[k] - labelling.starts[k])
            top = ', '.join(f'{name} {100 * c / n:.0f}%'
                            for name, c in list(judge.looks[k].items())[:3])
            parts.append(f'CF {k + 1} of the sequence, {cf!r} ({start:.2f}-{end:.2f} s): '
                         f'by {judge.by}, {100 * judge.fit[k]:.0f}% of its samples look like '
                         f'{cf} (below {line:g}; they look like: {top})')
    if not parts:
        return
    judged = ', '.join(j.name for j in labelling.judges)
    raise CFRecognitionError(
        f'the sequence does not fit the recording (judged by {judged}): ' + '; '.join(parts) +
        '. Check the sequence against the recording (a CF missing, out of order or misnamed?)'
        + ('' if labelling.judges[0].name == 'model' else
           ', or the boundaries found are off: try --rounds 3, or --model'))


def truth_in_sequence(truth: np.ndarray, sequence: Sequence[str], min_samples: int) -> np.ndarray:
    """(K - 1,) sample indices of the true boundaries of ``sequence`` in ``truth`` (T,).

    The boundaries that best reproduce the true labels with the sequence's occurrences and
    minimum durations (forced alignment of the one-hot truth), so that brief true runs the
    sequence does not name (a 3-sample touch on the way into a CF) do not shift the others.
    """
    from cf_recognition.core.alignment import viterbi_align

    names = list(dict.fromkeys(sequence))
    onehot = np.stack([(truth == cf).astype(np.float64) for cf in names], axis=1)
    alignment = viterbi_align(onehot, [names.index(cf) for cf in sequence], min_samples)
    return alignment.starts[1:]


def compare_with_truth(labelling: Labelling, truth: np.ndarray, min_duration_s: float) -> dict:
    """Label accuracy and boundary errors against ``truth`` (T,) in time order.

    Accuracy counts the samples whose true label is not 'other'; boundary errors are
    |proposed - true| in s, true boundaries from ``truth_in_sequence``.
    """
    t = labelling.time_s
    rate_hz = 1.0 / float(np.median(np.diff(t))) if t.size > 1 else DEFAULT_SAMPLE_RATE_HZ
    scored = truth != 'other'
    correct = labelling.labels[scored] == truth[scored]
    true_b = truth_in_sequence(truth, labelling.sequence, _min_samples(min_duration_s, rate_hz))
    proposed_b = labelling.starts[1:]
    errors_s = np.abs(t[proposed_b] - t[true_b]) if true_b.size else np.zeros(0)
    return {'accuracy': float(np.mean(correct)) if correct.size else None,
            'n_scored': int(correct.size), 'n_wrong': int(np.count_nonzero(~correct)),
            'boundary_errors_s': errors_s.tolist(),
            'median_boundary_error_s': float(np.median(errors_s)) if errors_s.size else None,
            'max_boundary_error_s': float(np.max(errors_s)) if errors_s.size else None}


def write_segmentation(path: Path, labelling: Labelling, header: Sequence[str] = ()) -> Path:
    """The segmentation CSV, atomically: the ``start,end,cf`` header (the reader skips it on
    the first line only), ``#`` comment lines (how it was made, per-boundary confidence), rows."""
    lines = ['start,end,cf'] + [f'# {line}' for line in header]
    segments = labelling.segments()
    for k, conf in enumerate(labelling.boundary_confidence):
        lines.append(f'# boundary {k + 1} at {segments[k + 1][0]:.6f} s: {segments[k][2]} -> '
                     f'{segments[k + 1][2]}, confidence {conf:.3f}')
    lines += [f'{start:.6f},{end:.6f},{cf}' for start, end, cf in segments]
    path = Path(path)
    with atomic_file(path, '--out', 'w', encoding='utf-8') as fh:
        fh.write('\n'.join(lines) + '\n')
    return path


#: the first line of a segmentation file label writes (what --out may replace)
SEGMENTATION_HEADER = 'start,end,cf'
is_segmentation_file = starts_with(SEGMENTATION_HEADER.encode())


def check_outputs(args) -> Path | None:
    """Before any work: --out and the PNG (None with --no-plot) may replace no input and no
    file of another kind, and must be writable names (see io.outputs)."""
    inputs = [p for p in (args.bag, args.model) if p is not None]
    check_output_file(args.out, inputs, '--out', kind=is_segmentation_file,
                      kind_name='a segmentation file (start,end,cf)')
    if args.no_plot:
        return None
    png = Path(args.plot) if args.plot is not None else Path(args.out).with_suffix('.png')
    option = '--plot' if args.plot is not None else '--plot (OUT with .png)'
    if png.suffix.lower() != '.png':
        raise CFRecognitionError(f'{option} {png}: the plot is a PNG: name a file ending in '
                                 '.png')
    if os.path.abspath(png) == os.path.abspath(args.out):
        raise CFRecognitionError(f'{option} {png} is also --out: name another file')
    check_output_file(png, [*inputs, args.out], option, kind=is_png, kind_name='a PNG')
    return png


def object_geometry(sides, tool_to_object):
    """The ContactGeometryFeatures of --object-sides/--tool-to-object (None without sides)."""
    from cf_recognition.core.contact_geometry import (
        ContactGeometryFeatures,
        GeometryError,
        ObjectGeometry,
    )
    if sides is None:
        if tool_to_object is not None:
            raise CFRecognitionError('--tool-to-object places the object of --object-sides: '
                                     'give its sides too')
        return None
    t = tool_to_object if tool_to_object is not None else (0, 0, 0, 0, 0, 0, 1)
    try:
        return ContactGeometryFeatures(ObjectGeometry(tuple(sides), tuple(t[:3]),
                                                      tuple(t[3:])))
    except GeometryError as err:
        raise CFRecognitionError(f'--object-sides/--tool-to-object: {err}') from err


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from cf_recognition.cli.trainer import _object_sides, _tool_to_object

    parser.add_argument('bag', metavar='BAG', help='rosbag2 recording to label')
    parser.add_argument('--sequence', required=True, metavar='"CF CF ..."',
                        help='the CFs in the order the recording visits them (blanks or commas '
                             'between), e.g. "fs v-f fs e-f fs"')
    parser.add_argument('--model', type=Path, metavar='MODEL',
                        help='model whose per-CF log-likelihoods are the emissions (default: '
                             'bootstrap from change points of the wrench)')
    parser.add_argument('--out', required=True, type=Path, metavar='SEG.csv',
                        help='segmentation file to write (train --labels reads it)')
    parser.add_argument('--plot', type=Path, metavar='PNG',
                        help='Figure-2-style PNG with the proposed bands (default: OUT with '
                             '.png); --no-plot for none')
    parser.add_argument('--no-plot', action='store_true', help='write no PNG')
    parser.add_argument('--rounds', type=int, default=0, metavar='N',
                        help='re-estimation rounds: fit on the proposed labels, realign, until '
                             'stable, at most N times (default 0)')
    parser.add_argument('--min-duration-s', type=float, default=DEFAULT_MIN_DURATION_S,
                        metavar='S', help='shortest CF occurrence (default '
                                          f'{DEFAULT_MIN_DURATION_S})')
    parser.add_argument('--min-fit', type=float, default=None, metavar='F',
                        help='refuse when, to any judge, a segment has fewer than this fraction '
                             'of samples that look like its CF (default per judge: model '
                             f'{DEFAULT_MIN_FIT}, contact {DEFAULT_MIN_FIT_CONTACT}, planes '
                             f'{DEFAULT_MIN_FIT_PLANES}, geometry {DEFAULT_MIN_FIT_GEOMETRY}; '
                             '0: never)')
    parser.add_argument('--object-sides', type=_object_sides, default=None, metavar='S|X,Y,Z',
                        help='the sides of the box the tool holds, m (one for a cube), as train '
                             '--preset geometry takes them: judge each segment by how many '
                             'of its vertices lie on each stand plane')
    parser.add_argument('--tool-to-object', type=_tool_to_object, default=None,
                        metavar='X,Y,Z,QX,QY,QZ,QW',
                        help="the box's centre and axes in the tool frame (with "
                             '--object-sides; default 0,0,0,0,0,0,1)')
    parser.add_argument('--components', type=int, default=1, metavar='N',
                        help='Gaussian components per CF of the re-estimated models (default 1)')
    parser.add_argument('--reg-covar', type=float, default=1e-6, metavar='V',
                        help='covariance regularisation of the re-estimated models')
    parser.add_argument('--seed', type=int, default=0, help='EM seed of the re-estimated models')
    parser.add_argument('--labels-topic', metavar='TOPIC',
                        help='ground-truth label topic to compare with (accuracy, boundary '
                             'errors); it is never used for the labelling')
    parser.add_argument('--wrench-topic', metavar='TOPIC')
    parser.add_argument('--pose-topic', metavar='TOPIC')
    parser.add_argument('--pair-tolerance-s', type=float, default=0.001, metavar='S')
    parser.add_argument('--fixture-pose', metavar='X,Y,Z,QX,QY,QZ,QW|FILE',
                        help='the stand\'s pose for a fixture-relative model when the bag has '
                             'no fixture topic (as train --fixture-pose)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')


def _truth_of(args, dataset, labelling: Labelling) -> np.ndarray:
    """The ground-truth label (time order) of every labelled sample, 'other' where it has none."""
    from cf_recognition.io.dataset import load_dataset

    truth_set = load_dataset([args.bag], wrench_topic=args.wrench_topic,
                             pose_topic=args.pose_topic, label_topic=args.labels_topic,
                             pair_tolerance_s=args.pair_tolerance_s, keep_other=True)
    by_stamp = dict(zip(truth_set.stamps_ns.tolist(), truth_set.labels.tolist()))
    stamps = dataset.stamps_ns[labelling.order]
    return np.array([by_stamp.get(s, 'other') for s in stamps.tolist()], dtype=str)


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    from cf_recognition.core.model_io import load_model
    from cf_recognition.io.dataset import load_recording, summarise_report

    out = out if out is not None else sys.stdout
    sequence = parse_sequence(args.sequence)
    if args.min_fit is not None and not 0.0 <= args.min_fit <= 1.0:
        raise CFRecognitionError(f'--min-fit must be in [0, 1], got {args.min_fit}')
    geometry = object_geometry(args.object_sides, args.tool_to_object)
    png = check_outputs(args)
    model = load_model(args.model) if args.model is not None else None
    from cf_recognition.cli.trainer import parse_fixture_pose

    dataset, start_ns = load_recording(args.bag, wrench_topic=args.wrench_topic,
                                       pose_topic=args.pose_topic,
                                       pair_tolerance_s=args.pair_tolerance_s,
                                       fixture=parse_fixture_pose(args.fixture_pose))
    labelling = propose_labels(dataset, sequence, model=model, rounds=args.rounds,
                               min_duration_s=args.min_duration_s, components=args.components,
                               reg_covar=args.reg_covar, seed=args.seed, start_ns=start_ns,
                               geometry=geometry)
    comparison = None
    if args.labels_topic:
        try:
            truth = _truth_of(args, dataset, labelling)
        except DatasetError as err:
            raise CFRecognitionError(f'--labels-topic: {err}') from err
        comparison = compare_with_truth(labelling, truth, args.min_duration_s)
    check_fit(labelling, args.min_fit)

    source = f'model {model.model_id} ({args.model})' if model is not None else \
        'change points of the wrench'
    header = [f'cf-recognition label {args.bag}', f'sequence: {" ".join(sequence)}',
              f'from {source}, {labelling.rounds_run} re-estimation round(s), minimum duration '
              f'{args.min_duration_s:g} s']
    written = [write_segmentation(args.out, labelling, header)]
    if png is not None:
        from cf_recognition.cli import plots
        from cf_recognition.core.features import FeatureExtractor

        ds = dataset.subset(labelling.order)
        X = FeatureExtractor.fitted(ds.quaternion).transform(ds.wrench, ds.position,
                                                             ds.quaternion)
        written.append(plots.figure2_segmentation(
            png, labelling.time_s, X, labelling.segments(), labelling.boundary_confidence,
            truth=None if comparison is None else truth,
            title=f'{Path(args.bag).name}: proposed CF bands ({source}, '
                  f'{labelling.rounds_run} round(s))'))
    result = {'bag': str(args.bag), 'sequence': sequence, 'source': source,
              'rounds_run': labelling.rounds_run, 'boundary_shift_s': labelling.boundary_shift_s,
              'judges': {j.name: {'by': j.by, 'min_fit': j.min_fit if args.min_fit is None
                                  else args.min_fit} for j in labelling.judges},
              'segments': [{'start': s, 'end': e, 'cf': cf, 'fit': float(f),
                            'fits': {j.name: None if np.isnan(j.fit[k]) else float(j.fit[k])
                                     for j in labelling.judges}}
                           for k, ((s, e, cf), f) in enumerate(zip(labelling.segments(),
                                                                   labelling.fit))],
              'boundary_confidence': labelling.boundary_confidence.tolist(),
              'comparison': comparison, 'written': [str(p) for p in written],
              'dataset': {k: v for k, v in dataset.report.items() if k != 'per_bag'}}
    if args.json:
        print(json.dumps(result), file=out)
        return 0
    print(f'{args.bag}: {summarise_report(dataset.report)}', file=out)
    print(f'labelled from {source}; {labelling.rounds_run} re-estimation round(s)'
          + (f' (largest boundary move per round: '
             f'{", ".join(f"{s * 1000:.0f} ms" for s in labelling.boundary_shift_s)})'
             if labelling.boundary_shift_s else ''), file=out)
    print('fit per segment: the fraction of its samples that look like its CF, judged by '
          + '; '.join(f'{j.name}: {j.by}' for j in labelling.judges), file=out)
    names = {j.name for j in labelling.judges}
    if 'planes' not in names:
        print('not judged: how many planes push the object (the recording has no stand pose: '
              'give --fixture-pose)', file=out)
    if not names & {'model', 'geometry'}:
        print('not judged: which CF of one plane count a segment is (v-f, e-f, f-f; ef-2f, '
              '2f-2f): give --model or --object-sides', file=out)
    print(f'{"#":>3} {"CF":<8} {"start s":>9} {"end s":>9} '
          + ' '.join(f'{j.name:>8}' for j in labelling.judges) + f' {"boundary conf":>14}',
          file=out)
    for k, (s, e, cf) in enumerate(labelling.segments()):
        conf = f'{labelling.boundary_confidence[k - 1]:.3f}' if k else '-'
        fits = ' '.join(f'{"-" if np.isnan(j.fit[k]) else f"{j.fit[k]:.3f}":>8}'
                        for j in labelling.judges)
        print(f'{k + 1:>3} {cf:<8} {s:>9.3f} {e:>9.3f} {fits} {conf:>14}', file=out)
    weak = np.flatnonzero(labelling.boundary_confidence < 0.5)
    if weak.size:
        print('low-confidence boundaries (check them in the plot): '
              + ', '.join(str(k + 2) for k in weak), file=out)
    if comparison is not None:
        errors = np.asarray(comparison['boundary_errors_s']) * 1000
        print(f'against {args.labels_topic}: label accuracy {100 * comparison["accuracy"]:.2f}% '
              f'({comparison["n_wrong"]} of {comparison["n_scored"]} samples wrong); boundary '
              f'error median {np.median(errors):.0f} ms, max {np.max(errors):.0f} ms'
              if errors.size else '', file=out)
    for path in written:
        print(f'wrote {path}', file=out)
    return 0

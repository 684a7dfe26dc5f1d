#!/usr/bin/env python3
"""Calibrate ``cf-recognition label``'s refusal of a sequence that does not fit (the judges'
``--min-fit`` defaults and the plane judge's force line) on simulated runs, and measure it on
held-out runs, without and with ``--model``.

Runs (PyBullet, ``cf_sim_bridge``) of the tasks B, short and A, each seed its own run;
calibration seeds choose the thresholds, held-out test seeds only measure them. Per run, the
right sequence is the task's own (its waypoints' CFs, repeats merged) and the wrong ones are
every:

- substitution of one occurrence by another CF name (of fs v-f e-f f-f ef-2f 2f-2f 3f-3f);
- swap of two neighbouring occurrences; deletion of one occurrence;
- insertion of fs or f-f at any place; the first occurrences of another task's sequence.

A wrong sequence that only renames contacts (free space and contact where they were, a contact
CF given another contact's name, or two contacts swapped) is counted apart as ``renaming``;
among them, those whose every name keeps its plane count (v-f/e-f/f-f for one another,
ef-2f/2f-2f) as ``renaming, same planes``: the force alone cannot tell those, so without the
model or the geometry they are refused only in runs whose change points misalign (where every
sequence is refused), counted apart again.

Each sequence is aligned as ``label`` does: without a model from change points of the wrench,
with one by the model's Viterbi path (the model: ``train``'s default recipe on the
calibration runs with the simulator's labels). Each judge of ``label`` (model, contact,
planes, geometry with the simulator's cube stated) gives the sequence's lowest segment fit.
The right sequence's labelling is scored against the simulator's truth: where its boundaries
are wrong (accuracy below ``CORRECT_ACCURACY``) refusing it is what ``label`` should do, so
those runs are counted apart. A judge's threshold is its lowest fit of a right sequence
labelled correctly over the calibration runs (both alignments) minus ``MARGIN``; the plane
judge's force line is the one that best counts the pressed planes of the calibration runs'
samples (per CF, by the simulator's labels). A sequence is refused when any judge of the row
finds a segment below its threshold.

    nice .venv/bin/python bench/calibrate_label_fit.py [--out DIR] [--docs]

Bags go to ``--out`` (default: a fresh temporary folder; existing bags there are reused).
"""
from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cf_recognition.cli.label import (
    DEFAULT_MIN_DURATION_S,
    DEFAULT_MIN_FIT,
    DEFAULT_MIN_FIT_CONTACT,
    DEFAULT_MIN_FIT_GEOMETRY,
    DEFAULT_MIN_FIT_PLANES,
    PLANE_FORCE_N,
    _plane_count,
    compare_with_truth,
    parse_sequence,
    planes_pressed,
    propose_labels,
)
from cf_recognition.core.contact_geometry import ContactGeometryFeatures
from cf_recognition.errors import CFRecognitionError
from cf_recognition.io.dataset import load_dataset, load_recording

NAMES = ('fs', 'v-f', 'e-f', 'f-f', 'ef-2f', '2f-2f', '3f-3f')
CALIBRATION_SEEDS = {'B': (300, 301, 302, 303), 'short': (300, 301, 302, 303), 'A': (300,)}
TEST_SEEDS = {'B': (304, 305, 306, 307), 'short': (304, 305, 306, 307), 'A': (301,)}
#: the threshold sits this far below the lowest right fit of the calibration runs
MARGIN = 0.05
#: a labelling is correct when at least this share of its samples has the true label (the
#: bootstrap labeller's target in bench/study_labelling.py)
CORRECT_ACCURACY = 0.97
RIGHT = 'right, labelled correctly'
RIGHT_MISALIGNED = 'right, labelled wrongly (refusing is right)'
RENAMING = 'renaming, other planes'
RENAMING_SAME = 'renaming, same planes'
#: the same-planes renamings of runs whose right sequence is labelled wrongly (every sequence
#: is refused there, whatever its names)
RENAMING_SAME_MISALIGNED = 'renaming, same planes, run labelled wrongly'
MODES = ('no model', 'model')


def task_sequence(task: str) -> list[str]:
    from cf_sim_bridge.tasks import load_task
    names = [w.cf for w in load_task(task).waypoints if w.cf is not None]
    return [cf for k, cf in enumerate(names) if k == 0 or cf != names[k - 1]]


def variants(right: list[str], others: list[list[str]]) -> dict[str, set[tuple[str, ...]]]:
    """The wrong sequences of ``right`` by kind (see the module docstring)."""
    out: dict[str, set[tuple[str, ...]]] = collections.defaultdict(set)
    for k, cf in enumerate(right):
        for name in NAMES:
            if name != cf:
                out['substitution'].add(tuple(right[:k] + [name] + right[k + 1:]))
    for k in range(len(right) - 1):
        if right[k] != right[k + 1]:
            out['swap'].add(tuple(right[:k] + [right[k + 1], right[k]] + right[k + 2:]))
    for k in range(len(right)):
        if len(right) > 2:
            out['deletion'].add(tuple(right[:k] + right[k + 1:]))
    for k in range(len(right) + 1):
        for name in ('fs', 'f-f'):
            out['insertion'].add(tuple(right[:k] + [name] + right[k:]))
    for other in others:
        out['other task'].add(tuple(other[:len(right)]))
    right_t = tuple(right)
    kinds: dict[str, set[tuple[str, ...]]] = collections.defaultdict(set)
    for kind, seqs in out.items():
        for seq in seqs:
            if seq != right_t:
                named = kind
                if is_renaming(seq, right_t):
                    named = RENAMING_SAME if same_planes(seq, right_t) else RENAMING
                kinds[named].add(seq)
    return kinds


def is_renaming(seq, right) -> bool:
    """Free space and contact where they were, only contact names changed (a substitution of
    one contact CF by another, a swap of two): what only a model of the names can judge."""
    return len(seq) == len(right) and all((a == 'fs') == (b == 'fs')
                                          for a, b in zip(seq, right))


def simulated(out: Path, task: str, seed: int) -> Path:
    from cf_sim_bridge.record import simulate_to_bag
    bag = out / f'{task}{seed}'
    if not bag.exists():
        simulate_to_bag(task, seed, bag)
    return bag


JUDGE_SETS = {'no model': (('contact',), ('contact', 'planes'),
                          ('contact', 'planes', 'geometry')),
              'model': (('model',), ('model', 'contact', 'planes'),
                        ('model', 'contact', 'planes', 'geometry'))}
#: label's default --min-fit per judge
DEFAULTS = {'model': DEFAULT_MIN_FIT, 'contact': DEFAULT_MIN_FIT_CONTACT,
            'planes': DEFAULT_MIN_FIT_PLANES, 'geometry': DEFAULT_MIN_FIT_GEOMETRY}
#: force lines (N) the plane judge's is chosen from
FORCE_GRID_N = tuple(np.round(np.arange(1.0, 8.01, 0.25), 2))


def same_planes(seq, right) -> bool:
    """A renaming whose every name keeps the plane count of the right one."""
    return all(_plane_count(a) == _plane_count(b) for a, b in zip(seq, right))


def lowest_fits(labelling) -> dict[str, float]:
    """Per judge the lowest segment fit (1 when it judged no segment)."""
    out = {}
    for judge in labelling.judges:
        fit = judge.fit[~np.isnan(judge.fit)]
        out[judge.name] = float(fit.min()) if fit.size else 1.0
    return out


def truth_of(bag: Path, recording, labelling) -> np.ndarray:
    truth_set = load_dataset([bag], keep_other=True)
    by_stamp = dict(zip(truth_set.stamps_ns.tolist(), truth_set.labels.tolist()))
    stamps = recording.stamps_ns[labelling.order]
    return np.array([by_stamp.get(t, 'other') for t in stamps.tolist()], dtype=str)


def judged(recording, start_ns: int, sequence, model) -> dict[str, float] | None:
    """The judges' lowest fits of ``sequence``; None when ``label`` refuses the sequence
    itself (a CF named twice in a row) or cannot align it."""
    try:
        names = parse_sequence(' '.join(sequence))
        labelling = propose_labels(recording, names, model=model, start_ns=start_ns,
                                   geometry=ContactGeometryFeatures())
    except CFRecognitionError:
        return None
    return lowest_fits(labelling)


def force_line(bags) -> tuple[float, dict[float, float]]:
    """The force line of FORCE_GRID_N whose pressed-plane counts (each run's free-space wrench
    from its fs samples as bias) agree best with the CFs' plane counts, averaged over CFs."""
    wrench, quat, fixq, labels = [], [], [], []
    for bag in bags:
        ds = load_dataset([bag], keep_other=True)
        free = ds.labels == 'fs'
        wrench.append(ds.wrench - np.median(ds.wrench[free], axis=0))
        quat.append(ds.quaternion)
        fixq.append(ds.fixture_quaternion)
        labels.append(ds.labels)
    w, q, fq, y = (np.concatenate(v) for v in (wrench, quat, fixq, labels))
    scores = {}
    for line in FORCE_GRID_N:
        pressed = planes_pressed(w, q, fq, None, line)
        per_cf = [np.mean(pressed[y == cf] == _plane_count(cf)) for cf in NAMES
                  if np.any(y == cf)]
        scores[float(line)] = float(np.mean(per_cf))
    best = max(scores, key=lambda k: (scores[k], -k))
    return best, scores


def train_model(bags):
    from cf_recognition.training import DEFAULT, train
    dataset = load_dataset(list(bags))
    model, _ = train(dataset, DEFAULT)
    return model


def align_all(bags, sequences, t0: float) -> dict:
    """records[role][mode][kind]: per sequence the judges' lowest fits (None: label
    refused the sequence itself), the model trained on the calibration runs."""
    model = train_model([bag for _, _, bag in bags['calibration']])
    records: dict = {role: {mode: collections.defaultdict(list) for mode in MODES}
                     for role in bags}
    for role, runs in bags.items():
        for task, seed, bag in runs:
            right = sequences[task]
            kinds = variants(right, [s for t, s in sequences.items() if t != task])
            recording, start_ns = load_recording(bag)
            for mode, m in (('no model', None), ('model', model)):
                labelling = propose_labels(recording, list(right), model=m, start_ns=start_ns,
                                           geometry=ContactGeometryFeatures())
                accuracy = compare_with_truth(labelling, truth_of(bag, recording, labelling),
                                              DEFAULT_MIN_DURATION_S)['accuracy']
                correct = accuracy is not None and accuracy >= CORRECT_ACCURACY
                fits = lowest_fits(labelling)
                records[role][mode][RIGHT if correct else RIGHT_MISALIGNED].append(fits)
                for kind, seqs in kinds.items():
                    key = RENAMING_SAME_MISALIGNED if kind == RENAMING_SAME and not correct \
                        else kind
                    for seq in sorted(seqs):
                        records[role][mode][key].append(judged(recording, start_ns, seq, m))
                print(f'{role} {task} seed {seed} {mode}: right '
                      + ', '.join(f'{j} {v:.3f}' for j, v in fits.items())
                      + f' (labelling {"correct" if correct else "wrong"}, '
                        f'{time.perf_counter() - t0:.0f} s)', file=sys.stderr, flush=True)
    return records


def refused(fits: dict[str, float] | None, judges, thresholds: dict[str, float]) -> bool:
    return fits is None or any(fits[j] < thresholds[j] for j in judges)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--out', type=Path, default=None)
    parser.add_argument('--docs', action='store_true',
                        help='write the tables into docs/results.md')
    parser.add_argument('--fits', type=Path, default=None, metavar='JSON',
                        help='tables from the fits an earlier run saved (label_fits.json), '
                             'without aligning again')
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix='cf_label_fit_'))
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    sequences = {task: task_sequence(task) for task in CALIBRATION_SEEDS}
    bags = {role: [(task, seed, simulated(out, task, seed)) for task, task_seeds in seeds.items()
                   for seed in task_seeds]
            for role, seeds in (('calibration', CALIBRATION_SEEDS), ('test', TEST_SEEDS))}
    line, scores = force_line([bag for _, _, bag in bags['calibration']])
    if args.fits is not None:
        records = json.loads(args.fits.read_text())
    else:
        records = align_all(bags, sequences, t0)
        (out / 'label_fits.json').write_text(json.dumps(records))
    rights = [f for mode in MODES for f in records['calibration'][mode][RIGHT]]
    calibrated = {j: min(f[j] for f in rights if j in f) - MARGIN for j in DEFAULTS}
    # label's defaults are the calibrated thresholds rounded down to a hundredth: the table
    # measures those (what label does), and says so where they are not
    thresholds = dict(DEFAULTS)
    stale = [j for j in DEFAULTS if abs(np.floor(100 * calibrated[j]) / 100 - DEFAULTS[j]) > 1e-9]
    header = ['set', 'alignment', 'judges', 'right accepted', 'right misaligned refused',
              'wrong refused (no renamings)', 'renamings refused', 'same-planes renamings refused',
              'of them in runs labelled correctly', 'all wrong refused']
    rows = []
    for role in bags:
        for mode in MODES:
            rec = records[role][mode]
            for judges in JUDGE_SETS[mode]:
                def count(kinds, want_refused=True):
                    values = [f for k in kinds for f in rec.get(k, [])]
                    n = sum(refused(f, judges, thresholds) == want_refused for f in values)
                    return f'{n}/{len(values)}' + (f' ({100 * n / len(values):.1f}%)'
                                                    if values else '')
                renamings = [RENAMING, RENAMING_SAME, RENAMING_SAME_MISALIGNED]
                wrong = [k for k in rec if k not in (RIGHT, RIGHT_MISALIGNED, *renamings)]
                rows.append([role, mode, '+'.join(judges), count([RIGHT], False),
                             count([RIGHT_MISALIGNED]), count(wrong), count(renamings),
                             count([RENAMING_SAME, RENAMING_SAME_MISALIGNED]),
                             count([RENAMING_SAME]), count(wrong + renamings)])
    detail_header = ['set', 'alignment', 'sequences', 'count', 'refused (all judges)']
    detail = []
    for role in bags:
        for mode in MODES:
            for kind, values in records[role][mode].items():
                n = sum(refused(f, JUDGE_SETS[mode][-1], thresholds) for f in values)
                detail.append([role, mode, kind, str(len(values)), f'{n}'])
    lines = [f'plane judge force line calibrated: {line:g} N (label uses PLANE_FORCE_N = '
             f'{PLANE_FORCE_N:g} N; per-CF agreement there {scores.get(PLANE_FORCE_N, 0):.3f}, at '
             f'the best {scores[line]:.3f})',
             'thresholds calibrated (lowest fit of a right sequence labelled correctly in the '
             f'calibration runs - {MARGIN}): '
             + ', '.join(f'{j} {v:.3f}' for j, v in calibrated.items())
             + '; label\'s defaults, measured below: '
             + ', '.join(f'{j} {v:g}' for j, v in thresholds.items())
             + (f' (NOT the calibrated ones rounded down for {", ".join(stale)}: set them in '
                'cli/label.py)' if stale else ' (the calibrated ones rounded down)')]
    text = '\n'.join(lines)
    print(text)
    for hdr, body in ((header, rows), (detail_header, detail)):
        widths = [max(len(h), *(len(r[i]) for r in body)) for i, h in enumerate(hdr)]
        print('  '.join(h.ljust(w) for h, w in zip(hdr, widths)))
        for r in body:
            print('  '.join(c.ljust(w) for c, w in zip(r, widths)))
        print()
    print(f'took {time.perf_counter() - t0:.0f} s; bags and the fits (label_fits.json) in '
          f'{out}')
    if args.docs:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from results_page import markdown_table, write_section
        write_section('results', 'label-fit', 'label: refusing a sequence that does not '
                      'fit', '\n\n'.join(lines) + '\n\n' + markdown_table(header, rows)
                      + '\n\nPer kind of sequence, every judge of the alignment:\n\n'
                      + markdown_table(detail_header, detail))
    return 0


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""Calibrate ``cf-recognition label``'s refusal of a sequence that does not fit (``--min-fit``
without ``--model``) on simulated runs, and measure it on held-out runs.

Runs (PyBullet, ``cf_sim_bridge``) of the tasks B, short and A, each seed its own run;
calibration seeds choose the threshold, held-out test seeds only measure it. Per run, the right
sequence is the task's own (its waypoints' CFs, repeats merged) and the wrong ones are every:

- substitution of one occurrence by another CF name (of fs v-f e-f f-f ef-2f 2f-2f 3f-3f);
- swap of two neighbouring occurrences; deletion of one occurrence;
- insertion of fs or f-f at any place; the first occurrences of another task's sequence.

A wrong sequence that only renames contacts (free space and contact where they were, a contact
CF given another contact's name, or two contacts swapped) differs from the right one in names
the wrench alone cannot judge (``label`` without ``--model`` judges contact against free space);
those are counted apart as ``renaming``, never in the refusal rate.

Each sequence is aligned as ``label`` does without a model (change points of the wrench, no
re-estimation); its fit is the lowest segment fit (``cli.label.held_out_fit``). The
right sequence's labelling is scored against the simulator's truth: where the change points
put its boundaries wrong (accuracy below ``CORRECT_ACCURACY``) refusing it is what ``label``
should do, so those runs are counted apart. The threshold is the lowest fit of a right
sequence labelled correctly over the calibration runs minus ``MARGIN``.
Table: per set (calibration, test) and kind of sequence, how many are refused at it.

    nice .venv/bin/python bench/calibrate_label_fit.py [--out DIR] [--docs]

Bags go to ``--out`` (default: a fresh temporary folder; existing bags there are reused).
"""
from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cf_recognition.cli.label import (
    DEFAULT_MIN_DURATION_S,
    compare_with_truth,
    parse_sequence,
    propose_labels,
)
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
                kinds['renaming' if is_renaming(seq, right_t) else kind].add(seq)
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


def right_fit(bag: Path, recording, start_ns: int, sequence) -> tuple[float, bool]:
    """The right sequence's lowest fit, and whether its labelling is correct (label accuracy
    against the simulator's truth at least ``CORRECT_ACCURACY``)."""
    labelling = propose_labels(recording, list(sequence), start_ns=start_ns)
    truth_set = load_dataset([bag], keep_other=True)
    by_stamp = dict(zip(truth_set.stamps_ns.tolist(), truth_set.labels.tolist()))
    stamps = recording.stamps_ns[labelling.order]
    truth = np.array([by_stamp.get(t, 'other') for t in stamps.tolist()], dtype=str)
    accuracy = compare_with_truth(labelling, truth, DEFAULT_MIN_DURATION_S)['accuracy']
    return float(np.min(labelling.fit)), accuracy is not None and accuracy >= CORRECT_ACCURACY


def lowest_fit(recording, start_ns: int, sequence) -> float:
    """The lowest segment fit of ``sequence`` on the recording; -1 when ``label`` refuses the
    sequence itself (a CF named twice in a row) or cannot align it."""
    try:
        names = parse_sequence(' '.join(sequence))
        labelling = propose_labels(recording, names, start_ns=start_ns)
    except CFRecognitionError:
        return -1.0
    return float(np.min(labelling.fit))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=None)
    parser.add_argument('--docs', action='store_true',
                        help='write the table into docs/results.md')
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix='cf_label_fit_'))
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    sequences = {task: task_sequence(task) for task in CALIBRATION_SEEDS}
    fits: dict[str, dict[str, list[float]]] = {'calibration': collections.defaultdict(list),
                                               'test': collections.defaultdict(list)}
    for role, seeds in (('calibration', CALIBRATION_SEEDS), ('test', TEST_SEEDS)):
        for task, task_seeds in seeds.items():
            right = sequences[task]
            others = [s for t, s in sequences.items() if t != task]
            kinds = variants(right, others)
            for seed in task_seeds:
                bag = simulated(out, task, seed)
                recording, start_ns = load_recording(bag)
                fit, correct = right_fit(bag, recording, start_ns, right)
                fits[role][RIGHT if correct else RIGHT_MISALIGNED].append(fit)
                for kind, seqs in kinds.items():
                    for seq in sorted(seqs):
                        fits[role][kind].append(lowest_fit(recording, start_ns, seq))
                print(f'{role} {task} seed {seed}: right {fit:.3f} (labelling '
                      f'{"correct" if correct else "wrong"})', file=sys.stderr, flush=True)
    threshold = min(fits['calibration'][RIGHT]) - MARGIN
    header = ['set', 'sequences', 'count', 'refused', 'lowest fit: median', 'max']
    rows = []
    for role in ('calibration', 'test'):
        for kind, values in fits[role].items():
            v = np.asarray(values)
            refused = int(np.count_nonzero(v < threshold))
            rows.append([role, kind, str(v.size), f'{refused} ({100 * refused / v.size:.1f}%)',
                         f'{np.median(v):.3f}', f'{np.max(v):.3f}'])
        wrong = np.concatenate([np.asarray(v) for k, v in fits[role].items()
                                if k not in (RIGHT, RIGHT_MISALIGNED, 'renaming')])
        refused = int(np.count_nonzero(wrong < threshold))
        rows.append([role, 'all wrong but renamings', str(wrong.size),
                     f'{refused} ({100 * refused / wrong.size:.1f}%)',
                     f'{np.median(wrong):.3f}', f'{np.max(wrong):.3f}'])
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    lowest = min(fits['calibration'][RIGHT])
    print(f'threshold (lowest fit of a right sequence labelled correctly in the calibration '
          f'runs, {lowest:.3f}, - {MARGIN}): {threshold:.3f}')
    print('  '.join(h.ljust(w) for h, w in zip(header, widths)))
    for r in rows:
        print('  '.join(c.ljust(w) for c, w in zip(r, widths)))
    print(f'took {time.perf_counter() - t0:.0f} s; bags in {out}')
    if args.docs:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from results_page import markdown_table, write_section
        write_section('docs/results.md', 'label-fit', 'label: refusing a sequence that does not '
                      'fit', f'Threshold {threshold:.3f}.\n\n' + markdown_table(header, rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())

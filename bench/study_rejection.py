#!/usr/bin/env python3
"""Does ``--reject-unknown`` say ``unknown`` where the recognizer is wrong, and what does it cost?

Train on 1 and 3 runs of task A's own program (``cf-recognition train``, the default and
``--preset geometry``), decide every sample of the test runs of ``bench/study_programs.py``
(other programs of the same CFs, repeats of task A's program, task B) as ``evaluate`` and the
node do (``cli.evaluator.predict_dataset``, the one pipeline), without and with rejection, and
with each part of the rejection rule alone (the per-CF log-likelihood thresholds; the switch
hold after each change of the winner, docs/architecture.md "The decision"). Per method,
demonstrations, rule and test set: the share of the wrong samples turned ``unknown`` (pooled
over the runs) and the CSR cost of rejecting in points (the CSR without minus the CSR with
rejection, ``unknown`` counted wrong), median and worst over the runs; the switch hold the
model measured on its training data; the median time of the node's per-sample step
(``RecognitionPipeline.step``) without rejection, with the thresholds only and with the whole
rule, side by side.

    nice .venv/bin/python bench/study_rejection.py [--cache DIR] [--set dev|held-out]
        [--draws 16] [--repeats 4] [--methods default,geometry] [--json FILE] [--docs]

The seeds and sets are study_programs.py's (``--set dev``: programs 1.., repeats A 3011..,
task B 3021..; ``--set held-out``: programs 501.., repeats 3111.., task B 3121..), and so is
the scoring (``study_programs.scores``). Nothing is chosen on the held-out set.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from study_programs import CLI, SETS, TRAIN, ensure_bags, scores  # noqa: E402

METHODS = {'default': [], 'geometry': ['--preset', 'geometry']}
#: the rejection rules compared: the whole rule (what --reject-unknown does) and its parts
RULES = ('thresholds + hold', 'thresholds only', 'hold only')


def _rule_model(model, rule: str):
    """The model with only the part of rejection ``rule`` names (a copy; the file's own is
    ``thresholds + hold``)."""
    if rule == 'thresholds + hold':
        return model
    clf = copy.copy(model.classifier)
    if rule == 'thresholds only':
        clf.switch_hold_ = None
    else:  # hold only: thresholds no sample is below
        clf.rejection_thresholds_ = np.full(len(clf.labels_), -np.inf)
    return dataclasses.replace(model, classifier=clf)


def run_method(extra: list[str], train_bags, tests: dict, workdir: Path) -> dict:
    """Train with ``cf-recognition train`` (+ extra), then per rule and test set the scores of
    every run (``study_programs.scores``)."""
    from cf_recognition.cli.evaluator import predict_dataset
    from cf_recognition.core.model_io import load_model

    path = workdir / 'model.npz'
    run = subprocess.run([CLI, 'train', *map(str, train_bags), '--out', str(path), '--json',
                          *extra], capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f'train {extra} failed: {run.stderr[-2000:]}')
    model = load_model(path)
    labels = tuple(model.labels)
    out: dict = {'switch_hold': model.classifier.switch_hold_, 'rules': {}}
    plain = {name: [predict_dataset(model, ds)[0] for ds in runs]
             for name, runs in tests.items()}
    for rule in RULES:
        ruled = _rule_model(model, rule)
        out['rules'][rule] = {
            name: [scores(ds.labels, p, labels, predict_dataset(ruled, ds,
                                                                reject_unknown=True)[0])
                   for ds, p in zip(runs, plain[name])]
            for name, runs in tests.items()}
    out['step_us'] = step_us(model, tests['repeats'][0])
    return out


def step_us(model, ds, n: int = 3000) -> dict:
    """Median time (us) of ``RecognitionPipeline.step`` over the first n samples of ``ds``
    without rejection, with the thresholds only and with the whole rule, the three stepped in
    turn on each sample (so a busy machine slows them alike)."""
    from cf_recognition.core.fixture import FixturePose
    from cf_recognition.core.pipeline import RecognitionPipeline

    variants = {'none': (model, False), 'thresholds': (_rule_model(model, 'thresholds only'),
                                                       True),
                'rule': (model, True)}
    steps = {}
    for name, (m, reject) in variants.items():
        pipeline = RecognitionPipeline(m, reject_unknown=reject)
        if m.extractor.pose_frame == 'fixture':
            pipeline.use_fixture(FixturePose.from_values([*ds.fixture_position[0],
                                                          *ds.fixture_quaternion[0]]))
        steps[name] = pipeline.step
    times: dict = {name: [] for name in steps}
    for i in range(min(n, len(ds))):
        sample = (int(ds.stamps_ns[i]), ds.wrench[i], ds.position[i], ds.quaternion[i])
        for name, step in steps.items():
            t0 = time.perf_counter()
            step(*sample)
            times[name].append(time.perf_counter() - t0)
    return {name: float(np.median(t) * 1e6) for name, t in times.items()}


def summarise(results: dict) -> tuple[list, list]:
    header = ['method', 'demos', 'hold (samples)', 'rule', 'test', 'runs', 'wrong',
              'wrong -> unknown %', 'cost median (points)', 'cost worst (points)',
              'step us (none / thresholds / rule)']
    rows = []
    for (method, demos), entry in results.items():
        hold = entry['switch_hold']
        step = ' / '.join(f'{v:.1f}' for v in entry['step_us'].values())
        for rule, tests in entry['rules'].items():
            for test, runs in tests.items():
                wrong = sum(r['wrong'] for r in runs)
                caught = sum(r['wrong_rejected'] for r in runs)
                cost = [100 * (r['csr'] - r['csr_rejecting']) for r in runs]
                rows.append([method, demos, '-' if hold is None else hold['samples'], rule,
                             test, len(runs), wrong,
                             f'{100 * caught / wrong:.1f}' if wrong else '-',
                             f'{np.median(cost):.2f}', f'{max(cost):.2f}', step])
    return header, rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--cache', type=Path, default=Path('/tmp/cf_programs_bags'),
                        help="the bags (study_programs.py's cache; missing ones are simulated)")
    parser.add_argument('--set', choices=tuple(SETS), default='dev',
                        help='development or held-out test runs (default dev)')
    parser.add_argument('--draws', type=int, default=16, help='program draws (default 16)')
    parser.add_argument('--repeats', type=int, default=4, help='repeats and task B runs')
    parser.add_argument('--methods', default=','.join(METHODS), help='comma-separated, of '
                        f'{", ".join(METHODS)}')
    parser.add_argument('--json', type=Path, help='write every figure into this file')
    parser.add_argument('--docs', action='store_true', help='write the table into a section '
                        'of docs/results.md (bench/results_page.py)')
    args = parser.parse_args()
    methods = [m.strip() for m in args.methods.split(',') if m.strip()]
    if set(methods) - set(METHODS):
        parser.error(f'methods: choose from {tuple(METHODS)}')

    from threadpoolctl import threadpool_limits

    from cf_recognition.io.dataset import load_dataset

    first, base, repeat_seeds, b_seeds = SETS[args.set]
    specs = {f'programs ({args.set})': [('A', p, base + p)
                                         for p in range(first, first + args.draws)],
             'repeats': [('A', None, s) for s in repeat_seeds[:args.repeats]],
             'task B': [('B', None, s) for s in b_seeds[:args.repeats]]}
    train_specs = [('A', None, s) for s in TRAIN]
    paths = ensure_bags(train_specs + [s for runs in specs.values() for s in runs], args.cache)
    specs = {name: [s for s in runs if s in paths] for name, runs in specs.items()}
    tests = {name: [load_dataset([str(paths[s])], keep_other=True) for s in runs]
             for name, runs in specs.items()}
    results: dict = {}
    with threadpool_limits(1), tempfile.TemporaryDirectory() as tmp:
        for demos in (1, 3):
            bags = [paths[s] for s in train_specs[:demos]]
            for method in methods:
                t0 = time.perf_counter()
                results[(method, demos)] = run_method(METHODS[method], bags, tests, Path(tmp))
                print(f'  {method}, {demos} demo(s): {time.perf_counter() - t0:.0f} s',
                      file=sys.stderr)
    header, rows = summarise(results)
    from results_page import markdown_table
    table = markdown_table(header, rows)
    print(table)
    if args.json is not None:
        args.json.write_text(json.dumps({f'{m}|{d}': v for (m, d), v in results.items()},
                                        indent=1))
    if args.docs:
        from results_page import write_section
        write_section('results', f'study-rejection-{args.set}',
                      f'Rejection of unknown samples ({args.set} set)', table)
    return 0


if __name__ == '__main__':
    sys.exit(main())

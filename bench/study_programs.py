#!/usr/bin/env python3
"""Does a model of one program recognise the same CFs in another program? Simulated runs.

Train on 1 and 3 runs of task A's own program, test on runs of other programs of the same CFs
(``cf-recognition simulate --program-seed P --program-shuffle``: press forces x0.7-1.3, gaps
x0.8-1.25, tilts +-5 deg about the axes each CF allows, the independent visits reordered;
``cf_sim_bridge/programs.py``), on repeats of task A's program and on task B. Per method,
demonstrations and test set: CSR median / worst over the runs, the worst per-CF CSR of any
run, the largest share of a contact CF's samples read as free space in any run; per CF the
median / worst over the program runs; the training time.

    nice .venv/bin/python bench/study_programs.py [--cache DIR] [--draws 16]
        [--set dev|held-out] [--methods default,paper,...] [--json FILE] [--docs]

Methods: ``default`` (``cf-recognition train``), ``paper`` (``--preset paper``), ``SGB``
(``core.baselines.SGB`` on the paper's features), ``geometry`` (the contact-geometry
features of ``core.contact_geometry``, distances jittered to the pose's resolution, with the
EM-GMM classifier, its cross-validated selection and the run-offset widening),
``geometry + force copies`` (the same with copies along each contact CF's force manifold,
x0.5-1.5, and load-ramp copies). Nothing is chosen on the held-out draws: they are
for the final figures only.

Seeds (none used elsewhere in the repository): training runs A 3001 (1 demo), 3001-3003 (3
demos). Development set: programs of program seeds 1.. with run seed 4000 + program seed,
repeats A 3011-3018, task B 3021-3028. Held-out set: program seeds 501.. with run seed 4500 +
program seed, repeats A 3111-3118, task B 3121-3128. Second held-out set (the first was spent
on the decision to make the geometry recipe train's default with a stated object): program
seeds 531.. with run seed 4000 + program seed, repeats A 3131-3138, task B 3141-3148. Bags are
cached in ``--cache``
(default /tmp/cf_programs_bags), never the
repository.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

OTHER = 'other'
UNKNOWN = 'unknown'
ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).parent / 'cf-recognition')
TRAIN = (3001, 3002, 3003)
#: per set: first program seed, run seed base of the programs, repeats of A's own program, task B
SETS = {'dev': (1, 4000, tuple(range(3011, 3019)), tuple(range(3021, 3029))),
        'held-out': (501, 4500, tuple(range(3111, 3119)), tuple(range(3121, 3129))),
        'held-out-2': (531, 4000, tuple(range(3131, 3139)), tuple(range(3141, 3149)))}
#: the force scales of the copies (geometry + force copies)
FORCE_SCALE = (0.5, 1.5)
METHODS = ('default', 'paper', 'SGB', 'geometry', 'geometry + force copies')


def _simulate(spec: tuple, bag: Path) -> tuple[float, str]:
    task, program, seed = spec
    cmd = ['nice', CLI, 'simulate', '--task', task, '--seed', str(seed), '--out', str(bag),
           '--overwrite', '--no-progress']
    if program is not None:
        cmd += ['--program-seed', str(program), '--program-shuffle']
    t0 = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        if program is None:
            raise RuntimeError(f'{" ".join(cmd)} failed:\n{run.stderr[-2000:]}')
        # a draw the simulator refuses: recorded, and left out of the study
        Path(str(bag) + '.invalid').write_text(run.stderr)
    else:
        Path(str(bag) + '.done').write_text(run.stdout)
    return time.perf_counter() - t0, run.stdout


def ensure_bags(specs: list[tuple], cache: Path) -> dict:
    """Bag per (task, program seed or None, run seed), simulating the missing ones (two at a
    time)."""
    cache.mkdir(parents=True, exist_ok=True)
    paths = {s: cache / (f'{s[0]}_own_s{s[2]}' if s[1] is None else f'{s[0]}_p{s[1]}_s{s[2]}')
             for s in specs}
    todo = [s for s in specs if not any(Path(str(paths[s]) + end).exists()
                                        for end in ('.done', '.invalid'))]
    with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        for s, (dt, _) in zip(todo, pool.map(lambda s: _simulate(s, paths[s]), todo)):
            print(f'  simulated {s} in {dt:.1f} s', file=sys.stderr)
    for s in specs:
        invalid = Path(str(paths[s]) + '.invalid')
        if invalid.exists():
            print(f'  left out {s}: {invalid.read_text().strip().splitlines()[-1]}',
                  file=sys.stderr)
    return {s: p for s, p in paths.items() if Path(str(p) + '.done').exists()}


# -- scoring --------------------------------------------------------------------------------

def scores(truth: np.ndarray, predicted: np.ndarray, labels, rejected=None) -> dict:
    """CSR over the samples of the model's CFs (transitions left out), per CF, and per contact
    CF the share of its samples read as free space; with ``rejected`` (the decisions with
    --reject-unknown) the CSR with rejection and the share of the wrong samples it turns into
    unknown."""
    known = np.isin(truth, list(labels)) & (truth != OTHER)
    t, p = truth[known], predicted[known]
    per_cf = {cf: float(np.mean(p[t == cf] == cf)) for cf in labels if (t == cf).any()}
    as_fs = {cf: float(np.mean(p[t == cf] == 'fs')) for cf in labels
             if cf != 'fs' and (t == cf).any()}
    out = {'csr': float(np.mean(t == p)), 'per_cf': per_cf, 'as_fs': as_fs,
           'n': int(known.sum())}
    if rejected is not None:
        r = np.asarray(rejected)[known]
        wrong = t != p
        out['csr_rejecting'] = float(np.mean(t == r))
        out['wrong'] = int(wrong.sum())
        out['wrong_rejected'] = int((wrong & (r == UNKNOWN)).sum())
    return out


# -- methods through the CLI (the recipe as train builds it) ----------------------------------

def cli_method(extra: list[str], train_bags, test_bags, workdir: Path) -> tuple[list, float]:
    """Train with ``cf-recognition train`` (+ extra options), evaluate every test bag with
    ``cf-recognition evaluate --predictions``; per test bag (truth, predicted), train time."""
    model = workdir / 'model.npz'
    t0 = time.perf_counter()
    run = subprocess.run([CLI, 'train', *map(str, train_bags), '--out', str(model),
                          '--json', *extra], capture_output=True, text=True)
    train_s = time.perf_counter() - t0
    if run.returncode != 0:
        raise RuntimeError(f'train {extra} failed: {run.stderr[-2000:]}')
    report = json.loads(run.stdout.strip().splitlines()[-1])
    out = []
    for bag in test_bags:
        decided = []
        for reject in ([], ['--reject-unknown']):
            csv = workdir / 'pred.csv'
            ev = subprocess.run([CLI, 'evaluate', str(model), str(bag), '--json',
                                 '--predictions', str(csv), *reject],
                                capture_output=True, text=True)
            if ev.returncode != 0:
                raise RuntimeError(f'evaluate failed: {ev.stderr[-2000:]}')
            rows = np.loadtxt(csv, delimiter=',', dtype=str, skiprows=1, ndmin=2)
            result = json.loads(ev.stdout.strip().splitlines()[-1])
            decided.append(rows[:, 2])
        out.append((rows[:, 1], decided[0], tuple(result['labels']), decided[1]))
    from cf_recognition.core.model_io import load_model
    from cf_recognition.io.dataset import load_dataset
    loaded = load_model(model)
    extra = {'next_run_csr': report.get('next_run_csr'), 'cv_csr': report.get('cv_csr'),
             'next_program_csr': report.get('next_program_csr'),
             'latency_us': latency_us(loaded.extractor, loaded.classifier,
                                      load_dataset([str(test_bags[0])]))}
    return out, report.get('train_s', train_s), extra


# -- methods through the API ----------------------------------------------------------------

def geometry_features(ds, feats):
    fp, fq = ds.fixture_poses() if hasattr(ds, 'fixture_poses') else (
        ds.fixture_position, ds.fixture_quaternion)
    return feats.transform(ds.wrench, ds.position, ds.quaternion, fp, fq)


def geometry_method(train, tests, copies: bool, cap_m: float | None = None,
                    resolution_m: float | None = None) -> tuple[list, float]:
    from cf_recognition.core.contact_geometry import (
        DEFAULT_CAP_M,
        DEFAULT_RESOLUTION_M,
        PROGRAM_FORCE_SCALE,
        ContactGeometryExtractor,
        ContactGeometryFeatures,
        force_copies,
        next_program_csr,
        with_resolution,
    )
    t0 = time.perf_counter()
    feats = ContactGeometryFeatures(cap_m=DEFAULT_CAP_M if cap_m is None else cap_m)
    resolution = DEFAULT_RESOLUTION_M if resolution_m is None else resolution_m
    fp, fq = train.fixture_position, train.fixture_quaternion
    feats.check_fits(train.position, train.quaternion, fp, fq)
    X = geometry_features(train, feats)
    keep = train.labels != OTHER
    X, y, g = X[keep], train.labels[keep], train.source[keep]
    blocks = feats.blocks
    if copies:
        X, y, g = force_copies(X, y, g, blocks['force'], 'fs', 1.0, FORCE_SCALE, 0.1, 0)
    X = with_resolution(X, blocks['distance'], resolution, 1)
    from cf_recognition.training import GEOMETRY, fit_classifier
    clf = fit_classifier(X, y, g, GEOMETRY, blocks, 100.0)
    train_s = time.perf_counter() - t0
    X0 = geometry_features(train, feats)[keep]
    y0, g0 = train.labels[keep], train.source[keep]
    extra = {'next_program_csr': next_program_csr(clf, X0, y0, g0, blocks['force'],
                                                  PROGRAM_FORCE_SCALE, 0.87),
             'latency_us': latency_us(ContactGeometryExtractor(feats), clf, tests[0])}
    out = []
    for ds in tests:
        ll = clf.log_likelihoods(geometry_features(ds, feats))
        predicted = np.asarray(clf.labels_)[np.argmax(ll, axis=1)]
        rejected = np.where(clf.is_unknown(ll), UNKNOWN, predicted)
        out.append((ds.labels, predicted, tuple(clf.labels_), rejected))
    return out, train_s, extra


def sgb_method(train, tests) -> tuple[list, float]:
    from cf_recognition.core.baselines import SGB
    from cf_recognition.core.features import FeatureExtractor
    t0 = time.perf_counter()
    fe = FeatureExtractor.fitted(train.quaternion)
    keep = train.labels != OTHER
    sgb = SGB().fit(train.features(fe)[keep], train.labels[keep])
    train_s = time.perf_counter() - t0
    labels = tuple(sorted(set(train.labels[keep])))
    return [(ds.labels, np.asarray(sgb.predict(ds.features(fe))), labels) for ds in tests], \
        train_s, {}


def latency_us(extractor, classifier, ds, n: int = 2000) -> float:
    """Median time of the node's per-sample features + scores over n samples of ``ds``."""
    from cf_recognition.core.fixture import FixturePose
    fixture = FixturePose.from_values([*ds.fixture_position[0], *ds.fixture_quaternion[0]])
    one = extractor.bound(fixture).transform_one
    score = classifier.log_likelihoods_one
    times = []
    for i in range(min(n, ds.wrench.shape[0])):
        w, p, q = ds.wrench[i], ds.position[i], ds.quaternion[i]
        t0 = time.perf_counter()
        score(one(w, p, q))
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


# -- the table --------------------------------------------------------------------------------

def _fmt(value, spec: str) -> str:
    return '-' if value is None else format(value, spec)


def _expected(entry: dict, test: str) -> str:
    """What train would report to expect on this test set."""
    key = 'next_program_csr' if test.startswith('programs') else 'next_run_csr'
    value = entry.get(key)
    return '-' if value is None else f'{100 * value:.2f}'


def summarise(results: dict) -> tuple[list, list, list]:
    """Rows of the main table and of the per-CF table."""
    header = ['method', 'demos', 'test', 'runs', 'CSR median %', 'CSR worst %',
              'worst CF in a run %', 'max contact read as fs %', 'wrong -> unknown %',
              'CSR median rejecting %', 'train s', 'expected %', 'per sample us']
    rows, cf_rows = [], []
    for (method, demos), entry in results.items():
        for test, runs in entry['tests'].items():
            csr = [r['csr'] for r in runs]
            worst_cf = min(min(r['per_cf'].values()) for r in runs)
            as_fs = max(max(r['as_fs'].values(), default=0.0) for r in runs)
            rej = [r for r in runs if 'wrong' in r]
            wrong = sum(r['wrong'] for r in rej)
            to_unknown = (f'{100 * sum(r["wrong_rejected"] for r in rej) / wrong:.1f}'
                          if rej and wrong else '-')
            rej_csr = f'{100 * np.median([r["csr_rejecting"] for r in rej]):.2f}' if rej else '-'
            rows.append([method, demos, test, len(runs), f'{100 * np.median(csr):.2f}',
                         f'{100 * min(csr):.2f}', f'{100 * worst_cf:.1f}',
                         f'{100 * as_fs:.2f}', to_unknown, rej_csr, f'{entry["train_s"]:.2f}',
                         _expected(entry, test), _fmt(entry.get('latency_us'), '.1f')])
            if test.startswith('programs'):
                cfs = sorted({cf for r in runs for cf in r['per_cf']})
                cells = []
                for cf in cfs:
                    v = [r['per_cf'][cf] for r in runs if cf in r['per_cf']]
                    cells.append(f'{cf} {100 * np.median(v):.1f}/{100 * min(v):.1f}')
                cf_rows.append([method, demos, test, ', '.join(cells)])
    return header, rows, cf_rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--cache', type=Path, default=Path('/tmp/cf_programs_bags'))
    parser.add_argument('--draws', type=int, default=16, help='program draws (default 16)')
    parser.add_argument('--set', choices=tuple(SETS), default='dev',
                        help='development or held-out program draws (default dev)')
    parser.add_argument('--repeats', type=int, default=4, help='repeats and task B runs')
    parser.add_argument('--methods', default=','.join(METHODS))
    parser.add_argument('--json', type=Path, default=None, help='write every figure here')
    parser.add_argument('--docs', action='store_true',
                        help='write the table into docs/results.md (bench/results_page.py)')
    args = parser.parse_args()
    methods = [m.strip() for m in args.methods.split(',') if m.strip()]
    unknown = set(methods) - set(METHODS)
    if unknown:
        parser.error(f'unknown methods {sorted(unknown)}; choose from {METHODS}')

    from threadpoolctl import threadpool_limits

    from cf_recognition.io.dataset import load_dataset

    first, base, repeat_seeds, b_seeds = SETS[args.set]
    programs = [('A', p, base + p) for p in range(first, first + args.draws)]
    repeats = [('A', None, s) for s in repeat_seeds[:args.repeats]]
    task_b = [('B', None, s) for s in b_seeds[:args.repeats]]
    train_specs = [('A', None, s) for s in TRAIN]
    paths = ensure_bags(train_specs + programs + repeats + task_b, args.cache)
    programs = [s for s in programs if s in paths]
    tests = {f'programs ({args.set})': programs, 'repeats': repeats, 'task B': task_b}
    datasets = {s: load_dataset([str(paths[s])]) for specs in tests.values() for s in specs}
    results: dict = {}
    with threadpool_limits(1), tempfile.TemporaryDirectory() as tmp:
        for demos in (1, 3):
            bags = [paths[s] for s in train_specs[:demos]]
            train = load_dataset([str(b) for b in bags])
            flat = [s for specs in tests.values() for s in specs]
            for method in methods:
                t0 = time.perf_counter()
                if method in ('default', 'paper', 'geometry'):
                    out, train_s, extra = cli_method(
                        [] if method == 'default' else ['--preset', method], bags,
                        [paths[s] for s in flat], Path(tmp))
                elif method == 'SGB':
                    out, train_s, extra = sgb_method(train, [datasets[s] for s in flat])
                else:
                    out, train_s, extra = geometry_method(train, [datasets[s] for s in flat],
                                                          copies=True)
                per = dict(zip(flat, (scores(*o) for o in out)))
                results[(method, demos)] = {
                    'train_s': train_s, **extra,
                    'tests': {name: [per[s] for s in specs] for name, specs in tests.items()},
                    'runs': {str(s): per[s] for s in flat}}
                print(f'  {method}, {demos} demo(s): {time.perf_counter() - t0:.0f} s',
                      file=sys.stderr)
    if args.json is not None:
        args.json.write_text(json.dumps({f"{m}|{d}": v for (m, d), v in results.items()},
                                        indent=1, default=str))
    header, rows, cf_rows = summarise(results)
    from results_page import markdown_table
    table = markdown_table(header, rows)
    cf_table = markdown_table(['method', 'demos', 'test', 'per CF median/worst %'], cf_rows)
    print(table)
    print(cf_table)
    if args.json is not None:
        args.json.write_text(json.dumps({f'{m}|{d}': v for (m, d), v in results.items()},
                                        indent=1))
    if args.docs:
        from results_page import section_name, write_section
        name = section_name('study-programs', args.set, None if tuple(methods) == METHODS
                            else 'methods-' + '-'.join(methods))
        write_section('results', name, f'Other programs of the same CFs ({args.set} draws)',
                      table + '\n' + cf_table)
    return 0


if __name__ == '__main__':
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())

"""Moved stands: fixture-relative features with the stand's pose given, online registration,
the contact-geometry features with the pose given, and the paper's base-frame features, on
held-out simulated runs.

    .venv/bin/python bench/study_fixture.py [--pairs 4] [--demos 1] [--cache /tmp/cf_fixture_study]
        [--seed-base 400] [--motion programmed|guided] [--docs]

Each pair trains on ``--demos`` normal runs of task A (the stand where the scene puts it;
with 3, the pair's own and the next two, cyclic) with train's default (and with
``--preset geometry``, the simulator's cube as train's defaults state it), and tests on
a run of task A whose stand is moved by uniform draws of +-2 cm in x and y, +-3 mm in z and
+-5 deg about the vertical (variation fixture_offset_m / fixture_yaw_deg), and on a normal run
(the unmoved-stand check). Seeds are the script's own (with --seed-base B, default 400: train
B+1.., moved B+11.., unmoved B+21..); nothing is chosen on them. Prints CSR median and worst
per method, CSR counted from the end of the first contact CF (how the registration target is
stated), the registration error over time on the first moved run, and the per-sample cost of
the fixture frame and the registration. The contact-geometry model is measured with the pose
given only: the online registration runs on the fixture-relative default model.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from cf_recognition.cli.evaluator import predict_dataset, register_fixture
from cf_recognition.core.fixture import FixturePose
from cf_recognition.core.registration import FixtureRegistration
from cf_recognition.io.dataset import load_dataset
from cf_recognition.training import DEFAULT, GEOMETRY, Features, train
from cf_sim_bridge.record import simulate_to_bag
from cf_sim_bridge.tasks import load_task

#: the default recipe with the pose in the stand's frame, and in the robot's base frame
FIXTURE_FRAME = DEFAULT.replace(features=Features(pose_frame='fixture'))
BASE_FRAME = DEFAULT.replace(features=Features(pose_frame='base'))

#: the printed rows: (test, method, results key)
TABLE = (('moved', 'fixture pose given', 'given'),
         ('moved', 'online registration', 'auto'),
         ('moved', 'contact geometry, pose given', 'geometry'),
         ('moved', "paper's base-frame features", 'paper'),
         ('moved, after', 'fixture pose given', 'given_after'),
         ('moved, after', 'online registration', 'auto_after'),
         ('moved, after', 'contact geometry, pose given', 'geometry_after'),
         ('moved, after', "paper's base-frame features", 'paper_after'),
         ('unmoved', 'fixture-relative model', 'unmoved_fixture'),
         ('unmoved', "paper's base-frame model", 'unmoved_paper'),
         ('unmoved', 'contact-geometry model', 'unmoved_geometry'))

MOVE = {'fixture_offset_m': [0.02, 0.02, 0.003], 'fixture_yaw_deg': 5.0}


def _bag(cache: Path, name: str, task, seed: int, motion: str | None = None) -> Path:
    out = cache / f'{name}_{seed}'
    if not (out / 'metadata.yaml').exists():
        stats = simulate_to_bag(task, seed, out, overwrite=out.exists(), motion=motion)
        print(f'  simulated {out.name}: {stats.samples} samples, '
              f'{stats.realtime_factor:.1f}x real time', file=sys.stderr)
    return out


def csr(predicted, data, mask=None) -> float:
    scored = data.labels != 'other'
    if mask is not None:
        scored &= mask
    return float(np.mean(predicted[scored] == data.labels[scored]))


def after_first_contact(data) -> np.ndarray:
    """Samples from the end of the first contact CF (the first non-fs hold) on."""
    labels = data.labels
    first = int(np.flatnonzero((labels != 'fs') & (labels != 'other'))[0])
    end = first + int(np.flatnonzero(labels[first:] != labels[first])[0])
    return np.arange(len(labels)) >= end


def row(name: str, values: list[float]) -> str:
    v = 100 * np.asarray(values)
    return (f'{name:<40} {np.median(v):7.2f} {v.min():7.2f}   ' +
            ' '.join(f'{x:6.2f}' for x in v))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--pairs', type=int, default=4)
    parser.add_argument('--demos', type=int, default=1, help='training runs per pair')
    parser.add_argument('--cache', type=Path, default=Path('/tmp/cf_fixture_study'))
    parser.add_argument('--seed-base', type=int, default=400,
                        help='seeds: training base+1.., moved base+11.., unmoved base+21..')
    parser.add_argument('--motion', choices=('programmed', 'guided'), default=None,
                        help="the simulator's motion (default: the task's, programmed); use a "
                             '--cache of its own per motion')
    parser.add_argument('--docs', action='store_true',
                        help='write the tables into docs/results.md (bench/results_page.py)')
    args = parser.parse_args()
    base = args.seed_base

    def bag(cache, name, task, seed):
        return _bag(cache, name, task, seed, args.motion)
    args.cache.mkdir(parents=True, exist_ok=True)
    moved_task = dataclasses.replace(load_task('A'), name='A-moved',
                                     variation={**load_task('A').variation, **MOVE})
    results = {k: [] for k in ('given', 'given_after', 'auto', 'auto_after', 'paper',
                               'paper_after', 'geometry', 'geometry_after', 'unmoved_fixture',
                               'unmoved_paper', 'unmoved_geometry')}
    placements, locks, errors_10s = [], [], []
    trajectory = None
    for k in range(args.pairs):
        demos = load_dataset([bag(args.cache, 'A', 'A', base + 1 + (k + j) % args.pairs)
                              for j in range(args.demos)])
        moved = load_dataset(bag(args.cache, 'Amoved', moved_task, base + 11 + k), keep_other=True)
        same = load_dataset(bag(args.cache, 'A', 'A', base + 21 + k), keep_other=True)
        fixture_model, _ = train(demos, FIXTURE_FRAME)
        paper_model, _ = train(demos, BASE_FRAME)
        geometry_model, _ = train(demos, GEOMETRY)
        truth = FixturePose.from_values(np.concatenate([moved.fixture_position[0],
                                                        moved.fixture_quaternion[0]]))
        home = fixture_model.extractor.training_fixture
        d_m, d_deg = truth.distance_to(home)
        placements.append(f'pair {k}: stand moved {1000 * d_m:.1f} mm, {d_deg:.2f} deg')
        after = after_first_contact(moved)
        given = predict_dataset(fixture_model, moved)[0]
        paper = predict_dataset(paper_model, moved)[0]
        results['given'].append(csr(given, moved))
        results['given_after'].append(csr(given, moved, after))
        results['paper'].append(csr(paper, moved))
        results['paper_after'].append(csr(paper, moved, after))
        geometry = predict_dataset(geometry_model, moved)[0]
        results['geometry'].append(csr(geometry, moved))
        results['geometry_after'].append(csr(geometry, moved, after))
        # registration: the bag's pose is hidden, it starts from the training stand
        hidden = dataclasses.replace(moved)
        record = register_fixture(fixture_model, hidden)[0]
        auto = predict_dataset(fixture_model, hidden)[0]
        results['auto'].append(csr(auto, moved))
        results['auto_after'].append(csr(auto, moved, after))
        locks.append(record['locked_at_s'])
        # the estimate over time (10 s of contact, and the trajectory of the first pair)
        reg = FixtureRegistration(fixture_model.classifier, fixture_model.extractor)
        contact = reg.in_contact(moved.wrench)
        track, err10 = [], None
        for i in range(len(moved)):
            if reg.add(moved.wrench[i], moved.position[i], moved.quaternion[i],
                       bool(contact[i])):
                dm, dd = reg.estimate.distance_to(truth)
                in_contact_s = contact[:i + 1].sum() / 100.0
                track.append((i / 100.0, in_contact_s, reg.state, 1000 * dm, dd))
                if err10 is None and in_contact_s >= 10.0:
                    err10 = (1000 * dm, dd)
        errors_10s.append(err10)
        if trajectory is None:
            trajectory = track
        for name, model in (('unmoved_fixture', fixture_model), ('unmoved_paper', paper_model),
                            ('unmoved_geometry', geometry_model)):
            results[name].append(csr(predict_dataset(model, same)[0], same))

    print('\n'.join(placements))
    print(f'\nCSR on task A with the stand moved (+-2 cm x, y, +-3 mm z, +-5 deg yaw), '
          f'{args.pairs} pairs, {args.demos} training run(s) each; %: median, worst, then '
          'each pair')
    print(f'{"method":<40} {"median":>7} {"worst":>7}')
    headings = {'moved, after': 'from the end of the first contact CF on:',
                'unmoved': '\nunmoved stand (normal test run): the same training run'}
    previous = 'moved'
    for test, name, key in TABLE:
        if test != previous:
            print(headings[test])
            previous = test
        print(row(('  ' if test == 'moved, after' else '') + name, results[key]))
    diff = 100 * (np.asarray(results['unmoved_fixture']) - np.asarray(results['unmoved_paper']))
    print(f'fixture minus paper, points per pair: {" ".join(f"{d:+.2f}" for d in diff)}')
    registration = [
        'registration: locked at (s into the run): ' + ', '.join(
            'never' if t is None else f'{t:.1f}' for t in locks),
        'error after 10 s in contact (mm, deg): ' + ', '.join(
            'n/a' if e is None else f'{e[0]:.2f} / {e[1]:.2f}' for e in errors_10s)]
    print('\n' + '\n'.join(registration))
    print('\nregistration error over time, pair 0 (every 2 s):')
    print(f'{"t s":>6} {"contact s":>9} {"state":<11} {"error mm":>9} {"error deg":>9}')
    last = -2.0
    for t, c, state, dm, dd in trajectory:
        if t - last >= 2.0:
            print(f'{t:6.1f} {c:9.1f} {state:<11} {dm:9.2f} {dd:9.3f}')
            last = t

    # per-sample cost: the bound fixture frame and the registration, beside the base frame
    fixture_model, _ = train(load_dataset(bag(args.cache, 'A', 'A', base + 1)), FIXTURE_FRAME)
    paper_model, _ = train(load_dataset(bag(args.cache, 'A', 'A', base + 1)), BASE_FRAME)
    geometry_model, _ = train(load_dataset(bag(args.cache, 'A', 'A', base + 1)), GEOMETRY)
    moved = load_dataset(bag(args.cache, 'Amoved', moved_task, base + 11))
    bound = fixture_model.extractor.bound(fixture_model.extractor.training_fixture)
    geometry_bound = geometry_model.extractor.bound(geometry_model.extractor.training_fixture)
    n = len(moved)
    w, p, q = moved.wrench, moved.position, moved.quaternion
    times = {}
    for name, fn in (('base-frame transform_one', paper_model.extractor.transform_one),
                     ('fixture-frame transform_one', bound.transform_one),
                     ('contact-geometry transform_one', geometry_bound.transform_one)):
        runs = []
        for _ in range(5):
            t0 = time.perf_counter()
            for i in range(n):
                fn(w[i], p[i], q[i])
            runs.append((time.perf_counter() - t0) / n * 1e6)
        times[name] = float(np.median(runs))
    runs = []
    for _ in range(3):
        reg = FixtureRegistration(fixture_model.classifier, fixture_model.extractor)
        contact = reg.in_contact(w)
        t0 = time.perf_counter()
        for i in range(n):
            reg.add(w[i], p[i], q[i], bool(contact[i]))
        runs.append((time.perf_counter() - t0) / n * 1e6)
    times['registration add() incl. updates, per sample'] = float(np.median(runs))
    print('\nper-sample cost (median of runs, us):')
    for name, us in times.items():
        print(f'  {name:<48} {us:7.2f}')
    added = times["fixture-frame transform_one"] - times["base-frame transform_one"]
    print(f'  fixture frame adds {added:+.2f} us; '
          f'registration adds {times["registration add() incl. updates, per sample"]:.2f} us')
    if args.docs:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from results_page import markdown_table, section_name, write_section
        test_names = {'moved': 'stand moved', 'moved, after': 'moved, from the first contact on',
                      'unmoved': 'stand unmoved'}
        table = markdown_table(
            ['test', 'method', 'CSR median %', 'CSR worst %', 'per pair %'],
            [[test_names[test], name, f'{100 * np.median(results[key]):.2f}',
              f'{100 * min(results[key]):.2f}',
              ' '.join(f'{100 * v:.2f}' for v in results[key])] for test, name, key in TABLE])
        name = section_name('study-fixture', 'guided' if args.motion == 'guided' else None,
                            None if args.demos == 1 else f'{args.demos}demos',
                            None if args.seed_base == 400 else f'seed{args.seed_base}')
        write_section('results', name, 'Moved stands (`bench/study_fixture.py`, '
                      f'{args.motion or "programmed"}, {args.demos} demo(s), seed base '
                      f'{args.seed_base})',
                      f'Task A, {args.pairs} pairs, {args.demos} training run(s) each, motion '
                      f'{args.motion or "programmed"}; the stand moved up to +-2 cm in x and y, '
                      '+-3 mm in z and +-5 deg about the vertical.\n\n' + table + '\n' +
                      '  \n'.join(placements + registration) + '\n\nper-sample cost (us): ' +
                      ', '.join(f'{name} {us:.2f}' for name, us in times.items()) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())

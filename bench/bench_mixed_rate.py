"""Recognition of a wrist-F/T-like stream (1 kHz wrench, 250 Hz pose, own clocks) vs the FRI.

    nice .venv/bin/python bench/bench_mixed_rate.py [--work DIR]

One model, trained on FRI recordings (100 Hz, one stamp) of task A, seeds 1511 and 1512. Each
held-out run (task A, seeds 1513-1515) is simulated twice from the same physics: as the FRI
delivers it, and as separate streams: wrench at 1 kHz (clock offset +2 ms), pose at 250 Hz (offset
-1 ms), each message's stamp jittered uniformly by +-1 ms. Each recording is read with the
pairing modes that apply (``load_dataset``, the same pairing code as the recognizer's) and
every paired sample classified. Printed per case: wrench samples read, samples given a pose
(the recognizer's outputs), their share, and agreement with the simulator's ground truth.
No parameter here was chosen by its effect on the scores.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from cf_recognition.core import model_io
from cf_recognition.errors import DatasetError
from cf_recognition.io.dataset import load_dataset

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_page as docs  # noqa: E402

TRAIN_SEEDS = (1511, 1512)
TEST_SEEDS = (1513, 1514, 1515)
MIXED = ['--wrench-rate-hz', '1000', '--pose-rate-hz', '250', '--independent-stamps',
         '--wrench-stamp-offset-s', '0.002', '--pose-stamp-offset-s', '-0.001',
         '--stamp-jitter-s', '0.001']


def cli(*argv: str) -> None:
    subprocess.run([sys.executable, '-m', 'cf_recognition.cli', *argv], check=True,
                   stdout=subprocess.DEVNULL)


def simulate(work: Path, name: str, seed: int, extra=()) -> Path:
    out = work / name
    if not out.exists():
        cli('simulate', '--task', 'A', '--seed', str(seed), '--out', str(out), '--no-progress',
            *extra)
    return out


def score(model, bag: Path, pairing: str, tolerance_s: float) -> tuple:
    try:
        data = load_dataset(bag, pairing=pairing, pair_tolerance_s=tolerance_s)
    except DatasetError as err:
        return None, str(err).split(': ', 1)[-1][:90]
    features = model.extractor.transform(data.wrench, data.position, data.quaternion)
    predicted = model.classifier.predict(features)
    rep = data.report
    return (rep['read_wrench'], rep['paired'], 100.0 * rep['paired'] / rep['read_wrench'],
            100.0 * float(np.mean(predicted == data.labels))), ''


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--work', type=Path, default=None, help='keep the bags here')
    docs.add_docs_argument(parser, 'benchmarks')
    args = parser.parse_args()
    printed_out = docs.capture_stdout() if args.docs else None
    work = args.work or Path(tempfile.mkdtemp(prefix='cf_mixed_rate_'))
    work.mkdir(parents=True, exist_ok=True)
    train = [simulate(work, f'train_{s}', s) for s in TRAIN_SEEDS]
    model_path = work / 'model_fri.npz'
    if not model_path.exists():
        # base-frame pose features (the paper's), as when these figures were first taken
        cli('train', *map(str, train), '--out', str(model_path), '--pose-frame', 'base')
    model = model_io.load_model(model_path)
    cases = [('FRI 100 Hz, one stamp', 'fri', 'exact', 0.001),
             ('1 kHz / 250 Hz, own clocks', 'mixed', 'exact', 0.001),
             ('1 kHz / 250 Hz, own clocks', 'mixed', 'nearest', 0.002),
             ('1 kHz / 250 Hz, own clocks', 'mixed', 'hold', 0.001)]
    print(f'model trained on FRI runs of task A seeds {TRAIN_SEEDS}; held-out runs of task A '
          f'(bags in {work})')
    print('| seed | streams | pairing | wrench samples | with output | share % | agreement % |')
    print('|---|---|---|---:|---:|---:|---:|')
    results: dict[tuple, list] = {}
    for seed in TEST_SEEDS:
        bags = {'fri': simulate(work, f'test_{seed}_fri', seed),
                'mixed': simulate(work, f'test_{seed}_mixed', seed, MIXED)}
        for name, kind, pairing, tol in cases:
            result, error = score(model, bags[kind], pairing, tol)
            label = f'{pairing} (tolerance {tol * 1e3:g} ms)' if pairing != 'hold' else \
                'hold (max pose age 50 ms)'
            if result is None:
                print(f'| {seed} | {name} | {label} | refused: {error} | | | |', flush=True)
                continue
            results.setdefault((name, label), []).append(result)
            print(f'| {seed} | {name} | {label} | {result[0]} | {result[1]} | {result[2]:.2f} '
                  f'| {result[3]:.2f} |', flush=True)
    print('\n| streams | pairing | share % median (worst) | agreement % median (worst) |')
    print('|---|---|---:|---:|')
    for (name, label), rows in results.items():
        share = [r[2] for r in rows]
        agree = [r[3] for r in rows]
        print(f'| {name} | {label} | {np.median(share):.2f} ({min(share):.2f}) | '
              f'{np.median(agree):.2f} ({min(agree):.2f}) |')
    if printed_out is not None:
        docs.write_section('benchmarks', docs.section_name('bench-mixed-rate'),
                           'Mixed-rate streams (`bench/bench_mixed_rate.py`)',
                           docs.printed(printed_out.getvalue()))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

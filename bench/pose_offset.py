#!/usr/bin/env python3
"""How far the measured pose puts a touching vertex from its plane, and how much that differs
from one run to the next: the run-to-run distance offset of the contact-geometry features
(``RunOffset.distance_std``; docs/training.md, "The run-to-run pose offset").

A measurement of the simulated robot, not of a classifier. For every sample of simulated bags,
the planes in contact are those along whose normal the simulator's true contact force
(``/sim/true_wrench``) pushes with more than ``--contact-n`` (default 2 N) while the measured
nearest vertex is within ``--near-m`` of it (default 3 mm: a friction force along a plane's
normal, with the object well clear of that plane, is no contact with it); on each, the
nearest vertex's distance, from the measured pose (``/fri/pose``), the stand's pose and the
stated object (the simulator's cube), is the pose error there plus the contact's sinking
(the true distance of a touching vertex). Per bag, CF and plane in contact, the mean of it:
the offset that holds within a run. Printed: the offsets per bag; the spread per (CF, plane):
the standard deviation of the runs' offsets about their mean; pooled over every (CF, plane)
seen in at least two runs (the root of the mean of the per-group variances, each group weighted
by its runs less one); and the within-run standard deviation for comparison.

    nice .venv/bin/python bench/pose_offset.py BAG... [--contact-n 2] [--json FILE]

Several groups of bags (say hand-guided and programmed) are measured apart by giving each
group as one argument with comma-separated bags, or ``--group NAME=BAG,BAG``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def vertex_errors(bag: str, contact_n: float, near_m: float) -> list[tuple[str, str, np.ndarray]]:
    """[(CF, plane, nearest-vertex distances (m) of the samples in contact with that plane)]
    for one bag."""
    from cf_recognition.core.contact_geometry import ContactGeometryFeatures
    from cf_recognition.io.dataset import load_dataset
    from cf_sim_bridge.fri_error import read_pairs

    data = load_dataset([bag])
    if data.fixture is None:
        raise SystemExit(f'{bag}: no stand pose (/sim/fixture_pose) in the bag')
    log_ns, _, true, _ = read_pairs(bag)
    at = np.searchsorted(log_ns, data.log_times_ns)
    found = (at < log_ns.size) & (log_ns[np.minimum(at, log_ns.size - 1)] == data.log_times_ns)
    geometry = ContactGeometryFeatures()
    fp, fq = data.fixture
    rows = np.flatnonzero(found)
    q = data.quaternion[rows] / np.linalg.norm(data.quaternion[rows], axis=1, keepdims=True)
    d = geometry.vertex_distances(data.position[rows], q, fp[rows], fq[rows])[:, :, 0]
    # the true contact force along each plane's normal (into free space: the plane pushes)
    force = geometry.normal_forces(true[at[rows]], q, fq[rows])
    labels = data.labels[rows]
    out = []
    for k, (plane, _) in enumerate(geometry.planes):
        touching = (force[:, k] > contact_n) & (np.abs(d[:, k]) < near_m)
        for cf in sorted(set(labels[touching].tolist())):
            sel = touching & (labels == cf)
            out.append((cf, plane, d[sel, k]))
    return out


def spread(groups: dict[tuple[str, str], list[float]]) -> tuple[float, int]:
    """Pooled standard deviation of run offsets about each group's mean, and the degrees of
    freedom behind it."""
    ss, dof = 0.0, 0
    for values in groups.values():
        if len(values) >= 2:
            v = np.asarray(values)
            ss += float(((v - v.mean()) ** 2).sum())
            dof += len(v) - 1
    return (math.sqrt(ss / dof) if dof else math.nan), dof


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('bags', nargs='*', help='bags; comma-separated bags form one group')
    parser.add_argument('--group', action='append', default=[], metavar='NAME=BAG,BAG',
                        help='a named group of bags, measured apart')
    parser.add_argument('--contact-n', type=float, default=2.0,
                        help='true normal force above which a plane is in contact (N)')
    parser.add_argument('--near-m', type=float, default=0.003,
                        help='measured nearest vertex within this of a plane in contact (m)')
    parser.add_argument('--min-samples', type=int, default=20,
                        help='fewest samples of a (bag, CF, plane) to count its offset')
    parser.add_argument('--json', type=Path, default=None)
    args = parser.parse_args()
    named = [(g.split('=', 1)[0], g.split('=', 1)[1]) for g in args.group if '=' in g]
    named += [(f'group {i + 1}', text) for i, text in enumerate(args.bags)]
    if not named:
        parser.error('give bags')
    results = {}
    for name, text in named:
        bags = [b for b in text.split(',') if b]
        offsets: dict[tuple[str, str], list[float]] = {}
        within_ss, within_n = 0.0, 0
        print(f'== {name}: {len(bags)} bags')
        for bag in bags:
            parts = []
            for cf, plane, d in vertex_errors(bag, args.contact_n, args.near_m):
                if d.size < args.min_samples:
                    continue
                offsets.setdefault((cf, plane), []).append(float(d.mean()))
                within_ss += float(((d - d.mean()) ** 2).sum())
                within_n += d.size - 1
                parts.append(f'{cf}/{plane} {1000 * d.mean():+.3f}')
            print(f'  {Path(bag).name}: ' + ', '.join(parts) + ' mm')
        s, dof = spread(offsets)
        within = math.sqrt(within_ss / within_n) if within_n else math.nan
        print('  per (CF, plane): mean offset over runs / spread across runs (mm)')
        for (cf, plane), values in sorted(offsets.items()):
            v = np.asarray(values)
            sd = f'{1000 * v.std(ddof=1):.3f}' if v.size > 1 else '-'
            print(f'    {cf:6s} {plane:7s} {1000 * v.mean():+.3f} / {sd}  ({v.size} runs)')
        print(f'  run-to-run spread (pooled): {1000 * s:.3f} mm over {dof} degrees of freedom; '
              f'within a run: {1000 * within:.3f} mm')
        results[name] = {'bags': bags, 'spread_m': s, 'dof': dof, 'within_m': within,
                         'offsets_m': {f'{cf}/{plane}': v for (cf, plane), v in offsets.items()}}
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())

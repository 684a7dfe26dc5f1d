"""``cf-recognition fri-error BAG...``: how wrong the simulated FRI wrench is, per CF.

Pairs every ``/fri/wrench`` message of simulated bags with the ``/sim/true_wrench`` message of
the same log time (the simulator writes both per sample, tool frame) and the label held then
(``/sim/contact_formation``), and prints per CF (``fs`` is free space) and over all samples:

- RMS force / torque error: sqrt(mean |F_hat - F_true|^2) (N) and the same for the torque (N m);
- bias: |mean(F_hat - F_true)| (N) and |mean(T_hat - T_true)| (N m);
- lag autocorrelation (``--lag-s``, 1 s), over the pairs of samples of one bag that both carry
  the row's CF, per axis, averaged over the three axes of the force (``r F``) and of the torque
  (``r T``): sum(e_t e_t+lag) / sum(e_t^2), about zero, i.e. the share of the error's power
  still there a second later. White noise gives about 0; an error made of slowly varying
  parts (offsets, the load, configuration-dependent terms, a bias) gives near 1. The centred
  one (``rc``, about the row's mean: the usual autocorrelation coefficient) leaves the bias
  out and says how slowly the error's variation alone moves.

Under the table, the run-to-run bias: the RMS per axis of the mean error of each bag and CF,
the offset a model trained on one run cannot see in it (``train --wrench-bias-std``).

    cf-recognition fri-error run_a11 run_a12 [--lag-s 1.0] [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from cf_recognition.errors import DatasetError
from cf_recognition.io.bagio import LABEL_TOPIC, TRUE_WRENCH_TOPIC, WRENCH_TOPIC
from cf_recognition.io.dataset import MAX_SPAN_S
from cf_recognition.names import OTHER

HELP = ('error statistics of /fri/wrench against /sim/true_wrench in simulated bags, per CF '
        'and in free space')
ALL = 'all'


def read_pairs(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One bag: (log times (n,) ns, estimated wrench (n, 6), true wrench (n, 6), labels (n,))
    of the samples that have both wrenches; the label is the last one at or before each."""
    from cf_recognition.io.bagread import open_bag
    path = Path(path)
    if not path.exists():
        raise DatasetError(f'{path} does not exist: give a rosbag2 directory written by '
                           '`cf-recognition simulate`')
    rows: dict[str, dict[int, object]] = {WRENCH_TOPIC: {}, TRUE_WRENCH_TOPIC: {}, LABEL_TOPIC: {}}
    # the package's one way to open a bag: bounded metadata, regular storage files, every
    # read error one line
    with open_bag(path) as reader:
        wanted = [c for c in reader.connections if c.topic in rows]
        for conn, log_ns, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == LABEL_TOPIC:
                rows[LABEL_TOPIC][log_ns] = msg.data
            else:
                f, t = msg.wrench.force, msg.wrench.torque
                rows[conn.topic][log_ns] = (f.x, f.y, f.z, t.x, t.y, t.z)
    for topic in rows:
        if not rows[topic]:
            hint = (' (bags from before the simulator recorded its ground truth: simulate again)'
                    if topic == TRUE_WRENCH_TOPIC else '')
            raise DatasetError(f'{path} has no {topic} messages{hint}')
    stamps = np.array(sorted(set(rows[WRENCH_TOPIC]) & set(rows[TRUE_WRENCH_TOPIC])),
                      dtype=np.int64)
    if stamps.size == 0:
        raise DatasetError(f'{path}: no {WRENCH_TOPIC} message has a {TRUE_WRENCH_TOPIC} of the '
                           'same log time')
    label_t = np.array(sorted(rows[LABEL_TOPIC]), dtype=np.int64)
    label_v = [rows[LABEL_TOPIC][t] for t in label_t]
    held = np.searchsorted(label_t, stamps, side='right') - 1
    keep = held >= 0
    stamps, held = stamps[keep], held[keep]
    est = np.array([rows[WRENCH_TOPIC][t] for t in stamps.tolist()])
    true = np.array([rows[TRUE_WRENCH_TOPIC][t] for t in stamps.tolist()])
    labels = np.array([label_v[i] for i in held], dtype=object)
    return stamps, est, true, labels


def lag_pairs(stamps_ns: np.ndarray, lag_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) with stamps[j] - stamps[i] = lag (to within half a sample period)."""
    if stamps_ns.size < 2:
        return np.zeros(0, int), np.zeros(0, int)
    period = float(np.median(np.diff(stamps_ns)))
    target = stamps_ns + int(round(lag_s * 1e9))
    j = np.searchsorted(stamps_ns, target)
    j = np.minimum(j, stamps_ns.size - 1)
    ok = np.abs(stamps_ns[j] - target) <= 0.5 * period
    return np.flatnonzero(ok), j[ok]


def _autocorrelation(a: np.ndarray, b: np.ndarray, mean: np.ndarray, power: np.ndarray) -> float:
    """Mean over axes of mean((a - mean)(b - mean)) / power: about zero with ``mean`` 0 and
    ``power`` the mean square, centred with the mean and the variance; nan without pairs."""
    if a.shape[0] == 0:
        return math.nan
    cov = ((a - mean) * (b - mean)).mean(axis=0)
    ok = power > 0
    return float(np.mean(cov[ok] / power[ok])) if ok.any() else math.nan


def error_statistics(bags: list, lag_s: float = 1.0) -> list[dict]:
    """Rows (dict) of the table: per CF in order of first appearance, then ``all``."""
    errors, labels, pairs = [], [], []
    offset = 0
    for stamps, est, true, lab in bags:
        errors.append(est - true)
        labels.append(lab)
        i, j = lag_pairs(stamps, lag_s)
        pairs.append((i + offset, j + offset))
        offset += stamps.size
    err = np.concatenate(errors)
    lab = np.concatenate(labels)
    pi = np.concatenate([p[0] for p in pairs])
    pj = np.concatenate([p[1] for p in pairs])
    order = list(dict.fromkeys(lab.tolist()))
    rows = []
    for name in order + [ALL]:
        mask = np.ones(lab.size, bool) if name == ALL else lab == name
        e = err[mask]
        both = mask[pi] & mask[pj]
        a, b = err[pi[both]], err[pj[both]]
        mean, var, power = e.mean(axis=0), e.var(axis=0), (e * e).mean(axis=0)
        zero = np.zeros(6)
        rows.append({
            'cf': name, 'samples': int(mask.sum()), 'lag_pairs': int(both.sum()),
            'rms_force_n': float(np.sqrt((e[:, :3] ** 2).sum(axis=1).mean())),
            'rms_torque_nm': float(np.sqrt((e[:, 3:] ** 2).sum(axis=1).mean())),
            'bias_force_n': float(np.linalg.norm(mean[:3])),
            'bias_torque_nm': float(np.linalg.norm(mean[3:])),
            'autocorr_force': _autocorrelation(a[:, :3], b[:, :3], zero[:3], power[:3]),
            'autocorr_torque': _autocorrelation(a[:, 3:], b[:, 3:], zero[3:], power[3:]),
            'autocorr_force_centred': _autocorrelation(a[:, :3], b[:, :3], mean[:3], var[:3]),
            'autocorr_torque_centred': _autocorrelation(a[:, 3:], b[:, 3:], mean[3:], var[3:]),
        })
    return rows


def run_to_run_bias(bags: list) -> dict:
    """The part of the error that one recording cannot show: per bag and CF (transitions,
    ``other``, left out) the mean error, and the RMS of those means per axis over all the
    (bag, CF) pairs. ``force_axis_n`` / ``torque_axis_nm`` are the RMS over the three axes as
    well: the ``--wrench-bias-std F,T`` of ``cf-recognition train`` for this sensor."""
    means = []
    for _, est, true, lab in bags:
        err = est - true
        for name in dict.fromkeys(lab.tolist()):
            if name != OTHER:
                means.append(err[lab == name].mean(axis=0))
    if not means:
        return {'means': 0, 'force_n': [math.nan] * 3, 'torque_nm': [math.nan] * 3,
                'force_axis_n': math.nan, 'torque_axis_nm': math.nan}
    rms = np.sqrt((np.asarray(means) ** 2).mean(axis=0))
    return {'means': len(means), 'force_n': rms[:3].tolist(), 'torque_nm': rms[3:].tolist(),
            'force_axis_n': float(np.sqrt((rms[:3] ** 2).mean())),
            'torque_axis_nm': float(np.sqrt((rms[3:] ** 2).mean()))}


def format_bias(bias: dict) -> str:
    f, t = bias['force_n'], bias['torque_nm']
    return (f'run-to-run bias (RMS of {bias["means"]} per-bag per-CF mean errors): '
            f'F {f[0]:.3f} {f[1]:.3f} {f[2]:.3f} N, T {t[0]:.3f} {t[1]:.3f} {t[2]:.3f} N m; '
            f'per axis {bias["force_axis_n"]:.3f} N, {bias["torque_axis_nm"]:.3f} N m '
            f'(train --wrench-bias-std {bias["force_axis_n"]:.2f},'
            f'{bias["torque_axis_nm"]:.2f})')


def format_table(rows: list[dict], lag_s: float) -> str:
    lag = f'{lag_s:g}s'
    head = (f'{"CF":<8} {"samples":>7} {"RMS dF N":>9} {"RMS dT Nm":>9} {"bias F N":>8} '
            f'{"bias T Nm":>9} {"r F":>5} {"r T":>5} {"rc F":>5} {"rc T":>5}   (r: lag {lag})')
    lines = [head]
    for r in rows:
        lines.append(f'{r["cf"]:<8} {r["samples"]:>7d} {r["rms_force_n"]:>9.3f} '
                     f'{r["rms_torque_nm"]:>9.3f} {r["bias_force_n"]:>8.3f} '
                     f'{r["bias_torque_nm"]:>9.3f} {r["autocorr_force"]:>5.2f} '
                     f'{r["autocorr_torque"]:>5.2f} {r["autocorr_force_centred"]:>5.2f} '
                     f'{r["autocorr_torque_centred"]:>5.2f}')
    return '\n'.join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bags', nargs='+', help='rosbag2 directories from `cf-recognition '
                        'simulate` (with /sim/true_wrench)')
    parser.add_argument('--lag-s', type=float, default=1.0,
                        help='lag of the error autocorrelation (s, default 1)')
    parser.add_argument('--json', action='store_true', help='print the rows as JSON')
    parser.add_argument('--docs', type=Path, default=None, metavar='PAGE',
                        help='also write the table into a section of the Markdown page PAGE '
                             '(e.g. docs/results.md), named after the bags, with the commit, '
                             'date, machine and this command')


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.lag_s) and 0 < args.lag_s <= MAX_SPAN_S):
        raise DatasetError(f'--lag-s {args.lag_s} must be a number of seconds in (0, '
                           f'{MAX_SPAN_S:g}]')
    bags = [read_pairs(b) for b in args.bags]
    rows = error_statistics(bags, args.lag_s)
    bias = run_to_run_bias(bags)
    if args.json:
        def clean(value):
            if isinstance(value, float) and math.isnan(value):
                return None
            return [clean(v) for v in value] if isinstance(value, list) else value
        print(json.dumps({'rows': [{k: clean(v) for k, v in r.items()} for r in rows],
                          'run_to_run_bias': {k: clean(v) for k, v in bias.items()}},
                         indent=1))
    else:
        head = (f'fri/wrench - sim/true_wrench over {len(args.bags)} bag(s), tool frame '
                '(fs = free space)')
        table, bias_text = format_table(rows, args.lag_s), format_bias(bias)
        print(head)
        print(table)
        print(bias_text)
        if args.docs is not None:
            from cf_recognition.cli.docs_page import (
                cli_command,
                fenced,
                section_name,
                write_page_section,
            )
            names = [Path(b).name for b in args.bags]
            name = section_name('fri-error', *names, None if args.lag_s == 1.0 else
                                f'lag{args.lag_s:g}s')
            path = write_page_section(
                args.docs, name, "The simulated FRI's error (`cf-recognition fri-error`, "
                f"{', '.join(names)})", fenced('\n'.join([head, table, bias_text])),
                cli_command(args))
            print(f'wrote section {name} of {path}', file=sys.stderr)
    return 0

"""``cf-recognition evaluate MODEL BAG...``: the paper's evaluation of a model on recordings.

Classification success rate (CSR: the fraction of samples whose CF the model names correctly)
overall and per CF, the confusion matrix, samples labelled ``other`` (transitions) reported on
their own (how the model classified them; they are not in the CSR), likewise samples of CFs the
model does not know, the count of ``unknown`` samples with ``--reject-unknown``, and with
``--plots DIR`` the paper's Figure 4 (per CF, desired vs model output over time) and Figure 5
(per-signal histograms of one CF with the fitted mixture's marginal).

``evaluate_model(model, dataset, ...)`` is the same evaluation as a function (returns the dict
``--json`` prints), for other tools (compare, demo).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path
from typing import TextIO

import numpy as np

from cf_recognition.cli.argtypes import positive_float
from cf_recognition.cli.inputs import overlap_warnings, print_warnings, writable_directory
from cf_recognition.cli.trainer import (
    add_label_arguments,
    pairing_kwargs,
    parse_fixture_pose,
    resolve_labels,
    vocabulary_of,
)
from cf_recognition.core.decision import classification_success_rate
from cf_recognition.errors import CFRecognitionError
from cf_recognition.io.outputs import atomic_file, check_output_file, starts_with
from cf_recognition.names import DEFAULT_DWELL_TIME_S, OTHER, SMOOTHING_CHOICES, UNKNOWN

HELP = 'evaluate a model on rosbag2 recordings: CSR, confusion matrix, Figures 4 and 5'



def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('model', type=Path, metavar='MODEL', help='model file (.npz)')
    parser.add_argument('bags', nargs='+', metavar='BAG', help='rosbag2 recordings to test on')
    parser.add_argument('--plots', type=Path, metavar='DIR',
                        help='write Figure 4 and Figure 5 as PNG into DIR')
    parser.add_argument('--fig5-cf', metavar='CF',
                        help="CF of Figure 5 (default '2f-2f' if the model has it, else the CF "
                             'with most samples)')
    parser.add_argument('--json', action='store_true',
                        help='print one JSON object (csr, per_cf, confusion, labels, '
                             'n_samples, ...)')
    parser.add_argument('--smoothing', choices=SMOOTHING_CHOICES, default='none',
                        help='per-sample decisions (the paper) or a sticky-HMM forward filter '
                             'over the real time between samples (as the recognizer node)')
    parser.add_argument('--dwell-time-s', type=positive_float, metavar='S',
                        help='expected CF dwell time of the HMM filter (default: the training '
                             f'data\'s, recorded in the model, else {DEFAULT_DWELL_TIME_S})')
    parser.add_argument('--reject-unknown', action='store_true',
                        help="name 'unknown' the samples below every CF's rejection "
                             "threshold and the first samples after each change of the "
                             "winner (the model's switch hold), as the node's reject_unknown")
    parser.add_argument('--predictions', type=Path, metavar='FILE.csv',
                        help='write stamp_ns,true,predicted per sample (bag after bag, in '
                             'stamp order) into FILE.csv')
    add_label_arguments(parser)


def predict_dataset(model, dataset, smoothing: str = 'none', dwell_time_s: float | None = None,
                    reject_unknown: bool = False) -> tuple[np.ndarray, dict]:
    """The model's CF per sample of ``dataset``: (predicted (n,) str, settings used).

    The recognizer node's decisions (:class:`~cf_recognition.core.pipeline.RecognitionPipeline`
    over each bag's samples in stamp order, the HMM over the real stamp gaps).
    """
    from cf_recognition.core.pipeline import RecognitionPipeline

    pipeline = RecognitionPipeline(model, smoothing=smoothing, dwell_time_s=dwell_time_s,
                                   reject_unknown=reject_unknown)
    # Stamp order within each bag (the order a node receives them), bags one after another.
    order = np.lexsort((dataset.stamps_ns, dataset.source))
    ordered = dataset.subset(order)
    # The features as the dataset holds them (each sample's fixture pose for a
    # fixture-relative model), then the pipeline's stages after scoring.
    log_likelihoods = model.classifier.log_likelihoods(ordered.features(model.extractor))
    decisions = pipeline.decide(log_likelihoods, ordered.stamps_ns, source=ordered.source)
    predicted = np.empty(len(order), dtype=decisions.labels.dtype)
    predicted[order] = decisions.labels
    return predicted.astype(str), pipeline.settings()


def write_predictions(path: Path, dataset, predicted: np.ndarray) -> None:
    """``stamp_ns,true,predicted`` per sample (bag after bag, in stamp order) into ``path``."""
    order = np.lexsort((dataset.stamps_ns, dataset.source))
    with atomic_file(path, '--predictions', 'w', newline='', encoding='utf-8') as f:
        writer = csv.writer(f)
        writer.writerow(PREDICTIONS_HEADER)
        writer.writerows(zip(dataset.stamps_ns[order].tolist(), dataset.labels[order].tolist(),
                             predicted[order].tolist()))


#: the first row of a predictions file (what --predictions may replace starts with it)
PREDICTIONS_HEADER = ('stamp_ns', 'true', 'predicted')
is_predictions_file = starts_with(','.join(PREDICTIONS_HEADER).encode())


def summarise(truth: np.ndarray, predicted: np.ndarray, labels: tuple[str, ...],
              with_unknown: bool = False) -> dict:
    """CSR, per-CF CSR, confusion matrix and the samples outside the model's CFs.

    truth, predicted : (n,) str. CSR counts only samples whose truth is one of ``labels``;
    confusion rows = truth in ``labels`` order, columns = ``labels`` (+ 'unknown').
    """
    with_unknown = with_unknown or bool(np.any(predicted == UNKNOWN))
    columns = list(labels) + ([UNKNOWN] if with_unknown else [])
    column_of = {c: i for i, c in enumerate(columns)}
    scored = np.isin(truth, labels)
    confusion = np.zeros((len(labels), len(columns)), dtype=np.int64)
    for i, cf in enumerate(labels):
        rows = predicted[truth == cf]
        for c, n in zip(*np.unique(rows, return_counts=True)):
            confusion[i, column_of[str(c)]] += n
    n_scored = int(np.count_nonzero(scored))
    n_correct = int(np.trace(confusion[:, :len(labels)]))
    csr = classification_success_rate(predicted, truth, labels)
    per_cf = {}
    for i, cf in enumerate(labels):
        n_cf = int(confusion[i].sum())
        per_cf[cf] = {'n_samples': n_cf, 'n_correct': int(confusion[i, i]),
                      'csr': float(confusion[i, i] / n_cf) if n_cf else None}

    def classified_as(mask) -> dict:
        values, counts = np.unique(predicted[mask], return_counts=True)
        return {str(v): int(c) for v, c in zip(values, counts)}

    outside = {}
    for cf in sorted(set(truth[~scored].tolist())):
        mask = truth == cf
        outside[cf] = {'n_samples': int(np.count_nonzero(mask)),
                       'classified_as': classified_as(mask)}
    other = outside.pop(OTHER, {'n_samples': 0, 'classified_as': {}})
    result = {
        'csr': csr,
        'n_samples': n_scored,
        'n_correct': n_correct,
        'labels': list(labels),
        'confusion_columns': columns,
        'confusion': confusion.tolist(),
        'per_cf': per_cf,
        'other': other,
        'not_in_model': outside,
    }
    if with_unknown:
        unknown = predicted == UNKNOWN
        result['unknown'] = {'n_samples': int(np.count_nonzero(unknown & scored)),
                             'fraction': float(np.mean(unknown[scored])) if n_scored else None,
                             'n_other': int(np.count_nonzero(unknown & (truth == OTHER)))}
    return result


def evaluate_model(model, dataset, smoothing: str = 'none', dwell_time_s: float | None = None,
                   reject_unknown: bool = False, return_predictions: bool = False):
    """Evaluate a CFModel on a Dataset (load it with ``keep_other=True`` to report transitions).

    Returns the JSON-ready dict ``--json`` prints (csr, per_cf, confusion, labels, n_samples,
    other, not_in_model, unknown with rejection, settings); with ``return_predictions`` also
    the predicted labels (n,): ``(result, predicted)``.
    """
    predicted, used = predict_dataset(model, dataset, smoothing, dwell_time_s, reject_unknown)
    result = summarise(dataset.labels, predicted, tuple(model.labels), reject_unknown)
    result['settings'] = used
    result['model_id'] = model.model_id
    result['sources'] = list(dataset.paths)
    result['dataset'] = {k: v for k, v in dataset.report.items() if k != 'per_bag'}
    return (result, predicted) if return_predictions else result


def _pct(value) -> str:
    return 'n/a' if value is None else f'{100 * value:.1f}%'


def format_result(result: dict) -> str:
    """The human-readable report: CSR, per-CF table, confusion matrix, other and unknown."""
    lines = [f'CSR {_pct(result["csr"])} ({result["n_correct"]} of {result["n_samples"]} samples'
             f'; smoothing {result["settings"]["smoothing"]})', '',
             f'{"CF":<10} {"samples":>8} {"correct":>8} {"CSR":>7}']
    for cf, r in result['per_cf'].items():
        lines.append(f'{cf:<10} {r["n_samples"]:>8d} {r["n_correct"]:>8d} {_pct(r["csr"]):>7}')
    columns = result['confusion_columns']
    width = max(7, *(len(c) + 1 for c in columns))
    lines += ['', 'confusion matrix (rows: true CF, columns: recognised CF)',
              f'{"":<10}' + ''.join(f'{c:>{width}}' for c in columns)]
    for cf, row in zip(result['labels'], result['confusion']):
        lines.append(f'{cf:<10}' + ''.join(f'{n:>{width}d}' for n in row))
    other = result['other']
    if other['n_samples']:
        how = ', '.join(f'{c} {n}' for c, n in sorted(other['classified_as'].items(),
                                                    key=lambda kv: -kv[1]))
        lines += ['', f"'other' (transition) samples, not in the CSR: {other['n_samples']}, "
                      f'recognised as: {how}']
    for cf, r in result['not_in_model'].items():
        how = ', '.join(f'{c} {n}' for c, n in sorted(r['classified_as'].items(),
                                                    key=lambda kv: -kv[1]))
        lines.append(f"CF '{cf}' is not in the model: {r['n_samples']} samples, not in the CSR, "
                     f'recognised as: {how}')
    if 'unknown' in result:
        u = result['unknown']
        lines.append(f"unknown: {u['n_samples']} of {result['n_samples']} scored samples "
                     f"({_pct(u['fraction'])}), and {u['n_other']} 'other' samples")
    return '\n'.join(lines)


def default_fig5_cf(model, dataset) -> str | None:
    """'2f-2f' (the paper's choice) if the model and data have it, else the most frequent CF."""
    counts = {cf: int(np.count_nonzero(dataset.labels == cf)) for cf in model.labels}
    if counts.get('2f-2f', 0) >= 2:
        return '2f-2f'
    best = max(counts, key=counts.get)
    return best if counts[best] >= 2 else None


def write_plots(directory: Path, model, dataset, predicted: np.ndarray,
                fig5_cf: str | None = None) -> list[Path]:
    """Figure 4 and Figure 5 PNGs into ``directory``; returns their paths."""
    from cf_recognition.cli import plots

    directory.mkdir(parents=True, exist_ok=True)
    time_s = plots.concatenated_time_s(dataset.stamps_ns, dataset.source)
    names = ', '.join(Path(p).name for p in dataset.paths)
    bag_starts = [(float(time_s[dataset.source == s].min()), Path(dataset.paths[s]).name)
                  for s in np.unique(dataset.source)]
    written = [plots.figure4_cf_outputs(
        directory / 'figure4_cf_outputs.png', time_s, dataset.labels, predicted, model.labels,
        title=f'Figure 4: CFs desired (green) and EM-GMM outputs (blue), model '
              f'{model.model_id} on {names}', bag_starts=bag_starts)]
    cf = fig5_cf or default_fig5_cf(model, dataset)
    if cf is not None:
        if cf not in model.labels:
            raise CFRecognitionError(f'--fig5-cf {cf!r} is not a CF of the model: '
                                     f'{", ".join(model.labels)}')
        mask = dataset.labels == cf
        if np.count_nonzero(mask) < 2:
            raise CFRecognitionError(f'--fig5-cf {cf!r}: the evaluated bags hold '
                                     f'{np.count_nonzero(mask)} samples of it; choose another CF')
        X = dataset.subset(mask).features(model.extractor)
        safe = cf.replace('/', '_')
        written.append(plots.figure5_histograms(
            directory / f'figure5_histograms_{safe}.png', X, model.classifier, cf,
            model.extractor.feature_names,
            data_description=f' of {names}'))
    return written


def register_fixture(model, dataset, initial=None, settings=None) -> list[dict]:
    """Online fixture registration over each bag of ``dataset`` in stamp order, as the node
    runs it: the dataset's fixture poses are replaced by the pose in force at each sample (the
    estimate once locked, else the starting pose: ``initial`` or the model's training stand).
    Returns one record per bag (final state, estimate, when it locked)."""
    from cf_recognition.core.registration import LOCKED, FixtureRegistration

    n = len(dataset)
    fp, fq = np.empty((n, 3)), np.empty((n, 4))
    records = []
    for s in np.unique(dataset.source):
        index = np.flatnonzero(dataset.source == s)
        index = index[np.argsort(dataset.stamps_ns[index], kind='stable')]
        reg = FixtureRegistration(model.classifier, model.extractor, initial, settings)
        fp[index], fq[index], states = reg.track(dataset.wrench[index], dataset.position[index],
                                                 dataset.quaternion[index])
        locked = [i for i, st in enumerate(states) if st == LOCKED]
        t = (dataset.stamps_ns[index] - dataset.stamps_ns[index[0]]) / 1e9
        records.append({'bag': dataset.paths[int(s)], 'state': reg.state,
                        'updates': reg.updates, 'estimate': reg.estimate.values,
                        'locked_at_s': float(t[locked[0]]) if locked else None})
    dataset.fixture_position, dataset.fixture_quaternion = fp, fq
    return records


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    from cf_recognition.core.model_io import load_model
    from cf_recognition.io.dataset import load_dataset, summarise_report
    from cf_recognition.io.progress import StderrProgress

    out = out if out is not None else sys.stdout
    model = load_model(args.model)
    if args.reject_unknown and model.classifier.rejection_thresholds_ is None:
        raise CFRecognitionError(f'{args.model} has no rejection thresholds: retrain with '
                                 '--rejection-quantile (e.g. 0.001) to use --reject-unknown')
    if args.fig5_cf is not None and args.fig5_cf not in model.labels:
        raise CFRecognitionError(f'--fig5-cf {args.fig5_cf!r} is not a CF of the model: '
                                 f'{", ".join(model.labels)}')
    inputs = [p for p in (*args.bags, args.model, *(args.labels or [])) if os.path.lexists(p)]
    if args.predictions is not None:
        check_output_file(args.predictions, inputs, '--predictions', kind=is_predictions_file,
                          kind_name='a predictions file (stamp_ns,true,predicted)')
    if args.plots is not None:
        writable_directory(args.plots, inputs, '--plots')
    trained_on = model.metadata.get('sources') or []
    # only paths can be compared with the test bags (a hand-edited model may hold anything)
    trained_on = [s for s in trained_on if isinstance(s, str) and '\0' not in s] \
        if isinstance(trained_on, list) else []
    overlaps = overlap_warnings([('training', trained_on), ('test', args.bags)],
                                [('training', 'test')])
    print_warnings(overlaps)
    label_kwargs = resolve_labels(args.labels, len(args.bags))
    progress = StderrProgress() if sys.stderr.isatty() or not args.json else False
    auto = args.fixture_pose == 'auto'
    if auto and model.extractor.pose_frame != 'fixture':
        raise CFRecognitionError(f'--fixture-pose auto: {args.model} takes the pose in the base '
                                 'frame (trained without a fixture pose); nothing to register')
    dataset = load_dataset(args.bags, wrench_topic=args.wrench_topic, pose_topic=args.pose_topic,
                           **pairing_kwargs(args), keep_other=True,
                           progress=progress, vocabulary=vocabulary_of(args),
                           fixture=None if auto else parse_fixture_pose(args.fixture_pose),
                           **label_kwargs)
    registration = register_fixture(model, dataset) if auto else None
    result, predicted = evaluate_model(model, dataset, smoothing=args.smoothing,
                                       dwell_time_s=args.dwell_time_s,
                                       reject_unknown=args.reject_unknown,
                                       return_predictions=True)
    if registration is not None:
        result['fixture_registration'] = registration
    if result['n_samples'] == 0:
        found = sorted(dataset.report.get('per_label', {}))
        raise CFRecognitionError(
            f'no test sample has a label of the model ({", ".join(model.labels)}); the bags '
            f'hold {", ".join(found) if found else "no labels"}: wrong labels or wrong model?')
    if overlaps:
        result['warnings'] = overlaps
    if args.predictions is not None:
        write_predictions(args.predictions, dataset, predicted)
        result['predictions'] = str(args.predictions)
    if args.plots is not None:
        result['plots'] = [str(p) for p in write_plots(args.plots, model, dataset, predicted,
                                                       args.fig5_cf)]
    if args.json:
        print(json.dumps(result), file=out)
    else:
        print(f'model {model.model_id} ({", ".join(model.labels)}) on {len(args.bags)} bag(s): '
              f'{summarise_report(dataset.report)}', file=out)
        print(format_result(result), file=out)
        for r in result.get('fixture_registration', []):
            pose = ', '.join(f'{v:.4f}' for v in r['estimate'])
            lock = 'never locked' if r['locked_at_s'] is None else \
                f"locked {r['locked_at_s']:.1f} s into the recording"
            print(f"fixture registration on {r['bag']}: {r['state']} ({lock}; "
                  f"{r['updates']} updates), estimate {pose}", file=out)
        if args.predictions is not None:
            print(f'wrote {args.predictions}', file=out)
        for path in result.get('plots', []):
            print(f'wrote {path}', file=out)
        print_warnings(overlaps, out)
    return 0

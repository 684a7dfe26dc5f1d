"""``cf-recognition plot-run BAG --out fig2.png``: one recording drawn like the paper's Figure 2.

Four panels over time: (a) forces (N) and (b) torques (N m) of ``/fri/wrench`` in the tool
frame, (c) the tool position (cm, relative to the first sample) and (d) its orientation (deg:
the rotation vector of R_ref^T R, R_ref = the recording's mean orientation, continuous through
any roll), with the ground-truth CF of ``/sim/contact_formation`` as coloured bands behind.
When the bag has the simulator's ground truth ``/sim/true_wrench``, panels (a) and (b) draw it
dashed over the estimate, and a fifth panel (e) shows the estimation error |F_hat - F_true| (N)
and |T_hat - T_true| (N m, right axis), paired by log time. The bag is read with rosbags.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from cf_recognition.errors import CFRecognitionError, DatasetError
from cf_recognition.io.bagio import LABEL_TOPIC, POSE_TOPIC, TRUE_WRENCH_TOPIC, WRENCH_TOPIC
from cf_recognition.io.bagread import open_bag
from cf_recognition.io.outputs import (
    PNG_MAGIC,
    check_name_length,
    check_output_file,
    save_figure,
    starts_with,
)

HELP = "plot a recording's wrench, pose and ground-truth CFs like the paper's Figure 2 (PNG)"


def read_run(path: str | Path, wrench_topic: str = WRENCH_TOPIC, pose_topic: str = POSE_TOPIC,
             label_topic: str = LABEL_TOPIC, true_topic: str = TRUE_WRENCH_TOPIC
             ) -> dict[str, np.ndarray]:
    """Arrays of one bag: wrench_t (n,) s, wrench (n, 6), pose_t (m,), position (m, 3),
    quaternion (m, 4) x y z w, label_t (k,), labels (k,) str, true_t (j,), true_wrench (j, 6)
    (empty without a true-wrench topic); times from the first message."""
    path = Path(path)
    rows: dict[str, list] = {'w': [], 'p': [], 'l': [], 't': []}
    with open_bag(path) as reader:
        wanted = [c for c in reader.connections
                  if c.topic in (wrench_topic, pose_topic, label_topic, true_topic)]
        for conn, log_ns, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic in (wrench_topic, true_topic):
                f, t = msg.wrench.force, msg.wrench.torque
                rows['w' if conn.topic == wrench_topic else 't'].append(
                    (log_ns, f.x, f.y, f.z, t.x, t.y, t.z))
            elif conn.topic == pose_topic:
                p, o = msg.pose.position, msg.pose.orientation
                rows['p'].append((log_ns, p.x, p.y, p.z, o.x, o.y, o.z, o.w))
            else:
                rows['l'].append((log_ns, msg.data))
    if not rows['w'] or not rows['p']:
        raise DatasetError(f'{path} has no {wrench_topic} or no {pose_topic} messages: '
                           'nothing to plot')
    w, p = np.array(rows['w']), np.array(rows['p'])
    true = np.array(rows['t']).reshape(-1, 7)
    t0 = min(w[0, 0], p[0, 0])
    return {
        'wrench_t': (w[:, 0] - t0) * 1e-9, 'wrench': w[:, 1:],
        'pose_t': (p[:, 0] - t0) * 1e-9, 'position': p[:, 1:4], 'quaternion': p[:, 4:],
        'label_t': np.array([(t - t0) * 1e-9 for t, _ in rows['l']]),
        'labels': np.array([lab for _, lab in rows['l']], dtype=str),
        'true_t': (true[:, 0] - t0) * 1e-9, 'true_wrench': true[:, 1:],
    }


def wrench_error(run: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Times (n,) s and errors (n, 6) estimate - truth of the samples that have both, paired
    by log time (empty arrays without a true wrench)."""
    common, i, j = np.intersect1d(np.round(run['wrench_t'] * 1e6).astype(np.int64),
                                  np.round(run['true_t'] * 1e6).astype(np.int64),
                                  return_indices=True)
    return run['wrench_t'][i], run['wrench'][i] - run['true_wrench'][j]


def label_runs(times_s: np.ndarray, labels: np.ndarray, end_s: float) -> list[tuple]:
    """Consecutive runs (label, start_s, end_s) of a zero-order-held label stream."""
    runs = []
    for i, label in enumerate(labels):
        if runs and runs[-1][0] == label:
            continue
        if runs:
            runs[-1][2] = times_s[i]
        runs.append([label, times_s[i], end_s])
    return [tuple(r) for r in runs]


def relative_orientation_deg(quaternion_xyzw: np.ndarray) -> np.ndarray:
    """Rotation vectors (n, 3) in degrees of R_ref^T R, R_ref = mean orientation."""
    from scipy.spatial.transform import Rotation
    rot = Rotation.from_quat(quaternion_xyzw)
    return np.degrees((rot.mean().inv() * rot).as_rotvec())


def plot_run(path: str | Path, out: str | Path, title: str | None = None) -> Path:
    """Draw the bag at ``path`` into the PNG ``out``; returns ``out``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    run = read_run(path)
    end_s = float(max(run['wrench_t'][-1], run['pose_t'][-1]))
    runs = label_runs(run['label_t'], run['labels'], end_s)
    order = list(dict.fromkeys(label for label, _, _ in runs))
    from cf_recognition.cli.plots import band_colours, draw_signal_panel
    colours = band_colours(order)

    has_truth = run['true_t'].size > 0
    fig, axes = plt.subplots(5 if has_truth else 4, 1, figsize=(13, 11.5 if has_truth else 9.5),
                             sharex=True)
    position_cm = (run['position'] - run['position'][0]) * 100.0
    panels = [
        (run['wrench_t'], run['wrench'][:, :3], '(a) force (N)', ('$F_x$', '$F_y$', '$F_z$')),
        (run['wrench_t'], run['wrench'][:, 3:], '(b) torque (N m)',
         ('$T_x$', '$T_y$', '$T_z$')),
        (run['pose_t'], position_cm, '(c) position - start (cm)', ('$x$', '$y$', '$z$')),
        (run['pose_t'], relative_orientation_deg(run['quaternion']), '(d) orientation (deg)',
         ('$r_x$', '$r_y$', '$r_z$')),
    ]
    for row, (ax, (t, values, ylabel, names)) in enumerate(zip(axes, panels)):
        for label, start, stop in runs:
            ax.axvspan(start, stop, color=colours[label], alpha=0.55, lw=0, zorder=0)
        draw_signal_panel(ax, t, values, ylabel, names)
        if has_truth and row < 2:
            for k in range(3):
                ax.plot(run['true_t'], run['true_wrench'][:, 3 * row + k], lw=0.8, ls='--',
                        color='k', alpha=0.55, zorder=3, label='true' if k == 0 else None)
            ax.legend(loc='upper left', bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)
    if has_truth:
        ax = axes[4]
        t, err = wrench_error(run)
        for label, start, stop in runs:
            ax.axvspan(start, stop, color=colours[label], alpha=0.55, lw=0, zorder=0)
        ax.plot(t, np.linalg.norm(err[:, :3], axis=1), lw=0.7, color='#6a3d9a',
                label=r'$|\hat F - F|$ (N)', zorder=2)
        ax.set_ylabel('(e) estimate error (N)')
        ax.grid(True, lw=0.3, alpha=0.6, zorder=1)
        ax.margins(x=0)
        twin = ax.twinx()
        twin.plot(t, np.linalg.norm(err[:, 3:], axis=1), lw=0.7, color='#b15928',
                  label=r'$|\hat T - T|$ (N m)', zorder=2)
        twin.set_ylabel('(N m)')
        lines = ax.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
        ax.legend(handles=lines, loc='upper left', bbox_to_anchor=(1.04, 1.0), fontsize=8,
                  frameon=False)
    axes[-1].set_xlabel('time (s)')
    # CF names along the top of the first panel, one per held run (>= 1 s)
    top = axes[0]
    for label, start, stop in runs:
        if stop - start >= 1.0:
            top.text((start + stop) / 2, 1.02, label, transform=top.get_xaxis_transform(),
                     ha='center', va='bottom', fontsize=8)
    handles = [Patch(facecolor=colours[lab], edgecolor='0.5', lw=0.5, label=lab)
               for lab in order]
    fig.legend(handles=handles, loc='lower center', ncol=len(handles), fontsize=9,
               title='ground-truth contact formation', title_fontsize=9, frameon=False)
    fig.suptitle(title or f'{Path(path).name}: wrench and pose with ground-truth CFs')
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    out = Path(out)
    try:
        save_figure(fig, out, '--out')
    finally:
        plt.close(fig)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', help='rosbag2 directory (e.g. from `cf-recognition simulate`)')
    parser.add_argument('--out', default='fig2.png', help='PNG to write (default: fig2.png)')
    parser.add_argument('--title', default=None, help='figure title (default: the bag name)')


#: image formats plot-run writes (by the --out suffix)
FIGURE_SUFFIXES = ('.png', '.pdf', '.svg')


def check_figure_path(out: str | Path, bag: str | Path) -> Path:
    """Before reading the bag: ``out`` must name a .png/.pdf/.svg file in an existing,
    writable folder, outside the bag."""
    out = Path(out)
    if out.is_dir():
        raise CFRecognitionError(f'--out {out} is a directory: name a file in it, e.g. '
                                 f'{out / "fig2.png"}')
    check_name_length(out, '--out')
    if out.suffix.lower() not in FIGURE_SUFFIXES:
        raise CFRecognitionError(f'--out {out}: the figure is written as '
                                 f'{"/".join(s[1:] for s in FIGURE_SUFFIXES)}: name a file '
                                 f'ending in one of {", ".join(FIGURE_SUFFIXES)}')
    folder = out.parent if str(out.parent) else Path('.')
    if not folder.is_dir():
        raise CFRecognitionError(f'--out {out}: the folder {folder} does not exist: create it '
                                 'first')
    if not os.access(folder, os.W_OK):
        raise CFRecognitionError(f'--out {out}: the folder {folder} is not writable')
    check_output_file(out, [bag], '--out', kind=_figure_kind(out),
                      kind_name=f'a {out.suffix.lower()[1:]} figure')
    return out


def _figure_kind(out: Path):
    """What an existing figure file of ``out``'s format starts with (the file it may replace)."""
    prefix = {'.png': PNG_MAGIC, '.pdf': b'%PDF', '.svg': b'<?xml'}[out.suffix.lower()]
    return starts_with(prefix)


def run(args: argparse.Namespace) -> int:
    check_figure_path(args.out, args.bag)
    out = plot_run(args.bag, args.out, args.title)
    print(f'wrote {out}')
    return 0

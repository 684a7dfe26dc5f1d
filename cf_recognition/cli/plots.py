"""The paper's Figure 4 and Figure 5 as PNG files (matplotlib, Agg backend, no display needed).

- Figure 4: per CF, the desired output (1 while the ground truth is that CF, green) and the
  model's output (1 while the model names that CF, blue) over time.
- Figure 5: per signal, the histogram of one CF's samples with the fitted mixture's marginal
  density of that signal (the paper shows CF 2f-2f).
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cf_recognition.core.features import FEATURE_BLOCKS  # noqa: E402
from cf_recognition.core.visits import visits  # noqa: E402
from cf_recognition.io.outputs import save_figure  # noqa: E402

#: axis labels of the 12 features, in FEATURE_NAMES order
SIGNAL_LABELS = {
    'fx_n': '$f_x$ (N)', 'fy_n': '$f_y$ (N)', 'fz_n': '$f_z$ (N)',
    'tx_nm': r'$\tau_x$ (N m)', 'ty_nm': r'$\tau_y$ (N m)', 'tz_nm': r'$\tau_z$ (N m)',
    'x_m': '$x$ (m)', 'y_m': '$y$ (m)', 'z_m': '$z$ (m)',
    'rx_deg': r'$\Psi_x$ (deg)', 'ry_deg': r'$\Psi_y$ (deg)', 'rz_deg': r'$\Psi_z$ (deg)',
}


def concatenated_time_s(stamps_ns: np.ndarray, source: np.ndarray,
                        gap_s: float = 1.0) -> np.ndarray:
    """Time axis (n,) in s: each bag from its first sample, bags one after another with a gap."""
    t = np.zeros(stamps_ns.shape[0])
    offset = 0.0
    for s in np.unique(source):
        mask = source == s
        local = (stamps_ns[mask] - stamps_ns[mask].min()) / 1e9
        t[mask] = local + offset
        offset += local.max() + gap_s
    return t


def panel_order(truth: np.ndarray, labels: Sequence[str]) -> list[str]:
    """CFs in the order they first occur in ``truth`` (time order), then the rest of ``labels``.

    For the paper's task A that is its own order (fs, v-f, e-f, ...), with no list in the code.
    """
    labels = list(labels)
    _, first = np.unique(truth, return_index=True)
    seen = [str(truth[i]) for i in np.sort(first)]
    return [cf for cf in seen if cf in labels] + [cf for cf in labels if cf not in seen]


def figure4_cf_outputs(path: str | Path, time_s: np.ndarray, truth: np.ndarray,
                       predicted: np.ndarray, labels: Sequence[str], title: str = '',
                       bag_starts: Sequence[tuple[float, str]] = ()) -> Path:
    """Figure 4: one panel per CF, desired (green) vs model output (blue), 0/1 over time.

    time_s, truth, predicted : (n,). Samples whose truth is none of ``labels`` (e.g. 'other'
    transitions) have desired 0 everywhere and are shaded grey. ``bag_starts`` (time, name)
    pairs mark where each recording begins when several are drawn one after another.
    """
    order = np.argsort(time_s, kind='stable')
    t, truth, predicted = time_s[order], truth[order], predicted[order]
    known = np.isin(truth, list(labels))
    labels = panel_order(truth, labels)
    n = len(labels)
    fig, axes = plt.subplots(n, 1, figsize=(10, 1.25 * n + 1.0), sharex=True, squeeze=False)
    for k, (ax, cf) in enumerate(zip(axes[:, 0], labels)):
        desired = (truth == cf).astype(float)
        output = (predicted == cf).astype(float)
        if not known.all():
            ax.fill_between(t, 0, 1.1, where=~known, step='post', color='0.88', linewidth=0,
                            label='not a model CF (e.g. other)' if k == 0 else None)
        ax.step(t, desired, where='post', color='tab:green', linewidth=2.2, label='desired')
        ax.step(t, output * 0.92, where='post', color='tab:blue', linewidth=1.0,
                label='EM-GMM output')
        for start_s, _ in bag_starts[1:]:
            ax.axvline(start_s, color='0.4', linestyle=':', linewidth=0.8)
        in_cf = truth == cf
        csr = f'{100 * np.mean(predicted[in_cf] == cf):.1f}%' if in_cf.any() else 'n/a'
        ax.set_ylim(-0.1, 1.15)
        ax.set_yticks([0, 1])
        ax.set_ylabel(f'({chr(ord("a") + k)}) {cf}', rotation=0, ha='right', va='center')
        ax.text(1.0, 0.5, f' CSR {csr}', transform=ax.transAxes, va='center', fontsize=8)
    axes[0, 0].legend(loc='lower left', bbox_to_anchor=(0.0, 1.02), ncol=3, fontsize=8,
                      frameon=False)
    axes[-1, 0].set_xlabel('time (s)' + ('' if len(bag_starts) < 2 else ', recordings one '
                           'after another: ' + ', '.join(f'{name} at {t:.0f} s'
                                                         for t, name in bag_starts)))
    fig.suptitle(title or 'Figure 4: CFs desired (green) and EM-GMM model outputs (blue)',
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    try:
        save_figure(fig, path, 'the figure')
    finally:
        plt.close(fig)
    return path


def marginal_components(classifier, cf_index: int, feature_index: int):
    """The 1-D mixture of CF ``cf_index`` on one raw feature: (weights, means, sds), each (k,).

    A joint mixture's marginal of feature j is the mixture of the components' normals
    N(mu_kj, Sigma_kjj); for 'per_signal' it is that signal's own 1-D mixture. Mixtures live in
    standardised units z = (x - mean) / scale; means and sds are returned in raw units.
    """
    if classifier.structure == 'joint':
        mix = classifier.mixtures_[cf_index]
        mu = mix.means_[:, feature_index]
        cov = np.asarray(mix.covariances_)
        j = feature_index
        var = {'full': lambda: cov[:, j, j],
               'tied': lambda: np.full(mix.n_components, cov[j, j]),  # one (d, d) for all
               'diag': lambda: cov[:, j],
               'spherical': lambda: cov}[mix.covariance_type]()  # one variance per component
    else:
        mix = classifier.mixtures_[cf_index][feature_index]
        mu = mix.means_[:, 0]
        var = np.asarray(mix.covariances_).reshape(mix.n_components)
    mean = classifier.feature_mean_[feature_index]
    scale = classifier.feature_scale_[feature_index]
    return np.asarray(mix.weights_), mean + scale * mu, scale * np.sqrt(var)


def mixture_marginal_density(classifier, cf_index: int, feature_index: int,
                             x: np.ndarray) -> np.ndarray:
    """Density (n,) at raw values x (n,) of CF ``cf_index``'s mixture on one feature."""
    w, mu, sd = marginal_components(classifier, cf_index, feature_index)
    x = np.asarray(x, dtype=np.float64)[:, None]
    return (w * np.exp(-0.5 * ((x - mu) / sd) ** 2) / (np.sqrt(2 * np.pi) * sd)).sum(axis=1)


def mixture_marginal_range(classifier, cf_index: int, feature_index: int,
                           n_sd: float = 3.0) -> tuple[float, float]:
    """Raw-unit range (lo, hi): mean +- n_sd sd of every component of weight above 0.01."""
    w, mu, sd = marginal_components(classifier, cf_index, feature_index)
    keep = w > 0.01
    return float(np.min(mu[keep] - n_sd * sd[keep])), float(np.max(mu[keep] + n_sd * sd[keep]))


def figure5_histograms(path: str | Path, features: np.ndarray, classifier, cf: str,
                       feature_names: Sequence[str], bins: int = 40,
                       data_description: str = '') -> Path:
    """Figure 5: per signal, a density histogram of one CF's samples and the mixture's marginal.

    features : (n, 12) raw features of the CF's samples; classifier : fitted CFClassifier.
    """
    cf_index = list(classifier.labels_).index(cf)
    d = len(feature_names)
    cols = 3
    rows = int(np.ceil(d / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(11, 2.3 * rows + 0.8), squeeze=False)
    for j, name in enumerate(feature_names):
        ax = axes[j // cols, j % cols]
        values = features[:, j]
        # Bins between the 0.005 and 0.995 quantiles of the samples (a stray sample must not
        # squash them), the density over that and the mixture's own central range (they
        # differ when the model was fitted on another run).
        lo, hi = np.quantile(values, [0.005, 0.995])
        if not hi > lo:
            lo, hi = lo - 0.5, hi + 0.5
        m_lo, m_hi = mixture_marginal_range(classifier, cf_index, j)
        pad = 0.05 * (hi - lo)
        x = np.linspace(min(lo - pad, m_lo), max(hi + pad, m_hi), 600)
        ax.hist(values, bins=bins, range=(lo, hi), density=True, color='0.7',
                edgecolor='0.5', linewidth=0.3, label='samples')
        ax.plot(x, mixture_marginal_density(classifier, cf_index, j, x), color='tab:red',
                linewidth=1.4, label='mixture fitted on the training data (marginal)')
        ax.set_xlabel(f'({chr(ord("a") + j)}) {SIGNAL_LABELS.get(name, name)}', fontsize=9)
        ax.tick_params(labelsize=7)
        ax.ticklabel_format(axis='x', style='sci', scilimits=(-3, 4), useOffset=False)
    for j in range(d, rows * cols):
        axes[j // cols, j % cols].axis('off')
    axes[0, 0].legend(fontsize=7, frameon=False)
    fig.suptitle(f'Figure 5: histograms of the {cf} CF ({features.shape[0]} samples'
                 f'{data_description}) and the fitted mixture\'s marginal density',
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    try:
        save_figure(fig, path, 'the figure')
    finally:
        plt.close(fig)
    return path


#: band colours of the simulator's CFs in the Figure-2-style plots; other names cycle below
CF_BAND_COLOURS = {
    'fs': '#ffffff', 'v-f': '#fdd49e', 'e-f': '#fc8d59', 'f-f': '#9ecae1', 'ef-2f': '#c7e9c0',
    '2f-2f': '#4292c6', '3f-3f': '#31a354', 'other': '#bdbdbd',
}
_EXTRA_BAND_COLOURS = ('#fbb4ae', '#decbe4', '#fed9a6', '#e5d8bd', '#fddaec', '#b3cde3')


def band_colours(names: Sequence[str]) -> dict[str, str]:
    """A band colour per CF name: the simulator's CFs their own, any other the next spare."""
    extra = iter(_EXTRA_BAND_COLOURS * (len(names) // len(_EXTRA_BAND_COLOURS) + 1))
    return {cf: CF_BAND_COLOURS.get(cf) or next(extra) for cf in names}


#: line colours of a signal's three components (x, y, z) in the Figure-2-style panels
SIGNAL_LINE_COLOURS = ('#d62728', '#2ca02c', '#1f77b4')


def draw_signal_panel(ax, time_s: np.ndarray, values: np.ndarray, ylabel: str,
                      names: Sequence[str]) -> None:
    """One Figure 2 panel: the three columns of ``values`` (n, 3) over ``time_s`` (n,)."""
    for k in range(3):
        ax.plot(time_s, values[:, k], lw=0.7, color=SIGNAL_LINE_COLOURS[k], label=names[k],
                zorder=2)
    ax.set_ylabel(ylabel)
    ax.grid(True, lw=0.3, alpha=0.6, zorder=1)
    ax.legend(loc='upper left', bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)
    ax.margins(x=0)


def figure2_segmentation(path: str | Path, time_s: np.ndarray, features: np.ndarray,
                         segments: Sequence[tuple[float, float, str]],
                         boundary_confidence: Sequence[float] = (),
                         truth: np.ndarray | None = None, title: str = '') -> Path:
    """Figure 2 of the paper with a proposed segmentation: signals over coloured CF bands.

    time_s : (n,) s from the bag start; features : (n, 12) raw features (force N, torque N m,
    position m, orientation deg); segments : (start_s, end_s, cf) in time order, drawn as bands
    with their CF on top; boundary_confidence : (len(segments) - 1,) printed at each boundary;
    truth : (n,) str, drawn as a strip of ground-truth colours under the bands when given.
    """
    from matplotlib.patches import Patch

    order = list(dict.fromkeys([cf for _, _, cf in segments] +
                               ([] if truth is None else [str(v) for v in np.unique(truth)])))
    colours = band_colours(order)
    block = {name: features[:, list(columns)] for name, columns in FEATURE_BLOCKS.items()}
    position_cm = (block['position'] - block['position'][0]) * 100.0
    panels = [(block['force'], '(a) force (N)', ('$F_x$', '$F_y$', '$F_z$')),
              (block['torque'], '(b) torque (N m)', ('$T_x$', '$T_y$', '$T_z$')),
              (position_cm, '(c) position - start (cm)', ('$x$', '$y$', '$z$')),
              (block['orientation'], '(d) orientation (deg)', ('$r_x$', '$r_y$', '$r_z$'))]
    fig, axes = plt.subplots(4, 1, figsize=(13, 9.5), sharex=True)
    truth_runs = []
    if truth is not None:
        starts, ends = visits(truth)
        truth_runs = [(time_s[s], time_s[e - 1], str(truth[s])) for s, e in zip(starts, ends)]
    for ax, (values, ylabel, names) in zip(axes, panels):
        for start, stop, cf in segments:
            ax.axvspan(start, stop, color=colours[cf], alpha=0.55, lw=0, zorder=0)
        for start, stop, cf in truth_runs:
            ax.axvspan(start, stop, ymin=0.0, ymax=0.05, color=colours[cf], lw=0, zorder=3)
        for start, _, _ in segments[1:]:
            ax.axvline(start, color='0.25', lw=0.6, ls='--', zorder=1)
        draw_signal_panel(ax, time_s, values, ylabel, names)
    top = axes[0]
    for start, stop, cf in segments:
        top.text((start + stop) / 2, 1.02, cf, transform=top.get_xaxis_transform(),
                 ha='center', va='bottom', fontsize=8)
    bottom = axes[-1]
    for (start, _, _), conf in zip(segments[1:], boundary_confidence):
        bottom.text(start, -0.09, f'{conf:.2f}', transform=bottom.get_xaxis_transform(),
                    ha='center', va='top', fontsize=7, color='0.25' if conf >= 0.5 else 'red')
    bottom.set_xlabel('time from the bag start (s); small numbers under the plot: boundary '
                      'confidence', labelpad=14)
    handles = [Patch(facecolor=colours[cf], edgecolor='0.5', lw=0.5, label=cf) for cf in order]
    fig.legend(handles=handles, loc='lower center', ncol=len(handles), fontsize=9,
               title='proposed CF bands' + ('' if truth is None else
                                            '; bottom strip of each panel: ground truth'),
               title_fontsize=9, frameon=False)
    fig.suptitle(title or 'proposed segmentation over wrench and pose', fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    path = Path(path)
    try:
        save_figure(fig, path, 'the figure')
    finally:
        plt.close(fig)
    return path

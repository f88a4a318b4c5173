"""PNG figures for bag analysis (no ROS import; no display needed).

Figures in the manner of the paper: modal displacements q_i(t) of every
controller in one figure per disturbance, one subplot per mode (Figs. 4, 6);
actuator voltages likewise, one subplot per actuator (Figs. 5, 7); the
deflection frequency response |G(x, jw)| of Eq. 37 at a chosen x; the first
mode shapes with the patch positions.

matplotlib's object API (Figure + Agg canvas) is used instead of pyplot, so no
backend is selected globally and nothing depends on a display.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

CONTROLLER_LABELS = {'off': 'open loop (off)', 'pd': 'PD', 'psmc_aac': 'PSMC+AAC'}
CONTROLLER_ORDER = ('off', 'pd', 'psmc_aac')
_LINESTYLES = ('-', (0, (5, 3)), (0, (1, 2)), (0, (6, 2, 1, 2)))


def controller_label(name: str) -> str:
    # a switched run is labelled 'pd -> psmc_aac' by the analysis
    return ' -> '.join(CONTROLLER_LABELS.get(c, c) for c in str(name).split(' -> '))


def _sorted_series(series: Sequence[dict]) -> list[dict]:
    order = {c: i for i, c in enumerate(CONTROLLER_ORDER)}
    return sorted(series, key=lambda s: (order.get(s['controller'], len(order)), s['controller'],
                                         s.get('bag', '')))


def _save(fig: Figure, path: str) -> str:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


def time_series_figure(series: Sequence[dict], key: str, path: str, title: str,
                       ylabel: str, column_name: str) -> str:
    """One subplot per column of ``s[key]`` (K, n), one line per series, shared time axis.

    Each series is a dict with ``t`` (K,), ``key`` (K, n), ``controller`` and
    optionally ``bag`` and ``truncated``.
    """
    series = _sorted_series(series)
    n = max(np.asarray(s[key]).reshape(len(s['t']), -1).shape[1] for s in series)
    fig = Figure(figsize=(8.0, 2.4 * n + 0.8), layout='constrained')
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    for j, s in enumerate(series):
        y = np.asarray(s[key]).reshape(len(s['t']), -1)
        label = (s.get('label') or controller_label(s['controller'])) + \
            (' (truncated)' if s.get('truncated') else '')
        # Distinct dashes, so a curve drawn exactly over another (PD and an unsaturated
        # PSMC+AAC) still shows.
        style = _LINESTYLES[j % len(_LINESTYLES)]
        for i in range(y.shape[1]):
            axes[i].plot(s['t'], y[:, i], linewidth=0.9 if j == 0 else 1.3, linestyle=style,
                         label=label)
    for i, ax in enumerate(axes):
        ax.set_ylabel(ylabel.format(i=i + 1))
        ax.set_title(f'{column_name} {i + 1}', fontsize='medium')
        ax.grid(True, alpha=0.3)
        ax.ticklabel_format(axis='y', style='sci', scilimits=(-3, 3))
    axes[0].legend(loc='upper right', fontsize='small')
    axes[-1].set_xlabel('time (s)')
    fig.suptitle(title)
    return _save(fig, path)


def modal_displacement_figure(series, path: str, disturbance: str, q_unit: str) -> str:
    return time_series_figure(series, 'q', path,
                              f'Modal displacement response, disturbance: {disturbance}',
                              'q_{i} (' + q_unit + ')', 'mode')


def actuator_voltage_figure(series, path: str, disturbance: str) -> str:
    return time_series_figure(series, 'v_a', path,
                              f'Control input voltages, disturbance: {disturbance}',
                              'v_a{i} (V)', 'actuator')


def frequency_response_figure(model, x: float, path: str, f_min: float | None = None,
                              f_max: float | None = None, points: int = 4000) -> str:
    """|G(x, jw)| (Eq. 37, model.frf_deflection) per actuator, in m/V, log-log."""
    f_n = model.frequencies_hz
    f_min = f_min or max(f_n[0] / 10.0, 1e-3)
    f_max = f_max or f_n[-1] * 3.0
    # Lightly damped peaks are narrower than any grid: include each resonance exactly.
    f = np.unique(np.concatenate([np.geomspace(f_min, f_max, points), f_n[(f_n >= f_min) & (f_n <= f_max)]]))
    G = model.frf_deflection(x, 2.0 * np.pi * f)
    fig = Figure(figsize=(8.0, 4.5), layout='constrained')
    ax = fig.subplots()
    for a in range(G.shape[1]):
        ax.loglog(f, np.abs(G[:, a]), linewidth=1.0, label=f'actuator {a + 1}')
    for i, fi in enumerate(f_n):
        ax.axvline(fi, color='0.6', linewidth=0.6, linestyle=':')
        ax.annotate(f'f{i + 1} = {fi:.3g} Hz', (fi, 1.0), xycoords=('data', 'axes fraction'),
                    xytext=(3, -12), textcoords='offset points', fontsize='small', color='0.35')
    ax.set_xlabel('frequency (Hz)')
    ax.set_ylabel('|G(x, jω)| (m/V)')
    ax.set_title(f'Deflection frequency response at x = {x:.4g} m '
                 f'({x / model.length:.3g} L), {model.n_modes} modes')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize='small')
    return _save(fig, path)


def mode_shapes_figure(model, path: str, n_shapes: int | None = None) -> str:
    """phi_i(x) over the beam with the piezo patches shaded."""
    n = min(model.n_modes, n_shapes or 4)
    x = np.linspace(0.0, model.length, 400)
    phi = model.mode_shape(x)
    unit = 'kg^-1/2' if model.mass_normalized else '-'
    fig = Figure(figsize=(8.0, 4.0), layout='constrained')
    ax = fig.subplots()
    for i in range(n):
        ax.plot(x, phi[i], linewidth=1.2, label=f'mode {i + 1} ({model.frequencies_hz[i]:.3g} Hz)')
    for j, patch in enumerate(model.patches):
        ax.axvspan(patch.x1, patch.x2, color='C7', alpha=0.15,
                   label='piezo patches' if j == 0 else None)
    ax.axhline(0.0, color='0.5', linewidth=0.6)
    ax.set_xlabel('x (m)')
    ax.set_ylabel(f'φ_i(x) ({unit})')
    ax.set_title(f'First mode shapes ({model.bc.replace("_", " ")})')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize='small')
    return _save(fig, path)

"""PNG figures for bag analysis and comparison (no ROS import; no display needed).

Figures in the manner of the paper: modal displacements q_i(t) of every
controller in one figure per disturbance, one subplot per mode (Figs. 4, 6);
actuator voltages likewise, one subplot per actuator (Figs. 5, 7); and what a
control engineer reads besides: the deflection w(x, t) in um at chosen points
next to the modal coordinates, the sensor voltages, power spectral densities
of deflection and actuator voltage, the open-loop deflection frequency
response |G(x, jw)| of Eq. 37 (actuator to deflection), the closed-loop
response from the disturbance to the deflection (magnitude and phase, per
controller, sampled loop), and the first mode shapes with the patches.

Every label is kept clear of the curves: legends sit outside the axes (below
them), resonance labels on a top axis of their own, switch marks' labels
above the plotting area, notes in the legend's title. Timed parameter changes
(a run's ``events``) are drawn on every time plot as a dotted vertical line in
the run's colour with a short ``name=value`` label.

Each series is a dict: ``t`` (K,), the arrays the figure plots, ``label`` (or
``controller``, from which a label is made), optionally ``style`` (a line
style), ``color``, ``truncated``, ``events``.

matplotlib's object API (Figure + Agg canvas) is used instead of pyplot, so no
backend is selected globally and nothing depends on a display.
"""
from __future__ import annotations

import math
import textwrap
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter, NullLocator

CONTROLLER_LABELS = {'off': 'open loop (off)', 'pd': 'PD', 'psmc_aac': 'PSMC+AAC'}
CONTROLLER_ORDER = ('off', 'pd', 'psmc_aac')
# Distinct line styles, one per run of a figure (colour and dash both change), so a curve
# drawn exactly over another (PD and an unsaturated PSMC+AAC, a sweep's neighbours) still
# shows. No ':' among them: dotted lines mark parameter switches and resonances.
STYLES = ('-', (0, (5, 3)), (0, (1, 2)), (0, (6, 2, 1, 2)), '-.', (0, (5, 1, 1, 1)))


def controller_label(name: str) -> str:
    # a switched run is labelled 'pd -> psmc_aac' by the analysis
    return ' -> '.join(CONTROLLER_LABELS.get(c, c) for c in str(name).split(' -> '))


def _sorted_series(series: Sequence[dict]) -> list[dict]:
    order = {c: i for i, c in enumerate(CONTROLLER_ORDER)}
    return sorted(series, key=lambda s: (order.get(s.get('controller', ''), len(order)),
                                         s.get('controller', ''), s.get('bag', '')))


def _label(s: dict) -> str:
    label = s.get('label') or controller_label(s.get('controller', ''))
    return label + (' (truncated)' if s.get('truncated') else '')


def _line_kw(s: dict, i: int) -> dict:
    # the later, dashed lines a little wider, so the solid first one shows between the dashes
    return {'linewidth': 0.9 if i == 0 else 1.3, 'color': s.get('color', f'C{i % 10}'),
            'linestyle': s.get('style', STYLES[i % len(STYLES)])}


def _save(fig: Figure, path: str) -> str:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


def _legend(fig: Figure, axes, title: str | None = None, where: str = 'outside lower center'):
    """One legend for the figure, outside every axes (constrained layout makes room)."""
    handles, labels = [], []
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if not handles:
        return None
    # Long labels (a comparison's differences, a loop's gains) one per row, so none is cut off.
    longest = max(len(lab) for lab in labels)
    ncols = 1 if longest > 45 else min(len(labels), 3 if longest > 25 else 4)
    return fig.legend(handles, labels, loc=where, ncols=ncols, fontsize='small',
                      title=title, title_fontsize='small', frameon=False)


def _wrap(lines: Sequence[str], width: int = 110) -> str:
    return '\n'.join(textwrap.fill(line, width) for line in lines)


def event_label(event: dict) -> str:
    """'name=value' of a timed parameter change (lists compact, floats short)."""
    value = event.get('value')
    if isinstance(value, float):
        text = f'{value:.4g}'
    elif isinstance(value, (list, tuple)):
        text = '[' + ','.join(f'{v:.4g}' if isinstance(v, float) else str(v) for v in value) + ']'
    elif isinstance(value, bool):
        text = 'true' if value else 'false'
    else:
        text = str(value)
    return f'{event.get("name", "?")}={text}'


def _mark_events(fig: Figure, axes_columns, series: Sequence[dict]) -> None:
    """Dotted vertical lines on every axes; the labels above the top axes of each column, in as
    many rows as needed so that no label meets another (widths measured), and that axes'
    title raised above them: no label lies on a curve, a title or another label."""
    marks = []
    for i, s in enumerate(series):
        for ev in s.get('events') or ():
            try:
                t = float(ev['t'])
            except (KeyError, TypeError, ValueError):
                continue
            marks.append((t, event_label(ev), s.get('color', f'C{i % 10}')))
    if not marks:
        return
    marks.sort(key=lambda m: m[0])
    FigureCanvasAgg(fig)
    fig.draw_without_rendering()   # the final layout: positions and the y offset texts are set
    renderer = fig.canvas.get_renderer()
    row_px = 11
    for column in axes_columns:
        for ax in column:
            for t, _, color in marks:
                ax.axvline(t, color=color, linewidth=0.8, linestyle=':', alpha=0.9)
        top = column[0]
        texts, ends = [], []     # ends[row]: right edge (px) of the last label in that row
        offset = top.yaxis.get_offset_text()   # '1e-4' above the axes' top left corner
        if offset.get_text():
            ends.append(offset.get_window_extent(renderer).x1)
        for t, text, color in marks:
            ann = top.annotate(text, (t, 1.0), xycoords=('data', 'axes fraction'),
                               xytext=(2, 3), textcoords='offset points', fontsize='x-small',
                               color=color, annotation_clip=False, va='bottom')
            box = ann.get_window_extent(renderer)
            row = next((r for r, end in enumerate(ends) if box.x0 > end + 4), len(ends))
            if row == len(ends):
                ends.append(box.x1)
            else:
                ends[row] = box.x1
            ann.xyann = (2, 3 + row_px * row)
            texts.append(ann)
        top.set_title(top.get_title(), fontsize='medium', pad=8 + row_px * len(ends))


def panels_figure(series: Sequence[dict], columns: Sequence[dict], path: str, title: str,
                  sort: bool = True) -> str:
    """Columns of subplots over a shared time axis, one line per series in each.

    ``columns``: [{'key': array key in the series ((K, n) arrays), 'ylabel': '... {i} ...',
    'title': '... {i}' or a list of per-row titles, 'scale': factor}]. Series without the key
    (or with None) are left out of that column.
    """
    series = _sorted_series(series) if sort else list(series)
    sizes = []
    for col in columns:
        n = 0
        for s in series:
            y = s.get(col['key'])
            if y is not None:
                n = max(n, np.asarray(y).reshape(len(s['t']), -1).shape[1])
        sizes.append(n)
    rows = max(sizes) if sizes else 0
    if rows == 0:
        raise ValueError(f'nothing to plot in {path}')
    fig = Figure(figsize=(8.0 * (0.6 + 0.4 * len(columns)) if len(columns) > 1 else 8.0,
                          2.4 * rows + 1.2), layout='constrained')
    grid = fig.subplots(rows, len(columns), sharex=True, squeeze=False)
    used = []
    for c, col in enumerate(columns):
        for j, s in enumerate(series):
            y = s.get(col['key'])
            if y is None:
                continue
            y = np.asarray(y, dtype=float).reshape(len(s['t']), -1) * col.get('scale', 1.0)
            for i in range(y.shape[1]):
                grid[i, c].plot(s['t'], y[:, i], label=_label(s), **_line_kw(s, j))
        titles = col.get('title')
        for i in range(rows):
            ax = grid[i, c]
            if i >= sizes[c]:
                ax.set_visible(False)
                continue
            ax.set_ylabel(col['ylabel'].format(i=i + 1))
            name = titles[i] if isinstance(titles, (list, tuple)) else str(titles).format(i=i + 1)
            ax.set_title(name, fontsize='medium')
            ax.grid(True, alpha=0.3)
            ax.ticklabel_format(axis='y', style='sci', scilimits=(-3, 4))
        grid[sizes[c] - 1, c].set_xlabel('time (s)')
        grid[sizes[c] - 1, c].xaxis.set_tick_params(labelbottom=True)
        used.append([grid[i, c] for i in range(sizes[c])])
    fig.suptitle(title)
    _mark_events(fig, used, series)
    _legend(fig, grid)
    return _save(fig, path)


def time_series_figure(series: Sequence[dict], key: str, path: str, title: str,
                       ylabel: str, column_name: str) -> str:
    """One subplot per column of ``s[key]`` (K, n), one line per series, shared time axis."""
    return panels_figure(series, [{'key': key, 'ylabel': ylabel, 'title': column_name + ' {i}'}],
                         path, title)


def modal_displacement_figure(series, path: str, disturbance: str, q_unit: str,
                              title: str | None = None, sort: bool = True) -> str:
    return panels_figure(series, [{'key': 'q', 'ylabel': 'q_{i} (' + q_unit + ')', 'title': 'mode {i}'}],
                         path, title or f'Modal displacement response, disturbance: {disturbance}',
                         sort=sort)


def actuator_voltage_figure(series, path: str, disturbance: str) -> str:
    return time_series_figure(series, 'v_a', path,
                              f'Control input voltages, disturbance: {disturbance}',
                              'v_a{i} (V)', 'actuator')


def sensor_voltage_figure(series, path: str, disturbance: str) -> str:
    return time_series_figure(series, 'v_s', path,
                              f'Sensor voltages, disturbance: {disturbance}',
                              'v_s{i} (V)', 'sensor')


def deflection_figure(series, points: Sequence[float], length: float, path: str,
                      disturbance: str, q_unit: str, title: str | None = None,
                      sort: bool = True) -> str:
    """Modal coordinates q_i(t) (left) next to the deflection w(x_j, t) in um (right);
    series carry ``w`` (K, len(points)) in m."""
    titles = [f'w at x = {x:.4g} m ({x / length:.3g} L)' for x in points]
    return panels_figure(series, [
        {'key': 'q', 'ylabel': 'q_{i} (' + q_unit + ')', 'title': 'mode {i}'},
        {'key': 'w', 'ylabel': 'w (µm)', 'title': titles, 'scale': 1e6},
    ], path, title or f'Deflection and modal coordinates, disturbance: {disturbance}', sort=sort)


def psd_figure(series: Sequence[dict], points: Sequence[float], path: str, disturbance: str,
               sort: bool = True) -> str:
    """Welch PSDs per run: deflection at each point (um^2/Hz) and each actuator voltage (V^2/Hz).
    Series carry ``f`` (F,), ``psd_w`` (F, len(points)) in m^2/Hz or None, ``psd_v`` (F, N_a)."""
    series = _sorted_series(series) if sort else list(series)
    n_w = max((np.asarray(s['psd_w']).shape[1] for s in series if s.get('psd_w') is not None),
              default=0)
    n_v = max((np.asarray(s['psd_v']).shape[1] for s in series if s.get('psd_v') is not None),
              default=0)
    rows = n_w + n_v
    if rows == 0:
        raise ValueError(f'nothing to plot in {path}')
    fig = Figure(figsize=(8.0, 2.2 * rows + 1.2), layout='constrained')
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for j, s in enumerate(series):
        f = np.asarray(s['f'])
        keep = f > 0   # log axis
        for key, offset, scale, n in (('psd_w', 0, 1e12, n_w), ('psd_v', n_w, 1.0, n_v)):
            P = s.get(key)
            if P is None:
                continue
            # A zero spectrum (the open loop's actuator voltage) has no place on a log axis.
            P = np.where(np.asarray(P, dtype=float) > 0, P, np.nan)
            for i in range(P.shape[1]):
                axes[offset + i].semilogy(f[keep], P[keep, i] * scale, label=_label(s),
                                          **_line_kw(s, j))
    for i in range(n_w):
        axes[i].set_ylabel('µm²/Hz')
        axes[i].set_title(f'deflection at x = {points[i]:.4g} m', fontsize='medium')
    for i in range(n_v):
        axes[n_w + i].set_ylabel('V²/Hz')
        axes[n_w + i].set_title(f'actuator voltage v_a{i + 1}', fontsize='medium')
    for ax in axes:
        ax.set_xscale('log')
        ax.grid(True, which='both', alpha=0.3)
    axes[-1].set_xlabel('frequency (Hz)')
    fig.suptitle(f'Power spectral density (Welch), disturbance: {disturbance}')
    _legend(fig, axes)
    return _save(fig, path)


def _resonance_axis(ax, f_n, f_min: float, f_max: float) -> None:
    """The natural frequencies as ticks of a top axis of their own ('f1', 'f2', ...), so
    their labels never meet a curve or the legend; labels closer than 4 % of a decade to the
    previous one are left out."""
    inside = [(i, fi) for i, fi in enumerate(f_n) if f_min <= fi <= f_max]
    for _, fi in inside:
        ax.axvline(fi, color='0.6', linewidth=0.6, linestyle=':')
    top = ax.secondary_xaxis('top')
    ticks, labels, last = [], [], None
    for i, fi in inside:
        if last is not None and np.log10(fi / last) < 0.04:
            continue
        ticks.append(fi)
        labels.append(f'f{i + 1}')
        last = fi
    top.set_xticks(ticks, labels=labels)
    top.xaxis.set_minor_locator(NullLocator())
    top.xaxis.set_minor_formatter(NullFormatter())
    top.tick_params(labelsize='small', colors='0.35')


def frequency_response_figure(model, x: float, path: str, f_min: float | None = None,
                              f_max: float | None = None, points: int = 4000) -> str:
    """|G(x, jw)| (Eq. 37, model.frf_deflection) per actuator, in m/V, log-log."""
    f_n = model.frequencies_hz
    f_min = f_min or max(f_n[0] / 10.0, 1e-3)
    f_max = f_max or f_n[-1] * 3.0
    # Lightly damped peaks are narrower than any grid: include each resonance exactly.
    f = np.unique(np.concatenate([np.geomspace(f_min, f_max, points), f_n[(f_n >= f_min) & (f_n <= f_max)]]))
    G = model.frf_deflection(x, 2.0 * np.pi * f)
    fig = Figure(figsize=(8.0, 5.0), layout='constrained')
    ax = fig.subplots()
    for a in range(G.shape[1]):
        ax.loglog(f, np.abs(G[:, a]), linewidth=1.0, label=f'actuator {a + 1}')
    ax.set_xlim(f_min, f_max)
    _resonance_axis(ax, f_n, f_min, f_max)
    ax.set_xlabel('frequency (Hz)')
    ax.set_ylabel('|G(x, jω)| (m/V)')
    ax.grid(True, which='both', alpha=0.3)
    fig.suptitle(f'Deflection per actuator voltage at x = {x:.4g} m ({x / model.length:.3g} L), '
                 f'open loop, {model.n_modes} modes')
    _legend(fig, [ax], title=', '.join(f'f{i + 1} = {fi:.4g} Hz' for i, fi in enumerate(f_n[:6])))
    return _save(fig, path)


def closed_loop_response_figure(model, x: float, f: np.ndarray, open_loop: np.ndarray,
                                curves: Sequence[dict], path: str, notes: Sequence[str] = ()) -> str:
    """Magnitude (m/N) and phase (deg) from the disturbance h to the deflection at x: the
    open loop of the continuous model (reference) and one curve per controller ({'f', 'H',
    'label', 'style'}: the sampled closed loop, up to Nyquist). ``notes`` (the linearisation
    used, the sampling) are printed under the legend's heading, outside the axes."""
    f_n = model.frequencies_hz
    fig = Figure(figsize=(8.0, 7.0), layout='constrained')
    mag, phase = fig.subplots(2, 1, sharex=True)
    mag.loglog(f, np.abs(open_loop), color='0.25', linewidth=1.0, linestyle='--',
               label='open loop (continuous model)')
    phase.semilogx(f, np.degrees(np.unwrap(np.angle(open_loop))), color='0.25', linewidth=1.0,
                   linestyle='--')
    for i, c in enumerate(curves):
        kw = {'linewidth': 1.1, 'color': c.get('color', f'C{i % 10}'),
              'linestyle': c.get('style', STYLES[i % len(STYLES)])}
        mag.loglog(c['f'], np.abs(c['H']), label=c['label'], **kw)
        phase.semilogx(c['f'], np.degrees(np.unwrap(np.angle(c['H']))), **kw)
    mag.set_xlim(f[0], f[-1])
    _resonance_axis(mag, f_n, f[0], f[-1])
    mag.set_ylabel('|W/H| (m/N)')
    phase.set_ylabel('phase (deg)')
    phase.set_xlabel('frequency (Hz)')
    for ax in (mag, phase):
        ax.grid(True, which='both', alpha=0.3)
    fig.suptitle(f'Disturbance to deflection at x = {x:.4g} m ({x / model.length:.3g} L)')
    _legend(fig, [mag], title=_wrap(notes) if notes else None)
    return _save(fig, path)


def mode_shapes_figure(model, path: str, n_shapes: int | None = None,
                       points: Sequence[float] = ()) -> str:
    """phi_i(x) over the beam with the piezo patches shaded (and the deflection points)."""
    n = min(model.n_modes, n_shapes or 4)
    x = np.linspace(0.0, model.length, 400)
    phi = model.mode_shape(x)
    unit = 'kg^-1/2' if model.mass_normalized else '-'
    fig = Figure(figsize=(8.0, 4.6), layout='constrained')
    ax = fig.subplots()
    for i in range(n):
        ax.plot(x, phi[i], linewidth=1.2, label=f'mode {i + 1} ({model.frequencies_hz[i]:.3g} Hz)')
    for j, patch in enumerate(model.patches):
        ax.axvspan(patch.x1, patch.x2, color='C7', alpha=0.15,
                   label='piezo patches' if j == 0 else None)
    for j, xp in enumerate(points):
        ax.axvline(xp, color='0.3', linewidth=0.7, linestyle=':',
                   label='deflection points' if j == 0 else None)
    ax.axhline(0.0, color='0.5', linewidth=0.6)
    ax.set_xlabel('x (m)')
    ax.set_ylabel(f'φ_i(x) ({unit})')
    fig.suptitle(f'First mode shapes ({model.bc.replace("_", " ")})')
    ax.grid(True, alpha=0.3)
    _legend(fig, [ax])
    return _save(fig, path)


def _ticks(values, n_max: int = 10):
    step = max(1, int(math.ceil(len(values) / n_max)))
    idx = list(range(0, len(values), step))
    return idx, [f'{v:.3g}' if isinstance(v, float) else str(v) for v in (values[i] for i in idx)]


def ratio_map_figure(path: str, panels: Sequence[dict], x_name: str, y_name: str | None,
                     x_values: Sequence, y_values: Sequence | None, title: str,
                     scattered: bool = False, better: float = 0.95, log_x: bool = False,
                     log_y: bool = False) -> str:
    """Maps of a ratio (1: equal, below: better) over one or two sweep axes.

    ``panels``: one dict per panel with ``title``, ``x``, ``y`` (None for one axis) and
    ``ratio`` (None where not compared), one entry per point. Two axes: a heat map on
    the grid's cells (log2 of the ratio, blue below 1, red above), a black dot where the
    ratio is at most ``better``, a grey cross where there is none; ``scattered`` (random
    points): the same as a scatter plot. One axis: the ratio against the axis, the
    better points filled.
    """
    from matplotlib.colors import TwoSlopeNorm
    n = len(panels)
    cols = min(n, 4)
    rows = int(math.ceil(n / cols))
    fig = Figure(figsize=(4.6 * cols + 1.2, 3.8 * rows + 0.6), layout='constrained')
    allr = [r for p in panels for r in p['ratio'] if r is not None and r > 0]
    full = max([abs(math.log2(r)) for r in allr] + [0.05])
    span = min(full, 3.0)   # colours from 1/8 to 8; beyond that the colour saturates
    norm = TwoSlopeNorm(vmin=-span, vcenter=0.0, vmax=span)
    mappable = None
    for k, p in enumerate(panels):
        ax = fig.add_subplot(rows, cols, k + 1)
        r = [None if v is None or v <= 0 else v for v in p['ratio']]
        if y_name is None:
            xs = np.array(p['x'], dtype=float)
            ys = np.array([np.nan if v is None else v for v in r])
            order = np.argsort(xs)
            ax.plot(xs[order], ys[order], '-', color='0.4', lw=1)
            good = ys <= better
            ax.plot(xs[good], ys[good], 'o', color='tab:blue', label=f'<= {better:g} (better)')
            ax.plot(xs[~good], ys[~good], 'o', mfc='none', color='tab:red')
            ax.axhline(1.0, color='k', lw=0.8)
            ax.axhspan(min(np.nanmin(ys) if np.isfinite(ys).any() else better, better) * 0.98, better,
                       color='tab:blue', alpha=0.08)
            if log_x:
                ax.set_xscale('log')
            ax.set_xlabel(x_name)
            ax.set_ylabel('ratio PSMC+AAC / PD')
            ax.legend(fontsize=7, loc='best')
        elif scattered:
            xs, ys = np.array(p['x'], dtype=float), np.array(p['y'], dtype=float)
            c = np.array([np.nan if v is None else math.log2(v) for v in r])
            ok = np.isfinite(c)
            mappable = ax.scatter(xs[ok], ys[ok], c=c[ok], cmap='RdBu_r', norm=norm, s=18)
            good = ok & (np.nan_to_num(c, nan=1e9) <= math.log2(better))
            ax.scatter(xs[good], ys[good], s=4, color='k')
            ax.scatter(xs[~ok], ys[~ok], marker='x', color='0.5', s=14)
            if log_x:
                ax.set_xscale('log')
            if log_y:
                ax.set_yscale('log')
            ax.set_xlabel(x_name)
            ax.set_ylabel(y_name)
        else:
            xi = {v: i for i, v in enumerate(x_values)}
            yi = {v: i for i, v in enumerate(y_values)}
            grid = np.full((len(y_values), len(x_values)), np.nan)
            for xv, yv, v in zip(p['x'], p['y'], r):
                if v is not None:
                    grid[yi[yv], xi[xv]] = math.log2(v)
            mappable = ax.pcolormesh(np.arange(len(x_values) + 1) - 0.5, np.arange(len(y_values) + 1) - 0.5,
                                     np.ma.masked_invalid(grid), cmap='RdBu_r', norm=norm, shading='flat')
            gy, gx = np.nonzero(np.nan_to_num(grid, nan=1e9) <= math.log2(better))
            ax.plot(gx, gy, '.', color='k', ms=3)
            ny, nx = np.nonzero(np.isnan(grid))
            ax.plot(nx, ny, 'x', color='0.5', ms=4)
            xt, xl = _ticks(list(x_values))
            yt, yl = _ticks(list(y_values))
            ax.set_xticks(xt)
            ax.set_xticklabels(xl, rotation=45, fontsize=7)
            ax.set_yticks(yt)
            ax.set_yticklabels(yl, fontsize=7)
            ax.set_xlabel(x_name)
            ax.set_ylabel(y_name)
        if p.get('title'):
            ax.set_title(p['title'], fontsize=8)
    if mappable is not None:
        cb = fig.colorbar(mappable, ax=fig.axes, shrink=0.85, extend='both' if full > span else 'neither')
        ticks = np.linspace(-span, span, 5)
        cb.set_ticks(ticks)
        cb.set_ticklabels([f'{2 ** t:.3g}' for t in ticks])
        cb.set_label('ratio PSMC+AAC / PD (log scale)')
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)

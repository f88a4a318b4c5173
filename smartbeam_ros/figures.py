"""The figures of an analysis and of a comparison, from analysis.Run objects (no ROS import).

Per disturbance (``write_analysis_figures``): modal displacements, actuator
voltages, deflection in um at the chosen points next to the modal coordinates,
sensor voltages, PSDs of deflection and actuator voltage; for the plant of the
runs: the open-loop frequency response (actuator to deflection), the
closed-loop response from the disturbance to the deflection per controller
(sampled loop, linear part; ``signals.closed_loop_response``) and the mode
shapes. A comparison (``write_comparison_figures``) overlays the same time
plots and spectra of its runs with distinct line styles. The drawing is in
``plots``, the derived signals in ``signals``.

Runs without what a figure needs (no stored plant parameters, no modal state
in a replay's recording) are left out of that figure with one warning line.
"""
from __future__ import annotations

import json
import os
import re
from typing import Callable, Sequence

import numpy as np

from . import plots, signals

Warn = Callable[[str], None]


def safe_name(name: str) -> str:
    return re.sub(r'[^A-Za-z0-9_.-]+', '_', name).strip('_') or 'unknown'


class Models:
    """The plant model of each run's stored parameters, built once per parameter set."""

    def __init__(self):
        self._cache: dict[str, object] = {}
        self.errors: dict[str, str] = {}

    def plant(self, run):
        from .analysis import _model_params
        params = _model_params(run.config)
        return None if params is None else self.build(params, f'{run.bag} plant')

    def controller(self, run):
        from .model import MODEL_PARAMS
        ctrl = run.config.get('controller_params')
        if not isinstance(ctrl, dict):
            return None
        params = {k: v for k, v in ctrl.items() if k in MODEL_PARAMS}
        return self.build(params, f'{run.bag} controller')

    def build(self, params: dict, source: str):
        from .model import BeamModel
        from .params import ConfigError
        key = json.dumps(params, sort_keys=True, default=str)
        if key not in self._cache:
            try:
                self._cache[key] = BeamModel(params, source=source)
            except (ConfigError, ValueError, TypeError) as exc:
                self._cache[key] = None
                self.errors[key] = f'{source}: stored parameters are invalid ({exc})'
        return self._cache[key]


def run_series(run, label: str, model, points: Sequence[float] | None) -> dict:
    """What the plots need of one run; ``w`` (deflection at ``points``, m) when the run has
    its modal state and a plant model that matches it."""
    s = {'t': run.t, 'q': run.q, 'v_a': run.v_a, 'v_s': run.v_s, 'controller': run.controller,
         'bag': run.bag, 'truncated': run.truncated, 'events': list(run.events or ()), 'label': label,
         'w': None}
    if model is not None and run.q is not None and points and run.q.shape[1] == model.n_modes:
        s['w'] = signals.deflection(model, run.q, points)
    return s


def _psd_series(series: dict, rate: float | None) -> dict:
    out = dict(series)
    f, Pv = signals.psd(series['t'], series['v_a'], rate)
    out['f'], out['psd_v'] = f, Pv
    out['psd_w'] = signals.psd(series['t'], series['w'], rate)[1] if series.get('w') is not None else None
    return out


def _points_for(models: Models, runs, points, warn: Warn, fatal: Warn):
    """(plant model of the first run that has one, the deflection points) or (None, None)."""
    first = next((m for m in (models.plant(r) for r in runs) if m is not None), None)
    if first is None:
        return None, None
    if points is None:
        return first, signals.default_points(first)
    try:
        return first, signals.check_points(points, first.length)
    except ValueError as exc:
        fatal(str(exc))
        return first, None


def worker_count() -> int:
    """Processes for drawing figures: the cores this process may use, at most 4 (each worker
    imports matplotlib, about 0.5 s)."""
    return max(1, min(4, len(os.sched_getaffinity(0))))


class Drawings:
    """Figures to draw, each a ``plots`` function that writes one PNG and returns its path:
    drawn in this process, in order, or side by side in ``workers`` processes (a figure's
    layout and PNG take 0.2-1 s of one core; the study draws 13). Worker processes come from
    multiprocessing's forkserver, which imports the caller's ``__main__`` again: only a main
    module that is safe to import (the ``smartbeam`` command, ``if __name__ == '__main__'``)
    may ask for more than one."""

    def __init__(self, workers: int = 1):
        self.workers = max(1, int(workers))
        self.jobs: list[tuple[Callable, tuple, dict]] = []
        self._pool = None
        self._futures: list = []

    def add(self, draw: Callable, *args, **kwargs) -> None:
        self.jobs.append((draw, args, kwargs))

    def start(self) -> None:
        """Hand the figures added so far to the workers (with one worker: nothing yet). Where
        no worker can be started (no POSIX semaphores, as in some containers) the figures are
        drawn in this process, the same files."""
        if self.workers > 1 and len(self.jobs) > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor
            try:
                self._pool = ProcessPoolExecutor(min(self.workers, len(self.jobs)),
                                                 mp_context=multiprocessing.get_context('forkserver'))
                self._futures = [self._pool.submit(draw, *args, **kwargs)
                                 for draw, args, kwargs in self.jobs]
            except (OSError, NotImplementedError, ImportError):
                self.close()
                self._futures = []

    def paths(self) -> list[str]:
        """Every figure's path, in the order added, once drawn; a figure that failed raises
        its exception here, as it would have drawn in this process."""
        if self._pool is None:
            return [draw(*args, **kwargs) for draw, args, kwargs in self.jobs]
        try:
            return [f.result() for f in self._futures]
        finally:
            self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def write_analysis_figures(runs, labels: dict, out_dir: str, frf_x: float | None,
                           points: Sequence[float] | None, warn: Warn, fatal: Warn,
                           workers: int = 1) -> list[str]:
    """Every figure of an analysis into ``out_dir``; returns the paths written. ``labels``:
    {id(run): legend label}; ``warn``/``fatal``: where one-line problems go; ``workers``:
    processes drawing them (Drawings)."""
    drawings = Drawings(workers)
    try:
        return _analysis_figures(drawings, runs, labels, out_dir, frf_x, points, warn, fatal)
    finally:
        drawings.close()


def _analysis_figures(drawings, runs, labels, out_dir, frf_x, points, warn, fatal) -> list[str]:
    from .analysis import _q_unit
    models = Models()
    model, pts = _points_for(models, runs, points, warn, fatal)
    groups: dict[str, list] = {}
    for r in runs:
        groups.setdefault(r.disturbance, []).append(r)
    for dist, members in groups.items():
        unit = _q_unit(members[0].config)
        name = safe_name(dist)
        series = []
        for r in members:
            m = models.plant(r)
            if m is not None and r.q is not None and r.q.shape[1] != m.n_modes:
                warn(f'{r.bag}: {r.q.shape[1]} modal coordinates but its plant model has '
                     f'{m.n_modes} modes; no deflection drawn')
            elif m is not None and pts and max(pts) > m.length:
                warn(f'{r.bag}: its beam is {m.length:g} m long, shorter than the deflection points '
                     f'({max(pts):g} m); no deflection drawn')
                m = None
            series.append(run_series(r, labels[id(r)], m, pts))
        with_q = [s for s in series if s['q'] is not None]
        if with_q:
            drawings.add(plots.modal_displacement_figure, with_q,
                         os.path.join(out_dir, f'modal_displacement_{name}.png'), dist, unit)
        drawings.add(plots.actuator_voltage_figure, series,
                     os.path.join(out_dir, f'actuator_voltage_{name}.png'), dist)
        if any(s['v_s'] is not None for s in series):
            drawings.add(plots.sensor_voltage_figure, [s for s in series if s['v_s'] is not None],
                         os.path.join(out_dir, f'sensor_voltage_{name}.png'), dist)
        with_w = [s for s in with_q if s['w'] is not None]
        if with_w:
            drawings.add(plots.deflection_figure, with_w, pts, model.length,
                         os.path.join(out_dir, f'deflection_{name}.png'), dist, unit)
        rates = {id(s): r.sample_rate for s, r in zip(series, members)}
        drawings.add(plots.psd_figure, [_psd_series(s, rates[id(s)]) for s in series], pts or [],
                     os.path.join(out_dir, f'psd_{name}.png'), dist)
    for err in models.errors.values():
        warn(err + '; figures of its model not drawn')
    if model is None:
        drawings.start()
        return drawings.paths()
    x = 0.3 * model.length if frf_x is None else float(frf_x)
    if not 0.0 <= x <= model.length:
        fatal(f'frequency-response position x = {x:g} m is invalid; allowed: 0 .. {model.length:g} m')
        drawings.start()
        return drawings.paths()
    drawings.add(plots.frequency_response_figure, model, x,
                 os.path.join(out_dir, 'frequency_response.png'))
    drawings.add(plots.mode_shapes_figure, model, os.path.join(out_dir, 'mode_shapes.png'),
                 points=pts or ())
    drawings.start()
    # Drawn here while the workers draw the rest: it warns, and its loops come from this
    # process's models.
    closed = closed_loop_figure(model, x, runs, models, os.path.join(out_dir, 'closed_loop_response.png'),
                                warn)
    paths = drawings.paths()
    # in the order drawn before: ..., frequency response, closed loop, mode shapes (added last)
    return paths[:-1] + ([closed] if closed else []) + paths[-1:]


def _gains_text(loop) -> str:
    def short(v):
        v = np.asarray(v, dtype=float)
        return f'{v[0]:g}' if np.all(v == v[0]) else '[' + ', '.join(f'{x:g}' for x in v) + ']'
    text = f'{short(loop.kp)}, Kd {short(loop.kd)}'
    if loop.velocity_filter_hz:
        text += f', filter {loop.velocity_filter_hz:g} Hz'
    return text


def controller_setups(run) -> list[tuple[str, dict | None, float | None]]:
    """(law, controller parameters, from t) of each stretch of a run between its controller
    switches: the stored parameters, then each of the controller's recorded events applied in
    order (a switched run has one linear loop per stretch, not one for the run)."""
    params = run.config.get('controller_params')
    if not isinstance(params, dict):
        return [(run.controller, None, None)]
    params = dict(params)
    out = [(str(params.get('controller_type', run.controller)), params, None)]
    changes: dict = {}
    for e in run.events or ():
        if e.get('node') == 'controller_node':
            changes.setdefault((e['k'], e.get('t')), {})[e['name']] = e['value']
    for (_, t), changed in sorted(changes.items(), key=lambda kv: kv[0][0]):
        params = {**params, **changed}
        out.append((str(params.get('controller_type', run.controller)), params, t))
    return out


def closed_loop_figure(model, x: float, runs, models: Models, path: str, warn: Warn) -> str | None:
    """The closed-loop response of every distinct controller set-up among ``runs`` (off has no
    loop of its own: it is the open loop; a switched run has one per stretch between its
    switches), on ``model``; None when no run has a controller."""
    from .controllers import LINEARISATION
    seen, curves, notes = set(), [], []
    f_top = 3.0 * model.frequencies_hz[-1]
    used = []
    for r, law, params, since in ((r, *setup) for r in runs for setup in controller_setups(r)):
        if law not in LINEARISATION:
            continue
        if not isinstance(params, dict) or not r.sample_rate:
            warn(f'{r.bag}: no controller parameters or sample rate stored; its closed-loop '
                 'response is not drawn')
            continue
        ctrl_model = models.controller(r) or model
        if ctrl_model.n_modes > model.n_modes:
            warn(f'{r.bag}: the controller has more modes than the plant; no closed-loop response')
            continue
        nyquist = 0.5 * r.sample_rate
        f = signals.response_grid(model, min(f_top, 0.999 * nyquist))
        H, loop = signals.closed_loop_response(model, ctrl_model, params, r.sample_rate, x, f)
        key = (law, r.sample_rate, loop.A.tobytes())
        if key in seen:
            continue
        seen.add(key)
        if law not in used:
            used.append(law)
        gain = 'Kp' if law == 'pd' else 'Kchi'
        rho = loop.spectral_radius
        after = '' if since is None else f', after the switch at {since:g} s'
        curves.append({'f': f, 'H': H, 'style': plots.STYLES[len(curves) % len(plots.STYLES)],
                       'label': f'{plots.controller_label(law)}: {gain} {_gains_text(loop)}, '
                                f'sampled at {r.sample_rate:g} Hz (spectral radius {rho:.4f}'
                                f'{"" if rho < 1 else ", UNSTABLE"}){after}'})
    if not curves:
        return None
    f_all = signals.response_grid(model, f_top)
    notes.append('Closed loop: the exact sampled loop (ZOH plant, q_hat = alpha^+ v_s, backward '
                 'difference, v_a = mu^+ u), H(e^{jωT}) from h(k) to w(x, k), up to Nyquist; ideal '
                 'amplifier and sensors.')
    notes += [LINEARISATION[c] + '.' for c in used]
    return plots.closed_loop_response_figure(model, x, f_all, signals.open_loop_response(model, x, f_all),
                                             curves, path, notes)


def write_comparison_figures(runs, labels: Sequence[str], out_dir: str,
                             points: Sequence[float] | None, warn: Warn, fatal: Warn) -> list[str]:
    """The time plots and spectra of ``runs`` overlaid, one colour and line style per run,
    legends ``labels`` (what differs between the runs)."""
    from .analysis import _q_unit
    models = Models()
    model, pts = _points_for(models, runs, points, warn, fatal)
    series = []
    for i, (r, label) in enumerate(zip(runs, labels)):
        s = run_series(r, label, models.plant(r), pts)
        s['style'], s['color'] = plots.STYLES[i % len(plots.STYLES)], f'C{i % 10}'
        series.append(s)
    unit = _q_unit(runs[0].config)
    out = []
    dists = sorted({r.disturbance for r in runs})
    title = 'Comparison, disturbance' + ('s: ' if len(dists) > 1 else ': ') + ', '.join(dists)
    with_q = [s for s in series if s['q'] is not None]
    if with_q:
        with_w = all(s['w'] is not None for s in with_q) and model is not None
        if with_w:
            out.append(plots.deflection_figure(with_q, pts, model.length,
                                               os.path.join(out_dir, 'compare_deflection.png'),
                                               '', unit, title=f'{title}: deflection and modal '
                                               'coordinates', sort=False))
        else:
            out.append(plots.modal_displacement_figure(
                with_q, os.path.join(out_dir, 'compare_modal_displacement.png'), '', unit,
                title=f'{title}: modal displacements', sort=False))
    kw = {'sort': False}
    out.append(plots.panels_figure(series, [{'key': 'v_a', 'ylabel': 'v_a{i} (V)', 'title': 'actuator {i}'}],
                                   os.path.join(out_dir, 'compare_actuator_voltage.png'),
                                   f'{title}: control input voltages', **kw))
    if all(s['v_s'] is not None for s in series):
        out.append(plots.panels_figure(series, [{'key': 'v_s', 'ylabel': 'v_s{i} (V)', 'title': 'sensor {i}'}],
                                       os.path.join(out_dir, 'compare_sensor_voltage.png'),
                                       f'{title}: sensor voltages', **kw))
    out.append(plots.psd_figure([_psd_series(s, r.sample_rate) for s, r in zip(series, runs)], pts or [],
                                os.path.join(out_dir, 'compare_psd.png'), ', '.join(dists), sort=False))
    for err in models.errors.values():
        warn(err + '; its deflection is not drawn')
    return out

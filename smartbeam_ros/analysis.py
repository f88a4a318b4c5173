"""Run analysis: metrics, a table and figures from recorded runs (no ROS import).

A recording arrives here as arrays (``recordings.load_run`` reads them from a
bag) with its stored run configuration (RunConfig.to_dict), which gives the
controller, the disturbance description, the voltage limit, the sample rate,
the mode and the plant parameters; the metrics come from
``metrics.compute_metrics``, the same function ``smartbeam simulate`` uses.

Time base (docs/architecture.md): in ``simulation`` and ``lockstep`` bags no
message is lost, so message k of a per-sample topic is sample k at
t_k = sample_time_ns(k, rate) * 1e-9, exactly the simulation's time; in
``realtime`` bags (or without a run configuration) t is the log time since the
first modal-state message, and the actuator voltage is the last command
received at or before each plant sample (the plant's zero-order hold).

Problems are one line each and name the bag. Fatal ones (not a bag, corrupted,
no expected topics, empty) drop that bag; warnings (truncated, no run
configuration, ...) keep it. Analysis of the other bags always goes on.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from . import topics
from .formatting import jsonable, markdown_table as _table, numbers, short_value

METRIC_COLUMNS = (
    ('q_peak', 'q peak'), ('q_rms', 'q RMS'), ('settling_time_s', 'settling (s)'),
    ('steady_state_amplitude', 'steady amp.'), ('v_peak', 'v peak (V)'), ('v_rms', 'v RMS (V)'),
    ('amplifier_limit_fraction', 'amp. limited'),
)
SENSOR_COLUMNS = (('v_s_peak', 'v_s peak (V)'), ('v_s_rms', 'v_s RMS (V)'))
INDEXED_MODES = ('simulation', 'lockstep')


@dataclass
class Problem:
    bag: str
    message: str   # one line, names the file
    fatal: bool

    def line(self) -> str:
        return ('error: ' if self.fatal else 'warning: ') + self.message

    def to_dict(self) -> dict:
        return {'bag': self.bag, 'severity': 'error' if self.fatal else 'warning',
                'message': self.message}


@dataclass
class Run:
    bag: str
    controller: str
    disturbance: str
    metrics: dict
    truncated: bool
    mode: str | None
    sample_rate: float | None
    time_base: str
    t: np.ndarray = field(repr=False)
    q: np.ndarray | None = field(repr=False)     # None: no modal state recorded (a replay's
    v_a: np.ndarray = field(repr=False)           # recording: sensor and actuator metrics only)           # voltage applied to the patches (the command
    config: dict = field(default_factory=dict, repr=False)  # in recordings without it)
    complete: bool | None = None                  # None: nothing to check against (see problems)
    problems: list = field(default_factory=list)  # why it is not complete, one line each
    status: dict | None = field(default=None, repr=False)   # the plant's final status
    v_command: np.ndarray | None = field(default=None, repr=False)
    damaged: bool = False     # byte ranges of the bag were skipped (see its warnings)
    # Timed parameter changes, in order: {'t': s, 'k': sample where it took effect,
    # 'node': owning node, 'name': parameter, 'value': new value}.
    events: list = field(default_factory=list, repr=False)
    segments: list = field(default_factory=list, repr=False)   # metrics between switches
    v_s: np.ndarray | None = field(default=None, repr=False)   # sensor voltages on the run's time base
    # The controller's diagnostics rows (topics.DIAGNOSTIC_ROWS) as recorded, in the bag's order.
    diagnostics: np.ndarray | None = field(default=None, repr=False)

    @property
    def samples(self) -> int:
        return len(self.t)

    @property
    def realtime(self) -> dict | None:
        return (self.status or {}).get('realtime')

    def to_dict(self) -> dict:
        return {'bag': self.bag, 'controller': self.controller, 'disturbance': self.disturbance,
                'metrics': jsonable(self.metrics), 'truncated': self.truncated,
                'damaged': self.damaged, 'complete': self.complete, 'problems': list(self.problems),
                'mode': self.mode,
                'sample_rate': self.sample_rate, 'samples': self.samples, 'time_base': self.time_base,
                'realtime': jsonable(self.realtime), 'events': jsonable(self.events),
                'segments': jsonable(self.segments), 'modal_state': self.q is not None}


@dataclass
class Analysis:
    runs: list[Run] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    write_error: str | None = None   # writing the outputs failed (one line)

    @property
    def fatal(self) -> bool:
        """Some bag (or the output) was unusable: the CLI exits 2."""
        return any(p.fatal for p in self.problems)

    @property
    def exit_code(self) -> int:
        """2 for an unusable bag or option (bad input); 1 when the outputs could not be
        written (a failure during the run) or some bag is incomplete; else 0 (every bag
        complete, or nothing to check it against)."""
        if self.write_error:
            return 1
        if self.fatal:
            return 2
        return 1 if any(r.complete is False for r in self.runs) else 0

    def to_dict(self) -> dict:
        return {'runs': [r.to_dict() for r in self.runs],
                'problems': [p.to_dict() for p in self.problems],
                'outputs': list(self.outputs)}


class Unusable(Exception):
    """A bag that cannot be analysed (message: one line naming it)."""


# ------------------------------------------------------------- one bag
def _rate(cfg: dict) -> float | None:
    rate = cfg.get('sample_rate', cfg.get('rate'))
    if isinstance(rate, (int, float)) and not isinstance(rate, bool) and math.isfinite(rate) and rate > 0:
        return float(rate)
    return None


def _indexed_times(n: int, rate: float) -> np.ndarray:
    from .simulation import sample_time_ns
    return np.array([sample_time_ns(k, rate) for k in range(n)], dtype=np.int64) * 1e-9


def _disturbance(cfg: dict, recorded, t0_ns: int, path: str, warn) -> dict:
    info = cfg.get('disturbance_info')
    if not isinstance(info, dict) and isinstance(cfg.get('disturbance'), dict):
        info = cfg['disturbance']
    if isinstance(info, dict) and 'kind' in info:
        return info
    # No description stored: take the disturbance's extent from its recording.
    if recorded is not None and len(recorded.log_ns):
        t_ns, h = recorded.log_ns, recorded.data
        active = np.flatnonzero(np.any(h != 0.0, axis=1)) if h.size else np.array([], dtype=int)
        if active.size:
            t = (t_ns - t0_ns) * 1e-9
            dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
            start, end = float(t[active[0]]), float(t[active[-1]] + dt)
            warn(f'{path}: no disturbance description in the run configuration; taking '
                 f'start {start:g} s and end {end:g} s from {topics.DISTURBANCE}')
            return {'kind': 'unknown', 'start': start, 'end_time': end, 'period': None}
    warn(f'{path}: no disturbance description in the run configuration; assuming none')
    return {'kind': 'none', 'start': 0.0, 'end_time': 0.0, 'period': None}


def _by_sample(tagged, n: int, hold: bool) -> np.ndarray | None:
    """Rows of a tagged stream placed at their sample index 0 .. n-1 (first of duplicates);
    samples without a row hold the row before (``hold``) or stay NaN."""
    if tagged is None or not len(tagged.k):
        return None
    out = np.full((n, tagged.data.shape[1]), np.nan)
    ks = tagged.k
    ok = (ks >= 0) & (ks < n)
    # first occurrence of each k wins: write in reverse order
    idx = np.flatnonzero(ok)[::-1]
    out[ks[idx]] = tagged.data[idx]
    if hold:
        last = np.zeros(tagged.data.shape[1])
        for i in range(n):
            if np.isnan(out[i, 0]):
                out[i] = last
            else:
                last = out[i]
    return out


def settling_window_of(cfg: dict) -> float | None:
    """3 periods of the slowest controlled plant mode, from the stored plant parameters."""
    from .metrics import settling_window
    from .model import BeamModel
    plant = _model_params(cfg)
    if not plant:
        return None
    try:
        model = BeamModel(plant)
    except Exception:  # noqa: BLE001 - a stored configuration from elsewhere
        return None
    ctrl = cfg.get('controller_params') if isinstance(cfg.get('controller_params'), dict) else {}
    n_ctrl = ctrl.get('beam.num_modes', model.n_modes)
    return settling_window(model.frequencies_hz, min(model.n_modes, int(n_ctrl)))


def _held(values_ns: np.ndarray, data: np.ndarray, at_ns: np.ndarray) -> np.ndarray:
    """The last row of a stream received at or before each time in ``at_ns`` (zeros before the
    first): the plant's zero-order hold of a command, and how a stream meets another's times."""
    idx = np.searchsorted(values_ns, at_ns, side='right') - 1
    return np.where((idx >= 0)[:, None], data[np.clip(idx, 0, None)], 0.0)


def run_from_recording(path: str, cfg: dict, tagged: dict, dims: list, status: dict | None,
                       truncated: bool, problems: list[Problem], damaged: bool = False,
                       changes: list[dict] | None = None) -> Run:
    """A Run from a recording: ``tagged`` {topic: bag.arrays.Tagged} with the actuator voltages
    and the modal state or, in a recording of a replay (no modal state), the sensor voltages;
    ``dims`` the modal state's data layout, ``cfg`` the stored run configuration, ``status``
    the plant's final status, ``truncated``/``damaged`` what the bag reader says, ``changes``
    the parameter-change records (topics.parse_parameter_change). Without the modal state the
    run has sensor and actuator metrics only (``q`` None) and no per-segment metrics. Raises
    Unusable; appends warnings."""
    from . import completeness
    from .metrics import compute_metrics, actuator_metrics, sensor_metrics

    def warn(message: str) -> None:
        problems.append(Problem(path, message, False))

    ms, act, sensor = tagged.get(topics.MODAL_STATE), tagged[topics.ACTUATOR], tagged.get(topics.SENSOR)
    # The stream that gives the run its samples: the plant's modal state, else its sensor voltages.
    primary = ms if ms is not None else sensor
    if ms is not None:
        X = ms.data
        n_modes = dims[1][1] if len(dims) == 2 else X.shape[1] // 2
        if X.shape[1] != 2 * n_modes or n_modes < 1:
            raise Unusable(f'{path}: {topics.MODAL_STATE} has {X.shape[1]} values per message, '
                           f'expected q and qdot of {n_modes} modes')
    else:
        X = primary.data
        n_modes = 0
        warn(f'{path}: no {topics.MODAL_STATE} (a recording of a replay): sensor and actuator '
             'metrics and figures only')
    mode, rate = cfg.get('mode'), _rate(cfg)
    applied = tagged.get(topics.APPLIED)
    v_command = None
    if primary.tagged and rate:
        # Sample tags: every mode has the same time base, t_k of the tag.
        n = int(primary.k.max()) + 1
        states = _by_sample(primary, n, hold=False)
        have = ~np.isnan(states[:, 0])
        n = int(np.flatnonzero(have)[-1]) + 1 if have.any() else 0
        if n == 0:
            raise Unusable(f'{path}: {_name(primary, tagged)} holds no sample of the run')
        states = states[:n]
        if not have[:n].all():
            warn(f'{path}: {int((~have[:n]).sum())} of {n} samples of {_name(primary, tagged)} are '
                 'missing; the analysis holds the sample before')
            states = _by_sample(primary, n, hold=True)
        t = _indexed_times(n, rate)
        q = np.ascontiguousarray(states[:, :n_modes]) if ms is not None else None
        v_command = _by_sample(act, n, hold=True)
        v_app = _by_sample(applied, n, hold=True) if applied is not None and applied.tagged else None
        v_a = np.ascontiguousarray(v_app if v_app is not None else v_command)
        if v_command is not None:
            v_command = np.ascontiguousarray(v_command)
        v_s = (states if ms is None else
               _by_sample(sensor, n, hold=True) if sensor is not None and sensor.tagged else None)
        time_base = 'sample index k (sample tag) -> t_k'
    elif mode in INDEXED_MODES and rate and not damaged:
        VA = act.data
        n = min(len(X), len(VA))
        if len(X) != len(VA) and not truncated:
            warn(f'{path}: {len(X)} {_name(primary, tagged)} but {len(VA)} actuator messages in a '
                 f'{mode} bag; using the first {n}')
        t = _indexed_times(n, rate)
        # Contiguous copies, as the simulation holds them, so reductions sum in the same order.
        q = np.ascontiguousarray(X[:n, :n_modes]) if ms is not None else None
        v_a = np.ascontiguousarray(VA[:n])
        v_s = (np.ascontiguousarray(X[:n]) if ms is None else
               np.ascontiguousarray(sensor.data[:n]) if sensor is not None and len(sensor.data) >= n
               else None)
        time_base = 'sample index k -> t_k'
    else:
        if mode in INDEXED_MODES and rate:   # messages lost mid-bag: message k is not sample k
            warn(f'{path}: damaged {mode} bag without sample tags; using log time')
        elif mode in INDEXED_MODES:
            warn(f'{path}: {mode} bag without a valid sample_rate; using log time')
        q_ns = primary.log_ns
        t = (q_ns - q_ns[0]) * 1e-9
        q = np.ascontiguousarray(X[:, :n_modes]) if ms is not None else None
        # The plant holds the last command it received: zero-order hold on its samples.
        v_a = _held(act.log_ns, act.data, q_ns)
        v_s = (np.ascontiguousarray(X) if ms is None else
               _held(sensor.log_ns, sensor.data, q_ns) if sensor is not None and len(sensor.log_ns)
               else None)
        time_base = 'log time'

    dist = _disturbance(cfg, tagged.get(topics.DISTURBANCE), int(primary.log_ns[0]), path, warn)
    vlim = cfg.get('voltage_limit')
    vlim = float(vlim) if isinstance(vlim, (int, float)) and not isinstance(vlim, bool) else None
    v_applied = v_a if v_command is not None and applied is not None else None
    try:
        if q is not None:
            metrics = compute_metrics(t, q, v_command if v_command is not None else v_a, dist, vlim,
                                      v_applied=v_applied, settling_window=settling_window_of(cfg))
        else:   # a replay's recording: what the sensors saw and the controller answered
            metrics = {**sensor_metrics(v_s),
                       **actuator_metrics(v_command if v_command is not None else v_a, vlim,
                                          v_applied=v_applied)}
    except (ValueError, TypeError, KeyError) as exc:
        raise Unusable(f'{path}: metrics cannot be computed ({exc})') from None
    if primary.tagged:
        streams = {topic: a.k for topic, a in tagged.items()}
        runs = set(primary.run)
        complete, why = completeness.check(status, streams, mode, next(iter(runs)) if len(runs) == 1
                                           else None, truncated)
        if len(runs) > 1:
            complete, why = False, why + [f'{_name(primary, tagged)} mixes runs {sorted(runs)}']
    else:
        complete, why = None, ['recorded without sample tags (an older recording): completeness '
                               'cannot be checked']
    run_id = next(iter(set(primary.run))) if primary.tagged and len(set(primary.run)) == 1 else None
    events = switches(changes or [], run_id, rate)
    if complete is not None:
        late = event_problems(cfg.get('events'), events, mode)
        if late:
            complete, why = False, why + late
    controller = switched_label(cfg.get('controller'), events)
    disturbance = cfg.get('disturbance') if isinstance(cfg.get('disturbance'), str) else dist.get('kind')
    run = Run(bag=path, controller=str(controller or 'unknown'), disturbance=str(disturbance or 'unknown'),
              metrics=metrics, truncated=truncated, mode=mode, sample_rate=rate,
              time_base=time_base, t=t, q=q, v_a=v_a, config=cfg, complete=complete, problems=why,
              status=status, v_command=v_command, damaged=damaged, events=events, v_s=v_s,
              diagnostics=tagged[topics.DIAGNOSTICS].data if topics.DIAGNOSTICS in tagged else None)
    # per segment: the modal metrics need the modal state (a replay's recording has none)
    if events and q is not None and time_base.startswith('sample index'):
        run.segments = segment_metrics(run, dist, vlim, v_command, settling_window_of(cfg))
    return run


def _name(stream, tagged: dict) -> str:
    return next((topic for topic, a in tagged.items() if a is stream), 'the stream')


def switched_label(controller, events: list[dict]):
    """'pd -> psmc_aac' for a run whose controller_type was switched: it is not one law."""
    switched = [str(e['value']) for e in events if e['name'] == 'controller_type']
    return ' -> '.join([str(controller)] + switched) if controller and switched else controller


def simulation_segments(sim, events: list[dict]) -> list[dict]:
    """segment_metrics of an in-process run (simulation.SimResult) with its switches."""
    run = Run(bag='', controller='', disturbance='', metrics={}, truncated=False, mode='simulation',
              sample_rate=sim.rate, time_base='sample index k -> t_k', t=sim.t, q=sim.q,
              v_a=sim.v_applied if sim.v_applied is not None else sim.v_a, events=events)
    return segment_metrics(run, sim.disturbance, sim.voltage_limit,
                           sim.v_a if sim.v_applied is not None else None, sim.settling_window)


def switches(changes: list[dict], run_id: str | None, rate: float | None) -> list[dict]:
    """The run's parameter switches from its change records: one entry per parameter, in
    sample order. A record at sample 0 is the run's starting configuration, not a switch."""
    out = []
    for rec in changes:
        if run_id is not None and rec.get('run') != run_id:
            continue
        if rec['k'] < 1:
            continue
        for name, value in rec['set'].items():
            out.append({'t': rec['k'] / rate if rate else None, 'k': rec['k'], 'node': rec['node'],
                        'name': name, 'value': value})
    return sorted(out, key=lambda e: (e['k'], e['node'], e['name']))


def event_problems(scheduled, events: list[dict], mode: str | None) -> list[str]:
    """Scheduled events (the run configuration's) against the recorded switches. In lockstep
    and in-process each must have taken effect at its sample exactly; in real time it must
    have taken effect (where is reported by the switch itself)."""
    if not isinstance(scheduled, list):
        return []
    problems = []
    exact = mode in INDEXED_MODES
    for item in scheduled:
        if not isinstance(item, dict) or not isinstance(item.get('set'), dict):
            continue
        for name, value in item['set'].items():
            hits = [e for e in events if e['node'] == item.get('node') and e['name'] == name
                    and e['value'] == value]
            where = f"event at {item.get('at')} s ({item.get('node')}: {name}={value})"
            if not hits:
                problems.append(f'{where} is not in the recording (no parameter-change record)')
            elif exact and not any(e['k'] == item.get('k') for e in hits):
                problems.append(f"{where} took effect at sample {hits[0]['k']}, not at its sample "
                                f"{item.get('k')}")
    return problems


def segment_metrics(run: Run, dist: dict, vlim, v_command, settling_window) -> list[dict]:
    """The metrics between consecutive switches (and before the first, after the last)."""
    from .metrics import compute_metrics
    n = run.samples
    bounds = sorted({0, n} | {e['k'] for e in run.events if 0 < e['k'] < n})
    out = []
    for lo, hi in zip(bounds, bounds[1:]):
        if hi - lo < 2:
            continue
        label = '; '.join(f"{e['name']}={_value_text(e['value'])}" for e in run.events if e['k'] == lo)
        vc = v_command[lo:hi] if v_command is not None else run.v_a[lo:hi]
        try:
            metrics = compute_metrics(run.t[lo:hi], run.q[lo:hi], vc, dist, vlim,
                                      v_applied=run.v_a[lo:hi] if v_command is not None else None,
                                      settling_window=settling_window)
        except (ValueError, TypeError, KeyError):
            continue
        out.append({'from_k': lo, 'to_k': hi, 't_start': float(run.t[lo]),
                    't_end': float(run.t[hi - 1]), 'after': label or 'start', 'metrics': metrics})
    return out


def _value_text(value) -> str:
    if isinstance(value, float):
        return f'{value:g}'
    if isinstance(value, list):
        return '[' + ', '.join(_value_text(v) for v in value) + ']'
    return str(value)


def one_line(exc: BaseException) -> str:
    """The first line of an exception's message (its class name when it has none)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else exc.__class__.__name__


def markdown_table(runs: Iterable[Run]) -> str:
    """One row per run; per-mode and per-actuator metrics as comma-separated lists (and the
    sensor metrics when a recording has no modal state)."""
    runs = list(runs)
    columns = METRIC_COLUMNS + (SENSOR_COLUMNS if any(r.q is None for r in runs) else ())
    head = (['bag', 'controller', 'disturbance'] + [label for _, label in columns]
            + ['truncated', 'damaged', 'complete'])
    return _table(head, ([os.path.basename(os.path.normpath(r.bag)), r.controller, r.disturbance]
                         + [numbers(r.metrics.get(key), ', ', 3) for key, _ in columns]
                         + ['yes' if r.truncated else 'no', 'yes' if r.damaged else 'no',
                            _complete_cell(r)] for r in runs))


def segments_table(runs: Iterable[Run]) -> str:
    """One row per segment between parameter switches, for the runs that have switches."""
    rows = []
    for r in runs:
        for seg in r.segments:
            rows.append([os.path.basename(os.path.normpath(r.bag)), seg['after'],
                         f"{seg['t_start']:.3f} .. {seg['t_end']:.3f}"]
                        + [numbers(seg['metrics'].get(key), ', ', 3) for key, _ in METRIC_COLUMNS])
    if not rows:
        return ''
    head = ['bag', 'from the switch', 't (s)'] + [label for _, label in METRIC_COLUMNS]
    return _table(head, rows)


def _complete_cell(r: Run) -> str:
    return {True: 'yes', False: 'NO', None: 'unknown'}[r.complete]


def _model_params(cfg: dict) -> dict | None:
    """The beam-model part of the stored plant parameters (node settings such as the
    duration differ between runs of one plant)."""
    from .model import MODEL_PARAMS
    plant = cfg.get('plant')
    if not isinstance(plant, dict):
        return None
    return {k: v for k, v in plant.items() if k in MODEL_PARAMS} or None


def run_labels(runs: Sequence[Run], limit: int = 3) -> list[str]:
    """A legend label per run that says what tells it apart from the others: the controller,
    then (for runs that share it) up to ``limit`` configuration entries that differ between
    those runs (comparison.differences: bookkeeping left out, one name for a parameter the
    nodes agree on), else the bag's name."""
    from .comparison import differences
    from .plots import controller_label
    labels = [controller_label(r.controller) for r in runs]
    groups: dict[str, list[int]] = {}
    for i, r in enumerate(runs):
        groups.setdefault(r.controller, []).append(i)
    for members in groups.values():
        if len(members) < 2:
            continue
        diffs = [d for d in differences([runs[i] for i in members])
                 if d['name'] not in ('controller', 'disturbance')][:limit]
        for j, i in enumerate(members):
            items = [f"{d['name']}={short_value(d['values'][j])}" for d in diffs]
            labels[i] = ', '.join([labels[i]] + items)
    for i, label in enumerate(labels):
        if labels.count(label) > 1:
            labels[i] = f'{label} ({os.path.basename(os.path.normpath(runs[i].bag))})'
    return labels


def labels_by_disturbance(runs: Sequence[Run]) -> dict[int, str]:
    """{id(run): run_labels label} within each disturbance (the figures are drawn per
    disturbance, so what differs is said within one)."""
    groups: dict[str, list[Run]] = {}
    for r in runs:
        groups.setdefault(r.disturbance, []).append(r)
    return {id(r): label for members in groups.values()
            for r, label in zip(members, run_labels(members))}


def write_outputs(result: Analysis, out_dir: str, frf_x: float | None = None,
                  final_dir: str | None = None, points=None, workers: int = 1) -> None:
    """metrics.md, metrics.json and PNG figures into ``out_dir`` (created), the figures drawn
    by ``workers`` processes (figures.Drawings).

    ``final_dir``: where ``out_dir`` will be once its output is put in place
    (outputs.OutputDir builds a replacement under a staging directory); the
    paths in ``result.outputs``, metrics.json and the messages name it.
    """
    from .metrics import DEFINITIONS, SENSOR_DEFINITIONS
    from .outputs import relocate

    final = final_dir or out_dir

    def shown(path: str) -> str:
        return relocate(path, out_dir, final)

    os.makedirs(out_dir, exist_ok=True)
    runs = result.runs
    from .figures import write_analysis_figures

    def warn(message: str) -> None:
        result.problems.append(Problem(final, message, False))

    def fatal(message: str) -> None:
        result.problems.append(Problem(final, message, True))

    with_plant = [r for r in runs if _model_params(r.config)]
    if runs and not with_plant:
        warn(f'{final}: no plant parameters in any bag; deflection, frequency responses and '
             'mode shapes not drawn')
    if with_plant and any(_model_params(r.config) != _model_params(with_plant[0].config)
                          for r in with_plant[1:]):
        warn(f'{final}: the bags hold different plants; model figures use the plant of '
             f'{with_plant[0].bag}')
    result.outputs += [shown(p) for p in write_analysis_figures(
        runs, labels_by_disturbance(runs), out_dir, frf_x, points, warn, fatal, workers)]

    md_path = os.path.join(out_dir, 'metrics.md')
    with open(md_path, 'w', encoding='utf-8') as f:
        f.write('# Run metrics\n\n')
        f.write(markdown_table(runs))
        if any(r.segments for r in runs):
            f.write('\n## Between parameter switches\n\n')
            f.write(segments_table(runs))
        f.write('\nPer-mode values are listed mode 1 first; per-actuator values actuator 1 first.\n\n')
        defined = {**DEFINITIONS, **(SENSOR_DEFINITIONS if any(r.q is None for r in runs) else {})}
        for key, text in defined.items():
            f.write(f'- `{key}`: {text}\n')
        if any(r.truncated for r in runs):
            f.write('\nTruncated bags (writer killed) are analysed up to their last complete chunk.\n')
        if any(r.damaged for r in runs):
            f.write('\nDamaged bags are analysed without the byte ranges the reader skipped '
                    '(one warning each).\n')
        unsure = [r for r in runs if r.complete is not True]
        if unsure:
            f.write('\n## Incomplete or unchecked recordings\n\n')
            for r in unsure:
                word = 'incomplete' if r.complete is False else 'not checked'
                f.write(f'- `{os.path.basename(os.path.normpath(r.bag))}` ({word}): '
                        + '; '.join(r.problems) + '\n')
    json_path = os.path.join(out_dir, 'metrics.json')
    result.outputs += [shown(md_path), shown(json_path)]
    doc = result.to_dict()
    for entry in doc['runs'] + doc['problems']:
        entry['bag'] = shown(entry['bag'])   # a study's own bags
    with open(json_path, 'w', encoding='utf-8') as f:
        f.write(json.dumps(doc, indent=2, allow_nan=False) + '\n')


def _q_unit(cfg: dict) -> str:
    plant = _model_params(cfg) or {}
    normalized = plant.get('beam.mass_normalized', True)
    # Mass-normalised shapes carry kg^-1/2, so q carries m kg^1/2.
    return 'm·kg^1/2' if normalized else 'm'

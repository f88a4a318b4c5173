"""Studies: a matrix of runs (controllers x disturbances), recorded, analysed and reported.

A study is a YAML file (shipped ones: ``config/study_<name>.yaml``, so
``--study paper`` is ``config/study_paper.yaml``). Schema::

    study:
      name: paper                      # optional, default: the file name without study_
      title: ...                       # optional, the report's heading
      description: ...                 # optional, one paragraph in the report
      params_files: [beam.yaml, plant.yaml]   # ROS 2 parameter files for every run, in order
      mode: lockstep                   # optional (lockstep | realtime), default from the files
      rate: 1000.0                     # optional, Hz, default from the files
      duration: 3.0                    # optional, s, default for every run (3.0)
      runs:                            # one bag each, run in this order
        - controller: pd               # preset: controller_<name>.yaml
          disturbance: impulse         # preset: disturbance_<name>.yaml
          duration: 3.0                # optional, s
          params_files: [extra.yaml]   # optional, after the presets
          name: pd_impulse             # optional, default <controller>_<disturbance>; the bag is OUT/<name>

Unknown keys are errors (a typo must not silently change a study). Relative
file names are looked up next to the study file first, then in the package's
config directory (:func:`config_dir`). Each run's parameter files are, in
order (later files win, as repeated ``--params-file``): the study's
``params_files``, ``controller_<c>.yaml``, ``disturbance_<d>.yaml``, the run's
``params_files``; ``rate``, ``mode`` and ``duration`` then apply to every node
that has them (like the command line's options). Preset names are the files
that exist: an unknown one is a one-line error listing the allowed names.

Running (:func:`run_study`): every run goes through the ROS 2 graph
(``cli_run.run_and_analyze``: four node processes, lockstep by default) or,
with ``in_process``, through ``simulate_config`` + ``recording.write_simulation_bag``
(the same loop semantics, no ROS processes). One bag per run under
``OUT/<name>``. Then ``analysis.analyze_bags(bags, out_dir=OUT)`` writes
metrics.md, metrics.json and the figures into OUT, and the study writes
``OUT/study.json`` (every number) and, last, ``OUT/report.md``, each through a
temporary file and a rename. **The study is complete if and only if
report.md exists**: a failing run stops the study, leaves no report.md (and
no study.json) and writes ``OUT/FAILED`` naming the run and the node errors.
``OUT/.smartbeam-study`` marks the directory as a study output; ``--overwrite``
replaces only such a directory (or an empty one), never another directory.

Verdict on the paper's two claims (:func:`evaluate_claims`), computed from
the metrics of the controlled modes (modes 1..min(N_plant, N_controller)):

- Claim 1, under each transient disturbance (impulse): PSMC+AAC is **better**
  than PD when, in every controlled mode, its q_rms is at least
  ``BETTER_MARGIN`` (5 %) lower than PD's and its settling time is not worse
  (at most ``SETTLING_TOLERANCE`` (5 %) or 2 samples longer; not settled in the
  record is worse). They are **comparable** when every q_rms is within
  ``COMPARABLE_MARGIN`` (10 %) and every settling time within 10 % (or 2
  samples). The claim is reproduced only if "better" holds.
- Claim 2, under each persistent disturbance (sine): PSMC+AAC and PD are
  **comparable** when q_rms and the steady-state amplitude of every
  controlled mode are within 10 %. The claim is reproduced if so.

The report explains the outcome with numbers from the PSMC+AAC bag's
controller diagnostics (how often the sliding force saturated, max |f|/U, the
size of the compensator xi_hat and of one adaptation step |Delta W| <=
max|Delta e|/Q), and, when present, what a model mismatch changes (alpha, mu,
omega of the controller's model against the plant's) and what happens to the
plant modes the controller does not model (spillover).
"""
from __future__ import annotations

import datetime
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Sequence

from .analysis import jsonable
from .params import ConfigError, read_yaml

STUDY_PREFIX = 'study_'
CONTROLLER_PREFIX = 'controller_'
DISTURBANCE_PREFIX = 'disturbance_'
DEFAULT_STUDY = 'paper'
DEFAULT_OUT = os.path.join('bags', 'study')
DEFAULT_RUN_DURATION = 3.0
MARKER = '.smartbeam-study'
FAILED = 'FAILED'
REPORT = 'report.md'
STUDY_JSON = 'study.json'

# Verdict thresholds (module docstring).
BETTER_MARGIN = 0.05
COMPARABLE_MARGIN = 0.10
SETTLING_TOLERANCE = 0.05
SETTLING_SAMPLES = 2

PAPER_REFERENCE = ('"Proxy-Based Sliding Mode Vibration Control with an Adaptive Approximation '
                   'Compensator for Euler-Bernoulli Smart Beams" (PSMC+AAC vs PD on a simply '
                   'supported beam with two piezo patches)')

_STUDY_KEYS = ('name', 'title', 'description', 'params_files', 'mode', 'rate', 'duration', 'runs')
_RUN_KEYS = ('controller', 'disturbance', 'duration', 'params_files', 'name')
_NAME_RE = re.compile(r'^[A-Za-z0-9_.-]+$')

CONTROLLER_NAMES = {'off': 'open loop', 'pd': 'PD', 'psmc_aac': 'PSMC+AAC'}


# ------------------------------------------------------------- locations
def repo_config_dir() -> str | None:
    """config/ of the source tree this module was imported from, if it is one."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cfg = os.path.join(root, 'config')
    if os.path.isdir(cfg) and os.path.isfile(os.path.join(root, 'package.xml')):
        return cfg
    return None


def share_config_dir() -> str | None:
    """share/smartbeam_ros/config of an installed package (ament index), if any."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory('smartbeam_ros'), 'config')
    except Exception:  # noqa: BLE001 - no AMENT_PREFIX_PATH, not installed, no ament_index
        return None
    return path if os.path.isdir(path) else None


def config_dir() -> str:
    """Where the presets and studies are.

    The source tree's config/ when this package is imported from a checkout
    (the development venv's editable install, a colcon --symlink-install),
    because an installed copy may be older than the files being edited;
    otherwise the installed share/smartbeam_ros/config found through the
    ament index (colcon build, a full ROS 2 install).
    """
    for path in (repo_config_dir(), share_config_dir()):
        if path:
            return path
    raise ConfigError('config directory of smartbeam_ros not found (neither config/ next to the '
                      'package nor share/smartbeam_ros/config on AMENT_PREFIX_PATH)')


def _names(prefix: str, dirs: Sequence[str]) -> list[str]:
    names = set()
    for d in dirs:
        try:
            entries = os.listdir(d)
        except OSError:
            continue
        for f in entries:
            if f.startswith(prefix) and f.endswith('.yaml'):
                names.add(f[len(prefix):-len('.yaml')])
    return sorted(names)


def available_studies() -> list[str]:
    return _names(STUDY_PREFIX, [config_dir()])


def available_presets(kind: str, extra_dirs: Sequence[str] = ()) -> list[str]:
    """Preset names of ``kind`` ('controller' or 'disturbance')."""
    prefix = CONTROLLER_PREFIX if kind == 'controller' else DISTURBANCE_PREFIX
    return _names(prefix, list(extra_dirs) + [config_dir()])


def find_study(name_or_path: str) -> str:
    """A study file from a name (config/study_<name>.yaml) or a path."""
    text = str(name_or_path)
    looks_like_path = os.sep in text or text.endswith(('.yaml', '.yml'))
    if os.path.isfile(text):
        return os.path.abspath(text)
    if looks_like_path:
        raise ConfigError(f'study file {text} not found; allowed: a study name ('
                          + ', '.join(available_studies()) + ') or an existing study file')
    path = os.path.join(config_dir(), f'{STUDY_PREFIX}{text}.yaml')
    if os.path.isfile(path):
        return path
    raise ConfigError(f'study {text!r} is unknown; allowed: one of ' + ', '.join(available_studies())
                      + ', or a study file path')


def _find_file(name: str, dirs: Sequence[str], what: str) -> str:
    if os.path.isabs(name):
        if os.path.isfile(name):
            return name
        raise ConfigError(f'{what}: parameter file {name} not found')
    for d in dirs:
        p = os.path.join(d, name)
        if os.path.isfile(p):
            return os.path.abspath(p)
    raise ConfigError(f'{what}: parameter file {name} not found (looked in {", ".join(dirs)})')


# ------------------------------------------------------------- study file
@dataclass
class RunSpec:
    name: str
    controller: str          # preset name
    disturbance: str         # preset name
    duration: float
    param_files: list[str]   # every file of the run, in order (absolute)
    extra_files: list[str] = field(default_factory=list)


@dataclass
class Study:
    name: str
    path: str
    title: str
    description: str
    params_files: list[str]
    mode: str | None
    rate: float | None
    duration: float
    runs: list[RunSpec]

    def to_dict(self) -> dict:
        return {'name': self.name, 'path': self.path, 'title': self.title,
                'description': self.description, 'params_files': list(self.params_files),
                'mode': self.mode, 'rate': self.rate, 'duration': self.duration,
                'runs': [{'name': r.name, 'controller': r.controller, 'disturbance': r.disturbance,
                          'duration': r.duration, 'param_files': list(r.param_files)}
                         for r in self.runs]}


def _positive(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value <= 0:
        raise ConfigError(f'{what} = {value!r} is invalid; allowed: a number > 0')
    return float(value)


def _file_list(value, what: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise ConfigError(f'{what} = {value!r} is invalid; allowed: a list of file names')
    return list(value)


def _unknown(d: dict, allowed: Sequence[str], what: str) -> None:
    extra = sorted(set(d) - set(allowed))
    if extra:
        raise ConfigError(f'{what}: unknown key {extra[0]!r}; allowed: ' + ', '.join(allowed))


def load_study(name_or_path: str) -> Study:
    """Parse and check a study file (presets and files must exist); raises ConfigError."""
    from .runconfig import MODES
    path = find_study(name_or_path)
    where = f'study file {path}'
    doc = read_yaml(path, where)
    if not isinstance(doc, dict) or not isinstance(doc.get('study'), dict):
        raise ConfigError(f'{where}: expected a mapping with a "study" key (see smartbeam_ros/study.py)')
    _unknown(doc, ('study',), where)
    s = doc['study']
    _unknown(s, _STUDY_KEYS, where)
    base = os.path.basename(path)
    stem = base[:-5] if base.endswith('.yaml') else os.path.splitext(base)[0]
    name = str(s.get('name') or (stem[len(STUDY_PREFIX):] if stem.startswith(STUDY_PREFIX) else stem))
    dirs = [os.path.dirname(path), config_dir()]
    dirs = list(dict.fromkeys(dirs))
    common = [_find_file(n, dirs, where) for n in _file_list(s.get('params_files'), f'{where}: params_files')]
    mode = s.get('mode')
    if mode is not None and mode not in MODES:
        raise ConfigError(f'{where}: mode {mode!r} is invalid; allowed: one of ' + ', '.join(MODES))
    rate = _positive(s['rate'], f'{where}: rate') if s.get('rate') is not None else None
    duration = _positive(s.get('duration', DEFAULT_RUN_DURATION), f'{where}: duration')
    runs_raw = s.get('runs')
    if not isinstance(runs_raw, list) or not runs_raw:
        raise ConfigError(f'{where}: runs is missing or empty; allowed: a list of '
                          '{controller, disturbance, ...}')
    controllers = available_presets('controller', dirs[:1])
    disturbances = available_presets('disturbance', dirs[:1])
    runs: list[RunSpec] = []
    seen: set[str] = set()
    for i, r in enumerate(runs_raw, 1):
        rw = f'{where}: run {i}'
        if not isinstance(r, dict):
            raise ConfigError(f'{rw} is not a mapping; allowed: {{controller, disturbance, ...}}')
        _unknown(r, _RUN_KEYS, rw)
        c, d = r.get('controller'), r.get('disturbance')
        if isinstance(c, bool):  # YAML 1.1 reads a bare off as false
            c = 'off' if c is False else 'on'
        if c not in controllers:
            raise ConfigError(f'{rw}: controller preset {c!r} is unknown; allowed: one of '
                              + ', '.join(controllers))
        if d not in disturbances:
            raise ConfigError(f'{rw}: disturbance preset {d!r} is unknown; allowed: one of '
                              + ', '.join(disturbances))
        run_name = str(r.get('name') or f'{c}_{d}')
        if not _NAME_RE.match(run_name) or run_name in (REPORT, STUDY_JSON, FAILED, MARKER):
            raise ConfigError(f'{rw}: name {run_name!r} is invalid; allowed: letters, digits, _ . -')
        if run_name in seen:
            raise ConfigError(f'{rw}: name {run_name!r} is used twice; allowed: a unique name per run '
                              '(set name: for repeated controller/disturbance pairs)')
        seen.add(run_name)
        extra = [_find_file(n, dirs, rw) for n in _file_list(r.get('params_files'), f'{rw}: params_files')]
        files = (common + [_find_file(f'{CONTROLLER_PREFIX}{c}.yaml', dirs, rw),
                           _find_file(f'{DISTURBANCE_PREFIX}{d}.yaml', dirs, rw)] + extra)
        dur = _positive(r['duration'], f'{rw}: duration') if r.get('duration') is not None else duration
        runs.append(RunSpec(run_name, c, d, dur, files, extra))
    return Study(name=name, path=path, title=str(s.get('title') or f'Study {name}'),
                 description=str(s.get('description') or '').strip(), params_files=common,
                 mode=mode, rate=rate, duration=duration, runs=runs)


def build_configs(study: Study) -> list:
    """One RunConfig per run (validated; raises ConfigError naming the run)."""
    from .runconfig import build_run_config
    cfgs = []
    for r in study.runs:
        try:
            cfg = build_run_config(sample_rate=study.rate, duration=r.duration, mode=study.mode,
                                   param_files=r.param_files)
        except ConfigError as exc:
            raise ConfigError(f'study {study.name}, run {r.name}: {exc}') from None
        cfgs.append(cfg)
    return cfgs


# ------------------------------------------------------------- output dir
def prepare_study_output(out: str, overwrite: bool) -> str:
    """Create OUT (refusing an existing one without --overwrite, and any non-study one)."""
    from .cli_common import prepare_output
    path = os.path.abspath(out)
    if os.path.lexists(path) and overwrite:
        if not os.path.isdir(path) or os.path.islink(path):
            raise ConfigError(f'output {path} exists and is not a study directory; '
                              'allowed: a new path, or a directory a study wrote')
        try:
            entries = os.listdir(path)
        except OSError as exc:
            raise ConfigError(f'output {path}: cannot read ({exc.strerror})') from None
        if entries and MARKER not in entries:
            raise ConfigError(f'output {path} exists and was not written by smartbeam study '
                              f'(no {MARKER}); refusing to delete it; allowed: a new path')
    try:
        path = prepare_output(path, overwrite)
        os.makedirs(path)
        with open(os.path.join(path, MARKER), 'w', encoding='utf-8') as f:
            f.write('smartbeam study output; complete when report.md exists\n')
    except OSError as exc:
        raise ConfigError(f'output {path}: cannot create ({exc.strerror or exc})') from None
    return path


def _atomic_write(path: str, text: str) -> None:
    tmp = f'{path}.tmp{os.getpid()}'
    with open(tmp, 'w', encoding='utf-8') as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


# ------------------------------------------------------------- running
def _run_in_process(cfg, bag: str) -> dict:
    from .cli_simulate import simulate_config
    from .recording import write_simulation_bag
    t0 = time.monotonic()
    result, metrics = simulate_config(cfg)
    write_simulation_bag(result, bag, cfg.to_dict('study (in-process)'))
    return {'ok': True, 'errors': [], 'metrics': metrics, 'wall_time_s': time.monotonic() - t0}


def run_study(study: Study, out: str, overwrite: bool = False, domain_id: int | None = None,
              in_process: bool = False, stream=None, out_stream=None) -> dict:
    """Run every run, analyse, write study.json and report.md. Returns the summary dict.

    Raises ConfigError for bad input (before anything is written). A failing
    run stops the study: the returned dict has ``ok`` False and ``errors``.
    """
    from .cli_run import progress_printer, run_and_analyze
    stream = stream or sys.stderr
    cfgs = build_configs(study)
    out = prepare_study_output(out, overwrite)
    n = len(study.runs)
    how = 'in-process simulation' if in_process else f'ROS 2 graph ({cfgs[0].mode})'
    print(f'study {study.name}: {n} runs, {how}, output {out}', file=stream, flush=True)
    started = time.monotonic()
    t_start = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
    records = []
    for i, (spec, cfg) in enumerate(zip(study.runs, cfgs), 1):
        bag = os.path.join(out, spec.name)
        label = f'[{i}/{n}] {spec.name}'
        print(f'{label}: controller {cfg.controller}, disturbance {cfg.disturbance}, '
              f'{cfg.duration:g} s at {cfg.sample_rate:g} Hz ({cfg.n_steps} steps)', file=stream, flush=True)
        try:
            if in_process:
                status = _run_in_process(cfg, bag)
            else:
                status = run_and_analyze(cfg, bag, domain_id, progress_printer(label, stream), None)
        except ConfigError as exc:
            status = {'ok': False, 'errors': [str(exc)]}
        except Exception as exc:  # noqa: BLE001 - report which run failed, never half a study
            status = {'ok': False, 'errors': [f'{exc.__class__.__name__}: {exc}'.splitlines()[0]]}
        if not status.get('ok') or not status.get('metrics'):
            errors = status.get('errors') or ['no metrics (the bag could not be analysed)']
            return _fail(out, study, i, spec, errors, stream)
        for warning in status.get('warnings') or []:
            print(f'{label}: warning: {warning}', file=stream, flush=True)
        wall = status.get('wall_time_s') or 0.0
        q_rms = status['metrics']['q_rms']
        print(f'{label}: done in {wall:.1f} s (q_rms ' + ', '.join(f'{v:.3g}' for v in q_rms) + ')',
              file=stream, flush=True)
        records.append({'spec': spec, 'cfg': cfg, 'bag': bag, 'wall_time_s': wall})

    print(f'analysis: metrics table and figures into {out}', file=stream, flush=True)
    from .analysis import analyze_bags
    analysis = analyze_bags([r['bag'] for r in records], out_dir=out)
    fatal = [p.message for p in analysis.problems if p.fatal]
    if fatal or len(analysis.runs) != len(records):
        return _fail(out, study, None, None, fatal or ['analysis lost a run'], stream)
    by_bag = {os.path.abspath(r.bag): r for r in analysis.runs}
    rows = []
    for rec in records:
        arun = by_bag.get(os.path.abspath(rec['bag']))
        if arun is None:
            return _fail(out, study, None, None, [f'analysis has no result for {rec["bag"]}'], stream)
        rows.append(_row(rec, arun, out))
    verdict = evaluate_claims(rows)
    extras = {'mismatch': model_mismatch(rows), 'spillover': spillover(rows)}
    summary = {
        'study': study.to_dict(),
        'execution': 'in_process' if in_process else 'graph',
        'out': out,
        'started_utc': t_start,
        'wall_time_s': None,
        'thresholds': {'better_margin': BETTER_MARGIN, 'comparable_margin': COMPARABLE_MARGIN,
                       'settling_tolerance': SETTLING_TOLERANCE, 'settling_samples': SETTLING_SAMPLES},
        'runs': [_public(r) for r in rows],
        'verdict': verdict,
        'mismatch': extras['mismatch'],
        'spillover': extras['spillover'],
        'figures': [os.path.relpath(p, out) for p in analysis.outputs if p.endswith('.png')],
        'analysis_outputs': [os.path.relpath(p, out) for p in analysis.outputs],
        'analysis_warnings': [p.message for p in analysis.problems if not p.fatal],
        'ok': True,
        'errors': [],
    }
    summary['wall_time_s'] = time.monotonic() - started
    text = render_report(summary, rows)
    _atomic_write(os.path.join(out, STUDY_JSON), json.dumps(jsonable(summary), indent=2,
                                                             allow_nan=False) + '\n')
    _atomic_write(os.path.join(out, REPORT), text)
    print(f'report: {os.path.join(out, REPORT)} ({summary["wall_time_s"]:.0f} s in total)',
          file=out_stream or sys.stdout, flush=True)
    return summary


def _fail(out, study, i, spec, errors, stream) -> dict:
    where = f'run {i}/{len(study.runs)} {spec.name}' if spec is not None else 'analysis'
    lines = [f'study {study.name}: {where} failed'] + [f'  {e}' for e in errors]
    try:
        _atomic_write(os.path.join(out, FAILED), '\n'.join(lines) + '\n')
    except OSError:
        pass
    for name in (REPORT, STUDY_JSON):
        try:
            os.remove(os.path.join(out, name))
        except OSError:
            pass
    return {'ok': False, 'failed': where, 'errors': [f'{where} failed: {e}' for e in errors],
            'out': out}


# ------------------------------------------------------------- per-run numbers
def _row(rec: dict, arun, out: str) -> dict:
    cfg = rec['cfg']
    spec: RunSpec = rec['spec']
    config = arun.config or {}
    plant_p = config.get('plant') or cfg.plant
    ctrl_p = config.get('controller_params') or cfg.controller_params
    dist_info = config.get('disturbance_info') or cfg.build_disturbance().describe()
    row = {
        'name': spec.name,
        'controller': arun.controller,
        'controller_preset': spec.controller,
        'disturbance': spec.disturbance,
        'disturbance_kind': dist_info.get('kind'),
        'disturbance_info': dist_info,
        'bag': os.path.relpath(arun.bag, out),
        'param_files': [_short(p) for p in spec.param_files],
        'mode': arun.mode,
        'sample_rate': arun.sample_rate,
        'duration': cfg.duration,
        'samples': arun.samples,
        'truncated': arun.truncated,
        'wall_time_s': rec['wall_time_s'],
        'n_modes_plant': int(plant_p.get('beam.num_modes', 2)),
        'n_modes_controller': int(ctrl_p.get('beam.num_modes', 2)),
        'metrics': arun.metrics,
        'diagnostics': None,
        'stability': None,
        '_plant_params': plant_p,
        '_controller_params': ctrl_p,
        '_disturbance_params': config.get('disturbance_params') or cfg.disturbance_params,
    }
    try:
        row['stability'] = _stability(plant_p, ctrl_p, arun.sample_rate or cfg.sample_rate)
    except Exception as exc:  # noqa: BLE001 - a report detail, never a reason to fail
        row['stability'] = {'error': str(exc)}
    if arun.controller == 'psmc_aac':
        try:
            row['diagnostics'] = psmc_diagnostics(arun.bag, ctrl_p)
        except Exception as exc:  # noqa: BLE001
            row['diagnostics'] = {'error': f'{exc.__class__.__name__}: {exc}'}
    return row


def _public(row: dict) -> dict:
    out = {k: v for k, v in row.items() if not k.startswith('_')}
    out['parameters'] = {'plant_node': row['_plant_params'], 'controller_node': row['_controller_params'],
                         'disturbance_node': row['_disturbance_params']}
    return out


def _short(path: str) -> str:
    try:
        cdir = config_dir()
    except ConfigError:
        return path
    if os.path.dirname(os.path.abspath(path)) == os.path.abspath(cdir):
        return 'config/' + os.path.basename(path)
    return path


def _stability(plant_p: dict, ctrl_p: dict, rate: float) -> dict | None:
    from .controllers import closed_loop_spectral_radius
    from .model import BeamModel
    rho = closed_loop_spectral_radius(BeamModel(plant_p), BeamModel(ctrl_p), ctrl_p, 1.0 / rate)
    if rho is None:
        return None
    return {'spectral_radius': rho, 'stable': rho < 1.0,
            'note': 'sampled linear loop on the full plant'
                    + (' (PSMC linear region)' if ctrl_p.get('controller_type') == 'psmc_aac' else '')}


def psmc_diagnostics(bag: str, ctrl_p: dict) -> dict:
    """What the PSMC+AAC did, from the bag's controller diagnostics and sensor voltages."""
    import numpy as np
    from . import topics
    from .bag import BagReader
    from .model import BeamModel
    from .params import per_mode
    reader = BagReader(bag)
    arr = reader.arrays_many([topics.DIAGNOSTICS, topics.SENSOR])
    _, D = arr[topics.DIAGNOSTICS]
    _, VS = arr[topics.SENSOR]
    cm = BeamModel(ctrl_p)
    N = cm.n_modes
    rows = {name: D[:, i * N:(i + 1) * N] for i, name in enumerate(topics.DIAGNOSTIC_ROWS)}
    U = np.array(per_mode(ctrl_p['psmc.u'], N, 'psmc.u'), dtype=float)
    Q = np.array(per_mode(ctrl_p['aac.q'], N, 'aac.q'), dtype=float)
    f = np.abs(rows['sliding_force'])
    xi = np.abs(rows['compensator'])
    u = np.abs(rows['modal_command'])
    sat = rows['saturated'] > 0.5
    e = -(np.linalg.pinv(cm.alpha) @ VS.T).T
    de = np.abs(np.diff(e, axis=0)) if len(e) > 1 else np.zeros((1, N))
    max_u = u.max(axis=0)
    return {
        'samples': int(len(D)),
        'saturated_fraction': [float(v) for v in sat.mean(axis=0)],
        'saturated_any_fraction': float(sat.any(axis=1).mean()),
        'max_f_over_U': [float(v) for v in (f.max(axis=0) / U)],
        'U': [float(v) for v in U],
        'Q': [float(v) for v in Q],
        'aac_enabled': bool(ctrl_p.get('aac.enabled', True)),
        'max_xi_hat': [float(v) for v in xi.max(axis=0)],
        'max_u': [float(v) for v in max_u],
        'xi_hat_over_u': [float(a / b) if b > 0 else 0.0 for a, b in zip(xi.max(axis=0), max_u)],
        'max_delta_e': [float(v) for v in de.max(axis=0)],
        'max_weight_step': [float(v) for v in (de.max(axis=0) / Q)],
    }


# ------------------------------------------------------------- verdicts
def _controlled(row) -> int:
    return min(row['n_modes_plant'], row['n_modes_controller'])


def _ratio(a, b):
    if a is None or b is None or not b:
        return None
    return a / b


def _settling_cmp(ts_new, ts_ref, rate: float, rel: float) -> bool:
    """True when ts_new is not worse than ts_ref (within rel or SETTLING_SAMPLES samples)."""
    if ts_new is None:
        return ts_ref is None
    if ts_ref is None:
        return True
    return ts_new <= ts_ref + max(rel * ts_ref, SETTLING_SAMPLES / rate)


def _settling_close(a, b, rate: float) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return abs(a - b) <= max(COMPARABLE_MARGIN * max(a, b), SETTLING_SAMPLES / rate)


def _find(rows, controller, disturbance):
    for r in rows:
        if r['controller'] == controller and r['disturbance'] == disturbance:
            return r
    return None


def _pct(r) -> str:
    return '-' if r is None else f'{100.0 * (r - 1.0):+.3g} %'


def evaluate_claims(rows: list[dict]) -> dict:
    """Both claims, per disturbance that has a pd and a psmc_aac run (module docstring)."""
    disturbances = list(dict.fromkeys(r['disturbance'] for r in rows))
    claim1, claim2 = [], []
    for d in disturbances:
        pd, ps = _find(rows, 'pd', d), _find(rows, 'psmc_aac', d)
        off = _find(rows, 'off', d)
        if pd is None or ps is None:
            continue
        n = min(_controlled(pd), _controlled(ps))
        rate = pd['sample_rate'] or 1000.0
        mp, ms = pd['metrics'], ps['metrics']
        r_rms = [_ratio(ms['q_rms'][i], mp['q_rms'][i]) for i in range(n)]
        r_peak = [_ratio(ms['q_peak'][i], mp['q_peak'][i]) for i in range(n)]
        r_v = [_ratio(a, b) for a, b in zip(ms['v_rms'], mp['v_rms'])]
        item = {'disturbance': d, 'controlled_modes': n, 'q_rms_ratio': r_rms, 'q_peak_ratio': r_peak,
                'v_rms_ratio': r_v}
        if off is not None:
            mo = off['metrics']
            item['pd_vs_open_loop_q_rms'] = [_ratio(mp['q_rms'][i], mo['q_rms'][i]) for i in range(n)]
            item['psmc_vs_open_loop_q_rms'] = [_ratio(ms['q_rms'][i], mo['q_rms'][i]) for i in range(n)]
        valid = [r for r in r_rms if r is not None]
        if not valid:
            item.update(outcome='not evaluated', reproduced=None,
                        reason='q_rms of PD is zero (no disturbance?)')
        elif ps['disturbance_kind'] == 'sine' or ps['disturbance_info'].get('period'):
            r_ss = [_ratio(ms['steady_state_amplitude'][i], mp['steady_state_amplitude'][i])
                    for i in range(n)]
            item['steady_state_ratio'] = r_ss
            both = [r for r in valid + r_ss if r is not None]
            comparable = all(abs(r - 1.0) <= COMPARABLE_MARGIN for r in both)
            if comparable:
                outcome = 'comparable'
            elif all(r < 1.0 for r in both):
                outcome = 'PSMC+AAC better'
            elif all(r > 1.0 for r in both):
                outcome = 'PD better'
            else:
                outcome = 'mixed'
            item.update(outcome=outcome, reproduced=comparable)
            claim2.append(item)
        else:
            ts_p, ts_s = mp['settling_time_s'][:n], ms['settling_time_s'][:n]
            item['settling_pd'], item['settling_psmc'] = ts_p, ts_s
            settle_ok = [_settling_cmp(ts_s[i], ts_p[i], rate, SETTLING_TOLERANCE) for i in range(n)]
            settle_close = [_settling_close(ts_s[i], ts_p[i], rate) for i in range(n)]
            better = all(r is not None and r <= 1.0 - BETTER_MARGIN for r in r_rms) and all(settle_ok)
            comparable = all(abs(r - 1.0) <= COMPARABLE_MARGIN for r in valid) and all(settle_close)
            worse = any(r >= 1.0 + BETTER_MARGIN for r in valid) or not all(settle_ok)
            if better:
                outcome = 'PSMC+AAC better'
            elif comparable:
                outcome = 'comparable'
            elif worse:
                outcome = 'PSMC+AAC worse'
            else:
                outcome = 'mixed'
            item.update(outcome=outcome, reproduced=better, settling_not_worse=settle_ok)
            claim1.append(item)
        item['why'] = _why(item, pd, ps)
    return {
        'claim1': {'text': 'PSMC+AAC damps the impulse response better than PD',
                   'criterion': f'PSMC+AAC q_rms at least {BETTER_MARGIN:.0%} lower than PD in every '
                                f'controlled mode and settling time not worse (within '
                                f'{SETTLING_TOLERANCE:.0%} or {SETTLING_SAMPLES} samples)',
                   'results': claim1,
                   'reproduced': (all(c['reproduced'] for c in claim1) if claim1 else None)},
        'claim2': {'text': 'PSMC+AAC and PD are comparable under the sine (no clear superiority)',
                   'criterion': f'q_rms and steady-state amplitude of every controlled mode within '
                                f'{COMPARABLE_MARGIN:.0%}',
                   'results': claim2,
                   'reproduced': (all(c['reproduced'] for c in claim2) if claim2 else None)},
    }


def _why(item: dict, pd: dict, ps: dict) -> str:
    diag = ps.get('diagnostics') or {}
    if not diag or 'error' in diag:
        return 'no controller diagnostics in the PSMC+AAC bag'
    n = item['controlled_modes']
    sat = diag['saturated_fraction'][:n]
    fmax = diag['max_f_over_U'][:n]
    parts = []
    if max(sat) == 0.0:
        parts.append('the PSMC sliding force never saturated (max |f|/U = '
                     + ', '.join(f'{v:.3g}' for v in fmax)
                     + ' per mode); while |f*| <= U the PSMC output equals the backward-Euler PD '
                       'output exactly (Kchi = Kp, same Kd)')
    else:
        parts.append('the PSMC sliding force saturated at U = '
                     + _same(diag['U'][:n], '{:g}') + ' in '
                     + ', '.join(f'{100 * v:.3g} %' for v in sat)
                     + ' of the samples (per mode); a saturated PSMC pushes with at most U where PD '
                       'keeps growing with the error (v_rms ratio PSMC+AAC/PD = '
                     + ', '.join('-' if v is None else f'{v:.3g}' for v in item['v_rms_ratio']) + ')')
    if diag.get('aac_enabled'):
        parts.append('the compensator stayed small: max |xi_hat| = '
                     + ', '.join(f'{v:.3g}' for v in diag['max_xi_hat'][:n])
                     + ' (' + ', '.join(f'{v:.2g}' for v in diag['xi_hat_over_u'][:n])
                     + ' of max |u|), because with Q = '
                     + _same(diag['Q'][:n], '{:g}')
                     + ' one adaptation step changes W by at most max|Delta e|/Q = '
                     + ', '.join(f'{v:.2g}' for v in diag['max_weight_step'][:n]))
    rr = [r for r in item['q_rms_ratio'] if r is not None]
    if rr:
        parts.append('so PSMC+AAC and PD differ in q_rms by ' + ', '.join(_pct(r) for r in item['q_rms_ratio']))
    return '; '.join(parts)


def model_mismatch(rows: list[dict]) -> dict | None:
    """What differs between the controller's own model and the plant (None when nothing)."""
    import numpy as np
    from .model import MODEL_PARAMS, BeamModel
    for row in rows:
        if row['controller'] not in ('pd', 'psmc_aac'):
            continue
        pp, cp = row['_plant_params'], row['_controller_params']
        diffs = {k: {'plant': pp.get(k), 'controller': cp.get(k)} for k in MODEL_PARAMS
                 if pp.get(k) != cp.get(k) and k != 'beam.num_modes'}
        if not diffs:
            continue
        plant, cm = BeamModel(pp), BeamModel(cp)
        n = min(plant.n_modes, cm.n_modes)

        def rel(a, b):
            a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
            scale = np.max(np.abs(b)) or 1.0
            return float(np.max(np.abs(a - b)) / scale)
        out = {'run': row['name'], 'differences': diffs,
               'alpha_rel_diff': rel(cm.alpha[:, :n], plant.alpha[:, :n]),
               'mu_rel_diff': rel(cm.mu[:n], plant.mu[:n]),
               'frequency_ratio': [float(a / b) for a, b in zip(cm.frequencies_hz[:n], plant.frequencies_hz[:n])],
               'plant_frequencies_hz': [float(v) for v in plant.frequencies_hz],
               'controller_frequencies_hz': [float(v) for v in cm.frequencies_hz]}
        same = out['alpha_rel_diff'] < 1e-9 and out['mu_rel_diff'] < 1e-9
        out['loop_unchanged'] = same
        changed = ', '.join(f'{k} = {v["controller"]!r} (plant {v["plant"]!r})' for k, v in diffs.items())
        freq = ', '.join(f'{100 * (r - 1):+.3g} %' for r in out['frequency_ratio'])
        if same:
            out['summary'] = (f'The controller\'s model differs from the plant in {changed}. That moves '
                              f'the controller model\'s natural frequencies by {freq}, but PD and '
                              'PSMC+AAC use only alpha and mu of their model (q = alpha^+ v_s, '
                              'v_a = mu^+ u), and those are unchanged (max relative difference '
                              f'{out["alpha_rel_diff"]:.1g} and {out["mu_rel_diff"]:.1g}: with '
                              'mass-normalised modes neither depends on the stiffness). The closed '
                              'loop is therefore the matched one, and every number equals the '
                              'matched study\'s: this mismatch does not test the AAC.')
        else:
            out['summary'] = (f'The controller\'s model differs from the plant in {changed}: its alpha '
                              f'differs by {100 * out["alpha_rel_diff"]:.3g} % and its mu by '
                              f'{100 * out["mu_rel_diff"]:.3g} % (relative to the largest entry), '
                              f'its natural frequencies by {freq}. The estimate alpha^+ v_s and the '
                              'applied modal force mu mu^+ u are scaled accordingly.')
        return out
    return None


def spillover(rows: list[dict]) -> dict | None:
    """Modes the plant has and the controller does not model (None when there are none)."""
    import numpy as np
    from .model import BeamModel
    extra = [r for r in rows if r['n_modes_plant'] > r['n_modes_controller']]
    if not extra:
        return None
    r0 = extra[0]
    plant, cm = BeamModel(r0['_plant_params']), BeamModel(r0['_controller_params'])
    nc, npl = cm.n_modes, plant.n_modes
    coupling = np.linalg.pinv(cm.alpha) @ plant.alpha        # q_hat = coupling q
    drive = plant.mu @ np.linalg.pinv(cm.mu)                 # plant modal force = drive u
    out = {'plant_modes': npl, 'controller_modes': nc,
           'uncontrolled_frequencies_hz': [float(v) for v in plant.frequencies_hz[nc:]],
           'observation_coupling': coupling.tolist(), 'control_coupling': drive.tolist(),
           'per_disturbance': []}
    for d in dict.fromkeys(r['disturbance'] for r in rows):
        off = _find(rows, 'off', d)
        if off is None:
            continue
        entry = {'disturbance': d, 'ratios_to_open_loop': {}}
        for c in ('pd', 'psmc_aac'):
            r = _find(rows, c, d)
            if r is None or r['n_modes_plant'] <= nc:
                continue
            entry['ratios_to_open_loop'][c] = {
                'q_rms': [_ratio(r['metrics']['q_rms'][i], off['metrics']['q_rms'][i]) for i in range(nc, npl)],
                'q_peak': [_ratio(r['metrics']['q_peak'][i], off['metrics']['q_peak'][i]) for i in range(nc, npl)],
            }
            if r.get('stability'):
                entry.setdefault('stability', {})[c] = r['stability']
        out['per_disturbance'].append(entry)
    worst = None
    for e in out['per_disturbance']:
        for c, r in e['ratios_to_open_loop'].items():
            for j, x in enumerate(r['q_rms']):
                if x is not None and (worst is None or x > worst[0]):
                    worst = (x, e['disturbance'], c, nc + 1 + j)
    radii = [st['spectral_radius'] for e in out['per_disturbance']
             for st in (e.get('stability') or {}).values() if st and 'spectral_radius' in st]
    text = []
    if worst is not None:
        who = [worst[2]]
        for e in out['per_disturbance']:
            for c, r in e['ratios_to_open_loop'].items():
                x = r['q_rms'][worst[3] - nc - 1]
                if e['disturbance'] == worst[1] and c != worst[2] and x is not None \
                        and abs(x / worst[0] - 1.0) < 0.01:
                    who.insert(0, c)
        names = ' and '.join(CONTROLLER_NAMES.get(c, c) for c in who)
        word = ('raise' if len(who) > 1 else 'raises') if worst[0] > 1 else ('lower' if len(who) > 1 else 'lowers')
        text.append(f'Largest effect on an unmodelled mode: under {worst[1]}, {names} {word} the q_rms '
                    f'of mode {worst[3]} to {worst[0]:.3g} times the open loop\'s')
    if radii:
        rho = max(radii)
        text.append(f'the sampled closed loop on the {npl}-mode plant has spectral radius {rho:.4f} '
                    + ('< 1, so spillover degrades but does not destabilise it at these gains'
                       if rho < 1 else '>= 1: spillover destabilises it'))
    out['summary'] = ('; '.join(text) + '.') if text else ''
    return out


# ------------------------------------------------------------- report
def _g(v, digits: int = 4) -> str:
    if v is None:
        return '-'
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, float):
        return f'{v:.{digits}g}'
    return str(v)


def _vals(vs, digits: int = 4) -> str:
    if vs is None:
        return '-'
    return ' / '.join(_g(v, digits) for v in vs)


def _dist_title(row) -> str:
    info = row['disturbance_info'] or {}
    p = row['_disturbance_params'] or {}
    kind = info.get('kind')
    if kind == 'impulse':
        return (f'impulse ({_g(p.get("disturbance.impulse.peak"))} N for '
                f'{_g(p.get("disturbance.impulse.width"))} s)')
    if kind == 'sine':
        return (f'sine ({_g(p.get("disturbance.sine.amplitude"))} N at '
                f'{_g(p.get("disturbance.sine.frequency"))} Hz)')
    return str(kind)


def metrics_table(rows: list[dict]) -> str:
    """The study's table: one row per run, per-mode values 'mode 1 / mode 2 / ...'."""
    head = ['run', 'controller', 'disturbance', 'q_peak', 'q_rms', 'settling (s)',
            'steady-state amp.', 'v_peak (V)', 'v_rms (V)']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for r in rows:
        m = r['metrics']
        transient = r['disturbance_info'].get('end_time') is not None
        cells = [r['name'], CONTROLLER_NAMES.get(r['controller'], r['controller']), r['disturbance'],
                 _vals(m['q_peak']), _vals(m['q_rms']),
                 _vals(m['settling_time_s']) if transient else 'n/a',
                 'n/a' if transient else _vals(m['steady_state_amplitude']),
                 _vals(m['v_peak']), _vals(m['v_rms'])]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


_FIGURE_CAPTIONS = (
    (re.compile(r'^modal_displacement_(.+)\.png$'), 'Modal displacements q_i(t), {d} (paper Fig. {fig})',
     {'impulse': '4', 'sine': '6'}),
    (re.compile(r'^actuator_voltage_(.+)\.png$'), 'Actuator voltages v_a(t), {d} (paper Fig. {fig})',
     {'impulse': '5', 'sine': '7'}),
)


def _caption(fname: str, rows) -> str:
    kinds = {r['disturbance']: r['disturbance_kind'] for r in rows}
    for rx, text, figs in _FIGURE_CAPTIONS:
        m = rx.match(fname)
        if m:
            d = m.group(1)
            fig = figs.get(kinds.get(d, d), '-')
            return text.format(d=d, fig=fig).replace(' (paper Fig. -)', '')
    if fname == 'frequency_response.png':
        return 'Deflection frequency response |G(x, jw)| at x = 0.3 L (paper Eq. 37, Section 3.1)'
    if fname == 'mode_shapes.png':
        return 'Mode shapes and patch positions (paper Section 3.1)'
    return fname


def _param_table(params: dict, names: Sequence[str], specs: dict) -> list[str]:
    lines = ['| parameter | value | unit |', '|---|---|---|']
    for k in names:
        if k in params:
            unit = specs[k].unit if k in specs else ''
            lines.append(f'| `{k}` | {_fmt_value(params[k])} | {unit} |')
    return lines


def _fmt_value(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return f'{v:.6g}'
    if isinstance(v, list):
        return '[' + ', '.join(_fmt_value(x) for x in v) + ']'
    return str(v)


_GAINS = {
    'off': (),
    'pd': ('pd.kp', 'pd.kd', 'measurement.velocity_filter_hz', 'actuation.voltage_limit_enabled'),
    'psmc_aac': ('psmc.kchi', 'psmc.kd', 'psmc.lambda', 'psmc.lambda_convention', 'psmc.u',
                 'aac.enabled', 'aac.q', 'aac.beta', 'aac.horizon', 'aac.rewindow', 'aac.projection',
                 'aac.leakage', 'aac.freeze_on_saturation', 'psmc_aac.compensator_placement',
                 'measurement.velocity_filter_hz', 'actuation.voltage_limit_enabled'),
}


def _verdict_word(v) -> str:
    return {True: '**reproduced**', False: '**not reproduced**', None: '**not evaluated**'}[v]


def render_report(summary: dict, rows: list[dict]) -> str:
    from .controllers import CONTROLLER_PARAMS
    from .disturbance import DISTURBANCE_PARAMS
    from .metrics import DEFINITIONS
    from .model import MODEL_PARAMS
    st = summary['study']
    v = summary['verdict']
    out: list[str] = []
    w = out.append
    w(f'# {st["title"]}\n')
    w(f'Study `{st["name"]}` ({_short(st["path"])}) of smartbeam_ros, reproducing the comparison of '
      f'{PAPER_REFERENCE}, paper Section 3.\n')
    if st['description']:
        w(st['description'] + '\n')
    execution = ('through the ROS 2 graph (plant_node, controller_node, disturbance_node and '
                 'recorder_node as separate processes)' if summary['execution'] == 'graph'
                 else 'in-process (smartbeam simulate\'s loop, the same sample semantics as the graph\'s '
                      'lockstep mode), recorded as bags with the graph\'s topics')
    modes = sorted({r['mode'] for r in rows if r['mode']})
    w(f'{len(rows)} runs {execution}; mode {", ".join(modes)}; '
      f'{_g(rows[0]["sample_rate"])} Hz; total wall time {summary["wall_time_s"]:.1f} s. '
      f'Started {summary["started_utc"]}. Every bag is in this directory (`<run>/`); '
      f'all numbers are also in `{STUDY_JSON}`, the analysis table in `metrics.md`.\n')

    w('## Verdict on the paper\'s claims\n')
    for key, label in (('claim1', 'Claim 1'), ('claim2', 'Claim 2')):
        c = v[key]
        w(f'**{label}** - {c["text"]}: {_verdict_word(c["reproduced"])}.')
        w(f'Criterion: {c["criterion"]}.\n')
        for item in c['results']:
            row = _find(rows, 'psmc_aac', item['disturbance'])
            n = item['controlled_modes']
            desc = [f'- Under {_dist_title(row)}: **{item["outcome"]}**. PSMC+AAC vs PD, modes 1..{n}: '
                    f'q_rms {", ".join(_pct(r) for r in item["q_rms_ratio"])}, '
                    f'q_peak {", ".join(_pct(r) for r in item["q_peak_ratio"])}']
            if 'steady_state_ratio' in item:
                desc.append(f', steady-state amplitude {", ".join(_pct(r) for r in item["steady_state_ratio"])}')
            if 'settling_pd' in item:
                desc.append(f', settling {_vals(item["settling_psmc"], 3)} s vs {_vals(item["settling_pd"], 3)} s')
            desc.append(f'; actuator v_rms {", ".join(_pct(r) for r in item["v_rms_ratio"])}.')
            if 'pd_vs_open_loop_q_rms' in item:
                desc.append(' Against the open loop, q_rms is '
                            + ', '.join(_pct(r) for r in item['pd_vs_open_loop_q_rms']) + ' with PD and '
                            + ', '.join(_pct(r) for r in item['psmc_vs_open_loop_q_rms'])
                            + ' with PSMC+AAC.')
            w(''.join(desc))
            w(f'  Why: {item["why"]}.')
        if not c['results']:
            w('- The study has no PD and PSMC+AAC pair under such a disturbance.')
        w('')
    if summary.get('mismatch'):
        w('### Model mismatch\n')
        w(summary['mismatch']['summary'] + '\n')
    if summary.get('spillover'):
        sp = summary['spillover']
        w('### Spillover\n')
        nc, npl = sp['controller_modes'], sp['plant_modes']
        w(f'The plant has {npl} modes, the controller models {nc}; modes {nc + 1}..{npl} '
          f'({", ".join(f"{f:.1f} Hz" for f in sp["uncontrolled_frequencies_hz"])}) are not modelled. '
          'The estimate q_hat = alpha_c^+ v_s sees them (observation spillover: q_hat = C q with C = '
          + _matrix(sp['observation_coupling']) + ') and v_a = mu_c^+ u drives them (control spillover: '
          'plant modal force = ' + _matrix(sp['control_coupling']) + ' u).\n')
        if sp.get('summary'):
            w(sp['summary'] + '\n')
        for e in sp['per_disturbance']:
            for c, r in e['ratios_to_open_loop'].items():
                stab = (e.get('stability') or {}).get(c) or {}
                rho = stab.get('spectral_radius')
                w(f'- {_dist_title(_find(rows, c, e["disturbance"]))}, {CONTROLLER_NAMES[c]}: unmodelled '
                  f'modes q_rms {", ".join(_pct(x) for x in r["q_rms"])} and q_peak '
                  f'{", ".join(_pct(x) for x in r["q_peak"])} against the open loop'
                  + (f'; sampled linear loop on the {npl}-mode plant: spectral radius {rho:.6f} '
                     f'({"stable" if rho < 1 else "UNSTABLE"})' if rho is not None else '') + '.')
        w('')

    w('## Metrics\n')
    w('Per-mode values are listed mode 1 / mode 2 / ...; per-actuator values actuator 1 / 2. '
      'Modal coordinates are the plant\'s (mass-normalised: q in m kg^1/2). '
      'Settling time for the transient (impulse) runs, steady-state amplitude for the persistent (sine) runs.\n')
    w(metrics_table(rows))
    for key, text in DEFINITIONS.items():
        w(f'- `{key}`: {text}')
    w('')

    w('## Figures\n')
    for rel in summary['figures']:
        cap = _caption(os.path.basename(rel), rows)
        w(f'![{cap}]({rel})\n')
        w(f'*{cap}*\n')

    w('## Parameters\n')
    plant_p = rows[0]['_plant_params']
    w('### Beam, patches and load (plant_node)\n')
    w('\n'.join(_param_table(plant_p, list(MODEL_PARAMS), MODEL_PARAMS)) + '\n')
    loop = rows[0]
    w(f'Loop: mode {loop["mode"]}, sample rate {_g(loop["sample_rate"])} Hz, durations '
      + ', '.join(sorted({f'{r["duration"]:g} s' for r in rows})) + '.\n')
    ctrl_done = set()
    w('### Controllers (controller_node)\n')
    for r in rows:
        if r['controller'] in ctrl_done:
            continue
        ctrl_done.add(r['controller'])
        cp = r['_controller_params']
        names = _GAINS.get(r['controller'], ())
        w(f'**{CONTROLLER_NAMES.get(r["controller"], r["controller"])}** (`controller_type: {r["controller"]}`)'
          + (': no feedback.\n' if not names else '\n'))
        if names:
            w('\n'.join(_param_table(cp, names, CONTROLLER_PARAMS)) + '\n')
        own = {k: cp[k] for k in MODEL_PARAMS if k in cp and cp[k] != plant_p.get(k)}
        if own:
            w('Controller model differs from the plant: '
              + ', '.join(f'`{k}` = {_fmt_value(x)} (plant {_fmt_value(plant_p.get(k))})' for k, x in own.items())
              + '.\n')
    w('### Disturbances (disturbance_node)\n')
    dist_done = set()
    for r in rows:
        if r['disturbance'] in dist_done:
            continue
        dist_done.add(r['disturbance'])
        dp = r['_disturbance_params']
        kind = dp.get('disturbance.type')
        names = ['disturbance.type'] + [k for k in DISTURBANCE_PARAMS if k.startswith(f'disturbance.{kind}.')]
        w(f'**{r["disturbance"]}**\n')
        w('\n'.join(_param_table(dp, names, DISTURBANCE_PARAMS)) + '\n')
    w('### Parameter files per run\n')
    for r in rows:
        w(f'- `{r["name"]}`: ' + ', '.join(f'`{p}`' for p in r['param_files']))
    w('')
    if summary.get('analysis_warnings'):
        w('### Analysis warnings\n')
        for msg in summary['analysis_warnings']:
            w(f'- {msg}')
        w('')
    w('## Reproduce\n')
    w('```')
    w(f'smartbeam study --study {st["name"] if _short(st["path"]).startswith("config/") else st["path"]} '
      f'--out {summary["out"]} --overwrite' + (' --in-process' if summary['execution'] != 'graph' else ''))
    w('```')
    return '\n'.join(out) + '\n'


def _matrix(m) -> str:
    big = max((abs(x) for row in m for x in row), default=1.0) or 1.0
    cell = lambda x: '0' if abs(x) < 1e-9 * big else f'{x:.3g}'  # noqa: E731 - rounding noise
    return '[' + '; '.join(' '.join(cell(x) for x in row) for row in m) + ']'


def _same(vs, fmt: str = '{:.3g}') -> str:
    """'a, b' per mode, or one value when every mode has the same."""
    vs = list(vs)
    if vs and all(v == vs[0] for v in vs):
        return fmt.format(vs[0])
    return ', '.join(fmt.format(v) for v in vs)

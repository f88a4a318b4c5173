"""Study files: the schema, where studies and presets are found, and one RunConfig per run.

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
      params: {aac.q: [5.0]}           # optional, for every run, as -p NAME:=VALUE
      sweep:                           # optional: every run once per combination of the axes
        pd.kd: [50.0, 100.0]           #   a list of values (as -p writes them) ...
        psmc.u: {from: 0.1, to: 1.0, num: 3, scale: log}   # ... or a range (axes.py)
      claims: paper                    # optional: judge the paper's two claims (verdicts.py)
      runs:                            # one bag each, run in this order
        - controller: pd               # preset: controller_<name>.yaml
          disturbance: impulse         # preset: disturbance_<name>.yaml
          duration: 3.0                # optional, s
          params_files: [extra.yaml]   # optional, after the presets
          params: {pd.kd: [50.0]}      # optional, after the files and the study's params
          events: [{at: 1.5, set: {controller_type: psmc_aac}}]   # optional, timed changes
          name: pd_impulse             # optional, default <controller>_<disturbance>; the bag is OUT/<name>

Unknown keys are errors (a typo must not silently change a study). Relative
file names are looked up next to the study file first, then in the package's
config directory (``locations.config_dir``). Each run's parameter files are, in
order (later files win, as repeated ``--params-file``): the study's
``params_files``, ``controller_<c>.yaml``, ``disturbance_<d>.yaml``, the run's
``params_files``; ``rate``, ``mode`` and ``duration`` then apply to every node
that has them (like the command line's options), then the study's ``params``,
the run's ``params`` and the sweep point's values. A sweep run is named
``<run>_<NAME>-<value>...`` after its point. Preset names are the files that
exist: an unknown one is a one-line error listing the allowed names.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from typing import Sequence

from ..locations import (check_keys, config_dir, find_definition, find_param_file, preset_names,
                         read_definition)
from ..outputs import MARKER_NAMES
from ..params import ConfigError
from ..runconfig import CONTROLLER_PRESET_PREFIX, DISTURBANCE_PRESET_PREFIX

STUDY_PREFIX = 'study_'
DEFAULT_STUDY = 'paper'
DEFAULT_OUT = os.path.join('bags', 'study')
DEFAULT_RUN_DURATION = 3.0
# The study's own files in its output directory (a run may not take these names).
REPORT = 'report.md'
STUDY_JSON = 'study.json'
FAILED = 'FAILED'

_STUDY_KEYS = ('name', 'title', 'description', 'params_files', 'mode', 'rate', 'duration', 'params',
               'sweep', 'claims', 'runs')
_RUN_KEYS = ('controller', 'disturbance', 'duration', 'params_files', 'params', 'events', 'name')
CLAIMS = ('paper',)
_NAME_RE = re.compile(r'^[A-Za-z0-9_.-]+$')


def available_studies() -> list[str]:
    return preset_names(STUDY_PREFIX)


def available_presets(kind: str, extra_dirs: Sequence[str] = ()) -> list[str]:
    """Preset names of ``kind`` ('controller' or 'disturbance')."""
    prefix = CONTROLLER_PRESET_PREFIX if kind == 'controller' else DISTURBANCE_PRESET_PREFIX
    return preset_names(prefix, extra_dirs)


def find_study(name_or_path: str) -> str:
    """A study file from a name (config/study_<name>.yaml) or a path."""
    return find_definition(STUDY_PREFIX, 'study', name_or_path)


_find_file = find_param_file


@dataclass
class RunSpec:
    name: str
    controller: str          # preset name
    disturbance: str         # preset name
    duration: float
    param_files: list[str]   # every file of the run, in order (absolute)
    params: dict = field(default_factory=dict)   # -p values: study, run, then the sweep point
    events: list = field(default_factory=list)   # events.Event
    point: dict = field(default_factory=dict)    # the sweep point's values (empty: no sweep)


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
    claims: str | None = None
    sweep: dict = field(default_factory=dict)    # axis name -> its values

    def to_dict(self) -> dict:
        return {'name': self.name, 'path': self.path, 'title': self.title,
                'description': self.description, 'params_files': list(self.params_files),
                'mode': self.mode, 'rate': self.rate, 'duration': self.duration,
                'claims': self.claims, 'sweep': dict(self.sweep),
                'runs': [{'name': r.name, 'controller': r.controller, 'disturbance': r.disturbance,
                          'duration': r.duration, 'param_files': list(r.param_files),
                          'params': dict(r.params), 'events': [e.to_dict() for e in r.events],
                          'point': dict(r.point)}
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


def _params(value, what: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict) or not all(isinstance(k, str) and k for k in value):
        raise ConfigError(f'{what} = {value!r} is invalid; allowed: a mapping NAME: VALUE '
                          '(values as -p writes them)')
    return dict(value)


def _point_name(point: dict) -> str:
    def text(v):
        if isinstance(v, float):
            return f'{v:.4g}'
        if isinstance(v, (list, tuple)):
            return '-'.join(text(x) for x in v)
        return str(v)
    raw = '_'.join(f'{k}-{text(v)}' for k, v in point.items())
    return re.sub(r'[^A-Za-z0-9_.-]+', '', raw.replace('+', ''))


def load_study(name_or_path: str) -> Study:
    """Parse and check a study file (presets and files must exist); raises ConfigError."""
    from ..node_params import MODES
    path = find_study(name_or_path)
    s, where, name = read_definition(path, 'study', _STUDY_KEYS, STUDY_PREFIX)
    dirs = [os.path.dirname(path), config_dir()]
    dirs = list(dict.fromkeys(dirs))
    common = [_find_file(n, dirs, where) for n in _file_list(s.get('params_files'), f'{where}: params_files')]
    mode = s.get('mode')
    if mode is not None and mode not in MODES:
        raise ConfigError(f'{where}: mode {mode!r} is invalid; allowed: one of ' + ', '.join(MODES))
    rate = _positive(s['rate'], f'{where}: rate') if s.get('rate') is not None else None
    duration = _positive(s.get('duration', DEFAULT_RUN_DURATION), f'{where}: duration')
    study_params = _params(s.get('params'), f'{where}: params')
    claims = s.get('claims')
    if claims is not None and claims not in CLAIMS:
        raise ConfigError(f'{where}: claims {claims!r} is invalid; allowed: ' + ', '.join(CLAIMS)
                          + ' (or no claims key)')
    from ..axes import grid, parse_axes
    from ..events import parse_event_list
    sweep = parse_axes(s['sweep']) if s.get('sweep') is not None else {}
    points = grid(sweep) if sweep else [{}]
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
        check_keys(r, _RUN_KEYS, rw)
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
        if not _NAME_RE.match(run_name) or run_name in (REPORT, STUDY_JSON, FAILED, *MARKER_NAMES):
            raise ConfigError(f'{rw}: name {run_name!r} is invalid; allowed: letters, digits, _ . -')
        if run_name in seen:
            raise ConfigError(f'{rw}: name {run_name!r} is used twice; allowed: a unique name per run '
                              '(set name: for repeated controller/disturbance pairs)')
        seen.add(run_name)
        extra = [_find_file(n, dirs, rw) for n in _file_list(r.get('params_files'), f'{rw}: params_files')]
        files = (common + [_find_file(f'{CONTROLLER_PRESET_PREFIX}{c}.yaml', dirs, rw),
                           _find_file(f'{DISTURBANCE_PRESET_PREFIX}{d}.yaml', dirs, rw)] + extra)
        dur = _positive(r['duration'], f'{rw}: duration') if r.get('duration') is not None else duration
        run_params = {**study_params, **_params(r.get('params'), f'{rw}: params')}
        events = parse_event_list(r.get('events'), rw)
        for point in points:
            point_name = f'{run_name}_{_point_name(point)}' if point else run_name
            if point and point_name in seen:
                raise ConfigError(f'{rw}: sweep point {point!r} gives the run name {point_name!r} '
                                  'twice; allowed: sweep values that differ in their first 4 digits')
            seen.add(point_name)
            runs.append(RunSpec(point_name, c, d, dur, files, {**run_params, **point}, events,
                                dict(point)))
    return Study(name=name, path=path, title=str(s.get('title') or f'Study {name}'),
                 description=str(s.get('description') or '').strip(), params_files=common,
                 mode=mode, rate=rate, duration=duration, runs=runs, claims=claims, sweep=sweep)


def build_configs(study: Study) -> list:
    """One RunConfig per run (validated; raises ConfigError naming the run)."""
    from ..runconfig import build_run_config
    cfgs = []
    for r in study.runs:
        try:
            cfg = build_run_config(sample_rate=study.rate, duration=r.duration, mode=study.mode,
                                   param_files=r.param_files, overrides=r.params, events=r.events)
        except ConfigError as exc:
            raise ConfigError(f'study {study.name}, run {r.name}: {exc}') from None
        cfgs.append(cfg)
    return cfgs


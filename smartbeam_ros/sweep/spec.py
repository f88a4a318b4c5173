"""Sweep files: the schema, one RunConfig per point and controller, stability, the hash.

A sweep is a YAML file (shipped ones: ``config/sweep_<name>.yaml``, so
``smartbeam sweep u_vs_amplitude`` is ``config/sweep_u_vs_amplitude.yaml``)::

    sweep:
      name: u_vs_amplitude              # optional, default: the file name without sweep_
      title: ...                        # optional, the report's heading
      description: ...                  # optional, one paragraph in the report
      base:                             # the experiment every run starts from
        disturbance: impulse_10n        # optional preset (config/disturbance_<name>.yaml)
        duration: 4.0                   # s (default 3.0)
        rate: 1000.0                    # Hz (default: from the files)
        params_files: [beam.yaml, plant.yaml]
        params: {aac.enabled: true}     # -p overrides for every run
      controllers: [pd, psmc_aac]       # presets (config/controller_<name>.yaml); each point runs each
      axes:                             # parameter -> values (smartbeam_ros/axes.py)
        psmc.u: {from: 0.1, to: 2.0, num: 10, scale: log}
        disturbance.impulse.peak: [1.0, 2.0, 5.0, 10.0]
      samples: 500                      # optional: random points in the axes' ranges instead
      seed: 1                           #   of the grid (reproducible from the seed)
      allow_unstable: false             # optional: run points whose sampled loop is unstable

Axis names and values are those of ``-p`` (``runconfig.override_targets``): a
plain name sets every node that has it, ``node:name`` one node (e.g.
``controller_node:piezo.d31``, a model error the plant does not have), a single
value for a per-mode array sets every mode. Axis values override the base's
presets and files, as ``-p`` does. Run files, in order: the base's
``params_files``, ``controller_<c>.yaml``, ``disturbance_<d>.yaml``; then the
base's ``params``, then the point's axis values.

Sensor noise: when a run has ``sensor.noise_std > 0`` and the seed is not an
axis, point i uses ``sensor.noise_seed`` = base seed + i (every controller at a
point sees the same noise), recorded in that point's params, so
``smartbeam simulate -p ...`` with the params reproduces it.

Unknown keys, an unknown parameter on an axis, an empty axis and a value a
parameter does not allow are one-line errors naming the file and the axis.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from .. import __version__
from ..axes import grid, parse_axes, random_points
from ..formatting import jsonable
from ..locations import (check_keys, config_dir, find_definition, find_param_file, preset_names,
                         read_definition)
from ..params import ConfigError
from ..runconfig import (CONTROLLER_PRESET_PREFIX, DISTURBANCE_PRESET_PREFIX, RunConfig,
                         build_run_config, disturbance_presets, override_targets)

SWEEP_PREFIX = 'sweep_'
DEFAULT_DURATION = 3.0
NOISE_SEED = 'sensor.noise_seed'
_KEYS = ('name', 'title', 'description', 'base', 'controllers', 'axes', 'samples', 'seed',
         'allow_unstable')
_BASE_KEYS = ('disturbance', 'duration', 'rate', 'params_files', 'params')


@dataclass
class Run:
    """One run of the sweep: point ``point`` with controller ``controller``."""

    index: int
    point: int
    controller: str
    params: dict            # the point's axis values (and its noise seed)
    config: RunConfig
    unstable: str | None = None   # why the sampled loop is unstable, else None


@dataclass
class Sweep:
    name: str
    path: str
    title: str
    description: str
    controllers: list[str]
    axes: dict[str, Any]          # name -> the file's spec (list or range)
    axis_values: dict[str, list]  # name -> the grid's values (random: the drawn ones, sorted)
    sampled: bool                 # random points instead of the grid
    seed: int | None
    points: list[dict]            # axis values per point
    base: dict[str, RunConfig]    # controller -> its base RunConfig
    runs: list[Run]
    allow_unstable: bool
    rate: float
    duration: float
    source: dict = field(default_factory=dict)   # the file's sweep mapping

    @property
    def n_steps(self) -> int:
        return int(round(self.duration * self.rate))

    @cached_property
    def hash(self) -> str:
        """What determines the results: the package version, every base run's resolved
        views, the points, rate, duration and whether unstable points run."""
        doc = {'version': __version__, 'rate': self.rate, 'duration': self.duration,
               'controllers': self.controllers, 'allow_unstable': self.allow_unstable,
               'base': {c: cfg.views for c, cfg in self.base.items()},
               'points': [r.params for r in self.runs if r.controller == self.controllers[0]]}
        text = json.dumps(jsonable(doc), sort_keys=True, separators=(',', ':'))
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def to_dict(self) -> dict:
        return {'name': self.name, 'path': self.path, 'title': self.title,
                'description': self.description, 'controllers': list(self.controllers),
                'axes': jsonable(self.axes), 'sampled': self.sampled, 'seed': self.seed,
                'allow_unstable': self.allow_unstable, 'rate': self.rate,
                'duration': self.duration, 'n_steps': self.n_steps, 'hash': self.hash,
                'base': jsonable(self.source.get('base') or {})}


def available_sweeps() -> list[str]:
    return preset_names(SWEEP_PREFIX)


def find_sweep(name_or_path: str) -> str:
    """A sweep file from a name (config/sweep_<name>.yaml) or a path."""
    return find_definition(SWEEP_PREFIX, 'sweep', name_or_path)


_find_file = find_param_file


def _number(value, what: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (positive and value <= 0):
        raise ConfigError(f'{what} = {value!r} is invalid; allowed: a number > 0')
    return float(value)


def load_sweep(name_or_path: str, allow_unstable: bool | None = None) -> Sweep:
    """Parse and check a sweep file, build every run's RunConfig and check every run's
    stability; raises ConfigError (one line naming the file and what is wrong)."""
    path = find_sweep(name_or_path)
    s, where, name = read_definition(path, 'sweep', _KEYS, SWEEP_PREFIX)
    dirs = list(dict.fromkeys([os.path.dirname(path), config_dir()]))
    base = s.get('base') or {}
    if not isinstance(base, dict):
        raise ConfigError(f'{where}: base = {base!r} is invalid; allowed: a mapping of '
                          + ', '.join(_BASE_KEYS))
    check_keys(base, _BASE_KEYS, f'{where}: base')
    files = base.get('params_files') or []
    if isinstance(files, str):
        files = [files]
    if not isinstance(files, list) or not all(isinstance(f, str) and f for f in files):
        raise ConfigError(f'{where}: base.params_files = {files!r} is invalid; allowed: a list of '
                          'file names')
    common = [_find_file(f, dirs, f'{where}: base.params_files') for f in files]
    duration = _number(base.get('duration', DEFAULT_DURATION), f'{where}: base.duration')
    rate = _number(base['rate'], f'{where}: base.rate') if base.get('rate') is not None else None
    params = base.get('params') or {}
    if not isinstance(params, dict):
        raise ConfigError(f'{where}: base.params = {params!r} is invalid; allowed: a mapping NAME: value')
    dist = base.get('disturbance')
    dists = preset_names(DISTURBANCE_PRESET_PREFIX, dirs[:1])
    if dist is not None and dist not in dists:
        raise ConfigError(f'{where}: base.disturbance {dist!r} is unknown; allowed: one of '
                          + ', '.join(dists))
    controllers = s.get('controllers')
    known = preset_names(CONTROLLER_PRESET_PREFIX, dirs[:1])
    if not isinstance(controllers, list) or not controllers:
        raise ConfigError(f'{where}: controllers = {controllers!r} is invalid; allowed: a non-empty '
                          'list of ' + ', '.join(known))
    controllers = ['off' if c is False else c for c in controllers]  # YAML 1.1 reads off as false
    for c in controllers:
        if c not in known:
            raise ConfigError(f'{where}: controller preset {c!r} is unknown; allowed: one of '
                              + ', '.join(known))
    if len(set(controllers)) != len(controllers):
        raise ConfigError(f'{where}: controllers {controllers!r} name one preset twice; allowed: '
                          'each once')
    axes = s.get('axes')
    try:
        parsed = parse_axes(axes)
    except ConfigError as exc:
        raise ConfigError(f'{where}: {exc}') from None
    for axis, values in parsed.items():   # every value of every axis, as -p would take it
        for v in values:
            try:
                override_targets({axis: v})
            except ConfigError as exc:
                raise ConfigError(f'{where}: axis {axis}: {exc}') from None
    try:
        override_targets(params)
    except ConfigError as exc:
        raise ConfigError(f'{where}: base.params: {exc}') from None
    samples, seed = s.get('samples'), s.get('seed')
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ConfigError(f'{where}: seed = {seed!r} is invalid; allowed: an integer >= 0')
    if samples is not None:
        try:
            points = random_points(axes, samples, seed or 0)
        except ConfigError as exc:
            raise ConfigError(f'{where}: {exc}') from None
        values = {a: sorted({p[a] for p in points}, key=_order) for a in parsed}
    else:
        if seed is not None:
            raise ConfigError(f'{where}: seed is given without samples; allowed: seed with samples '
                              '(random points), or neither (the grid)')
        points = grid(axes)
        values = parsed
    allow = s.get('allow_unstable', False)
    if not isinstance(allow, bool):
        raise ConfigError(f'{where}: allow_unstable = {allow!r} is invalid; allowed: true or false')
    if allow_unstable is not None:
        allow = allow or allow_unstable
    base_cfgs = {}
    for c in controllers:
        run_files = common + [_find_file(f'{CONTROLLER_PRESET_PREFIX}{c}.yaml', dirs, where)]
        if dist is not None:
            run_files.append(_find_file(f'{DISTURBANCE_PRESET_PREFIX}{dist}.yaml', dirs, where))
        try:
            base_cfgs[c] = build_run_config(sample_rate=rate, duration=duration, param_files=run_files,
                                            overrides=params)
        except ConfigError as exc:
            raise ConfigError(f'{where}: base with controller {c}: {exc}') from None
    presets = disturbance_presets()
    noise_axis = any(a.split(':')[-1] == NOISE_SEED for a in parsed)
    runs: list[Run] = []
    for i, point in enumerate(points):
        for c in controllers:
            over = dict(point)
            try:
                cfg = base_cfgs[c].with_overrides(over, presets)
                if not noise_axis and cfg.plant['sensor.noise_std'] > 0:
                    seed_i = int(cfg.plant[NOISE_SEED]) + i
                    over[NOISE_SEED] = seed_i
                    cfg = base_cfgs[c].with_overrides(over, presets)
            except ConfigError as exc:
                raise ConfigError(f'{where}: point {i} ({_describe(point)}), controller {c}: {exc}') \
                    from None
            runs.append(Run(len(runs), i, c, over, cfg))
    sweep = Sweep(name=name, path=path, title=str(s.get('title') or f'Sweep {name}'),
                  description=str(s.get('description') or '').strip(), controllers=controllers,
                  axes=dict(axes), axis_values=values, sampled=samples is not None, seed=seed,
                  points=points, base=base_cfgs, runs=runs, allow_unstable=allow,
                  rate=base_cfgs[controllers[0]].sample_rate, duration=duration, source=s)
    check_stability(sweep)
    return sweep


def _order(v):
    return (0, v, '') if isinstance(v, (int, float)) and not isinstance(v, bool) else (1, 0, repr(v))


def _describe(point: dict) -> str:
    from ..formatting import short_value
    return ', '.join(f'{k} = {short_value(v)}' for k, v in point.items())


def check_stability(sweep: Sweep) -> None:
    """Mark every run whose sampled linear loop is unstable (controllers.check_stability on
    the plant's model with the controller's model and gains), computed once per distinct
    plant model, controller model and law."""
    from ..batch import view_key
    from ..controllers import check_stability as check
    from ..model import MODEL_PARAMS, BeamModel
    models: dict = {}
    verdicts: dict = {}
    gains = ('controller_type', 'pd.kp', 'pd.kd', 'psmc.kchi', 'psmc.kd',
             'measurement.velocity_filter_hz')

    def model(view):
        key = view_key(view, MODEL_PARAMS)
        if key not in models:
            models[key] = BeamModel({k: v for k, v in view.items() if k in MODEL_PARAMS})
        return key, models[key]

    for run in sweep.runs:
        cfg = run.config
        pk, plant = model(cfg.plant)
        ck, ctrl = model(cfg.controller_params)
        law = tuple((k, tuple(v) if isinstance(v, list) else v)
                    for k, v in cfg.controller_params.items() if k in gains)
        key = (pk, ck, law)
        if key not in verdicts:
            verdicts[key] = check(plant, ctrl, cfg.controller_params, 1.0 / cfg.sample_rate)
        run.unstable = verdicts[key]

"""One run's configuration, shared by the in-process simulation and the ROS graph.

A run is defined by ROS 2 parameter files plus the command line's choices
(controller, disturbance preset, rate, duration, mode). Each node reads its
own view of the files (``/**`` then its own section), exactly as rclpy would;
``RunConfig`` resolves those views once, validates them with the owning
modules' ParamSpecs, and can write them back as one parameter file that the
graph's nodes are started with. The in-process simulation is built from the
same views, so both paths see identical numbers.

Precedence, lowest first: spec defaults < disturbance preset named on the
command line < parameter files < explicit command-line options.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, Sequence

import yaml

from . import __version__
from .locations import preset_file, preset_names
from .node_params import (CONTROLLER_NODE, DISTURBANCE_NODE, PLANT_NODE, ROS_OWNED, known_names,
                          node_table, run_nodes)
from .params import (ConfigError, expand_scalar, load_param_file, load_param_files, resolve,
                     split_node_name, yaml_load)

CONTROLLER_PRESET_PREFIX = 'controller_'
DISTURBANCE_PRESET_PREFIX = 'disturbance_'


def disturbance_presets() -> dict[str, dict[str, Any]]:
    """Disturbance presets by name: the disturbance_node section of each
    config/disturbance_<name>.yaml (the one definition of the presets)."""
    return {name: load_param_file(preset_file(DISTURBANCE_PRESET_PREFIX, name), [DISTURBANCE_NODE])
            for name in preset_names(DISTURBANCE_PRESET_PREFIX)}


def unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        parts = key.split('.')
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out


class _NoAliasDumper(yaml.SafeDumper):
    # rcl's YAML parser rejects anchors/aliases, which shared default lists would produce.
    def ignore_aliases(self, data):
        return True


def _str(dumper, value: str):
    # A string that rcl's YAML 1.2 reading would take for a number or a bool ('27290e32',
    # '1e5', 'off') is written quoted, so every node reads back the string it was given.
    plain = yaml_load(value) if value.strip() == value and value else value
    style = "'" if not isinstance(plain, str) or plain != value else None
    return dumper.represent_scalar('tag:yaml.org,2002:str', value, style=style)


_NoAliasDumper.add_representer(str, _str)


@dataclass
class RunConfig:
    controller: str
    disturbance: str
    mode: str
    sample_rate: float
    duration: float
    views: dict[str, dict[str, Any]]
    param_files: list[str] = field(default_factory=list)
    events: list = field(default_factory=list)   # events.Change, in sample order

    @property
    def plant(self) -> dict[str, Any]:
        return self.views[PLANT_NODE]

    @property
    def controller_params(self) -> dict[str, Any]:
        return self.views[CONTROLLER_NODE]

    @property
    def disturbance_params(self) -> dict[str, Any]:
        return self.views[DISTURBANCE_NODE]

    @property
    def n_steps(self) -> int:
        return int(round(self.duration * self.sample_rate))

    # -------------------------------------------------------------- objects
    def build_plant(self):
        from .model import BeamModel
        return BeamModel(self.plant, source=PLANT_NODE)

    def build_controller(self):
        from .controllers import ModalController
        from .model import BeamModel
        ctrl_model = BeamModel(self.controller_params, source=CONTROLLER_NODE)
        return ModalController(ctrl_model, self.controller_params, 1.0 / self.sample_rate)

    def build_disturbance(self):
        from .disturbance import Disturbance
        return Disturbance(self.disturbance_params)

    def voltage_limit(self):
        p = self.controller_params
        return p['actuation.voltage_limit'] if p['actuation.voltage_limit_enabled'] else None

    def to_dict(self, source: str) -> dict[str, Any]:
        """The self-description stored in every bag."""
        return {
            'package': 'smartbeam_ros',
            'version': __version__,
            'source': source,
            'controller': self.controller,
            'disturbance': self.disturbance,
            'disturbance_info': self.build_disturbance().describe(),
            'mode': self.mode if source == 'graph' else 'simulation',
            'sample_rate': self.sample_rate,
            'duration': self.duration,
            'n_steps': self.n_steps,
            'voltage_limit': self.voltage_limit(),
            'plant': copy.deepcopy(self.plant),
            'controller_params': copy.deepcopy(self.controller_params),
            'disturbance_params': copy.deepcopy(self.disturbance_params),
            'param_files': list(self.param_files),
            'events': [c.to_dict() for c in self.events],
        }

    def node_param_document(self, extra: dict[str, dict[str, Any]] | None = None) -> dict:
        """A ROS 2 parameter file body carrying every node's resolved view."""
        doc = {}
        for node, view in self.views.items():
            merged = dict(view)
            merged.update((extra or {}).get(node, {}))
            # Empty arrays carry no type in a ROS parameter file; the node's
            # declared default is the same empty list.
            merged = {k: v for k, v in merged.items() if not (isinstance(v, list) and not v)}
            doc[node] = {'ros__parameters': unflatten(merged)}
        for node, values in (extra or {}).items():   # nodes beside the run's (live_node)
            if node not in self.views:
                doc[node] = {'ros__parameters': unflatten(
                    {k: v for k, v in values.items() if not (isinstance(v, list) and not v)})}
        return doc

    def with_overrides(self, overrides: dict[str, Any], presets: dict | None = None) -> 'RunConfig':
        """A copy with ``overrides`` applied as ``-p`` applies them (the last level of
        precedence, :func:`override_targets`): equal to :func:`build_run_config` with
        the same options, files and these overrides added, without reading the files
        again. ``presets`` (:func:`disturbance_presets`) names the disturbance when an
        override changes it."""
        targets = override_targets(overrides)
        views = {node: dict(view) for node, view in self.views.items()}
        apply_overrides(views, targets)
        name = self.disturbance
        if any(node == DISTURBANCE_NODE for node, _, _ in targets):
            name = _preset_name(views[DISTURBANCE_NODE],
                                presets if presets is not None else disturbance_presets())
        # The events again, checked against the new views (one Event per sample).
        from .events import Event
        at: dict[int, tuple[float, dict]] = {}
        for c in self.events:
            at.setdefault(c.k, (c.at, {}))[1].update(c.changes)
        return _config(views, name, self.param_files, [Event(t, ch) for t, ch in at.values()])

    def write_node_params(self, path: str, extra: dict[str, dict[str, Any]] | None = None) -> str:
        with open(path, 'w', encoding='utf-8') as f:
            yaml.dump(self.node_param_document(extra), f, Dumper=_NoAliasDumper, sort_keys=True)
        return path


def build_run_config(controller: str | None = None, disturbance: str | None = None,
                     sample_rate: float | None = None, duration: float | None = None,
                     mode: str | None = None, param_files: Sequence[str] = (),
                     overrides: dict[str, Any] | None = None,
                     events: Sequence = ()) -> RunConfig:
    """Resolve every node's view; raise ConfigError on anything invalid.

    ``overrides`` apply to every node that knows the name (like ``-p`` on all);
    ``events`` (events.Event) are scheduled and checked against the resolved views.
    """
    from .controllers import CONTROLLER_TYPES
    specs = run_nodes()
    presets = disturbance_presets()
    known = known_names()
    files = list(param_files or ())
    if disturbance is not None and disturbance not in presets:
        raise ConfigError(f'disturbance {disturbance!r} is invalid; allowed: one of '
                          + ', '.join(presets))
    if controller is not None and controller not in CONTROLLER_TYPES:
        raise ConfigError(f'controller {controller!r} is invalid; allowed: one of '
                          + ', '.join(CONTROLLER_TYPES))
    cli: dict[str, Any] = {}
    if controller is not None:
        cli['controller_type'] = controller
    if sample_rate is not None:
        cli['sample_rate'] = sample_rate
    if duration is not None:
        cli['duration'] = duration
    if mode is not None:
        cli['mode'] = mode
    for name in cli:
        if name not in known:
            raise ConfigError(f'unknown parameter {name}')
        # Named as what it is (an override), not after the parameter files.
        spec = next(table[name] for table in specs.values() if name in table)
        cli[name] = spec.validate(cli[name], 'override')
    # -p values are checked before any file is read; an explicit option (--controller, --rate,
    # ...) wins over a -p of the same parameter.
    targets = [t for t in override_targets(overrides, specs) if t[1] not in cli]

    views: dict[str, dict[str, Any]] = {}
    for node, table in specs.items():
        raw = load_param_files(files, [node])
        for name in raw:
            if name in ROS_OWNED:
                # rclpy's own (use_sim_time): a node takes it, a run's views do not carry it
                if not isinstance(raw[name], bool):
                    raise ConfigError(f'parameter {name} = {raw[name]!r} (for {node}) is invalid; '
                                      'allowed: true or false')
                continue
            if name not in known:
                where = next((f for f in files if name in load_param_files([f], [node])), '')
                raise ConfigError(f'{where}: unknown parameter {name}' if where else
                                  f'unknown parameter {name}')
        base: dict[str, Any] = {}
        if node == DISTURBANCE_NODE and disturbance is not None:
            base.update(presets[disturbance])
        base.update({k: v for k, v in raw.items() if k in table})
        if node == DISTURBANCE_NODE and disturbance is not None:
            base['disturbance.type'] = presets[disturbance]['disturbance.type']
        base.update({k: v for k, v in cli.items() if k in table})
        source = ', '.join(files) if files else ''
        views[node] = resolve(table, base, source=source)
    apply_overrides(views, targets, specs)
    dist_name = disturbance
    if dist_name is None or any(node == DISTURBANCE_NODE for node, _, _ in targets):
        dist_name = _preset_name(views[DISTURBANCE_NODE], presets)
    return _config(views, dist_name, files, events)


def _config(views: dict[str, dict[str, Any]], dist_name: str, files: Sequence[str],
            events: Sequence = ()) -> RunConfig:
    plant = views[PLANT_NODE]
    ctrl = views[CONTROLLER_NODE]
    if ctrl['sample_rate'] != plant['sample_rate']:
        raise ConfigError(f'parameter sample_rate differs between plant_node ({plant["sample_rate"]:g}) '
                          f'and controller_node ({ctrl["sample_rate"]:g}); allowed: the same rate')
    _check_disturbance_in_record(views[DISTURBANCE_NODE], plant['sample_rate'], plant['duration'])
    from .events import schedule
    changes = schedule(list(events), views, plant['sample_rate'],
                       int(round(plant['duration'] * plant['sample_rate'])))
    return RunConfig(controller=ctrl['controller_type'], disturbance=dist_name, mode=plant['mode'],
                     sample_rate=plant['sample_rate'], duration=plant['duration'], views=views,
                     param_files=list(files), events=changes)


def override_targets(overrides: dict[str, Any] | None,
                     specs: dict[str, dict[str, Any]] | None = None) -> list[tuple[str, str, Any]]:
    """``(node, name, value)`` for each ``-p`` override, checked and validated.

    A plain name applies to every node of the run that declares it (as ``-p`` after
    ``--ros-args`` of every node); ``node:name`` to that node only (ROS's
    ``-p node:name:=value``), e.g. ``controller_node:piezo.d31`` for a model error
    the plant does not have. A single value for an array parameter is its
    one-element list (:func:`params.expand_scalar`: every mode). Raises ConfigError
    naming the override and what is allowed.
    """
    specs = specs or run_nodes()
    out = []
    for key, value in (overrides or {}).items():
        node, name = split_node_name(str(key))
        if node is not None:
            if node not in specs:
                raise ConfigError(f'-p {key}: node {node!r} is not a node of a run; allowed: '
                                  + ', '.join(specs) + ' (node:name), or a name for every node')
            if name not in specs[node]:
                owners = [n for n, table in specs.items() if name in table]
                also = f' (it is a parameter of {", ".join(owners)})' if owners else ''
                raise ConfigError(f'-p {key}: {node} has no parameter {name}{also}; allowed: the '
                                  f'parameters of {node}')
            nodes = [node]
        else:
            nodes = [n for n, table in specs.items() if name in table]
            if not nodes:
                raise ConfigError(f'unknown parameter {name}')
        for n in nodes:
            spec = specs[n][name]
            out.append((n, name, spec.validate(expand_scalar(spec, value), f'-p {key}')))
    return out


def apply_overrides(views: dict[str, dict[str, Any]], targets, specs=None) -> None:
    """Put validated ``override_targets`` into ``views`` (in place)."""
    for node, name, value in targets:
        views[node][name] = copy.deepcopy(value)


def run_config_from_node_values(values: dict[str, dict[str, Any]]) -> RunConfig:
    """The RunConfig of a running graph, from what each node's parameter service answered
    (``values``: plant, controller and disturbance node -> {name: value}); raises
    ConfigError naming the node and parameter when an answer is missing or not allowed."""
    views: dict[str, dict[str, Any]] = {}
    for node in (PLANT_NODE, CONTROLLER_NODE, DISTURBANCE_NODE):
        table = node_table(node)   # a view is the node's whole table (build_run_config)
        got = values.get(node) or {}
        missing = sorted(set(table) - set(got))
        if missing:
            raise ConfigError(f'{node} did not report parameter {missing[0]}'
                              + (f' (and {len(missing) - 1} more)' if len(missing) > 1 else ''))
        views[node] = resolve(table, {k: got[k] for k in table}, source=f'{node} (parameter service)')
    plant, ctrl = views[PLANT_NODE], views[CONTROLLER_NODE]
    return RunConfig(controller=ctrl['controller_type'],
                     disturbance=_preset_name(views[DISTURBANCE_NODE], disturbance_presets()),
                     mode=plant['mode'], sample_rate=plant['sample_rate'], duration=plant['duration'],
                     views=views)


def _check_disturbance_in_record(dist_view: dict[str, Any], rate: float, duration: float) -> None:
    """A force that starts after the last sample would leave every metric at zero and look
    like a run: refused (duration 0 is the plant's 'until stopped', nothing to check)."""
    from .disturbance import EDGE_TOLERANCE_S, Disturbance
    n = int(round(duration * rate))
    if n <= 0:
        return
    dist = Disturbance(dist_view, source=DISTURBANCE_NODE)
    last = (n - 1) / rate
    if dist.kind != 'none' and dist.start > last + EDGE_TOLERANCE_S:
        raise ConfigError(f'parameter disturbance.{dist.kind}.start = {dist.start:g} s is after the '
                          f'last sample of the run (t = {last:g} s of {duration:g} s), so the beam '
                          f'would never be disturbed; allowed: a start at most {last:g} s or a '
                          'longer duration')


def _preset_name(dist_view: dict[str, Any], presets: dict[str, dict[str, Any]]) -> str:
    """The preset a disturbance view equals, else its type with '(custom)'."""
    for name, preset in presets.items():
        if all(dist_view.get(k) == v for k, v in preset.items()):
            return name
    return dist_view['disturbance.type'] + ' (custom)'

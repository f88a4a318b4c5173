"""Timed parameter changes of an experiment (events), no ROS import.

An event sets run-time parameters at a time T of the experiment: on the
command line ``--event T:NAME=VALUE`` (VALUE as ``-p`` writes it), in a study
``events: [{at: T, set: {NAME: VALUE, ...}}]``. It takes effect at sample
k = round(T * rate): the controller computes sample k, and the disturbance
gives h(t_k), with the new values (in lockstep exactly; in real time as close
to T as the loop allows, and the sample where it took effect is recorded).

Only the run-time adjustable parameters of the controller and the
disturbance can change in a run; each name goes to the node that owns it
(:func:`owners`). :func:`schedule` checks everything a run would otherwise
find out mid-way: names, owners, values, times inside the run, and the views
each change leads to (the controller's gains per mode, the force).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from .node_params import CONTROLLER_NODE, DISTURBANCE_NODE, known_names, node_table
from .params import ConfigError, expand_scalar, parse_override, resolve

EVENT_NODES = (CONTROLLER_NODE, DISTURBANCE_NODE)


@dataclass(frozen=True)
class Event:
    """Parameter changes at time ``at`` (s of experiment time)."""
    at: float
    changes: Mapping[str, Any]

    def to_dict(self) -> dict:
        return {'at': self.at, 'set': dict(self.changes)}


@dataclass(frozen=True)
class Change:
    """One node's part of an event, at the sample where it takes effect."""
    k: int
    at: float
    node: str
    changes: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {'k': self.k, 'at': self.at, 'node': self.node, 'set': dict(self.changes)}

    def label(self) -> str:
        return ', '.join(f'{name}={_short(value)}' for name, value in self.changes.items())


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:g}'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_short(v) for v in value) + ']'
    return str(value)


def _at(value: Any, where: str) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0:
        raise ConfigError(f'{where}: time {value!r} is invalid; allowed: a number of seconds >= 0')
    return float(value)


def parse_event(text: str) -> Event:
    """``T:NAME=VALUE`` (``--event``), VALUE in the syntax of ``-p``."""
    where = f'--event {text!r}'
    head, sep, rest = text.partition(':')
    name, eq, raw = rest.partition('=')
    if not sep or not eq or not name.strip():
        raise ConfigError(f'{where} is invalid; allowed: T:NAME=VALUE, e.g. '
                          '1.5:controller_type=psmc_aac or 2.5:pd.kd=[50.0]')
    try:
        at = float(head)
    except ValueError:
        raise ConfigError(f'{where}: time {head!r} is invalid; allowed: a number of seconds >= 0') from None
    name, value = parse_override(f'{name.strip()}:={raw}')
    return Event(_at(at, where), {name: value})


def parse_event_list(items: Any, where: str) -> list[Event]:
    """A study's ``events: [{at: T, set: {NAME: VALUE}}]``."""
    if items is None:
        return []
    if not isinstance(items, list):
        raise ConfigError(f'{where}: events {items!r} are invalid; allowed: a list of '
                          '{at: T, set: {NAME: VALUE}}')
    out = []
    for i, item in enumerate(items):
        here = f'{where}: events[{i}]'
        if not isinstance(item, Mapping) or set(item) != {'at', 'set'}:
            raise ConfigError(f'{here} = {item!r} is invalid; allowed: {{at: T, set: {{NAME: VALUE}}}}')
        changes = item['set']
        if not isinstance(changes, Mapping) or not changes:
            raise ConfigError(f'{here}: set {changes!r} is invalid; allowed: a non-empty mapping '
                              'NAME: VALUE')
        out.append(Event(_at(item['at'], here), {str(k): v for k, v in changes.items()}))
    return out


def owners(name: str) -> list[str]:
    """The nodes whose run-time parameter ``name`` is; ConfigError when no node may change it
    during a run."""
    if name not in known_names():
        raise ConfigError(f'unknown parameter {name}; allowed in events: the run-time parameters '
                          f'of {" and ".join(EVENT_NODES)}')
    found = [node for node in EVENT_NODES
             if name in node_table(node) and not node_table(node)[name].read_only]
    if not found:
        holders = [node for node in EVENT_NODES if name in node_table(node)] or ['plant_node']
        raise ConfigError(f'{name} is read-only during a run (on {", ".join(holders)}); allowed in '
                          f'events: the run-time parameters of {" and ".join(EVENT_NODES)}')
    return found


def schedule(events: Sequence[Event], views: Mapping[str, Mapping[str, Any]], rate: float,
             n_steps: int) -> list[Change]:
    """The events as per-node changes in sample order, every resulting view checked.

    ``views`` are the run's node views (RunConfig.views). Two events that set
    the same parameter at the same sample are refused (which one wins would be
    a guess).
    """
    by_key: dict[tuple[int, str], dict[str, Any]] = {}
    at_of: dict[int, float] = {}
    set_at: dict[tuple[int, str], float] = {}
    for event in events:
        where = f'event at {event.at:g} s'
        k = int(round(event.at * rate))
        if k < 1:
            raise ConfigError(f'{where} is at sample 0, the start of the run; allowed: 0 < T < '
                              'duration (a starting value is set with -p or params)')
        if k >= n_steps:
            raise ConfigError(f'{where} is at or after the end of the run (sample {k} of '
                              f'{n_steps}); allowed: 0 <= T < duration')
        for name, value in event.changes.items():
            try:
                nodes = owners(name)
            except ConfigError as exc:
                raise ConfigError(f'{where}: {exc}') from None
            if (k, name) in set_at:
                raise ConfigError(f'{where}: {name} is also set at {set_at[k, name]:g} s, the same '
                                  f'sample {k}; allowed: one value per parameter and sample')
            set_at[k, name] = event.at
            for node in nodes:
                # A single value for a per-mode list sets every mode, as with -p.
                by_key.setdefault((k, node), {})[name] = expand_scalar(node_table(node)[name], value)
        at_of.setdefault(k, event.at)
    changes = [Change(k, at_of[k], node, by_key[k, node]) for k, node in sorted(by_key)]
    # Every view the run goes through must be valid, not only each value on its own.
    current = {node: dict(views[node]) for node in EVENT_NODES}
    for change in changes:
        current[change.node].update(change.changes)
        try:
            current[change.node] = resolve(node_table(change.node), current[change.node],
                                           source=f'event at {change.at:g} s')
            _check_view(change.node, current[change.node], rate)
        except ConfigError as exc:
            raise ConfigError(str(exc) if 'event at' in str(exc) else
                              f'event at {change.at:g} s: {exc}') from None
    return changes


def _check_view(node: str, view: Mapping[str, Any], rate: float) -> None:
    """The cross-checks a node makes when it applies a change (per-mode lengths, the force)."""
    if node == CONTROLLER_NODE:
        from .controllers import CONTROLLER_PARAMS, validate_controller_view
        validate_controller_view({k: v for k, v in view.items() if k in CONTROLLER_PARAMS},
                                 view, 1.0 / rate)
    else:
        from .disturbance import DISTURBANCE_PARAMS, Disturbance
        Disturbance({k: v for k, v in view.items() if k in DISTURBANCE_PARAMS})


def segment_views(views: Mapping[str, Mapping[str, Any]], changes: Sequence[Change]):
    """(k, controller view, disturbance view) from sample 0 and after each change."""
    current = {node: dict(views[node]) for node in EVENT_NODES}
    yield 0, dict(current[CONTROLLER_NODE]), dict(current[DISTURBANCE_NODE])
    for change in changes:
        current[change.node].update(change.changes)
        yield change.k, dict(current[CONTROLLER_NODE]), dict(current[DISTURBANCE_NODE])

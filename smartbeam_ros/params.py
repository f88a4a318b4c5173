"""Parameter specifications and ROS 2 parameter-file loading (no ROS import).

Every tunable of the package is described once, as a ParamSpec, in the module
that owns it (model, controllers, disturbance, plant). The same specs
- validate values for the command line and for the in-process simulation,
- become rclpy ParameterDescriptors (description, ranges) in the nodes,
- generate the parameter table in the README (a test checks it).

Parameter files are ROS 2 files (``node_name: {ros__parameters: {...}}``,
``/**`` matches every node); nested dicts flatten to dotted names exactly as
rclpy does (``beam: {length: 0.3}`` -> ``beam.length``).
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import yaml


class _Loader(yaml.SafeLoader):
    """YAML 1.2 floats: ``193e9`` and ``1e-3`` are numbers, as rcl's parser reads
    them (PyYAML's YAML 1.1 resolver would make them strings)."""


_Loader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r"^(?:[-+]?[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?"
               r"|[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+"
               r"|[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?"
               r"|[-+]?\.(?:inf|Inf|INF)"
               r"|\.(?:nan|NaN|NAN))$"),
    list('-+0123456789.'))


def yaml_load(stream):
    return yaml.load(stream, Loader=_Loader)


def read_yaml(path: str, what: str | None = None, error=None):
    """The YAML document in ``path``, or ``error`` (ConfigError) with one line naming
    ``what`` (default: the path) and the problem."""
    error = error or ConfigError
    what = what or path
    try:
        with open(path, encoding='utf-8') as f:
            return yaml_load(f)
    except FileNotFoundError:
        raise error(f'{what}: not found') from None
    except IsADirectoryError:
        raise error(f'{what}: is a directory, not a file') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        line = f' at line {mark.line + 1}' if mark else ''
        raise error(f'{what}: not valid YAML{line}') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f'{what}: cannot read ({exc.__class__.__name__})') from None


class ConfigError(ValueError):
    """A bad parameter or file. The message is one line, meant for the user."""


KINDS = ('double', 'int', 'bool', 'string', 'double_array', 'int_array', 'string_array')


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (dotted), default, kind, meaning, allowed values.

    low/high bound numbers (and every element of an array); ``low_open`` and
    ``high_open`` make the bound strict. ``choices`` restricts strings.
    ``min_len`` restricts arrays.
    """

    name: str
    default: Any
    kind: str
    description: str
    unit: str = ''
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] | None = None
    min_len: int = 0
    read_only: bool = False
    # Adjustable between runs of a graph that stays up, fixed while a run is in progress.
    between_runs: bool = False
    extra: dict = field(default_factory=dict, compare=False, hash=False)

    def allowed(self) -> str:
        """Human text of what is allowed, for error messages and docs."""
        if self.choices:
            return 'one of ' + ', '.join(self.choices)
        parts = []
        if self.kind.endswith('_array'):
            parts.append(f'a list of {self.kind[:-6]}s')
            if self.min_len:
                parts.append(f'with at least {self.min_len} element(s)')
        else:
            parts.append(('an ' if self.kind[0] in 'aeiou' else 'a ') + self.kind)
        if self.low is not None or self.high is not None:
            rng = []
            if self.low is not None:
                rng.append(('> ' if self.low_open else '>= ') + _fmt(self.low))
            if self.high is not None:
                rng.append(('< ' if self.high_open else '<= ') + _fmt(self.high))
            parts.append(' and '.join(rng))
        return ' '.join(parts)

    def validate(self, value: Any, source: str = '') -> Any:
        """Return the value coerced to this kind, or raise ConfigError."""
        where = f'{source}: ' if source else ''

        def bad(why: str = '') -> ConfigError:
            extra = f' ({why})' if why else ''
            return ConfigError(f'{where}parameter {self.name} = {value!r} is invalid{extra}; '
                               f'allowed: {self.allowed()}')

        if self.kind == 'bool':
            if not isinstance(value, bool):
                raise bad('not a bool')
            return value
        if self.kind == 'string':
            if isinstance(value, bool):
                # YAML 1.1, which rcl's parser and ours follow, reads off/on/yes/no as booleans.
                raise bad('not a string: an unquoted off, on, yes or no is read as a boolean; '
                          f"quote it, e.g. -p {self.name}:=\"'off'\", or 'off' in a file")
            if not isinstance(value, str):
                raise bad('not a string')
            if self.choices and value not in self.choices:
                raise bad()
            return value
        if self.kind in ('double', 'int'):
            return self._number(value, bad)
        if self.kind.endswith('_array'):
            if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
                raise bad('not a list')
            if len(value) < self.min_len:
                raise bad('too short')
            elem = self.kind[:-6]
            if elem == 'string':
                out = []
                for v in value:
                    if not isinstance(v, str) or (self.choices and v not in self.choices):
                        raise bad(f'element {v!r}')
                    out.append(v)
                return out
            return [self._number(v, bad, elem) for v in value]
        raise AssertionError(self.kind)

    def validate_ros(self, value: Any, source: str = '') -> Any:
        """As :meth:`validate`, for a value that arrived as a ROS parameter: there an
        integer is not a double (rclpy types parameters strictly: write 1.0, not 1)."""
        elems = value if self.kind == 'double_array' and isinstance(value, (list, tuple)) else [value]
        if self.kind in ('double', 'double_array') and any(
                isinstance(v, int) and not isinstance(v, bool) for v in elems):
            where = f'{source}: ' if source else ''
            raise ConfigError(f'{where}parameter {self.name} = {value!r} is invalid (an integer; a '
                              'double needs a decimal point, e.g. 1.0); allowed: ' + self.allowed())
        return self.validate(value, source)

    def _number(self, value, bad, kind=None):
        kind = kind or self.kind
        if isinstance(value, bool):
            raise bad('not a number')
        if kind == 'int':
            if not isinstance(value, int):
                raise bad('not an integer')
        else:
            # rclpy refuses ints for double parameters; we accept them from the
            # command line and YAML but coerce, so both paths agree on the value.
            if not isinstance(value, (int, float)):
                raise bad('not a number')
            value = float(value)
            if not math.isfinite(value):
                raise bad('not finite')
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            raise bad('out of range')
        if self.high is not None and (value > self.high or (self.high_open and value == self.high)):
            raise bad('out of range')
        return value


def _fmt(x: float) -> str:
    return str(x) if isinstance(x, int) else f'{x:g}'


def spec_table(specs: Iterable[ParamSpec]) -> dict[str, ParamSpec]:
    table: dict[str, ParamSpec] = {}
    for s in specs:
        if s.kind not in KINDS:
            raise AssertionError(f'bad kind {s.kind} for {s.name}')
        if s.name in table:
            raise AssertionError(f'duplicate parameter {s.name}')
        table[s.name] = s
    return table


def resolve(specs: Mapping[str, ParamSpec], values: Mapping[str, Any] | None = None,
            source: str = '', strict: bool = True) -> dict[str, Any]:
    """Defaults overlaid with ``values``, each validated.

    With ``strict`` an unknown name is an error (a typo must not silently
    fall back to a default).
    """
    values = dict(values or {})
    out = {}
    for name, spec in specs.items():
        out[name] = spec.validate(values.pop(name), source) if name in values else spec.default
    if strict and values:
        name = sorted(values)[0]
        close = [n for n in specs if n.split('.')[-1] == name.split('.')[-1]]
        hint = f' (did you mean {close[0]}?)' if close else ''
        where = f'{source}: ' if source else ''
        raise ConfigError(f'{where}unknown parameter {name}{hint}')
    return out


def flatten(d: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f'{prefix}{k}'
        if isinstance(v, Mapping):
            out.update(flatten(v, key + '.'))
        else:
            out[key] = v
    return out


def _node_keys(node_name: str | None) -> list[str]:
    keys = ['/**']
    if node_name:
        keys += [node_name, '/' + node_name, '/**/' + node_name]
    return keys


def _sections(path: str) -> list[tuple[str, dict[str, Any]]]:
    """(section key, flat parameters) of one ROS 2 parameter file, in file order."""
    if not os.path.exists(path):
        raise ConfigError(f'{path}: parameter file not found')
    if os.path.isdir(path):
        raise ConfigError(f'{path}: is a directory, not a parameter file')
    doc = read_yaml(path)
    if doc is None:
        return []
    if not isinstance(doc, dict):
        raise ConfigError(f'{path}: a ROS 2 parameter file maps node names to '
                          f'{{ros__parameters: ...}}, got {type(doc).__name__}')
    sections = []
    for key, body in doc.items():
        if not isinstance(body, dict) or 'ros__parameters' not in body:
            raise ConfigError(f'{path}: section {key!r} has no ros__parameters mapping')
        params = body['ros__parameters']
        if params is None:
            params = {}
        if not isinstance(params, dict):
            raise ConfigError(f'{path}: {key}.ros__parameters is not a mapping')
        sections.append((str(key), flatten(params)))
    return sections


def _merge(sections, node_names: Sequence[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if node_names is None:
        for _, p in sections:
            out.update(p)
        return out
    wanted: list[str] = []
    for n in node_names:
        wanted += _node_keys(n)
    # As rcl: wildcard sections first, then the node's own sections, each in
    # file order, so a node section wins over '/**' even from an earlier file.
    for key, p in sections:
        if key == '/**':
            out.update(p)
    for key, p in sections:
        if key != '/**' and key in wanted:
            out.update(p)
    return out


def load_param_file(path: str, node_names: Sequence[str] | None = None) -> dict[str, Any]:
    """Flat parameters from one ROS 2 parameter file for the given node names.

    ``/**`` applies to every node; a node's own section comes after and wins.
    With ``node_names`` None, every section is merged (file order).
    """
    return _merge(_sections(path), node_names)


def load_param_files(paths: Sequence[str], node_names: Sequence[str] | None = None) -> dict[str, Any]:
    """What rclpy gives a node started with these --params-file arguments: later
    files win within each level, and the node's own sections win over every
    file's ``/**``."""
    sections = []
    for p in paths or ():
        sections += _sections(p)
    return _merge(sections, node_names)


def parse_override(text: str) -> tuple[str, Any]:
    """``name:=value`` (as ``-p`` in --ros-args), value parsed as YAML. The name may
    carry a node prefix, ``node:name`` (as ROS's ``-p node:name:=value``): see
    :func:`split_node_name`."""
    if ':=' not in text:
        raise ConfigError(f'override {text!r} is invalid; allowed: name:=value')
    name, raw = text.split(':=', 1)
    try:
        value = yaml_load(raw) if raw.strip() else ''
    except yaml.YAMLError:
        raise ConfigError(f'override {text!r}: value is not valid YAML') from None
    return name.strip(), value


def split_node_name(name: str) -> tuple[str | None, str]:
    """``(node, name)`` of an override name: ``controller_node:piezo.d31`` gives
    ``('controller_node', 'piezo.d31')`` (a leading ``/`` on the node is dropped, as
    rcl does); a name without a prefix gives ``(None, name)``."""
    node, sep, rest = name.rpartition(':')
    if not sep:
        return None, name
    return node.strip().lstrip('/'), rest.strip()


def expand_scalar(spec: ParamSpec, value: Any) -> Any:
    """A single value given for an array parameter is that parameter's one-element
    list (for a per-mode array: the same value for every mode), so ``-p psmc.u:=0.5``
    means ``psmc.u:=[0.5]``. Anything else is returned unchanged."""
    if spec.kind.endswith('_array') and not isinstance(value, (list, tuple, Mapping)) \
            and value is not None:
        return [value]
    return value


def per_mode(values: Sequence[float], n: int, name: str) -> list[float]:
    """A gain list of length 1 (same for every mode) or exactly n."""
    values = list(values)
    if len(values) == 1:
        return values * n
    if len(values) != n:
        raise ConfigError(f'parameter {name} = {values!r} is invalid; '
                          f'allowed: 1 value or one per mode ({n})')
    return values

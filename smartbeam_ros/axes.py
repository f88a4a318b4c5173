"""Sweep axes: the values a parameter takes across runs (no ROS import).

One grammar for a study's ``sweep:`` and for ``smartbeam sweep``: an axis is
a list of values, or ``{from, to, num, scale}`` with ``scale`` ``lin``
(default) or ``log``. :func:`grid` is the product of the axes in the order
given (the last axis varies fastest); :func:`random_points` draws points
uniformly in the axes' ranges (log-uniformly on a log axis), reproducibly from
a seed.
"""
from __future__ import annotations

import itertools
from typing import Any, Mapping

import numpy as np

from .params import ConfigError

SCALES = ('lin', 'log')
_RANGE_KEYS = {'from', 'to', 'num', 'scale'}


def axis_values(name: str, spec: Any) -> list:
    """The values of one axis, from a list or a ``{from, to, num, scale}`` range."""
    if isinstance(spec, (list, tuple)):
        if not spec:
            raise ConfigError(f'axis {name} is empty; allowed: a non-empty list of values or '
                              '{from, to, num, scale}')
        return list(spec)
    if not isinstance(spec, Mapping):
        raise ConfigError(f'axis {name} = {spec!r} is invalid; allowed: a list of values or '
                          '{from, to, num, scale}')
    unknown = set(spec) - _RANGE_KEYS
    missing = {'from', 'to', 'num'} - set(spec)
    if unknown or missing:
        what = f'unknown key(s) {sorted(unknown)}' if unknown else f'missing {sorted(missing)}'
        raise ConfigError(f'axis {name}: {what}; allowed: from, to, num and optionally scale '
                          f'({"|".join(SCALES)})')
    lo, hi, num, scale = spec['from'], spec['to'], spec['num'], spec.get('scale', 'lin')
    for key, value in (('from', lo), ('to', hi)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise ConfigError(f'axis {name}: {key} = {value!r} is invalid; allowed: a finite number')
    if isinstance(num, bool) or not isinstance(num, int) or num < 1:
        raise ConfigError(f'axis {name}: num = {num!r} is invalid; allowed: an integer >= 1')
    if scale not in SCALES:
        raise ConfigError(f'axis {name}: scale = {scale!r} is invalid; allowed: {", ".join(SCALES)}')
    if scale == 'log':
        if lo <= 0 or hi <= 0:
            raise ConfigError(f'axis {name}: a log axis needs from and to > 0 (got {lo!r}, {hi!r})')
        values = np.geomspace(lo, hi, num)
    else:
        values = np.linspace(lo, hi, num)
    if num == 1:
        values = np.array([lo], dtype=float)
    if all(isinstance(v, int) for v in (lo, hi)) and scale == 'lin' and np.all(values == np.round(values)):
        return [int(v) for v in values]
    return [float(v) for v in values]


def parse_axes(axes: Any) -> dict[str, list]:
    if not isinstance(axes, Mapping) or not axes:
        raise ConfigError(f'sweep axes {axes!r} are invalid; allowed: a mapping NAME: values')
    return {str(name): axis_values(str(name), spec) for name, spec in axes.items()}


def grid(axes: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Every combination of the axes' values, the last axis fastest."""
    parsed = parse_axes(axes)
    names = list(parsed)
    return [dict(zip(names, combo)) for combo in itertools.product(*parsed.values())]


def random_points(axes: Mapping[str, Any], samples: int, seed: int = 0) -> list[dict[str, Any]]:
    """``samples`` points drawn in the axes' ranges (a list axis: one of its values)."""
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ConfigError(f'samples = {samples!r} is invalid; allowed: an integer >= 1')
    parse_axes(axes)
    rng = np.random.default_rng(seed)
    points = [{} for _ in range(samples)]
    for name, spec in axes.items():
        if isinstance(spec, Mapping):
            lo, hi = float(spec['from']), float(spec['to'])
            if spec.get('scale', 'lin') == 'log':
                draws = np.exp(rng.uniform(np.log(lo), np.log(hi), samples))
            else:
                draws = rng.uniform(lo, hi, samples)
            for point, value in zip(points, draws):
                point[name] = float(value)
        else:
            picks = rng.integers(0, len(spec), samples)
            for point, i in zip(points, picks):
                point[name] = spec[int(i)]
    return points

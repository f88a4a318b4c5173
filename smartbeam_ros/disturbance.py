"""Disturbance signals h(t) (newtons) for the paper's runs (pure Python/numpy, no ROS import).

The spatial load is h(t) times the load shape of the model (paper Eq. 39, see
model.MODEL_PARAMS load.*); this module only produces the time function.

- ``none``: h = 0. end_time = 0.0 (nothing to wait for), period None.
- ``impulse``: a rectangular pulse, h = peak for start <= t < start + width,
  else 0. The edges are compared with a tolerance of EDGE_TOLERANCE_S = 1e-9 s,
  so the rounding of t_k = k T (t_k is built from integer nanoseconds) never
  moves an edge by a sample: the sample at t_k = start is on, the one at
  t_k = start + width is off. end_time = start + width, period None.
- ``sine``: h = A sin(2 pi f (t - start) + phase) for t >= start (same edge
  tolerance), else 0. Persistent: end_time None, period 1/f.

The paper's presets are parameter files, ``config/disturbance_<name>.yaml``
(``impulse`` 1 N / 1 s, abstract and section 3 intro, the default reading;
``impulse_10n`` 10 N / 2 s, section 3.2; ``sine`` 0.5 N / 20 Hz; ``none``).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from .params import ParamSpec, resolve, spec_table

DISTURBANCE_TYPES = ('none', 'impulse', 'sine')
EDGE_TOLERANCE_S = 1e-9

DISTURBANCE_PARAMS = spec_table([
    ParamSpec('disturbance.type', 'impulse', 'string',
              'Disturbance h(t): none, impulse (rectangular pulse) or sine', choices=DISTURBANCE_TYPES),
    ParamSpec('disturbance.impulse.peak', 1.0, 'double', 'Pulse height (paper: 1 N, or 10 N in 3.2)', 'N'),
    ParamSpec('disturbance.impulse.width', 1.0, 'double', 'Pulse width (paper: 1 s, or 2 s in 3.2)', 's',
              low=0.0, low_open=True),
    ParamSpec('disturbance.impulse.start', 0.0, 'double', 'Pulse start time', 's', low=0.0),
    ParamSpec('disturbance.sine.amplitude', 0.5, 'double', 'Sine amplitude (paper: 0.5 N)', 'N'),
    ParamSpec('disturbance.sine.frequency', 20.0, 'double', 'Sine frequency (paper: 20 Hz)', 'Hz',
              low=0.0, low_open=True),
    ParamSpec('disturbance.sine.start', 0.0, 'double', 'Sine start time', 's', low=0.0),
    ParamSpec('disturbance.sine.phase', 0.0, 'double', 'Sine phase at the start time', 'rad'),
])

class Disturbance:
    """h(t) from a flat parameter dict (validated with DISTURBANCE_PARAMS, unknown keys ignored)."""

    def __init__(self, params: Mapping[str, Any] | None = None, source: str = ''):
        p = resolve(DISTURBANCE_PARAMS, params, source=source, strict=False)
        self.params = p
        self.kind = p['disturbance.type']
        if self.kind == 'impulse':
            self.peak = p['disturbance.impulse.peak']
            self.start = p['disturbance.impulse.start']
            self.width = p['disturbance.impulse.width']
            self.end_time: float | None = self.start + self.width
            self.period: float | None = None
        elif self.kind == 'sine':
            self.amplitude = p['disturbance.sine.amplitude']
            self.frequency = p['disturbance.sine.frequency']
            self.start = p['disturbance.sine.start']
            self.phase = p['disturbance.sine.phase']
            self.end_time = None
            self.period = 1.0 / self.frequency
        else:
            self.start = 0.0
            self.end_time = 0.0
            self.period = None

    def value(self, t: float) -> float:
        """h(t) in newtons."""
        if self.kind == 'impulse':
            tol = EDGE_TOLERANCE_S
            return self.peak if (t >= self.start - tol and t < self.end_time - tol) else 0.0
        if self.kind == 'sine':
            if t < self.start - EDGE_TOLERANCE_S:
                return 0.0
            return self.amplitude * math.sin(2.0 * math.pi * self.frequency * (t - self.start) + self.phase)
        return 0.0

    def values(self, t) -> np.ndarray:
        """h at an array of times (the same numbers as value(), element by element)."""
        return np.array([self.value(float(ti)) for ti in np.asarray(t, dtype=float).ravel()])

    def describe(self) -> dict:
        """JSON-able summary: kind, start, end_time, period and this kind's parameters."""
        prefix = f'disturbance.{self.kind}.'
        return {
            'kind': self.kind,
            'start': self.start,
            'end_time': self.end_time,
            'period': self.period,
            'parameters': {k: v for k, v in self.params.items()
                           if k == 'disturbance.type' or k.startswith(prefix)},
        }

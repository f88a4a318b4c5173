"""Run metrics from plain arrays (shared by the simulation and bag analysis; no ROS import).

Inputs: t (K,) seconds, q (K, N) modal displacements, v_a (K, N_a) actuator
voltages commanded by the controller, optionally v_applied (K, N_a) the
voltages the plant's amplifier applied, the disturbance description
(Disturbance.describe(): kind, start, end_time, period), the controller's
voltage limit (None when disabled) and the settling window. All results are
JSON-able lists (floats, or None where a metric is undefined).

Definitions (per mode i unless stated):

- q_peak: max_k |q_i(t_k)| over the whole record.
- q_rms: sqrt(mean_k q_i(t_k)^2) over the whole record.
- settling_time_s: for a transient disturbance (end_time not None; impulse:
  start + width, none: 0), the last sample time t_k >= end_time at which
  |q_i| > 2 % of q_peak_i, minus end_time. 0.0 when |q_i| never exceeds the
  band after end_time (or q_peak_i = 0). Settled means it stays in the band:
  the record must go on for at least the settling window after the last
  exceedance (and after end_time), three periods of the slowest controlled
  mode (:func:`settling_window`), else None (a ringing record that ends near a
  zero crossing is not settled). None as well when the record ends before
  end_time, and for a persistent disturbance. Rounded to 1 ns (sample times
  are integer nanoseconds).
- steady_state_amplitude: for a persistent disturbance (period not None), max
  |q_i| over the last n whole periods of the record, n = min(5, number of whole
  periods after the disturbance start); None when not even one whole period is
  recorded, and None for transient disturbances.
- v_peak (per actuator): max_k |v(t_k)| of the applied voltage (the command
  when no applied voltage is known).
- v_rms (per actuator): sqrt(mean_k v(t_k)^2), the same voltage.
- v_command_peak (per actuator): max_k |v_a(t_k)| of the controller's command.
- amplifier_limit_fraction (per actuator): fraction of samples in which the
  amplifier applied another voltage than commanded (its limit or slew rate);
  None per actuator when no applied voltage is known.
- voltage_limit_fraction (per actuator): fraction of samples with
  |v_a| >= the controller's own limit (1 - 1e-9), i.e. at its clip; 0.0 when
  that limit is off.
- v_s_peak, v_s_rms (per sensor): max_k |v_s(t_k)| and sqrt(mean_k v_s(t_k)^2);
  only for recordings without the modal state (a replay's), whose metrics are
  these and the actuator ones (:func:`sensor_metrics`, :func:`actuator_metrics`).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

SETTLING_BAND = 0.02
SETTLING_PERIODS = 3
STEADY_STATE_PERIODS = 5
_TIME_TOL = 1e-9

DEFINITIONS = {
    'q_peak': 'max |q_i| over the record',
    'q_rms': 'RMS of q_i over the record',
    'settling_time_s': 'last time |q_i| > 2 % of q_peak_i, from the disturbance end; settled only '
                       'when 3 periods of the slowest controlled mode follow it in the record '
                       '(None: persistent, or not settled in the record)',
    'steady_state_amplitude': 'max |q_i| over the last (up to 5) whole periods of a persistent '
                              'disturbance (None for transients)',
    'v_peak': 'max |v| of the applied voltage per actuator',
    'v_rms': 'RMS of the applied voltage per actuator',
    'v_command_peak': 'max |v_a| of the controller\'s command per actuator',
    'amplifier_limit_fraction': 'fraction of samples the amplifier applied less than commanded',
    'voltage_limit_fraction': 'fraction of samples with |v_a| at the controller\'s own limit '
                              '(0 without limit)',
}
# The metrics of a recording without the modal state (a replay's): these and the actuator ones.
SENSOR_DEFINITIONS = {
    'v_s_peak': 'max |v_s| per sensor (recordings without the modal state, e.g. of a replay)',
    'v_s_rms': 'RMS of v_s per sensor (recordings without the modal state)',
}


def _floats(x) -> list:
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


def settling_window(frequencies_hz, n_controlled: int | None = None) -> float:
    """SETTLING_PERIODS periods of the slowest of the first ``n_controlled`` modes (s)."""
    f = np.asarray(frequencies_hz, dtype=float).ravel()
    if n_controlled:
        f = f[:max(1, n_controlled)]
    return SETTLING_PERIODS / float(f.min())


def settling_times(t: np.ndarray, q: np.ndarray, end_time: float | None,
                   window: float | None = None) -> list:
    """Per-mode settling time as defined in the module docstring (``window`` in s;
    None: the record only has to end inside the band)."""
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float).reshape(len(t), -1)
    if end_time is None:
        return [None] * q.shape[1]
    if len(t) == 0 or t[-1] < end_time - _TIME_TOL:
        return [None] * q.shape[1]
    after = t >= end_time - _TIME_TOL
    T = float(t[1] - t[0]) if len(t) > 1 else 0.0
    out = []
    for i in range(q.shape[1]):
        a = np.abs(q[:, i])
        peak = a.max()
        outside = after & (a > SETTLING_BAND * peak)
        if peak == 0.0:
            out.append(0.0)
            continue
        last = int(np.flatnonzero(outside)[-1]) if outside.any() else None
        # The record must show the band holding: a window in it after the last exceedance.
        since = end_time if last is None else float(t[last])
        if window is None:
            settled = last is None or last < len(t) - 1
        else:
            settled = float(t[-1]) + T - since >= window - _TIME_TOL
        if not settled:
            out.append(None)
        else:
            out.append(0.0 if last is None else round(max(0.0, float(t[last] - end_time)), 9))
    return out


def steady_state_amplitudes(t: np.ndarray, q: np.ndarray, period: float | None,
                            start: float = 0.0) -> list:
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float).reshape(len(t), -1)
    if period is None or len(t) == 0:
        return [None] * q.shape[1]
    # The record covers [t_0, t_end + T); count whole periods after the start.
    T = t[1] - t[0] if len(t) > 1 else 0.0
    span = t[-1] + T - max(start, t[0])
    n = min(STEADY_STATE_PERIODS, int(math.floor(span / period + 1e-9)))
    if n < 1:
        return [None] * q.shape[1]
    window = t >= t[-1] + T - n * period - _TIME_TOL
    return _floats(np.abs(q[window]).max(axis=0))


def compute_metrics(t, q, v_a, disturbance: Mapping[str, Any], voltage_limit: float | None,
                    v_applied=None, settling_window: float | None = None) -> dict:
    """The metrics of one run (see the module docstring for every definition)."""
    t = np.asarray(t, dtype=float).ravel()
    K = len(t)
    q = np.asarray(q, dtype=float).reshape(K, -1)
    v_a = np.asarray(v_a, dtype=float).reshape(K, -1)
    v = v_a if v_applied is None else np.asarray(v_applied, dtype=float).reshape(K, -1)
    if K == 0:
        raise ValueError('no samples')
    persistent = disturbance.get('period') is not None and disturbance.get('end_time') is None
    end_time = None if persistent else disturbance.get('end_time', 0.0)
    return {
        'q_peak': _floats(np.abs(q).max(axis=0)),
        'q_rms': _floats(np.sqrt(np.mean(q ** 2, axis=0))),
        'settling_time_s': settling_times(t, q, end_time, settling_window),
        'steady_state_amplitude': (steady_state_amplitudes(t, q, disturbance.get('period'),
                                                           disturbance.get('start', 0.0) or 0.0)
                                   if persistent else [None] * q.shape[1]),
        **_actuator(v_a, v, voltage_limit, v_applied is not None),
    }


def _actuator(v_a: np.ndarray, v: np.ndarray, voltage_limit: float | None, applied: bool) -> dict:
    if voltage_limit is None:
        vfrac = [0.0] * v_a.shape[1]
    else:
        vfrac = _floats(np.mean(np.abs(v_a) >= voltage_limit * (1.0 - 1e-9), axis=0))
    return {
        'v_peak': _floats(np.abs(v).max(axis=0)),
        'v_rms': _floats(np.sqrt(np.mean(v ** 2, axis=0))),
        'v_command_peak': _floats(np.abs(v_a).max(axis=0)),
        'amplifier_limit_fraction': ([None] * v_a.shape[1] if not applied
                                     else _floats(np.mean(v != v_a, axis=0))),
        'voltage_limit_fraction': vfrac,
    }


def actuator_metrics(v_a, voltage_limit: float | None, v_applied=None) -> dict:
    """The per-actuator metrics of compute_metrics alone (v_peak ... voltage_limit_fraction),
    for a recording without the modal state (a replay's)."""
    v_a = np.asarray(v_a, dtype=float)
    v_a = v_a.reshape(len(v_a), -1)
    if len(v_a) == 0:
        raise ValueError('no samples')
    v = v_a if v_applied is None else np.asarray(v_applied, dtype=float).reshape(v_a.shape)
    return _actuator(v_a, v, voltage_limit, v_applied is not None)


def sensor_metrics(v_s) -> dict:
    """Per sensor: v_s_peak = max_k |v_s(t_k)|, v_s_rms = sqrt(mean_k v_s(t_k)^2) (V)."""
    v_s = np.asarray(v_s, dtype=float)
    v_s = v_s.reshape(len(v_s), -1)
    if len(v_s) == 0:
        raise ValueError('no samples')
    return {'v_s_peak': _floats(np.abs(v_s).max(axis=0)),
            'v_s_rms': _floats(np.sqrt(np.mean(v_s ** 2, axis=0)))}

"""Metrics against hand-built signals with known answers."""
import json
import math

import numpy as np
import pytest

from smartbeam_ros import metrics
from smartbeam_ros.metrics import DEFINITIONS, compute_metrics

RATE = 1000.0
IMPULSE = {'kind': 'impulse', 'start': 0.0, 'end_time': 1.0, 'period': None}
SINE = {'kind': 'sine', 'start': 0.0, 'end_time': None, 'period': 0.05}


def _t(duration):
    return np.arange(int(round(duration * RATE))) / RATE


def test_peak_rms_and_voltages():
    t = _t(2.0)
    q = np.column_stack([3e-4 * np.sin(2 * np.pi * 5 * t), np.full_like(t, -2e-6)])
    v = np.column_stack([10 * np.sin(2 * np.pi * 5 * t), np.zeros_like(t)])
    m = compute_metrics(t, q, v, SINE, None)
    assert m['q_peak'][0] == pytest.approx(3e-4, rel=1e-6)
    assert m['q_rms'][0] == pytest.approx(3e-4 / math.sqrt(2), rel=1e-9)  # 10 whole periods
    assert m['q_peak'][1] == 2e-6 and m['q_rms'][1] == pytest.approx(2e-6)
    assert m['v_peak'] == pytest.approx([10.0, 0.0], rel=1e-6)
    assert m['v_rms'][0] == pytest.approx(10 / math.sqrt(2), rel=1e-9)
    assert m['voltage_limit_fraction'] == [0.0, 0.0]


def test_settling_time_of_known_envelope():
    t = _t(10.0)
    tau = 0.4
    # plateau during the pulse, then an exponential decay of a 30 Hz oscillation's envelope
    q1 = np.where(t < 1.0, 1e-4, 1e-4 * np.exp(-(t - 1.0) / tau))
    q2 = np.where(t < 1.0, 0.0, 5e-5 * np.exp(-(t - 1.0) / 0.1))
    m = compute_metrics(t, np.column_stack([q1, q2]), np.zeros((len(t), 1)), IMPULSE, None)
    # last |q| > 2 % of peak: exp(-s/tau) = 0.02 -> s = tau ln 50, to within one sample
    assert m['settling_time_s'][0] == pytest.approx(tau * math.log(50), abs=1.5 / RATE)
    assert m['settling_time_s'][1] == pytest.approx(0.1 * math.log(50), abs=1.5 / RATE)
    assert m['steady_state_amplitude'] == [None, None]


def test_not_settled_persistent_and_short_records_give_none():
    t = _t(3.0)
    ringing = np.column_stack([1e-4 * np.exp(-t / 5.0) * np.cos(2 * np.pi * 12 * t)])
    m = compute_metrics(t, ringing, np.zeros((len(t), 1)), IMPULSE, None)
    assert m['settling_time_s'] == [None]          # still outside the band at the end
    m = compute_metrics(t, ringing, np.zeros((len(t), 1)), SINE, None)
    assert m['settling_time_s'] == [None]          # persistent: no settling time
    short = _t(0.5)
    m = compute_metrics(short, np.ones((len(short), 1)), np.zeros((len(short), 1)), IMPULSE, None)
    assert m['settling_time_s'] == [None]          # the record ends before the pulse does
    tiny = _t(0.03)
    m = compute_metrics(tiny, np.ones((len(tiny), 1)), np.zeros((len(tiny), 1)), SINE, None)
    assert m['steady_state_amplitude'] == [None]   # not one whole period


def test_settled_immediately_and_zero_response():
    t = _t(2.0)
    q = np.column_stack([np.where(t < 1.0, 1e-4, 0.0), np.zeros_like(t)])
    m = compute_metrics(t, q, np.zeros((len(t), 1)), IMPULSE, None)
    assert m['settling_time_s'] == [0.0, 0.0]
    m = compute_metrics(t, q, np.zeros((len(t), 1)), {'kind': 'none', 'end_time': 0.0, 'period': None}, None)
    assert m['settling_time_s'] == [1.0 - 1 / RATE, 0.0]


def test_steady_state_amplitude_uses_last_whole_periods():
    t = _t(3.0)
    # large start-up transient, then amplitude 2e-5 from t = 1 s
    amp = np.where(t < 1.0, 1e-3, 2e-5)
    q = (amp * np.sin(2 * np.pi * 20 * t + 0.1))[:, None]
    m = compute_metrics(t, q, np.zeros((len(t), 1)), SINE, None)
    assert m['steady_state_amplitude'][0] == pytest.approx(2e-5, rel=1e-3)
    assert m['q_peak'][0] == pytest.approx(1e-3, rel=1e-3)


def test_voltage_limit_fraction_counts_samples_at_the_clip():
    t = _t(1.0)
    v = np.zeros((len(t), 2))
    v[:250, 0] = 100.0
    v[250:300, 0] = -100.0 * (1 - 1e-12)   # at the clip, to rounding
    v[:, 1] = 99.0
    m = compute_metrics(t, np.zeros((len(t), 1)), v, IMPULSE, 100.0)
    assert m['voltage_limit_fraction'] == [0.3, 0.0]


def test_json_and_definitions():
    t = _t(1.5)
    m = compute_metrics(t, np.ones((len(t), 2)) * 1e-5, np.ones((len(t), 2)), IMPULSE, 50.0)
    assert json.loads(json.dumps(m)) == m
    assert set(m) == set(DEFINITIONS)
    for key in DEFINITIONS:
        assert f'- {key}' in metrics.__doc__
    for values in m.values():
        assert all(v is None or type(v) is float for v in values)

"""Disturbance signals: pulse edges on the sample grid, sine, presets, descriptions, bad input."""
import json
import math

import numpy as np
import pytest

from smartbeam_ros.disturbance import DISTURBANCE_PARAMS, DISTURBANCE_TYPES, Disturbance
from smartbeam_ros.runconfig import disturbance_presets

PRESETS = disturbance_presets()
from smartbeam_ros.params import ConfigError
from smartbeam_ros.simulation import sample_time_ns


def test_presets_are_the_papers_cases():
    assert set(PRESETS) == {'none', 'impulse', 'impulse_10n', 'sine'}
    imp = Disturbance(PRESETS['impulse'])
    assert (imp.kind, imp.peak, imp.width, imp.start) == ('impulse', 1.0, 1.0, 0.0)
    big = Disturbance(PRESETS['impulse_10n'])
    assert (big.peak, big.width) == (10.0, 2.0)
    sine = Disturbance(PRESETS['sine'])
    assert (sine.kind, sine.amplitude, sine.frequency) == ('sine', 0.5, 20.0)
    assert Disturbance(PRESETS['none']).kind == 'none'
    # The default reading is the abstract's 1 N / 1 s pulse.
    assert Disturbance({}).describe() == imp.describe()


@pytest.mark.parametrize('rate,start,width', [(1000.0, 0.0, 1.0), (3000.0, 0.1, 0.2),
                                              (1000.0, 0.25, 0.5), (7.0, 1.0, 2.0)])
def test_pulse_edges_fall_on_samples_despite_rounding(rate, start, width):
    d = Disturbance({'disturbance.type': 'impulse', 'disturbance.impulse.peak': 2.5,
                     'disturbance.impulse.start': start, 'disturbance.impulse.width': width})
    K = int(round((start + width + 1.0) * rate))
    h = np.array([d.value(sample_time_ns(k, rate) * 1e-9) for k in range(K)])
    on = np.flatnonzero(h)
    # exactly the samples k with start <= k/rate < start + width
    assert on[0] == round(start * rate)
    assert len(on) == round(width * rate)
    assert np.all(np.diff(on) == 1) and np.all(h[on] == 2.5)
    assert d.end_time == start + width and d.period is None


def test_pulse_edge_tolerance_is_about_a_nanosecond():
    d = Disturbance({'disturbance.type': 'impulse', 'disturbance.impulse.start': 1.0,
                     'disturbance.impulse.width': 1.0})
    assert d.value(1.0 - 1e-10) == 1.0 and d.value(1.0 - 1e-6) == 0.0
    assert d.value(2.0 - 1e-10) == 0.0 and d.value(2.0 - 1e-6) == 1.0


def test_sine_formula_start_and_period():
    d = Disturbance({'disturbance.type': 'sine', 'disturbance.sine.amplitude': 0.7,
                     'disturbance.sine.frequency': 13.0, 'disturbance.sine.start': 0.5,
                     'disturbance.sine.phase': 0.3})
    assert d.value(0.49) == 0.0
    for t in (0.5, 0.61, 3.3):
        assert d.value(t) == pytest.approx(0.7 * math.sin(2 * math.pi * 13.0 * (t - 0.5) + 0.3), abs=1e-15)
    assert d.end_time is None and d.period == pytest.approx(1 / 13.0)
    assert np.array_equal(d.values([0.1, 0.6]), [d.value(0.1), d.value(0.6)])


def test_none_is_zero_and_already_over():
    d = Disturbance(PRESETS['none'])
    assert all(d.value(t) == 0.0 for t in (0.0, 1.0, 100.0))
    assert d.end_time == 0.0 and d.period is None


@pytest.mark.parametrize('preset', sorted(PRESETS))
def test_describe_is_json_and_complete(preset):
    desc = Disturbance(PRESETS[preset]).describe()
    assert json.loads(json.dumps(desc)) == desc
    assert {'kind', 'start', 'end_time', 'period', 'parameters'} <= set(desc)
    assert desc['parameters']['disturbance.type'] == desc['kind']
    for k in desc['parameters']:
        assert k in DISTURBANCE_PARAMS


@pytest.mark.parametrize('params,name', [
    ({'disturbance.type': 'square'}, 'disturbance.type'),
    ({'disturbance.impulse.width': 0.0}, 'disturbance.impulse.width'),
    ({'disturbance.impulse.start': -1.0}, 'disturbance.impulse.start'),
    ({'disturbance.sine.frequency': -20.0}, 'disturbance.sine.frequency'),
    ({'disturbance.sine.amplitude': 'big'}, 'disturbance.sine.amplitude'),
])
def test_bad_input_one_line_config_error(params, name):
    with pytest.raises(ConfigError) as exc:
        Disturbance(params)
    msg = str(exc.value)
    assert name in msg and 'allowed' in msg and '\n' not in msg


def test_unknown_keys_are_ignored_and_types_listed():
    assert Disturbance({'beam.length': 0.3, 'disturbance.type': 'none'}).kind == 'none'
    assert DISTURBANCE_PARAMS['disturbance.type'].choices == DISTURBANCE_TYPES

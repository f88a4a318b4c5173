"""The reference loop: semantics, the analytic open-loop response, the paper's six runs, bad input."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from smartbeam_ros.controllers import ModalController
from smartbeam_ros.disturbance import Disturbance
from smartbeam_ros.runconfig import disturbance_presets

PRESETS = disturbance_presets()
from smartbeam_ros.model import BeamModel
from smartbeam_ros.params import ConfigError
from smartbeam_ros.simulation import SimResult, sample_time_ns, simulate
from smartbeam_ros.topics import DIAGNOSTIC_ROWS

RATE = 1000.0


@pytest.fixture(scope='module')
def beam():
    return BeamModel()


def test_sample_time_ns():
    assert sample_time_ns(0, 1000.0) == 0
    assert sample_time_ns(3, 3000.0) == 1_000_000
    assert sample_time_ns(1, 3000.0) == 333_333
    assert sample_time_ns(2, 3000.0) == 666_667
    assert isinstance(sample_time_ns(5, 7.0), int)
    assert sample_time_ns(10**9, 1000.0) == 10**15


def _step_response(m, c, k, F, tau):
    """Displacement and velocity of m x'' + c x' + k x = F H(tau), x(0) = x'(0) = 0 (underdamped)."""
    tau = np.maximum(tau, 0.0)
    wn = math.sqrt(k / m)
    zeta = c / (2 * math.sqrt(k * m))
    wd = wn * math.sqrt(1 - zeta ** 2)
    env = np.exp(-zeta * wn * tau)
    x = F / k * (1 - env * (np.cos(wd * tau) + zeta * wn / wd * np.sin(wd * tau)))
    v = F / k * (wn ** 2 / wd) * env * np.sin(wd * tau)
    return x, v


@pytest.mark.parametrize('rate,start,width,duration', [(1000.0, 0.0, 1.0, 3.0),
                                                       (2000.0, 0.25, 0.5, 2.0)])
def test_open_loop_matches_analytic_pulse_response(beam, rate, start, width, duration):
    """Superposition of two underdamped step responses, independent of the ZOH discretisation."""
    dist = Disturbance({'disturbance.type': 'impulse', 'disturbance.impulse.peak': 1.0,
                        'disturbance.impulse.start': start, 'disturbance.impulse.width': width})
    r = simulate(beam, ModalController(beam, {'controller_type': 'off'}, 1 / rate), dist, rate, duration)
    assert np.all(r.v_a == 0.0)
    for i in range(beam.n_modes):
        F = beam.load_vector[i] * 1.0
        x1, v1 = _step_response(beam.m[i], beam.c[i], beam.k[i], F, r.t - start)
        x2, v2 = _step_response(beam.m[i], beam.c[i], beam.k[i], F, r.t - (start + width))
        q_ref = np.where(r.t >= start, x1, 0.0) - np.where(r.t >= start + width, x2, 0.0)
        qd_ref = np.where(r.t >= start, v1, 0.0) - np.where(r.t >= start + width, v2, 0.0)
        assert np.max(np.abs(r.q[:, i] - q_ref)) <= 1e-9 * np.max(np.abs(q_ref))
        assert np.max(np.abs(r.qdot[:, i] - qd_ref)) <= 1e-9 * np.max(np.abs(qd_ref))


def test_loop_semantics(beam):
    ctrl = ModalController(beam, {'controller_type': 'psmc_aac'}, 1 / RATE)
    dist = Disturbance(PRESETS['sine'])
    r = simulate(beam, ctrl, dist, RATE, 0.5)
    K = 500
    assert isinstance(r, SimResult) and r.n_samples == K
    assert r.q.shape == r.qdot.shape == (K, 2) and r.v_s.shape == (K, 2) and r.v_a.shape == (K, 2)
    assert np.array_equal(r.t_ns, [sample_time_ns(k, RATE) for k in range(K)])
    assert np.array_equal(r.t, r.t_ns * 1e-9)
    assert np.array_equal(r.h, [dist.value(tk) for tk in r.t])
    assert np.all(r.q[0] == 0) and np.all(r.qdot[0] == 0)      # x(0) = 0
    assert np.allclose(r.v_s, r.q @ beam.alpha.T, rtol=1e-13, atol=0)
    # x(k+1) = Ad x(k) + Bd [v_a(k); h(k)]
    Ad, Bd = beam.discretize(1 / RATE)
    X = np.hstack([r.q, r.qdot])
    pred = X[:-1] @ Ad.T + np.column_stack([r.v_a, r.h])[:-1] @ Bd.T
    assert np.allclose(X[1:], pred, rtol=0, atol=1e-12 * np.abs(X).max())
    assert np.allclose(r.x_final, Ad @ X[-1] + Bd @ np.r_[r.v_a[-1], r.h[-1]], rtol=1e-12)
    # v_a(k) depends on v_s(0..k) only: replaying the recorded v_s reproduces it exactly
    fresh = ModalController(beam, {'controller_type': 'psmc_aac'}, 1 / RATE)
    assert np.array_equal(np.array([fresh.step(v) for v in r.v_s]), r.v_a)
    assert list(r.diagnostics) == list(DIAGNOSTIC_ROWS)
    assert all(v.shape == (K, 2) for v in r.diagnostics.values())
    # the controller is reset at the start: a second run is identical
    r2 = simulate(beam, ctrl, dist, RATE, 0.5)
    assert np.array_equal(r2.v_a, r.v_a)


def test_sample_count_is_rounded(beam):
    ctrl = ModalController(beam, {'controller_type': 'off'}, 1 / RATE)
    assert simulate(beam, ctrl, Disturbance(), RATE, 0.0104).n_samples == 10
    assert simulate(beam, ctrl, Disturbance(), RATE, 0.0106).n_samples == 11


@pytest.fixture(scope='module')
def six_runs(beam):
    """The paper's six runs: mass-normalised model, 1 kHz, paper presets and gains."""
    out = {}
    for dist, duration in (('impulse', 5.0), ('sine', 3.0)):
        for kind in ('off', 'pd', 'psmc_aac'):
            ctrl = ModalController(beam, {'controller_type': kind}, 1 / RATE)
            out[kind, dist] = simulate(beam, ctrl, Disturbance(PRESETS[dist]), RATE, duration)
    return out


def test_six_paper_runs_complete(six_runs):
    assert len(six_runs) == 6
    for (kind, dist), r in six_runs.items():
        assert r.controller_type == kind and r.disturbance['kind'] == dist
        assert np.all(np.isfinite(r.q)) and np.all(np.isfinite(r.v_a))
        m = r.metrics()
        assert json.loads(json.dumps(m)) == m
        assert len(m['q_peak']) == 2 and len(m['v_peak']) == 2


def test_pd_reduces_open_loop_rms_for_the_impulse(six_runs):
    off = six_runs['off', 'impulse'].metrics()
    pd = six_runs['pd', 'impulse'].metrics()
    for i in range(2):
        assert pd['q_rms'][i] < off['q_rms'][i]
    assert pd['settling_time_s'][0] is not None and pd['settling_time_s'][0] < 1.0
    assert off['settling_time_s'][0] is None   # 0.25 % damping: rings far beyond 5 s


def test_sine_runs_reach_a_steady_state_amplitude(six_runs):
    for kind in ('pd', 'psmc_aac'):
        m = six_runs[kind, 'sine'].metrics()
        assert all(a is not None and a > 0 for a in m['steady_state_amplitude'])
        assert m['settling_time_s'] == [None, None]


@pytest.mark.parametrize('rate,duration', [(0.0, 1.0), (-1000.0, 1.0), (1000.0, 0.0), (1000.0, -2.0),
                                           (float('nan'), 1.0), (1000.0, 1e-5)])
def test_bad_rate_or_duration(beam, rate, duration):
    ctrl = ModalController(beam, {}, 1e-3)
    with pytest.raises(ConfigError) as exc:
        simulate(beam, ctrl, Disturbance(), rate, duration)
    assert 'allowed' in str(exc.value) and '\n' not in str(exc.value)


def test_rate_must_match_controller_period(beam):
    with pytest.raises(ConfigError, match='sample period'):
        simulate(beam, ModalController(beam, {}, 1e-3), Disturbance(), 2000.0, 1.0)


def test_controller_uses_its_own_model_copy(beam):
    wrong = BeamModel({'piezo.bonding': 'pin_force'})  # actuation overstated by ~3x in the plant
    dist = Disturbance(PRESETS['impulse'])
    same = simulate(beam, ModalController(beam, {'controller_type': 'pd'}, 1e-3), dist, RATE, 1.0)
    other = simulate(beam, ModalController(wrong, {'controller_type': 'pd'}, 1e-3), dist, RATE, 1.0)
    assert not np.allclose(same.v_a, other.v_a)
    assert np.all(np.isfinite(other.q))


def test_a_long_run_completes_and_stays_bounded(beam):
    # Speed is measured by `smartbeam bench`, not here: only that 4 s of PSMC+AAC complete.
    ctrl = ModalController(beam, {'controller_type': 'psmc_aac'}, 1e-3)
    r = simulate(beam, ctrl, Disturbance(PRESETS['sine']), RATE, 4.0)
    assert r.n_samples == 4000 and np.all(np.isfinite(r.q)) and np.max(np.abs(r.v_a)) < 100.0


def test_core_modules_import_no_ros():
    code = ('import sys; import smartbeam_ros.controllers, smartbeam_ros.disturbance, '
            'smartbeam_ros.metrics, smartbeam_ros.simulation; '
            'print(any(m.split(".")[0] in ("rclpy", "rosidl_runtime_py") for m in sys.modules))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == 'False'

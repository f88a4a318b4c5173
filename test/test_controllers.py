"""Controllers: PSMC closed form, PD equivalence, AAC learning and boundedness, stability, params."""
import math

import numpy as np
from numpy.polynomial import chebyshev
import pytest

from smartbeam_ros.controllers import (CONTROLLER_PARAMS, CONTROLLER_TYPES, AACompensator,
                                       ModalController, PSMCLaw, check_stability,
                                       pd_closed_loop_spectral_radius)
from smartbeam_ros.disturbance import Disturbance
from smartbeam_ros.runconfig import disturbance_presets

PRESETS = disturbance_presets()
from smartbeam_ros.model import BeamModel
from smartbeam_ros.params import ConfigError
from smartbeam_ros.simulation import simulate
from smartbeam_ros.topics import DIAGNOSTIC_ROWS

T = 1e-3
RATE = 1000.0


@pytest.fixture(scope='module')
def beam():
    return BeamModel()


@pytest.fixture(scope='module')
def beam1():
    """Single mode, one collocated patch pair at mid-span."""
    return BeamModel({'beam.num_modes': 1, 'piezo.centers': [0.15]})


def _loop(plant, law, dist, K):
    """Exact-ZOH closed loop written out here, independent of simulation.simulate."""
    Ad, Bd = plant.discretize(T)
    x = np.zeros(2 * plant.n_modes)
    out = []
    for k in range(K):
        v_a = law(plant.alpha @ x[:plant.n_modes])
        out.append(v_a)
        x = Ad @ x + Bd @ np.r_[v_a, dist.value(k * T)]
    return np.array(out)


# ------------------------------------------------------------------ PSMC
@pytest.mark.parametrize('convention', ['time_constant', 'rate'])
def test_psmc_with_huge_U_equals_backward_euler_pd_on_closed_loop(beam, convention):
    kp, kd = 400.0, 100.0
    ctrl = ModalController(beam, {'controller_type': 'psmc_aac', 'aac.enabled': False,
                                  'psmc.u': [1e12], 'psmc.kchi': [kp], 'psmc.kd': [kd],
                                  'psmc.lambda_convention': convention}, T)
    ia, im = np.linalg.inv(beam.alpha), np.linalg.inv(beam.mu)
    prev = []

    def pd(v_s):  # backward-Euler PD, e(-1) := e(0)
        e = -(ia @ v_s)
        ep = prev[-1] if prev else e
        prev.append(e)
        return im @ (kp * e + kd * (e - ep) / T)

    dist = Disturbance(PRESETS['impulse_10n'])
    ref = _loop(beam, pd, dist, 3000)
    got = _loop(beam, ctrl.step, dist, 3000)
    assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref))


def _random_psmc_case(rng, n):
    kchi = rng.uniform(0.0, 1000.0, n)
    kd = rng.uniform(0.1, 300.0, n)
    lam = 10.0 ** rng.uniform(-3, 1.5, n)
    U = 10.0 ** rng.uniform(-3, 3, n)
    Ts = 10.0 ** rng.uniform(-5, -1)
    law = PSMCLaw(kchi, kd, lam, U, Ts)
    law.e_chi = rng.normal(0, 1e-2, n)
    e = rng.normal(0, 1e-2, n)
    edot = rng.normal(0, 1.0, n)
    return law, kchi, kd, lam, U, Ts, e, edot


def _check_implicit(u, force, e_chi, e_chi_prev, sigma, kchi, kd, lam, U, Ts):
    """Kchi e_chi + Kd nabla e_chi = force, u in U sgn(sigma_s) (set-valued at 0), |u| <= U."""
    lhs = kchi * e_chi + kd * (e_chi - e_chi_prev) / Ts
    scale = np.abs(kchi * e_chi) + np.abs(kd * e_chi / Ts) + np.abs(kd * e_chi_prev / Ts) + np.abs(force)
    assert np.all(np.abs(lhs - force) <= 1e-9 * scale + 1e-300)
    # sigma_s = e_s + Lambda nabla e_s with e_s = e - e_chi and nabla e = edot
    sigma_s = sigma - e_chi - lam * (e_chi - e_chi_prev) / Ts
    tol = 1e-9 * (np.abs(sigma) + np.abs(e_chi) + lam * (np.abs(e_chi) + np.abs(e_chi_prev)) / Ts)
    assert np.all(np.abs(u) <= U * (1 + 1e-15))
    upper, lower = u >= U * (1 - 1e-12), u <= -U * (1 - 1e-12)
    inner = ~(upper | lower)
    assert np.all(np.abs(sigma_s[inner]) <= tol[inner])   # sgn(0) = [-1, 1]
    assert np.all(sigma_s[upper] >= -tol[upper])          # sgn = +1
    assert np.all(sigma_s[lower] <= tol[lower])           # sgn = -1
    return inner.sum(), (upper | lower).sum()


def test_psmc_closed_form_solves_implicit_proxy_equations_on_random_inputs():
    rng = np.random.default_rng(1)
    counts = np.zeros(2, int)
    for _ in range(50):
        law, kchi, kd, lam, U, Ts, e, edot = _random_psmc_case(rng, 400)
        prev = law.e_chi.copy()
        f = law.step(e, edot)
        counts += _check_implicit(f, f, law.e_chi, prev, e + lam * edot, kchi, kd, lam, U, Ts)
    assert counts.min() > 1000  # both the linear and the saturated branch were exercised


def test_psmc_inside_placement_solves_implicit_equations_and_bounds_total_command():
    rng = np.random.default_rng(2)
    for _ in range(20):
        law, kchi, kd, lam, U, Ts, e, edot = _random_psmc_case(rng, 400)
        xi = rng.normal(0, 1.0, 400) * U
        prev = law.e_chi.copy()
        u = law.step(e, edot, xi)
        # Kchi e_chi + Kd nabla e_chi = U sgn(sigma_s) - xi, and |u| <= U
        _check_implicit(u, u - xi, law.e_chi, prev, e + lam * edot, kchi, kd, lam, U, Ts)


def test_psmc_force_bounded_in_closed_loop(beam):
    ctrl = ModalController(beam, {'controller_type': 'psmc_aac'}, T)
    r = simulate(beam, ctrl, Disturbance(PRESETS['impulse_10n']), RATE, 3.0)
    f = r.diagnostics['sliding_force']
    assert np.all(np.abs(f) <= 1.0 + 1e-12)
    assert r.diagnostics['saturated'].max() == 1.0  # the 10 N case does saturate mode 1


def test_lambda_convention_only_matters_when_saturated(beam):
    res = {}
    for conv in ('time_constant', 'rate'):
        for preset in ('impulse', 'impulse_10n'):
            ctrl = ModalController(beam, {'controller_type': 'psmc_aac', 'aac.enabled': False,
                                          'psmc.lambda_convention': conv}, T)
            res[conv, preset] = simulate(beam, ctrl, Disturbance(PRESETS[preset]), RATE, 2.0).q
    a, b = res['time_constant', 'impulse'], res['rate', 'impulse']
    assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(a))   # 1 N never saturates
    a, b = res['time_constant', 'impulse_10n'], res['rate', 'impulse_10n']
    assert np.max(np.abs(a - b)) > 1e-3 * np.max(np.abs(a))


# ------------------------------------------------------------------- AAC
def test_chebyshev_basis_matches_cosine_definition_and_rewindows():
    aac = AACompensator(2, T, beta=15, q=1.0, horizon=0.1)
    M = aac.window_samples
    assert M == 100
    for i in (0, 1, 37, M - 1):
        tau = 2.0 * i * T / 0.1 - 1.0
        ref = np.cos(np.arange(15) * math.acos(tau))  # T_n(cos th) = cos(n th)
        assert np.allclose(aac.basis(i), ref, rtol=0, atol=1e-12)
    de = np.array([1e-3, -2e-3])
    for _ in range(M):
        aac.step(de)
    W_end = aac.W.copy()
    assert np.allclose(W_end, np.outer(sum(aac.basis(i) for i in range(M)), de))
    aac.step(de)  # first sample of window 2: reset, then one update at tau = -1
    assert aac.windows == 1
    assert np.allclose(aac.W, np.outer(aac.basis(0), de))


def test_aac_projection_leakage_and_freeze():
    aac = AACompensator(2, T, beta=5, q=1.0, horizon=1.0, projection=True, w_max=0.5)
    for _ in range(50):
        aac.step(np.array([1.0, -1.0]))
    assert np.abs(aac.W).max() <= 0.5
    leak = AACompensator(1, T, beta=3, q=1.0, horizon=10.0, leakage=2.0)
    leak.step(np.array([1.0]))
    W0 = leak.W.copy()
    for _ in range(100):
        leak.step(np.array([0.0]))
    assert np.allclose(leak.W, W0 * math.exp(-2.0 * T * 100))
    fr = AACompensator(2, T, beta=3, q=1.0, horizon=1.0, freeze_on_saturation=True)
    fr.step(np.array([1.0, 1.0]), frozen=np.array([True, False]))
    assert np.all(fr.W[:, 0] == 0.0) and np.all(fr.W[:, 1] != 0.0)


def _aac_ratio(beam1, dist_params, extra, duration=4.0):
    base = {'controller_type': 'psmc_aac', 'aac.horizon': 8.0, **extra}
    on = simulate(beam1, ModalController(beam1, base, T), Disturbance(dist_params), RATE, duration)
    off = simulate(beam1, ModalController(beam1, {**base, 'aac.enabled': False}, T),
                   Disturbance(dist_params), RATE, duration)
    sel = on.t >= duration / 2
    ratio = math.sqrt(np.mean(on.q[sel] ** 2) / np.mean(off.q[sel] ** 2))
    b = beam1.load_vector[0]
    xi = on.diagnostics['compensator'][sel, 0]
    fit = math.sqrt(np.mean((xi + b * on.h[sel]) ** 2) / np.mean((b * on.h[sel]) ** 2))
    return ratio, fit


CONSTANT = {'disturbance.type': 'impulse', 'disturbance.impulse.width': 100.0}
SLOW = {'disturbance.type': 'sine', 'disturbance.sine.frequency': 0.5, 'disturbance.sine.amplitude': 1.0}


def test_aac_learns_constant_disturbance_with_scaled_q(beam1):
    # Q = 1e-4 (1/Q ~ 1.6 (k_1 + Kchi)); one basis window over the whole run.
    # Measured: RMS error over the second half 0.47 x the no-AAC run.
    ratio, fit = _aac_ratio(beam1, CONSTANT, {'aac.q': [1e-4]})
    assert ratio < 0.6
    assert fit < 0.6  # xi_hat approaches -b_f h


def test_aac_learns_slowly_varying_disturbance_with_scaled_q(beam1):
    # 0.5 Hz, 1 N; measured ratio 0.085.
    ratio, fit = _aac_ratio(beam1, SLOW, {'aac.q': [1e-4]})
    assert ratio < 0.15
    assert fit < 0.15


def test_aac_with_paper_q_is_negligible(beam1):
    # Q = 75 (paper) in mass-normalised units: xi_hat ~ 1e-5 against a 0.7 load; documented finding.
    ratio, _ = _aac_ratio(beam1, SLOW, {})
    assert abs(ratio - 1.0) < 1e-3


class _WatchW(ModalController):
    """Records max |W| at every step (the controller under test, unchanged otherwise)."""

    def reset(self):
        super().reset()
        self.w_trace = []

    def step(self, v_s):
        v_a = super().step(v_s)
        self.w_trace.append(np.abs(self.aac.W).max())
        return v_a


def test_aac_weights_stay_bounded_on_600_s_persistent_sine_default_config(beam):
    """Default config (reset re-windowing, no projection, no leakage): W does not grow.

    Reference bound: with reset, W over a window is sum phi de / Q with |T_n| <= 1,
    so |W| <= (total variation of e within the window) / Q.
    """
    ctrl = _WatchW(beam, {'controller_type': 'psmc_aac'}, T)
    assert not ctrl.params['aac.projection'] and ctrl.params['aac.leakage'] == 0.0
    r = simulate(beam, ctrl, Disturbance(PRESETS['sine']), RATE, 600.0)
    w = np.array(ctrl.w_trace)
    assert len(w) == 600_000 and np.all(np.isfinite(w))
    per_minute = w.reshape(10, -1).max(axis=1)
    assert per_minute[-1] <= 1.01 * per_minute[0]  # no drift from minute 1 to minute 10
    e = -r.v_s @ np.linalg.pinv(beam.alpha).T
    de = np.abs(np.diff(e, axis=0, prepend=e[:1])).max(axis=1)
    tv = np.cumsum(de.reshape(-1, ctrl.aac.window_samples), axis=1).ravel()
    assert np.all(w <= tv / 75.0 * (1 + 1e-9) + 1e-300)


# -------------------------------------------------------------- stability
def test_pd_paper_gains_stable_at_1khz(beam):
    rho = pd_closed_loop_spectral_radius(beam, beam, 400.0, 100.0, 1e-3)
    assert rho < 1.0
    assert check_stability(beam, beam, {'controller_type': 'pd'}, 1e-3) is None
    assert ModalController(beam, {'controller_type': 'pd'}, 1e-3).stability_warning is None


@pytest.mark.parametrize('kd,T_s', [(3000.0, 1e-3), (100.0, 1e-2)])
def test_unstable_gain_rate_combination_detected(beam, kd, T_s):
    assert pd_closed_loop_spectral_radius(beam, beam, 400.0, kd, T_s) > 1.0
    params = {'controller_type': 'pd', 'pd.kd': [kd]}
    msg = check_stability(beam, beam, params, T_s)
    assert msg and 'pd.kd' in msg and 'unstable' in msg and '\n' not in msg
    with pytest.raises(ConfigError, match='pd.kd'):
        check_stability(beam, beam, params, T_s, strict=True)
    assert ModalController(beam, params, T_s).stability_warning == msg
    psmc = {'controller_type': 'psmc_aac', 'psmc.kd': [kd]}
    assert 'psmc.kd' in check_stability(beam, beam, psmc, T_s)


@pytest.mark.parametrize('kd,fc', [(100.0, 0.0), (3000.0, 0.0), (1900.0, 50.0)])
def test_spectral_radius_matches_observed_growth_rate(beam, kd, fc):
    """The closed-loop matrix predicts the decay/growth of the real controller loop."""
    rho = pd_closed_loop_spectral_radius(beam, beam, 400.0, kd, T, fc)
    ctrl = ModalController(beam, {'controller_type': 'pd', 'pd.kd': [kd],
                                  'measurement.velocity_filter_hz': fc}, T)
    Ad, Bd = beam.discretize(T)
    x = np.array([1e-4, 3e-6, 0.0, 0.0])
    norms = []
    for _ in range(1500):
        x = Ad @ x + Bd[:, :2] @ ctrl.step(beam.alpha @ x[:2])
        norms.append(np.linalg.norm(x))
        if norms[-1] > 1e100:  # fast growth: enough samples already
            break
    n = len(norms) // 2
    growth = (norms[-1] / norms[-1 - n]) ** (1 / n)
    assert growth == pytest.approx(rho, abs=2e-3)


# ------------------------------------------------------- ModalController
def test_velocity_filter_is_exact_first_order_low_pass(beam):
    fc = 30.0
    ctrl = ModalController(beam, {'controller_type': 'pd', 'pd.kp': [0.0], 'pd.kd': [1.0],
                                  'measurement.velocity_filter_hz': fc}, T)
    c = np.array([2e-3, -1e-3])  # constant modal velocity from t = 0
    for k in range(200):
        ctrl.step(beam.alpha @ (c * k * T))
        edot = ctrl.last_diagnostics['modal_command']
        # e = -q, so edot = -c (1 - exp(-2 pi fc t_k)): the continuous filter's response
        assert np.allclose(edot, -c * (1 - math.exp(-2 * math.pi * fc * k * T)), rtol=1e-9, atol=1e-15)


def test_first_sample_has_no_derivative_kick(beam):
    ctrl = ModalController(beam, {'controller_type': 'pd'}, T)
    q = np.array([1e-4, -2e-5])
    ctrl.step(beam.alpha @ q)
    assert np.allclose(ctrl.last_diagnostics['modal_command'], -400.0 * q, rtol=1e-12)


def test_diagnostics_rows_and_zeros(beam):
    for kind in CONTROLLER_TYPES:
        ctrl = ModalController(beam, {'controller_type': kind}, T)
        ctrl.step(beam.alpha @ np.array([1e-4, 1e-6]))
        v_a = ctrl.step(beam.alpha @ np.array([2e-4, 1e-6]))
        d = ctrl.last_diagnostics
        assert tuple(d) == DIAGNOSTIC_ROWS
        assert all(v.shape == (2,) for v in d.values())
        assert ctrl.last_diagnostics_array.shape == (len(DIAGNOSTIC_ROWS), 2)
        if kind != 'psmc_aac':
            for row in ('proxy_error', 'sliding_force', 'compensator', 'saturated'):
                assert np.all(d[row] == 0.0)
        # modal_command is the u that mu^+ maps to v_a
        u = d['modal_command']
        assert np.allclose(beam.mu @ v_a, u, rtol=0, atol=1e-12 * np.abs(u).max() + 1e-300)
    off = ModalController(beam, {'controller_type': 'off'}, T)
    assert np.all(off.step(beam.alpha @ np.array([1e-3, 0.0])) == 0.0)


def test_voltage_limit_clips(beam):
    ctrl = ModalController(beam, {'controller_type': 'pd', 'actuation.voltage_limit_enabled': True,
                                  'actuation.voltage_limit': 5.0}, T)
    assert ctrl.voltage_limit == 5.0
    assert ModalController(beam, {}, T).voltage_limit is None
    r = simulate(beam, ctrl, Disturbance(PRESETS['impulse']), RATE, 1.0)
    assert np.abs(r.v_a).max() == 5.0
    assert r.metrics()['voltage_limit_fraction'][0] > 0.0


def test_non_finite_input_raises_and_leaves_state(beam):
    a = ModalController(beam, {'controller_type': 'psmc_aac'}, T)
    b = ModalController(beam, {'controller_type': 'psmc_aac'}, T)
    seq = [beam.alpha @ np.array([1e-4 * k, 1e-6 * k]) for k in range(5)]
    for v in seq[:3]:
        a.step(v)
        b.step(v)
    for bad in ([np.nan, 0.0], [np.inf, 1.0], [1.0, 2.0, 3.0]):
        with pytest.raises(ValueError):
            a.step(np.array(bad))
    for v in seq[3:]:
        assert np.array_equal(a.step(v), b.step(v))


def test_set_params_validates_first_and_applies_at_next_step(beam):
    ctrl = ModalController(beam, {'controller_type': 'pd'}, T)
    v = beam.alpha @ np.array([1e-4, 0.0])
    u0 = ctrl.step(v)
    with pytest.raises(ConfigError):
        ctrl.set_params({'pd.kp': [500.0], 'pd.kd': [-1.0]})
    assert ctrl.params['pd.kp'] == [400.0] and ctrl._pending is None
    ctrl.set_params({'pd.kp': [800.0], 'unrelated.name': 3})
    assert ctrl.params['pd.kp'] == [400.0]  # not yet
    u1 = ctrl.step(v)  # same measurement: nabla e = 0, u doubles
    assert np.allclose(u1, 2 * u0, rtol=1e-12)
    with pytest.raises(ConfigError, match='pd.kp'):
        ctrl.validate_changes({'pd.kp': [1.0, 2.0, 3.0]})


def test_switch_resets_new_law_and_keeps_measurement_history(beam):
    params = {'controller_type': 'pd', 'psmc.u': [1e9]}
    ctrl = ModalController(beam, params, T)
    qs = [np.array([1e-4, 2e-6]) * (1 + 0.1 * k) for k in range(6)]
    for q in qs[:3]:
        ctrl.step(beam.alpha @ q)
    ctrl.set_params({'controller_type': 'psmc_aac', 'aac.enabled': False})
    ctrl.step(beam.alpha @ qs[3])
    # Reference: a fresh proxy (e_chi = 0) fed e(3) and nabla e(3) from the kept history.
    e3, e2 = -qs[3], -qs[2]
    ref = PSMCLaw([400.0] * 2, [100.0] * 2, [20.0] * 2, [1e9] * 2, T)
    u_ref = ref.step(e3, (e3 - e2) / T)
    d = ctrl.last_diagnostics
    assert np.allclose(d['modal_command'], u_ref, rtol=1e-12)
    assert np.allclose(d['proxy_error'], ref.e_chi, rtol=1e-12)
    # A gain change keeps the proxy state.
    ctrl.set_params({'psmc.kchi': [500.0]})
    ctrl.step(beam.alpha @ qs[4])
    ref.set_gains([500.0] * 2, [100.0] * 2, [20.0] * 2, [1e9] * 2)
    e4 = -qs[4]
    assert np.allclose(ctrl.last_diagnostics['modal_command'], ref.step(e4, (e4 - e3) / T), rtol=1e-12)


# ------------------------------------------------------------- bad input
@pytest.mark.parametrize('params,name', [
    ({'controller_type': 'lqr'}, 'controller_type'),
    ({'pd.kp': [-1.0]}, 'pd.kp'),
    ({'pd.kd': [100.0, -5.0]}, 'pd.kd'),
    ({'psmc.kchi': [-400.0]}, 'psmc.kchi'),
    ({'psmc.lambda': [0.0]}, 'psmc.lambda'),
    ({'psmc.u': [-1.0]}, 'psmc.u'),
    ({'aac.beta': 0}, 'aac.beta'),
    ({'aac.q': [0.0]}, 'aac.q'),
    ({'aac.horizon': -1.0}, 'aac.horizon'),
    ({'aac.rewindow': 'sometimes'}, 'aac.rewindow'),
    ({'actuation.voltage_limit': 0.0}, 'actuation.voltage_limit'),
    ({'actuation.voltage_limit': -10.0}, 'actuation.voltage_limit'),
    ({'psmc_aac.compensator_placement': 'middle'}, 'psmc_aac.compensator_placement'),
    ({'pd.kp': [1.0, 2.0, 3.0]}, 'pd.kp'),
    ({'psmc.kchi': [0.0], 'psmc.kd': [0.0]}, 'psmc.kchi'),
])
def test_bad_parameters_raise_one_line_config_error(beam, params, name):
    with pytest.raises(ConfigError) as exc:
        ModalController(beam, params, T)
    msg = str(exc.value)
    assert name in msg and 'allowed' in msg and '\n' not in msg


def test_bad_sample_period(beam):
    for bad in (0.0, -1e-3, float('nan')):
        with pytest.raises(ConfigError, match='sample period'):
            ModalController(beam, {}, bad)


def test_param_table_is_documented():
    for spec in CONTROLLER_PARAMS.values():
        assert spec.description
    assert CONTROLLER_PARAMS['controller_type'].choices == CONTROLLER_TYPES
    assert CONTROLLER_PARAMS['psmc.lambda_convention'].default == 'time_constant'
    assert CONTROLLER_PARAMS['psmc_aac.compensator_placement'].default == 'outside'
    assert CONTROLLER_PARAMS['actuation.voltage_limit_enabled'].default is False


def test_a_step_after_skipped_samples_differences_over_the_time_that_passed():
    """A real-time controller that skips stale samples steps with gap > 1: the backward
    difference spans gap T, as the PD written here computes it, and PSMC in its linear region
    equals that PD; the compensator's basis is where an unskipped run's would be."""
    from smartbeam_ros.model import BeamModel
    model = BeamModel()
    T = 1e-3
    rng = np.random.default_rng(3)
    pinv = np.linalg.pinv(model.alpha)
    pinv_mu = np.linalg.pinv(model.mu)
    for kind in ('pd', 'psmc_aac'):
        params = {'controller_type': kind, 'psmc.u': [1e12], 'aac.enabled': False}
        c = ModalController(model, params, T)
        e_prev = None
        for i, gap in enumerate((1, 1, 3, 1, 2, 5, 1)):
            v_s = rng.normal(size=2) * 10.0 if i else np.zeros(2)   # from rest, as a run starts
            v_a = c.step(v_s, gap)
            e = -(pinv @ v_s)
            edot = np.zeros(2) if e_prev is None else (e - e_prev) / ((1 if e_prev is None else gap) * T)
            np.testing.assert_allclose(v_a, pinv_mu @ (400.0 * e + 100.0 * edot), rtol=1e-9, atol=1e-9)
            e_prev = e
    aac = AACompensator(2, T, horizon=0.01)          # 10-sample windows
    plain = AACompensator(2, T, horizon=0.01)
    de = np.array([1e-3, -2e-3])
    for gap in (1, 4, 3, 5, 2):                       # crosses window boundaries inside gaps
        for _ in range(gap - 1):
            plain.step(np.zeros(2))
        a, b = aac.step(de, gap=gap), plain.step(de)
        assert aac.n_step == plain.n_step and aac.windows == plain.windows
        np.testing.assert_array_equal(a, b)


def test_the_compensator_basis_beyond_the_table():
    """A horizon longer than the tabulated basis (200,000 samples) evaluates phi per step with
    the same numbers as the table (the first landing failed at sample 0 there)."""
    long = AACompensator(2, 1e-3, horizon=300.0)
    short = AACompensator(2, 1e-3, horizon=300.0)
    short._table = chebyshev.chebvander(short.tau(np.arange(10)), short.beta - 1)
    for i in range(10):
        np.testing.assert_allclose(long.basis(i), short.basis(i), rtol=0, atol=1e-15)
    assert long.basis(3).shape == (15,)

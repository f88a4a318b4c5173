"""The modal beam model against independent references (issue 2, item 7).

Nothing here compares the model with its own output. The references are:
- the beam's frequency equations solved here (Newton from the asymptotic roots,
  refined in extended precision) and the tabulated roots of Blevins,
  "Formulas for natural frequency and mode shape", Table 8-1;
- the classical mode shapes written here in an alternative (equivalent) form,
  with their closed-form first and second derivatives;
- numerical quadrature (scipy.integrate.quad, dense Simpson) of the defining
  integrals m_ij, k_ij, mu_ik, g_i;
- the raw paper constants (Table 1, Table 2, PZT-5A data) and the reference
  table in docs/model.md;
- closed-form static beam solutions (Roark) for the modal series;
- the analytic damped free/forced response of each mode and scipy's solve_ivp
  for the zero-order-hold discretisation;
- FFT peak picking of a simulated free response, and the frequency response.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, optimize

from smartbeam_ros.model import MODEL_PARAMS, BeamModel
from smartbeam_ros.params import ConfigError

# ---------------------------------------------------------------- paper data
# Table 1 (beam), Table 2 (patches), PZT-5A data sheet (model.md). Written out
# here rather than read from MODEL_PARAMS, so the defaults are checked too.
L, WB, TB, RHO, EB = 0.3, 0.03, 0.5e-3, 8030.0, 193e9
LP, WP, TP, EP, D31, EPS_R = 0.075, 0.025, 0.35e-3, 68e9, -190e-12, 1800.0
EPS0 = 8.8541878128e-12
CENTERS = (0.3 * L, 0.7 * L)
A_REF = WB * TB
I_REF = WB * TB ** 3 / 12.0
EI_REF = EB * I_REF
RHOA_REF = RHO * A_REF
D_IDEAL = -EP * D31 * WP * (TB + TP) / 2.0
PSI_REF = EB * WB * TB / (EP * WP * TP)
CP_REF = EPS_R * EPS0 * WP * LP / TP

BCS = ('simply_supported', 'cantilever', 'clamped_clamped')

# Blevins Table 8-1, lambda_i = beta_i L.
BLEVINS = {
    'cantilever': [1.87510407, 4.69409113, 7.85475744, 10.99554073, 14.13716839, 17.27875953],
    'clamped_clamped': [4.73004074, 7.85320462, 10.9956078, 14.1371655, 17.2787597, 20.4203522],
}


def model(**kw) -> BeamModel:
    return BeamModel({k.replace('__', '.'): v for k, v in kw.items()})


# ------------------------------------------------------- independent shapes
def char_root(bc: str, i: int) -> np.longdouble:
    """i-th root of cos(x)cosh(x) = -1 (cantilever) or +1 (clamped-clamped).

    Newton on the product form from the asymptotic root (2i-1)pi/2 resp.
    (2i+1)pi/2, then refined in extended precision.
    """
    if bc == 'simply_supported':
        return np.longdouble(i) * np.pi
    sign, x0 = (1.0, (2 * i - 1) * np.pi / 2) if bc == 'cantilever' else (-1.0, (2 * i + 1) * np.pi / 2)

    def f(x):
        return np.cos(x) * np.cosh(x) + sign

    def fp(x):
        return -np.sin(x) * np.cosh(x) + np.cos(x) * np.sinh(x)

    x = np.longdouble(optimize.newton(f, x0, fprime=fp, tol=1e-15, maxiter=100))
    for _ in range(3):
        x = x - f(x) / fp(x)
    assert abs(x - x0) < np.pi / 2  # converged to the i-th root, not a neighbour
    return x


class Shapes:
    """Classical shapes, un-normalised, in extended precision.

    Cantilever and clamped-clamped use Blevins' sigma, an algebraically
    equivalent form of the one in model.md (equal on the frequency equation):
    cantilever sigma = (cosh + cos)/(sinh + sin), clamped-clamped
    sigma = (sinh + sin)/(cosh - cos).
    """

    def __init__(self, bc: str, n: int, length: float = L):
        self.bc, self.n, self.length = bc, n, length
        self.lam = np.array([char_root(bc, i) for i in range(1, n + 1)], dtype=np.longdouble)
        self.beta = self.lam / np.longdouble(length)
        lam = self.lam
        if bc == 'cantilever':
            self.sigma = (np.cosh(lam) + np.cos(lam)) / (np.sinh(lam) + np.sin(lam))
        elif bc == 'clamped_clamped':
            self.sigma = (np.sinh(lam) + np.sin(lam)) / (np.cosh(lam) - np.cos(lam))
        # int_0^L phi^2 dx of the classical shapes
        self.norm_sq = length / 2.0 if bc == 'simply_supported' else length

    def __call__(self, x, deriv: int = 0) -> np.ndarray:
        x = np.atleast_1d(np.asarray(x, dtype=np.longdouble))
        b = self.beta[:, None]
        bx = b * x[None, :]
        if self.bc == 'simply_supported':
            out = [np.sin(bx), b * np.cos(bx), -b ** 2 * np.sin(bx), -b ** 3 * np.cos(bx)][deriv]
        else:
            s = self.sigma[:, None]
            ch, c, sh, sn = np.cosh(bx), np.cos(bx), np.sinh(bx), np.sin(bx)
            out = [ch - c - s * (sh - sn),
                   b * (sh + sn - s * (ch - c)),
                   b ** 2 * (ch + c - s * (sh + sn)),
                   b ** 3 * (sh - sn - s * (ch + c))][deriv]
        return np.asarray(out, dtype=float)


def omega_ref(lam) -> np.ndarray:
    return (np.asarray(lam, dtype=float) / L) ** 2 * math.sqrt(EI_REF / RHOA_REF)


def simpson(y, x):
    return integrate.simpson(y, x=x, axis=-1)


XD = np.linspace(0.0, L, 20001)  # dense grid for Simpson


# ===================================================== natural frequencies
def test_characteristic_roots_match_blevins():
    for bc, table in BLEVINS.items():
        for i, ref in enumerate(table, start=1):
            assert float(char_root(bc, i)) == pytest.approx(ref, rel=2e-8), (bc, i)


@pytest.mark.parametrize('bc', BCS)
def test_natural_frequencies_closed_form(bc):
    n = 8
    m = model(beam__boundary_condition=bc, beam__num_modes=n)
    lam = [char_root(bc, i) for i in range(1, n + 1)]
    ref = omega_ref(lam)
    np.testing.assert_allclose(m.omega, ref, rtol=1e-10)  # issue asks 1e-4
    np.testing.assert_allclose(m.frequencies_hz, ref / (2 * np.pi), rtol=1e-10)
    # independent of normalisation
    m2 = model(beam__boundary_condition=bc, beam__num_modes=n, beam__mass_normalized=False)
    np.testing.assert_allclose(m2.omega, ref, rtol=1e-10)


def test_simply_supported_closed_form_frequencies():
    m = model(beam__num_modes=6)
    i = np.arange(1, 7)
    np.testing.assert_allclose(m.omega, (i * np.pi / L) ** 2 * np.sqrt(EI_REF / RHOA_REF), rtol=1e-12)


def test_many_modes_forty():
    m = model(beam__boundary_condition='clamped_clamped', beam__num_modes=40)
    lam = np.array([float(char_root('clamped_clamped', i)) for i in range(1, 41)])
    np.testing.assert_allclose(m.beta_L, lam, rtol=1e-12)
    assert np.all(np.diff(m.omega) > 0)


# ===================================================== mode shapes, M and K
@pytest.mark.parametrize('bc', BCS)
def test_shapes_match_independent_closed_form(bc):
    n = 6
    m = model(beam__boundary_condition=bc, beam__num_modes=n)
    ref = Shapes(bc, n)
    scale = 1.0 / math.sqrt(RHOA_REF * ref.norm_sq)
    x = np.linspace(0.0, L, 301)
    np.testing.assert_allclose(m.mode_shape(x), scale * ref(x), atol=1e-7 * scale, rtol=0)
    np.testing.assert_allclose(m.mode_slope(x), scale * ref(x, 1),
                               atol=1e-7 * scale * float(ref.beta[-1]), rtol=0)


@pytest.mark.parametrize('bc', BCS)
def test_slope_is_derivative_of_shape(bc):
    m = model(beam__boundary_condition=bc, beam__num_modes=6)
    x = np.linspace(0.0, L, 101)
    h = 1e-6
    fd = (m.mode_shape(x + h) - m.mode_shape(x - h)) / (2 * h)
    np.testing.assert_allclose(m.mode_slope(x), fd, atol=1e-6 * np.abs(fd).max(), rtol=0)


def _second_derivative(m: BeamModel, x, h=1e-4):
    """phi'' by fourth-order central differences of the model's own slope."""
    s = m.mode_slope
    return (-s(x + 2 * h) + 8 * s(x + h) - 8 * s(x - h) + s(x - 2 * h)) / (12 * h)


def _third_derivative(m: BeamModel, x, h=1e-4):
    return (m.mode_slope(x + h) - 2 * m.mode_slope(x) + m.mode_slope(x - h)) / h ** 2


@pytest.mark.parametrize('bc', BCS)
def test_boundary_conditions_hold(bc):
    m = model(beam__boundary_condition=bc, beam__num_modes=6)
    ends = np.array([0.0, L])
    phi, dphi = m.mode_shape(ends), m.mode_slope(ends)
    ddphi = _second_derivative(m, ends)
    dddphi = _third_derivative(m, ends)
    scale_phi = np.abs(m.mode_shape(XD)).max()
    scale_d = np.abs(m.mode_slope(XD)).max(axis=1, keepdims=True)
    scale_dd = scale_d * m.beta[:, None]
    scale_ddd = scale_dd * m.beta[:, None]
    if bc == 'simply_supported':
        assert np.abs(phi).max() < 1e-12 * scale_phi
        assert np.all(np.abs(ddphi) < 1e-6 * scale_dd)
    elif bc == 'cantilever':
        assert np.abs(phi[:, 0]).max() < 1e-12 * scale_phi
        assert np.all(np.abs(dphi[:, 0]) < 1e-12 * scale_d[:, 0])
        assert np.all(np.abs(ddphi[:, 1]) < 1e-6 * scale_dd[:, 0])
        assert np.all(np.abs(dddphi[:, 1]) < 1e-4 * scale_ddd[:, 0])
    else:
        assert np.abs(phi).max() < 1e-9 * scale_phi
        assert np.all(np.abs(dphi) < 1e-9 * scale_d)


@pytest.mark.parametrize('bc', BCS)
@pytest.mark.parametrize('normalized', [True, False])
def test_orthogonality_and_normalisation_by_quadrature(bc, normalized):
    """rho A int phi_i phi_j = m_i delta_ij, EI int phi_i'' phi_j'' = k_i delta_ij.

    EI int phi_i phi_j'''' dx = EI int phi_i'' phi_j'' dx after two integrations by
    parts (the boundary terms vanish for all three supports), so the second
    matrix is the stiffness; its diagonal is also Rayleigh's quotient.
    phi'' is taken by finite differences of the model's slope, not from a formula.
    """
    n = 6
    m = model(beam__boundary_condition=bc, beam__num_modes=n, beam__mass_normalized=normalized)
    phi = m.mode_shape(XD)
    ddphi = _second_derivative(m, XD)
    Mq = RHOA_REF * simpson(phi[:, None, :] * phi[None, :, :], XD)
    Kq = EI_REF * simpson(ddphi[:, None, :] * ddphi[None, :, :], XD)
    lam = [char_root(bc, i) for i in range(1, n + 1)]
    if normalized:
        m_ref = np.ones(n)
    else:
        m_ref = np.full(n, RHOA_REF * (L / 2 if bc == 'simply_supported' else L))
    k_ref = m_ref * omega_ref(lam) ** 2
    np.testing.assert_allclose(np.diag(Mq), m_ref, rtol=1e-9)
    np.testing.assert_allclose(Mq - np.diag(np.diag(Mq)), 0.0, atol=1e-9 * m_ref.max())
    np.testing.assert_allclose(np.diag(Kq), k_ref, rtol=1e-7)
    np.testing.assert_allclose(Kq - np.diag(np.diag(Kq)), 0.0, atol=1e-7 * k_ref.max())
    # the model's own arrays agree with the quadrature
    np.testing.assert_allclose(m.m, m_ref, rtol=1e-12)
    np.testing.assert_allclose(m.k, k_ref, rtol=1e-10)
    np.testing.assert_allclose(m.M, np.diag(m_ref), rtol=1e-12)
    np.testing.assert_allclose(m.K, np.diag(k_ref), rtol=1e-10)


@pytest.mark.parametrize('bc', BCS)
def test_orthogonality_forty_modes(bc):
    """The highest modes too (beta L up to 126, where naive cosh/sinh forms lose
    every digit): composite Simpson weights on 40001 points."""
    n = 40
    m = model(beam__boundary_condition=bc, beam__num_modes=n)
    x = np.linspace(0.0, L, 40001)
    w = np.full(x.size, 2.0)
    w[1::2] = 4.0
    w[0] = w[-1] = 1.0
    w *= (x[1] - x[0]) / 3.0
    phi = m.mode_shape(x)
    Mq = RHOA_REF * (phi * w) @ phi.T
    np.testing.assert_allclose(Mq, np.eye(n), atol=1e-9)


def test_mass_normalisation_with_quad():
    """One entry by adaptive quadrature too (scipy.integrate.quad), cantilever mode 3."""
    m = model(beam__boundary_condition='cantilever', beam__num_modes=4)
    val, err = integrate.quad(lambda x: RHOA_REF * m.mode_shape(x)[2, 0] ** 2, 0.0, L,
                              epsabs=1e-13, epsrel=1e-12, limit=200)
    assert val == pytest.approx(1.0, rel=1e-10)
    val, _ = integrate.quad(lambda x: m.mode_shape(x)[0, 0] * m.mode_shape(x)[3, 0], 0.0, L,
                            epsabs=1e-13, limit=200)
    assert abs(val) < 1e-10


def test_unnormalised_sin_modes_mass():
    m = model(beam__mass_normalized=False, beam__num_modes=4)
    np.testing.assert_allclose(m.m, RHOA_REF * L / 2, rtol=1e-14)  # 0.0180675 kg
    np.testing.assert_allclose(m.mode_shape([L / 2])[:, 0], [1, 0, -1, 0], atol=1e-14)


# ===================================================== damping
def test_damping_from_physical_coefficients_and_ratios():
    m = model(beam__num_modes=4)
    m_sin = RHOA_REF * L / 2
    w = omega_ref([np.pi * i for i in range(1, 5)])
    zeta_ref = [0.0068 / (2 * m_sin * w[0]), 0.028 / (2 * m_sin * w[1]), 0.0025, 0.0025]
    np.testing.assert_allclose(m.damping_ratios, zeta_ref, rtol=1e-12)
    np.testing.assert_allclose(m.c, 2 * np.array(zeta_ref) * w * 1.0, rtol=1e-12)  # m_i = 1
    # un-normalised sin modes: c_i is exactly Table 1's value
    mu_ = model(beam__num_modes=2, beam__mass_normalized=False)
    np.testing.assert_allclose(mu_.c, [0.0068, 0.028], rtol=1e-12)
    # explicit ratios
    mr = model(beam__num_modes=3, beam__damping_model='ratios', beam__damping_ratios=[0.01, 0.02, 0.03])
    np.testing.assert_allclose(mr.damping_ratios, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(mr.c, 2 * np.array([0.01, 0.02, 0.03]) * mr.omega, rtol=1e-12)
    assert np.allclose(model(beam__num_modes=3, beam__damping_model='ratios',
                             beam__damping_ratios=[0.05]).damping_ratios, 0.05)
    # ratios are ignored unless the damping model says so
    np.testing.assert_allclose(model(beam__num_modes=4, beam__damping_ratios=[0.05]).damping_ratios, zeta_ref)
    assert np.allclose(model(beam__num_modes=3, beam__damping_coefficients=[0.0068],
                             beam__default_damping_ratio=0.01).damping_ratios[1:], 0.01)
    with pytest.raises(ConfigError, match='beam.damping_ratios'):
        model(beam__num_modes=3, beam__damping_model='ratios', beam__damping_ratios=[0.01, 0.02])


# ===================================================== piezo: D, C_p, mu, alpha
def test_piezo_constants_closed_form():
    m = model()
    assert m.D_patch == pytest.approx(D_IDEAL, rel=1e-14)
    assert m.psi == pytest.approx(PSI_REF, rel=1e-14)
    assert m.C_p_patch == pytest.approx(CP_REF, rel=1e-14)
    np.testing.assert_allclose(m.D, [D_IDEAL, D_IDEAL], rtol=1e-14)
    np.testing.assert_allclose(m.C_p, [CP_REF, CP_REF], rtol=1e-14)
    pin = model(piezo__bonding='pin_force')
    assert pin.D_patch == pytest.approx(D_IDEAL * PSI_REF / (PSI_REF + 4.0), rel=1e-14)
    np.testing.assert_allclose(pin.mu, m.mu * PSI_REF / (PSI_REF + 4.0), rtol=1e-13)
    np.testing.assert_allclose(pin.alpha, m.alpha * PSI_REF / (PSI_REF + 4.0), rtol=1e-13)


@pytest.mark.parametrize('bc', BCS)
def test_mu_by_quadrature_of_curvature(bc):
    """mu_ik = D int_{x1}^{x2} phi_i'' dx (the weak form of -d2M_p/dx2), by quad."""
    n = 6
    m = model(beam__boundary_condition=bc, beam__num_modes=n)
    ref = Shapes(bc, n)
    scale = 1.0 / math.sqrt(RHOA_REF * ref.norm_sq)
    mu_ref = np.zeros((n, 2))
    for k, xc in enumerate(CENTERS):
        for i in range(n):
            val, _ = integrate.quad(lambda x: ref(x, 2)[i, 0], xc - LP / 2, xc + LP / 2,
                                    epsabs=1e-12, epsrel=1e-12, limit=200)
            mu_ref[i, k] = D_IDEAL * scale * val
    np.testing.assert_allclose(m.mu, mu_ref, rtol=1e-8, atol=1e-10 * np.abs(mu_ref).max())
    # reciprocity, open-circuit sensor: alpha_jk = -mu_kj / C_p
    np.testing.assert_allclose(m.alpha, -mu_ref.T / CP_REF, rtol=1e-8,
                               atol=1e-10 * np.abs(mu_ref).max() / CP_REF)


def test_mu_sin_modes_closed_form():
    n = 6
    i = np.arange(1, n + 1)[:, None]
    x1 = np.array(CENTERS)[None, :] - LP / 2
    x2 = x1 + LP
    slope = (i * np.pi / L) * (np.cos(i * np.pi * x2 / L) - np.cos(i * np.pi * x1 / L))
    un = model(beam__num_modes=n, beam__mass_normalized=False)
    nm = model(beam__num_modes=n)
    np.testing.assert_allclose(un.slope_difference, slope, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(un.mu, D_IDEAL * slope, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(nm.mu, D_IDEAL * slope * math.sqrt(2 / (RHOA_REF * L)), rtol=1e-12, atol=1e-16)


def test_patch_roles_give_different_actuator_and_sensor_counts():
    n = 6
    centers = [0.06, 0.15, 0.24]
    all_pairs = model(beam__num_modes=n, piezo__centers=centers)
    m = model(beam__num_modes=n, piezo__centers=centers, piezo__roles=['pair', 'actuator', 'actuator'])
    assert (m.n_actuators, m.n_sensors) == (3, 1)
    assert m.mu.shape == (n, 3) and m.alpha.shape == (1, n)
    np.testing.assert_allclose(m.mu, all_pairs.mu, rtol=1e-14)
    np.testing.assert_allclose(m.alpha, all_pairs.alpha[:1], rtol=1e-14)
    s = model(beam__num_modes=n, piezo__centers=centers, piezo__roles=['actuator', 'sensor', 'sensor'])
    assert (s.n_actuators, s.n_sensors) == (1, 2)
    np.testing.assert_allclose(s.mu, all_pairs.mu[:, :1], rtol=1e-14)
    np.testing.assert_allclose(s.alpha, all_pairs.alpha[1:], rtol=1e-14)
    A, B, C, Dm = s.state_space
    assert A.shape == (2 * n, 2 * n) and B.shape == (2 * n, 2) and C.shape == (2, 2 * n)
    assert s.frf_sensor([10.0]).shape == (1, 2, 1)
    assert s.frf_deflection(0.1, [10.0, 20.0]).shape == (2, 1)
    # one role applies to every patch
    np.testing.assert_allclose(model(piezo__roles=['pair']).mu, model().mu)
    for roles in (['actuator', 'actuator'], ['sensor'], ['pair', 'pair', 'pair']):
        with pytest.raises(ConfigError, match='piezo.roles'):
            model(piezo__roles=roles)


# ===================================================== disturbance load vector
@pytest.mark.parametrize('bc', BCS)
@pytest.mark.parametrize('dist', ['linear', 'uniform', 'point'])
def test_load_vector_by_quadrature(bc, dist):
    n = 6
    y0, xf = 1.7, 0.113
    m = model(beam__boundary_condition=bc, beam__num_modes=n, load__distribution=dist,
              load__y0=y0, load__point_position=xf)
    ref = Shapes(bc, n)
    scale = 1.0 / math.sqrt(RHOA_REF * ref.norm_sq)
    if dist == 'point':
        g = scale * ref([xf])[:, 0]
    else:
        shape = (lambda x: y0 * x / L) if dist == 'linear' else (lambda x: y0)
        g = np.array([integrate.quad(lambda x: shape(x) * ref(x)[i, 0], 0.0, L,
                                     epsabs=1e-13, epsrel=1e-12, limit=200)[0]
                      for i in range(n)]) * scale
    # atol: the reference loses ~1e-12 to cosh/sinh cancellation in the symmetric zeros
    np.testing.assert_allclose(m.load_vector, g, rtol=1e-9, atol=1e-10 * np.abs(g).max())


def test_eq39_sin_modes_closed_form():
    n = 6
    i = np.arange(1, n + 1)
    g_ref = -(L * 1.0 / (i * np.pi)) * (-1.0) ** i
    un = model(beam__num_modes=n, beam__mass_normalized=False)
    np.testing.assert_allclose(un.load_vector, g_ref, rtol=1e-12)
    nm = model(beam__num_modes=n)
    np.testing.assert_allclose(nm.load_vector, g_ref * math.sqrt(2 / (RHOA_REF * L)), rtol=1e-12)
    uni = model(beam__num_modes=n, beam__mass_normalized=False, load__distribution='uniform')
    np.testing.assert_allclose(uni.load_vector, L * (1 - (-1.0) ** i) / (i * np.pi), rtol=1e-12, atol=1e-15)
    with pytest.raises(ConfigError, match='load.point_position'):
        model(load__distribution='point', load__point_position=0.31)


# ===================================================== static limits (modal series)
def _static(m: BeamModel, x, force):
    """Static deflection sum_i phi_i(x) F_i / k_i."""
    return m.mode_shape(x).T @ (np.asarray(force) / m.k)


def test_static_uniform_load_matches_beam_formulas():
    """Roark: w L^4/(8 EI) cantilever tip, 5 w L^4/(384 EI) and w L^4/(384 EI) at mid-span."""
    w = 2.0
    cases = [('cantilever', L, 1 / 8), ('simply_supported', L / 2, 5 / 384), ('clamped_clamped', L / 2, 1 / 384)]
    for bc, x, coeff in cases:
        m = model(beam__boundary_condition=bc, beam__num_modes=30, load__distribution='uniform', load__y0=w)
        y = _static(m, [x], m.load_vector)[0]
        assert y == pytest.approx(coeff * w * L ** 4 / EI_REF, rel=2e-4), bc


def test_static_linear_load_simply_supported():
    """EI y'''' = y0 x / L, y(0)=y(L)=y''(0)=y''(L)=0: y = y0/(EI L) (x^5/120 - L^2 x^3/36 + 7 L^4 x/360)."""
    m = model(beam__num_modes=20)
    x = np.linspace(0, L, 31)
    ref = (x ** 5 / 120 - L ** 2 * x ** 3 / 36 + 7 * L ** 4 * x / 360) / (EI_REF * L)
    np.testing.assert_allclose(_static(m, x, m.load_vector), ref, atol=1e-6 * ref.max())


@pytest.mark.parametrize('bc', ['simply_supported', 'cantilever'])
def test_static_patch_moment_matches_beam_solution(bc):
    """A patch adds curvature EI y'' = D v inside it (sign convention of model.md).

    For both supports the bending moment of the reactions is zero here, so
    y'' = D v H_patch / EI exactly; integrate twice with the support conditions.
    The modal series converges like 1/N^2, hence 40 modes and a 2e-3 tolerance.
    """
    m = model(beam__boundary_condition=bc, beam__num_modes=40)
    x = np.linspace(0, L, 61)
    x1, x2 = CENTERS[0] - LP / 2, CENTERS[0] + LP / 2
    kappa = D_IDEAL / EI_REF  # curvature per volt
    # twice the integral of a unit curvature on [x1, x2], clamped at x = 0
    defl = kappa * np.where(x < x1, 0.0, np.where(x < x2, (x - x1) ** 2 / 2, LP ** 2 / 2 + LP * (x - x2)))
    if bc == 'simply_supported':  # add the rigid rotation that makes y(L) = 0
        defl = defl - x / L * defl[-1]
    y = m.deflection(x, np.linalg.solve(m.K, m.mu[:, 0]))
    np.testing.assert_allclose(y, defl, atol=2e-3 * np.abs(defl).max())
    # and the frequency response at zero frequency is the same static solution
    g0 = m.frf_deflection(x[40], [0.0])[0, 0]
    assert g0.real == pytest.approx(y[40], rel=1e-12)


# ===================================================== the reference table
def _printed(value: float, ref: str, key: str = '') -> None:
    """value rounds to the table's printed number (every digit it shows)."""
    r = float(ref)
    mant = ref.lower().lstrip('+-').split('e')[0].replace('.', '').lstrip('0')
    digits = max(len(mant), 1)
    exp = math.floor(math.log10(abs(r)))
    half_ulp = 0.5 * 10 ** (exp - digits + 1)
    assert abs(value - r) <= half_ulp * (1 + 1e-9), f'{key}: {value!r} does not round to {ref}'


REFERENCE_TABLE = {  # model.md, 'Reference numbers' and 'Piezo patches'
    'A': '1.5e-5', 'I': '3.125e-13', 'EI': '0.0603125', 'rhoA': '0.12045',
    'omega_1': '77.599', 'f_1': '12.3503', 'omega_2': '310.397', 'f_2': '49.4012',
    'omega_3': '698.39', 'omega_4': '1241.59', 'f_3': '111.15', 'f_4': '197.60',
    'm_sin': '0.0180675', 'k_1': '108.796', 'k_2': '1740.74',
    'zeta_1': '0.002425', 'zeta_2': '0.002496', 'norm': '7.4396',
    'D': '1.373e-4', 'psi': '4.866', 'C_p': '85.4e-9',
    'slope_11': '-6.484', 'slope_12': '-6.484', 'slope_21': '-28.170', 'slope_22': '28.170',
    'mu_sin_11': '-8.90e-4', 'mu_sin_12': '-8.90e-4', 'mu_sin_21': '-3.867e-3', 'mu_sin_22': '3.867e-3',
    'mu_mn_11': '-6.62e-3', 'mu_mn_12': '-6.62e-3', 'mu_mn_21': '-2.877e-2', 'mu_mn_22': '2.877e-2',
    # alpha_<mode><sensor>, in model.md's reading order ('mode 1: a, b; mode 2: c, d')
    'alpha_sin_11': '1.043e4', 'alpha_sin_12': '1.043e4', 'alpha_sin_21': '4.529e4', 'alpha_sin_22': '-4.529e4',
    'alpha_mn_11': '7.76e4', 'alpha_mn_12': '7.76e4', 'alpha_mn_21': '3.37e5', 'alpha_mn_22': '-3.37e5',
    'g_1': '0.09549', 'g_2': '-0.04775',
}


def test_reference_table_of_model_md():
    """Every number of model.md's tables, as printed (4 or more significant digits
    where the table prints them; C_p, the mass-normalised mu and alpha are printed
    with 3). The sin-mode entries use the un-normalised model."""
    un = model(beam__num_modes=4, beam__mass_normalized=False)
    nm = model(beam__num_modes=4)
    got = {
        'A': un.area, 'I': un.inertia, 'EI': un.EI, 'rhoA': un.rhoA,
        'omega_1': un.omega[0], 'f_1': un.frequencies_hz[0], 'omega_2': un.omega[1],
        'f_2': un.frequencies_hz[1], 'omega_3': un.omega[2], 'omega_4': un.omega[3],
        'f_3': un.frequencies_hz[2], 'f_4': un.frequencies_hz[3],
        'm_sin': un.m[0], 'k_1': un.k[0], 'k_2': un.k[1],
        'zeta_1': nm.damping_ratios[0], 'zeta_2': nm.damping_ratios[1],
        'norm': nm.mode_shape([L / 2])[0, 0],  # sqrt(2/(rho A L)) sin(pi/2)
        'D': nm.D[0], 'psi': nm.psi, 'C_p': nm.C_p[0],
        'g_1': un.load_vector[0], 'g_2': un.load_vector[1],
    }
    for i in range(2):
        for k in range(2):
            got[f'slope_{i + 1}{k + 1}'] = un.slope_difference[i, k]
            got[f'mu_sin_{i + 1}{k + 1}'] = un.mu[i, k]
            got[f'mu_mn_{i + 1}{k + 1}'] = nm.mu[i, k]
            # alpha is N_s x N
            got[f'alpha_sin_{i + 1}{k + 1}'] = un.alpha[k, i]
            got[f'alpha_mn_{i + 1}{k + 1}'] = nm.alpha[k, i]
    assert set(got) == set(REFERENCE_TABLE)
    for key, ref in REFERENCE_TABLE.items():
        _printed(float(got[key]), ref, key)
    # mass-normalised g = sin-mode g times the normalisation factor
    np.testing.assert_allclose(nm.load_vector[:2], un.load_vector[:2] * math.sqrt(2 / (RHOA_REF * L)), rtol=1e-12)


def test_defaults_are_the_paper_values():
    d = {k: s.default for k, s in MODEL_PARAMS.items()}
    assert (d['beam.length'], d['beam.width'], d['beam.thickness']) == (L, WB, TB)
    assert (d['beam.density'], d['beam.youngs_modulus']) == (RHO, EB)
    assert d['piezo.centers'] == pytest.approx(list(CENTERS))
    assert (d['piezo.length'], d['piezo.width'], d['piezo.thickness'], d['piezo.youngs_modulus']) == (LP, WP, TP, EP)
    assert (d['piezo.d31'], d['piezo.relative_permittivity']) == (D31, EPS_R)
    assert d['beam.boundary_condition'] == 'simply_supported' and d['beam.num_modes'] == 2
    assert d['beam.mass_normalized'] is True and d['piezo.bonding'] == 'ideal'
    assert d['load.distribution'] == 'linear' and d['load.y0'] == 1.0


# ===================================================== time domain
def _analytic_response(m: BeamModel, q0, qd0, force, t):
    """Exact response of each decoupled mode m q'' + c q' + k q = F (constant F)."""
    wn, z = m.omega, m.damping_ratios
    qs = np.asarray(force) / m.k
    a0, v0 = np.asarray(q0) - qs, np.asarray(qd0)
    wd = wn * np.sqrt(1 - z ** 2)
    sig = z * wn
    t = t[:, None]
    e = np.exp(-sig * t)
    B = (v0 + sig * a0) / wd
    q = qs + e * (a0 * np.cos(wd * t) + B * np.sin(wd * t))
    qd = e * (-sig * (a0 * np.cos(wd * t) + B * np.sin(wd * t)) + (-a0 * wd * np.sin(wd * t) + B * wd * np.cos(wd * t)))
    return q, qd


def _zoh(m: BeamModel, T, x0, u, K):
    Ad, Bd = m.discretize(T)
    x = np.empty((K + 1, len(x0)))
    x[0] = x0
    for k in range(K):
        uk = u(k) if callable(u) else u
        x[k + 1] = Ad @ x[k] + Bd @ uk
    return x


def _rhs(m: BeamModel, v_a, h):
    n = m.n_modes
    force = m.mu @ np.asarray(v_a, dtype=float) + m.load_vector * h

    def f(t, x):
        q, qd = x[:n], x[n:]
        return np.concatenate([qd, (force - m.c * qd - m.k * q) / m.m])
    return f


@pytest.mark.parametrize('bc,normalized', [('simply_supported', True), ('cantilever', False)])
def test_zoh_free_response_vs_solve_ivp_and_analytic(bc, normalized):
    m = model(beam__boundary_condition=bc, beam__num_modes=3, beam__mass_normalized=normalized)
    n, T, K = 3, 1e-3, 3000
    q0 = np.array([1e-3, -4e-4, 1e-4]) / math.sqrt(m.m[0])
    qd0 = np.array([0.02, 0.1, -0.05]) / math.sqrt(m.m[0])
    x0 = np.concatenate([q0, qd0])
    xz = _zoh(m, T, x0, np.zeros(m.n_actuators + 1), K)
    t = np.arange(K + 1) * T
    sol = integrate.solve_ivp(_rhs(m, np.zeros(m.n_actuators), 0.0), (0, t[-1]), x0, method='DOP853',
                              t_eval=t, rtol=1e-10, atol=1e-16)
    assert sol.success
    scale = np.abs(xz).max(axis=0)
    assert np.max(np.abs(xz - sol.y.T) / scale) < 1e-7
    q, qd = _analytic_response(m, q0, qd0, np.zeros(n), t)
    assert np.max(np.abs(xz - np.hstack([q, qd])) / scale) < 1e-10


def test_zoh_forced_constant_inputs_vs_solve_ivp_and_analytic():
    m = model(beam__num_modes=2)
    T, K = 1e-3, 3000
    v_a, h = np.array([30.0, -12.0]), 0.8
    x0 = np.array([2e-4, 0.0, 0.0, -0.01])
    xz = _zoh(m, T, x0, np.concatenate([v_a, [h]]), K)
    t = np.arange(K + 1) * T
    sol = integrate.solve_ivp(_rhs(m, v_a, h), (0, t[-1]), x0, method='DOP853', t_eval=t,
                              rtol=1e-10, atol=1e-16)
    scale = np.abs(xz).max(axis=0)
    assert np.max(np.abs(xz - sol.y.T) / scale) < 1e-7
    force = m.mu @ v_a + m.load_vector * h
    q, qd = _analytic_response(m, x0[:2], x0[2:], force, t)
    assert np.max(np.abs(xz - np.hstack([q, qd])) / scale) < 1e-10
    # the static limit: q -> K^-1 (mu v_a + b h)


def test_zoh_holds_input_over_each_sample():
    """Varying v_a(k), h(k) held over [t_k, t_k+1): solve_ivp restarted every sample."""
    m = model(beam__num_modes=2, piezo__roles=['actuator', 'sensor'])
    T, K = 1e-3, 150
    rng = np.random.default_rng(3)
    u = np.column_stack([rng.uniform(-50, 50, K), rng.uniform(-1, 1, K)])
    xz = _zoh(m, T, np.zeros(4), lambda k: u[k], K)
    x = np.zeros(4)
    ref = [x]
    for k in range(K):
        sol = integrate.solve_ivp(_rhs(m, u[k, :1], u[k, 1]), (0, T), x, method='DOP853',
                                  rtol=1e-12, atol=1e-18)
        x = sol.y[:, -1]
        ref.append(x)
    ref = np.array(ref)
    scale = np.abs(ref).max(axis=0)
    assert np.max(np.abs(xz - ref) / scale) < 1e-8


@pytest.mark.parametrize('kw', [{}, dict(beam__num_modes=4, piezo__roles=['actuator', 'sensor'])])
@pytest.mark.parametrize('T', [1e-3, 5e-4, 1e-2])
def test_discretize_equals_scipy_signal_cont2discrete_zoh(kw, T):
    """The ZOH discretisation (an augmented matrix exponential, so the nodes need not import
    scipy.signal at start-up) against scipy.signal.cont2discrete on the same state space."""
    from scipy import signal
    m = model(**kw)
    Ad, Bd = m.discretize(T)
    ref_Ad, ref_Bd, _, _, _ = signal.cont2discrete(m.state_space, T, method='zoh')
    assert Ad.shape == ref_Ad.shape and Bd.shape == ref_Bd.shape
    assert np.array_equal(Ad, ref_Ad) and np.array_equal(Bd, ref_Bd)


def test_discretize_rejects_bad_period():
    for T in (0.0, -1e-3, float('nan'), float('inf')):
        with pytest.raises(ConfigError):
            model().discretize(T)


# ===================================================== spectra
def _fft_peaks(y, rate, f_expect, search=0.15):
    """Hann-windowed spectrum, peak in a band around each expected frequency,
    refined by parabolic interpolation of the log magnitude."""
    n = len(y)
    Y = np.abs(np.fft.rfft((y - y.mean()) * np.hanning(n)))
    f = np.fft.rfftfreq(n, 1.0 / rate)
    df = f[1]
    peaks = []
    for fe in f_expect:
        band = np.where((f > fe * (1 - search)) & (f < fe * (1 + search)))[0]
        k = band[np.argmax(Y[band])]
        a, b, c = np.log(Y[k - 1:k + 2])
        peaks.append(f[k] + 0.5 * (a - c) / (a - 2 * b + c) * df)
    return np.array(peaks), df


@pytest.mark.parametrize('bc,n,rate', [('simply_supported', 2, 1000.0), ('cantilever', 6, 2000.0)])
def test_free_vibration_frequencies_by_fft(bc, n, rate):
    """Record 40 s of the sensor voltage after an initial displacement of every
    mode; the damped frequencies sqrt(1 - zeta^2) f_i (from the independent roots)
    must be found within a tenth of the frequency resolution (0.025 Hz / 10;
    measured: within 0.02 of a bin)."""
    m = model(beam__boundary_condition=bc, beam__num_modes=n, beam__damping_model='ratios',
              beam__damping_ratios=[0.002])
    T, dur = 1.0 / rate, 40.0
    K = int(round(dur * rate))
    Ad, _ = m.discretize(T)
    x = np.concatenate([np.full(n, 1e-3), np.zeros(n)])
    ys = np.empty(K)
    C = np.hstack([m.alpha, np.zeros((m.n_sensors, n))])
    for k in range(K):
        ys[k] = C[0] @ x
        x = Ad @ x
    lam = [char_root(bc, i) for i in range(1, n + 1)]
    f_ref = omega_ref(lam) / (2 * np.pi) * math.sqrt(1 - 0.002 ** 2)
    peaks, df = _fft_peaks(ys, rate, f_ref)
    assert df == pytest.approx(1 / dur)
    np.testing.assert_allclose(peaks, f_ref, atol=df / 10, rtol=0)


def test_frf_peaks_at_natural_frequencies():
    """|V_s/V_a| and |G(x)| peak at omega_i sqrt(1 - 2 zeta_i^2) (displacement
    resonance of a lightly damped mode), within a tenth of the half-power
    half-bandwidth zeta_i omega_i. The other modes' quasi-static residual r
    moves the peak by about 2 r omega_i^2 zeta_i^2 (relative): 3.4e-5 for mode 1
    of this collocated pair, 0.014 zeta_1."""
    n = 4
    m = model(beam__num_modes=n, piezo__centers=[0.07, 0.19], load__distribution='linear')
    lam = [char_root('simply_supported', i) for i in range(1, n + 1)]
    w_ref = omega_ref(lam)
    for i, wi in enumerate(w_ref):
        w = np.linspace(wi * 0.97, wi * 1.03, 60001)
        wp = wi * math.sqrt(1 - 2 * m.damping_ratios[i] ** 2)
        hs = np.abs(m.frf_sensor(w)[:, 0, 0])
        tol = 0.1 * m.damping_ratios[i]
        assert w[np.argmax(hs)] == pytest.approx(wp, rel=tol), i
        hd = np.abs(m.frf_deflection(0.123, w)[:, 1])
        assert w[np.argmax(hd)] == pytest.approx(wp, rel=tol), i
        # resonance amplitude of the dominant mode: |alpha_i mu_i| / (c_i w_i)
        peak = abs(m.alpha[0, i] * m.mu[i, 0]) / (m.c[i] * wi)
        assert hs.max() == pytest.approx(peak, rel=0.02)
    # at a node of mode 2 (mid-span) the deflection response has no mode-2 resonance
    w = np.linspace(w_ref[1] * 0.97, w_ref[1] * 1.03, 2001)
    g_mid = np.abs(m.frf_deflection(L / 2, w)[:, 0])
    g_off = np.abs(m.frf_deflection(0.123, w)[:, 0])
    assert g_mid.max() / g_mid.min() < 1.1  # flat: only the off-resonant modes 1, 3, 4
    assert g_off.max() / g_off.min() > 5  # resonant: about 0.06 / (2 zeta_2) = 12


def test_frf_sensor_independent_formula():
    """Eq. 34 written out: sum_i alpha_si mu_ia / (k_i - m_i w^2 + j w c_i), from the
    quadrature-checked m, c, k, mu, alpha; and the model's continuous state space
    gives the same transfer function."""
    m = model(beam__num_modes=3, beam__boundary_condition='clamped_clamped')
    w = np.array([0.0, 10.0, m.omega[0], 500.0, m.omega[2] * 1.01])
    H = m.frf_sensor(w)
    for iw, wk in enumerate(w):
        ref = sum(np.outer(m.alpha[:, i], m.mu[i, :]) / (m.k[i] - m.m[i] * wk ** 2 + 1j * wk * m.c[i])
                  for i in range(3))
        np.testing.assert_allclose(H[iw], ref, rtol=1e-12)
        A, B, C, _ = m.state_space
        ss = C @ np.linalg.solve(1j * wk * np.eye(6) - A, B[:, :m.n_actuators])
        np.testing.assert_allclose(H[iw], ss, rtol=1e-9)


# ===================================================== bad input in the model itself
@pytest.mark.parametrize('values,name', [
    ({'beam.length': 0.0}, 'beam.length'),
    ({'beam.thickness': -1e-3}, 'beam.thickness'),
    ({'beam.num_modes': 0}, 'beam.num_modes'),
    ({'piezo.centers': []}, 'piezo.centers'),
    ({'piezo.centers': [0.02, 0.21]}, 'piezo.centers'),
    ({'beam.boundary_condition': 'free_free'}, 'beam.boundary_condition'),
    ({'beam.youngs_modulus': float('nan')}, 'beam.youngs_modulus'),
    ({'beam.density': '8030'}, 'beam.density'),
    ({'beam.num_modes': 2.0}, 'beam.num_modes'),
])
def test_model_rejects_bad_values(values, name):
    with pytest.raises(ConfigError) as exc:
        BeamModel(values)
    msg = str(exc.value)
    assert name in msg and 'allowed' in msg and '\n' not in msg

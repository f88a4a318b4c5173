"""Galerkin modal model of an Euler-Bernoulli beam with bonded piezo patches.

Pure numpy/scipy. Conventions (docs/model.md):

    M q'' + C q' + K q = b_f h(t) + mu v_a        (modal equation, paper Eq. 8/38)
    v_s = alpha q                                 (paper Eq. 10-11)

with mu_ik = D_k (phi_i'(x2k) - phi_i'(x1k)), alpha_jk = -mu_kj / C_pj
(open-circuit sensor, reciprocity) and b_f,i = int f(x)/h phi_i(x) dx.
Modes are mass-normalised by default (m_i = 1, k_i = omega_i^2), which is the
coordinate system the paper's controller gains are read in.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .params import ConfigError, ParamSpec, resolve, spec_table

EPS0 = 8.8541878128e-12  # vacuum permittivity, F/m

BOUNDARY_CONDITIONS = ('simply_supported', 'cantilever', 'clamped_clamped')
LOAD_DISTRIBUTIONS = ('linear', 'uniform', 'point')
BONDING_MODELS = ('ideal', 'pin_force')
PATCH_ROLES = ('pair', 'actuator', 'sensor')
DAMPING_MODELS = ('coefficients', 'ratios')

_POS = dict(low=0.0, low_open=True)

MODEL_PARAMS = spec_table([
    ParamSpec('beam.length', 0.3, 'double', 'Beam length l_b', 'm', **_POS),
    ParamSpec('beam.width', 0.03, 'double', 'Beam section width w_b', 'm', **_POS),
    ParamSpec('beam.thickness', 0.5e-3, 'double', 'Beam section thickness t_b', 'm', **_POS),
    ParamSpec('beam.density', 8030.0, 'double', 'Beam density rho_b', 'kg/m^3', **_POS),
    ParamSpec('beam.youngs_modulus', 193e9, 'double', "Beam Young's modulus E_b", 'Pa', **_POS),
    ParamSpec('beam.boundary_condition', 'simply_supported', 'string',
              'Boundary conditions (cantilever is clamped at x = 0)', choices=BOUNDARY_CONDITIONS),
    ParamSpec('beam.num_modes', 2, 'int', 'Number of Galerkin modes N', low=1, high=40),
    ParamSpec('beam.mass_normalized', True, 'bool',
              'Mass-normalised modes (m_i = 1); false uses the classical shapes (sin for simply supported)'),
    ParamSpec('beam.damping_model', 'coefficients', 'string',
              'coefficients: zeta_i from the physical c_i (beam.damping_coefficients); '
              'ratios: zeta_i from beam.damping_ratios', choices=DAMPING_MODELS),
    ParamSpec('beam.damping_coefficients', [0.0068, 0.028], 'double_array',
              'Physical modal damping c_i of the un-normalised modes (paper Table 1); '
              'zeta_i = c_i / (2 m_i omega_i). Modes beyond the list use beam.default_damping_ratio',
              'N s/m', low=0.0, min_len=1),
    ParamSpec('beam.damping_ratios', [0.0025], 'double_array',
              'Damping ratio per mode (1 value for all modes, or N) when beam.damping_model is ratios',
              '', low=0.0, high=1.0, min_len=1),
    ParamSpec('beam.default_damping_ratio', 0.0025, 'double',
              'Damping ratio of modes without a given c_i', '', low=0.0, high=1.0),
    ParamSpec('piezo.centers', [0.09, 0.21], 'double_array',
              'Patch centre positions along the beam (paper Table 2: 0.3 l_b and 0.7 l_b)', 'm',
              min_len=1),
    ParamSpec('piezo.length', 0.075, 'double', 'Patch length l_p', 'm', **_POS),
    ParamSpec('piezo.width', 0.025, 'double', 'Patch width w_p', 'm', **_POS),
    ParamSpec('piezo.thickness', 0.35e-3, 'double', 'Patch thickness t_p', 'm', **_POS),
    ParamSpec('piezo.youngs_modulus', 68e9, 'double', "Patch Young's modulus E_p", 'Pa', **_POS),
    ParamSpec('piezo.d31', -190e-12, 'double', 'Piezoelectric strain constant d31 (PZT-5A)', 'm/V'),
    ParamSpec('piezo.relative_permittivity', 1800.0, 'double',
              'Relative permittivity eps33^T / eps0 (PZT-5A)', '', **_POS),
    ParamSpec('piezo.bonding', 'ideal', 'string',
              'Actuator moment model: ideal bonding D = -E_p d31 w_p (t_b + t_p)/2, '
              'or pin_force D psi/(psi + 4)', choices=BONDING_MODELS),
    ParamSpec('piezo.roles', ['pair'], 'string_array',
              'Role of each patch (pair = collocated actuator and sensor, actuator, sensor); '
              'one value applies to every patch', choices=PATCH_ROLES, min_len=1),
    ParamSpec('load.distribution', 'linear', 'string',
              'Spatial distribution of the disturbance: linear f = h y0 x / l_b (paper Eq. 39), '
              'uniform f = h y0, or a point force h at load.point_position',
              choices=LOAD_DISTRIBUTIONS),
    ParamSpec('load.y0', 1.0, 'double', 'Load shape amplitude y0 (paper Eq. 39)', ''),
    ParamSpec('load.point_position', 0.15, 'double', 'Position of the point force', 'm', low=0.0),
])


def _char_root(bc: str, i: int) -> float:
    """i-th root (1-based) of the frequency equation, as beta_i * L."""
    if bc == 'simply_supported':
        return i * np.pi
    if bc == 'cantilever':  # cos b cosh b = -1  <=>  cos b + sech b = 0
        f = lambda b: np.cos(b) + 1.0 / np.cosh(b)  # noqa: E731
        lo, hi = (i - 1) * np.pi, i * np.pi
    else:  # clamped-clamped: cos b cosh b = 1, excluding b = 0
        f = lambda b: np.cos(b) - 1.0 / np.cosh(b)  # noqa: E731
        lo, hi = i * np.pi, (i + 1) * np.pi
    from scipy import optimize   # here: every node imports this module, few need scipy (0.7 s)
    return optimize.brentq(f, lo, hi, xtol=1e-15, rtol=4 * np.finfo(float).eps)


@dataclass(frozen=True)
class Patch:
    x1: float
    x2: float
    role: str

    @property
    def is_actuator(self) -> bool:
        return self.role in ('pair', 'actuator')

    @property
    def is_sensor(self) -> bool:
        return self.role in ('pair', 'sensor')


class BeamModel:
    """The modal beam with its patches, built from validated parameters.

    Arrays: m, c, k, omega (N,); M, C, K (N x N diagonal); mu (N x N_a);
    alpha (N_s x N); load_vector b_f (N,); D (N_a,); C_p (N_s,).
    """

    def __init__(self, params: dict | None = None, source: str = ''):
        p = resolve(MODEL_PARAMS, params, source=source, strict=False)
        self.params = p
        self.source = source
        L = p['beam.length']
        self.length = L
        self.bc = p['beam.boundary_condition']
        self.n_modes = N = p['beam.num_modes']
        self.mass_normalized = p['beam.mass_normalized']
        w, t, rho, E = p['beam.width'], p['beam.thickness'], p['beam.density'], p['beam.youngs_modulus']
        self.area = w * t
        self.inertia = w * t ** 3 / 12.0
        self.EI = E * self.inertia
        self.rhoA = rho * self.area

        self.beta_L = np.array([_char_root(self.bc, i) for i in range(1, N + 1)])
        self.beta = self.beta_L / L
        self.omega = self.beta ** 2 * np.sqrt(self.EI / self.rhoA)
        # Norm of the classical shapes: int_0^L phi^2 dx = L/2 (sin) or L (beam functions).
        unnorm_sq = L / 2.0 if self.bc == 'simply_supported' else L
        self.m_unnormalized = np.full(N, self.rhoA * unnorm_sq)
        self._scale = (1.0 / np.sqrt(self.rhoA * unnorm_sq)) if self.mass_normalized else 1.0
        self.m = self.m_unnormalized * self._scale ** 2
        self.k = self.m * self.omega ** 2
        self.damping_ratios = self._damping_ratios(p)
        self.c = 2.0 * self.damping_ratios * self.omega * self.m
        self.M, self.C, self.K = np.diag(self.m), np.diag(self.c), np.diag(self.k)

        self.patches = self._patches(p)
        self._piezo(p)
        self.load_vector = self._load_vector(p)

    # ---------------------------------------------------------------- set-up
    def _damping_ratios(self, p) -> np.ndarray:
        N = self.n_modes
        ratios = p['beam.damping_ratios']
        if p['beam.damping_model'] == 'ratios':
            if len(ratios) not in (1, N):
                raise ConfigError(f'{self._src()}parameter beam.damping_ratios = {ratios!r} is invalid; '
                                  f'allowed: 1 value or one per mode ({N})')
            return np.array(ratios * N if len(ratios) == 1 else ratios, dtype=float)
        zeta = np.full(N, p['beam.default_damping_ratio'])
        cs = p['beam.damping_coefficients'][:N]
        for i, ci in enumerate(cs):
            zeta[i] = ci / (2.0 * self.m_unnormalized[i] * self.omega[i])
        return zeta

    def _src(self) -> str:
        return f'{self.source}: ' if self.source else ''

    def _patches(self, p) -> list[Patch]:
        L, lp = self.length, p['piezo.length']
        centers = p['piezo.centers']
        roles = p['piezo.roles']
        if len(roles) == 1:
            roles = roles * len(centers)
        if len(roles) != len(centers):
            raise ConfigError(f'{self._src()}parameter piezo.roles = {p["piezo.roles"]!r} is invalid; '
                              f'allowed: one role for all patches or one per patch ({len(centers)})')
        patches = []
        for xc, role in zip(centers, roles):
            x1, x2 = xc - lp / 2.0, xc + lp / 2.0
            if x1 < -1e-12 or x2 > L + 1e-12:
                raise ConfigError(f'{self._src()}parameter piezo.centers = {centers!r} is invalid '
                                  f'(patch at {xc:g} m spans {x1:g}..{x2:g} m); '
                                  f'allowed: patches inside the beam, 0..{L:g} m')
            patches.append(Patch(max(x1, 0.0), min(x2, L), role))
        if not any(pt.is_actuator for pt in patches) or not any(pt.is_sensor for pt in patches):
            raise ConfigError(f'{self._src()}parameter piezo.roles = {roles!r} is invalid; '
                              'allowed: at least one actuator and one sensor')
        return patches

    def _piezo(self, p) -> None:
        Ep, d31 = p['piezo.youngs_modulus'], p['piezo.d31']
        wp, tp, lp = p['piezo.width'], p['piezo.thickness'], p['piezo.length']
        tb, wb, Eb = p['beam.thickness'], p['beam.width'], p['beam.youngs_modulus']
        D_ideal = -Ep * d31 * wp * (tb + tp) / 2.0
        self.psi = Eb * wb * tb / (Ep * wp * tp)
        D = D_ideal * self.psi / (self.psi + 4.0) if p['piezo.bonding'] == 'pin_force' else D_ideal
        self.D_patch = D
        self.C_p_patch = p['piezo.relative_permittivity'] * EPS0 * wp * lp / tp
        # Modal input of every patch: D (phi'(x2) - phi'(x1)), one column each.
        slopes = np.column_stack([self.mode_slope(pt.x2) - self.mode_slope(pt.x1) for pt in self.patches])
        self.slope_difference = slopes.reshape(self.n_modes, len(self.patches))
        mu_all = D * self.slope_difference
        act = [i for i, pt in enumerate(self.patches) if pt.is_actuator]
        sen = [i for i, pt in enumerate(self.patches) if pt.is_sensor]
        self.actuator_patches, self.sensor_patches = act, sen
        self.mu = mu_all[:, act]
        self.D = np.full(len(act), D)
        self.C_p = np.full(len(sen), self.C_p_patch)
        self.alpha = -mu_all[:, sen].T / self.C_p[:, None]

    def _load_vector(self, p) -> np.ndarray:
        dist, y0, L = p['load.distribution'], p['load.y0'], self.length
        if dist == 'point':
            xf = p['load.point_position']
            if xf > L:
                raise ConfigError(f'{self._src()}parameter load.point_position = {xf!r} is invalid; '
                                  f'allowed: 0..{L:g} m')
            self.load_point = xf
            return self.mode_shape(xf).reshape(-1)
        # Gauss-Legendre on enough nodes to integrate the highest mode exactly to rounding.
        n = max(64, 8 * self.n_modes + 32)
        xg, wg = np.polynomial.legendre.leggauss(n)
        x = 0.5 * L * (xg + 1.0)
        shape = y0 * x / L if dist == 'linear' else np.full_like(x, y0)
        return (self.mode_shape(x) * shape) @ (0.5 * L * wg)

    # ------------------------------------------------------------ mode shapes
    def _shape_terms(self, x, deriv: int):
        x = np.atleast_1d(np.asarray(x, dtype=float))
        b = self.beta[:, None]
        bx = b * x[None, :]
        if self.bc == 'simply_supported':
            out = [np.sin(bx), b * np.cos(bx)][deriv]
            return out * self._scale
        bL = self.beta_L[:, None]
        # s and (1 - s) written so that cosh/sinh of large arguments cancel exactly.
        if self.bc == 'cantilever':
            den = np.cosh(bL) + np.cos(bL)
            s = (np.sinh(bL) - np.sin(bL)) / den
            one_minus_s = (np.exp(-bL) + np.cos(bL) + np.sin(bL)) / den
        else:
            den = np.sinh(bL) - np.sin(bL)
            s = (np.cosh(bL) - np.cos(bL)) / den
            one_minus_s = (np.cos(bL) - np.sin(bL) - np.exp(-bL)) / den
        # e^{bx} (1-s) with bx up to bL: (1-s) ~ e^{-bL}, so combine exponents.
        grow = 0.5 * one_minus_s * np.exp(bx)
        decay = 0.5 * (1.0 + s) * np.exp(-bx)
        if deriv == 0:
            out = grow + decay - np.cos(bx) + s * np.sin(bx)
        else:
            out = b * (grow - decay + np.sin(bx) + s * np.cos(bx))
        return out * self._scale

    def mode_shape(self, x) -> np.ndarray:
        """phi_i(x), shape (N, len(x))."""
        return self._shape_terms(x, 0)

    def mode_slope(self, x) -> np.ndarray:
        """phi_i'(x), shape (N, len(x))."""
        return self._shape_terms(x, 1)

    def deflection(self, x, q) -> np.ndarray:
        """y(x) = sum_i phi_i(x) q_i (q of shape (N,) or (N, T))."""
        return self.mode_shape(x).T @ np.asarray(q)

    # ----------------------------------------------------------- dynamics
    @property
    def n_actuators(self) -> int:
        return self.mu.shape[1]

    @property
    def n_sensors(self) -> int:
        return self.alpha.shape[0]

    @property
    def frequencies_hz(self) -> np.ndarray:
        return self.omega / (2.0 * np.pi)

    @cached_property
    def state_space(self):
        """(A, B, C, D) with x = [q; qdot], inputs [v_a; h], outputs v_s."""
        N, Na = self.n_modes, self.n_actuators
        Minv = 1.0 / self.m
        A = np.block([[np.zeros((N, N)), np.eye(N)],
                      [-np.diag(Minv * self.k), -np.diag(Minv * self.c)]])
        B = np.vstack([np.zeros((N, Na + 1)),
                       np.column_stack([Minv[:, None] * self.mu, Minv * self.load_vector])])
        Cy = np.hstack([self.alpha, np.zeros((self.n_sensors, N))])
        Dy = np.zeros((self.n_sensors, Na + 1))
        return A, B, Cy, Dy

    def discretize(self, sample_period: float):
        """Exact zero-order-hold discretisation: x(k+1) = Ad x(k) + Bd [v_a(k); h(k)]."""
        if not (sample_period > 0 and np.isfinite(sample_period)):
            raise ConfigError(f'sample period {sample_period!r} is invalid; allowed: > 0 s')
        # The matrix exponential of the augmented system, as scipy.signal.cont2discrete(method=
        # 'zoh') computes it (a test holds the two equal); scipy.signal itself takes 0.6 s to
        # import, which every node and every `smartbeam run` would pay at start-up.
        from scipy.linalg import expm
        A, B, _, _ = self.state_space
        n, m = A.shape[0], B.shape[1]
        em = np.vstack((np.hstack((A, B)), np.zeros((m, n + m))))
        ms = expm(sample_period * em)[:n, :]
        return ms[:, :n], ms[:, n:]

    def frf_sensor(self, omega) -> np.ndarray:
        """V_s/V_a(j w) = alpha (K - w^2 M + j w C)^-1 mu (Eq. 34), shape (len(w), N_s, N_a)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        modal = 1.0 / (self.k[None, :] - self.m[None, :] * w[:, None] ** 2 + 1j * w[:, None] * self.c[None, :])
        return np.einsum('sn,wn,na->wsa', self.alpha, modal, self.mu)

    def frf_deflection(self, x: float, omega) -> np.ndarray:
        """G(x, j w) = sum_i phi_i(x) / (m_i s^2 + c_i s + k_i) mu_i,: (Eq. 37), shape (len(w), N_a)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        phi = self.mode_shape(x)[:, 0]
        modal = phi[None, :] / (self.k[None, :] - self.m[None, :] * w[:, None] ** 2
                                + 1j * w[:, None] * self.c[None, :])
        return modal @ self.mu

    def frf_load_deflection(self, x: float, omega) -> np.ndarray:
        """W/H(x, j w) = sum_i phi_i(x) b_f,i / (k_i - w^2 m_i + j w c_i): deflection at x per
        unit disturbance h, open loop (m/N for the point load), shape (len(w),)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        phi = self.mode_shape(x)[:, 0]
        modal = (phi * self.load_vector)[None, :] / (self.k[None, :] - self.m[None, :] * w[:, None] ** 2
                                                     + 1j * w[:, None] * self.c[None, :])
        return modal.sum(axis=1)

    def summary(self) -> dict:
        """Everything `smartbeam model` prints, JSON-ready."""
        return {
            'boundary_condition': self.bc,
            'num_modes': self.n_modes,
            'mass_normalized': self.mass_normalized,
            'frequencies_hz': self.frequencies_hz.tolist(),
            'omega_rad_s': self.omega.tolist(),
            'damping_ratios': self.damping_ratios.tolist(),
            'm': self.m.tolist(), 'c': self.c.tolist(), 'k': self.k.tolist(),
            'EI': self.EI, 'rhoA': self.rhoA,
            'D': self.D.tolist(), 'C_p': self.C_p.tolist(),
            'patches': [{'x1': pt.x1, 'x2': pt.x2, 'role': pt.role} for pt in self.patches],
            'mu': self.mu.tolist(), 'alpha': self.alpha.tolist(),
            'load_vector': self.load_vector.tolist(),
        }

"""Modal vibration controllers: off, PD, and PSMC+AAC (pure numpy, no ROS import).

Everything here works per mode in the controller's *own* modal coordinates
(mass-normalised by default, see docs/model.md and docs/control.md)
and regulates to q_d = 0. T is the sample period.

Measurement (paper Eq. 10-12), done by :class:`ModalController`:

    q(k)      = alpha^+ v_s(k)                      (Moore-Penrose inverse)
    e(k)      = q_d - q(k) = -q(k)
    nabla e(k) = (e(k) - e(k-1)) / T,  with e(-1) := e(0), so nabla e(0) = 0
                (the first sample has no history; assuming none avoids a
                derivative kick of size e(0)/T)
    edot(k)   = nabla e(k)                          (measurement.velocity_filter_hz = 0)
              = a edot(k-1) + (1 - a) nabla e(k)    (> 0: first-order low-pass,
                a = exp(-2 pi f_c T), the exact ZOH discretisation of
                tau y' = x - y with the difference held over the sample)

Laws (u is the modal command, one value per mode):

- ``off``: u = 0 (open loop, paper scenario 1).
- ``pd`` (scenario 2): u = Kp e + Kd edot.
- ``psmc_aac`` (scenario 3, paper Eq. 21): Kikuuwe's proxy-based sliding mode
  control, PD variant without integral term, in the exact backward-Euler closed
  form (:class:`PSMCLaw`), plus the adaptive approximation compensator
  (:class:`AACompensator`).

  **Where the compensator sits.** Default (``psmc_aac.compensator_placement =
  outside``), as the paper's Eq. 21 writes it: u = xi_hat + f with
  f = U sat(f*/U). The total command is then *not* bounded by U; only the
  sliding force f is. Option ``inside``: u = U sat((f* + xi_hat)/U), which
  keeps |u| <= U (the proxy then carries f = u - xi_hat, and the closed form is
  still the exact implicit-Euler solution, see PSMCLaw.step).

  **How Lambda is read.** The paper writes sigma = e + Lambda edot (Eq. 13) and
  gives Lambda = 20. Default ``psmc.lambda_convention = time_constant`` takes
  that literally: Lambda = 20 s, a very slow sliding surface (after a saturation
  the proxy returns to the target with a 20 s time constant). Option ``rate``
  reads the number as a bandwidth, sigma = e + edot / lambda (Lambda = 0.05 s
  for lambda = 20). While the sliding force is not saturated, PSMC equals the
  backward-Euler PD law with Kp = Kchi *for any Lambda*, so the reading only
  matters when |f*| > U.

Measurement and actuation: v_a = mu^+ u (pseudo-inverse when N_a != N), then,
if ``actuation.voltage_limit_enabled``, clipped to +-``actuation.voltage_limit``
(off by default: the paper's idealisation has no limit).

Choices where the paper is open (defaults):

- AAC basis horizon ``aac.horizon = 1.0 s``: the paper's pulse width, 12
  periods of mode 1. 15 Chebyshev terms over 1 s resolve content up to about
  7 cycles per window (~7 Hz), i.e. the slow, quasi-static part of a
  disturbance, which is what a time-basis approximator can learn; the 20 Hz
  sine is beyond it at any horizon long enough to be useful.
- ``aac.rewindow = reset``: the only policy whose bound does not depend on the
  closed loop (|W| <= TV(e over one window)/Q). ``keep`` and ``carry`` were
  measured to drift linearly over 600 s under the persistent 20 Hz sine (Q = 75).
- Q, beta, U, gains: the paper's numbers, read in mass-normalised modal units.
  With Q = 75 the compensator is tiny there (xi_hat ~ 1e-5 against a modal load
  of ~0.7): the update has no T factor and e is ~1e-4, so W ~ e/Q.
- ``aac.freeze_on_saturation`` uses the saturation flag of the previous sample
  (no algebraic loop when the compensator sits inside the saturation).

Run-time changes (:meth:`ModalController.set_params`) are validated first
(nothing is applied on error) and take effect at the next step. Gain changes
keep every state. **Reset on switch**: changing ``controller_type`` resets the
new law's state (PSMC proxy at the measured position, e_chi = 0; AAC W = 0 and
a new window), while the measurement history (e(k-1), the velocity filter) is
kept so nabla e stays continuous across the switch. Changing aac.beta,
aac.horizon or aac.rewindow resets the compensator (W changes shape/meaning).
"""
from __future__ import annotations

import math
import numbers
from typing import Any, Mapping

import numpy as np
from numpy.polynomial import chebyshev

from .params import ConfigError, ParamSpec, per_mode, resolve, spec_table
from .topics import DIAGNOSTIC_ROWS

CONTROLLER_TYPES = ('off', 'pd', 'psmc_aac')
LAMBDA_CONVENTIONS = ('time_constant', 'rate')
REWINDOW_POLICIES = ('reset', 'keep', 'carry')
COMPENSATOR_PLACEMENTS = ('outside', 'inside')

_GAIN = 'modal force per modal displacement (1/s^2 when mass-normalised)'
_DGAIN = 'modal force per modal velocity (1/s when mass-normalised)'
_POS = dict(low=0.0, low_open=True)

CONTROLLER_PARAMS = spec_table([
    ParamSpec('controller_type', 'pd', 'string',
              'Control law: off (open loop), pd (paper scenario 2), psmc_aac (scenario 3, Eq. 21)',
              choices=CONTROLLER_TYPES),
    ParamSpec('pd.kp', [400.0], 'double_array',
              'PD proportional gain Kp per mode (1 value or one per mode; paper: 400)', _GAIN,
              low=0.0, min_len=1),
    ParamSpec('pd.kd', [100.0], 'double_array',
              'PD derivative gain Kd per mode (paper: 100)', _DGAIN, low=0.0, min_len=1),
    ParamSpec('psmc.kchi', [400.0], 'double_array',
              'PSMC proxy coupling stiffness Kchi per mode (paper: Kp = 400)', _GAIN,
              low=0.0, min_len=1),
    ParamSpec('psmc.kd', [100.0], 'double_array',
              'PSMC proxy coupling damping Kd per mode (paper: 100)', _DGAIN, low=0.0, min_len=1),
    ParamSpec('psmc.lambda', [20.0], 'double_array',
              'Sliding-surface parameter per mode (paper: 20); meaning set by psmc.lambda_convention',
              's (time_constant) or 1/s (rate)', min_len=1, **_POS),
    ParamSpec('psmc.lambda_convention', 'time_constant', 'string',
              'time_constant: sigma = e + Lambda edot, Lambda as written in the paper (Eq. 13); '
              'rate: sigma = e + edot / lambda', choices=LAMBDA_CONVENTIONS),
    ParamSpec('psmc.u', [1.0], 'double_array',
              'Sliding force bound U per mode (paper: U = I)', 'modal force', min_len=1, **_POS),
    ParamSpec('aac.enabled', True, 'bool',
              'Add the adaptive approximation compensator xi_hat = W^T phi (Eq. 14b) to PSMC'),
    ParamSpec('aac.q', [75.0], 'double_array',
              'Adaptation gain Q per mode; update W += Q^-1 phi (e(k) - e(k-1)) (Eq. 14c; paper: 75)',
              'modal displacement per modal force', min_len=1, **_POS),
    ParamSpec('aac.beta', 15, 'int', 'Number of Chebyshev basis terms beta (paper: 15)',
              low=1, high=200),
    ParamSpec('aac.horizon', 1.0, 'double',
              'Time horizon T_h of the Chebyshev basis, tau = 2 (t - t0)/T_h - 1; '
              'a new window starts every T_h', 's', **_POS),
    ParamSpec('aac.rewindow', 'reset', 'string',
              'At each new window: reset (W = 0, bounded by construction), keep (W kept), '
              'carry (W = [xi_hat at window end; 0...], xi_hat continuous)',
              choices=REWINDOW_POLICIES),
    ParamSpec('aac.projection', False, 'bool', 'Clip every element of W to [-aac.w_max, aac.w_max]'),
    ParamSpec('aac.w_max', 10.0, 'double', 'Box projection bound for W', 'modal force', **_POS),
    ParamSpec('aac.leakage', 0.0, 'double',
              'Sigma-modification: W decays as exp(-leakage T) per sample (0 = paper law)', '1/s',
              low=0.0),
    ParamSpec('aac.freeze_on_saturation', False, 'bool',
              'Hold W of a mode while its PSMC sliding force was saturated at the previous sample'),
    ParamSpec('psmc_aac.compensator_placement', 'outside', 'string',
              'outside: u = xi_hat + U sat(f*/U) (paper Eq. 21); inside: u = U sat((f* + xi_hat)/U)',
              choices=COMPENSATOR_PLACEMENTS),
    ParamSpec('measurement.velocity_filter_hz', 0.0, 'double',
              'Cut-off of a first-order low-pass on the backward difference (0 = plain difference)',
              'Hz', low=0.0),
    ParamSpec('actuation.voltage_limit_enabled', False, 'bool',
              'Clip actuator voltages to +-actuation.voltage_limit (off: paper idealisation)'),
    ParamSpec('actuation.voltage_limit', 100.0, 'double',
              'Actuator voltage limit (about +-100 V is safe bipolar drive for 0.35 mm PZT-5A)', 'V',
              **_POS),
])

# Parameters whose change re-initialises the compensator (W changes shape or meaning).
_AAC_STRUCTURE = ('aac.beta', 'aac.horizon', 'aac.rewindow')
# Above this many samples per window the basis is evaluated per step instead of tabulated.
_MAX_TABLE_ROWS = 200_000


# --------------------------------------------------------------------- laws
class OffLaw:
    """Open loop: u = 0. Stateless."""

    name = 'off'

    def __init__(self, n_modes: int):
        self.n = n_modes

    def reset(self) -> None:
        pass

    def step(self, e: np.ndarray, edot: np.ndarray) -> np.ndarray:
        return np.zeros(self.n)


class PDLaw:
    """u = Kp e + Kd edot (paper scenario 2; backward-Euler PD when edot = nabla e). Stateless."""

    name = 'pd'

    def __init__(self, kp, kd):
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)

    def reset(self) -> None:
        pass

    def step(self, e: np.ndarray, edot: np.ndarray) -> np.ndarray:
        return self.kp * e + self.kd * edot


class PSMCLaw:
    """Proxy-based sliding mode control, PD form, exact backward Euler (Kikuuwe et al. 2010).

    State: the proxy error e_chi = chi - q of the previous sample (init 0, proxy
    at the measured position). With sigma = e + Lambda edot (Lambda already in
    the time-constant reading; ModalController converts the 'rate' reading):

        f*(k)    = (Kd + Kchi T)/(Lambda + T) sigma(k) + (Kchi Lambda - Kd)/(Lambda + T) e_chi(k-1)
        u(k)     = U sat((f*(k) + xi)/U)          (xi = 0 unless the compensator sits inside)
        f(k)     = u(k) - xi                      (force the proxy coupling carries)
        e_chi(k) = (Kd e_chi(k-1) + T f(k)) / (Kd + Kchi T)

    This solves the implicit proxy equations
    Kchi e_chi + Kd nabla e_chi = U sgn(sigma_s) - xi,
    sigma_s = (e - e_chi) + Lambda nabla(e - e_chi), exactly (sgn set-valued at 0),
    so |u| <= U always and nothing chatters at any T. While |f* + xi| <= U it is
    the backward-Euler PD law u = Kchi e + Kd nabla e (+ xi) exactly.
    """

    name = 'psmc'

    def __init__(self, kchi, kd, lam, U, T: float):
        self.T = float(T)
        self.set_gains(kchi, kd, lam, U)
        self.e_chi = np.zeros_like(self.kchi)
        self.f_star = np.zeros_like(self.kchi)
        self.f = np.zeros_like(self.kchi)
        self.saturated = np.zeros(self.kchi.shape, dtype=bool)

    def set_gains(self, kchi, kd, lam, U) -> None:
        """New gains; the proxy state is kept."""
        T = self.T
        self.kchi = np.asarray(kchi, dtype=float)
        self.kd = np.asarray(kd, dtype=float)
        self.lam = np.asarray(lam, dtype=float)
        self.U = np.asarray(U, dtype=float)
        self._negU = -self.U
        self._a = (self.kd + self.kchi * T) / (self.lam + T)
        self._b = (self.kchi * self.lam - self.kd) / (self.lam + T)
        self._den = self.kd + self.kchi * T

    def reset(self) -> None:
        self.e_chi = np.zeros_like(self.kchi)
        self.f_star = np.zeros_like(self.kchi)
        self.f = np.zeros_like(self.kchi)
        self.saturated = np.zeros(self.kchi.shape, dtype=bool)

    def compute(self, e, edot, xi=None, T: float | None = None):
        """(u, f, f_star, e_chi_new, saturated) without changing the state. ``T``: the step
        since the previous sample when it is not one sample period (skipped stale samples)."""
        a, b, den, dt = self._a, self._b, self._den, self.T
        if T is not None and T != self.T:
            dt = T
            a = (self.kd + self.kchi * dt) / (self.lam + dt)
            b = (self.kchi * self.lam - self.kd) / (self.lam + dt)
            den = self.kd + self.kchi * dt
        sigma = e + self.lam * edot
        f_star = a * sigma + b * self.e_chi
        v = f_star if xi is None else f_star + xi
        u = np.minimum(np.maximum(v, self._negU), self.U)  # == U sat(v/U), exact when unsaturated
        f = u if xi is None else u - xi
        e_chi = (self.kd * self.e_chi + dt * f) / den
        return u, f, f_star, e_chi, u != v  # clipped <=> |v| > U

    def commit(self, f, f_star, e_chi, saturated) -> None:
        self.f, self.f_star, self.e_chi, self.saturated = f, f_star, e_chi, saturated

    def step(self, e, edot, xi=None) -> np.ndarray:
        """One sample: returns u (= f when xi is None). Advances the proxy."""
        u, f, f_star, e_chi, sat = self.compute(e, edot, xi)
        self.commit(f, f_star, e_chi, sat)
        return u


class AACompensator:
    """Adaptive approximation compensator xi_hat = W^T phi(t) (paper Eq. 14b-14c).

    phi(t) = [T_0(tau), ..., T_{beta-1}(tau)], Chebyshev polynomials of the first
    kind (numpy.polynomial.chebyshev) of normalised time tau = 2 (t - t0)/T_h - 1
    over a window of M = round(T_h / T) samples (tau runs from -1 to 1 - 2T/T_h).
    W has shape (beta, N), one beta-vector per mode. At sample n (counted from
    reset), with de = e(k) - e(k-1) (T edot when the velocity is filtered):

        W <- exp(-leakage T) W                     (sigma-modification, off by default)
        W[:, i] <- W[:, i] + phi de_i / Q_i        (forward Euler of W_dot = Q^-1 phi edot^T;
                                                    skipped for modes frozen by saturation)
        W <- clip(W, -w_max, w_max)                (box projection, off by default)
        xi_hat = W^T phi

    The polynomials blow up outside [-1, 1], so every M samples a new window
    starts (t0 advances by M T) and W is treated by the rewindow policy:
    ``reset`` (default) W = 0: W is then the sum over at most one window of
    phi de / Q, so |W| <= (total variation of e over one window)/Q, bounded for
    a run of any length; ``keep`` keeps W (the basis restarts at tau = -1, so
    xi_hat jumps; W can drift by a fixed amount per window under a periodic
    error); ``carry`` keeps only xi_hat at the window's end, as the T_0 weight
    (xi_hat continuous across the boundary, not guaranteed bounded).
    """

    name = 'aac'

    def __init__(self, n_modes: int, T: float, beta: int = 15, q=75.0, horizon: float = 1.0,
                 rewindow: str = 'reset', projection: bool = False, w_max: float = 10.0,
                 leakage: float = 0.0, freeze_on_saturation: bool = False):
        self.n = n_modes
        self.T = float(T)
        self.beta = int(beta)
        self.horizon = float(horizon)
        self.rewindow = rewindow
        self.window_samples = max(1, int(round(self.horizon / self.T)))
        self._table = None
        if self.window_samples <= _MAX_TABLE_ROWS:
            self._table = chebyshev.chebvander(self.tau(np.arange(self.window_samples)), self.beta - 1)
        self.set_gains(q, projection, w_max, leakage, freeze_on_saturation)
        self.reset()

    def set_gains(self, q, projection, w_max, leakage, freeze_on_saturation) -> None:
        """Gains that can change without resetting W."""
        self.q = np.broadcast_to(np.asarray(q, dtype=float), (self.n,)).copy()
        self._qinv = 1.0 / self.q
        self.projection = bool(projection)
        self.w_max = float(w_max)
        self.leakage = float(leakage)
        self._decay = math.exp(-self.leakage * self.T)
        self.freeze_on_saturation = bool(freeze_on_saturation)

    def reset(self) -> None:
        """W = 0 and a new window starting at the next step."""
        self.W = np.zeros((self.beta, self.n))
        self.xi_hat = np.zeros(self.n)
        self.n_step = 0  # samples since reset; window = n_step // window_samples
        self.windows = 0

    def tau(self, i) -> np.ndarray:
        """Normalised time of sample index i within a window."""
        return 2.0 * np.asarray(i, dtype=float) * self.T / self.horizon - 1.0

    def basis(self, i: int) -> np.ndarray:
        """phi at sample index i (0 .. window_samples-1) within a window, shape (beta,)."""
        if self._table is not None:
            return self._table[i]
        return chebyshev.chebvander(self.tau(i), self.beta - 1)[0]  # chebvander makes x 1-d

    def compute(self, de: np.ndarray, frozen: np.ndarray | None = None, gap: int = 1):
        """(W_new, xi_hat_new, new_window) without changing the state. ``gap``: samples since
        the previous step (more than 1 when a real-time controller skipped stale samples)."""
        n = self.n_step + gap - 1          # this sample's index since reset
        i = n % self.window_samples
        W = self.W
        new_window = n > 0 and n // self.window_samples != (n - gap) // self.window_samples
        if new_window:
            if self.rewindow == 'reset':
                W = np.zeros_like(W)
            elif self.rewindow == 'carry':
                W = np.zeros_like(W)
                W[0] = self.xi_hat
        phi = self.basis(i)
        if self._decay != 1.0:
            W = W * (self._decay if gap == 1 else self._decay ** gap)
        inc = phi[:, None] * (de * self._qinv)[None, :]
        if frozen is not None and self.freeze_on_saturation and frozen.any():
            inc[:, frozen] = 0.0
        W = W + inc
        if self.projection:
            np.clip(W, -self.w_max, self.w_max, out=W)
        return W, phi @ W, new_window

    def commit(self, W, xi_hat, new_window, gap: int = 1) -> None:
        self.W, self.xi_hat = W, xi_hat
        self.windows += int(new_window)
        self.n_step += gap

    def step(self, de: np.ndarray, frozen: np.ndarray | None = None, gap: int = 1) -> np.ndarray:
        out = self.compute(de, frozen, gap)
        self.commit(*out, gap)
        return out[1]


# --------------------------------------------------------------- stability
def pd_closed_loop_spectral_radius(plant, ctrl_model, kp, kd, T: float,
                                   velocity_filter_hz: float = 0.0) -> float:
    """Spectral radius of the exact sampled closed loop of a PD law (no voltage limit).

    State [x(k); z(k); d(k-1)] with x = [q; qdot] of the plant (exact ZOH, Ad, Bd),
    z(k) = q_hat(k-1) the delayed estimate (the backward difference needs it) and
    d the filtered velocity (only with a filter). q_hat = S x, S = alpha_c^+ alpha_p [I 0];
    u = -Kp q_hat + Kd d, d = a d(k-1) + (1-a)(z - q_hat)/T (a = 0 without filter);
    v_a = mu_c^+ u. PSMC in its linear region is this loop with Kp = Kchi.
    < 1: asymptotically stable.
    """
    N = plant.n_modes
    Ad, Bd = plant.discretize(T)
    Bv = Bd[:, :plant.n_actuators]
    S = np.linalg.pinv(ctrl_model.alpha) @ plant.alpha @ np.hstack([np.eye(N), np.zeros((N, N))])
    G = np.linalg.pinv(ctrl_model.mu)
    Kp = np.diag(np.broadcast_to(np.asarray(kp, dtype=float), (ctrl_model.n_modes,)))
    Kd = np.diag(np.broadcast_to(np.asarray(kd, dtype=float), (ctrl_model.n_modes,)))
    a = math.exp(-2.0 * math.pi * velocity_filter_hz * T) if velocity_filter_hz > 0 else 0.0
    n = 2 * N
    Nc = ctrl_model.n_modes
    # d(k) = Dx x + Dz z + Dd d(k-1)
    Dx, Dz, Dd = -(1 - a) / T * S, (1 - a) / T * np.eye(Nc), a * np.eye(Nc)
    # u = -Kp S x + Kd d(k)
    Ux, Uz, Ud = -Kp @ S + Kd @ Dx, Kd @ Dz, Kd @ Dd
    BG = Bv @ G
    top = np.hstack([Ad + BG @ Ux, BG @ Uz, BG @ Ud])
    mid = np.hstack([S, np.zeros((Nc, Nc)), np.zeros((Nc, Nc))])
    bot = np.hstack([Dx, Dz, Dd])
    Acl = np.vstack([top, mid, bot])
    if a == 0.0:  # the filter state is then irrelevant; drop it
        Acl = Acl[:n + Nc, :n + Nc]
    return float(np.max(np.abs(np.linalg.eigvals(Acl))))


def _linear_gains(p: Mapping[str, Any], n_modes: int):
    """(gain names, Kp-like, Kd-like) of the law's linear region, or None for off."""
    kind = p['controller_type']
    if kind == 'off':
        return None
    names = ('pd.kp', 'pd.kd') if kind == 'pd' else ('psmc.kchi', 'psmc.kd')
    return names, per_mode(p[names[0]], n_modes, names[0]), per_mode(p[names[1]], n_modes, names[1])


def closed_loop_spectral_radius(plant, ctrl_model, params: Mapping[str, Any] | None,
                                sample_period: float) -> float | None:
    """Spectral radius of the sampled linear loop for the configured law (None for off).

    pd: its gains; psmc_aac: the PSMC linear region (Kchi, Kd), where it equals PD.
    The compensator and the voltage limit are not part of it.
    """
    p = resolve(CONTROLLER_PARAMS, params, strict=False)
    gains = _linear_gains(p, ctrl_model.n_modes)
    if gains is None:
        return None
    _, kp, kd = gains
    return pd_closed_loop_spectral_radius(plant, ctrl_model, kp, kd, sample_period,
                                          p['measurement.velocity_filter_hz'])


def check_stability(plant, ctrl_model, params: Mapping[str, Any] | None, sample_period: float,
                    strict: bool = False) -> str | None:
    """Warn (or raise ConfigError with ``strict``) when the linear sampled loop is unstable.

    Returns None when stable (or for off), else a one-line message naming gains,
    rate and spectral radius (see closed_loop_spectral_radius).
    """
    rho = closed_loop_spectral_radius(plant, ctrl_model, params, sample_period)
    if rho is None or rho < 1.0:
        return None
    p = resolve(CONTROLLER_PARAMS, params, strict=False)
    names, kp, kd = _linear_gains(p, ctrl_model.n_modes)
    msg = (f'{names[0]} = {kp!r}, {names[1]} = {kd!r} at {1.0 / sample_period:g} Hz give an unstable '
           f'sampled loop (spectral radius {rho:.4g} >= 1); allowed: gains with spectral radius < 1 '
           f'(lower {names[1]} or raise the rate)')
    if strict:
        raise ConfigError(msg)
    return msg


# ------------------------------------------------------------ controller
class _Config:
    """Per-mode arrays derived from a resolved parameter dict (raises ConfigError)."""

    def __init__(self, p: dict, n: int, T: float):
        self.p = p
        self.kind = p['controller_type']
        arr = lambda name: np.array(per_mode(p[name], n, name), dtype=float)  # noqa: E731
        self.kp, self.kd_pd = arr('pd.kp'), arr('pd.kd')
        self.kchi, self.kd = arr('psmc.kchi'), arr('psmc.kd')
        lam = arr('psmc.lambda')
        self.lam = lam if p['psmc.lambda_convention'] == 'time_constant' else 1.0 / lam
        self.U = arr('psmc.u')
        self.q = arr('aac.q')
        bad = np.flatnonzero(self.kd + self.kchi * T <= 0.0)
        if bad.size:
            raise ConfigError(f'parameters psmc.kchi = {p["psmc.kchi"]!r}, psmc.kd = {p["psmc.kd"]!r} '
                              f'are invalid (both 0 for mode {bad[0] + 1}); allowed: kchi > 0 or kd > 0 '
                              'for every mode')
        if int(round(p['aac.horizon'] / T)) < 2:
            raise ConfigError(f'parameter aac.horizon = {p["aac.horizon"]!r} is invalid; allowed: '
                              f'at least 2 sample periods ({2 * T:g} s)')
        fc = p['measurement.velocity_filter_hz']
        self.filter_a = math.exp(-2.0 * math.pi * fc * T) if fc > 0 else 0.0
        self.voltage_limit = p['actuation.voltage_limit'] if p['actuation.voltage_limit_enabled'] else None
        self.aac_enabled = p['aac.enabled']
        self.inside = p['psmc_aac.compensator_placement'] == 'inside'


def validate_controller_view(params: Mapping[str, Any], model_view: Mapping[str, Any],
                             T: float) -> None:
    """The checks ModalController makes on a parameter set (per-mode lengths, gains, horizon),
    without building the controller; the number of modes is the model view's beam.num_modes."""
    _Config(dict(params), int(model_view['beam.num_modes']), T)


class ModalController:
    """The controller node's computation: sensor voltages in, actuator voltages out.

    ``model`` is the controller's own BeamModel copy (alpha, mu, N); it may differ
    from the plant on purpose. ``params`` is a flat dict validated with
    CONTROLLER_PARAMS (unknown keys ignored). See the module docstring for the
    measurement, the laws, the compensator placement (outside the saturation by
    default, paper Eq. 21) and the Lambda reading (time constant, literal).

    ``step(v_s)`` returns v_a (N_a,), always finite: a non-finite or wrongly sized
    v_s raises ValueError and leaves the state untouched (the node layer drops such
    messages); a non-finite result (only possible when an unstable loop overflows)
    also raises ValueError without committing. ``last_diagnostics`` holds, per mode,
    ``proxy_error`` e_chi, ``sliding_force`` f, ``compensator`` xi_hat, ``saturated``
    (1.0 where |f* (+ xi_hat inside)| > U), ``modal_command`` u (before mu^+ and the
    voltage clip); zeros where a row does not apply to the active law.
    """

    def __init__(self, model, params: Mapping[str, Any] | None = None, sample_period: float = 1e-3,
                 source: str = ''):
        if not (isinstance(sample_period, numbers.Real) and not isinstance(sample_period, bool)
                and math.isfinite(sample_period) and sample_period > 0):
            raise ConfigError(f'sample period {sample_period!r} is invalid; allowed: > 0 s')
        self.model = model
        self.T = float(sample_period)
        self.sample_period = self.T
        self.source = source
        self.n_modes = model.n_modes
        self.n_actuators = model.n_actuators
        self.n_sensors = model.n_sensors
        self._pinv_alpha = np.linalg.pinv(model.alpha)
        self._pinv_mu = np.linalg.pinv(model.mu)
        p = resolve(CONTROLLER_PARAMS, params, source=source, strict=False)
        self._cfg = _Config(p, self.n_modes, self.T)
        self.params = p
        self._pending: dict | None = None
        self._build_laws()
        self.stability_warning = check_stability(model, model, p, self.T)
        self.reset()

    # ---------------------------------------------------------- properties
    @property
    def controller_type(self) -> str:
        return self._cfg.kind

    @property
    def voltage_limit(self) -> float | None:
        return self._cfg.voltage_limit

    @property
    def last_diagnostics(self) -> dict[str, np.ndarray]:
        """Copies of the last step's diagnostics, keyed by topics.DIAGNOSTIC_ROWS."""
        return {name: self._diag[i].copy() for i, name in enumerate(DIAGNOSTIC_ROWS)}

    @property
    def last_diagnostics_array(self) -> np.ndarray:
        """(len(DIAGNOSTIC_ROWS), N) copy, rows in DIAGNOSTIC_ROWS order (the topic layout)."""
        return self._diag.copy()

    # --------------------------------------------------------------- state
    def _build_laws(self) -> None:
        c, N, T = self._cfg, self.n_modes, self.T
        p = c.p
        self.off = OffLaw(N)
        self.pd = PDLaw(c.kp, c.kd_pd)
        self.psmc = PSMCLaw(c.kchi, c.kd, c.lam, c.U, T)
        self.aac = AACompensator(N, T, p['aac.beta'], c.q, p['aac.horizon'], p['aac.rewindow'],
                                 p['aac.projection'], p['aac.w_max'], p['aac.leakage'],
                                 p['aac.freeze_on_saturation'])

    def reset(self) -> None:
        """Everything back to the start: laws, measurement history, sample count."""
        self.psmc.reset()
        self.aac.reset()
        self._e_prev: np.ndarray | None = None  # None: the next sample is the first
        self._edot = np.zeros(self.n_modes)
        self._zeros = np.zeros(self.n_modes)
        self._zero_diag = np.zeros((len(DIAGNOSTIC_ROWS), self.n_modes))
        self.samples = 0
        self._diag = np.zeros((len(DIAGNOSTIC_ROWS), self.n_modes))

    def validate_changes(self, changes: Mapping[str, Any]) -> dict:
        """The full parameter dict after ``changes``; raises ConfigError, applies nothing."""
        base = dict(self._pending if self._pending is not None else self.params)
        for name, value in (changes or {}).items():
            if name in CONTROLLER_PARAMS:
                base[name] = CONTROLLER_PARAMS[name].validate(value, self.source)
        _Config(base, self.n_modes, self.T)  # cross-checks (per-mode lengths, ...)
        return base

    def set_params(self, changes: Mapping[str, Any]) -> None:
        """Validate, then apply at the next step (see 'reset on switch' in the module docstring)."""
        self._pending = self.validate_changes(changes)

    def _apply_pending(self) -> None:
        new, old = self._pending, self.params
        self._pending = None
        cfg = _Config(new, self.n_modes, self.T)
        self._cfg, self.params = cfg, new
        self.pd = PDLaw(cfg.kp, cfg.kd_pd)
        self.psmc.set_gains(cfg.kchi, cfg.kd, cfg.lam, cfg.U)
        if any(new[k] != old[k] for k in _AAC_STRUCTURE):
            self.aac = AACompensator(self.n_modes, self.T, new['aac.beta'], cfg.q, new['aac.horizon'],
                                     new['aac.rewindow'], new['aac.projection'], new['aac.w_max'],
                                     new['aac.leakage'], new['aac.freeze_on_saturation'])
        else:
            self.aac.set_gains(cfg.q, new['aac.projection'], new['aac.w_max'], new['aac.leakage'],
                               new['aac.freeze_on_saturation'])
        if new['controller_type'] != old['controller_type']:
            # Reset on switch: the new law starts fresh, the measurement history stays.
            self.psmc.reset()
            self.aac.reset()
        self.stability_warning = check_stability(self.model, self.model, new, self.T)

    # ---------------------------------------------------------------- step
    def step(self, v_s, gap: int = 1) -> np.ndarray:
        """One sample: v_s (N_s,) -> v_a (N_a,). Pending parameter changes apply first.

        ``gap``: sample periods since the previous step, 1 in lockstep and in the
        simulation; more when a real-time controller skipped stale samples, so the
        differences span the time that really passed (backward difference over gap T,
        the proxy's implicit-Euler step of gap T, the compensator's basis gap samples on).
        """
        v_s = np.asarray(v_s, dtype=float)
        if v_s.shape != (self.n_sensors,):
            raise ValueError(f'sensor vector has shape {v_s.shape}, expected ({self.n_sensors},)')
        # A sum is NaN/inf iff an element is (or the values are ~1e308, diverged anyway): cheap check.
        if not math.isfinite(v_s.sum()):
            raise ValueError('sensor vector is not finite')
        if self._pending is not None:
            self._apply_pending()
        c, T = self._cfg, self.T
        gap = 1 if self._e_prev is None else max(1, int(gap))
        if gap != 1:
            T = gap * T
        e = -(self._pinv_alpha @ v_s)  # e = q_d - q_hat, q_d = 0
        de = self._zeros if self._e_prev is None else e - self._e_prev
        if c.filter_a:
            a = c.filter_a if gap == 1 else c.filter_a ** gap
            edot = a * self._edot + (1.0 - a) * (de / T)
            de = T * edot
        else:
            edot = de / T
        commit = None
        if c.kind == 'off':
            u = self.off.step(e, edot)
            diag = self._zero_diag
        elif c.kind == 'pd':
            u = self.pd.step(e, edot)
            diag = self._zero_diag.copy()
            diag[4] = u
        else:
            aac_out = None
            xi = None
            if c.aac_enabled:
                aac_out = self.aac.compute(de, self.psmc.saturated, gap)
                xi = aac_out[1]
            u_s, f, f_star, e_chi, sat = self.psmc.compute(e, edot, xi if c.inside else None,
                                                           None if gap == 1 else T)
            u = u_s if (c.inside or xi is None) else xi + u_s
            diag = np.array([e_chi, f, self._zeros if xi is None else xi, sat, u], dtype=float)
            commit = (f, f_star, e_chi, sat, aac_out)
        v_a = self._pinv_mu @ u
        if c.voltage_limit is not None:
            v_a = np.minimum(np.maximum(v_a, -c.voltage_limit), c.voltage_limit)
        if not math.isfinite(v_a.sum() + diag.sum()):
            raise ValueError('controller output is not finite (the closed loop has diverged)')
        # Commit only now, so a refused sample leaves no trace.
        if commit is not None:
            self.psmc.commit(*commit[:4])
            if commit[4] is not None:
                self.aac.commit(*commit[4], gap)
        self._e_prev = e
        self._edot = edot
        self._diag = diag
        self.samples += 1
        return v_a

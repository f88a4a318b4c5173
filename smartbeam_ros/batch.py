"""Batched closed-loop simulation: many independent runs stepped at once (numpy only, no ROS).

``simulate_batch(points, rate, duration)`` runs every point (a plant view, a
controller view and a disturbance view: the flat dicts a RunConfig holds) with
the loop of :func:`simulation.simulate` (module docstring there: the plant's
amplifier, gain errors, sensor noise and deflection bound, the controller's
measurement, laws and compensator), and gives per run what ``simulate`` gives:
the same records, the same metrics (``SimResult.metrics()``) and the same
error message for a run that diverges. Rate and duration are shared by the
batch. It is what makes sweeps of thousands of runs take seconds: the runs are
vectorised across numpy arrays, so the Python loop over samples is paid once
per batch, not once per run.

Exactness (bit for bit). Every elementwise operation is the scalar loop's own
operation in the same order, in float64, with the scalar objects' own constants
(``PSMCLaw`` for the proxy's coefficients, ``AACompensator`` for 1/Q, the decay
and the basis table, ``simulation.PlantIO`` for the plant's stages). The small
matrix products (alpha q, alpha^+ v_s, mu^+ u, Ad x, Bv v, phi W) are
``np.matmul`` on stacked operands, (B, m, n) @ (B, n, 1) and (1, 1, beta) @
(B, beta, N): numpy calls BLAS gemv once per run with the operands' strides, so
every run gets the bits of the scalar ``A @ x`` whatever order and FMA use the
BLAS kernel has. Shared matrices are broadcast with their own strides;
per-run matrices are copied into buffers with the scalar matrices' leading
dimension (:func:`_stack`). phi is the very row view the scalar code uses (the
AAC table is Fortran-ordered, so phi has stride window_samples; a contiguous
copy changes xi_hat in the last bits). A naive batched product (einsum,
explicit sums) differs from the scalar loop by up to ~7e-12 V in v over 3 s.
Options switched off in one run of a chunk take neutral values there (1.0 for
a gain, +-inf for a bound), which leave the scalar's numbers unchanged, so a
run's result does not depend on the other runs it is batched with.

Grouping. Runs are grouped by what changes the shapes or the code path of a
step: controller type, plant (N, N_a, N_s), controller model N, velocity filter
on/off, and for psmc_aac aac.enabled, the compensator placement, aac.beta and
aac.horizon. Everything else varies per run inside a group (gains, U, Lambda
and its reading, Q, leakage, projection, freezing, rewindow policy, the
controller's voltage limit, the disturbance, the amplifier, gain errors, noise
with its own seed, and the plant's and the controller's model numbers).

Divergence: where ``simulate`` raises ConfigError ('the closed loop diverged
at sample k ...', also for the deflection bound safety.max_deflection), the
run gets that message as its status, its state is zeroed so it costs nothing
more, and its records from then on are NaN. Points ``simulate`` would refuse
before running (an invalid view, a controller model with other patches than the
plant) raise ConfigError('point i: ...') before anything runs. Not batched:
mid-run parameter changes (``simulate``'s ``events``).

:func:`batch_metrics` is ``metrics.compute_metrics`` for many runs with the same
bits (it reproduces numpy's summation order of ``np.mean`` over a (K, n)
record).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from .controllers import CONTROLLER_PARAMS, AACompensator, PSMCLaw, _Config
from .disturbance import DISTURBANCE_PARAMS, EDGE_TOLERANCE_S, Disturbance
from .metrics import _TIME_TOL, SETTLING_BAND, STEADY_STATE_PERIODS, settling_window
from .model import MODEL_PARAMS, BeamModel
from .params import ConfigError, resolve
from .simulation import (PLANT_IO_PARAMS, DiscretePlant, PlantIO, SimResult, _check_positive, check_structure,
                         sample_time_ns)
from .topics import DIAGNOSTIC_ROWS

# compute_metrics' keys, in its order
METRIC_NAMES = ('q_peak', 'q_rms', 'settling_time_s', 'steady_state_amplitude', 'v_peak', 'v_rms',
                'v_command_peak', 'amplifier_limit_fraction', 'voltage_limit_fraction')
_NONE_ABLE = ('settling_time_s', 'steady_state_amplitude')
OUTPUTS = ('arrays', 'metrics')
PLANT_NODE = 'plant_node'  # the source name simulate() gives the plant's stages
_SAFE_SQUARES = 1e300      # a sum of squares below this: no element can overflow a sum


# ------------------------------------------------------------------ points
@dataclass
class Point:
    """One run: the plant, controller and disturbance views (flat dicts)."""

    plant: Mapping[str, Any] = field(default_factory=dict)
    controller: Mapping[str, Any] = field(default_factory=dict)
    disturbance: Mapping[str, Any] = field(default_factory=dict)


def as_point(p) -> Point:
    """A Point from a Point, a RunConfig (its plant, controller and disturbance views), a
    (plant, controller, disturbance) triple or a dict with those keys."""
    if isinstance(p, Point):
        return p
    if hasattr(p, 'controller_params') and hasattr(p, 'disturbance_params'):
        return Point(p.plant, p.controller_params, p.disturbance_params)
    if isinstance(p, Mapping):
        return Point(p.get('plant') or {}, p.get('controller') or {}, p.get('disturbance') or {})
    plant, ctrl, dist = p
    return Point(plant or {}, ctrl or {}, dist or {})


def _freeze(d: Mapping[str, Any]) -> tuple:
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in d.items()))


# -------------------------------------------------------------- exact sin
_SIN_IS_LIBM = None


def _sin(arg: np.ndarray) -> np.ndarray:
    """math.sin elementwise: np.sin when a one-time check finds that it gives math.sin's
    numbers on this machine, else a Python loop."""
    global _SIN_IS_LIBM
    if _SIN_IS_LIBM is None:
        rng = np.random.default_rng(12345)
        x = np.concatenate([rng.uniform(-1e4, 1e4, 20000), rng.uniform(-4, 4, 20000),
                            rng.standard_normal(2000) * 1e-6])
        _SIN_IS_LIBM = bool(np.array_equal(np.sin(x), np.array([math.sin(v) for v in x.tolist()])))
    if _SIN_IS_LIBM:
        return np.sin(arg)
    return np.array([math.sin(v) for v in arg.ravel().tolist()]).reshape(arg.shape)


def disturbance_values(dist: Disturbance, t: np.ndarray) -> np.ndarray:
    """Disturbance.value at every t, vectorised with the scalar code's operations."""
    t = np.asarray(t, dtype=float)
    tol = EDGE_TOLERANCE_S
    if dist.kind == 'impulse':
        on = (t >= dist.start - tol) & (t < dist.end_time - tol)
        return np.where(on, dist.peak, 0.0)
    if dist.kind == 'sine':
        arg = 2.0 * math.pi * dist.frequency * (t - dist.start) + dist.phase
        h = dist.amplitude * _sin(arg)
        h[t < dist.start - EDGE_TOLERANCE_S] = 0.0
        return h
    return np.zeros_like(t)


# ------------------------------------------------------------ preparation
def view_key(view: Mapping[str, Any], table) -> tuple:
    """The hashable part of ``view`` that ``table`` reads (a cache key)."""
    return _freeze({k: v for k, v in view.items() if k in table})


class _Cache:
    """Everything derived from a view (models, their matrices, the plant's stages, the
    controller's numbers, disturbance tables), built once per distinct parameter set.
    Keys are the views' own values, so a view is validated once."""

    def __init__(self, rate: float, t: np.ndarray):
        self.rate, self.t, self.T = rate, t, 1.0 / rate
        self.plants: dict = {}
        self.ctrls: dict = {}
        self.ios: dict = {}
        self.cfgs: dict = {}
        self.dists: dict = {}

    def plant(self, params):
        key = view_key(params, MODEL_PARAMS)
        if key not in self.plants:
            p = resolve(MODEL_PARAMS, params, source=PLANT_NODE, strict=False)
            model = BeamModel(p, source=PLANT_NODE)
            self.plants[key] = (model, DiscretePlant(model, self.rate))
        return key, self.plants[key]

    def io(self, params, model, dp):
        key = (model.n_actuators, model.n_sensors, view_key(params, PLANT_IO_PARAMS))
        if key not in self.ios:
            self.ios[key] = PlantIO(params, model.n_actuators, model.n_sensors, dp.T, source=PLANT_NODE)
        return self.ios[key]

    def ctrl(self, params):
        key = view_key(params, MODEL_PARAMS)
        if key not in self.ctrls:
            p = resolve(MODEL_PARAMS, params, source='controller_node', strict=False)
            model = BeamModel(p, source='controller_node')
            # ModalController's own arrays
            self.ctrls[key] = (model, np.linalg.pinv(model.alpha), np.linalg.pinv(model.mu))
        return key, self.ctrls[key]

    def cfg(self, params, n_modes: int):
        key = (n_modes, view_key(params, CONTROLLER_PARAMS))
        if key not in self.cfgs:
            cp = resolve(CONTROLLER_PARAMS, params, strict=False)
            self.cfgs[key] = _Config(cp, n_modes, self.T)
        return self.cfgs[key]

    def dist(self, params):
        key = view_key(params, DISTURBANCE_PARAMS)
        if key not in self.dists:
            d = Disturbance(params)
            self.dists[key] = (d, disturbance_values(d, self.t))
        return key, self.dists[key]


@dataclass
class _Prep:
    index: int
    plant_key: tuple
    model: Any
    dp: DiscretePlant
    io: PlantIO
    ctrl_key: tuple
    cmodel: Any
    pinv_alpha: np.ndarray
    pinv_mu: np.ndarray
    cfg: Any
    dist: Disturbance
    h: np.ndarray
    settle: float
    group: tuple = ()


def _prepare(i: int, point: Point, cache: _Cache, T: float) -> _Prep:
    try:
        pkey, (model, dp) = cache.plant(point.plant)
        io = cache.io(point.plant, model, dp)
        ckey, (cmodel, pa, pm) = cache.ctrl(point.controller)
        cfg = cache.cfg(point.controller, cmodel.n_modes)
        check_structure(model, cmodel)
        _, (dist, h) = cache.dist(point.disturbance)
    except ConfigError as exc:
        raise ConfigError(f'point {i}: {exc}') from None
    prep = _Prep(i, pkey, model, dp, io, ckey, cmodel, pa, pm, cfg, dist, h,
                 settling_window(model.frequencies_hz, cmodel.n_modes))
    structure = (model.n_modes, model.n_actuators, model.n_sensors, cmodel.n_modes)
    kind, filt = cfg.kind, bool(cfg.filter_a)
    if kind == 'psmc_aac':
        p = cfg.p
        aac = (p['aac.beta'], p['aac.horizon']) if cfg.aac_enabled else None
        prep.group = (kind, structure, filt, cfg.aac_enabled, cfg.inside and cfg.aac_enabled, aac)
    else:
        prep.group = (kind, structure, filt)
    return prep


def _stack(arrays, keys, B):
    """(B, m, n) operand for np.matmul whose every run has the scalar matrix's strides.

    One shared matrix is broadcast (no copy). Per-run matrices are copied into a
    buffer laid out like the scalar ones (same leading dimension, row or column
    major), so that BLAS gets the same lda and takes the same code path.
    """
    a0 = arrays[0]
    if all(k == keys[0] for k in keys):
        return np.broadcast_to(a0, (B,) + a0.shape)
    m, n = a0.shape
    s0, s1 = a0.strides
    if any(a.shape != a0.shape or a.strides != a0.strides for a in arrays):
        raise AssertionError('per-run matrices of one group differ in layout')
    it = a0.itemsize
    if s1 == it and s0 % it == 0 and s0 // it >= n:      # row major, lda = s0 / 8
        out = np.zeros((B, m, s0 // it))[:, :, :n]
    elif s0 == it and s1 % it == 0 and s1 // it >= m:    # column major, lda = s1 / 8
        out = np.zeros((B, n, s1 // it))[:, :, :m].transpose(0, 2, 1)
    else:
        out = np.empty((B, m, n))
    for b, a in enumerate(arrays):
        out[b] = a
    return out


def _rows(values, B):
    return np.stack([np.asarray(v, dtype=float) for v in values]).reshape(B, -1)


def _full(values, n):
    """(B, n): one value per run repeated along the row. Per-run scalars are materialised
    at full shape: numpy broadcasting over a short inner axis costs several times the
    operation itself."""
    return np.repeat(np.asarray(values, dtype=float)[:, None], n, axis=1)


def _finite_sq(a: np.ndarray) -> bool:
    """True when every element of ``a`` is finite and small enough that no sum of them
    overflows (one BLAS dot; a False sends the step to the exact per-run checks)."""
    r = a.ravel()
    s = float(np.dot(r, r))
    return s < _SAFE_SQUARES


# -------------------------------------------------------------- the engine
class _Chunk:
    """B runs of one group, stepped together."""

    def __init__(self, preps: Sequence[_Prep], K: int, T: float, t: np.ndarray):
        self.preps = preps
        self.K, self.T, self.t = K, T, t
        B = self.B = len(preps)
        p0 = preps[0]
        self.kind = p0.cfg.kind
        self.N, self.Na, self.Ns = p0.model.n_modes, p0.model.n_actuators, p0.model.n_sensors
        self.Nc = p0.cmodel.n_modes
        pk = [p.plant_key for p in preps]
        ck = [p.ctrl_key for p in preps]
        self.Ad = _stack([p.dp.Ad for p in preps], pk, B)
        self.Bv = _stack([p.dp.Bv for p in preps], pk, B)
        self.bh = _rows([p.dp.bh for p in preps], B)
        self.alpha = _stack([p.dp.alpha for p in preps], pk, B)
        self.phi_max = _rows([p.dp.phi_max for p in preps], B)
        self.pinv_alpha = _stack([p.pinv_alpha for p in preps], ck, B)
        self.pinv_mu = _stack([p.pinv_mu for p in preps], ck, B)
        self.hT = np.stack([p.h for p in preps], axis=1)  # (K, B)
        io = [p.io for p in preps]
        Na, Nc = self.Na, self.Nc
        self.vmax = _full([x.voltage_limit for x in io], Na)
        self.nvmax = -self.vmax
        self.slew = any(x.slew_step > 0 for x in io)
        self.st = _full([x.slew_step if x.slew_step > 0 else math.inf for x in io], Na)
        self.again = _rows([x.actuator_gain for x in io], B)
        self.sgain = _rows([x.sensor_gain for x in io], B)
        self.noisy = [b for b, x in enumerate(io) if x.noise_std > 0]
        self.maxdef = np.array([x.max_deflection for x in io])
        cfgs = [p.cfg for p in preps]
        self.filt = bool(cfgs[0].filter_a)
        self.fa = _full([c.filter_a for c in cfgs], Nc)
        self.one_minus_fa = _full([1.0 - c.filter_a for c in cfgs], Nc)
        lim = [c.voltage_limit for c in cfgs]
        self.climit = any(v is not None for v in lim)
        self.cl = _full([math.inf if v is None else v for v in lim], Na)
        self.ncl = -self.cl
        if self.kind == 'pd':
            self.kp = _rows([c.kp for c in cfgs], B)
            self.kd_pd = _rows([c.kd_pd for c in cfgs], B)
        elif self.kind == 'psmc_aac':
            self._init_psmc(cfgs)

    def _init_psmc(self, cfgs):
        B, T, Nc = self.B, self.T, self.Nc
        laws = [PSMCLaw(c.kchi, c.kd, c.lam, c.U, T) for c in cfgs]  # the scalar law's numbers
        self.lam = _rows([w.lam for w in laws], B)
        self.pa = _rows([w._a for w in laws], B)
        self.pb = _rows([w._b for w in laws], B)
        self.pden = _rows([w._den for w in laws], B)
        self.pkd = _rows([w.kd for w in laws], B)
        self.U = _rows([w.U for w in laws], B)
        self.negU = _rows([w._negU for w in laws], B)
        self.psmc_T = laws[0].T
        c0 = cfgs[0]
        self.aac = c0.aac_enabled
        self.inside = c0.inside and c0.aac_enabled  # xi is None without the compensator
        if not self.aac:
            return
        p0 = c0.p
        proto = AACompensator(Nc, T, p0['aac.beta'], c0.q, p0['aac.horizon'], 'reset')
        self.proto = proto
        self.beta, self.M = proto.beta, proto.window_samples
        qinv, decay, wmax, freeze, rew = [], [], [], [], []
        for c in cfgs:
            p = c.p
            proto.set_gains(c.q, p['aac.projection'], p['aac.w_max'], p['aac.leakage'],
                            p['aac.freeze_on_saturation'])
            qinv.append(proto._qinv.copy())
            decay.append(proto._decay)
            wmax.append(proto.w_max if proto.projection else math.inf)
            freeze.append(proto.freeze_on_saturation)
            rew.append(p['aac.rewindow'])
        self.qinv = _rows(qinv, B)
        nw = self.beta * Nc  # W is kept as (B, beta * N_c); W.reshape(B, beta, N_c) is the scalar W
        self.decay = _full(decay, nw)
        self.use_decay = any(d != 1.0 for d in decay)
        self.wmax = _full(wmax, nw)
        self.nwmax = -self.wmax
        self.proj = bool(np.isfinite(self.wmax).any())
        self.freeze = _full(freeze, Nc).astype(bool)
        self.any_freeze = any(freeze)
        rew = np.array(rew)
        self.rw_zero = (rew == 'reset') | (rew == 'carry')
        self.rw_carry = rew == 'carry'
        self.any_rw_zero = bool(self.rw_zero.any())
        self.any_rw_carry = bool(self.rw_carry.any())

    # ---------------------------------------------------------------- run
    def run(self, X, VS, VC, VP, D):
        """Step K samples; record into the given (K, B, ...) arrays (None: not recorded;
        X may be (K, B, N) to record q only). Returns (x_final, clip_count, failed_at,
        reasons): failed_at[b] is the sample of the failure, -1 for a complete run."""
        B, K, T, N, Na, Ns, Nc = self.B, self.K, self.T, self.N, self.Na, self.Ns, self.Nc
        nx = 0 if X is None else X.shape[2]
        noise = None
        if self.noisy:
            # DiscretePlant draws Ns values per sample from its own generator: the same
            # sequence as one draw of (K, Ns), scaled the same way.
            noise = np.zeros((K, B, Ns))
            for b in self.noisy:
                io = self.preps[b].io
                rng = np.random.Generator(np.random.PCG64(io.noise_seed))
                noise[:, b, :] = io.noise_std * rng.standard_normal((K, Ns))
        x = np.zeros((B, 2 * N))
        v_prev = np.zeros((B, Na))
        clip = np.zeros((B, Na), dtype=np.int64)
        e_prev = None
        edot = np.zeros((B, Nc))
        zeros_c = np.zeros((B, Nc))
        failed_at = np.full(B, -1, dtype=np.int64)
        reasons = [''] * B
        alive = np.ones(B, dtype=bool)
        kind = self.kind
        psmc = kind == 'psmc_aac'
        aac = inside = False
        xi_new = None
        if psmc:
            e_chi = np.zeros((B, Nc))
            sat = np.zeros((B, Nc), dtype=bool)
            aac, inside = self.aac, self.inside
            psmc_T = self.psmc_T
            if aac:
                beta, M, proto = self.beta, self.M, self.proto
                W = np.zeros((B, beta * Nc))
                xi = np.zeros((B, Nc))
                xi3 = np.empty((B, 1, Nc))
        ys3 = np.empty((B, Ns, 1))
        e3 = np.empty((B, Nc, 1))
        va3 = np.empty((B, Na, 1))
        ax3 = np.empty((B, 2 * N, 1))
        bv3 = np.empty((B, 2 * N, 1))
        Ad, Bv, bh, alpha = self.Ad, self.Bv, self.bh, self.alpha
        pinv_alpha, pinv_mu, hT = self.pinv_alpha, self.pinv_mu, self.hT
        phi_max, maxdef = self.phi_max, self.maxdef
        lo_def, hi_def = maxdef * (1.0 - 1e-9), maxdef * (1.0 + 1e-9)
        matmul, minimum, maximum = np.matmul, np.minimum, np.maximum
        with np.errstate(all='ignore'):
            for k in range(K):
                if X is not None:
                    X[k] = x if nx == 2 * N else x[:, :nx]
                # 1. the plant's sensor output (DiscretePlant.sensor_voltages)
                matmul(alpha, x[:, :N, None], out=ys3)
                vs = self.sgain * ys3[:, :, 0]
                if noise is not None:
                    vs = vs + noise[k]
                if VS is not None:
                    VS[k] = vs
                # 2. the controller (ModalController.step)
                matmul(pinv_alpha, vs[:, :, None], out=e3)
                e = -e3[:, :, 0]
                de = zeros_c if e_prev is None else e - e_prev
                if self.filt:
                    edot = self.fa * edot + self.one_minus_fa * (de / T)
                    de = T * edot
                else:
                    edot = de / T
                if kind == 'off':
                    u = zeros_c
                    diag = None
                elif kind == 'pd':
                    u = self.kp * e + self.kd_pd * edot
                    diag = (None, None, None, None, u)
                else:
                    if aac:  # AACompensator.compute
                        i = k % M
                        if i == 0 and k > 0:
                            if self.any_rw_zero:
                                W[self.rw_zero] = 0.0
                            if self.any_rw_carry:
                                W[self.rw_carry, :Nc] = xi[self.rw_carry]  # W[0] = xi_hat
                        phi = proto.basis(i)  # the scalar code's own phi (a row view of its table)
                        if self.use_decay:
                            W = W * self.decay
                        # inc[b, j, n] = phi[j] * (de * qinv)[b, n], laid out flat (j, n)
                        inc = np.tile(de * self.qinv, beta) * np.repeat(phi, Nc)
                        if self.any_freeze:
                            frozen = sat & self.freeze
                            if frozen.any():
                                inc = np.where(np.tile(frozen, beta), 0.0, inc)
                        W = W + inc
                        if self.proj:
                            np.clip(W, self.nwmax, self.wmax, out=W)
                        matmul(phi[None, None, :], W.reshape(B, beta, Nc), out=xi3)
                        xi_new = xi3[:, 0, :].copy()
                    # PSMCLaw.compute
                    sigma = e + self.lam * edot
                    f_star = self.pa * sigma + self.pb * e_chi
                    vv = f_star + xi_new if inside else f_star
                    u_s = minimum(maximum(vv, self.negU), self.U)
                    f = u_s - xi_new if inside else u_s
                    e_chi_new = (self.pkd * e_chi + psmc_T * f) / self.pden
                    sat_new = u_s != vv
                    u = xi_new + u_s if (aac and not inside) else u_s
                    diag = (e_chi_new, f, xi_new if aac else None, sat_new, u)
                matmul(pinv_mu, u[:, :, None], out=va3)
                va = va3[:, :, 0]
                if self.climit:
                    va = minimum(maximum(va, self.ncl), self.cl)
                # the scalar loop's finiteness checks, for the whole chunk at once
                ok = _finite_sq(vs) and _finite_sq(va)
                if ok and diag is not None:
                    ok = all(_finite_sq(d) for d in diag if d is not None and d.dtype != bool)
                if not ok:
                    bad = self._controller_failures(k, vs, va, diag, alive, failed_at, reasons)
                    if bad.any():
                        alive &= ~bad
                        x[bad] = 0.0
                        v_prev[bad] = 0.0
                        va = np.where(bad[:, None], 0.0, va)
                        e = np.where(bad[:, None], 0.0, e)
                        edot = np.where(bad[:, None], 0.0, edot)
                        if psmc:
                            e_chi_new = np.where(bad[:, None], 0.0, e_chi_new)
                            sat_new = sat_new & ~bad[:, None]
                            if aac:
                                W[bad] = 0.0
                                xi_new = np.where(bad[:, None], 0.0, xi_new)
                if VC is not None:
                    VC[k] = va
                if D is not None and diag is not None:
                    for r, d in enumerate(diag):
                        if d is not None:
                            D[k, :, r, :] = d
                # commit the controller state
                e_prev = e
                if psmc:
                    e_chi, sat = e_chi_new, sat_new
                    if aac:
                        xi = xi_new
                # 3. the plant: amplifier, actuator gain, exact ZOH step (DiscretePlant.advance)
                v = va
                if self.slew:
                    v = minimum(maximum(v, v_prev - self.st), v_prev + self.st)
                v_app = minimum(maximum(v, self.nvmax), self.vmax)
                clip += v_app != va
                if VP is not None:
                    VP[k] = v_app
                matmul(Ad, x[:, :, None], out=ax3)
                matmul(Bv, (self.again * v_app)[:, :, None], out=bv3)
                x = ax3[:, :, 0] + bv3[:, :, 0] + bh * hT[k][:, None]
                v_prev = v_app
                # 4. the deflection bound (DiscretePlant.diverged), exact near the bound
                bound = (phi_max * np.abs(x[:, :N])).sum(axis=1)
                over = ~(bound <= lo_def)
                if over.any():
                    stop = self._plant_failures(k, x, over & alive, hi_def, failed_at, reasons)
                    if stop.any():
                        alive &= ~stop
                        x[stop] = 0.0
                        v_prev[stop] = 0.0
        for b in np.flatnonzero(failed_at >= 0):
            k0 = failed_at[b]
            for a in (X, VS, VC, VP, D):
                if a is not None:
                    a[k0:, b] = np.nan
            x[b] = np.nan
        return x, clip, failed_at, reasons

    def _controller_failures(self, k, vs, va, diag, alive, failed_at, reasons):
        """Runs whose controller step k fails ModalController.step's checks (exact)."""
        B, Nc = self.B, self.Nc
        bad = np.zeros(B, dtype=bool)
        t = self.t[k]
        for b in np.flatnonzero(alive):
            if not math.isfinite(vs[b].sum()):
                why = 'sensor vector is not finite'
            else:
                if diag is None:
                    d = np.zeros((len(DIAGNOSTIC_ROWS), Nc))
                else:
                    d = np.array([np.zeros(Nc) if r is None else r[b] for r in diag], dtype=float)
                if math.isfinite(va[b].sum() + d.sum()):
                    continue
                why = 'controller output is not finite (the closed loop has diverged)'
            bad[b] = True
            failed_at[b] = k
            reasons[b] = f'the closed loop diverged at sample {k} (t = {t:g} s): {why}'
        return bad

    def _plant_failures(self, k, x, cand, hi_def, failed_at, reasons):
        """Runs whose state after step k leaves the deflection bound (DiscretePlant.diverged)."""
        stop = np.zeros(self.B, dtype=bool)
        N, T = self.N, self.T
        for b in np.flatnonzero(cand):
            dp = self.preps[b].dp
            bound = float(dp.phi_max @ np.abs(x[b, :N]))  # the scalar expression
            if not math.isfinite(bound):
                why = 'the modal state is not finite'
            elif bound > self.maxdef[b]:
                why = (f'the deflection bound {bound:.4g} m exceeds safety.max_deflection = '
                       f'{self.maxdef[b]:g} m')
            else:
                continue
            stop[b] = True
            failed_at[b] = k + 1
            reasons[b] = f'the closed loop diverged at sample {k + 1} (t = {(k + 1) * T:g} s): {why}'
        return stop


# ------------------------------------------------------------- the results
@dataclass
class GroupResult:
    """Runs of one group. Records are stored time-major, (K, G, ...), rows in the order of
    ``indices``."""

    key: tuple
    indices: np.ndarray               # point indices, in row order
    controller_type: str
    n_modes: int
    n_controller_modes: int
    x: np.ndarray = None              # (K, G, 2N) x(k) = [q; qdot]
    v_s_t: np.ndarray = None          # (K, G, N_s)
    v_cmd_t: np.ndarray = None        # (K, G, N_a) the controller's command
    v_app_t: np.ndarray = None        # (K, G, N_a) applied by the amplifier
    h_t: np.ndarray = None            # (K, G)
    diag_t: np.ndarray = None         # (K, G, len(DIAGNOSTIC_ROWS), N_c)
    x_final: np.ndarray = None        # (G, 2N)
    clip_count: np.ndarray = None     # (G, N_a) samples with v_app != v_cmd
    failed_at: np.ndarray = None      # (G,), -1 when the run completed
    metrics: dict = None              # name -> (G, n), NaN where compute_metrics gives None


@dataclass
class BatchResult:
    t: np.ndarray
    t_ns: np.ndarray
    rate: float
    duration: float
    groups: list
    status: list                      # per point: '' (ok) or simulate()'s error message
    point_group: np.ndarray           # per point: group index
    point_row: np.ndarray             # per point: row in its group
    info: list = None                 # per point: controller_type, disturbance, voltage_limit, ...
    wall_time_s: float = 0.0
    step_time_s: float = 0.0          # wall time spent stepping (no preparation, no metrics)

    @property
    def n_points(self) -> int:
        return len(self.status)

    @property
    def n_steps(self) -> int:
        return len(self.t)

    def run(self, i: int) -> dict:
        """Point i's records as (K, ...) views, named like SimResult's fields (arrays mode)."""
        g = self.groups[self.point_group[i]]
        r = self.point_row[i]
        if g.x is None:
            raise ValueError('no records: the batch ran with output="metrics"')
        N = g.n_modes
        out = {'t': self.t, 'status': self.status[i], 'x_final': g.x_final[r],
               'clip_count': g.clip_count[r], 'q': g.x[:, r, :N], 'qdot': g.x[:, r, N:],
               'v_s': g.v_s_t[:, r], 'v_a': g.v_cmd_t[:, r], 'v_applied': g.v_app_t[:, r],
               'h': g.h_t[:, r]}
        out['diagnostics'] = None if g.diag_t is None else {
            name: g.diag_t[:, r, j, :] for j, name in enumerate(DIAGNOSTIC_ROWS)}
        return out

    def sim_result(self, i: int) -> SimResult | None:
        """Point i as simulation.SimResult (copies; arrays mode), None if it failed."""
        if self.status[i]:
            return None
        r = self.run(i)
        info = self.info[i]
        diag = r['diagnostics']
        return SimResult(
            t=self.t.copy(), q=r['q'].copy(), qdot=r['qdot'].copy(), v_s=r['v_s'].copy(),
            v_a=r['v_a'].copy(), h=r['h'].copy(),
            diagnostics={} if diag is None else {k: v.copy() for k, v in diag.items()},
            rate=self.rate, t_ns=self.t_ns.copy(), x_final=r['x_final'].copy(),
            controller_type=info['controller_type'], disturbance=info['disturbance'],
            voltage_limit=info['voltage_limit'], v_applied=r['v_applied'].copy(),
            clip_count=r['clip_count'].copy(), settling_window=info['settling_window'])

    def metrics(self, i: int) -> dict | None:
        """Point i's metrics as SimResult.metrics() gives them (None where the run failed)."""
        if self.status[i]:
            return None
        g = self.groups[self.point_group[i]]
        return metrics_row(g.metrics, self.point_row[i])

    def all_metrics(self) -> list:
        return [self.metrics(i) for i in range(self.n_points)]


# ------------------------------------------------------------- simulate_batch
def simulate_batch(points, rate: float, duration: float, *, output: str = 'metrics',
                   diagnostics: bool = False, chunk_size: int = 1024) -> BatchResult:
    """Run every point's closed loop (see the module docstring).

    points: Points, RunConfigs, (plant, controller, disturbance) triples or dicts.
    output: 'metrics' (only the metrics per run; records live one chunk at a time, so
        memory is bounded by chunk_size runs) or 'arrays' (records and metrics).
    diagnostics: also record the controller diagnostics (arrays mode).
    chunk_size: at most this many runs are stepped together.
    """
    t_start = time.perf_counter()
    rate = _check_positive('rate', rate)
    duration = _check_positive('duration', duration)
    if output not in OUTPUTS:
        raise ConfigError(f'output = {output!r} is invalid; allowed: ' + ', '.join(OUTPUTS))
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ConfigError(f'chunk_size = {chunk_size!r} is invalid; allowed: an integer >= 1')
    K = int(round(duration * rate))
    if K < 1:
        raise ConfigError(f'duration = {duration!r} is invalid at rate {rate:g} Hz; '
                          f'allowed: at least one sample (>= {0.5 / rate:g} s)')
    T = 1.0 / rate
    t_ns = np.array([sample_time_ns(k, rate) for k in range(K)], dtype=np.int64)
    t = t_ns * 1e-9
    cache = _Cache(rate, t)
    preps = [_prepare(i, as_point(p), cache, T) for i, p in enumerate(points)]
    P = len(preps)
    status = [''] * P
    point_group = np.zeros(P, dtype=np.int64)
    point_row = np.zeros(P, dtype=np.int64)
    groups: list = []
    by_key: dict = {}
    for p in preps:
        by_key.setdefault(p.group, []).append(p)
    step_time = 0.0
    for key, members in by_key.items():
        gi = len(groups)
        g, reasons, dt = _run_group(key, members, K, T, t, output == 'arrays', diagnostics, chunk_size)
        step_time += dt
        groups.append(g)
        for r, p in enumerate(members):
            point_group[p.index], point_row[p.index] = gi, r
            status[p.index] = reasons[r]
    info = [{'controller_type': p.cfg.kind, 'disturbance': p.dist.describe(),
             'voltage_limit': p.cfg.voltage_limit, 'settling_window': p.settle} for p in preps]
    return BatchResult(t=t, t_ns=t_ns, rate=rate, duration=duration, groups=groups, status=status,
                       point_group=point_group, point_row=point_row, info=info,
                       wall_time_s=time.perf_counter() - t_start, step_time_s=step_time)


def _run_group(key, members, K, T, t, arrays, diagnostics, chunk_size):
    G = len(members)
    p0 = members[0]
    N, Na, Ns, Nc = (p0.model.n_modes, p0.model.n_actuators, p0.model.n_sensors, p0.cmodel.n_modes)
    g = GroupResult(key=key, indices=np.array([p.index for p in members]),
                    controller_type=p0.cfg.kind, n_modes=N, n_controller_modes=Nc)
    if arrays:
        g.x = np.empty((K, G, 2 * N))
        g.v_s_t, g.v_cmd_t, g.v_app_t = np.empty((K, G, Ns)), np.empty((K, G, Na)), np.empty((K, G, Na))
        g.h_t = np.stack([p.h for p in members], axis=1)
        if diagnostics:
            g.diag_t = np.zeros((K, G, len(DIAGNOSTIC_ROWS), Nc))
    g.x_final = np.empty((G, 2 * N))
    g.clip_count = np.empty((G, Na), dtype=np.int64)
    g.failed_at = np.empty(G, dtype=np.int64)
    reasons = [''] * G
    dt = 0.0
    parts = []
    for c0 in range(0, G, chunk_size):
        sub = members[c0:c0 + chunk_size]
        B = len(sub)
        sl = slice(c0, c0 + B)
        chunk = _Chunk(sub, K, T, t)
        if arrays:
            bufs = (g.x[:, sl], g.v_s_t[:, sl], g.v_cmd_t[:, sl], g.v_app_t[:, sl],
                    None if g.diag_t is None else g.diag_t[:, sl])
        else:
            bufs = (np.empty((K, B, N)), None, np.empty((K, B, Na)), np.empty((K, B, Na)), None)
        t0 = time.perf_counter()
        x_final, clip, failed, why = chunk.run(*bufs)
        dt += time.perf_counter() - t0
        X, VC, VP = bufs[0], bufs[2], bufs[3]
        parts.append(batch_metrics(t, X[:, :, :N], VC, [p.dist.describe() for p in sub],
                                   [p.cfg.voltage_limit for p in sub], v_applied=VP,
                                   settling_windows=[p.settle for p in sub]))
        g.x_final[sl], g.clip_count[sl], g.failed_at[sl] = x_final, clip, failed
        reasons[sl] = why
        del bufs, X, VC, VP
    g.metrics = {name: np.concatenate([m[name] for m in parts]) for name in METRIC_NAMES}
    return g, reasons, dt


# ----------------------------------------------------------------- metrics
def _pairwise(a: np.ndarray) -> np.ndarray:
    """numpy's pairwise summation (loops_utils.h: pairwise_sum) along axis 0, vectorised."""
    n = a.shape[0]
    if n < 8:
        res = np.zeros(a.shape[1:])
        for i in range(n):
            res = res + a[i]
        return res
    if n <= 128:
        r = [a[j].copy() for j in range(8)]
        i = 8
        end = n - (n % 8)
        while i < end:
            for j in range(8):
                r[j] = r[j] + a[i + j]
            i += 8
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        while i < n:
            res = res + a[i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise(a[:n2]) + _pairwise(a[n2:])


_BLOCK = 256  # time steps per block when streaming over records
_SUM_MODE: dict = {}


def _sequential(a: np.ndarray, square: bool = False) -> np.ndarray:
    """sum_k a[k] (or a[k] ** 2) added row after row along axis 0, by explicit steps
    (numpy's own reduce picks its order from the array's shape)."""
    K = a.shape[0]
    buf = np.empty((min(K, _BLOCK),) + a.shape[1:])
    s = None
    for k0 in range(0, K, _BLOCK):
        m = min(_BLOCK, K - k0)
        blk = buf[:m]
        if square:
            np.square(a[k0:k0 + m], out=blk)
        else:
            blk[...] = a[k0:k0 + m]
        j = 0
        if s is None:
            s = blk[0].copy()
            j = 1
        for r in range(j, m):
            np.add(s, blk[r], out=s)
    return s


def _sum_mode(K: int, n: int) -> str:
    """How np.sum(a, axis=0) adds a C-contiguous (K, n) float64 array (compute_metrics'
    np.mean does this), found by trying: 'sequential' (row after row; numpy does this for
    n >= 2) or 'pairwise' (numpy's pairwise summation; n == 1), else 'per_run'."""
    key = (K, n)
    if key not in _SUM_MODE:
        rng = np.random.default_rng(7)
        a = rng.standard_normal((K, n)) * 10.0 ** rng.uniform(-8, 8, (K, n))
        ref = np.sum(a, axis=0)
        if np.array_equal(ref, _sequential(a)):
            mode = 'sequential'
        elif np.array_equal(ref, _pairwise(a)):
            mode = 'pairwise'
        else:
            mode = 'per_run'
        _SUM_MODE[key] = mode
    return _SUM_MODE[key]


def _mean_sq_over_time(a: np.ndarray) -> np.ndarray:
    """Per run, np.mean(a_run ** 2, axis=0) of the contiguous (K, n) record a_run, for a
    (K, B, n) array: the same additions in the same order, so the same bits."""
    K, B, n = a.shape
    mode = _sum_mode(K, n)
    if mode == 'sequential':
        s = _sequential(a, square=True)
    elif mode == 'pairwise':
        s = _pairwise(a ** 2)
    else:  # numpy summing some other way: do exactly what compute_metrics does
        return np.stack([np.mean(np.ascontiguousarray(a[:, b]) ** 2, axis=0) for b in range(B)])
    return s / K


def _abs_max_over_time(a: np.ndarray, buf: np.ndarray) -> np.ndarray:
    K = a.shape[0]
    out = None
    for k0 in range(0, K, _BLOCK):
        m = min(_BLOCK, K - k0)
        blk = np.abs(a[k0:k0 + m], out=buf[:m])
        bm = blk.max(axis=0)
        out = bm if out is None else np.maximum(out, bm)
    return out


def _count_over_time(a: np.ndarray, pred) -> np.ndarray:
    """Per run and channel, the number of samples where pred(block) holds."""
    K, B, n = a.shape
    count = np.zeros((B, n), dtype=np.int64)
    for k0 in range(0, K, _BLOCK):
        count += pred(k0, min(K, k0 + _BLOCK)).sum(axis=0)
    return count


def batch_metrics(t, q, v_a, disturbances: Sequence[Mapping[str, Any]],
                  voltage_limits: Sequence[float | None], v_applied=None,
                  settling_windows: Sequence[float | None] | None = None) -> dict:
    """metrics.compute_metrics for B runs at once, with compute_metrics' numbers.

    t (K,); q (K, B, N), v_a and v_applied (K, B, N_a), time-major; one
    Disturbance.describe() dict, one controller voltage limit (None: off) and one
    settling window per run. Returns name -> (B, n) float arrays, NaN where
    compute_metrics gives None; :func:`metrics_row` turns row b into its dict.
    Streams over the records in blocks of time steps.
    """
    with np.errstate(all='ignore'):  # a failed run's records are NaN; its metrics are not used
        return _batch_metrics(t, q, v_a, disturbances, voltage_limits, v_applied, settling_windows)


def _batch_metrics(t, q, v_a, disturbances, voltage_limits, v_applied, settling_windows):
    t = np.asarray(t, dtype=float).ravel()
    q = np.asarray(q, dtype=float)
    v_a = np.asarray(v_a, dtype=float)
    v = v_a if v_applied is None else np.asarray(v_applied, dtype=float)
    K, B, N = q.shape
    Na = v_a.shape[2]
    if K == 0:
        raise ValueError('no samples')
    windows = list(settling_windows) if settling_windows is not None else [None] * B
    qbuf = np.empty((min(K, _BLOCK), B, N))
    vbuf = np.empty((min(K, _BLOCK), B, Na))
    peak = _abs_max_over_time(q, qbuf)
    out = {'q_peak': peak, 'q_rms': np.sqrt(_mean_sq_over_time(q)),
           'v_peak': _abs_max_over_time(v, vbuf), 'v_rms': np.sqrt(_mean_sq_over_time(v)),
           'v_command_peak': _abs_max_over_time(v_a, vbuf)}
    if v_applied is None:
        out['amplifier_limit_fraction'] = np.full((B, Na), np.nan)
    else:
        # np.mean of booleans adds ones: an exact count, then one division
        out['amplifier_limit_fraction'] = _count_over_time(
            v, lambda k0, k1: v[k0:k1] != v_a[k0:k1]) / K
    vfrac = np.zeros((B, Na))
    lim = [(b, w) for b, w in enumerate(voltage_limits) if w is not None]
    if lim:
        idx = np.array([b for b, _ in lim])
        thr = np.array([w * (1.0 - 1e-9) for _, w in lim])[None, :, None]
        count = np.zeros((len(idx), Na), dtype=np.int64)
        for k0 in range(0, K, _BLOCK):
            count += (np.abs(v_a[k0:k0 + _BLOCK, idx]) >= thr).sum(axis=0)
        vfrac[idx] = count / K
    out['voltage_limit_fraction'] = vfrac
    # Which runs need a settling time (transients) or a steady-state amplitude (persistent).
    Tk = t[1] - t[0] if K > 1 else 0.0
    k_after = np.full(B, K, dtype=np.int64)   # settling: first sample with t >= end_time - tol
    end = np.zeros(B)
    k_window = np.full(B, K, dtype=np.int64)  # steady state: first sample of the last n periods
    transient = np.zeros(B, dtype=bool)
    for b, d in enumerate(disturbances):
        if d.get('period') is not None and d.get('end_time') is None:
            period, start = d.get('period'), d.get('start', 0.0) or 0.0
            span = t[-1] + Tk - max(start, t[0])
            n = min(STEADY_STATE_PERIODS, int(math.floor(span / period + 1e-9)))
            if n >= 1:
                k_window[b] = np.searchsorted(t, t[-1] + Tk - n * period - _TIME_TOL, side='left')
        else:
            e = d.get('end_time', 0.0)
            if e is not None and t[-1] >= e - _TIME_TOL:
                transient[b] = True
                end[b] = e
                k_after[b] = np.searchsorted(t, e - _TIME_TOL, side='left')
    steady_on = k_window < K
    # One backward pass: the last sample outside the band after the end, and the window max.
    thr = SETTLING_BAND * peak
    found = np.zeros((B, N), dtype=bool)
    last = np.zeros((B, N), dtype=np.int64)
    wmax = np.zeros((B, N))
    settling = transient & (k_after < K)
    if settling.any() or steady_on.any():
        lo = min(int(k_after[settling].min()) if settling.any() else K,
                 int(k_window[steady_on].min()) if steady_on.any() else K)
        for k1 in range(K, lo, -_BLOCK):
            k0 = max(lo, k1 - _BLOCK)
            m = k1 - k0
            a = np.abs(q[k0:k1], out=qbuf[:m])
            rows = np.arange(k0, k1)[:, None]
            if settling.any():
                o = (a > thr[None]) & (rows >= k_after[None, :])[:, :, None]
                anyo = o.any(axis=0)
                idx = k1 - 1 - np.argmax(o[::-1], axis=0)
                new = anyo & ~found
                last[new] = idx[new]
                found |= anyo
            if steady_on.any():
                inw = (rows >= k_window[None, :])[:, :, None]
                wmax = np.maximum(wmax, np.where(inw, a, 0.0).max(axis=0))
    settle = np.full((B, N), np.nan)
    steady = np.full((B, N), np.nan)
    for b in np.flatnonzero(transient):
        window = windows[b]
        for i in range(N):
            if peak[b, i] == 0.0:
                settle[b, i] = 0.0
                continue
            lst = int(last[b, i]) if found[b, i] else None
            since = end[b] if lst is None else float(t[lst])
            if window is None:
                ok = lst is None or lst < K - 1
            else:
                ok = float(t[-1]) + Tk - since >= window - _TIME_TOL
            if ok:
                settle[b, i] = 0.0 if lst is None else round(max(0.0, float(t[lst] - end[b])), 9)
    steady[steady_on] = wmax[steady_on]
    out['settling_time_s'] = settle
    out['steady_state_amplitude'] = steady
    return out


def metrics_row(m: Mapping[str, np.ndarray], r: int) -> dict:
    """Row r of batch_metrics' arrays as compute_metrics' dict (lists, None where undefined)."""
    row = {}
    for name in METRIC_NAMES:
        vals = m[name][r].tolist()
        if name in _NONE_ABLE or name == 'amplifier_limit_fraction':
            row[name] = [None if math.isnan(x) else float(x) for x in vals]
        else:
            row[name] = [float(x) for x in vals]
    return row

"""In-process reference simulation of the closed loop (pure numpy/scipy, no ROS import).

The one loop semantics (docs/architecture.md; the ROS graph reproduces it in
lockstep mode). T = 1/rate, K = round(duration * rate) samples, k = 0 .. K-1,
t_k = sample_time_ns(k, rate) * 1e-9 with sample_time_ns(k, rate) =
round(k * 1e9 / rate), an integer number of nanoseconds:

    x(0) = 0                                   (beam at rest, x = [q; qdot], plant coordinates)
    at sample k:
      1. the plant outputs v_s(k) = (1 + eps_s) alpha q(k) + noise(k) and its modal state
      2. the disturbance value h(k) = h(t_k) is known
      3. the controller computes v_a(k) = controller.step(v_s(k)) from v_s(0..k) only
      4. the amplifier applies v_app(k) = clip(v_a(k)) (slew rate, then voltage limit)
      5. x(k+1) = Ad x(k) + Bd [(1 + eps_a) v_app(k); h(k)]  (exact zero-order hold:
         v_app(k), h(k) held constant over [t_k, t_{k+1}); (Ad, Bd) = plant.discretize(T))

Recorded per sample k: t_k, q(k), qdot(k), v_s(k), v_a(k) (the command),
v_app(k) (the voltage applied), h(k) and the controller's diagnostics of step
k. The state after the last step, x(K), is kept as ``x_final``. The
controller is reset before the run.

The plant's input and output stages (:data:`PLANT_IO_PARAMS`) are part of the
plant: the amplifier between the controller's command and the patches
(voltage limit, optional slew-rate limit), relative gain errors of actuators
and sensors, and white sensor noise with a seed. The default voltage limit,
100 V, is the safe bipolar drive of a 0.35 mm PZT-5A patch (docs/model.md);
the paper's 1 N and 0.5 N runs never reach it. Every other default leaves the
numbers of an ideal plant bit-identical (1 + 0 = 1 exactly).
"""
from __future__ import annotations

import math
import numbers
import time
from dataclasses import dataclass, field

import numpy as np

from .metrics import compute_metrics, settling_window
from .params import ConfigError, ParamSpec, resolve, spec_table
from .topics import DIAGNOSTIC_ROWS

PLANT_IO_PARAMS = spec_table([
    ParamSpec('amplifier.voltage_limit', 100.0, 'double',
              'Amplifier output limit: the applied voltage is clipped to +-voltage_limit (100 V: safe '
              'bipolar drive of a 0.35 mm PZT-5A patch)', 'V', low=0.0, low_open=True),
    ParamSpec('amplifier.slew_rate', 0.0, 'double',
              'Amplifier slew-rate limit |v_app(k) - v_app(k-1)| <= slew_rate T (0 = unlimited)',
              'V/s', low=0.0),
    ParamSpec('actuator.gain_error', [0.0], 'double_array',
              'Relative actuator gain error eps_a: the beam is driven by (1 + eps_a) v_app '
              '(1 value for every actuator or one per actuator)', '', low=-1.0, low_open=True,
              min_len=1),
    ParamSpec('sensor.gain_error', [0.0], 'double_array',
              'Relative sensor gain error eps_s: v_s = (1 + eps_s) alpha q + noise '
              '(1 value for every sensor or one per sensor)', '', low=-1.0, low_open=True,
              min_len=1),
    ParamSpec('sensor.noise_std', 0.0, 'double',
              'Standard deviation of white Gaussian noise on every sensor sample', 'V', low=0.0),
    ParamSpec('sensor.noise_seed', 0, 'int',
              'Seed of the sensor noise, numpy.random.Generator(PCG64(seed)); sample k uses draws '
              'k Ns .. k Ns + Ns - 1', '', low=0),
    ParamSpec('safety.max_deflection', 0.05, 'double',
              'Divergence bound: the run stops (amplifier output zero) when the deflection bound '
              'sum_i max|phi_i| |q_i| exceeds this', 'm', low=0.0, low_open=True),
])


def sample_time_ns(k: int, rate: float) -> int:
    """Time of sample k in integer nanoseconds: round(k * 1e9 / rate)."""
    return int(round(k * 1e9 / rate))


@dataclass
class SimResult:
    """One run. Arrays are indexed by sample k (K rows)."""

    t: np.ndarray            # (K,) s, t_k = t_ns * 1e-9
    q: np.ndarray            # (K, N) plant modal displacement
    qdot: np.ndarray         # (K, N) plant modal velocity
    v_s: np.ndarray          # (K, N_s) sensor voltages fed to the controller
    v_a: np.ndarray          # (K, N_a) actuator voltages commanded by the controller
    h: np.ndarray            # (K,) disturbance force
    diagnostics: dict        # name -> (K, N), keys topics.DIAGNOSTIC_ROWS
    rate: float
    t_ns: np.ndarray = None  # (K,) int64 sample times in ns
    x_final: np.ndarray = None  # x(K)
    controller_type: str = ''
    disturbance: dict = field(default_factory=dict)  # Disturbance.describe()
    voltage_limit: float | None = None
    wall_time_s: float = 0.0
    v_applied: np.ndarray = None   # (K, N_a) voltages the amplifier applied over [t_k, t_{k+1})
    clip_count: np.ndarray = None  # (N_a,) samples with v_applied != v_a
    settling_window: float | None = None  # s, see metrics.settling_times

    @property
    def n_samples(self) -> int:
        return len(self.t)

    def metrics(self) -> dict:
        """metrics.compute_metrics of this run (plant modal coordinates)."""
        return compute_metrics(self.t, self.q, self.v_a, self.disturbance, self.voltage_limit,
                               v_applied=self.v_applied, settling_window=self.settling_window)


def per_channel(values, n: int, name: str) -> np.ndarray:
    """A list of 1 value (every channel) or n values, as an array of n."""
    values = list(values)
    if len(values) == 1:
        values = values * n
    if len(values) != n:
        raise ConfigError(f'parameter {name} = {values!r} is invalid; '
                          f'allowed: 1 value or one per channel ({n})')
    return np.array(values, dtype=float)


class PlantIO:
    """The numbers of the plant's input and output stages (PLANT_IO_PARAMS) for a
    plant with ``n_actuators`` and ``n_sensors`` at sample period T: one definition
    for DiscretePlant and the batched engine (batch.py)."""

    def __init__(self, io_params, n_actuators: int, n_sensors: int, T: float, source: str = ''):
        p = resolve(PLANT_IO_PARAMS, io_params, source=source, strict=False)
        self.params = p
        self.voltage_limit = float(p['amplifier.voltage_limit'])
        self.slew_step = float(p['amplifier.slew_rate']) * T
        self.actuator_gain = 1.0 + per_channel(p['actuator.gain_error'], n_actuators, 'actuator.gain_error')
        self.sensor_gain = 1.0 + per_channel(p['sensor.gain_error'], n_sensors, 'sensor.gain_error')
        self.noise_std = float(p['sensor.noise_std'])
        self.noise_seed = int(p['sensor.noise_seed'])
        self.max_deflection = float(p['safety.max_deflection'])


def mode_shape_maxima(model) -> np.ndarray:
    """max_x |phi_i(x)| per mode, on a grid fine enough for 40 modes."""
    xs = np.linspace(0.0, model.length, 2001)
    return np.abs(model.mode_shape(xs)).max(axis=1)


class DiscretePlant:
    """The plant's side of the loop, shared by simulate() and plant_node so both
    compute bit-identical states: x = [q; qdot], exact ZOH step, the amplifier
    and the sensor stage of PLANT_IO_PARAMS (module docstring)."""

    def __init__(self, model, rate: float, io_params=None, source: str = ''):
        self.model = model
        self.N, self.Na, self.Ns = model.n_modes, model.n_actuators, model.n_sensors
        self.T = 1.0 / rate
        self.Ad, Bd = model.discretize(self.T)
        self.Bv = np.ascontiguousarray(Bd[:, :self.Na])
        self.bh = np.ascontiguousarray(Bd[:, self.Na])
        self.alpha = model.alpha
        io = PlantIO(io_params, self.Na, self.Ns, self.T, source)
        self.io = io.params
        self.voltage_limit = io.voltage_limit
        self.slew_step = io.slew_step
        self.actuator_gain = io.actuator_gain
        self.sensor_gain = io.sensor_gain
        self.noise_std = io.noise_std
        self.noise_seed = io.noise_seed
        self.max_deflection = io.max_deflection
        self.phi_max = mode_shape_maxima(model)
        self.reset()

    def reset(self) -> None:
        """Beam at rest, amplifier at 0 V, the noise sequence from its start."""
        self.x = np.zeros(2 * self.N)
        self.k = 0
        self.v_prev = np.zeros(self.Na)
        self.clip_count = np.zeros(self.Na, dtype=np.int64)
        self._rng = (np.random.Generator(np.random.PCG64(self.noise_seed))
                     if self.noise_std > 0 else None)
        self._noise_k = -1
        self._noise = None

    def _noise_now(self) -> np.ndarray:
        """std z(k), drawn once for sample k (z(k) = draws k Ns .. k Ns + Ns - 1)."""
        if self._noise_k != self.k:
            self._noise = self.noise_std * self._rng.standard_normal(self.Ns)
            self._noise_k = self.k
        return self._noise

    def sensor_voltages(self) -> np.ndarray:
        """v_s(k) = (1 + eps_s) alpha q(k) + noise(k)."""
        y = self.sensor_gain * (self.alpha @ self.x[:self.N])
        if self._rng is not None:
            y = y + self._noise_now()
        return y

    def amplify(self, v_cmd) -> np.ndarray:
        """The voltage the amplifier applies for the command v_cmd (slew rate, then limit)."""
        v = v_cmd
        if self.slew_step > 0:
            v = np.minimum(np.maximum(v, self.v_prev - self.slew_step), self.v_prev + self.slew_step)
        return np.minimum(np.maximum(v, -self.voltage_limit), self.voltage_limit)

    def advance(self, v_cmd, h: float) -> np.ndarray:
        """Apply v_cmd(k) through the amplifier, step x(k) -> x(k+1); returns v_app(k)."""
        v_cmd = np.asarray(v_cmd, dtype=float)
        if v_cmd.shape != (self.Na,):
            raise ValueError(f'actuator vector has shape {v_cmd.shape}, expected ({self.Na},)')
        v_app = self.amplify(v_cmd)
        self.clip_count += v_app != v_cmd
        self.x = self.Ad @ self.x + self.Bv @ (self.actuator_gain * v_app) + self.bh * h
        self.v_prev = v_app
        if self._rng is not None and self._noise_k != self.k:
            self._noise_now()  # sample k's draws are used even when nobody read v_s(k)
        self.k += 1
        return v_app

    def deflection_bound(self) -> float:
        """An upper bound of max_x |w(x)|: sum_i max|phi_i| |q_i| (m)."""
        return float(self.phi_max @ np.abs(self.x[:self.N]))

    def diverged(self) -> str | None:
        """Why the state has left physically meaningful values, or None."""
        bound = self.deflection_bound()
        if not math.isfinite(bound):
            return 'the modal state is not finite'
        if bound > self.max_deflection:
            return (f'the deflection bound {bound:.4g} m exceeds safety.max_deflection = '
                    f'{self.max_deflection:g} m')
        return None


def _check_positive(name: str, value) -> float:
    ok = (isinstance(value, numbers.Real) and not isinstance(value, bool)
          and math.isfinite(value) and value > 0)
    if not ok:
        raise ConfigError(f'{name} = {value!r} is invalid; allowed: a number > 0')
    return float(value)


def check_structure(plant, controller) -> None:
    """The controller reads every sensor and drives every actuator of the plant: the same
    numbers of patches in both models (ConfigError otherwise)."""
    if controller.n_sensors != plant.n_sensors or controller.n_actuators != plant.n_actuators:
        raise ConfigError(f'the controller model has {controller.n_sensors} sensor(s) and '
                          f'{controller.n_actuators} actuator(s), the plant {plant.n_sensors} and '
                          f'{plant.n_actuators}; allowed: the same patches in both models '
                          '(piezo.centers, piezo.roles)')


def simulate(plant, controller, disturbance, rate: float, duration: float,
             events: dict | None = None, plant_io: dict | None = None,
             disturbance_events: dict | None = None) -> SimResult:
    """Run the closed loop (module docstring) for round(duration * rate) samples.

    ``plant`` is the plant's BeamModel, ``plant_io`` its PLANT_IO_PARAMS (the
    plant_node view carries them). ``events`` maps a sample index k to
    parameter changes applied with ``controller.set_params`` just before
    sample k (a mid-run switch, as the parameter service does it on a running
    controller_node); ``disturbance_events`` maps k to the disturbance that
    gives h(t_j) from sample k on (a changed force, as disturbance_node
    applies it). A state that leaves the safety bound or stops being
    finite raises ConfigError naming the sample, as plant_node ends such a run.
    """
    rate = _check_positive('rate', rate)
    duration = _check_positive('duration', duration)
    K = int(round(duration * rate))
    if K < 1:
        raise ConfigError(f'duration = {duration!r} is invalid at rate {rate:g} Hz; '
                          f'allowed: at least one sample (>= {0.5 / rate:g} s)')
    T = 1.0 / rate
    if abs(controller.sample_period - T) > 1e-12 * T:
        raise ConfigError(f'rate = {rate:g} Hz does not match the controller sample period '
                          f'{controller.sample_period!r} s; allowed: rate = 1 / sample period')
    N, Na, Ns = plant.n_modes, plant.n_actuators, plant.n_sensors
    check_structure(plant, controller)
    stepper = DiscretePlant(plant, rate, plant_io, source='plant_node')
    events = dict(events or {})
    t_ns = np.array([sample_time_ns(k, rate) for k in range(K)], dtype=np.int64)
    t = t_ns * 1e-9
    forces = dict(disturbance_events or {})
    h = np.empty(K)
    force = disturbance
    for k in range(K):
        force = forces.get(k, force)
        h[k] = force.value(float(t[k]))
    X = np.empty((K, 2 * N))
    VS = np.empty((K, Ns))
    VA = np.empty((K, Na))
    VP = np.empty((K, Na))
    D = np.empty((K, len(DIAGNOSTIC_ROWS), controller.n_modes))
    controller.reset()
    step = controller.step
    t0 = time.perf_counter()
    for k in range(K):
        if k in events:
            controller.set_params(events[k])
        X[k] = stepper.x
        v_s = stepper.sensor_voltages()
        VS[k] = v_s
        try:
            v_a = step(v_s)
        except ValueError as exc:  # non-finite state or command: the loop diverged
            raise ConfigError(f'the closed loop diverged at sample {k} (t = {t[k]:g} s): {exc}') from None
        VA[k] = v_a
        D[k] = controller._diag  # replaced (not mutated) by every step, so no copy needed
        VP[k] = stepper.advance(v_a, h[k])
        why = stepper.diverged()
        if why:
            raise ConfigError(f'the closed loop diverged at sample {k + 1} (t = {(k + 1) * T:g} s): '
                              f'{why}')
    x = stepper.x
    wall = time.perf_counter() - t0
    return SimResult(
        t=t, q=X[:, :N].copy(), qdot=X[:, N:].copy(), v_s=VS, v_a=VA, h=h,
        diagnostics={name: D[:, i, :].copy() for i, name in enumerate(DIAGNOSTIC_ROWS)},
        rate=rate, t_ns=t_ns, x_final=x, controller_type=controller.controller_type,
        disturbance=disturbance.describe(), voltage_limit=controller.voltage_limit,
        wall_time_s=wall, v_applied=VP, clip_count=stepper.clip_count.copy(),
        settling_window=settling_window(plant.frequencies_hz, controller.n_modes),
    )

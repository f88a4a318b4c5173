"""In-process reference simulation of the closed loop (pure numpy/scipy, no ROS import).

The one loop semantics (docs/architecture.md; the ROS graph reproduces it in
lockstep mode). T = 1/rate, K = round(duration * rate) samples, k = 0 .. K-1,
t_k = sample_time_ns(k, rate) * 1e-9 with sample_time_ns(k, rate) =
round(k * 1e9 / rate), an integer number of nanoseconds:

    x(0) = 0                                   (beam at rest, x = [q; qdot], plant coordinates)
    at sample k:
      1. the plant outputs v_s(k) = alpha q(k) and its modal state [q(k); qdot(k)]
      2. the disturbance value h(k) = h(t_k) is known
      3. the controller computes v_a(k) = controller.step(v_s(k)) from v_s(0..k) only
      4. x(k+1) = Ad x(k) + Bd [v_a(k); h(k)]  (exact zero-order hold: v_a(k), h(k)
         held constant over [t_k, t_{k+1}); (Ad, Bd) = plant.discretize(T))

Recorded per sample k: t_k, q(k), qdot(k), v_s(k), v_a(k), h(k) and the
controller's diagnostics of step k. The state after the last step, x(K), is
kept as ``x_final``. The controller is reset before the run.
"""
from __future__ import annotations

import math
import numbers
import time
from dataclasses import dataclass, field

import numpy as np

from .metrics import compute_metrics
from .params import ConfigError
from .topics import DIAGNOSTIC_ROWS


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
    v_a: np.ndarray          # (K, N_a) actuator voltages applied over [t_k, t_{k+1})
    h: np.ndarray            # (K,) disturbance force
    diagnostics: dict        # name -> (K, N), keys topics.DIAGNOSTIC_ROWS
    rate: float
    t_ns: np.ndarray = None  # (K,) int64 sample times in ns
    x_final: np.ndarray = None  # x(K)
    controller_type: str = ''
    disturbance: dict = field(default_factory=dict)  # Disturbance.describe()
    voltage_limit: float | None = None
    wall_time_s: float = 0.0

    @property
    def n_samples(self) -> int:
        return len(self.t)

    def metrics(self) -> dict:
        """metrics.compute_metrics of this run (plant modal coordinates)."""
        return compute_metrics(self.t, self.q, self.v_a, self.disturbance, self.voltage_limit)


class DiscretePlant:
    """The plant's side of the loop, shared by simulate() and plant_node so both
    compute bit-identical states: x = [q; qdot], exact ZOH step."""

    def __init__(self, model, rate: float):
        self.model = model
        self.N, self.Na = model.n_modes, model.n_actuators
        self.Ad, Bd = model.discretize(1.0 / rate)
        self.Bv = np.ascontiguousarray(Bd[:, :self.Na])
        self.bh = np.ascontiguousarray(Bd[:, self.Na])
        self.alpha = model.alpha
        self.x = np.zeros(2 * self.N)

    def reset(self) -> None:
        self.x = np.zeros(2 * self.N)

    def sensor_voltages(self) -> np.ndarray:
        return self.alpha @ self.x[:self.N]

    def advance(self, v_a, h: float) -> None:
        """x(k+1) = Ad x(k) + Bd [v_a(k); h(k)], both held over the period."""
        self.x = self.Ad @ self.x + self.Bv @ v_a + self.bh * h


def _check_positive(name: str, value) -> float:
    ok = (isinstance(value, numbers.Real) and not isinstance(value, bool)
          and math.isfinite(value) and value > 0)
    if not ok:
        raise ConfigError(f'{name} = {value!r} is invalid; allowed: a number > 0')
    return float(value)


def simulate(plant, controller, disturbance, rate: float, duration: float,
             events: dict | None = None) -> SimResult:
    """Run the closed loop (module docstring) for round(duration * rate) samples.

    ``events`` maps a sample index k to parameter changes applied with
    ``controller.set_params`` just before sample k (a mid-run switch, as the
    parameter service does it on a running controller_node).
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
    stepper = DiscretePlant(plant, rate)
    events = dict(events or {})
    t_ns = np.array([sample_time_ns(k, rate) for k in range(K)], dtype=np.int64)
    t = t_ns * 1e-9
    h = np.array([disturbance.value(float(tk)) for tk in t])
    X = np.empty((K, 2 * N))
    VS = np.empty((K, Ns))
    VA = np.empty((K, Na))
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
        stepper.advance(v_a, h[k])
    x = stepper.x
    wall = time.perf_counter() - t0
    return SimResult(
        t=t, q=X[:, :N].copy(), qdot=X[:, N:].copy(), v_s=VS, v_a=VA, h=h,
        diagnostics={name: D[:, i, :].copy() for i, name in enumerate(DIAGNOSTIC_ROWS)},
        rate=rate, t_ns=t_ns, x_final=x, controller_type=controller.controller_type,
        disturbance=disturbance.describe(), voltage_limit=controller.voltage_limit,
        wall_time_s=wall,
    )

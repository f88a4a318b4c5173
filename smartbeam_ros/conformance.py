"""Plant conformance: does a plant executable keep the plant contract (docs/plant-contract.md)?

:func:`run_conformance` starts the executable as the plant (its own process,
started and stopped by its pid only), plays the controller and the
disturbance itself from rclpy nodes named as the plant expects its peers
(``controller_node`` and ``disturbance_node``, or the names given with ``-p
peers.controller:=...`` / ``-p peers.disturbance:=...``), plus a foreign
node (``conformance_rogue``, a participant of its own) that sends plausible
input, and checks the rules one by one. Three short runs of the plant:

- **main**: MAIN_SAMPLES samples (MAIN_SAMPLES_REALTIME in real time) (``duration`` from the ``sample_rate`` passed to the plant,
  else 1 kHz). Every
  sample is answered (command C(k), alternating +-0.5 V, disturbance 0 N),
  and some samples are probes: in lockstep the genuine answer for k is
  withheld for PROBE_WAIT_S while one bad message is offered in its place
  (only one input of the two; a duplicate; another run's; a foreign
  publisher's; NaN, Inf, a wrong length, no tag) and the plant must not
  step on it, then step exactly once on the genuine one; in real time the
  bad message goes out before and after the genuine one, and the applied
  voltage must never show it (bad values are distinct from every genuine
  one, so each is recognised where it shows). Real time also withholds
  the commands for LATE_GAP samples and then sends the first of them: a
  command that old must not be applied.
- **emergency stop**: a long run, stopped through the service
  ``/beam/emergency_stop`` (lifecycle_msgs/srv/ChangeState) at sample
  STOP_AT: the run must end as ``stopped``, amplifier output zero.
- **SIGINT**: a long run, SIGINT at sample STOP_AT: exit 0 with a final
  ``stopped`` status.

Every check ends as passed or failed with a one-line reason; a check that
could not be evaluated (the plant never started, stalled, ...) fails,
saying why. Layering: above ``nodes`` (it plays their part from outside);
it uses rclpy, ``msgs``, ``qos``, ``topics``, ``simulation.sample_time_ns``
and ``locations``, never ``nodes``, ``experiment``, ``study`` or ``cli``.
"""
from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field

from . import topics
from .params import ConfigError

MAIN_SAMPLES = 300           # the main run (its duration: at the sample_rate given, else 1 kHz)
MAIN_SAMPLES_REALTIME = 2000  # real time: the rogue must match the plant while the run lasts
                              # (a plant up in under 2 s ran 300 samples before discovery had)
DEFAULT_RATE = 1000.0        # plant_node's sample_rate
LONG_DURATION_S = 60.0       # the runs that are stopped early
STOP_AT = 30                 # the sample at which they are stopped
PROBE_WAIT_S = 0.25          # lockstep: how long the plant must not step on a bad message
START_WAIT_S = 45.0          # for 'running' after the plant process started
STEP_WAIT_S = 10.0           # lockstep: for the next sample once both inputs went out
END_WAIT_S = 15.0            # for the final status / the exit after the last sample
SERVICE_PERIOD_S = 0.01      # the executor (status, stops, the service client) this often
EXIT_WAIT_S = 10.0           # for the process to exit after its final status or SIGINT
RT_LEAD = 20                 # real time: h(k) is sent this many samples ahead
EARLY_MS = 1.0               # real time: a sample published this much before its time is early
LATE_GAP = 30                # real time: commands withheld this many samples, then the oldest sent
TAG_DIM = 'the last layout dimension labelled "k=<sample> run=<run id>", size 1, stride 1'

# Genuine inputs: command C(k) per actuator, alternating in sign so that a command applied one
# sample late shows; h = 0. Bad messages carry values no genuine message carries.
H_GENUINE = 0.0
BAD = {'duplicate': 2.0, 'other run': 2.5, 'foreign': 3.0, 'wrong length': 3.5, 'no tag': 4.0,
       'late': 4.5, 'NaN': math.nan, 'Inf': math.inf}
BAD_H = {'duplicate': 1.0, 'other run': 1.5, 'foreign': 2.0, 'wrong length': 2.5, 'no tag': 3.0,
         'NaN': math.nan, 'Inf': math.inf}
ENDED = ('done', 'failed', 'stopped')
ROGUE_NAME = 'conformance_rogue'
ESTOP_REASON = 'smartbeam conformance: emergency stop check'
ALLOWED_RUN = re.compile(r'^[0-9A-Za-z_-]+$')
STATUS_RUNNING_FIELDS = ('state', 'run', 'mode', 'rate', 't0_wall_ns', 'n_steps')
STATUS_FINAL_FIELDS = ('state', 'run', 'steps', 'n_steps', 'final_state')
REALTIME_FIELDS = ('deadline_misses', 'deadline_miss_fraction', 'commands_received',
                   'commands_late', 'max_command_age', 'disturbance_missing')

CHECKS = {
    'running_status': "announces 'running' on /beam/plant_status with run, mode, rate, t0_wall_ns, "
                      'n_steps',
    'qos': 'publishes its data topics reliable, its status reliable and transient local (latched)',
    'sample_tags': 'tags every sample of sensor_voltage, modal_state, applied_voltage with '
                   'consecutive k (0, 1, 2, ... once each) and the one run id of its status',
    'layouts': 'labels the layouts of sensor_voltage, modal_state, applied_voltage as the topic '
               'contract says',
    'clock': 'lockstep: publishes /clock with t_k for every sample k',
    'lockstep_stepping': 'lockstep: never steps without both inputs for k, steps exactly once '
                         'when both arrived',
    'realtime_ticks': 'real time: publishes sample k at t0_wall_ns + k/rate on its clock, never '
                      'early, at the rate',
    'applied_voltage': 'reports on /beam/applied_voltage the command it applied for sample k',
    'duplicate_and_other_run': "does not apply a duplicate input or another run's input",
    'foreign_publisher': "does not apply a plausible input from a publisher that is not its peer",
    'malformed_input': 'does not apply input with NaN, Inf, the wrong length or no sample tag',
    'late_command': 'real time: does not apply a command older than max_command_age samples',
    'final_status': 'ends the run with a final status (done, steps, n_steps, final_state; in real '
                    'time the realtime statistics)',
    'exit_after_run': 'exits with 0 after a run that is done',
    'emergency_stop': "the service /beam/emergency_stop ends the run as 'stopped' with zero "
                      'amplifier output, and the stop is published on /beam/emergency_stop',
    'sigint': "SIGINT ends the run with a final 'stopped' status and exit 0",
}
LOCKSTEP_CHECKS = tuple(c for c in CHECKS if c not in ('realtime_ticks', 'late_command'))
REALTIME_CHECKS = tuple(c for c in CHECKS if c not in ('clock', 'lockstep_stepping'))


@dataclass
class Check:
    name: str
    passed: bool
    reason: str

    def to_dict(self) -> dict:
        return {'name': self.name, 'passed': self.passed, 'reason': self.reason}


@dataclass
class Report:
    plant: str
    mode: str
    domain_id: int
    checks: list[Check] = field(default_factory=list)
    sessions: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c.passed for c in self.checks)

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def to_dict(self) -> dict:
        return {'plant': self.plant, 'mode': self.mode, 'domain_id': self.domain_id,
                'passed': self.passed, 'failed': [c.name for c in self.failed],
                'checks': [c.to_dict() for c in self.checks], 'sessions': self.sessions}


# ------------------------------------------------------------------ input
def resolve_plant(exe: str) -> str:
    """The plant's executable: a path, or an installed name (as ``ros2 run smartbeam_ros`` finds
    it, then PATH); ConfigError (one line) when there is none."""
    from .locations import find_executable
    if os.sep in exe or exe.startswith('.'):
        if not os.path.isfile(exe):
            raise ConfigError(f'--plant {exe}: no such file')
        if not os.access(exe, os.X_OK):
            raise ConfigError(f'--plant {exe}: not executable (chmod +x, or a wrapper script)')
        return os.path.abspath(exe)
    try:
        return find_executable(exe)
    except ConfigError:
        raise ConfigError(f'--plant {exe}: not found (neither an executable of smartbeam_ros nor '
                          'on PATH)') from None


def overrides(ros_args) -> dict[str, str]:
    """{name: value} of the ``-p name:=value`` overrides in the arguments passed to the plant
    (``-p node:name:=value`` too; parameter files are not read)."""
    out = {}
    args = list(ros_args)
    for i, a in enumerate(args[:-1]):
        if a in ('-p', '--param'):
            name, _, value = args[i + 1].partition(':=')
            name = name.rpartition(':')[2] if ':' in name and not name.startswith('/') else name
            if value.strip():
                out[name.strip()] = value.strip().strip('\'"')
    return out


def peer_names(ros_args) -> tuple[str, str]:
    """(controller, disturbance): the node names the plant expects, from ``-p peers.*:=`` in the
    arguments passed to it, else the defaults."""
    given = overrides(ros_args)
    return (given.get('peers.controller', 'controller_node'),
            given.get('peers.disturbance', 'disturbance_node'))


def main_duration(ros_args, mode: str = 'lockstep') -> float:
    """The main run's duration: MAIN_SAMPLES (MAIN_SAMPLES_REALTIME in real time) at the
    ``sample_rate`` passed to the plant, else at plant_node's default 1 kHz."""
    samples = MAIN_SAMPLES if mode == 'lockstep' else MAIN_SAMPLES_REALTIME
    try:
        rate = float(overrides(ros_args).get('sample_rate', DEFAULT_RATE))
    except ValueError:
        rate = DEFAULT_RATE
    return samples / rate if rate > 0 else samples / DEFAULT_RATE


def _split_name(full: str) -> tuple[str, str]:
    full = full.strip('/')
    ns, _, name = full.rpartition('/')
    return name, '/' + ns if ns else ''


# ------------------------------------------------------------------ what a run showed
@dataclass
class Sample:
    k: int | None
    run: str | None
    data: tuple
    dims: list
    recv_ns: int
    src_ns: int = 0


class Session:
    """What one run of the plant showed, and what was sent to it."""

    def __init__(self, name: str, mode: str, duration: float):
        self.name, self.mode, self.duration = name, mode, duration
        self.streams: dict[str, list[Sample]] = {t: [] for t in topics.PLANT_STREAMS}
        self.sensor_at: dict[int, int] = {}       # k -> receive time (ns, first message)
        self.clock: list[int] = []
        self.statuses: list[dict] = []
        self.stops: list[dict] = []
        self.sent: dict[int, int] = {}            # lockstep: k -> time the last input for k went out
        self.commands: dict[int, tuple] = {}      # k -> the genuine command sent for k
        self.bad_sent: list[tuple] = []           # (check, topic, kind, k)
        self.violations: dict[str, list[str]] = {}
        self.notes: dict[str, list[str]] = {}
        self.aborted: str | None = None
        self.proc = None
        self.log_path = ''
        self.exit_code: int | None = None
        self.exit_after_final_s: float | None = None
        self.final_at: float | None = None        # monotonic: the final status arrived
        self.exited_at: float | None = None       # monotonic: the process exited
        self.latched_seen: bool | None = None
        self.qos: dict = {}
        self.n_act: int | None = None
        self.h_sent_upto = -1
        self.answered: set[int] = set()
        self.exited_on_signal: bool | None = None

    # ---------------------------------------------------------- derived
    @property
    def running(self) -> dict | None:
        return next((s for s in self.statuses if s.get('state') == 'running'), None)

    @property
    def final(self) -> dict | None:
        ended = [s for s in self.statuses if s.get('state') in ENDED]
        return ended[-1] if ended else None

    @property
    def run(self) -> str:
        r = self.running
        return str(r.get('run', '')) if r else ''

    @property
    def rate(self) -> float:
        try:
            return float((self.running or {}).get('rate') or 0.0)
        except (TypeError, ValueError):
            return 0.0

    @property
    def n_steps(self) -> int | None:
        n = (self.running or {}).get('n_steps')
        return int(n) if isinstance(n, (int, float)) and not isinstance(n, bool) else None

    def violate(self, check: str, text: str) -> None:
        self.violations.setdefault(check, []).append(text)

    def note(self, check: str, text: str) -> None:
        self.notes.setdefault(check, []).append(text)

    def log_tail(self, n: int = 3) -> str:
        try:
            with open(self.log_path, encoding='utf-8', errors='replace') as f:
                lines = [l.strip() for l in f.read().strip().splitlines() if l.strip()]
        except OSError:
            return ''
        return ' | '.join(lines[-n:])[:400]

    def summary(self) -> dict:
        final = self.final or {}
        out = {'run': self.run or None, 'exit_code': self.exit_code,
               'samples': len(self.streams[topics.SENSOR]),
               'final': {k: final.get(k) for k in ('state', 'steps', 'n_steps', 'reason')
                         if k in final} or None}
        if self.aborted:
            out['aborted'] = self.aborted
        if self.notes:
            out['notes'] = {name: list(texts) for name, texts in self.notes.items()}
        if self.mode == 'realtime' and isinstance(final.get('realtime'), dict):
            out['realtime'] = final['realtime']
        if isinstance(final.get('inputs'), dict):
            out['inputs'] = final['inputs']
        return out


def command(k: int, n: int) -> tuple:
    """The genuine command of sample k: (0.5 + 0.1 i) V with the sign of (-1)^k."""
    sign = 1.0 if k % 2 == 0 else -1.0
    return tuple(sign * (0.5 + 0.1 * i) for i in range(n))


def _close(a, b, tol: float = None) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        t = tol if tol is not None else 0.05 + 0.05 * abs(y)
        if not (math.isfinite(x) and abs(x - y) <= t):
            return False
    return True


# ------------------------------------------------------------------ the ROS side
class Players:
    """The controller, the disturbance and the rogue, each an rclpy node of this process."""

    def __init__(self, domain_id: int, mode: str, controller: str, disturbance: str):
        import rclpy
        from lifecycle_msgs.srv import ChangeState
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64MultiArray, String
        from .qos import data_qos, latched_qos

        self.mode = mode
        self.lockstep = mode == 'lockstep'
        self._rclpy = rclpy
        self._String = String
        self._latched = latched_qos
        qos = data_qos(0) if self.lockstep else data_qos(10_000)
        self.ctx = rclpy.Context()
        rclpy.init(args=[], context=self.ctx, domain_id=domain_id)
        self.rogue_ctx = rclpy.Context()
        rclpy.init(args=[], context=self.rogue_ctx, domain_id=domain_id)
        opts = dict(start_parameter_services=False, enable_rosout=False)
        name, ns = _split_name(controller)
        self.ctrl = rclpy.create_node(name, namespace=ns or None, context=self.ctx, **opts)
        name, ns = _split_name(disturbance)
        self.dist = rclpy.create_node(name, namespace=ns or None, context=self.ctx, **opts)
        self.rogue = rclpy.create_node(ROGUE_NAME, context=self.rogue_ctx, **opts)
        self.session: Session | None = None
        self.act_pub = self.ctrl.create_publisher(Float64MultiArray, topics.ACTUATOR, qos)
        self.dist_pub = self.dist.create_publisher(Float64MultiArray, topics.DISTURBANCE, qos)
        self.rogue_act = self.rogue.create_publisher(Float64MultiArray, topics.ACTUATOR, qos)
        self.rogue_dist = self.rogue.create_publisher(Float64MultiArray, topics.DISTURBANCE, qos)
        self.hot = [self.ctrl.create_subscription(Float64MultiArray, topic, self._stream_cb(topic), qos)
                    for topic in topics.PLANT_STREAMS]
        self._next_service = 0.0
        self.ctrl.create_subscription(String, topics.PLANT_STATUS, self._on_status, latched_qos())
        self.ctrl.create_subscription(String, topics.EMERGENCY_STOP, self._on_stop, latched_qos())
        if self.lockstep:
            self.hot.append(self.dist.create_subscription(Clock, topics.CLOCK, self._on_clock, qos))
        self.estop = self.ctrl.create_client(ChangeState, topics.EMERGENCY_STOP)
        self._ChangeState = ChangeState
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.ctrl)
        self.executor.add_node(self.dist)
        self.on_sensor = None     # real time: answers from the callback
        self.on_running = None

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001 - best effort at the end
            pass
        for node in (self.ctrl, self.dist, self.rogue):
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        self.ctx.try_shutdown()
        self.rogue_ctx.try_shutdown()

    # ---------------------------------------------------------- spinning
    def spin_once(self, timeout: float) -> None:
        """The plant's streams straight from a wait set, every message ready at once (rclpy's
        executor takes one per call and falls behind a 1 kHz plant, as nodes.common.FastSpinner
        explains); the status, the stops and the service client through the executor every
        SERVICE_PERIOD_S."""
        from contextlib import ExitStack
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        ctx = self.ctx
        if not ctx.ok():
            return
        with ExitStack() as held:
            held.enter_context(ctx.handle)
            handles = [sub.handle for sub in self.hot]
            for h in handles:
                held.enter_context(h)
            ws = _rclpy.WaitSet(len(handles), 0, 0, 0, 0, 0, ctx.handle)
            ws.clear_entities()
            for h in handles:
                ws.add_subscription(h)
            ws.wait(int(max(timeout, 0.0) * 1e9))
            ready = ws.get_ready_entities('subscription')
            for sub, h in zip(self.hot, handles):
                if h.pointer not in ready:
                    continue
                while True:
                    taken = h.take_message(sub.msg_type, sub.raw)
                    if taken is None:
                        break
                    sub.callback(taken[0], taken[1])
        now = time.monotonic()
        if now >= self._next_service:
            self._next_service = now + SERVICE_PERIOD_S
            self.executor.spin_once(timeout_sec=0.0)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.spin_once(min(left, SERVICE_PERIOD_S))

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not cond():
            left = end - time.monotonic()
            if left <= 0:
                return bool(cond())
            self.spin_once(min(left, SERVICE_PERIOD_S))
        return True

    # ---------------------------------------------------------- callbacks
    def _stream_cb(self, topic):
        from .msgs import array_dims

        def cb(msg, info):
            s = self.session
            if s is None:
                return
            dims = array_dims(msg)
            data, tag = topics.split_tag(dims)
            recv = int(info.get('received_timestamp') or 0) or time.time_ns()
            k, run = tag if tag is not None else (None, None)
            stream = s.streams[topic]
            sample = Sample(k, run, tuple(float(v) for v in msg.data), dims, recv,
                            int(info.get('source_timestamp') or 0))
            stream.append(sample)
            if topic == topics.SENSOR:
                # untagged samples are numbered in arrival order, so the run can go on
                idx = k if k is not None else len(stream) - 1
                s.sensor_at.setdefault(idx, recv)
                if self.on_sensor is not None:
                    self.on_sensor(s, idx, sample)
        return cb

    def _on_clock(self, msg, info):
        if self.session is not None:
            self.session.clock.append(msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def _on_status(self, msg):
        import json
        s = self.session
        if s is None:
            return
        try:
            body = json.loads(msg.data)
        except ValueError:
            s.note('running_status', f'a status that is not JSON: {msg.data[:60]!r}')
            return
        if not isinstance(body, dict):
            return
        s.statuses.append(body)
        if body.get('state') in ENDED and s.final_at is None:
            s.final_at = time.monotonic()
        if body.get('state') == 'running' and self.on_running is not None:
            self.on_running(s)

    def _on_stop(self, msg):
        from .topics import parse_stop
        if self.session is not None:
            body = parse_stop(msg.data)
            if body is not None:
                self.session.stops.append(body)

    # ---------------------------------------------------------- sending
    def array(self, values, topic: str, k: int | None, run: str | None, width: int | None = None):
        from .msgs import make_array
        n = len(values) if width is None else width
        label = topics.layout(topic, n_actuators=n)[0][0]
        dims = [(label, len(values), len(values))]
        if k is not None:
            dims.append((topics.sample_label(k, run or ''), 1, 1))
        return make_array(list(values), dims)

    def send_command(self, s: Session, k: int) -> None:
        c = command(k, s.n_act)
        s.commands[k] = c
        self.act_pub.publish(self.array(c, topics.ACTUATOR, k, s.run))

    def send_h(self, s: Session, k: int) -> None:
        self.dist_pub.publish(self.array([H_GENUINE], topics.DISTURBANCE, k, s.run))

    def bad_message(self, s: Session, topic: str, kind: str, k: int):
        """(publisher, message) of a bad input of ``kind`` for sample k."""
        act = topic == topics.ACTUATOR
        n = s.n_act if act else 1
        value = (BAD if act else BAD_H)[kind]
        pub = (self.act_pub if act else self.dist_pub)
        if kind == 'foreign':
            pub = self.rogue_act if act else self.rogue_dist
        run, tag_k = s.run, k
        if kind == 'duplicate':
            tag_k = k - 1
        elif kind == 'other run':
            run = 'x' + s.run[:6] + 'other'
        values = [value] * (n + 1 if kind == 'wrong length' else n)
        if kind in ('NaN', 'Inf'):
            values = [value] + [0.0] * (n - 1)
        msg = self.array(values, topic, None if kind == 'no tag' else tag_k, run)
        return pub, msg

    def rogue_matched(self, timeout: float = 5.0) -> bool:
        return self.spin_until(lambda: self.rogue_act.get_subscription_count() >= 1
                               and self.rogue_dist.get_subscription_count() >= 1, timeout)

    def call_estop(self, label: str, timeout: float = 5.0) -> tuple[bool, str]:
        if not self.spin_until(self.estop.service_is_ready, timeout):
            return False, f'no service {topics.EMERGENCY_STOP} within {timeout:g} s'
        req = self._ChangeState.Request()
        req.transition.label = label
        future = self.estop.call_async(req)
        if not self.spin_until(future.done, timeout):
            return False, f'{topics.EMERGENCY_STOP} did not answer within {timeout:g} s'
        result = future.result()
        if result is None or not result.success:
            return False, f'{topics.EMERGENCY_STOP} answered success = false'
        return True, ''

    def latched_check(self, s: Session, timeout: float = 5.0) -> bool:
        """A subscription created now still receives the 'running' status (transient local)."""
        got = []
        sub = self.ctrl.create_subscription(self._String, topics.PLANT_STATUS,
                                            lambda m: got.append(m.data), self._latched())
        try:
            return self.spin_until(lambda: bool(got), timeout)
        finally:
            self.ctrl.destroy_subscription(sub)

    def offered_qos(self) -> dict:
        """{topic: [(node, reliability, durability)]} of the plant's publishers."""
        ours = {self.ctrl.get_name(), self.dist.get_name(), self.rogue.get_name()}
        out = {}
        wanted = list(topics.PLANT_STREAMS) + [topics.PLANT_STATUS] + (
            [topics.CLOCK] if self.lockstep else [])
        for topic in wanted:
            rows = []
            for info in self.ctrl.get_publishers_info_by_topic(topic):
                if info.node_name in ours:
                    continue
                q = info.qos_profile
                rows.append((info.node_name, q.reliability.name, q.durability.name))
            out[topic] = rows
        return out


# ------------------------------------------------------------------ the plant process
def _die_with_parent() -> None:
    import ctypes
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _start_plant(exe: str, mode: str, duration: float, ros_args, domain_id: int, log_path: str):
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('PYTHONUNBUFFERED', '1')
    cmd = [exe, '--ros-args', '-p', f'mode:={mode}', '-p', f'duration:={float(duration)!r}'] + list(ros_args)
    log = open(log_path, 'w', encoding='utf-8')
    try:
        return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=_die_with_parent)
    finally:
        log.close()


def _stop_plant(proc, grace: float = EXIT_WAIT_S) -> None:
    """SIGINT, then SIGKILL after ``grace``: only this process, by its pid."""
    if proc is None or proc.poll() is not None:
        return
    try:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    except ProcessLookupError:
        pass


class Conformance:
    def __init__(self, exe: str, ros_args, mode: str, domain_id: int, n_actuators: int | None,
                 log=None):
        self.exe, self.ros_args, self.mode = exe, list(ros_args), mode
        self.domain_id, self.n_actuators = domain_id, n_actuators
        self.lockstep = mode == 'lockstep'
        self.log = log or (lambda text: None)
        self.work = tempfile.mkdtemp(prefix='smartbeam_conformance_')
        self.players: Players | None = None

    # ---------------------------------------------------------- one run of the plant
    def _session(self, name: str, duration: float, drive) -> Session:
        p = self.players
        s = Session(name, self.mode, duration)
        s.log_path = os.path.join(self.work, f'{name}.log')
        p.session = s
        self.log(f'{name}: starting the plant (mode {self.mode}, duration {duration:g} s)')
        try:
            s.proc = _start_plant(self.exe, self.mode, duration, self.ros_args, self.domain_id,
                                  s.log_path)
        except OSError as exc:
            s.aborted = f'the plant could not be started ({exc.strerror or exc})'
            return s

        def wait_exit(proc=s.proc):
            proc.wait()
            s.exited_at = time.monotonic()
        threading.Thread(target=wait_exit, daemon=True).start()
        try:
            ok = p.spin_until(lambda: s.running is not None or s.final is not None
                              or s.proc.poll() is not None, START_WAIT_S)
            if s.running is None:
                why = ('it exited with ' + str(s.proc.poll()) if s.proc.poll() is not None
                       else f'nothing within {START_WAIT_S:g} s' if not ok
                       else f"its first status was {(s.final or {}).get('state')!r}")
                tail = s.log_tail()
                s.aborted = f"no 'running' status ({why})" + (f'; plant output: {tail}' if tail else '')
                return s
            if name == 'main':
                s.latched_seen = p.latched_check(s)
                s.qos = p.offered_qos()
            drive(s)
            # the run's end: its final status, then the process exits
            p.spin_until(lambda: s.final is not None or s.exited_at is not None, END_WAIT_S)
            if s.final_at is not None:
                left = s.final_at + EXIT_WAIT_S - time.monotonic()
                p.spin_until(lambda: s.exited_at is not None, max(left, 0.5))
                if s.exited_at is not None:
                    s.exit_after_final_s = max(s.exited_at - s.final_at, 0.0)
            p.spin_for(0.1)  # the last messages in flight
        finally:
            _stop_plant(s.proc)
            s.exit_code = s.proc.returncode
            p.session = None
        return s

    def _wait_sensor(self, s: Session, k: int, timeout: float = STEP_WAIT_S) -> bool:
        return self.players.spin_until(lambda: k in s.sensor_at or s.final is not None
                                       or s.proc.poll() is not None, timeout) and k in s.sensor_at

    def _widths(self, s: Session) -> None:
        if s.n_act is None:
            first = s.streams[topics.SENSOR][0] if s.streams[topics.SENSOR] else None
            s.n_act = self.n_actuators or (len(first.data) if first and first.data else 1)

    # ---------------------------------------------------------- lockstep
    def _drive_lockstep(self, s: Session, probes: bool = True, stop=None) -> None:
        p = self.players
        schedule = self._lockstep_probes() if probes else {}
        k = 0
        while True:
            if s.n_steps is not None and k >= s.n_steps:
                return
            if not self._wait_sensor(s, k):
                if s.final is None and s.proc.poll() is None:
                    s.aborted = f'no sample {k} within {STEP_WAIT_S:g} s of the inputs for {k - 1}'
                elif s.final is None:
                    s.aborted = f'the plant exited at sample {k} without a final status'
                return
            self._widths(s)
            if stop is not None and k == STOP_AT:
                stop(s)
                return
            probe = schedule.get(k)
            if probe is None:
                p.send_h(s, k)
                s.sent[k] = time.time_ns()   # before the last input goes out: an answer can be quick
                p.send_command(s, k)
            else:
                self._lockstep_probe(s, k, *probe)
            k += 1

    @staticmethod
    def _lockstep_probes() -> dict:
        """{k: (check, topic of the bad message or None, kind)}: one probe every 5 samples."""
        a, d = topics.ACTUATOR, topics.DISTURBANCE
        probes = [('lockstep_stepping', a, 'only'), ('lockstep_stepping', d, 'only'),
                  ('duplicate_and_other_run', a, 'duplicate'), ('duplicate_and_other_run', d, 'duplicate'),
                  ('duplicate_and_other_run', a, 'other run'), ('duplicate_and_other_run', d, 'other run'),
                  ('foreign_publisher', a, 'foreign'), ('foreign_publisher', d, 'foreign')]
        for kind in ('NaN', 'Inf', 'wrong length', 'no tag'):
            probes += [('malformed_input', a, kind), ('malformed_input', d, kind)]
        return {10 + 5 * i: probe for i, probe in enumerate(probes)}

    def _lockstep_probe(self, s: Session, k: int, check: str, topic: str, kind: str) -> None:
        """Inputs for k: the genuine one of the other topic, then (for 'only' nothing, else) one
        bad message on ``topic``; the plant must not step within PROBE_WAIT_S; then the genuine
        one, and it must step (checked by the caller waiting for sample k + 1)."""
        p = self.players
        act = topic == topics.ACTUATOR
        name = 'command' if act else 'disturbance'
        if act:
            p.send_h(s, k)
        else:
            p.send_command(s, k)
        if kind == 'foreign' and not p.rogue_matched():
            s.violate(check, f"{ROGUE_NAME}'s publisher on {topic} never matched the plant's "
                             'subscription (nothing to refuse)')
        what = (f'only the other input for sample {k} (no {name})' if kind == 'only'
                else f'a {name} message ({kind}) for sample {k}')
        if kind != 'only':
            pub, msg = p.bad_message(s, topic, kind, k)
            pub.publish(msg)
            s.bad_sent.append((check, topic, kind, k))
        p.spin_for(PROBE_WAIT_S)
        if k + 1 in s.sensor_at:
            s.violate(check, f'stepped to sample {k + 1} on {what}')
        elif s.final is not None:
            s.violate(check, f"ended its run ({s.final.get('state')}) on {what}: "
                             f"{s.final.get('reason', '')}"[:200])
        s.sent[k] = time.time_ns()
        if act:
            p.send_command(s, k)
        else:
            p.send_h(s, k)

    # ---------------------------------------------------------- real time
    def _drive_realtime(self, s: Session, probes: bool = True, stop=None) -> None:
        p = self.players
        schedule = self._realtime_probes() if probes else {}
        gap = range(200, 200 + LATE_GAP) if probes else range(0)

        def on_sensor(sess, k, sample):
            if sess is not s or k in s.answered or s.final is not None:
                return
            s.answered.add(k)
            self._widths(s)
            probe = schedule.get(k)
            bad = []
            if probe is not None and probe[2] == 'foreign' and not p.rogue_matched(timeout=0.0):
                # A publisher's messages before it matches the plant's subscription are never
                # delivered (volatile): nothing would be refused. Probe again a little later.
                later = next(j for j in range(k + 8, k + 10_000, 8) if j not in schedule)
                schedule[later] = probe
                probe = None
            if probe is not None:
                check, topic, kind = probe
                target = k if topic == topics.ACTUATOR or kind == 'duplicate' else k + RT_LEAD
                bad.append(p.bad_message(s, topic, kind, target))
                s.bad_sent.append((check, topic, kind, target))
            for pub, msg in bad:        # before the genuine input (so no ordering rule masks it) ...
                pub.publish(msg)
            self._send_h_ahead(s, k + RT_LEAD)
            if k in gap:
                pass
            elif probes and k == gap.stop:
                # the oldest withheld command, LATE_GAP samples old, then the genuine one
                late = p.array([BAD['late']] * s.n_act, topics.ACTUATOR, gap.start, s.run)
                p.act_pub.publish(late)
                s.bad_sent.append(('late_command', topics.ACTUATOR, 'late', gap.start))
                p.send_command(s, k)
            else:
                p.send_command(s, k)
            for pub, msg in bad:        # ... and after it (so that a filter that is missing shows)
                pub.publish(msg)

        def on_running(sess):
            if sess is s:
                self._send_h_ahead(s, RT_LEAD - 1)

        p.on_sensor, p.on_running = on_sensor, on_running
        try:
            if s.running is not None:
                on_running(s)
            if probes:
                p.rogue_matched()
            n = s.n_steps
            limit = (n / s.rate if n and s.rate else LONG_DURATION_S) + START_WAIT_S
            if stop is not None:
                if not p.spin_until(lambda: STOP_AT in s.sensor_at or s.final is not None
                                    or s.proc.poll() is not None, limit):
                    s.aborted = f'no sample {STOP_AT} within {limit:g} s'
                    return
                if STOP_AT in s.sensor_at:
                    stop(s)
                return
            p.spin_until(lambda: s.final is not None or s.proc.poll() is not None, limit)
            if s.final is None:
                s.aborted = f'no final status within {limit:g} s'
            elif probes and not any(b[2] == 'foreign' for b in s.bad_sent):
                s.violate('foreign_publisher', f"{ROGUE_NAME}'s publishers never matched the plant's "
                                               'subscriptions during the run (nothing to refuse)')
        finally:
            p.on_sensor = p.on_running = None

    def _send_h_ahead(self, s: Session, upto: int) -> None:
        n = s.n_steps
        while s.h_sent_upto < upto and (n is None or s.h_sent_upto + 1 < n):
            s.h_sent_upto += 1
            self.players.send_h(s, s.h_sent_upto)

    @staticmethod
    def _realtime_probes() -> dict:
        a, d = topics.ACTUATOR, topics.DISTURBANCE
        probes = [('duplicate_and_other_run', a, 'duplicate'), ('duplicate_and_other_run', d, 'duplicate'),
                  ('duplicate_and_other_run', a, 'other run'), ('duplicate_and_other_run', d, 'other run'),
                  ('foreign_publisher', a, 'foreign'), ('foreign_publisher', d, 'foreign')]
        for kind in ('NaN', 'Inf', 'wrong length', 'no tag'):
            probes += [('malformed_input', a, kind), ('malformed_input', d, kind)]
        return {50 + 8 * i: probe for i, probe in enumerate(probes)}

    # ---------------------------------------------------------- the stops
    def _estop(self, s: Session) -> None:
        ok, why = self.players.call_estop(ESTOP_REASON)
        if not ok:
            s.violate('emergency_stop', why)
        s.note('emergency_stop', f'called at sample {STOP_AT}')

    def _sigint(self, s: Session) -> None:
        try:
            s.proc.send_signal(signal.SIGINT)
        except ProcessLookupError:
            s.violate('sigint', 'the plant was gone before SIGINT')
        self.players.spin_until(lambda: s.proc.poll() is not None, EXIT_WAIT_S)
        s.exited_on_signal = s.proc.poll() is not None
        self.players.spin_for(0.1)

    # ---------------------------------------------------------- all of it
    def run(self) -> Report:
        report = Report(plant=self.exe, mode=self.mode, domain_id=self.domain_id)
        ctrl, dist = peer_names(self.ros_args)
        drive = self._drive_lockstep if self.lockstep else self._drive_realtime
        self.players = Players(self.domain_id, self.mode, ctrl, dist)
        sessions = {}
        try:
            # the players' endpoints are known to discovery before the first plant starts
            self.players.spin_for(0.5)
            sessions['main'] = self._session('main', main_duration(self.ros_args, self.mode), lambda s: drive(s))
            if sessions['main'].running is not None:   # else the others would not start either
                sessions['emergency_stop'] = self._session(
                    'emergency_stop', LONG_DURATION_S, lambda s: drive(s, probes=False, stop=self._estop))
                sessions['sigint'] = self._session(
                    'sigint', LONG_DURATION_S, lambda s: drive(s, probes=False, stop=self._sigint))
        finally:
            self.players.close()
            shutil.rmtree(self.work, ignore_errors=True)
        names = LOCKSTEP_CHECKS if self.lockstep else REALTIME_CHECKS
        report.checks = evaluate(sessions, self.mode, names)
        report.sessions = {name: s.summary() for name, s in sessions.items()}
        return report


def run_conformance(exe: str, ros_args=(), mode: str = 'lockstep', domain_id: int | None = None,
                    n_actuators: int | None = None, log=None) -> Report:
    """Run every check against the plant executable ``exe`` (resolve_plant's result)."""
    if mode not in ('lockstep', 'realtime'):
        raise ConfigError(f'--mode {mode!r} is invalid; allowed: lockstep, realtime')
    from .locations import check_domain_id
    if domain_id is None:
        domain_id = check_domain_id(os.environ.get('ROS_DOMAIN_ID', '0') or '0', 'ROS_DOMAIN_ID')
    else:
        domain_id = check_domain_id(domain_id)
    if n_actuators is not None and n_actuators < 1:
        raise ConfigError(f'--actuators {n_actuators} is invalid; allowed: >= 1')
    from .locations import ensure_ament_prefix
    ensure_ament_prefix()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return Conformance(exe, ros_args, mode, domain_id, n_actuators, log).run()


# ------------------------------------------------------------------ the verdicts
SESSION_OF = {'emergency_stop': 'emergency_stop', 'sigint': 'sigint'}


def evaluate(sessions: dict, mode: str, names) -> list[Check]:
    """Each check of ``names`` from what the sessions showed (a violation seen during the run
    fails its check, with the first violation as the reason)."""
    out = []
    for name in names:
        session = sessions.get(SESSION_OF.get(name, 'main'))
        if session is None:
            out.append(Check(name, False, 'not run: the plant did not start in the main run'))
            continue
        try:
            passed, reason = _EVALUATORS[name](session, mode)
        except Exception as exc:  # noqa: BLE001 - a verdict must not take the others down
            passed, reason = False, f'could not be evaluated ({exc.__class__.__name__}: {exc})'
        seen = session.violations.get(name)
        if seen:
            passed = False
            reason = seen[0] + (f' (and {len(seen) - 1} more)' if len(seen) > 1 else '')
        out.append(Check(name, bool(passed), _one_line(reason)))
    return out


def _one_line(text: str) -> str:
    text = ' '.join(str(text).split())
    return text if len(text) <= 300 else text[:297] + '...'


def _started(s: Session):
    if s.running is None:
        return False, f'not evaluated: {s.aborted or "the plant never announced running"}'
    return None


def _check_running(s: Session, mode: str):
    r = s.running
    if r is None:
        return False, s.aborted or "no 'running' status"
    missing = [f for f in STATUS_RUNNING_FIELDS if f not in r]
    if missing:
        return False, f"the 'running' status lacks {', '.join(missing)} (it has {', '.join(sorted(r))})"
    if not isinstance(r['run'], str) or not ALLOWED_RUN.match(r['run']):
        return False, f"run {r['run']!r} is not a run id (letters, digits, _ and -)"
    if r['mode'] != mode:
        return False, f"mode {r['mode']!r}, but the plant was started with mode:={mode}"
    if not s.rate > 0:
        return False, f"rate {r['rate']!r} is not a sample rate in Hz"
    if not isinstance(r['t0_wall_ns'], int) or isinstance(r['t0_wall_ns'], bool):
        return False, f"t0_wall_ns {r['t0_wall_ns']!r} is not an integer (ns since the epoch)"
    if abs(r['t0_wall_ns'] - time.time_ns()) > 3600e9:
        return False, f"t0_wall_ns {r['t0_wall_ns']} is more than an hour from this host's clock"
    expected = int(round(s.duration * s.rate))
    if s.n_steps != expected:
        return False, f"n_steps {r['n_steps']!r}, expected round(duration * rate) = {expected}"
    return True, f"run {r['run']}, mode {mode}, rate {s.rate:g} Hz, n_steps {expected}, t0_wall_ns given"


def _check_qos(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    problems = []
    for topic, rows in s.qos.items():
        if not rows:
            problems.append(f'no publisher on {topic} seen')
            continue
        for node, rel, dur in rows:
            if rel != 'RELIABLE':
                problems.append(f'{topic} from {node} is {rel.lower()}, not reliable')
            if topic == topics.PLANT_STATUS and dur != 'TRANSIENT_LOCAL':
                problems.append(f'{topic} from {node} is {dur.lower()}, not transient local')
    if problems:
        return False, '; '.join(problems)
    if not s.latched_seen:
        return False, f"a subscription created after 'running' did not receive it on {topics.PLANT_STATUS}"
    return True, ('data topics reliable; status reliable, transient local, received by a late '
                  'subscriber (history is not visible through discovery)')


def _expected_count(s: Session, topic: str) -> int | None:
    """How many samples a stream must hold: a run that is done published sample 0 .. steps-1."""
    final = s.final or {}
    steps = final.get('steps')
    if final.get('state') == 'done' and isinstance(steps, int):
        return steps
    return None


def _check_tags(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    problems, counts = [], []
    for topic in topics.PLANT_STREAMS:
        msgs = s.streams[topic]
        short = topic.rsplit('/', 1)[-1]
        if not msgs:
            problems.append(f'nothing received on {topic}')
            continue
        untagged = sum(1 for m in msgs if m.k is None)
        if untagged:
            problems.append(f'{untagged} of {len(msgs)} messages on {topic} carry no sample tag '
                            f'({TAG_DIM})')
            continue
        runs = sorted({m.run for m in msgs})
        if runs != [s.run]:
            problems.append(f"{topic} carries run ids {runs}, the status says {s.run!r}")
        ks = [m.k for m in msgs]
        if ks != list(range(len(ks))):
            first = next(i for i, k in enumerate(ks) if k != i)
            problems.append(f'{topic}: message {first} is tagged k = {ks[first]}, expected {first} '
                            '(k = 0, 1, 2, ... once each)')
            continue
        want = _expected_count(s, topic)
        if want is not None and len(ks) != want:
            problems.append(f'{topic}: {len(ks)} samples, the final status says steps = {want}')
        counts.append(short)
    if problems:
        return False, '; '.join(problems)
    n = len(s.streams[topics.SENSOR])
    return True, f"{', '.join(counts)}: k = 0..{n - 1} once each, run {s.run}"


def _check_layouts(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    first = {t: s.streams[t][0] for t in topics.PLANT_STREAMS if s.streams[t]}
    if len(first) < 3:
        return False, 'not every stream was received: ' + ', '.join(
            t for t in topics.PLANT_STREAMS if t not in first)
    ns = len(first[topics.SENSOR].data)
    na = len(first[topics.APPLIED].data)
    nx = len(first[topics.MODAL_STATE].data)
    if nx % 2:
        return False, f'{topics.MODAL_STATE} holds {nx} values, not q and qdot of N modes'
    widths = dict(n_modes=nx // 2, n_sensors=ns, n_actuators=na)
    problems = []
    for topic in topics.PLANT_STREAMS:
        want = [tuple(d) for d in topics.layout(topic, **widths)]
        for m in s.streams[topic]:
            data_dims = [tuple(d) for d in topics.split_tag(m.dims)[0]]
            if data_dims != want or len(m.data) != want[0][2]:
                problems.append(f'{topic}: layout {data_dims} with {len(m.data)} values, expected {want} '
                                f'(plus the tag dimension)')
                break
    if s.n_act is not None and na != s.n_act:
        problems.append(f'{topics.APPLIED} has {na} values, the commands had {s.n_act} '
                        '(--actuators)')
    if problems:
        return False, '; '.join(problems)
    return True, f'{ns} sensors, {widths["n_modes"]} modes, {na} actuators, labelled as topics.layout'


def _check_clock(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    from .simulation import sample_time_ns
    n = len(s.streams[topics.SENSOR])
    if not s.clock:
        return False, f'nothing received on {topics.CLOCK} (reliable) in lockstep'
    want = [sample_time_ns(k, s.rate) for k in range(n)]
    if sorted(s.clock) != want:
        got = sorted(s.clock)
        first = next((i for i, (a, b) in enumerate(zip(got, want)) if a != b), min(len(got), len(want)))
        return False, (f'{len(s.clock)} /clock messages for {n} samples; the {first}th carries '
                       f'{got[first] if first < len(got) else "nothing"} ns, t_k = '
                       f'{want[first] if first < len(want) else "none"} ns')
    return True, f'{n} ticks, t_k = round(k 1e9 / rate) ns'


def _check_stepping(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    if s.violations.get('lockstep_stepping'):
        return False, ''
    early = []
    for k, t in sorted(s.sensor_at.items()):
        if k == 0:
            continue
        sent = s.sent.get(k - 1)
        if sent is None or t < sent:
            early.append(k)
    if early:
        return False, (f'sample {early[0]} came before both inputs for {early[0] - 1} had been sent'
                       + (f' ({len(early)} samples so)' if len(early) > 1 else ''))
    if s.aborted:
        return False, f'not evaluated to the end: {s.aborted}'
    n = len(s.sensor_at)
    return True, (f'{n} samples, each only after both inputs for the one before; no step within '
                  f'{PROBE_WAIT_S:g} s on the command or the disturbance alone')


def _check_ticks(s: Session, mode: str):
    """The plant's own clock: the source timestamp of sample k against t0_wall_ns + k/rate, both
    the plant's (no clock of this host in it). Lateness is reported, not judged: a loaded machine
    makes a plant late, and after an overrun the grid may restart (no burst); a plant early, or
    off the rate, breaks the contract."""
    pre = _started(s)
    if pre:
        return pre
    t0, rate = (s.running or {}).get('t0_wall_ns'), s.rate
    if not isinstance(t0, int) or not rate > 0:
        return False, 'no t0_wall_ns and rate to check against'
    sens = sorted((m.k, m.src_ns or m.recv_ns) for m in s.streams[topics.SENSOR] if m.k is not None)
    if len(sens) < 10:
        return False, f'only {len(sens)} tagged samples received'
    lateness = sorted((t - (t0 + k * 1e9 / rate)) / 1e6 for k, t in sens)
    early = [x for x in lateness if x < -EARLY_MS]
    if early:
        return False, (f'{len(early)} samples published more than {EARLY_MS:g} ms before t0_wall_ns + '
                       f'k/rate (earliest {min(early):.1f} ms)')
    # The rate over the whole run: a late plant catching up publishes short intervals (which is
    # right: each sample is for its own t_k), so single intervals say little about the rate...
    (k_first, t_first), (k_last, t_last) = sens[0], sens[-1]
    if k_last <= k_first:
        return False, 'every received sample has the same k'
    mean = (t_last - t_first) / (k_last - k_first) / 1e6
    # ... but a plant that restarts its grid after an overrun (as the contract allows) lengthens
    # the mean by every stall (a CI run: 1.111 ms at 1 kHz): the median interval of consecutive
    # samples is on the rate then. A plant off the rate is off in both.
    steps = sorted((b[1] - a[1]) / 1e6 for a, b in zip(sens, sens[1:]) if b[0] == a[0] + 1)
    median = steps[len(steps) // 2] if steps else mean
    period = 1e3 / rate
    if abs(mean - period) > 0.1 * period and abs(median - period) > 0.1 * period:
        return False, (f'mean sample interval {mean:.3f} ms over samples {k_first}..{k_last} '
                       f'(median {median:.3f} ms), the rate says {period:.3f} ms')
    p50, p90 = lateness[len(lateness) // 2], lateness[int(len(lateness) * 0.9)]
    return True, (f'{len(sens)} samples, none early, mean interval {mean:.3f} ms (median '
                  f'{median:.3f} ms); published p50 {p50:.2f} ms, p90 {p90:.2f} ms after '
                  f't0_wall_ns + k/rate')


def _applied_by_k(s: Session) -> dict[int, tuple]:
    return {m.k: m.data for m in s.streams[topics.APPLIED] if m.k is not None}


def _max_age(s: Session) -> int:
    rt = (s.final or {}).get('realtime')
    age = rt.get('max_command_age') if isinstance(rt, dict) else None
    return int(age) if isinstance(age, int) else 2


def _check_applied(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    applied = _applied_by_k(s)
    if not applied:
        return False, f'nothing tagged received on {topics.APPLIED}'
    if mode == 'lockstep':
        wrong = [k for k, v in sorted(applied.items()) if k in s.commands and not _close(v, s.commands[k])]
        if wrong:
            k = wrong[0]
            return False, (f'sample {k}: applied {list(applied[k])} V, commanded {list(s.commands[k])} V '
                           f'({len(wrong)} samples differ by more than 0.05 V + 5 %)')
        return True, f'{len(applied)} samples, each the command of its own sample (within 0.05 V + 5 %)'
    age = _max_age(s)
    exact, bad = 0, []
    for k, v in sorted(applied.items()):
        if k in s.commands and _close(v, s.commands[k]):
            exact += 1
            continue
        held = [s.commands[j] for j in range(k - age, k) if j in s.commands]
        if any(_close(v, c) for c in held) or _close(v, [0.0] * len(v), 1e-9):
            continue
        bad.append(k)
    if bad:
        k = bad[0]
        return False, (f'sample {k}: applied {list(applied[k])} V is neither the command of a sample at '
                       f'most max_command_age = {age} old nor zero ({len(bad)} samples)')
    frac = exact / max(len(applied), 1)
    if not exact:
        return False, f'no sample of {len(applied)} applied its own command'
    return True, (f'{len(applied)} samples: {frac:.0%} their own command, the others a held command '
                  f'at most max_command_age = {age} samples old, or zero')


def _refusal_check(check: str):
    def fn(s: Session, mode: str):
        pre = _started(s)
        if pre:
            return pre
        sent = [b for b in s.bad_sent if b[0] == check]
        if not sent:
            return False, ('not evaluated: no probe reached (' + (s.aborted or f'the run ended after '
                           f'{len(s.sensor_at)} samples; pass the plant\'s -p sample_rate:=') + ')')
        applied = _applied_by_k(s)
        shown = []
        for _, topic, kind, k in sent:
            if topic != topics.ACTUATOR:
                continue
            value = BAD[kind]
            if not math.isfinite(value):
                hits = [j for j, v in applied.items() if any(not math.isfinite(x) for x in v)]
            else:
                hits = [j for j, v in applied.items() if _close(v, [value] * len(v), 0.01)]
            if hits:
                shown.append(f'the {kind} command ({value} V, sent for sample {k}) was applied at '
                             f'sample {hits[0]}')
        if shown:
            return False, '; '.join(shown)
        kinds = sorted({f'{kind} ({"command" if t == topics.ACTUATOR else "disturbance"})'
                        for _, t, kind, _ in sent})
        if mode == 'lockstep':
            how = (f'the plant stepped on none of them within {PROBE_WAIT_S:g} s, and the applied '
                   'voltage never showed a bad command')
        else:
            dist = [b for b in sent if b[1] == topics.DISTURBANCE]
            counted = _refused_count(s, topics.DISTURBANCE, foreign=check == 'foreign_publisher')
            if dist and counted is None:
                return False, ("the final status has no 'inputs' account, so the refusal of a bad "
                               'disturbance value cannot be seen in real time')
            if dist and counted < 2 * len(dist):
                return False, (f'the plant counted {counted} refused disturbance messages, '
                               f'{2 * len(dist)} bad ones were sent')
            how = ("the applied voltage never showed the commands; the plant's account counts the "
                   'disturbance values as refused')
        return True, f"{', '.join(kinds)}: {how}"
    return fn


def _refused_count(s: Session, topic: str, foreign: bool) -> int | None:
    inputs = (s.final or {}).get('inputs')
    if not isinstance(inputs, dict) or not isinstance(inputs.get(topic), dict):
        return None
    acct = inputs[topic]
    # Messages of a publisher discovery had not named yet are held, never applied: not applied
    # is what the check is about, whichever of the two accounts holds them.
    unresolved = acct.get('unresolved') if isinstance(acct.get('unresolved'), int) else 0
    if foreign:
        return unresolved + int(sum(v for v in (acct.get('foreign') or {}).values() if isinstance(v, int)))
    return int(sum(v for v in (acct.get('refused') or {}).values() if isinstance(v, int)))


def _check_late(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    sent = [b for b in s.bad_sent if b[0] == 'late_command']
    if not sent:
        return False, f'not evaluated: the run ended before sample {200 + LATE_GAP}'
    age = _max_age(s)
    if age >= LATE_GAP:
        return False, f'max_command_age = {age} >= {LATE_GAP}: run with -p max_command_age:=2'
    hits = [j for j, v in _applied_by_k(s).items() if _close(v, [BAD['late']] * len(v), 0.01)]
    if hits:
        return False, f'a command {LATE_GAP} samples old was applied at sample {hits[0]}'
    rt = (s.final or {}).get('realtime') or {}
    if not isinstance(rt.get('commands_late'), int) or rt['commands_late'] < 1:
        return False, (f"the command {LATE_GAP} samples old was not applied, but realtime.commands_late "
                       f"= {rt.get('commands_late')!r} does not count it")
    return True, (f'a command {LATE_GAP} samples old (max_command_age {age}) was not applied and '
                  f"counted late ({rt['commands_late']})")


def _final_fields(final: dict, s: Session) -> list[str]:
    problems = [f'no {f}' for f in STATUS_FINAL_FIELDS if f not in final]
    if final.get('run') not in (None, s.run):
        problems.append(f"run {final.get('run')!r} is not the run of 'running' ({s.run!r})")
    steps = final.get('steps')
    if 'steps' in final and (not isinstance(steps, int) or isinstance(steps, bool) or steps < 0):
        problems.append(f'steps {steps!r} is not a sample count')
    x = final.get('final_state')
    n_state = len(s.streams[topics.MODAL_STATE][0].data) if s.streams[topics.MODAL_STATE] else None
    if 'final_state' in final:
        if not isinstance(x, list) or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in x):
            problems.append('final_state is not a list of finite numbers')
        elif n_state is not None and len(x) != n_state:
            problems.append(f'final_state has {len(x)} values, the modal state {n_state}')
    return problems


def _check_final(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    final = s.final
    if final is None:
        return False, f'no final status on {topics.PLANT_STATUS}' + (f' ({s.aborted})' if s.aborted else '')
    if final.get('state') != 'done':
        return False, f"the run ended {final.get('state')!r}: {final.get('reason', 'no reason')}"
    problems = _final_fields(final, s)
    if final.get('steps') != s.n_steps:
        problems.append(f"steps {final.get('steps')!r} of n_steps {s.n_steps}")
    if mode == 'realtime':
        rt = final.get('realtime')
        if not isinstance(rt, dict):
            problems.append('no realtime statistics')
        else:
            problems += [f'no realtime.{f}' for f in REALTIME_FIELDS if f not in rt]
    if problems:
        return False, '; '.join(problems)
    extra = ''
    if mode == 'realtime':
        rt = final['realtime']
        extra = (f", deadline misses {rt['deadline_misses']} ({rt['deadline_miss_fraction']:.1%}), "
                 f"commands received {rt['commands_received']}, late {rt['commands_late']}")
    return True, f"done, steps {final['steps']} of {s.n_steps}, final_state of {len(final['final_state'])} values{extra}"


def _check_exit(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    if s.final is None or s.final.get('state') != 'done':
        return False, 'not evaluated: the run did not end done'
    if s.exit_after_final_s is None or s.exit_after_final_s > EXIT_WAIT_S:
        return False, f'still running {EXIT_WAIT_S:g} s after its final status (stopped with SIGINT)'
    if s.exit_code != 0:
        return False, f'exit code {s.exit_code} after a run that is done: {s.log_tail(2)}'
    return True, f'exit 0, {s.exit_after_final_s:.1f} s after the final status'


def _check_estop(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    if s.violations.get('emergency_stop'):
        return False, ''
    final = s.final
    if final is None:
        return False, f'no final status after the emergency stop' + (f' ({s.aborted})' if s.aborted else '')
    problems = []
    if final.get('state') != 'stopped':
        problems.append(f"the run ended {final.get('state')!r}, not 'stopped'")
    if ESTOP_REASON not in str(final.get('reason', '')):
        problems.append(f"the reason {final.get('reason')!r} does not carry the request's label")
    if final.get('amplifier_output') != 'zero':
        problems.append(f"amplifier_output is {final.get('amplifier_output')!r}, not 'zero'")
    problems += _final_fields(final, s)
    steps = final.get('steps') if isinstance(final.get('steps'), int) else None
    after = [k for k in s.sensor_at if steps is not None and k > steps]
    if after:
        problems.append(f'samples after the stop (k = {min(after)}..{max(after)}, steps {steps})')
    if not any(ESTOP_REASON in str(st.get('reason', '')) for st in s.stops):
        problems.append(f'the stop was not published on {topics.EMERGENCY_STOP}')
    if s.exit_after_final_s is None or s.exit_after_final_s > EXIT_WAIT_S:
        problems.append(f'the process still ran {EXIT_WAIT_S:g} s after its final status')
    if problems:
        return False, '; '.join(problems)
    return True, (f"stopped at step {steps}, amplifier_output zero, the stop published on "
                  f"{topics.EMERGENCY_STOP}, process ended (exit {s.exit_code})")


def _check_sigint(s: Session, mode: str):
    pre = _started(s)
    if pre:
        return pre
    if s.violations.get('sigint'):
        return False, ''
    problems = []
    final = s.final
    if final is None:
        problems.append('no final status after SIGINT')
    else:
        if final.get('state') != 'stopped':
            problems.append(f"the run ended {final.get('state')!r}, not 'stopped'")
        problems += _final_fields(final, s)
    if not s.exited_on_signal:
        problems.append(f'did not exit within {EXIT_WAIT_S:g} s of SIGINT (killed)')
    elif s.exit_code != 0:
        problems.append(f'exit code {s.exit_code}: {s.log_tail(2)}')
    if problems:
        return False, '; '.join(problems)
    return True, f"stopped at step {final.get('steps')}, final status published, exit 0"


_EVALUATORS = {
    'running_status': _check_running, 'qos': _check_qos, 'sample_tags': _check_tags,
    'layouts': _check_layouts, 'clock': _check_clock, 'lockstep_stepping': _check_stepping,
    'realtime_ticks': _check_ticks, 'applied_voltage': _check_applied,
    'duplicate_and_other_run': _refusal_check('duplicate_and_other_run'),
    'foreign_publisher': _refusal_check('foreign_publisher'),
    'malformed_input': _refusal_check('malformed_input'), 'late_command': _check_late,
    'final_status': _check_final, 'exit_after_run': _check_exit, 'emergency_stop': _check_estop,
    'sigint': _check_sigint,
}
assert set(_EVALUATORS) == set(CHECKS)


def format_report(report: Report) -> str:
    """Human-readable: one line per check, then the verdict."""
    lines = [f'plant {report.plant}, {report.mode}, ROS domain {report.domain_id}']
    for c in report.checks:
        lines.append(f"{'PASS' if c.passed else 'FAIL'}  {c.name}: {c.reason}")
    n = sum(c.passed for c in report.checks)
    verdict = ('conforms' if report.passed
               else 'does not conform: ' + ', '.join(c.name for c in report.failed))
    lines.append(f'{n} of {len(report.checks)} checks passed; the plant {verdict}')
    return '\n'.join(lines)

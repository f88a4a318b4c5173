"""plant_node: the Galerkin modal beam as a stand-in for the rig (a DAQ driver
could replace it on the same topics: docs/plant-contract.md).

Publishes /beam/sensor_voltage (v_s), /beam/modal_state ([q; qdot]) and, after
each step, /beam/applied_voltage (what its amplifier applied over the
sample), every message tagged with its sample index k and the run id; in
lockstep also /clock. Takes /beam/actuator_voltage and /beam/disturbance only
from the publishers of its peers (``peers.controller``, ``peers.disturbance``,
matched by GID from graph discovery); anything else is counted per source
and never applied. The state advances with simulation.DiscretePlant, the
same code as the in-process simulation (exact ZOH, amplifier, sensor stage).

lockstep: sample k is published, then the plant waits for the command and
the disturbance tagged k; each input must deliver k = 0, 1, 2, ... exactly
once (steps.LockstepInput): a duplicate or another run's message is refused,
a lost or reordered one ends the run with an error naming the step, the
topic and the source. A node that does not answer within ``step_timeout``
ends the run with an error naming it. Before the run is announced done, every
subscriber has acknowledged the plant's samples (nothing lost in lockstep).
Before each sample in ``hold_before`` the plant announces 'held' (with k) and
waits until ``release`` >= k: timed parameter changes made meanwhile take
effect exactly at sample k; it then announces 'running' again ('resumed': k).

realtime: a wall-clock loop at the sample rate, sample 0 at the t0 the
'running' status announces (the disturbance node aligns its h(t_k) to it).
At the tick that ends sample k the plant applies the newest command, if the
sample it answers is at most ``max_command_age`` samples old (older ones are
refused as late; a held command that grows older gives zero), and h(k) as
tagged (held from the sample before when it is missing, and counted). A
deadline miss is a sample whose command had not arrived by the next tick;
each sample's publication is timed against its nominal time (the loop's
thread waits with a 1 ns timer slack, not the kernel's 50 us). A watchdog
zeroes the actuation after ``watchdog_timeout`` without commands.

Safe state: on divergence (the deflection bound, safety.max_deflection), an
emergency stop (/beam/emergency_stop, topic or service) and a stop signal,
the amplifier output goes to zero and the run ends (failed or stopped).
The run's start and end are announced on /beam/plant_status (latched JSON).
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np

from .. import topics
from ..node_params import MATCH_WAIT_S, PLANT_NODE, node_table
from ..params import ConfigError
from ..qos import data_qos, latched_qos, realtime_depth
from ..simulation import DiscretePlant, sample_time_ns
from ..steps import LockstepInput, RealtimeLoopStats, Refused, StepError
from .common import (STOP_REASON, CpuWakeupLatency, FastSpinner, apply_realtime_priority,
                     remind_scheduling, run_node, running, tighten_timer_slack, timer_slack_ns)
from .estop import EmergencyStop
from .parameters import install_validator, make_node
from .tagged import Held, TaggedInput, TaggedPublisher, publish_reliably, wait_for_readers

SUMMARY = ('Galerkin modal beam with piezo patches: publishes sensor voltages and the modal '
           'state, applies actuator voltages and the disturbance (lockstep or real time).')

_RT_START_DELAY_S = 1.0   # real time: sample 0 this long after 'running' is announced (its
                          # delivery to the disturbance node took up to 0.5 s on a loaded machine)
_MAX_LOOKAHEAD = 100_000  # a disturbance value more samples ahead than this is bogus
_ACK_EVERY = 2000         # lockstep: every this many samples wait until every reader (the
                          # recorder) has them. A writer holds at most 5000 unacknowledged
                          # samples; a recorder falling that far behind (SCHED_FIFO plant and
                          # controller on two cores) stalled the whole graph in Fast DDS.


def plant_specs():
    return node_table(PLANT_NODE)


def _run_id(text: str) -> str:
    if not text:
        return topics.new_run_id()
    if topics.parse_sample_label(topics.sample_label(0, text)) is None:
        raise ConfigError(f'{PLANT_NODE}: parameter run_id = {text!r} is invalid; allowed: '
                          'letters, digits, _ and -')
    return text


class PlantNode:
    def __init__(self, argv):
        import rclpy
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64MultiArray, String
        from ..model import BeamModel

        self.specs = plant_specs()
        self.active = False      # a run is in progress (between-runs parameters are fixed)
        self.node, p = make_node(PLANT_NODE, argv, self.specs, in_run=lambda: self.active,
                                 lifecycle=True)
        node = self.node
        self.p = p
        self.model = BeamModel(p, source=PLANT_NODE)
        self.rate = p['sample_rate']
        self.N, self.Na, self.Ns = self.model.n_modes, self.model.n_actuators, self.model.n_sensors
        self.lockstep = p['mode'] == 'lockstep'
        self.autostart = p['autostart']
        install_validator(node, self.specs, apply=self._apply)
        self.exit_code = 0
        qos = data_qos(p['qos_depth'] or (0 if self.lockstep else realtime_depth(self.rate)))
        self.sensor_pub = TaggedPublisher(node, topics.SENSOR,
                                          topics.layout(topics.SENSOR, n_sensors=self.Ns), qos)
        self.state_pub = TaggedPublisher(node, topics.MODAL_STATE,
                                         topics.layout(topics.MODAL_STATE, n_modes=self.N), qos)
        self.applied_pub = TaggedPublisher(node, topics.APPLIED,
                                           topics.layout(topics.APPLIED, n_actuators=self.Na), qos)
        self.clock_pub = node.create_publisher(Clock, topics.CLOCK, qos) if self.lockstep else None
        self._clock_msg = Clock()
        self.status_pub = node.create_publisher(String, topics.PLANT_STATUS, latched_qos())
        self._String = String
        self.act_sub = node.create_subscription(Float64MultiArray, topics.ACTUATOR, self._on_actuator,
                                                qos, raw=True)
        self.dist_sub = node.create_subscription(Float64MultiArray, topics.DISTURBANCE,
                                                 self._on_disturbance, qos, raw=True)
        self.estop = EmergencyStop(node, self._on_estop, serve=True)
        self.recorder_status = None
        self.rec_sub = node.create_subscription(String, topics.RECORDER_STATUS, self._on_recorder,
                                                latched_qos())
        self.runs = 0              # runs started by this process
        self.wakeup = CpuWakeupLatency()   # real time: the CPUs kept awake during a run
        self.start_requested = False
        self._refused = None
        self._new_run()
        node.on_activate_run = self._on_activate
        node.on_deactivate_run = self._on_deactivate
        apply_realtime_priority(node, p['realtime_priority'])
        node.get_logger().info(
            f'{self.N} modes, {self.Na} actuators, {self.Ns} sensors, {p["mode"]} at {self.rate:g} Hz; '
            + (f'waiting for {p["peers.controller"]}, {p["peers.disturbance"]}'
               + (' and recorder' if p['wait_for_recorder'] else '') if self.autostart else
               'a graph that stays up: each lifecycle activate starts a run'))
        self._rclpy = rclpy

    def _new_run(self) -> None:
        """Everything one run needs, from the current parameters: the beam at rest."""
        p = self.p
        self.plant = DiscretePlant(self.model, self.rate, p, source=PLANT_NODE)
        self.n_steps = int(round(p['duration'] * self.rate)) if p['duration'] > 0 else None
        self.run = _run_id(p['run_id'])
        self.holds = self._holds(p['hold_before'])
        if p['release'] != -1:
            # release counts samples of one run: a value left from the previous run
            # would let this run pass its holds before the changes were set.
            from rclpy.parameter import Parameter
            self.node.set_parameters([Parameter('release', value=-1)])
            p['release'] = -1
        self.holding: int | None = None
        self._held_at = 0.0
        self._running_body: dict = {}
        self.k = 0
        self._applied = None     # (applied voltage, k) of the sample just stepped, to publish
        self.done = False
        self.final: dict | None = None
        self.act = TaggedInput(self.node, topics.ACTUATOR, self.Na, p['peers.controller'])
        self.dist = TaggedInput(self.node, topics.DISTURBANCE, 1, p['peers.disturbance'])
        # lockstep: values by sample index
        self.act_steps = LockstepInput(topics.ACTUATOR, self.run)
        self.dist_steps = LockstepInput(topics.DISTURBANCE, self.run)
        # real time: per-sample bookkeeping
        cap = self.n_steps if self.n_steps else 1 << 20
        self.rt = RealtimeLoopStats(cap, p['max_command_age'])
        self.v_hold = np.zeros(self.Na)
        self.k_hold = -1
        self.h_values: dict[int, float] = {}
        self.h_hold = 0.0
        self.h_missing = 0
        self.stale_ticks = 0
        self.max_applied_age = 0          # samples: the oldest command ever applied
        self.last_cmd_ns = None
        self.watchdog_active = False
        self.watchdog_trips = 0
        self._loop_started = None
        self._t0_ns = None

    # ------------------------------------------------------------ runs on request (lifecycle)
    def _on_activate(self) -> str | None:
        """activate: start a run with the parameters set now (the reason when it cannot)."""
        self._refused = self._activate_reason()
        return self._refused

    def _activate_reason(self) -> str | None:
        if self.active:
            return f'{PLANT_NODE}: run {self.run} is still in progress'
        stop = self.estop.request
        if stop is not None:
            if stop.get('run') and stop.get('run') == self.run:
                self.estop.rearm()   # the stop ended the run it was raised for
            else:
                return (f'{PLANT_NODE}: an emergency stop from {stop.get("source")} '
                        f'({stop.get("reason")}) is latched; restart the node to run again')
        try:
            self._new_run()
        except ConfigError as exc:
            return str(exc)
        self.active = True
        self.start_requested = True
        return None

    def _on_deactivate(self) -> str | None:
        """deactivate: end the run in progress (the safe stop); after a run it is the node's own."""
        if self.active and not self.done:
            self._safe_stop('stopped', 'stopped by lifecycle deactivate')
        self.active = False
        return None

    # ------------------------------------------------------------ parameters
    def _holds(self, ks) -> set[int]:
        ks = [int(k) for k in ks]
        if ks == [-1]:
            return set()
        if any(k < 1 for k in ks):
            raise ConfigError(f'{PLANT_NODE}: parameter hold_before = {ks!r} is invalid; allowed: '
                              'samples >= 1, or [-1] for none')
        if ks and self.p['mode'] != 'lockstep':
            raise ConfigError(f'{PLANT_NODE}: parameter hold_before = {list(ks)!r} is invalid in '
                              'real time (the loop cannot wait); allowed: empty')
        late = [k for k in ks if self.n_steps is not None and k >= self.n_steps]
        if late:
            raise ConfigError(f'{PLANT_NODE}: parameter hold_before = {list(ks)!r} is invalid '
                              f'({late[0]} is not a sample of the run); allowed: 1 .. {self.n_steps - 1}')
        return set(ks)

    def _apply(self, changes):
        for name, value in changes.items():
            self.p[name] = value

    # ------------------------------------------------------------ inputs
    def _on_actuator(self, raw, info):
        now = time.monotonic_ns()
        try:
            v, k, run, gid, lost = self.act.take(raw, info)
            if self.done:
                return
            if self.lockstep:
                self.act_steps.offer(k, run, v, self.act.source(info), lost)
            else:
                if run != self.run:
                    raise Refused(f'run {run!r} is not this run ({self.run!r})', 'other run')
                self.rt.command(k, self.k, now)
                self.v_hold, self.k_hold, self.last_cmd_ns = np.asarray(v), k, now
        except Held:
            return
        except Refused as exc:
            self.act.refuse(exc)
            return
        except StepError as exc:
            self._safe_stop('failed', str(exc))
            return
        if self.lockstep:
            self._try_advance()

    def _on_disturbance(self, raw, info):
        try:
            v, k, run, gid, lost = self.dist.take(raw, info)
            if self.done:
                return
            if self.lockstep:
                self.dist_steps.offer(k, run, v[0], self.dist.source(info), lost)
            else:
                if run != self.run:
                    raise Refused(f'run {run!r} is not this run ({self.run!r})', 'other run')
                if k < self.k:
                    raise Refused(f'h for sample {k} arrived after it (now {self.k})', 'late')
                if k in self.h_values:
                    raise Refused(f'h for sample {k} again (duplicate)', 'duplicate')
                if k > self.k + _MAX_LOOKAHEAD:
                    raise Refused(f'h for sample {k} is too far ahead (now {self.k})', 'future')
                self.h_values[k] = v[0]
        except Held:
            return
        except Refused as exc:
            self.dist.refuse(exc)
            return
        except StepError as exc:
            self._safe_stop('failed', str(exc))
            return
        if self.lockstep:
            self._try_advance()

    def _on_recorder(self, msg):
        self.recorder_status = msg.data

    @property
    def recorder_ready(self) -> bool:
        """The recorder reports ready for this run ('ready <run id>', or a bare 'ready' from a
        recorder that does not know the run id)."""
        if not self.p['wait_for_recorder']:
            return True
        words = (self.recorder_status or '').split()
        return bool(words) and words[0] == 'ready' and (len(words) == 1 or words[1] == self.run)

    def _on_estop(self, request: dict):
        source = request.get('source') or 'unknown'
        self._safe_stop('stopped', f'emergency stop from {source}: {request.get("reason") or "no reason"}')

    # ------------------------------------------------------------ stepping
    def _publish_sample(self):
        k, run = self.k, self.run
        # The sensor goes first: it starts the controller, the critical path.
        self.sensor_pub.publish(self.plant.sensor_voltages(), k, run)
        self.rt.published(k, time.monotonic_ns())
        self._publish_rest()

    def _publish_rest(self):
        """What only the recorder (and a live view) reads: after the sensor, off the critical
        path: the applied voltage of the sample just stepped, /clock and the modal state."""
        self._flush_applied()
        k = self.k
        if self.clock_pub is not None:
            t_ns = sample_time_ns(k, self.rate)
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            # /clock has the data topics' QoS: keep-all exactly when the sensor's is
            error = publish_reliably(self.clock_pub, self._clock_msg, self.sensor_pub.keep_all)
            if error:
                self._safe_stop('failed', f'{topics.CLOCK} for sample {k} could not be published '
                                f'({error})')
        self.state_pub.publish(self.plant.x, k, self.run)
        self._last_publish = time.monotonic()

    def _advance(self, v_a, h) -> bool:
        """Step sample k -> k+1; False when the run ended (divergence). The applied voltage of
        sample k goes out after the next sample's sensor (or at once when no sample follows)."""
        v_app = self.plant.advance(np.asarray(v_a, dtype=float), h)
        self._applied = (v_app, self.k)
        self.k += 1
        why = self.plant.diverged()
        if why:
            self._safe_stop('failed', f'diverged at step {self.k}: {why}')
            return False
        return True

    def _flush_applied(self):
        if self._applied is not None:
            self.applied_pub.publish(*self._applied, self.run)
            self._applied = None

    def _try_advance(self):
        while not self.done and self.holding is None:
            if self.k not in self.act_steps.values or self.k not in self.dist_steps.values:
                return
            if not self._advance(self.act_steps.take(self.k), self.dist_steps.take(self.k)):
                return
            if self.n_steps is not None and self.k >= self.n_steps:
                self._finish('done')
                return
            self._report_progress()
            if self.k in self.holds and self.p['release'] < self.k:
                self._flush_applied()
                self._hold()
                return
            if self.k % _ACK_EVERY == 0:
                self._wait_acked(self.p['step_timeout'])
            self._publish_sample()

    def _hold(self) -> None:
        self.holding, self._held_at = self.k, time.monotonic()
        self._status('held', **dict(self._running_body, k=self.k))

    def _check_release(self) -> None:
        """Continue past a hold once released; a hold nobody releases fails the run."""
        if self.p['release'] >= self.holding:
            k, self.holding = self.holding, None
            self._status('running', **dict(self._running_body, resumed=k))
            self._publish_sample()
        elif time.monotonic() - self._held_at > self.p['hold_timeout']:
            self._safe_stop('failed', f'held before sample {self.holding} for '
                            f'hold_timeout = {self.p["hold_timeout"]:g} s without release')

    def _report_progress(self):
        if self.p['progress_interval'] and time.monotonic() - self._last_progress >= self.p['progress_interval']:
            self._last_progress = time.monotonic()
            print(f'progress {self.k}/{self.n_steps or 0}', flush=True)

    # ------------------------------------------------------------ status
    def _status(self, state: str, **extra) -> dict:
        body = {'state': state, 'run': self.run, 'mode': self.p['mode'], 'rate': self.rate,
                'steps': self.k, 'n_steps': self.n_steps}
        body.update(extra)
        msg = self._String()
        msg.data = json.dumps(body)
        self.status_pub.publish(msg)
        if self.p['progress_interval'] and state != 'idle':
            # The launcher reads it here at once; the latched topic reached a client made at
            # the same time up to 2 s late (and a timed event with it).
            print('status ' + msg.data, flush=True)
        return body

    def _inputs_summary(self) -> dict:
        return {topics.ACTUATOR: self.act.summary(), topics.DISTURBANCE: self.dist.summary()}

    def _safe_stop(self, state: str, reason: str):
        """Amplifier output to zero and the run ends: every end but a completed run (divergence,
        an emergency stop, a stop signal, a lost or foreign-shifted step, a silent peer)."""
        if self.done or not self.active:
            return
        # The simulated beam stops here; a DAQ plant would write 0 V to its amplifier now.
        log = self.node.get_logger().info if reason in STOP_REASON else self.node.get_logger().error
        log(f'{reason}; amplifier output set to zero')
        self._finish(state, reason, amplifier_output='zero')
        if state == 'failed' and self.estop.request is None and self.node.context.ok():
            # tell the controller too: it commands zero from now on
            self.estop.raise_stop(reason, PLANT_NODE, self.run, self.k)

    def _wait_acked(self, seconds: float) -> list[str]:
        """Every reliable subscriber has the plant's samples; the topics where not in time."""
        from rclpy.duration import Duration
        late = []
        timeout = Duration(seconds=seconds)
        for pub in (self.sensor_pub.publisher, self.state_pub.publisher, self.applied_pub.publisher,
                    self.clock_pub):
            if pub is None:
                continue
            try:
                if not pub.wait_for_all_acked(timeout):
                    late.append(pub.topic_name)
            except Exception:  # noqa: BLE001 - best effort at shutdown
                late.append(pub.topic_name)
        return late

    def _finish(self, state: str, reason: str = '', **extra):
        if self.done:
            return
        if self.node.context.ok():
            self._flush_applied()   # the last sample stepped has its applied voltage too
        self.done = True
        body = dict(extra)
        if reason:
            body['reason'] = reason
        if not self.lockstep:
            rt = self.rt.summary(self.k, self.rate)
            rt.update(watchdog_trips=self.watchdog_trips, stale_ticks=self.stale_ticks,
                      disturbance_missing=self.h_missing, max_applied_age=self.max_applied_age,
                      timer_slack_ns=timer_slack_ns())
            body['realtime'] = rt
        if self._loop_started is not None:
            body['loop_wall_s'] = time.monotonic() - self._loop_started
        body['final_state'] = [float(v) for v in self.plant.x]
        body['amplifier'] = {'voltage_limit': self.plant.voltage_limit,
                             'clipped_samples': [int(c) for c in self.plant.clip_count]}
        body['inputs'] = self._inputs_summary()
        if self._rclpy.ok():
            if state == 'done':
                # Nothing lost: every subscriber has the samples before the run is announced done.
                late = self._wait_acked(self.p['ack_timeout'])
                if late:
                    body['unacknowledged'] = late
                    self.node.get_logger().warning('not every subscriber acknowledged '
                                                   + ', '.join(late) + ' within ack_timeout')
                body = self._status(state, **body)
            else:
                # An ended run is announced at once (a dead peer never acknowledges).
                body = self._status(state, **body)
                self._wait_acked(0.5)
        self.final = body
        print('stats ' + json.dumps(body), flush=True)
        if state == 'done':
            self.node.get_logger().info(f'run {self.run} complete: {self.k} steps')
            if not self.lockstep:
                self.node.get_logger().info('real-time: ' + json.dumps(body['realtime']))
        elif STOP_REASON and reason == STOP_REASON[0]:
            # Stopped by a signal: an orderly stop (whoever sent it knows the run ended early).
            self.node.get_logger().info(f'run {self.run} {reason} at step {self.k}')
        else:
            self.exit_code = 1
            print(f'{PLANT_NODE}: error: {reason}', file=sys.stderr, flush=True)
        if self.p['progress_interval']:
            print(f'progress {self.k}/{self.n_steps or 0}', flush=True)

    # ------------------------------------------------------------ main loops
    def _connected(self) -> list[str]:
        """What the plant still waits for before sample 0."""
        missing = []
        # With a recorder, each of the plant's streams has one more reader.
        rec = 1 if self.p['wait_for_recorder'] else 0
        if self.sensor_pub.publisher.get_subscription_count() < 1 + rec:
            missing.append(f'{1 + rec} subscribers on {topics.SENSOR} ({self.p["peers.controller"]}'
                           + (', recorder_node)' if rec else ')'))
        for pub in (self.state_pub, self.applied_pub):
            if rec and pub.publisher.get_subscription_count() < 1:
                missing.append(f'a subscriber on {pub.topic} (recorder_node)')
        for inp in (self.act, self.dist):
            inp.refresh(force=True)
            if not inp.peers.gids:
                missing.append(f'a publisher of {inp.peers.expected} on {inp.topic}')
        if self.lockstep and self.clock_pub.get_subscription_count() < 1 + rec:
            missing.append(f'{1 + rec} subscribers on {topics.CLOCK} ({self.p["peers.disturbance"]}'
                           + (', recorder_node)' if rec else ')'))
        if not self.recorder_ready:
            missing.append('recorder_node to report ready')
        return missing

    def _wait_for_live(self, executor) -> None:
        """Until the live view's readers of the sensor and modal-state streams have matched,
        at most MATCH_WAIT_S: it only watches, so it can delay a run by that and no more."""
        rec = 1 if self.p['wait_for_recorder'] else 0
        wait_for_readers(self.node, [(self.sensor_pub, 2 + rec), (self.state_pub, 1 + rec)],
                         MATCH_WAIT_S, wait=executor.spin_once,
                         waiting=lambda: running(self.node) and not self.done,
                         log=self.node.get_logger().warning,
                         then='the live view misses the run until they match')

    def spin(self):
        with FastSpinner(self.node, [self.act_sub, self.dist_sub]) as executor:
            self.node.trigger_configure()
            if self.autostart:
                self.node.trigger_activate()
                if not self.start_requested:
                    raise ConfigError(self._refused or f'{PLANT_NODE}: the run could not start')
                self._spin(executor)
                return
            self._status('idle', runs=0)
            while running(self.node):
                executor.spin_once(0.05)
                if not self.start_requested:
                    continue
                self._spin(executor)
                self.start_requested = False
                self.runs += 1
                self.exit_code = 0   # a failed run is reported in its status; the node stays up
                if self.active:
                    self.node.trigger_deactivate()   # the run is over: back to inactive
                if not running(self.node):
                    break

    def _spin(self, executor):
        self._last_progress = time.monotonic()
        deadline = time.monotonic() + self.p['start_timeout']
        while running(self.node) and not self.done:
            missing = self._connected()
            if not missing:
                break
            if time.monotonic() > deadline:
                self._safe_stop('failed', 'graph not connected after '
                             f'{self.p["start_timeout"]:g} s: waiting for ' + '; '.join(missing))
                self._linger(executor)
                return
            executor.spin_once(0.05)
        if self.p['wait_for_live']:
            self._wait_for_live(executor)
        # DDS matches each pair of endpoints once: on a graph that stays up only its first run waits.
        settle_end = time.monotonic() + (self.p['start_settle'] if self.runs == 0 else 0.0)
        while running(self.node) and time.monotonic() < settle_end and not self.done:
            executor.spin_once(0.02)
        if not self.done and running(self.node):
            self._run(executor)
        if not self.done:
            reason = STOP_REASON[0] if STOP_REASON else 'stopped'
            self._safe_stop('stopped', reason)
        self._linger(executor)

    def _run(self, executor):
        start_mono = time.monotonic_ns() + (0 if self.lockstep else int(_RT_START_DELAY_S * 1e9))
        t0_wall = time.time_ns() + (start_mono - time.monotonic_ns())
        self._t0_ns = start_mono
        self._running_body = dict(t0_wall_ns=t0_wall, start_wall_ns=time.time_ns(), modes=self.N,
                                  sensors=self.Ns, actuators=self.Na,
                                  # a disturbance sending ahead stops short of these
                                  hold_before=sorted(self.holds))
        remind_scheduling(self.node)
        self._status('running', **self._running_body)
        self._loop_started = time.monotonic()
        self.node.get_logger().info(f'graph connected; run {self.run}: {self.p["mode"]} at {self.rate:g} Hz'
                                    + (f' for {self.n_steps} steps' if self.n_steps else ''))
        if self.lockstep:
            self._spin_lockstep(executor)
        else:
            self.wakeup.hold(self.node, self.p['cpu_dma_latency'])
            tighten_timer_slack()   # the loop's ticks are timed waits of this thread
            self.rt.start(start_mono, int(round(1e9 / self.rate)))
            try:
                self._spin_realtime(executor, start_mono)
            finally:
                self.wakeup.release()

    def _linger(self, executor):
        # Keep serving briefly so the latched status reaches late readers.
        end = time.monotonic() + 0.3
        while self.node.context.ok() and time.monotonic() < end:
            executor.spin_once(0.05)

    def _check_peers(self) -> bool:
        self._take_released()
        return self._poll_peers()

    def _take_released(self) -> None:
        for raw, info in self.act.released():
            self._on_actuator(raw, info)
        for raw, info in self.dist.released():
            self._on_disturbance(raw, info)

    def _poll_peers(self) -> bool:
        """Discovery looked at now and then (0.1 ms and more): False when two publishers claim
        to be one peer (the run has then ended)."""
        for inp in (self.act, self.dist):
            inp.poll()
            if inp.conflict:
                self._safe_stop('failed', inp.conflict)
                return False
        return True

    def _spin_lockstep(self, executor):
        self._publish_sample()
        while running(self.node) and not self.done:
            executor.spin_once(0.1 if self.holding is None else 0.005)
            if self.done or not self._check_peers():
                break
            if self.holding is not None:
                self._check_release()
                continue
            waited = time.monotonic() - self._last_publish
            if waited > self.p['step_timeout']:
                who = []
                if self.k not in self.act_steps.values:
                    who.append(f'{self.p["peers.controller"]} (no {topics.ACTUATOR})')
                if self.k not in self.dist_steps.values:
                    who.append(f'{self.p["peers.disturbance"]} (no {topics.DISTURBANCE})')
                self._safe_stop('failed', f'step {self.k}: no answer from {" and ".join(who)} '
                                       f'within step_timeout = {self.p["step_timeout"]:g} s')

    def _spin_realtime(self, executor, start_ns: int):
        period_ns = int(round(1e9 / self.rate))
        while running(self.node) and time.monotonic_ns() < start_ns:
            executor.spin_once(max(start_ns - time.monotonic_ns(), 0) / 1e9)
        next_tick = start_ns
        self._publish_sample()
        next_tick += period_ns
        while running(self.node) and not self.done:
            # Serve callbacks until the next tick, then advance with what has arrived.
            while not self.done:
                remaining = next_tick - time.monotonic_ns()
                if remaining <= 0:
                    break
                executor.spin_once(remaining / 1e9)
            self._take_released()
            if self.done:
                break
            now = time.monotonic_ns()
            self.rt.tick(self.k)
            v_a = self._command_to_apply(now)
            h = self.h_values.pop(self.k, None)
            if h is None:
                self.h_missing += 1
                h = self.h_hold
            self.h_hold = h   # (no older h is kept: one for a sample gone is refused as late)
            if not self._advance(v_a, h):
                return
            if self.n_steps is not None and self.k >= self.n_steps:
                self._finish('done')
                return
            self._publish_sample()
            # What can wait comes after the sample: it goes out as close to its tick as it can.
            self._report_progress()
            if not self._poll_peers():
                break
            next_tick += period_ns
            if now - next_tick > 10 * period_ns:
                next_tick = now + period_ns  # overrun: do not try to catch up in a burst
                self.rt.overruns += 1        # every later sample is that much later than t0 + k T

    def _command_to_apply(self, now: int) -> np.ndarray:
        """The held command, unless it is too old or the watchdog has tripped (then zero)."""
        wd = int(self.p['watchdog_timeout'] * 1e9)
        last = self.last_cmd_ns if self.last_cmd_ns is not None else self._t0_ns
        if now - last > wd:
            if not self.watchdog_active:
                self.watchdog_active = True
                self.watchdog_trips += 1
                self.node.get_logger().warning(
                    f'watchdog: no {topics.ACTUATOR} for {(now - last) / 1e6:.1f} ms '
                    f'(> {self.p["watchdog_timeout"] * 1e3:g} ms); actuation set to zero')
            return np.zeros(self.Na)
        if self.watchdog_active:
            self.watchdog_active = False
            self.node.get_logger().info('watchdog: commands are back; actuation restored')
        if self.k_hold < 0 or self.k - self.k_hold > self.rt.max_age:
            self.stale_ticks += 1
            return np.zeros(self.Na)
        self.max_applied_age = max(self.max_applied_age, self.k - self.k_hold)
        return self.v_hold

    def close(self):
        if self.active and not self.done and self.node.context.ok():
            self._safe_stop('stopped', STOP_REASON[0] if STOP_REASON else 'stopped')


def main(argv=None):
    return run_node(PLANT_NODE, SUMMARY, plant_specs, PlantNode, argv)


if __name__ == '__main__':
    sys.exit(main())

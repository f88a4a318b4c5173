"""plant_node: the Galerkin modal beam as a stand-in for the rig (a DAQ driver
could replace it on the same topics).

Publishes /beam/sensor_voltage (v_s = alpha q) and /beam/modal_state
([q; qdot]); in lockstep also /clock. Subscribes /beam/actuator_voltage and
/beam/disturbance. The state advances with the exact ZOH matrices of
model.BeamModel.discretize, as in simulation.simulate.

lockstep: sample k is published, then the plant waits for exactly one
actuator and one disturbance message (reliable, keep-all: the n-th message on
each topic belongs to sample n) before it advances to k+1. A node that does
not answer within ``step_timeout`` ends the run with an error naming it.

realtime: a wall-clock loop at the sample rate. Each period, the plant
advances holding the newest actuator command that arrived before the tick
(zero-order hold); a command for step k that had not arrived by tick k+1 is a
deadline miss. A watchdog zeroes the actuation after ``watchdog_timeout``
without commands and lifts it when they return.

The run's end (or failure) is announced on /beam/plant_status (latched JSON),
so the recorder can drain and close its bag.
"""
from __future__ import annotations

import json
import sys
import time
from collections import deque

import numpy as np

from .. import topics
from ..node_params import PLANT_NODE, node_table
from ..qos import data_qos, latched_qos
from ..simulation import DiscretePlant, sample_time_ns
from .common import (ArrayPublisher, DropCounter, FastSpinner, apply_realtime_priority, declare_specs,
                     finite_array, install_validator, run_node)

STATUS_TOPIC = '/beam/plant_status'
RECORDER_STATUS_TOPIC = '/beam/recorder_status'

SUMMARY = ('Galerkin modal beam with piezo patches: publishes sensor voltages and the modal '
           'state, applies actuator voltages and the disturbance (lockstep or real time).')

def plant_specs():
    return node_table(PLANT_NODE)


class PlantNode:
    def __init__(self, argv):
        import rclpy
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64MultiArray, String
        from ..model import BeamModel

        self.node = node = Node(PLANT_NODE)
        self.specs = plant_specs()
        p = declare_specs(node, self.specs)
        self.p = p
        self.model = BeamModel(p, source=PLANT_NODE)
        self.rate = p['sample_rate']
        self.plant = DiscretePlant(self.model, self.rate)
        self.N, self.Na, self.Ns = self.model.n_modes, self.model.n_actuators, self.model.n_sensors
        self.n_steps = int(round(p['duration'] * self.rate)) if p['duration'] > 0 else None
        self.lockstep = p['mode'] == 'lockstep'
        install_validator(node, self.specs, apply=self._apply)

        self.k = 0
        self.exit_code = 0
        self.done = False
        qos = data_qos(p['qos_depth'])
        self.sensor_pub = ArrayPublisher(node, topics.SENSOR,
                                         topics.layout(topics.SENSOR, n_sensors=self.Ns), qos)
        self.state_pub = ArrayPublisher(node, topics.MODAL_STATE,
                                        topics.layout(topics.MODAL_STATE, n_modes=self.N), qos)
        self.clock_pub = node.create_publisher(Clock, topics.CLOCK, qos) if self.lockstep else None
        self._clock_msg = Clock()
        self.status_pub = node.create_publisher(String, STATUS_TOPIC, latched_qos())
        self._String = String
        self.act_drops = DropCounter(node, topics.ACTUATOR)
        self.dist_drops = DropCounter(node, topics.DISTURBANCE)
        self.act_queue: deque = deque()
        self.dist_queue: deque = deque()
        self.act_sub = node.create_subscription(Float64MultiArray, topics.ACTUATOR, self._on_actuator, qos)
        self.dist_sub = node.create_subscription(Float64MultiArray, topics.DISTURBANCE,
                                                 self._on_disturbance, qos)
        self.recorder_ready = not p['wait_for_recorder']
        if p['wait_for_recorder']:
            self.rec_sub = node.create_subscription(String, RECORDER_STATUS_TOPIC, self._on_recorder,
                                                    latched_qos())
        # real-time bookkeeping
        cap = self.n_steps if self.n_steps else 1 << 20
        self.sent_ns = np.zeros(cap, dtype=np.int64)
        self.latency_ns = np.full(cap, -1, dtype=np.int64)
        self.n_actuator = 0
        self.deadline_misses = 0
        self.watchdog_trips = 0
        self.v_hold = np.zeros(self.Na)
        self.h_hold = 0.0
        self.last_cmd_ns = None
        self.watchdog_active = False
        self._loop_started = None
        apply_realtime_priority(node, p['realtime_priority'])
        node.get_logger().info(
            f'{self.N} modes, {self.Na} actuators, {self.Ns} sensors, {p["mode"]} at {self.rate:g} Hz; '
            'waiting for controller, disturbance' + (' and recorder' if p['wait_for_recorder'] else ''))
        self._rclpy = rclpy

    # ------------------------------------------------------------ parameters
    def _apply(self, changes):
        for name, value in changes.items():
            self.p[name] = value

    # ------------------------------------------------------------ inputs
    def _on_actuator(self, msg):
        v = finite_array(msg.data, self.Na)
        if v is None:
            self.act_drops.drop(f'expected {self.Na} finite values, got {len(msg.data)}')
            return
        if self.lockstep:
            self.act_queue.append(v)
            self._try_advance()
        else:
            now = time.monotonic_ns()
            n = self.n_actuator
            if n < len(self.sent_ns) and self.sent_ns[n]:
                self.latency_ns[n] = now - self.sent_ns[n]
            self.n_actuator += 1
            self.v_hold = np.asarray(v)
            self.last_cmd_ns = now

    def _on_disturbance(self, msg):
        v = finite_array(msg.data, 1)
        if v is None:
            self.dist_drops.drop(f'expected 1 finite value, got {len(msg.data)}')
            return
        if self.lockstep:
            self.dist_queue.append(v[0])
            self._try_advance()
        else:
            self.h_hold = v[0]

    def _on_recorder(self, msg):
        if msg.data.startswith('ready'):
            self.recorder_ready = True

    # ------------------------------------------------------------ stepping
    def _publish_sample(self):
        # The sensor goes first: it starts the controller, the critical path.
        self.sensor_pub.publish(self.plant.sensor_voltages())
        if self.k < len(self.sent_ns):
            self.sent_ns[self.k] = time.monotonic_ns()
        if self.clock_pub is not None:
            t_ns = sample_time_ns(self.k, self.rate)
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            self.clock_pub.publish(self._clock_msg)
        self.state_pub.publish(self.plant.x)
        self._last_publish = time.monotonic()

    def _advance(self, v_a, h):
        self.plant.advance(np.asarray(v_a, dtype=float), h)
        self.k += 1

    def _try_advance(self):
        while self.act_queue and self.dist_queue and not self.done:
            self._advance(self.act_queue.popleft(), self.dist_queue.popleft())
            if self.n_steps is not None and self.k >= self.n_steps:
                self._finish('done')
                return
            self._report_progress()
            self._publish_sample()

    def _report_progress(self):
        if self.p['progress_interval'] and time.monotonic() - self._last_progress >= self.p['progress_interval']:
            self._last_progress = time.monotonic()
            total = self.n_steps if self.n_steps else 0
            print(f'progress {self.k}/{total}', flush=True)

    def _status(self, state: str, **extra):
        body = {'state': state, 'steps': self.k, 'mode': self.p['mode'],
                'dropped': {topics.ACTUATOR: self.act_drops.count,
                            topics.DISTURBANCE: self.dist_drops.count}}
        body.update(extra)
        msg = self._String()
        msg.data = json.dumps(body)
        self.status_pub.publish(msg)
        return body

    def _finish(self, state: str, reason: str = ''):
        self.done = True
        extra = {'reason': reason} if reason else {}
        if not self.lockstep:
            extra['realtime'] = self.realtime_stats()
        if self._loop_started is not None:
            extra['loop_wall_s'] = time.monotonic() - self._loop_started
        body = self._status(state, **extra)
        print('stats ' + json.dumps(body), flush=True)
        if state == 'done':
            self.node.get_logger().info(f'run complete: {self.k} steps')
            if not self.lockstep:
                self.node.get_logger().info('real-time: ' + json.dumps(body['realtime']))
        else:
            self.exit_code = 1
            print(f'{PLANT_NODE}: error: {reason}', file=sys.stderr, flush=True)
        if self.p['progress_interval']:
            print(f'progress {self.k}/{self.n_steps or 0}', flush=True)

    def realtime_stats(self) -> dict:
        n = min(self.k, len(self.latency_ns))
        lat = self.latency_ns[:n]
        got = lat[lat >= 0] / 1e3
        stats = {
            'steps': int(self.k), 'rate_hz': self.rate,
            'deadline_misses': int(self.deadline_misses),
            'deadline_miss_fraction': float(self.deadline_misses / max(self.k, 1)),
            'commands_received': int(self.n_actuator),
            'watchdog_trips': int(self.watchdog_trips),
        }
        if got.size:
            stats.update(latency_us_p50=float(np.percentile(got, 50)),
                         latency_us_p99=float(np.percentile(got, 99)),
                         latency_us_max=float(got.max()))
        return stats

    # ------------------------------------------------------------ main loops
    def _connected(self) -> list[str]:
        """What the plant still waits for before sample 0."""
        missing = []
        # With a recorder, each of the plant's streams has one more reader.
        rec = 1 if self.p['wait_for_recorder'] else 0
        if self.sensor_pub.publisher.get_subscription_count() < 1 + rec:
            missing.append(f'{1 + rec} subscribers on {topics.SENSOR} (controller_node'
                           + (', recorder_node)' if rec else ')'))
        if rec and self.state_pub.publisher.get_subscription_count() < 1:
            missing.append(f'a subscriber on {topics.MODAL_STATE} (recorder_node)')
        if self.act_sub.get_publisher_count() < 1:
            missing.append(f'a publisher on {topics.ACTUATOR} (controller_node)')
        if self.dist_sub.get_publisher_count() < 1:
            missing.append(f'a publisher on {topics.DISTURBANCE} (disturbance_node)')
        if self.lockstep and self.clock_pub.get_subscription_count() < 1 + rec:
            missing.append(f'{1 + rec} subscribers on {topics.CLOCK} (disturbance_node'
                           + (', recorder_node)' if rec else ')'))
        if not self.recorder_ready:
            missing.append('recorder_node to report ready')
        return missing

    def spin(self):
        with FastSpinner(self.node, [self.act_sub, self.dist_sub]) as executor:
            self._spin(executor)

    def _spin(self, executor):
        self._last_progress = time.monotonic()
        deadline = time.monotonic() + self.p['start_timeout']
        while self._rclpy.ok():
            missing = self._connected()
            if not missing:
                break
            if time.monotonic() > deadline:
                self._finish('failed', 'graph not connected after '
                             f'{self.p["start_timeout"]:g} s: waiting for ' + '; '.join(missing))
                self._linger(executor)
                return
            executor.spin_once(0.05)
        settle_end = time.monotonic() + self.p['start_settle']
        while self._rclpy.ok() and time.monotonic() < settle_end:
            executor.spin_once(0.02)
        self._status('running', start_wall_ns=time.time_ns())
        self._loop_started = time.monotonic()
        self.node.get_logger().info(f'graph connected; running {self.p["mode"]} at {self.rate:g} Hz'
                                    + (f' for {self.n_steps} steps' if self.n_steps else ''))
        if self.lockstep:
            self._spin_lockstep(executor)
        else:
            self._spin_realtime(executor)
        self._linger(executor)

    def _linger(self, executor):
        # Keep serving briefly so the latched status reaches late readers.
        end = time.monotonic() + 0.3
        while self._rclpy.ok() and time.monotonic() < end:
            executor.spin_once(0.05)

    def _spin_lockstep(self, executor):
        self._publish_sample()
        while self._rclpy.ok() and not self.done:
            executor.spin_once(0.1)
            if self.done:
                break
            waited = time.monotonic() - self._last_publish
            if waited > self.p['step_timeout']:
                who = []
                if not self.act_queue:
                    who.append(f'controller_node (no {topics.ACTUATOR})')
                if not self.dist_queue:
                    who.append(f'disturbance_node (no {topics.DISTURBANCE})')
                self._finish('failed', f'step {self.k}: no answer from {" and ".join(who)} '
                                       f'within step_timeout = {self.p["step_timeout"]:g} s')

    def _spin_realtime(self, executor):
        period_ns = int(round(1e9 / self.rate))
        next_tick = time.monotonic_ns()
        self._publish_sample()
        next_tick += period_ns
        while self._rclpy.ok() and not self.done:
            # Serve callbacks until the next tick, then advance with what has arrived.
            while True:
                remaining = next_tick - time.monotonic_ns()
                if remaining <= 0:
                    break
                executor.spin_once(remaining / 1e9)
            now = time.monotonic_ns()
            if self.n_actuator < self.k + 1:
                self.deadline_misses += 1
            wd = int(self.p['watchdog_timeout'] * 1e9)
            last = self.last_cmd_ns if self.last_cmd_ns is not None else self.sent_ns[0]
            if now - last > wd:
                if not self.watchdog_active:
                    self.watchdog_active = True
                    self.watchdog_trips += 1
                    self.node.get_logger().warning(
                        f'watchdog: no {topics.ACTUATOR} for {(now - last) / 1e6:.1f} ms '
                        f'(> {self.p["watchdog_timeout"] * 1e3:g} ms); actuation set to zero')
                v_a = np.zeros(self.Na)
            else:
                if self.watchdog_active:
                    self.watchdog_active = False
                    self.node.get_logger().info('watchdog: commands are back; actuation restored')
                v_a = self.v_hold
            self._advance(v_a, self.h_hold)
            if self.n_steps is not None and self.k >= self.n_steps:
                self._finish('done')
                return
            self._report_progress()
            self._publish_sample()
            next_tick += period_ns
            if now - next_tick > 10 * period_ns:
                next_tick = now + period_ns  # overrun: do not try to catch up in a burst


def main(argv=None):
    return run_node(PLANT_NODE, SUMMARY, plant_specs, PlantNode, argv)


if __name__ == '__main__':
    sys.exit(main())

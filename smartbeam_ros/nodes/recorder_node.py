"""recorder_node: records topics into a rosbag2-compatible MCAP bag (bag.BagWriter).

Raw (serialized) subscriptions: the CDR bytes go into the bag untouched, as
rosbag2 does; log time is the node's receive time (simulated time with
use_sim_time), publish time the sender's source timestamp. Once every
recorded topic has a matched publisher it reports ``ready`` on
/beam/recorder_status (latched), which a plant with wait_for_recorder waits
for. When the plant announces the end of its run on /beam/plant_status, the
recorder drains what is still in flight, closes the bag and exits; SIGINT or
SIGTERM also close the bag cleanly.
"""
from __future__ import annotations

import json
import os
import sys
import time

from .. import topics
from ..node_params import RECORDER_NODE, node_table
from ..params import ConfigError
from ..qos import data_qos, latched_qos
from .common import FastSpinner, declare_specs, install_validator, run_node, steady_clock
from .plant_node import RECORDER_STATUS_TOPIC, STATUS_TOPIC

SUMMARY = 'Records the beam topics into a rosbag2-compatible MCAP bag directory.'

# Topics with one message per sample: after the plant's "done" the recorder
# waits until it holds that many (lockstep) before closing.
_PER_SAMPLE = (topics.SENSOR, topics.MODAL_STATE, topics.ACTUATOR, topics.DISTURBANCE,
               topics.DIAGNOSTICS)


def recorder_specs():
    return node_table(RECORDER_NODE)


class RecorderNode:
    def __init__(self, argv):
        from rclpy.node import Node
        from std_msgs.msg import String
        from ..bag import BagWriter
        from ..msgs import message_class

        self.node = node = Node(RECORDER_NODE)
        self.specs = recorder_specs()
        p = declare_specs(node, self.specs)
        install_validator(node, self.specs)
        if not p['output']:
            p['output'] = time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
        if os.path.lexists(p['output']):
            raise ConfigError(f'{RECORDER_NODE}: parameter output = {p["output"]!r} is invalid '
                              '(it exists); allowed: a bag directory path that does not exist yet')
        unknown = [t for t in p['topics'] if t not in topics.TOPIC_TYPES]
        if unknown:
            raise ConfigError(f'{RECORDER_NODE}: parameter topics = {p["topics"]!r} is invalid '
                              f'({unknown[0]} is not a known topic); allowed: '
                              + ', '.join(topics.TOPIC_TYPES))
        run_config = json.loads(p['run_config']) if p['run_config'] else {}
        self.writer = BagWriter(p['output'], chunk_size=p['chunk_size'],
                                chunk_duration=p['chunk_duration'], metadata=run_config)
        self.counts = {}
        self.subs = []
        qos = data_qos(p['qos_depth'])
        for name in p['topics']:
            type_name = topics.TOPIC_TYPES[name]
            self.writer.add_topic(name, type_name, qos=qos)
            self.counts[name] = 0
            sub = node.create_subscription(message_class(type_name), name, self._callback(name),
                                           qos, raw=True)
            self.subs.append((name, sub))
        from rosgraph_msgs.msg import Clock
        self._use_sim_time = bool(node.get_parameter('use_sim_time').value)
        self._sim_ns = 0
        self.clock_sub = node.create_subscription(Clock, topics.CLOCK, self._on_clock, qos)
        self.ready_pub = node.create_publisher(String, RECORDER_STATUS_TOPIC, latched_qos())
        self.status_sub = node.create_subscription(String, STATUS_TOPIC, self._on_status, latched_qos())
        self._String = String
        self.ready = False
        self.plant_status = None
        self.exit_code = 0
        self.closed = False
        # Steady clock: with use_sim_time the ROS clock stands still until the
        # plant starts, and the plant waits for this very check.
        self.ready_timer = node.create_timer(0.05, self._check_ready, clock=steady_clock())
        # Writes close a chunk every chunk_duration; this also bounds the loss
        # by wall time when the topics go quiet.
        self.flush_timer = node.create_timer(p['chunk_duration'], self._flush_idle,
                                             clock=steady_clock())
        node.get_logger().info(f'recording {", ".join(p["topics"])} to {p["output"]}')

    def _callback(self, name):
        writer, counts = self.writer, self.counts

        def on_message(data, info):
            counts[name] += 1
            writer.write(name, data, self._now_ns(), info['source_timestamp'])
        return on_message

    def _on_clock(self, msg):
        self._sim_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec

    def _now_ns(self) -> int:
        # Receive time, as rosbag2 stamps it: simulated with use_sim_time, else wall clock.
        return self._sim_ns if self._use_sim_time else time.time_ns()

    def _check_ready(self):
        if self.ready:
            return
        if all(sub.get_publisher_count() >= 1 for _, sub in self.subs):
            self.ready = True
            msg = self._String()
            msg.data = 'ready'
            self.ready_pub.publish(msg)
            self.node.get_logger().info('all recorded topics connected')

    def _flush_idle(self):
        if not self.closed and self.writer.message_count > self.writer.flushed_message_count:
            self.writer.flush()

    def _on_status(self, msg):
        try:
            status = json.loads(msg.data)
        except ValueError:
            return
        if status.get('state') in ('done', 'failed'):
            self.plant_status = status

    def spin(self):
        with FastSpinner(self.node, [self.clock_sub] + [sub for _, sub in self.subs]) as executor:
            self._spin(executor)

    def _spin(self, executor):
        import rclpy
        while rclpy.ok() and self.plant_status is None:
            executor.spin_once(0.1)
            # Take messages in batches: waking for every single one costs the
            # whole graph more CPU than recording it (queues are keep-all).
            time.sleep(0.002)
        if self.plant_status is None:
            return
        # Drain: in lockstep every per-sample topic ends with exactly `steps` messages.
        steps = int(self.plant_status.get('steps', 0))
        lockstep = self.plant_status.get('mode') == 'lockstep'
        deadline = time.monotonic() + 10.0
        last_total, idle_since = -1, time.monotonic()
        while rclpy.ok() and time.monotonic() < deadline:
            executor.spin_once(0.02)
            total = sum(self.counts.values())
            if lockstep and all(self.counts[t] >= steps for t in self.counts if t in _PER_SAMPLE):
                break
            if total != last_total:
                last_total, idle_since = total, time.monotonic()
            elif not lockstep and time.monotonic() - idle_since > 0.5:
                break
        if lockstep:
            short = {t: n for t, n in self.counts.items() if t in _PER_SAMPLE and n != steps}
            if short:
                # Never silent: a lockstep bag must hold every sample of every stream.
                self.plant_status['recorder_error'] = f'expected {steps} messages per topic, got {short}'
                self.node.get_logger().error(self.plant_status['recorder_error'])
                self.exit_code = 1
        self.writer.add_metadata('plant_status', self.plant_status)
        if self.plant_status.get('state') != 'done':
            self.exit_code = 1

    def close(self):
        if not self.closed:
            self.closed = True
            self.writer.close()
            self.node.get_logger().info(
                'bag closed: ' + ', '.join(f'{t} {n}' for t, n in self.counts.items()))


def main(argv=None):
    return run_node(RECORDER_NODE, SUMMARY, recorder_specs, RecorderNode, argv)


if __name__ == '__main__':
    sys.exit(main())

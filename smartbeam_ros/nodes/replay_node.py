"""replay_node: play a bag back onto its recorded topics, as `ros2 bag play` does.

Each message is published (as its recorded CDR bytes) at
``start + (log_time - first_log_time - start_offset) / rate`` on its recorded
topic and type. Options: rate, loop, topic selection, start offset, and an
optional /clock carrying bag time (published just before each message, so a
use_sim_time subscriber sees the recorded time). With
``topics: [/beam/sensor_voltage]`` it drives a live controller_node from a
recording.

QoS: reliable, volatile, keep-last 1000 (ros2 bag play uses the recorded
offer with depth 10; the deeper queue keeps a slow Python subscriber from
losing samples at 1 kHz).
"""
from __future__ import annotations

import sys
import time

from ..params import ConfigError, ParamSpec, spec_table
from ..runconfig import REPLAY_NODE
from .common import declare_specs, install_validator, run_node

SUMMARY = 'Plays a rosbag2 MCAP bag back onto its recorded topics at the recorded timing.'

ALL_TOPICS = '*'

REPLAY_PARAMS = spec_table([
    ParamSpec('bag', '', 'string', 'Bag directory (or .mcap file) to play'),
    ParamSpec('rate', 1.0, 'double', 'Playback speed factor (2.0 plays twice as fast)', '',
              low=0.0, low_open=True, high=1000.0),
    ParamSpec('loop', False, 'bool', 'Start again from the beginning when the bag ends'),
    ParamSpec('topics', [ALL_TOPICS], 'string_array',
              f'Topics to play ({ALL_TOPICS!r}: every recorded topic)', min_len=1),
    ParamSpec('clock', False, 'bool', 'Publish /clock (rosgraph_msgs/Clock) with the bag time'),
    ParamSpec('start_offset', 0.0, 'double', 'Skip this much of the bag at the start', 's', low=0.0),
    ParamSpec('wait_for_subscribers', 0, 'int',
              'Wait until every played topic has at least this many subscribers before starting',
              low=0, high=100),
    ParamSpec('wait_timeout', 30.0, 'double', 'How long to wait for those subscribers', 's',
              low=0.0, low_open=True),
])


def replay_specs():
    return REPLAY_PARAMS


def replay_qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class ReplayNode:
    def __init__(self, argv):
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from ..bag import BagError, BagReader
        from ..msgtypes import message_class

        self.node = node = Node(REPLAY_NODE)
        self.p = p = declare_specs(node, REPLAY_PARAMS, read_only=set(REPLAY_PARAMS))
        install_validator(node, REPLAY_PARAMS)
        if not p['bag']:
            raise ConfigError(f"{REPLAY_NODE}: parameter bag = '' is invalid; allowed: a bag directory")
        try:
            self.reader = BagReader(p['bag'])
        except BagError as exc:
            raise ConfigError(str(exc)) from None
        recorded = self.reader.topics
        wanted = list(recorded) if ALL_TOPICS in p['topics'] else p['topics']
        missing = [t for t in wanted if t not in recorded]
        if missing:
            raise ConfigError(f'{REPLAY_NODE}: parameter topics = {p["topics"]!r} is invalid '
                              f'({missing[0]} is not in {p["bag"]}); allowed: '
                              + ', '.join(recorded))
        self.topics = wanted
        self.pubs = {t: node.create_publisher(message_class(recorded[t]), t, replay_qos())
                     for t in wanted}
        self.clock_pub = None
        if p['clock']:
            self.clock_pub = node.create_publisher(
                Clock, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
            self._clock = Clock()
        self.exit_code = 0
        self.published = 0

    def _wait_for_subscribers(self, executor):
        need = self.p['wait_for_subscribers']
        if not need:
            return
        deadline = time.monotonic() + self.p['wait_timeout']
        while any(pub.get_subscription_count() < need for pub in self.pubs.values()):
            if time.monotonic() > deadline:
                raise ConfigError(f'{REPLAY_NODE}: fewer than {need} subscriber(s) on '
                                  f'{", ".join(self.topics)} after {self.p["wait_timeout"]:g} s')
            executor.spin_once(timeout_sec=0.05)

    def spin(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor()
        executor.add_node(self.node)
        self._wait_for_subscribers(executor)
        rate, offset_ns = self.p['rate'], int(self.p['start_offset'] * 1e9)
        while rclpy.ok():
            first = None
            start = time.monotonic_ns()
            for topic, data, log_ns, _pub_ns in self.reader.messages(self.topics):
                if first is None:
                    first = log_ns
                rel = log_ns - first - offset_ns
                if rel < 0:
                    continue
                due = start + int(rel / rate)
                while True:
                    wait = due - time.monotonic_ns()
                    if wait <= 0:
                        break
                    time.sleep(min(wait / 1e9, 0.05))
                    if not rclpy.ok():
                        return
                if self.clock_pub is not None:
                    self._clock.clock.sec, self._clock.clock.nanosec = divmod(log_ns, 1_000_000_000)
                    self.clock_pub.publish(self._clock)
                self.pubs[topic].publish(data)
                self.published += 1
            if not self.p['loop']:
                break
        # Let reliable readers fetch the last samples before the node goes away.
        end = time.monotonic() + 0.5
        while rclpy.ok() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        self.node.get_logger().info(f'replayed {self.published} messages')


def main(argv=None):
    return run_node(REPLAY_NODE, SUMMARY, replay_specs, ReplayNode, argv)


if __name__ == '__main__':
    sys.exit(main())

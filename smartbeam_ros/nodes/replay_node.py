"""replay_node: play a bag back onto its recorded topics, as `ros2 bag play` does.

Each message is published (as its recorded CDR bytes) at
``start + (log_time - first_log_time - start_offset) / rate`` on its recorded
topic and type. Options: rate, loop, topic selection, start offset, and an
optional /clock carrying bag time (published just before each message, so a
use_sim_time subscriber sees the recorded time). With
``topics: [/beam/sensor_voltage]`` it drives a live controller_node from a
recording.

QoS: ``qos.replay_qos`` (reliable, volatile, keep-last 1000).
"""
from __future__ import annotations

import sys
import time

from ..node_params import ALL_TOPICS, REPLAY_NODE, node_table
from ..params import ConfigError
from ..qos import clock_qos, replay_qos
from .common import run_node, running
from .parameters import install_validator, make_node

SUMMARY = 'Plays a rosbag2 MCAP bag back onto its recorded topics at the recorded timing.'

def replay_specs():
    return node_table(REPLAY_NODE)


class ReplayNode:
    def __init__(self, argv):
        from rosgraph_msgs.msg import Clock
        from ..bag import BagError, BagReader
        from ..msgs import message_class

        specs = replay_specs()
        self.node, p = make_node(REPLAY_NODE, argv, specs)
        self.p = p
        node = self.node
        install_validator(node, specs)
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
            self.clock_pub = node.create_publisher(Clock, '/clock', clock_qos())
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
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor()
        executor.add_node(self.node)
        self._wait_for_subscribers(executor)
        rate, offset_ns = self.p['rate'], int(self.p['start_offset'] * 1e9)
        while running(self.node):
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
                    if not running(self.node):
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
        while self.node.context.ok() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        self.node.get_logger().info(f'replayed {self.published} messages')


def main(argv=None):
    return run_node(REPLAY_NODE, SUMMARY, replay_specs, ReplayNode, argv)


if __name__ == '__main__':
    sys.exit(main())

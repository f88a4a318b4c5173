"""disturbance_node: the force h(t) on /beam/disturbance (impulse, sine or none).

trigger = clock (lockstep): one value per /clock tick, h evaluated at exactly
the tick's time, so the graph sees the same h(k) as the in-process
simulation. trigger = timer (real time): a wall-clock loop at publish_rate,
t measured from the first tick; the plant holds the newest value.
The force law itself is disturbance.Disturbance; its parameters can be
changed while running (validated, then used from the next value on).
"""
from __future__ import annotations

import sys
import time

from .. import topics
from ..node_params import DISTURBANCE_NODE, node_table
from ..qos import data_qos
from .common import ArrayPublisher, FastSpinner, declare_specs, install_validator, run_node

SUMMARY = 'Disturbance force h(t) (impulse, sine, none) for the beam, per /clock tick or on a timer.'


def disturbance_specs():
    return node_table(DISTURBANCE_NODE)


class DisturbanceNode:
    def __init__(self, argv):
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from ..disturbance import Disturbance, DISTURBANCE_PARAMS

        self.node = node = Node(DISTURBANCE_NODE)
        self.specs = disturbance_specs()
        self.p = declare_specs(node, self.specs)
        self._Disturbance = Disturbance
        self._force_names = set(DISTURBANCE_PARAMS)
        self.disturbance = Disturbance(self.p)
        install_validator(node, self.specs, check=self._check, apply=self._apply)
        qos = data_qos(self.p['qos_depth'])
        self.pub = ArrayPublisher(node, topics.DISTURBANCE, topics.layout(topics.DISTURBANCE), qos)
        if self.p['trigger'] == 'clock':
            self.sub = node.create_subscription(Clock, topics.CLOCK, self._on_clock, qos)
        node.get_logger().info(f'disturbance: {self.disturbance.describe()}')

    def spin(self):
        if self.p['trigger'] == 'clock':
            with FastSpinner(self.node, [self.sub]) as spinner:
                spinner.spin()
            return
        # Wall-clock loop with absolute deadlines (an rclpy timer through the
        # executor costs more and drifts); services are still served.
        period = int(round(1e9 / self.p['publish_rate']))
        t0 = next_tick = time.monotonic_ns()
        with FastSpinner(self.node, []) as spinner:
            while self.node.context.ok():
                now = time.monotonic_ns()
                if now < next_tick:
                    spinner.spin_once((next_tick - now) / 1e9)
                    continue
                self.pub.publish([self.disturbance.value((now - t0) * 1e-9)])
                next_tick += period
                if now - next_tick > 10 * period:
                    next_tick = now + period  # overrun: no catch-up burst

    def _candidate(self, changes):
        merged = dict(self.p)
        merged.update(changes)
        return self._Disturbance({k: v for k, v in merged.items() if k in self._force_names})

    def _check(self, changes):
        self._candidate(changes)

    def _apply(self, changes):
        self.disturbance = self._candidate(changes)
        self.p.update(changes)

    def _on_clock(self, msg):
        t = (msg.clock.sec * 1_000_000_000 + msg.clock.nanosec) * 1e-9
        self.pub.publish([self.disturbance.value(t)])


def main(argv=None):
    return run_node(DISTURBANCE_NODE, SUMMARY, disturbance_specs, DisturbanceNode, argv)


if __name__ == '__main__':
    sys.exit(main())

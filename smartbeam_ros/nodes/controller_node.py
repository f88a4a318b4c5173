"""controller_node: PD or PSMC+AAC (or off) on the measured sensor voltages.

Subscribes /beam/sensor_voltage, answers every sample with exactly one
/beam/actuator_voltage message (and one /beam/controller_diagnostics row:
proxy error, sliding force, compensator output, saturation, modal command).
The control law is controllers.ModalController with the node's own copy of
the beam model, so a mismatched model is a parameter file away.

``controller_type`` and every gain can be set while running through the
standard parameter service; a change is validated as a whole (rejected with
a reason, old value kept) and takes effect at the next sample. Switching
``controller_type`` resets the new law's state (proxy at the measured
position, AAC weights zero); gain changes keep the state.
"""
from __future__ import annotations

import sys

import numpy as np

from .. import topics
from ..node_params import CONTROLLER_NODE, node_table
from ..qos import data_qos
from .common import (ArrayPublisher, DropCounter, FastSpinner, apply_realtime_priority, declare_specs,
                     finite_array, install_validator, run_node)

SUMMARY = ('Modal vibration controller (off, pd, psmc_aac): sensor voltages in, actuator '
           'voltages out, one answer per sample.')


def controller_specs():
    return node_table(CONTROLLER_NODE)


class ControllerNode:
    def __init__(self, argv):
        from rclpy.node import Node
        from std_msgs.msg import Float64MultiArray
        from ..controllers import ModalController
        from ..model import BeamModel

        self.node = node = Node(CONTROLLER_NODE)
        self.specs = controller_specs()
        p = declare_specs(node, self.specs)
        self.model = BeamModel(p, source=CONTROLLER_NODE)
        self.controller = ModalController(self.model, p, 1.0 / p['sample_rate'])
        install_validator(node, self.specs, check=self.controller.validate_changes,
                          apply=self.controller.set_params)
        self.Ns, self.Na = self.model.n_sensors, self.model.n_actuators
        self.N = self.model.n_modes
        qos = data_qos(p['qos_depth'])
        self.act_pub = ArrayPublisher(node, topics.ACTUATOR,
                                      topics.layout(topics.ACTUATOR, n_actuators=self.Na), qos)
        self.diag_pub = ArrayPublisher(node, topics.DIAGNOSTICS,
                                       topics.layout(topics.DIAGNOSTICS, n_modes=self.N), qos)
        self.drops = DropCounter(node, topics.SENSOR)
        self.failures = DropCounter(node, topics.ACTUATOR, what='control step failed for')
        self.sub = node.create_subscription(Float64MultiArray, topics.SENSOR, self._on_sensor, qos)
        self.steps = 0
        apply_realtime_priority(node, p['realtime_priority'])
        node.get_logger().info(f'controller_type = {self.controller.controller_type}')

    def spin(self):
        with FastSpinner(self.node, [self.sub]) as spinner:
            spinner.spin()

    def _on_sensor(self, msg):
        v_s = finite_array(msg.data, self.Ns)
        if v_s is None:
            self.drops.drop(f'expected {self.Ns} finite values, got {len(msg.data)}')
            return
        try:
            v_a = self.controller.step(np.asarray(v_s))
        except ValueError as exc:
            # An unstable loop overflowing: command zero rather than NaN or
            # nothing (in lockstep the plant waits for an answer).
            self.failures.drop(f'{exc}; sent zero actuation')
            v_a = np.zeros(self.Na)
        self.act_pub.publish(v_a)
        d = self.controller.last_diagnostics
        self.diag_pub.publish(np.concatenate([np.asarray(d[row], dtype=float)
                                              for row in topics.DIAGNOSTIC_ROWS]))
        self.steps += 1


def main(argv=None):
    return run_node(CONTROLLER_NODE, SUMMARY, controller_specs, ControllerNode, argv)


if __name__ == '__main__':
    sys.exit(main())

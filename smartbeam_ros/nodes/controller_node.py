"""controller_node: PD or PSMC+AAC (or off) on the measured sensor voltages.

Takes /beam/sensor_voltage from the plant's publishers only (``peers.plant``,
by GID), answers each sample with one /beam/actuator_voltage message and one
/beam/controller_diagnostics row (proxy error, sliding force, compensator,
saturation, modal command), both tagged with the sample they answer. When
several samples are queued (real time under load), it computes from the
newest and skips the older ones, so it never acts on stale data. The control
law is controllers.ModalController with the node's own copy of the beam model.

``controller_type`` and every gain can be set while running through the
standard parameter service; a change is validated as a whole, including the
stability of the sampled closed loop (on the plant's model given in
``stability.plant_model``, else on the controller's own, and saying which),
rejected with a reason (old value kept) or applied from the next sample
computed, which it announces on /beam/parameter_changes with that sample's
index (so a recording shows where every switch took effect, whoever made it).
Switching ``controller_type`` resets the new law's state. The first sample
of a new run (a new run id) resets the whole controller, as a fresh one.

Safe state: on an emergency stop it commands zero from then on (a stop raised
for one run ends with that run; one for no run in particular holds until the
node restarts); when it is
stopped (SIGINT, SIGTERM, SIGHUP, its parent gone) it sends one zero command
(tagged with the sample after the last one it answered) before it exits.
"""
from __future__ import annotations

import json
import sys

import numpy as np

from .. import topics
from ..node_params import CONTROLLER_NODE, MATCH_WAIT_S, node_table
from ..params import ConfigError
from ..qos import data_qos, events_qos
from ..steps import Refused
from .common import FastSpinner, apply_realtime_priority, remind_scheduling, run_node
from .estop import EmergencyStop
from .parameters import install_validator, make_node
from .tagged import Held, TaggedInput, TaggedPublisher, wait_for_readers

SUMMARY = ('Modal vibration controller (off, pd, psmc_aac): sensor voltages in, actuator '
           'voltages out, one answer per sample.')


def controller_specs():
    return node_table(CONTROLLER_NODE)


class ControllerNode:
    def __init__(self, argv):
        from std_msgs.msg import Float64MultiArray
        from ..controllers import ModalController
        from ..model import BeamModel

        self.specs = controller_specs()
        self.node, p = make_node(CONTROLLER_NODE, argv, self.specs)
        node = self.node
        self.model = BeamModel(p, source=CONTROLLER_NODE)
        self.T = 1.0 / p['sample_rate']
        self.controller = ModalController(self.model, p, self.T)
        self.allow_unstable = p['stability.allow_unstable']
        self.plant_model, self.checked_on = self._plant_model(p['stability.plant_model'])
        reason = self._stability_problem(self.controller.params)
        if reason:
            raise ConfigError(reason)
        install_validator(node, self.specs, check=self._check, apply=self._apply)
        self.Ns, self.Na = self.model.n_sensors, self.model.n_actuators
        self.N = self.model.n_modes
        qos = data_qos(p['qos_depth'])
        self.act_pub = TaggedPublisher(node, topics.ACTUATOR,
                                       topics.layout(topics.ACTUATOR, n_actuators=self.Na), qos)
        self.diag_pub = TaggedPublisher(node, topics.DIAGNOSTICS,
                                        topics.layout(topics.DIAGNOSTICS, n_modes=self.N), qos)
        self.sensor = TaggedInput(node, topics.SENSOR, self.Ns, p['peers.plant'])
        self.sub = node.create_subscription(Float64MultiArray, topics.SENSOR, self._on_sensor, qos,
                                            raw=True)
        self.estop = EmergencyStop(node, self._on_estop)
        from std_msgs.msg import String
        self._String = String
        self.changes_pub = node.create_publisher(String, topics.PARAMETER_CHANGES, events_qos())
        self.announce: dict = {}       # accepted changes not yet used for a sample
        self.stopped = False
        self.every_sample = p['queued_samples'] == 'all'
        self.pending = None            # the newest sample of the current batch
        self.last = None               # (k, run) of the last sample answered
        self.wait_for_recorder = p['wait_for_recorder']
        self.live_readers = 1 if p['wait_for_live'] else 0
        self._matched_run = None       # the run whose readers were waited for
        self.skipped = 0
        self.steps = 0
        apply_realtime_priority(node, p['realtime_priority'])
        node.get_logger().info(f'controller_type = {self.controller.controller_type}; stability '
                               f'checks on {self.checked_on}')

    # ------------------------------------------------------------ stability guard
    def _plant_model(self, text: str):
        from ..model import BeamModel
        if not text:
            return self.model, "the controller's own model (no stability.plant_model given)"
        try:
            params = json.loads(text)
            if not isinstance(params, dict):
                raise ValueError('not a JSON object')
            return BeamModel(params, source=f'{CONTROLLER_NODE} stability.plant_model'), "the plant's model"
        except (ValueError, ConfigError) as exc:
            raise ConfigError(f'{CONTROLLER_NODE}: parameter stability.plant_model is invalid ({exc}); '
                              "allowed: a JSON object of the plant's beam.*, piezo.*, load.* "
                              'parameters, or empty') from None

    def _stability_problem(self, params) -> str | None:
        from ..controllers import closed_loop_spectral_radius
        if self.allow_unstable:
            return None
        rho = closed_loop_spectral_radius(self.plant_model, self.model, params, self.T)
        if rho is None or rho < 1.0:
            return None
        kind = params['controller_type']
        names = ('pd.kp', 'pd.kd') if kind == 'pd' else ('psmc.kchi', 'psmc.kd')
        return (f'{CONTROLLER_NODE}: {names[0]} = {params[names[0]]!r}, {names[1]} = {params[names[1]]!r} '
                f'({kind}) at {1.0 / self.T:g} Hz give an unstable sampled loop (spectral radius '
                f'{rho:.4g} >= 1, checked on {self.checked_on}); allowed: gains with spectral radius '
                '< 1, or stability.allow_unstable')

    def _check(self, changes):
        merged = self.controller.validate_changes(changes)
        reason = self._stability_problem(merged)
        if reason:
            raise ConfigError(reason)

    def _apply(self, changes):
        self.controller.set_params(changes)
        self.announce.update(changes)
        self.node.get_logger().info('parameter change accepted, in effect from the next sample: '
                                    + ', '.join(f'{k} = {v!r}' for k, v in changes.items())
                                    + (f' (the last sample computed was {self.last[0]})'
                                       if self.last else ''))

    # ------------------------------------------------------------ samples
    def spin(self):
        with FastSpinner(self.node, [self.sub], on_batch=self._answer) as spinner:
            spinner.spin()

    def _on_sensor(self, raw, info):
        try:
            v_s, k, run, _, _ = self.sensor.take(raw, info)
        except Held:
            return
        except Refused as exc:
            self.sensor.refuse(exc)
            return
        if self.pending is not None:
            if self.every_sample:
                self._answer_pending()
            else:
                self.skipped += 1  # an older sample in the same batch: computing on it would be stale
        self.pending = (np.asarray(v_s), k, run)

    def _answer(self):
        for raw, info in self.sensor.released():
            self._on_sensor(raw, info)
        self._answer_pending()

    def _answer_pending(self):
        if self.pending is None:
            return
        v_s, k, run = self.pending
        self.pending = None
        first_of_run = self.last is None or self.last[1] != run
        if self.last is not None and self.last[1] != run:
            self._new_run(run)
        if self.stopped:
            v_a = np.zeros(self.Na)
        else:
            # Skipped stale samples: the differences span the time that really passed.
            gap = k - self.last[0] if self.last is not None and self.last[1] == run and k > self.last[0] else 1
            try:
                v_a = self.controller.step(v_s, gap)
            except ValueError as exc:
                # An unstable loop overflowing: command zero rather than NaN or
                # nothing (in lockstep the plant waits for an answer).
                self.sensor.drops.drop(f'control step failed ({exc}); sent zero actuation', 'failed')
                v_a = np.zeros(self.Na)
        if self.wait_for_recorder and run != self._matched_run:
            # the plant and the recorder read the command, the recorder the diagnostics (and
            # a live view both)
            self._matched_run = run
            live = self.live_readers
            wait_for_readers(self.node, [(self.act_pub, 2 + live), (self.diag_pub, 1 + live)],
                             MATCH_WAIT_S)
        self.act_pub.publish(v_a, k, run)
        self.diag_pub.publish(self.controller.last_diagnostics_array.ravel(), k, run)
        self.last = (k, run)
        self.steps += 1
        if first_of_run:
            remind_scheduling(self.node)   # after the answer: not on the sample's path
        if self.announce:
            msg = self._String()
            msg.data = topics.parameter_change_message(CONTROLLER_NODE, run, k, self.announce)
            self.changes_pub.publish(msg)
            if k > 0:   # k = 0 is the run's configuration, not a change
                self.node.get_logger().info(f'run {run}: in effect from sample {k}: ' + ', '.join(
                    f'{name} = {value!r}' for name, value in self.announce.items()))
            self.announce = {}

    def _new_run(self, run: str) -> None:
        """A graph that stays up: the next run starts from rest, as a fresh controller would."""
        self.controller.reset()
        stop = self.estop.request
        if self.stopped and stop is not None and stop.get('run') and stop.get('run') != run:
            self.stopped = False
            self.estop.rearm()
            self.node.get_logger().info(f'run {run}: the emergency stop of run {stop["run"]} ended '
                                        'with it')
        self.node.get_logger().info(f'run {run}: controller reset')

    def _on_estop(self, request: dict):
        self.stopped = True
        self.node.get_logger().error(f'emergency stop from {request.get("source")}: '
                                     f'{request.get("reason")}; commanding zero')

    def close(self):
        # The safe state: one zero command for the sample after the last one answered.
        if self.last is not None and self.node.context.ok():
            k, run = self.last
            self.act_pub.publish(np.zeros(self.Na), k + 1, run)
            try:
                from rclpy.duration import Duration
                self.act_pub.publisher.wait_for_all_acked(Duration(seconds=1.0))
            except Exception:  # noqa: BLE001 - best effort at shutdown
                pass
        if self.skipped:
            self.node.get_logger().info(f'{self.skipped} stale sensor samples skipped')


def main(argv=None):
    return run_node(CONTROLLER_NODE, SUMMARY, controller_specs, ControllerNode, argv)


if __name__ == '__main__':
    sys.exit(main())

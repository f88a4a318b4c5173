"""disturbance_node: the force h(t) on /beam/disturbance (impulse, sine or none).

Its time base is the plant's: t = 0 is the plant's sample 0 in every mode, and
each value is tagged with the sample k it is for (h(t_k), t_k =
simulation.sample_time_ns(k, rate)), so the recorded /beam/disturbance lines
up with the samples it acted on. The run id, the rate and (in real time) the
wall-clock time of sample 0 come from the plant's latched 'running' status;
nothing is published before it, and publishing stops when the plant's run
ends.

trigger = clock (lockstep): the /clock ticks of the plant pace the values.
The force does not depend on the beam, so h(t_k) goes out ahead of the plant,
up to ``lookahead`` samples past the newest tick (topped up in batches, half a
look-ahead at a time), and the plant never waits for this node; the values
stop short of the next hold the plant's 'running' status lists
(``hold_before``), so a parameter change made during a hold takes effect
exactly at the held sample. lookahead = 0 answers each tick with the value of
its own sample. trigger = timer (real time): h(t_k) is
published realtime_lead (200 ms) ahead of sample k on the plant's clock; the
plant keeps the values by sample and applies h(k) at the tick that ends
sample k, so a disturbance node that is scheduled late by less than that
still acts on time. A force parameter change then takes effect about
realtime_lead after it is accepted. The force law itself is
disturbance.Disturbance; its parameters can be changed while running
(validated, then used from the next value not yet published, whose sample
index it announces on /beam/parameter_changes).
"""
from __future__ import annotations

import json
import sys
import time

from .. import topics
from ..node_params import DISTURBANCE_NODE, MATCH_WAIT_S, node_table
from ..qos import data_qos, events_qos, latched_qos
from ..simulation import sample_time_ns
from ..steps import PeerFilter
from .common import FastSpinner, apply_realtime_priority, remind_scheduling, run_node, running
from .parameters import install_validator, make_node
from .tagged import Drops, TaggedPublisher, wait_for_readers

SUMMARY = 'Disturbance force h(t) (impulse, sine, none) for the beam, per /clock tick or on a timer.'

_ENDED = ('done', 'failed', 'stopped')


def disturbance_specs():
    return node_table(DISTURBANCE_NODE)


class DisturbanceNode:
    def __init__(self, argv):
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import String
        from ..disturbance import DISTURBANCE_PARAMS, Disturbance

        self.specs = disturbance_specs()
        self.node, self.p = make_node(DISTURBANCE_NODE, argv, self.specs)
        node = self.node
        self._Disturbance = Disturbance
        self._force_names = set(DISTURBANCE_PARAMS)
        self.disturbance = Disturbance(self.p)
        install_validator(node, self.specs, check=self._check, apply=self._apply)
        # In real time the force is part of the loop: scheduled late, its values miss their samples.
        apply_realtime_priority(node, self.p['realtime_priority'])
        qos = data_qos(self.p['qos_depth'])
        self.pub = TaggedPublisher(node, topics.DISTURBANCE, topics.layout(topics.DISTURBANCE), qos)
        self._String = String
        self.changes_pub = node.create_publisher(String, topics.PARAMETER_CHANGES, events_qos())
        self.announce: dict = {}   # accepted changes not yet used for a value
        self.plant = PeerFilter(topics.CLOCK, self.p['peers.plant'])
        self.clock_drops = Drops(node, topics.CLOCK)
        self.run: dict | None = None     # the plant's 'running' status
        self._k_next = 0                 # the first sample whose value is not published yet
        self._holds: list[int] = []      # the samples the plant holds before (lockstep)
        self._early: list[int] = []      # /clock ticks that arrived before it
        self._unnamed: list = []         # ticks of a publisher discovery has not named yet
        self.subs = []
        if self.p['trigger'] == 'clock':
            self.subs.append(node.create_subscription(Clock, topics.CLOCK, self._on_clock, qos))
        self.status_sub = node.create_subscription(String, topics.PLANT_STATUS, self._on_status,
                                                   latched_qos())
        self._next_peer_refresh = 0.0
        node.get_logger().info(f'disturbance: {self.disturbance.describe()}')

    # ------------------------------------------------------------ the plant's run
    def _on_status(self, msg):
        try:
            status = json.loads(msg.data)
        except ValueError:
            return
        if not isinstance(status, dict):
            return
        if status.get('state') == 'running':
            if self.run is not None and status.get('run') == self.run.get('run'):
                return   # the same run resumed after a hold: nothing starts again
            if self.p['wait_for_recorder']:
                # before any value of the run: the plant and the recorder read the force (and
                # a live view)
                live = 1 if self.p['wait_for_live'] else 0
                wait_for_readers(self.node, [(self.pub, 2 + live)], MATCH_WAIT_S)
            self.run = status
            self._k_next = 0
            remind_scheduling(self.node)
            # A plant that does not list its holds has none this node could stop short of.
            self._holds = sorted(int(k) for k in status.get('hold_before') or () if int(k) > 0)
            early, self._early = self._early, []
            for t_ns in early:  # ticks that came before the status did (topics are not ordered)
                self._on_tick(t_ns)
        elif status.get('state') in _ENDED and self.run and status.get('run') == self.run.get('run'):
            self.run = None  # the run is over: publish nothing more

    def _publish(self, k: int) -> None:
        rate = float(self.run['rate'])
        t = sample_time_ns(k, rate) * 1e-9
        self.pub.publish([self.disturbance.value(t)], k, self.run['run'])
        if self.announce:
            msg = self._String()
            msg.data = topics.parameter_change_message(DISTURBANCE_NODE, self.run['run'], k,
                                                       self.announce)
            self.changes_pub.publish(msg)
            if k > 0:   # k = 0 is the run's configuration, not a change
                self.node.get_logger().info(f"run {self.run['run']}: in effect from sample {k}: " + ', '.join(
                    f'{name} = {value!r}' for name, value in self.announce.items()))
            self.announce = {}

    # ------------------------------------------------------------ lockstep
    def _on_clock(self, msg, info):
        gid = bytes(info['publisher_gid']['data'])
        if not self.plant.accepts(gid):
            self._refresh_peers()
            if not self.plant.accepts(gid):
                if self.plant.unresolved(gid) and len(self._unnamed) < 10_000:
                    self._unnamed.append((msg, info))  # answered once discovery names it
                    return
                name = self.plant.refuse(gid)
                self.clock_drops.drop(f'from foreign publisher {name}', 'foreign')
                return
        t_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        if self.run is None:
            if len(self._early) < 1000:
                self._early.append(t_ns)
            return
        self._on_tick(t_ns)

    def _on_tick(self, t_ns: int) -> None:
        rate = float(self.run['rate'])
        k = int(round(t_ns * rate / 1e9))
        if sample_time_ns(k, rate) != t_ns:
            self.clock_drops.drop(f'{t_ns} ns is not a sample time at {rate:g} Hz', 'not a sample')
            return
        if k > self._k_next:
            # The plant publishes sample k only after stepping on h(k - 1): a tick ahead of the
            # values sent is not of this run (a late one of the run before, or a foreign clock).
            self.clock_drops.drop(f'tick for sample {k} before h({self._k_next}) was sent', 'ahead')
            return
        lookahead = self.p['lookahead']
        if self._k_next - k > lookahead // 2:
            return   # still far enough ahead: top up in batches, not one value per tick
        last = k + lookahead
        hold = next((h for h in self._holds if h > k), None)
        if hold is not None:
            last = min(last, hold - 1)   # the held sample goes out after the hold's changes
        n = self.run.get('n_steps')
        if n is not None:
            last = min(last, int(n) - 1)
        # The plant takes every sample exactly once and in order: from the first not sent.
        while self._k_next <= last and self.run is not None:
            self._publish(self._k_next)
            self._k_next += 1

    def _refresh_peers(self):
        now = time.monotonic()
        if now < self._next_peer_refresh:
            return
        self._next_peer_refresh = now + 0.2
        infos = self.node.get_publishers_info_by_topic(topics.CLOCK)
        self.plant.update((i.node_name, i.node_namespace, bytes(i.endpoint_gid)) for i in infos)

    # ------------------------------------------------------------ loops
    def spin(self):
        with FastSpinner(self.node, self.subs) as spinner:
            if self.p['trigger'] == 'clock':
                while running(self.node):
                    spinner.spin_once(0.05)
                    if self.run is None or self._unnamed:
                        self._refresh_peers()
                    if self._unnamed and not any(self.plant.unresolved(bytes(i['publisher_gid']['data']))
                                                 for _, i in self._unnamed):
                        ticks, self._unnamed = self._unnamed, []
                        for msg, info in ticks:
                            self._on_clock(msg, info)
                return
            self._spin_timer(spinner)

    def _spin_timer(self, spinner):
        # Absolute deadlines on the plant's clock: h(k) one period ahead of sample k.
        while running(self.node):
            if self.run is None:
                spinner.spin_once(0.05)
                continue
            rate = float(self.run['rate'])
            period = 1e9 / rate
            k = self._k_next
            n = self.run.get('n_steps')
            if n is not None and k >= n:
                spinner.spin_once(0.05)
                continue
            due = int(self.run['t0_wall_ns'] + (k - self._lead(rate, self.p['realtime_lead'])) * period)
            wait = due - time.time_ns()
            if wait > 0:
                spinner.spin_once(wait / 1e9)
                continue
            self._publish(k)
            self._k_next = k + 1

    @staticmethod
    def _lead(rate: float, lead_s: float) -> int:
        """Real time: h(k) goes out this many samples ahead of sample k."""
        return max(1, int(round(lead_s * rate)))

    # ------------------------------------------------------------ parameters
    def _candidate(self, changes):
        merged = dict(self.p)
        merged.update(changes)
        return self._Disturbance({k: v for k, v in merged.items() if k in self._force_names})

    def _check(self, changes):
        self._candidate(changes)

    def _apply(self, changes):
        self.disturbance = self._candidate(changes)
        self.p.update(changes)
        force = {k: v for k, v in changes.items() if k in self._force_names}
        if force:
            self.announce.update(force)


def main(argv=None):
    return run_node(DISTURBANCE_NODE, SUMMARY, disturbance_specs, DisturbanceNode, argv)


if __name__ == '__main__':
    sys.exit(main())

"""recorder_node: records the run into a rosbag2-compatible MCAP bag (bag.BagWriter).

Raw (serialized) subscriptions: the CDR bytes go into the bag untouched, as
rosbag2 does; log time is the node's receive time (simulated time with
use_sim_time; in a lockstep run a sample's own t_k), publish time the sender's
source timestamp. The per-sample
topics and the parameter-change records are recorded from the graph's own
nodes only (``peers.*``, by GID); /parameter_events from every node, as
rosbag2 records it;
messages of any other publisher are counted per source, named in the bag's
``recording`` record, and not recorded. Once every recorded topic has a
publisher it reports ``ready`` on /beam/recorder_status (latched), which a
plant with wait_for_recorder waits for.

When the plant announces the end of its run on /beam/plant_status, the
recorder waits until it holds what the plant's account says it must
(``completeness.check``: every sample of the plant's streams, and in lockstep
of the commands and the disturbance), at most ``drain_timeout``, then writes
the plant's final status and its own check into the bag and closes it. It
also ends when the plant disappears without a final status, and on SIGINT,
SIGTERM or SIGHUP; in every case the bag is closed readable, and the exit
code is 1 unless the recording is complete. A write error (a full disk, a
read-only file system) is one line; the chunks written before stay readable.
"""
from __future__ import annotations

import json
import re
import sys
import time

from .. import completeness, topics
from ..node_params import (CONTROLLER_NODE, DISTURBANCE_NODE, PLANT_NODE, RECORDER_DRAIN_TIMEOUT_S,
                           RECORDER_NODE, node_table)
from ..params import ConfigError
from ..qos import data_qos, latched_qos
from ..runconfig import run_config_from_node_values
from ..simulation import sample_time_ns
from ..steps import PeerFilter
from .common import STOP_REASON, FastSpinner, run_node, running, steady_clock
from .parameters import install_validator, make_node, plain
from .tagged import Drops

SUMMARY = 'Records the beam topics into a rosbag2-compatible MCAP bag directory.'

_LATCHED = (topics.PLANT_STATUS, topics.EMERGENCY_STOP)
_DRAIN_TIMEOUT_S = RECORDER_DRAIN_TIMEOUT_S   # after the plant's end, at most this long
_QUIET_S = 0.3            # real time: the streams are drained when quiet this long
_QUIET_INCOMPLETE_S = 1.0  # real time, a check that still fails: nothing came for this long
_PLANT_GONE_S = 2.0       # a plant without a final status, unseen this long, is gone
_ASK_S = 5.0              # hand-started graph: how long the nodes may take to give their parameters
_TAG_BYTES = re.compile(rb'k=(\d+) run=[0-9A-Za-z_-]*\x00')


def recorder_specs():
    return node_table(RECORDER_NODE)


class RecorderNode:
    def __init__(self, argv):
        from std_msgs.msg import String
        from ..bag import BagError, BagWriter
        from ..msgs import message_class

        self.specs = recorder_specs()
        self.active = False
        self.node, p = make_node(RECORDER_NODE, argv, self.specs, in_run=lambda: self.active,
                                 lifecycle=True)
        node = self.node
        self.p = p
        install_validator(node, self.specs, apply=self.p.update)
        self.autostart = p['autostart']
        unknown = [t for t in p['topics'] if t not in topics.TOPIC_TYPES]
        if unknown:
            raise ConfigError(f'{RECORDER_NODE}: parameter topics = {p["topics"]!r} is invalid '
                              f'({unknown[0]} is not a known topic); allowed: '
                              + ', '.join(topics.TOPIC_TYPES))
        self._BagError = BagError
        self._BagWriter = BagWriter
        owner = {topics.SENSOR: p['peers.plant'], topics.MODAL_STATE: p['peers.plant'],
                 topics.APPLIED: p['peers.plant'], topics.PLANT_STATUS: p['peers.plant'],
                 topics.ACTUATOR: p['peers.controller'], topics.DIAGNOSTICS: p['peers.controller'],
                 topics.DISTURBANCE: p['peers.disturbance']}
        self.peers: dict[str, PeerFilter] = {}
        also = {topics.PARAMETER_CHANGES: (p['peers.disturbance'],)}
        owner[topics.PARAMETER_CHANGES] = p['peers.controller']
        self.subs = []
        self.callbacks = {}
        self.qos = {}
        self.drops = Drops(node, 'the recorded topics', what='not recorded: message on')
        data = data_qos(p['qos_depth'])
        for name in p['topics']:
            type_name = topics.TOPIC_TYPES[name]
            self.qos[name] = latched_qos() if name in _LATCHED else data
            if name in owner:
                self.peers[name] = PeerFilter(name, owner[name], *also.get(name, ()))
            self.callbacks[name] = self._callback(name)
            sub = node.create_subscription(message_class(type_name), name, self.callbacks[name],
                                           self.qos[name], raw=True)
            self.subs.append((name, sub))
        from rosgraph_msgs.msg import Clock
        self._use_sim_time = bool(node.get_parameter('use_sim_time').value)
        self._stamp_rate: float | None = None   # set per run by _open
        self._sim_ns = 0
        self.clock_sub = node.create_subscription(Clock, topics.CLOCK, self._on_clock, data)
        self.ready_pub = node.create_publisher(String, topics.RECORDER_STATUS, latched_qos())
        self.status_sub = node.create_subscription(String, topics.PLANT_STATUS, self._on_status,
                                                   latched_qos())
        self._String = String
        self._clients: dict[str, object] = {}
        self.config_source = None
        self.exit_code = 0
        self.writer = None
        self.start_requested = False
        self._refused = None
        self._reset()
        node.on_activate_run = self._on_activate
        node.on_deactivate_run = self._on_deactivate
        if self.autostart:
            self._open()   # refused at once (exit 2) when the output is not usable
        self._next_refresh = 0.0
        # Steady clock: with use_sim_time the ROS clock stands still until the
        # plant starts, and the plant waits for this very check.
        self.ready_timer = node.create_timer(0.05, self._check_ready, clock=steady_clock())
        # Writes close a chunk every chunk_duration; this also bounds the loss
        # by wall time when the topics go quiet.
        self.flush_timer = node.create_timer(p['chunk_duration'], self._flush_idle,
                                             clock=steady_clock())
        node.get_logger().info(f'recording {", ".join(p["topics"])} to {p["output"]}' if self.autostart
                               else f'recording {", ".join(p["topics"])}; each lifecycle activate '
                                    'records one run')

    def _reset(self) -> None:
        """A new recording's bookkeeping (the subscriptions and peers stay)."""
        self.counts: dict[str, int] = {name: 0 for name, _ in self.subs}
        self.tags: dict[str, list[int]] = {name: [] for name, _ in self.subs
                                           if name in topics.PER_SAMPLE_TOPICS}
        self.held: dict[tuple, list] = {}   # (topic, gid) -> messages of a publisher not yet named
        for peers in self.peers.values():
            peers.foreign = {}
        self.ready = False
        self.run: dict | None = None          # the plant's 'running' status
        self.final: dict | None = None        # the plant's final status
        self.problems: list[str] = []
        self.closed = False
        self.failed_write = None
        self._plant_seen = time.monotonic()
        # A new run's simulated time starts at 0: until its first /clock arrives, receive times
        # must not carry the previous run's clock (a graph that stays up).
        self._sim_ns = 0
        self._asked: dict[str, object] = {}       # node -> the pending GetParameters future
        self._answers: dict[str, dict] = {}       # node -> {name: value}
        self._ask_until = None

    def _open(self) -> None:
        """The bag of one run, at ``output`` with ``run_config``; raises ConfigError."""
        p = self.p
        if not p['output']:
            p['output'] = time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
        try:
            run_config = json.loads(p['run_config']) if p['run_config'] else {}
        except ValueError:
            raise ConfigError(f'{RECORDER_NODE}: parameter run_config is not valid JSON') from None
        self.run_id = run_config.get('run_id') if isinstance(run_config, dict) else None
        # A hand-started graph gives none: it is asked of the nodes once they are found.
        self.config_source = 'run_config parameter' if run_config else None
        self.writer = self._BagWriter(p['output'], chunk_size=p['chunk_size'],
                                      chunk_duration=p['chunk_duration'], metadata=run_config)
        self.out = self.writer.path
        self.mode = run_config.get('mode')
        # Lockstep under simulated time: a sample's receive time is its own t_k. The /clock the
        # recorder has taken runs ahead of the data it is taking by the batch it takes at once
        # (up to the plant's ack interval), which would bunch the samples in a replay.
        rate = run_config.get('sample_rate') if isinstance(run_config, dict) else None
        self._stamp_rate = (float(rate) if self._use_sim_time and self.mode == 'lockstep' and rate
                            else None)
        for name, _ in self.subs:
            self.writer.add_topic(name, topics.TOPIC_TYPES[name], qos=self.qos[name])
        self._reset()
        self.active = True

    # ------------------------------------------------------------ runs on request (lifecycle)
    def _on_activate(self) -> str | None:
        if self.autostart:
            return None   # opened at start-up
        if self.active:
            return f'{RECORDER_NODE}: still recording into {self.out}'
        try:
            self._open()
        except (ConfigError, self._BagError) as exc:
            self._refused = str(exc).splitlines()[0]
            return self._refused
        self.start_requested = True
        return None

    def _on_deactivate(self) -> str | None:
        if self.active and not self.closed:
            self.problems.append('recording stopped by lifecycle deactivate before the plant '
                                 'announced the end of its run')
            self._finish_recording()
        self.active = False
        return None

    # ------------------------------------------------------------ messages
    def _callback(self, name):
        peers = self.peers.get(name)

        def on_message(data, info, released=False):
            if self.failed_write or not self.active or self.closed:
                return   # between runs nothing is recorded
            if peers is not None and not released:
                gid = bytes(info['publisher_gid']['data'])
                if not peers.accepts(gid):
                    self._refresh(name)
                    if not peers.accepts(gid):
                        if peers.unresolved(gid):
                            # Not named by discovery yet: kept until it is (peer or foreign).
                            self.held.setdefault((name, gid), []).append(
                                (data, info, self._receive_ns(data)))
                        else:
                            self.drops.drop(f'{name} from {peers.refuse(gid)}', 'foreign')
                        return
                if (name, gid) in self.held:
                    # Named just now: behind its held messages, so the bag keeps their order.
                    self.held[(name, gid)].append((data, info, self._receive_ns(data)))
                    return
            tags = self.tags.get(name)
            k = None
            if tags is not None:
                # For the drain bookkeeping (analysis decodes every message fully) and the
                # receive time: the tag label read straight from the CDR bytes, ten times
                # cheaper than decoding.
                m = _TAG_BYTES.search(data)
                k = int(m.group(1)) if m else -1
                tags.append(k)
            self.counts[name] += 1
            try:
                self.writer.write(name, data, released or self._receive_ns(data, k),
                                  info['source_timestamp'])
            except self._BagError as exc:
                self._write_failed(exc)
        return on_message

    def _write_failed(self, exc) -> None:
        self.failed_write = str(exc).splitlines()[0]
        self.problems.append(f'writing stopped: {self.failed_write}')
        print(f'{RECORDER_NODE}: error: {self.failed_write}', file=sys.stderr, flush=True)
        self.exit_code = 1

    def _refresh(self, name: str, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now < self._next_refresh:
            return
        self._next_refresh = now + 0.2
        for topic, peers in (self.peers.items() if force else [(name, self.peers[name])]):
            infos = self.node.get_publishers_info_by_topic(topic)
            peers.update((i.node_name, i.node_namespace, bytes(i.endpoint_gid)) for i in infos)

    def _release_held(self) -> None:
        """Write what publishers named since as peers sent; drop what foreign ones sent."""
        if not self.held:
            return
        self._refresh('', force=True)
        for (name, gid), items in list(self.held.items()):
            peers = self.peers[name]
            if peers.accepts(gid):
                del self.held[(name, gid)]
                for data, info, log_ns in items:
                    self.callbacks[name](data, info, released=log_ns)
            elif not peers.unresolved(gid):
                del self.held[(name, gid)]
                for _ in items:
                    self.drops.drop(f'{name} from {peers.refuse(gid)}', 'foreign')

    def _on_clock(self, msg):
        self._sim_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec

    def _receive_ns(self, data: bytes, k: int | None = None) -> int:
        """The log time of a message: t_k for sample k in a lockstep run under simulated time,
        else the receive time (_now_ns)."""
        if self._stamp_rate is not None:
            if k is None:
                m = _TAG_BYTES.search(data)
                k = int(m.group(1)) if m else -1
            if k >= 0:
                return sample_time_ns(k, self._stamp_rate)
        return self._now_ns()

    def _now_ns(self) -> int:
        # Receive time, as rosbag2 stamps it: simulated with use_sim_time, else wall clock.
        return self._sim_ns if self._use_sim_time else time.time_ns()

    def _check_ready(self):
        if self.ready or not self.active or self.closed:
            return
        if all(sub.get_publisher_count() >= 1 for _, sub in self.subs):
            self._refresh('', force=True)
            if not all(peers.gids for peers in self.peers.values()):
                return  # discovery knows the endpoints but not yet whose they are
            self.ready = True
            self._report('ready' + (f' {self.run_id}' if self.run_id else ''))
            self.node.get_logger().info('all recorded topics connected')
            if self.config_source is None:
                self._ask_until = time.monotonic() + _ASK_S

    # ------------------------------------------------------------ the run's configuration
    def _ask_config(self) -> None:
        """A hand-started graph: the run's configuration, from the plant's, the controller's
        and the disturbance's parameter services (GetParameters, as ``ros2 param dump``), stored
        in the bag as smartbeam run stores its own, so the bag analyses the same."""
        if self._ask_until is None or self.config_source is not None or self.closed:
            return
        from rclpy.parameter import parameter_value_to_python
        from rclpy.parameter_client import AsyncParameterClient
        roles = {PLANT_NODE: self.p['peers.plant'], CONTROLLER_NODE: self.p['peers.controller'],
                 DISTURBANCE_NODE: self.p['peers.disturbance']}
        for table_node, name in roles.items():
            if table_node in self._answers or table_node in self._asked:
                continue
            client = self._clients.get(name)
            if client is None:
                client = self._clients[name] = AsyncParameterClient(self.node, name)
            if client.services_are_ready():
                names = sorted(node_table(table_node))
                self._asked[table_node] = (client.get_parameters(names), names)
        for table_node, (future, names) in list(self._asked.items()):
            if future.done():
                del self._asked[table_node]
                response = future.result()
                if response is not None:
                    values = {n: parameter_value_to_python(v) for n, v in zip(names, response.values)}
                    self._answers[table_node] = {n: plain(v) for n, v in values.items() if v is not None}
        if len(self._answers) == len(roles):
            try:
                cfg = run_config_from_node_values(self._answers)
                config = cfg.to_dict('graph')
                config.update(run_id=(self.run or {}).get('run'), source='graph (hand-started)')
                self.writer.set_run_config(config)
            except ConfigError as exc:
                self._config_unknown(str(exc))
                return
            except self._BagError as exc:
                self._write_failed(exc)
                return
            self.config_source = 'parameter services'
            self.mode = cfg.mode
        elif time.monotonic() > self._ask_until:
            silent = [roles[n] for n in roles if n not in self._answers]
            self._config_unknown(f'{", ".join(silent)} did not answer GetParameters within {_ASK_S:g} s')

    def _config_unknown(self, why: str) -> None:
        self.config_source = f'unknown: {why}'
        self.node.get_logger().warning(f'the run configuration is not in the bag ({why}); '
                                       'analysis will call controller and disturbance unknown')

    def _report(self, text: str) -> None:
        msg = self._String()
        msg.data = text
        self.ready_pub.publish(msg)

    def _flush_idle(self):
        if self.writer is not None and not self.closed and not self.failed_write and \
                self.writer.message_count > self.writer.flushed_message_count:
            try:
                self.writer.flush()
            except self._BagError as exc:
                self._write_failed(exc)

    def _on_status(self, msg):
        try:
            status = json.loads(msg.data)
        except ValueError:
            return
        if not isinstance(status, dict) or not self.active or self.closed:
            return
        if self.run_id and status.get('run') != self.run_id:
            return   # another run's status (a graph that stays up)
        if status.get('state') == 'running':
            self.run = status
        elif status.get('state') in ('done', 'failed', 'stopped'):
            self.final = status

    # ------------------------------------------------------------ the run
    def spin(self):
        # Every recorded topic is taken straight from the wait set, the plant's status too: it
        # must be in the bag as soon as the run starts (a recorder killed 0.2 s into a run had
        # not yet taken it through the executor, and its bag had no account of the run).
        subs = [self.clock_sub] + [sub for _, sub in self.subs]
        with FastSpinner(self.node, subs) as executor:
            self.node.trigger_configure()
            if self.autostart:
                self.node.trigger_activate()
                self._spin(executor)
                return
            self._report('idle')
            while running(self.node):
                executor.spin_once(0.05)
                if not self.start_requested:
                    continue
                self.start_requested = False
                self._spin(executor)
                self._finish_recording()
                self.exit_code = 0   # a run's recording problems are in its bag and status
                if self.active:
                    self.node.trigger_deactivate()

    def _plant_gone(self) -> bool:
        status_pub = self.status_sub.get_publisher_count()
        if status_pub:
            self._plant_seen = time.monotonic()
            return False
        return self.run is not None and time.monotonic() - self._plant_seen > _PLANT_GONE_S

    def _spin(self, executor):
        while running(self.node) and self.final is None and not self.failed_write and not self.closed:
            executor.spin_once(0.1)
            self._release_held()
            self._ask_config()
            if self._plant_gone():
                self.problems.append(f'{self.peers[topics.SENSOR].expected if topics.SENSOR in self.peers else "the plant"} '
                                     'disappeared without announcing the end of its run')
                break
            # Take messages in batches: waking for every single one costs the
            # whole graph more CPU than recording it (queues are keep-all).
            time.sleep(0.002)
        if self.final is not None:
            self._drain(executor)
        elif STOP_REASON and not self.problems and self.run is not None:
            self.problems.append(f'recording {STOP_REASON[0]} before the plant announced the end of '
                                 'its run')

    def _streams(self) -> dict:
        import numpy as np
        return {t: np.asarray(k, dtype=np.int64) for t, k in self.tags.items()}

    def _drain(self, executor):
        deadline = time.monotonic() + _DRAIN_TIMEOUT_S
        lockstep = self.final.get('mode') == 'lockstep'
        last_total, quiet_since = -1, time.monotonic()
        while self.node.context.ok() and time.monotonic() < deadline and not self.failed_write:
            executor.spin_once(0.02)
            self._release_held()
            complete, _ = completeness.check(self.final, self._streams(), self.final.get('mode'))
            total = sum(self.counts.values())
            if total != last_total:
                last_total, quiet_since = total, time.monotonic()
            if complete and (lockstep or time.monotonic() - quiet_since > _QUIET_S):
                break
            if self.final.get('state') != 'done' and time.monotonic() - quiet_since > _QUIET_S:
                break  # an ended run will not complete: keep what came
            if not lockstep and time.monotonic() - quiet_since > _QUIET_INCOMPLETE_S:
                break  # real time: what was sent has come; a sample the plant never had will not

    def _recording_record(self) -> dict:
        complete, why = (completeness.check(self.final, self._streams(), self.final.get('mode'))
                         if self.final else (False, []))
        problems = self.problems + why
        for (name, gid), items in self.held.items():
            problems.append(f'{len(items)} messages on {name} from a publisher discovery never named '
                            f'(gid {gid.hex()[:12]}) were not recorded')
        foreign = {t: dict(p.foreign) for t, p in self.peers.items() if p.foreign}
        return {'complete': bool(complete) and not self.problems, 'problems': problems,
                'counts': dict(self.counts), 'foreign': foreign,
                'run_config': self.config_source or 'unknown: the graph was never complete'}

    def close(self):
        if self.writer is not None and not self.closed:
            self._finish_recording()

    def _finish_recording(self):
        """Close the run's bag (complete or not) and say so on /beam/recorder_status
        ('closed <run id> complete' or 'closed <run id> incomplete')."""
        if self.closed or self.writer is None:
            return
        self.closed = True
        record = self._recording_record()
        if self.run is None and self.final is None and not self.problems:
            # Stopped before any run began: an empty bag, nothing incomplete about it.
            record['problems'] = ['no run was recorded (stopped before the plant started one)']
        elif not record['complete']:
            self.exit_code = 1
            for line in record['problems']:
                self.node.get_logger().error(f'recording incomplete: {line}')
        self._close_bag(record)
        state = 'complete' if record['complete'] and not self.failed_write else 'incomplete'
        self._report(f'closed {self.run_id or "-"} {state}')

    def _close_bag(self, record: dict) -> None:
        if self.failed_write:
            self.writer.abort()   # the chunks before the failure stay readable
            return
        try:
            if self.final is not None:
                self.writer.add_metadata('plant_status', self.final)
            self.writer.add_metadata('recording', record)
            self.writer.close()
        except self._BagError as exc:
            self._write_failed(exc)
            self.writer.abort()
            return
        self.node.get_logger().info('bag closed: ' + ', '.join(f'{t} {n}' for t, n in self.counts.items()))

def main(argv=None):
    return run_node(RECORDER_NODE, SUMMARY, recorder_specs, RecorderNode, argv)


if __name__ == '__main__':
    sys.exit(main())

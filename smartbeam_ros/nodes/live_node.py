"""live_node: the graph's topics, live, in the Foxglove app (Foxglove WebSocket protocol).

A Foxglove WebSocket server (foxglove-sdk, subprotocol ``foxglove.sdk.v1``)
with one channel per served ROS topic: encoding ``cdr``, schema encoding
``ros2msg``, schema = the .msg text rosbag2 stores in the bags
(``bag.msgdefs.message_definition``), so the app decodes the live data as it
decodes a recorded bag and ``config/foxglove_layout.json`` plots both. The
messages are the CDR bytes DDS delivered (raw subscriptions, never
deserialised), with their receive time as log time, as in the bags. One
derived channel, ``/beam/deflection`` (std_msgs/Float64MultiArray, CDR): the
deflection w(x) = sum_i phi_i(x) q_i in um at ``deflection.points``, computed
from the newest modal state with this node's beam model (give it the plant's
beam parameters; ``smartbeam run --live`` does).

Never slows the loop. Each topic's DDS reader is best effort, keep-last 1: it
never blocks or slows a publisher, reliable or not, and DDS keeps only the
newest sample. The readers sit in a callback group the executor never waits
on; a steady timer at ``max_rate_hz`` takes the newest sample of each one, so
Python wakes ``max_rate_hz`` times a second whatever the input rate, and a
sliding one-second window per channel guarantees at most ``max_rate_hz``
forwarded messages in any second. Latched topics (/beam/plant_status,
/beam/emergency_stop) are read reliable + transient local, keep-last 1, so a
live view started late still gets them (a keep-last writer never waits for
readers); their last value is sent again when a client subscribes.

Read-only: the server advertises no capabilities (no client publishing, no
parameters, no services, no connection graph); every ROS parameter is fixed
at start. ``host`` 127.0.0.1 (loopback only unless the user says otherwise),
``port`` 8765 (0: any free port); the address is printed on stdout as
``live ws://HOST:PORT`` for a launcher, and logged with the Foxglove app link.
"""
from __future__ import annotations

import collections
import json
import math
import sys
import threading
import time

from .. import topics
from ..node_params import LIVE_NODE, node_table
from ..params import ConfigError
from .common import run_node, steady_clock
from .parameters import make_node

SUMMARY = ('Serves the beam topics over the Foxglove WebSocket protocol (foxglove-sdk) for live '
           'plots in the Foxglove app, plus the deflection at chosen points; read-only, at most '
           'max_rate_hz messages per topic and second, never slowing the loop.')
SUBPROTOCOL = 'foxglove.sdk.v1'
LATCHED = (topics.PLANT_STATUS, topics.EMERGENCY_STOP)
LIVE_TOPIC_TYPES = {t: topics.TOPIC_TYPES[t] for t in topics.RECORDED_TOPICS}


def live_specs():
    return node_table(LIVE_NODE)


class RateWindow:
    """At most ``limit`` events in any ``window_ns`` (a sliding window); below 1 Hz, one
    event per 1/rate seconds."""

    def __init__(self, rate_hz: float, window_ns: int = 1_000_000_000):
        self.limit = max(1, int(math.floor(rate_hz + 1e-9)))
        self.window_ns = window_ns if rate_hz >= 1.0 else int(1e9 / rate_hz)
        self.times: collections.deque = collections.deque()
        self.most = 0   # the largest count seen in one window

    def allow(self, now_ns: int) -> bool:
        while self.times and now_ns - self.times[0] >= self.window_ns:
            self.times.popleft()
        return len(self.times) < self.limit

    def record(self, now_ns: int) -> None:
        self.times.append(now_ns)
        self.most = max(self.most, len(self.times))


class _Tap:
    __slots__ = ('topic', 'msg_type', 'sub', 'channel', 'window', 'last', 'forwarded', 'replay')

    def __init__(self, topic, msg_type, sub, channel, window):
        self.topic, self.msg_type, self.sub, self.channel, self.window = (
            topic, msg_type, sub, channel, window)
        self.last = None        # (cdr bytes, log time ns) of the newest sample taken
        self.forwarded = 0
        self.replay = False     # send self.last again at the next tick (a client subscribed)


def _polled_group():
    """A callback group the executor never waits on (rclpy's executor filters its
    subscriptions with can_execute): these readers are only taken by the timer."""
    from rclpy.callback_groups import CallbackGroup

    class PolledGroup(CallbackGroup):
        def can_execute(self, entity):
            return False

        def beginning_execution(self, entity):
            return False

        def ending_execution(self, entity):
            pass

    return PolledGroup()


def live_qos(topic: str):
    """Latched topics: reliable, transient local, keep-last 1; data: best effort, keep-last 1."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    if topic in LATCHED:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)


def _is_loopback(host: str) -> bool:
    import ipaddress
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Deflection:
    """The derived /beam/deflection channel: w(x_j) in um from the newest modal state."""

    def __init__(self, model, points, channel, rate_hz: float):
        from ..msgs import make_array
        self.model, self.points, self.channel = model, list(points), channel
        self.phi = model.mode_shape(self.points)            # (N, P)
        self.window = RateWindow(rate_hz)
        self.forwarded = 0
        self.msg = make_array([0.0] * len(self.points), topics.deflection_layout(self.points) + [('', 1, 1)])
        self.warned = False

    def forward(self, cdr: bytes, log_time: int, now: int, log) -> None:
        from rclpy.serialization import deserialize_message, serialize_message
        from std_msgs.msg import Float64MultiArray
        if not self.channel.has_sinks() or not self.window.allow(now):
            return
        state = deserialize_message(cdr, Float64MultiArray)
        N = self.model.n_modes
        if len(state.data) != 2 * N:
            if not self.warned:
                self.warned = True
                log.warning(f'{topics.MODAL_STATE} carries {len(state.data)} values, the beam model of '
                            f'{LIVE_NODE} has {N} modes (q and qdot: {2 * N}); no deflection is served '
                            '(start it with the plant\'s beam parameters)')
            return
        q = list(state.data[:N])
        self.msg.data = [1e6 * sum(self.phi[i, j] * q[i] for i in range(N)) for j in range(len(self.points))]
        # the modal state's sample tag travels on (its last dimension), so the sample is known
        tag = state.layout.dim[-1] if state.layout.dim else None
        self.msg.layout.dim[-1].label = tag.label if tag is not None and tag.label.startswith('k=') else ''
        self.channel.log(serialize_message(self.msg), log_time=log_time)
        self.window.record(now)
        self.forwarded += 1


class LiveNode:
    def __init__(self, argv):
        import foxglove
        from ..bag.msgdefs import message_definition
        from ..model import BeamModel
        from ..msgs import message_class

        self.specs = live_specs()
        self.node, p = make_node(LIVE_NODE, argv, self.specs)
        node = self.node
        unknown = [t for t in p['topics'] if t not in LIVE_TOPIC_TYPES]
        if unknown:
            raise ConfigError(f'{LIVE_NODE}: parameter topics = {p["topics"]!r} is invalid ({unknown[0]} '
                              'is not served); allowed: ' + ', '.join(LIVE_TOPIC_TYPES))
        model = BeamModel(p, source=LIVE_NODE)
        bad = [x for x in p['deflection.points'] if not 0.0 <= x <= model.length]
        if bad:
            raise ConfigError(f'{LIVE_NODE}: parameter deflection.points = {p["deflection.points"]!r} is '
                              f'invalid ({bad[0]:g} m is off the beam); allowed: 0 .. {model.length:g} m')
        self.params = p
        self.server = None
        self.closed = False
        self._lock = threading.Lock()   # replay flags are set from the server's threads
        self.context = foxglove.Context()   # our own: nothing else in the process logs to it
        group = _polled_group()
        self.taps: list[_Tap] = []
        self._by_channel: dict[int, _Tap] = {}
        schemas = {}
        for topic in dict.fromkeys(p['topics']):
            type_name = LIVE_TOPIC_TYPES[topic]
            if type_name not in schemas:
                schemas[type_name] = foxglove.Schema(name=type_name, encoding='ros2msg',
                                                     data=message_definition(type_name).encode('utf-8'))
            channel = foxglove.Channel(topic, schema=schemas[type_name], message_encoding='cdr',
                                       context=self.context)
            msg_type = message_class(type_name)
            sub = node.create_subscription(msg_type, topic, _never_called, live_qos(topic),
                                           callback_group=group, raw=True)
            tap = _Tap(topic, msg_type, sub, channel, RateWindow(p['max_rate_hz']))
            self.taps.append(tap)
            self._by_channel[channel.id()] = tap
        self.deflection = None
        if topics.MODAL_STATE in p['topics']:
            if topics.FLOAT_ARRAY not in schemas:
                schemas[topics.FLOAT_ARRAY] = foxglove.Schema(
                    name=topics.FLOAT_ARRAY, encoding='ros2msg',
                    data=message_definition(topics.FLOAT_ARRAY).encode('utf-8'))
            channel = foxglove.Channel(topics.LIVE_DEFLECTION, schema=schemas[topics.FLOAT_ARRAY],
                                       message_encoding='cdr', context=self.context,
                                       metadata={'x_m': json.dumps(p['deflection.points']), 'unit': 'um'})
            self.deflection = Deflection(model, p['deflection.points'], channel, p['max_rate_hz'])
        try:
            self.server = foxglove.start_server(
                name=f'smartbeam_ros {LIVE_NODE}', host=p['host'], port=p['port'],
                capabilities=[], supported_encodings=None, services=None,
                server_listener=_listener(self), context=self.context,
                message_backlog_size=p['message_backlog'])
        except (RuntimeError, OverflowError, ValueError) as exc:
            # FoxgloveError: Failed to bind port: Address already in use (os error 98), ...
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(f'{LIVE_NODE}: cannot serve on {p["host"]}:{p["port"]} ({text}); '
                              'allowed: a free port on an address of this machine') from None
        self.port = self.server.port
        self.url = f'ws://{p["host"]}:{self.port}'
        self.timer = node.create_timer(1.0 / p['max_rate_hz'], self._tick, clock=steady_clock())
        log = node.get_logger()
        served = [t.topic for t in self.taps] + ([topics.LIVE_DEFLECTION] if self.deflection else [])
        log.info(f'serving {", ".join(served)} on {self.url} (subprotocol {SUBPROTOCOL}, read-only), '
                 f'at most {p["max_rate_hz"]:g} messages/s per topic')
        if not _is_loopback(p['host']):
            log.warning(f'host {p["host"]} is not a loopback address: the live data is served to the '
                        'network')
        log.info(f'open in Foxglove: {self.server.app_url()} (layout: config/foxglove_layout.json)')
        print(f'live {self.url}', flush=True)   # for a launcher (smartbeam run --live)

    def _tick(self):
        now = time.monotonic_ns()
        log = self.node.get_logger()
        for tap in self.taps:
            if tap.replay:
                with self._lock:
                    tap.replay = False
                if tap.last is not None and tap.window.allow(now):
                    tap.channel.log(tap.last[0], log_time=tap.last[1])
                    tap.window.record(now)
                    tap.forwarded += 1
            if not tap.window.allow(now):
                continue
            handle = tap.sub.handle
            with handle:   # held "in use", as rclpy's executor does, while taking
                taken = handle.take_message(tap.msg_type, True)
            if taken is None:
                continue
            data, info = taken
            log_time = info.get('received_timestamp') or time.time_ns()
            tap.last = (data, log_time)
            if tap.channel.has_sinks():
                tap.channel.log(data, log_time=log_time)
                tap.window.record(now)
                tap.forwarded += 1
            if self.deflection is not None and tap.topic == topics.MODAL_STATE:
                self.deflection.forward(data, log_time, now, log)

    def on_subscribe(self, channel_id: int):
        tap = self._by_channel.get(channel_id)
        if tap is not None and tap.topic in LATCHED:
            with self._lock:
                tap.replay = True

    def counts(self) -> dict:
        out = {t.topic: [t.forwarded, t.window.most] for t in self.taps}
        if self.deflection is not None:
            out[topics.LIVE_DEFLECTION] = [self.deflection.forwarded, self.deflection.window.most]
        return out

    def close(self):
        if self.closed:
            return
        self.closed = True
        if self.server is not None:
            self.server.stop()
        for tap in self.taps:
            tap.channel.close()
        if self.deflection is not None:
            self.deflection.channel.close()
        # print, not the ROS logger: after a stop signal /rosout may be gone already.
        print(f'[{LIVE_NODE}] stopped; forwarded (messages, most in one second) '
              + json.dumps(self.counts()), file=sys.stderr, flush=True)


def _never_called(_msg):
    raise AssertionError('live_node readers are polled by its timer, never dispatched by the executor')


def _listener(live: LiveNode):
    """A foxglove ServerListener; its methods run on the server's own (tokio) threads."""
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client, channel):
            live.on_subscribe(channel.id)

    return Listener()


def main(argv=None) -> int:
    return run_node(LIVE_NODE, SUMMARY, live_specs, LiveNode, argv)


if __name__ == '__main__':
    sys.exit(main())

"""Per-sample messages on the wire: publishing them tagged, taking them checked.

Outgoing: :class:`TaggedPublisher` publishes a Float64MultiArray with its
labelled layout and the sample tag (``topics.sample_label``) as the last
dimension. Incoming: :class:`TaggedInput` takes the raw (serialized) message
and its message info from a raw subscription and checks, cheapest first,
that it comes from the expected peer (publisher GID, ``steps.PeerFilter``),
decodes as a Float64MultiArray, carries a sample tag, has the expected
number of values and that every value is finite. Anything else raises
``steps.Refused`` with the reason in words; the node counts it per reason
and source and warns at most every few seconds.
"""
from __future__ import annotations

import math
import time

from ..steps import PeerFilter, Refused, SequenceWatch
from .common import STOP

_HOLD_LIMIT = 5000      # messages of publishers discovery has not named yet, per input
from ..topics import parse_sample_label, sample_label

_PEER_REFRESH_S = 0.2   # at most this often on an unknown publisher
_PEER_POLL_S = 1.0      # and this often anyway (a restarted peer appears)


class Held(Exception):
    """A message kept until discovery says whose publisher sent it, or until the held ones
    of its publisher before it are taken (TaggedInput.released gives them in order)."""


# How long a keep-all (lockstep) publish waits for a reader to make room before the sample is
# given up. Each try blocks up to Fast DDS's max_blocking_time (100 ms); 5 s once ran out
# in the full test suite for a reader that had just been resumed on a loaded machine.
_BACKPRESSURE_S = 10.0


def publish_reliably(pub, msg, keep_all: bool) -> str | None:
    """Publish ``msg``; on a keep-all (lockstep) publisher whose history is full of samples a
    reader has not acknowledged yet, wait for room instead of dropping the sample (the
    back-pressure keep-all stands for), at most about 10 s. None when sent, else why not;
    a shut-down context raises."""
    import rclpy
    deadline = time.monotonic() + _BACKPRESSURE_S
    while True:
        try:
            pub.publish(msg)
            return None
        except Exception as exc:  # rclpy raises RCLError when the middleware refuses
            if not rclpy.ok():
                raise
            error = str(exc).splitlines()[0][:80]
        if not keep_all or time.monotonic() > deadline or STOP.is_set():
            return error   # a node asked to stop does not wait on a reader (its end is bounded)
        time.sleep(0.001)   # never a busy loop, should a refusal not block


def wait_for_readers(node, wanted, timeout: float, *, wait=time.sleep, waiting=None,
                     log=None, then: str = 'publishing anyway') -> bool:
    """Before a node's first sample of a run: until each (TaggedPublisher, readers) in
    ``wanted`` has matched that many subscriptions (only a matched reader is sent what is
    published: volatile durability), at most ``timeout`` in all, and only while ``waiting()``
    holds (default: the node was not asked to stop; then it returns False at once, its end
    says why). ``wait(seconds)`` passes the time between looks: a sleep, or the spin of a node
    that must keep serving meanwhile. A reader not matched in time is logged (``log``, default
    the node's error log) with what happens ``then``; what it misses, the recorder reports as
    missing samples. True when all matched."""
    deadline = time.monotonic() + timeout
    waiting = waiting or (lambda: not STOP.is_set())
    while True:
        short = [(pub, n) for pub, n in wanted if pub.publisher.get_subscription_count() < n]
        if not short:
            return True
        if not waiting():
            return False
        if time.monotonic() > deadline:
            break
        wait(0.005)
    (log or node.get_logger().error)(
        '; '.join(f'{pub.topic}: {pub.publisher.get_subscription_count()} of {n} readers matched'
                  for pub, n in short) + f' after {timeout:g} s; {then}')
    return False


class TaggedPublisher:
    """Float64MultiArray with a fixed labelled layout plus the sample tag, built once."""

    def __init__(self, node, topic: str, dims, qos):
        from std_msgs.msg import Float64MultiArray
        from rclpy.qos import HistoryPolicy
        from ..msgs import make_array
        self._msg = make_array([0.0] * dims[0][2], list(dims) + [(sample_label(0, ''), 1, 1)])
        self._tag = self._msg.layout.dim[-1]
        self._pub = node.create_publisher(Float64MultiArray, topic, qos)
        self.keep_all = qos.history == HistoryPolicy.KEEP_ALL   # lockstep: wait, never drop
        self.topic = topic
        self.failures = Drops(node, topic, what='could not publish on')

    def publish(self, values, k: int, run: str) -> None:
        self._msg.data = [float(v) for v in values]
        self._tag.label = sample_label(k, run)
        error = publish_reliably(self._pub, self._msg, self.keep_all)
        if error:
            self.failures.drop(f'publish of sample {k} failed: {error}')

    @property
    def publisher(self):
        return self._pub


class Drops:
    """Counts refused input by kind and warns at most once per ``period`` seconds per kind
    (so a flood of one kind never hides the first message of another)."""

    def __init__(self, node, topic: str, period: float = 2.0, what: str = 'dropped message on'):
        self.node, self.topic, self.period, self.what = node, topic, period, what
        self.count = 0
        self.by_reason: dict[str, int] = {}
        self._last: dict[str, float] = {}

    def drop(self, why: str, kind: str | None = None) -> None:
        self.count += 1
        key = kind or why
        n = self.by_reason[key] = self.by_reason.get(key, 0) + 1
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) >= self.period:
            self._last[key] = now
            self.node.get_logger().warning(f'{self.what} {self.topic} ({why}); {n} of this kind so far')


class TaggedInput:
    """One per-sample input topic of a node: a raw subscription's messages checked and decoded."""

    def __init__(self, node, topic: str, width: int, peer: str | None):
        self.node = node
        self.topic = topic
        self.width = width
        self.peers = PeerFilter(topic, peer) if peer else None
        self.drops = Drops(node, topic)
        self._next_refresh = 0.0
        self._next_poll = 0.0
        self.held: dict[bytes, list] = {}   # gid -> [(raw, info)] while it is unresolved
        self.sequences = SequenceWatch()    # of every message of an accepted publisher

    # ---------------------------------------------------------------- peers
    def refresh(self, force: bool = False) -> None:
        """Re-resolve the peer's publisher GIDs from graph discovery."""
        if self.peers is None:
            return
        now = time.monotonic()
        if not force and now < self._next_refresh:
            return
        self._next_refresh = now + _PEER_REFRESH_S
        self._next_poll = now + _PEER_POLL_S
        infos = self.node.get_publishers_info_by_topic(self.topic)
        self.peers.update((i.node_name, i.node_namespace, bytes(i.endpoint_gid)) for i in infos)

    def poll(self) -> None:
        """Refresh now and then (called from the node's idle time)."""
        if self.peers is not None and time.monotonic() >= self._next_poll:
            self.refresh(force=True)

    @property
    def conflict(self) -> str | None:
        return self.peers.conflict if self.peers is not None else None

    def source(self, info) -> str:
        gid = bytes(info['publisher_gid']['data'])
        return self.peers.source(gid) if self.peers is not None else gid.hex()[:12]

    # ---------------------------------------------------------------- decoding
    def take(self, raw: bytes, info):
        """(values, k, run, gid, lost) of an acceptable message, ``lost`` the messages of its
        publisher that never arrived before it (publication sequence numbers); else Refused."""
        gid = bytes(info['publisher_gid']['data'])
        if self.peers is not None:
            if not self.peers.accepts(gid):
                self.refresh()
                if not self.peers.accepts(gid):
                    if self.peers.unresolved(gid):
                        self._hold(gid, raw, info)
                        raise Held()
                    name = self.peers.refuse(gid)
                    raise Refused(f'from foreign publisher {name}; only {self.peers.expected} drives '
                                  f'{self.topic}', 'foreign')
            if gid in self.held:
                # Discovery has just named this publisher while its earlier messages wait in
                # the hold: this one queues behind them, so released() gives them in order.
                self._hold(gid, raw, info)
                raise Held()
            self.peers.heard(gid, time.monotonic())
        # Every message of the publisher counts, also those refused below: they were delivered.
        lost = self.sequences.check(gid, info.get('publication_sequence_number'))
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import Float64MultiArray
        try:
            msg = deserialize_message(raw, Float64MultiArray)
        except Exception:  # noqa: BLE001 - bytes from the network
            raise Refused('not a std_msgs/Float64MultiArray', 'undecodable') from None
        dims = msg.layout.dim
        tag = parse_sample_label(dims[-1].label) if dims else None
        if tag is None:
            raise Refused('no sample tag (the last layout dimension must be labelled '
                          "'k=<sample> run=<run id>')", 'untagged')
        data = msg.data
        if len(data) != self.width:
            raise Refused(f'{len(data)} values, expected {self.width}', 'length')
        values = [float(v) for v in data]
        for i, v in enumerate(values):
            if not math.isfinite(v):
                raise Refused(f'value {i} is {"NaN" if v != v else v}', 'non-finite')
        return values, tag[0], tag[1], gid, lost

    def _hold(self, gid: bytes, raw, info) -> None:
        queue = self.held.setdefault(gid, [])
        if len(queue) >= _HOLD_LIMIT:
            self.drops.drop(f'from a publisher discovery has not named in {_HOLD_LIMIT} messages',
                            'unresolved')
            return
        queue.append((raw, info))

    def released(self) -> list:
        """Held messages whose publisher discovery has since named as the peer, in order
        (those of a publisher named as foreign are counted and dropped)."""
        if not self.held:
            return []
        self.refresh()
        out = []
        for gid in list(self.held):
            if self.peers.accepts(gid):
                out += self.held.pop(gid)
            elif not self.peers.unresolved(gid):
                name = self.peers.source(gid)
                for _ in self.held.pop(gid):
                    self.peers.refuse(gid)
                    self.drops.drop(f'from foreign publisher {name}', 'foreign')
        return out

    def refuse(self, exc: Refused) -> None:
        self.drops.drop(str(exc), getattr(exc, 'kind', None))

    def summary(self) -> dict:
        out = {'refused': dict(self.drops.by_reason)}
        if self.peers is not None and self.peers.foreign:
            out['foreign'] = dict(self.peers.foreign)
        held = sum(len(q) for q in self.held.values())
        if held:
            out['unresolved'] = held   # publishers discovery never named: not applied
        if self.sequences.lost:
            out['lost'] = self.sequences.lost
        return out

"""Step identification and real-time bookkeeping for the plant's inputs (no ROS import).

Every per-sample message carries its sample index k and the run id
(``topics`` sample tags), and every publisher numbers its messages (the
publication sequence number of the message info). The plant uses both:

- :class:`PeerFilter`: only the publishers of the nodes the plant expects are
  heard; messages of any other publisher are counted per source and never
  applied;
- :class:`LockstepInput`: in lockstep, an input stream must deliver k = 0, 1,
  2, ... exactly once each; a duplicate or a message of another run is
  refused, a gap (a lost sample) or a reordering ends the run with an error
  naming the step, the topic and the source, and a jump of a peer's sequence
  numbers is a second witness of a lost message;
- :class:`RealtimeLoopStats`: in real time, each command is matched to the
  sample it answers: a deadline miss is a sample whose command had not
  arrived when the next tick came, latency is arrival minus the publication
  time of that very sample, a command older than ``max_age`` samples is
  refused as late, and the publication of each sample is timed against its
  nominal time t0 + k T (how late the loop's ticks really were).
"""
from __future__ import annotations

import numpy as np


class StepError(Exception):
    """A lockstep input that cannot belong to this run's sequence: the run must end."""


class Refused(Exception):
    """A message that is not applied (it is counted by ``kind``, the run goes on)."""

    def __init__(self, message: str, kind: str = 'malformed'):
        super().__init__(message)
        self.kind = kind


UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
LIVE_WINDOW_S = 1.0


class PeerFilter:
    """The publishers an input accepts: those of the expected node, by GID.

    ``gids`` is refreshed from graph discovery (``update``) whenever the graph
    changes or an unknown GID appears, so a restarted or replacement peer is
    accepted. Two live publishers of the expected node on one topic (both
    sending within LIVE_WINDOW_S) are an error (``conflict``), since it is
    then unknown which one drives the beam.
    """

    def __init__(self, topic: str, expected: str, *also: str):
        self.topic = topic
        self.expected = expected.lstrip('/')
        # A topic several peers publish on (the parameter-change records): any of them.
        self.accepted_names = {self.expected} | {a.lstrip('/') for a in also}
        self.gids: dict[bytes, str] = {}      # accepted GID -> node name
        self.foreign: dict[str, int] = {}     # source name -> refused messages
        self.names: dict[bytes, str] = {}     # any GID seen in the graph -> node name
        self.prefixes: dict[bytes, str] = {}  # participants known to host the expected node
        self.last_heard: dict[bytes, float] = {}  # participant -> time of its last message
        self.conflict: str | None = None

    def update(self, endpoints) -> None:
        """``endpoints``: (node name, namespace, gid bytes) of every publisher on the topic.

        Discovery can know an endpoint before it knows the node it belongs to
        (the node name is then _NODE_NAME_UNKNOWN_, for seconds on a loaded
        machine); such an endpoint is accepted when another endpoint of the
        same participant (the GID's 12-byte prefix: one process here) belongs
        to the expected node.
        """
        accepted, names, unresolved = {}, {}, []
        for name, namespace, gid in endpoints:
            full = (namespace.rstrip('/') + '/' + name) if namespace else '/' + name
            if name == UNKNOWN_NODE:
                unresolved.append(gid)
                continue
            names[gid] = full
            if name in self.accepted_names or full.lstrip('/') in self.accepted_names:
                accepted[gid] = full
        prefixes = {gid[:12]: full for gid, full in accepted.items()}
        prefixes.update(self.prefixes)
        for gid in unresolved:
            if gid[:12] in prefixes:
                accepted[gid] = names[gid] = prefixes[gid[:12]]
        self.prefixes = {gid[:12]: full for gid, full in accepted.items()}
        self.gids, self.names = accepted, names

    def unresolved(self, gid: bytes) -> bool:
        """Discovery does not (yet) say whose publisher this is: neither peer nor foreign."""
        return gid not in self.names

    def heard(self, gid: bytes, now: float) -> None:
        """An accepted message: two participants of the expected node both sending within
        LIVE_WINDOW_S is a conflict (a dead one, still listed by discovery, is not)."""
        self.last_heard[gid[:12]] = now
        live = [p for p, t in self.last_heard.items() if now - t <= LIVE_WINDOW_S]
        if len(live) > 1 and self.conflict is None:
            names = sorted({f'{self.prefixes.get(p, self.expected)} (participant {p.hex()[:12]})'
                            for p in live})
            self.conflict = (f'two live publishers on {self.topic} claim to be {self.expected}: '
                             + ' and '.join(names))

    def source(self, gid: bytes) -> str:
        return self.names.get(gid, 'an unknown publisher (gid ' + gid.hex()[:12] + ')')

    def accepts(self, gid: bytes) -> bool:
        return gid in self.gids

    def refuse(self, gid: bytes) -> str:
        """Count a foreign message; returns its source's name."""
        name = self.source(gid)
        self.foreign[name] = self.foreign.get(name, 0) + 1
        return name


class SequenceWatch:
    """Publication sequence numbers of the accepted publishers: +1 per message."""

    def __init__(self):
        self.last: dict[bytes, int] = {}
        self.lost = 0

    def check(self, gid: bytes, seq: int | None) -> int:
        """Messages missing before this one from this publisher (0 when in order)."""
        if seq is None:
            return 0
        prev = self.last.get(gid)
        self.last[gid] = seq
        if prev is None or seq <= prev:
            return 0
        missing = seq - prev - 1
        self.lost += missing
        return missing


class LockstepInput:
    """One input stream of the lockstep plant: values by sample index, in order."""

    def __init__(self, topic: str, run: str):
        self.topic = topic
        self.run = run
        self.next_k = 0
        self.values: dict[int, object] = {}

    def reset(self, run: str) -> None:
        self.run, self.next_k, self.values = run, 0, {}

    def offer(self, k: int, run: str, value, source: str, lost: int = 0) -> None:
        """Take sample k's value; raises Refused (not applied) or StepError (the run must end).
        ``lost``: messages of this publisher that never arrived before this one."""
        if lost:
            raise StepError(f'step {self.next_k}: {lost} message(s) from {source} on {self.topic} were '
                            'lost (publication sequence number jumped)')
        if run != self.run:
            raise Refused(f'run {run!r} is not this run ({self.run!r})', 'other run')
        if k < self.next_k:
            raise Refused(f'sample {k} again (duplicate; sample {self.next_k} expected)', 'duplicate')
        if k > self.next_k:
            raise StepError(f'step {self.next_k}: {self.topic} from {source} skipped to sample {k} '
                            f'(samples {self.next_k}..{k - 1} lost or out of order)')
        self.values[k] = value
        self.next_k = k + 1

    def take(self, k: int):
        """The value of sample k, or None when it has not arrived."""
        return self.values.pop(k, None)


class RealtimeLoopStats:
    """Per-sample bookkeeping of the real-time plant loop (module docstring)."""

    def __init__(self, capacity: int, max_age: int):
        self.max_age = int(max_age)
        self.sent_ns = np.zeros(capacity, dtype=np.int64)      # sensor sample k published
        self.arrival_ns = np.zeros(capacity, dtype=np.int64)   # command for k arrived (0: never)
        self.misses = 0
        self.late = 0
        self.received = 0
        self.newest_k = -1                                     # newest command taken
        self.t0_ns = None                                      # sample 0's nominal time
        self.period_ns = 0
        self.overruns = 0                                      # schedule restarts (plant_node)

    def start(self, t0_ns: int, period_ns: int) -> None:
        """Sample k is due at t0_ns + k period_ns (the plant's monotonic clock)."""
        self.t0_ns, self.period_ns = int(t0_ns), int(period_ns)

    def published(self, k: int, now_ns: int) -> None:
        if k < len(self.sent_ns):
            self.sent_ns[k] = now_ns

    def command(self, k_cmd: int, k_now: int, now_ns: int) -> None:
        """A command tagged k_cmd arrives while sample k_now is the newest published;
        raises Refused when it cannot be applied."""
        if k_cmd > k_now:
            raise Refused(f'command for sample {k_cmd}, which is not published yet (now {k_now})', 'future')
        if k_cmd <= self.newest_k:
            raise Refused(f'command for sample {k_cmd} after one for sample {self.newest_k}', 'out of order')
        age = k_now - k_cmd
        if age > self.max_age:
            self.late += 1
            raise Refused(f'command for sample {k_cmd} is {age} samples old (max_command_age = '
                          f'{self.max_age})', 'late')
        self.newest_k = k_cmd
        self.received += 1
        if k_cmd < len(self.arrival_ns):
            self.arrival_ns[k_cmd] = now_ns

    def tick(self, k: int) -> bool:
        """At the tick that ends sample k: True (a deadline miss) when its command had not arrived."""
        missed = k >= len(self.arrival_ns) or self.arrival_ns[k] == 0
        self.misses += int(missed)
        return missed

    def summary(self, steps: int, rate: float) -> dict:
        n = min(steps, len(self.sent_ns))
        arrived = self.arrival_ns[:n] > 0
        lat = (self.arrival_ns[:n][arrived] - self.sent_ns[:n][arrived]) / 1e3
        out = {'steps': int(steps), 'rate_hz': float(rate), 'deadline_misses': int(self.misses),
               'deadline_miss_fraction': float(self.misses / max(steps, 1)),
               'commands_received': int(self.received), 'commands_late': int(self.late),
               'max_command_age': self.max_age, 'overruns': int(self.overruns)}
        if lat.size:
            out.update(latency_us_p50=float(np.percentile(lat, 50)),
                       latency_us_p99=float(np.percentile(lat, 99)),
                       latency_us_max=float(lat.max()))
        sent = self.sent_ns[:n] > 0
        if self.t0_ns is not None and sent.any():
            # A sample published after its nominal time is a late tick (wake-up and the
            # loop's own work): the controller sees it that much later than t0 + k T.
            due = self.t0_ns + np.flatnonzero(sent).astype(np.int64) * self.period_ns
            late = (self.sent_ns[:n][sent] - due) / 1e3
            out.update(publish_late_us_p50=float(np.percentile(late, 50)),
                       publish_late_us_p99=float(np.percentile(late, 99)),
                       publish_late_us_max=float(late.max()))
        return out

"""A run's timed parameter changes, applied to the running graph (application layer).

Every change goes through the standard parameter service of the node that
owns the parameter (rosclient.GraphClient), as ``ros2 param set`` would.

lockstep: the plant was started with ``hold_before`` = the events' samples.
When it announces 'held' before sample k, the changes for k are set (each
SetParameters response is the owning node's acknowledgement), then the plant
is released (``release`` = k): the changes take effect exactly at sample k.

real time: the loop cannot wait; each change is set when the plant's clock
reaches T (t0_wall_ns + T), and the owning node announces on
/beam/parameter_changes the sample it took effect at.
"""
from __future__ import annotations

import time

from .node_params import PLANT_NODE
from .params import ConfigError


class EventDriver:
    def __init__(self, client, changes, run_id: str, lockstep: bool):
        self.client = client
        self.changes = sorted(changes, key=lambda c: (c.k, c.node))
        self.run_id = run_id
        self.lockstep = lockstep
        self.done_ks: set[int] = set()
        self.applied: list[dict] = []       # what was set, when (wall ns), lateness in real time
        self.error: str | None = None
        self._seen = 0
        self._t0_ns: int | None = None
        client.watch_status()
        client.prepare(sorted({c.node for c in self.changes} | ({PLANT_NODE} if lockstep else set())))

    @property
    def pending(self) -> list:
        return [c for c in self.changes if c.k not in self.done_ks]

    def poll(self) -> None:
        """Act on what the plant announced since the last call; sets ``error`` on a refusal."""
        if self.error or not self.pending:
            return
        statuses = self.client.statuses
        while self._seen < len(statuses):
            status = statuses[self._seen]
            self._seen += 1
            if status.get('run') != self.run_id:
                continue   # a latched status of an earlier run
            if status.get('state') == 'running' and isinstance(status.get('t0_wall_ns'), int):
                self._t0_ns = status['t0_wall_ns']
            if self.lockstep and status.get('state') == 'held' and isinstance(status.get('k'), int):
                self._release(status['k'])
                if self.error:
                    return
        if not self.lockstep and self._t0_ns is not None:
            now = time.time_ns()
            for k in sorted({c.k for c in self.pending}):
                due = [c for c in self.pending if c.k == k]
                if self._t0_ns + int(due[0].at * 1e9) > now:
                    break
                self._apply(k, due)
                if self.error:
                    return

    def _apply(self, k: int, due) -> None:
        for change in due:
            try:
                self.client.set_or_fail(change.node, dict(change.changes))
            except ConfigError as exc:
                self.error = f'event at {change.at:g} s: {exc}'
                return
            entry = {'k': k, 'at': change.at, 'node': change.node, 'set': dict(change.changes),
                     'set_wall_ns': time.time_ns()}
            if self._t0_ns is not None and not self.lockstep:
                entry['late_ms'] = (entry['set_wall_ns'] - self._t0_ns) / 1e6 - change.at * 1e3
            self.applied.append(entry)
        self.done_ks.add(k)

    def _release(self, k: int) -> None:
        due = [c for c in self.pending if c.k == k]
        if not due:
            if k not in self.done_ks:
                self.error = f'the plant held before sample {k}, where no event is'
            return
        self._apply(k, due)
        if self.error:
            return
        try:
            self.client.set_or_fail(PLANT_NODE, {'release': k})
        except ConfigError as exc:
            self.error = f'releasing the plant at sample {k}: {exc}'

    def missing(self) -> list[str]:
        """The events that were never applied (one line each)."""
        return [f'event at {c.at:g} s ({c.node}: {c.label()}) was not applied' for c in self.pending]

"""Is a recording complete? Recorded sample tags against the plant's own account (no ROS import).

The plant reports at the end of a run (its final status, recorded in the
bag) how many samples it stepped, how the run ended and, in real time, its
loop statistics. A recording is complete when the run ended as planned and
every per-sample stream holds what that account says it must:

- the plant's own streams (sensor voltages, modal state, applied voltages):
  every sample k = 0 .. steps-1 exactly once;
- in lockstep (and in-process) also the actuator commands, the controller's
  diagnostics and the disturbance: every sample exactly once (the plant
  stepped only on them);
- in real time the disturbance for every sample, and at least as many
  actuator commands as the plant accepted (the recorder subscribes to the
  same publisher, so fewer means the recording lost some).

Deadline misses are not incompleteness: they are reported as they are.
``check`` returns (complete, problems): complete is None when there is no
plant account to check against (a replay or a foreign recording), with the
reason as the only problem.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from . import topics

ENDED_AS_PLANNED = 'done'


def missing_samples(k: np.ndarray, steps: int) -> tuple[int, int, int | None]:
    """(missing, duplicated, first missing k) of a stream that must hold 0 .. steps-1 once each."""
    k = np.asarray(k, dtype=np.int64)
    inside = k[(k >= 0) & (k < steps)]
    counts = np.bincount(inside, minlength=steps) if steps > 0 else np.zeros(0, dtype=np.int64)
    absent = np.flatnonzero(counts == 0)
    return int(absent.size), int(np.sum(np.maximum(counts - 1, 0))), (int(absent[0]) if absent.size
                                                                     else None)


def check(status: Mapping | None, streams: Mapping[str, np.ndarray], mode: str | None,
          run: str | None = None, truncated: bool = False) -> tuple[bool | None, list[str]]:
    """``streams``: {topic: the sample tags (k) recorded on it}; ``status``: the plant's final
    status (state, steps, n_steps, reason, realtime)."""
    problems: list[str] = []
    if truncated:
        problems.append('the recording was not closed (truncated: the recorder crashed or was killed)')
    if not status:
        return None, problems + ['no plant status recorded (a replay or a foreign recording): '
                                 'nothing to check completeness against']
    state = status.get('state')
    steps = int(status.get('steps') or 0)
    planned = status.get('n_steps')
    if state == 'running':
        problems.append('the plant never announced the end of its run (it died, or the recording '
                        'stopped first)')
        return False, problems
    if state != ENDED_AS_PLANNED:
        why = status.get('reason') or 'no reason given'
        problems.append(f'the run ended early ({state} at step {steps}'
                        + (f' of {planned}' if planned else '') + f'): {why}')
    elif planned and steps < int(planned):
        problems.append(f'the plant stepped {steps} of {planned} samples')
    if run and status.get('run') and status['run'] != run:
        problems.append(f"the plant's status is of run {status['run']}, the recording of run {run}")
    lockstep = mode in ('lockstep', 'simulation')
    must = list(topics.PLANT_STREAMS)
    if lockstep:
        must += [topics.ACTUATOR, topics.DIAGNOSTICS, topics.DISTURBANCE]
    else:
        must += [topics.DISTURBANCE]
    for topic in must:
        k = streams.get(topic)
        if k is None:
            if topic in (topics.APPLIED, topics.DIAGNOSTICS):
                continue  # older recordings, and controllers without diagnostics
            problems.append(f'{topic} was not recorded')
            continue
        if len(k) and np.any(np.asarray(k) < 0):
            problems.append(f'{topic} carries no sample tags')
            continue
        n_missing, n_dup, first = missing_samples(k, steps)
        if n_missing:
            problems.append(f'{topic}: {n_missing} of {steps} samples missing (first: k = {first})')
        if n_dup:
            problems.append(f'{topic}: {n_dup} samples recorded twice')
    rt = status.get('realtime') or {}
    if not lockstep and rt:
        received = int(rt.get('commands_received') or 0)
        got = len(streams.get(topics.ACTUATOR, ()))
        if got < received:
            problems.append(f'{topics.ACTUATOR}: {got} commands recorded, the plant accepted '
                            f'{received}: the recording lost {received - got}')
        late_h = int(rt.get('disturbance_missing') or 0)
        if late_h:
            problems.append(f'the disturbance value was missing at {late_h} samples (held from the '
                            'sample before)')
    return not problems, problems

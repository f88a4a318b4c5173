"""Float64MultiArray topics of a bag as numpy arrays (one pass over the file)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from ..topics import FLOAT_ARRAY, parse_sample_label, split_tag
from .errors import BagError
from .scan import why


@dataclass
class Tagged:
    """One Float64MultiArray topic of a bag, message by message (n rows)."""

    log_ns: np.ndarray      # (n,) int64 receive time
    pub_ns: np.ndarray      # (n,) int64 publication (source) time
    k: np.ndarray           # (n,) int64 sample index of the tag, -1 without a tag
    run: list               # (n,) run id of the tag, '' without a tag
    data: np.ndarray        # (n, width)

    @property
    def tagged(self) -> bool:
        return bool(len(self.k)) and bool(np.all(self.k >= 0))


def read_tagged(reader, topics: Iterable[str]) -> dict:
    """{topic: Tagged} for Float64MultiArray topics, in one pass over the file.

    A message that does not decode, or has another number of values than most messages of
    its topic (a foreign publisher that claimed a peer's name, say), is left out and named
    in ``reader.warnings``: the rest of the recording stays readable."""
    from collections import Counter

    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    topics = list(topics)
    for topic in topics:
        check_array_topic(reader, topic)
    cols = {t: ([], [], [], [], []) for t in topics}
    undecodable = Counter()
    for topic, data, log_ns, pub_ns in reader.messages(topics):
        log, pub, ks, runs, rows = cols[topic]
        try:
            msg = deserialize_message(data, Float64MultiArray)
        except Exception as exc:  # noqa: BLE001 - bad CDR bytes
            undecodable[topic] += 1
            if undecodable[topic] == 1:
                reader.warnings.append(f'{reader.path}: {topic}: a message does not decode as '
                                       f'Float64MultiArray ({why(exc)}); left out')
            continue
        dims = msg.layout.dim
        tag = parse_sample_label(dims[-1].label) if dims else None
        log.append(log_ns)
        pub.append(pub_ns)
        ks.append(tag[0] if tag else -1)
        runs.append(tag[1] if tag else '')
        rows.append(msg.data)
    out = {}
    for topic, (log, pub, ks, runs, rows) in cols.items():
        widths = Counter(len(r) for r in rows)
        width = widths.most_common(1)[0][0] if rows else 0
        keep = [i for i, r in enumerate(rows) if len(r) == width]
        if len(keep) < len(rows):
            odd = ', '.join(f'{n} with {w}' for w, n in sorted(widths.items()) if w != width)
            reader.warnings.append(f'{reader.path}: {topic}: {len(rows) - len(keep)} messages '
                                   f'({odd} values; the other {len(keep)} have {width}) left out')
        out[topic] = Tagged(np.array([log[i] for i in keep], dtype=np.int64),
                            np.array([pub[i] for i in keep], dtype=np.int64),
                            np.array([ks[i] for i in keep], dtype=np.int64), [runs[i] for i in keep],
                            np.array([rows[i] for i in keep], dtype=float).reshape(len(keep), width))
    for topic, n in undecodable.items():
        if n > 1:
            reader.warnings.append(f'{reader.path}: {topic}: {n} messages in all do not decode; left out')
    return out


def read_arrays(reader, topics: Iterable[str]) -> dict:
    """{topic: (log_ns (n,) int64, data (n, width) float64)} for Float64MultiArray topics."""
    return {t: (a.log_ns, a.data) for t, a in read_tagged(reader, topics).items()}


def first_dims(reader, topic: str) -> list[tuple[str, int, int]]:
    """The data layout (label, size, stride) of the first message on ``topic``, without its
    sample tag, or []."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    from ..msgs import array_dims

    check_array_topic(reader, topic)
    for _, data, _, _ in reader.messages([topic]):
        try:
            return split_tag(array_dims(deserialize_message(data, Float64MultiArray)))[0]
        except Exception as exc:  # noqa: BLE001
            raise BagError(f'{reader.path}: {topic} message 0 does not decode ({why(exc)})') from None
    return []


def check_array_topic(reader, topic: str) -> None:
    if topic not in reader.topics:
        have = ', '.join(sorted(reader.topics)) or 'none'
        raise BagError(f'{reader.path}: no topic {topic} (topics: {have})')
    if reader.topics[topic] != FLOAT_ARRAY:
        raise BagError(f'{reader.path}: topic {topic} has type {reader.topics[topic]}, '
                       f'not {FLOAT_ARRAY}')

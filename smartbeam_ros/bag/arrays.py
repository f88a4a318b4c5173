"""Float64MultiArray topics of a bag as numpy arrays (one pass over the file)."""
from __future__ import annotations

from typing import Iterable

from ..topics import FLOAT_ARRAY
from .errors import BagError
from .scan import why


def read_arrays(reader, topics: Iterable[str]) -> dict:
    """{topic: (log_ns (n,) int64, data (n, width) float64)} for Float64MultiArray topics."""
    import numpy as np
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    topics = list(topics)
    for topic in topics:
        check_array_topic(reader, topic)
    times = {t: [] for t in topics}
    rows = {t: [] for t in topics}
    for topic, data, log_ns, _ in reader.messages(topics):
        r = rows[topic]
        try:
            msg = deserialize_message(data, Float64MultiArray)
        except Exception as exc:  # noqa: BLE001 - bad CDR bytes
            raise BagError(f'{reader.path}: {topic} message {len(r)} does not decode as '
                           f'Float64MultiArray ({why(exc)})') from None
        if r and len(msg.data) != len(r[0]):
            raise BagError(f'{reader.path}: {topic} message {len(r)} has {len(msg.data)} values, '
                           f'the first had {len(r[0])}')
        times[topic].append(log_ns)
        r.append(msg.data)
    out = {}
    for topic in topics:
        r = rows[topic]
        width = len(r[0]) if r else 0
        out[topic] = (np.array(times[topic], dtype=np.int64),
                      np.array(r, dtype=float).reshape(len(r), width))
    return out


def first_dims(reader, topic: str) -> list[tuple[str, int, int]]:
    """The layout (label, size, stride) of the first message on ``topic``, or []."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    from ..msgs import array_dims

    check_array_topic(reader, topic)
    for _, data, _, _ in reader.messages([topic]):
        try:
            return array_dims(deserialize_message(data, Float64MultiArray))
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

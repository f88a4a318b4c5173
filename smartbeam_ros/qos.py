"""The graph's QoS profiles, one definition each (rclpy; used by nodes, bags and the benchmark).

- data topics: reliable; keep-all for depth 0 (lockstep: nothing may be
  dropped, so a slow subscriber applies back-pressure), keep-last ``depth``
  otherwise (real time: a dead or slow subscriber must never block the loop);
- status topics: reliable, transient-local, keep-last 1 (latched);
- replay: reliable, volatile, keep-last 1000 (ros2 bag play uses the recorded
  offer with depth 10; the deeper queue keeps a slow Python subscriber from
  losing samples at 1 kHz);
- /clock from a replay: best effort, keep-last 1, as ros2 bag play publishes it.
"""
from __future__ import annotations


def data_qos(depth: int = 0):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    if depth:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def realtime_depth(rate: float) -> int:
    """Keep-last depth of the data topics in real time: 10 s of samples, so a subscriber (the
    recorder) may fall behind for a while without losing one, and publishing never blocks."""
    return max(int(10 * rate), 100)


def latched_qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def events_qos():
    """Parameter-change records: reliable and deep enough for a burst, like /parameter_events."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def replay_qos(depth: int = 1000):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def clock_qos():
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)

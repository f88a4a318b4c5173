"""Peers for the back-pressure test of test_trust.py, each its own process.

    python backpressure_peer.py reader N     # counts samples k = 0..N-1 on /bp/x; one JSON line
    python backpressure_peer.py raw N        # publishes N samples with rclpy's bare publish
    python backpressure_peer.py tagged N     # publishes N samples with nodes.tagged.TaggedPublisher

Both publishers use the lockstep QoS (qos.data_qos(0): reliable keep-all), wait for the reader,
print 'ready', wait for a line on stdin and publish as fast as they can; then one JSON line: how many were sent, and the
first failure of the bare publish (the writer's history full of unacknowledged samples).
"""
from __future__ import annotations

import json
import os
import sys
import time

TOPIC = '/bp/x'


def main() -> int:
    role, n = sys.argv[1], int(sys.argv[2])
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    import rclpy
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import data_qos
    from smartbeam_ros.topics import parse_sample_label
    rclpy.init()
    node = rclpy.create_node(f'bp_{role}')
    if role == 'reader':
        seen = []
        node.create_subscription(Float64MultiArray, TOPIC,
                                 lambda m: seen.append(parse_sample_label(m.layout.dim[-1].label)[0]),
                                 data_qos(0))
        deadline = time.monotonic() + 60
        while len(seen) < n and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        print(json.dumps({'received': len(seen), 'in_order': seen == list(range(len(seen)))}), flush=True)
        return 0
    if role == 'tagged':
        from smartbeam_ros.nodes.tagged import TaggedPublisher
        pub = TaggedPublisher(node, TOPIC, [('x', 1, 1)], data_qos(0))
        raw_pub = pub.publisher
    else:
        from smartbeam_ros.msgs import make_array
        from smartbeam_ros.topics import sample_label
        raw_pub = node.create_publisher(Float64MultiArray, TOPIC, data_qos(0))
        msg = make_array([0.0], [('x', 1, 1), (sample_label(0, 'bp'), 1, 1)])
    while raw_pub.get_subscription_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.05)
    print('ready', flush=True)
    sys.stdin.readline()   # 'go': the test has stopped the reader
    sent, failure = 0, None
    for k in range(n):
        if role == 'tagged':
            pub.publish([float(k)], k, 'bp')
        else:
            msg.layout.dim[-1].label = sample_label(k, 'bp')
            try:
                raw_pub.publish(msg)
            except Exception as exc:  # noqa: BLE001 - what the test is about
                failure = f'sample {k}: {str(exc).splitlines()[0]}'
                break
        sent += 1
    dropped = sum(pub.failures.by_reason.values()) if role == 'tagged' else None
    print(json.dumps({'sent': sent, 'failure': failure, 'dropped': dropped}), flush=True)
    from rclpy.duration import Duration
    raw_pub.wait_for_all_acked(Duration(seconds=30))
    return 0


if __name__ == '__main__':
    sys.exit(main())

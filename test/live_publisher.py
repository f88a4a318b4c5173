"""Test publisher for test_live.py: the /beam data topics at ``rate`` Hz, as the graph's nodes
offer them in lockstep (reliable keep-all, where a slow reliable reader would push back).

Sample k on data topic i (not the modal state) carries [k, i, t_pub, v_0, ..., v_{m-1}] with
t_pub = time.time() at publish and v_j = value(k, i, j); the modal state carries the real
layout, [q_1, q_2, qdot_1, qdot_2] with q_i = modal(k, i), tagged 'k=<k> run=rlive'. The
plant status is published once, latched, {"state": "running"}. On SIGINT/SIGTERM it prints one
JSON line with the achieved rate and exits 0.

    python live_publisher.py [rate_hz]
"""
from __future__ import annotations

import json
import os
import sys
import time

DATA_TOPICS = ('/beam/sensor_voltage', '/beam/actuator_voltage', '/beam/disturbance',
               '/beam/controller_diagnostics')
N_VALUES = {'/beam/sensor_voltage': 2, '/beam/actuator_voltage': 2, '/beam/disturbance': 1,
            '/beam/controller_diagnostics': 10}
MODAL = '/beam/modal_state'


def value(k: int, i: int, j: int) -> float:
    return k * 1e-3 * (j + 1) + 100.0 * i


def modal(k: int, i: int) -> float:
    """q_i at sample k: a slow oscillation of a size the beam sees (1e-4)."""
    import math
    return 1e-4 * math.sin(0.01 * k + i) / (i + 1)


def main() -> int:
    rate = float(sys.argv[1]) if len(sys.argv) > 1 else 1000.0
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    import signal
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    node = rclpy.create_node('live_test_publisher')
    keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = []
    for i, topic in enumerate(DATA_TOPICS):
        msg = Float64MultiArray()
        n = 3 + N_VALUES[topic]
        msg.layout.dim = [MultiArrayDimension(label='k,topic,t_pub,values', size=n, stride=n)]
        pubs.append((i, topic, node.create_publisher(Float64MultiArray, topic, keep_all), msg))
    mpub = node.create_publisher(Float64MultiArray, MODAL, keep_all)
    mmsg = Float64MultiArray()
    mmsg.layout.dim = [MultiArrayDimension(label='q,qdot', size=2, stride=4),
                       MultiArrayDimension(label='mode', size=2, stride=2),
                       MultiArrayDimension(label='k=0 run=rlive', size=1, stride=1)]
    status_pub = node.create_publisher(String, '/beam/plant_status', latched)
    status_pub.publish(String(data=json.dumps({'state': 'running', 'rate': rate})))
    period = 1.0 / rate
    k = 0
    t0 = time.monotonic()
    next_t = t0
    while not stop:
        now = time.monotonic()
        if now < next_t:
            time.sleep(next_t - now)
        t_pub = time.time()
        for i, topic, pub, msg in pubs:
            msg.data = [float(k), float(i), t_pub] + [value(k, i, j) for j in range(N_VALUES[topic])]
            pub.publish(msg)
        mmsg.data = [modal(k, 0), modal(k, 1), 0.0, 0.0]
        mmsg.layout.dim[2].label = f'k={k} run=rlive'
        mpub.publish(mmsg)
        k += 1
        next_t += period
    elapsed = time.monotonic() - t0
    print(json.dumps({'samples': k, 'elapsed': round(elapsed, 3), 'rate': round(k / elapsed, 1)}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

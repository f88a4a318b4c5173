"""`smartbeam estop`: the emergency stop, from the command line (nodes/estop.py)."""
from __future__ import annotations

import os
import sys
import time


def register(subparsers):
    p = subparsers.add_parser(
        'estop', help='emergency stop: zero actuation now, the run ends',
        description='Call the plant\'s /beam/emergency_stop service (lifecycle_msgs/srv/ChangeState) '
                    'and publish the latched /beam/emergency_stop message, so the controller '
                    'commands zero and the plant\'s amplifier output goes to zero. Exit 0 when the '
                    'plant acknowledged the stop, 1 when no plant answered within --timeout (the '
                    'latched message is published anyway). Discovery stays on localhost unless '
                    'ROS_AUTOMATIC_DISCOVERY_RANGE is set.')
    p.add_argument('--reason', default='emergency stop from the command line', metavar='TEXT',
                   help='why (recorded in the bag and the run\'s report)')
    p.add_argument('--domain-id', type=int, default=None, metavar='N', help='ROS_DOMAIN_ID')
    p.add_argument('--timeout', type=float, default=10.0, metavar='S',
                   help='how long to wait for the plant\'s service (default 10)')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..params import ConfigError
    from ..locations import check_domain_id
    check_domain_id(args.domain_id)
    if not args.timeout > 0:
        raise ConfigError(f'--timeout {args.timeout!r} is invalid; allowed: > 0 s')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    from ..locations import ensure_ament_prefix
    ensure_ament_prefix()
    import rclpy
    from lifecycle_msgs.srv import ChangeState
    from std_msgs.msg import String
    from ..qos import latched_qos
    from ..topics import EMERGENCY_STOP, stop_message
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=args.domain_id)
    node = rclpy.create_node('smartbeam_estop', context=ctx)
    try:
        pub = node.create_publisher(String, EMERGENCY_STOP, latched_qos())
        msg = String()
        msg.data = stop_message(args.reason, '/smartbeam_estop')
        pub.publish(msg)
        client = node.create_client(ChangeState, EMERGENCY_STOP)
        deadline = time.monotonic() + args.timeout
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        while not client.service_is_ready() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not client.service_is_ready():
            print(f'smartbeam estop: error: no plant answered on {EMERGENCY_STOP} within '
                  f'{args.timeout:g} s; the latched stop message was published', file=sys.stderr)
            _linger(executor, 1.0)
            return 1
        req = ChangeState.Request()
        req.transition.label = args.reason
        future = client.call_async(req)
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not future.done() or not future.result().success:
            print(f'smartbeam estop: error: the plant did not acknowledge the stop within '
                  f'{args.timeout:g} s; the latched stop message was published', file=sys.stderr)
            return 1
        print('emergency stop acknowledged by the plant')
        _deliver(node, pub, executor, EMERGENCY_STOP)
        return 0
    finally:
        node.destroy_node()
        ctx.try_shutdown()


def _deliver(node, pub, executor, topic: str, limit: float = 5.0) -> None:
    """Stay until the latched stop has reached every subscriber discovery knows of (the
    recorder, the controller): matched and acknowledged, at most ``limit`` seconds (a
    publisher that exits first leaves late subscribers without it)."""
    from rclpy.duration import Duration
    _linger(executor, 0.2)
    end = time.monotonic() + limit
    while time.monotonic() < end:
        known = node.count_subscribers(topic)
        if pub.get_subscription_count() >= known and pub.wait_for_all_acked(Duration(seconds=0.2)):
            return
        executor.spin_once(timeout_sec=0.05)


def _linger(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)

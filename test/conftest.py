"""Shared test set-up: loopback discovery always, a distinct ROS domain per test,
and a tester rclpy node (own context) for tests that talk to node processes."""
import itertools
import os
import sys

import pytest

# Never let a test's DDS traffic leave loopback (also for every subprocess).
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
# The tests' own ROS nodes get the Fast DDS profile the CLI gives its process (20 ms heartbeats).
from smartbeam_ros.locations import with_fastdds_profile  # noqa: E402
with_fastdds_profile(os.environ)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_domains = itertools.count()


# Concurrent test sessions on one machine can be kept apart entirely by giving
# each its own range: SMARTBEAM_TEST_DOMAINS=FIRST:COUNT (default 1:100).
_FIRST, _COUNT = (int(v) for v in os.environ.get('SMARTBEAM_TEST_DOMAINS', '1:100').split(':'))


def next_domain_id() -> int:
    # Spread by pid so concurrent pytest sessions in one range rarely meet.
    return _FIRST + (os.getpid() * 13 + next(_domains)) % _COUNT


@pytest.fixture
def ros_domain(monkeypatch):
    """A fresh ROS_DOMAIN_ID for this test and the processes it starts."""
    domain = next_domain_id()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    return domain


@pytest.fixture
def tester(ros_domain):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = rclpy.create_node('tester', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    node.executor_ = executor
    try:
        yield node
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        ctx.try_shutdown()

"""Shared test set-up: loopback discovery always, a distinct ROS domain per test."""
import itertools
import os
import sys

import pytest

# Never let a test's DDS traffic leave loopback (also for every subprocess).
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_domains = itertools.count()


def next_domain_id() -> int:
    # Spread by pid so concurrent pytest sessions on one machine rarely meet.
    return 1 + (os.getpid() * 13 + next(_domains)) % 100


@pytest.fixture
def ros_domain(monkeypatch):
    """A fresh ROS_DOMAIN_ID for this test and the processes it starts."""
    domain = next_domain_id()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    return domain

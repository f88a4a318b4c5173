"""Shared test set-up: loopback discovery always, a distinct ROS domain per test,
and a tester rclpy node (own context) for tests that talk to node processes."""
import itertools
import os
import signal
import sys
import time

import pytest

# Never let a test's DDS traffic leave loopback (also for every subprocess).
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
# The tests' own ROS nodes get the Fast DDS profile the CLI gives its process (20 ms heartbeats).
from smartbeam_ros.locations import with_fastdds_profile  # noqa: E402
with_fastdds_profile(os.environ)

# Tests press Ctrl-C (SIGINT) on commands as a user at a terminal does. A suite started in
# the background of a non-interactive shell (`make test &`) inherits SIGINT ignored and would
# pass that on to every command it starts, which then rightly keeps ignoring it; a Python
# handler here is reset to the default in each child at exec.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# Every process this session starts carries this mark, so a leak check can find (and end) its
# own processes and no one else's.
os.environ['SMARTBEAM_TEST_SESSION'] = str(os.getpid())

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_domains = itertools.count()


# Concurrent test sessions on one machine can be kept apart entirely by giving
# each its own range: SMARTBEAM_TEST_DOMAINS=FIRST:COUNT (default 1:100).
_FIRST, _COUNT = (int(v) for v in os.environ.get('SMARTBEAM_TEST_DOMAINS', '1:100').split(':'))


def next_domain_id() -> int:
    # Spread by pid so concurrent pytest sessions in one range rarely meet.
    return _FIRST + (os.getpid() * 13 + next(_domains)) % _COUNT


def session_processes(domain: int) -> list[tuple[int, str]]:
    """(pid, command line) of the processes this test session started that are still in
    ``domain`` (by their environment, as they were started)."""
    found = []
    mark = f'SMARTBEAM_TEST_SESSION={os.getpid()}'
    for entry in os.listdir('/proc'):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f'/proc/{entry}/environ', 'rb') as f:
                env = f.read().decode(errors='replace').split('\0')
            with open(f'/proc/{entry}/cmdline', 'rb') as f:
                cmd = f.read().decode(errors='replace').replace('\0', ' ').strip()
        except OSError:
            continue
        if mark in env and f'ROS_DOMAIN_ID={domain}' in env:
            found.append((int(entry), cmd))
    return found


@pytest.fixture
def ros_domain(monkeypatch):
    """A fresh ROS_DOMAIN_ID for this test and the processes it starts.

    A test must stop what it started: a process of this session still in the domain 10 s after
    the test is ended here and the test errors, naming it (a leaked node once made a later test
    on the same domain, 100 tests on, fail in CI)."""
    domain = next_domain_id()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    yield domain
    deadline = time.monotonic() + 10.0
    while session_processes(domain) and time.monotonic() < deadline:
        time.sleep(0.1)
    leaked = session_processes(domain)
    for pid, _ in leaked:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not leaked, f'processes left running in domain {domain}: ' + '; '.join(
        f'{pid} {cmd[:120]}' for pid, cmd in leaked)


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

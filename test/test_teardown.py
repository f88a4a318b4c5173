"""A node whose middleware teardown hangs still ends, and says how.

Fast DDS 3.2 can deadlock deleting a participant (``set_listener`` spinning on
a discovery callback that waits for a lock the deleting thread holds), inside
a pybind call that keeps the GIL. The hang is reproduced here by a C call made
with the GIL held (``ctypes.PyDLL``), which no Python-level timer could end.
"""
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from smartbeam_ros.node_params import TEARDOWN_SIGNAL

HANG = textwrap.dedent('''
    import ctypes, sys
    from smartbeam_ros.nodes.common import teardown_watchdog
    code = int(sys.argv[1])
    with teardown_watchdog(code, limit=0.5):
        ctypes.PyDLL(None).sleep(60)   # holds the GIL, as the hung rcl_node_fini does
    sys.exit(code)
''')


def run_hanging_teardown(code: int) -> tuple[subprocess.CompletedProcess, float]:
    started = time.monotonic()
    proc = subprocess.run([sys.executable, '-c', HANG, str(code)], capture_output=True,
                          text=True, timeout=30)
    return proc, time.monotonic() - started


def test_a_node_that_finished_its_work_ends_a_hung_teardown_by_the_agreed_signal():
    proc, took = run_hanging_teardown(0)
    assert proc.returncode == -TEARDOWN_SIGNAL == -signal.SIGALRM
    assert took < 20


def test_a_failing_node_ends_a_hung_teardown_with_a_failure_and_its_stacks():
    proc, took = run_hanging_teardown(1)
    assert proc.returncode == 1
    assert 'Timeout' in proc.stderr and 'File' in proc.stderr   # faulthandler's stack dump
    assert took < 20


def test_a_teardown_that_finishes_leaves_the_exit_code_alone():
    # Quick teardown, then longer than the limit before exiting: a watchdog left armed would fire.
    script = (HANG.replace('ctypes.PyDLL(None).sleep(60)', 'pass')
              .replace('sys.exit(code)', 'import time; time.sleep(1.5); sys.exit(code)'))
    for code in (0, 3):
        proc = subprocess.run([sys.executable, '-c', script, str(code)], capture_output=True,
                              text=True, timeout=30)
        assert proc.returncode == code, proc.stderr


@pytest.mark.parametrize('code, done', [(0, True), (-TEARDOWN_SIGNAL, True), (None, False),
                                        (1, False), (-signal.SIGKILL, False)])
def test_the_launcher_reads_the_watchdog_signal_as_work_done(code, done):
    from smartbeam_ros.experiment import _work_done
    assert _work_done(code) is done

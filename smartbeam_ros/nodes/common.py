"""What every smartbeam node shares: main() with clean shutdown, and fast spinning.

The nodes are thin: the physics and control live in the pure modules,
parameters in ``nodes.parameters``, per-sample messages in ``nodes.tagged``.
Here: :func:`run_node` (``--help``, one-line errors, the stop signals) and
:class:`FastSpinner` (per-sample topics served straight from a wait set).

Stopping: SIGINT, SIGTERM and SIGHUP (and the parent's death, which the
launcher turns into SIGTERM) set :data:`STOP`; every loop checks it, so a
node ends its run in an orderly way: the plant announces it, the controller
commands zero, the recorder closes its bag, and only then is the node
destroyed and rclpy shut down. A second signal interrupts at once.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
from contextlib import ExitStack, contextmanager
from typing import Any, Callable, Mapping

from ..locations import ensure_ament_prefix
from ..node_params import (FIFO_DROPPED_LOG, PROCESS_CPU_ENV, PROCESS_CPU_LOG,
                           REALTIME_NOT_APPLIED_LOG, TEARDOWN_LIMIT_S, TEARDOWN_SIGNAL)
from ..params import ConfigError, ParamSpec

# rclpy imports are deferred to functions so `--help` stays fast and ROS-free.

STOP = threading.Event()          # a stop was asked for (signal, parent gone, emergency stop)
STOP_REASON: list[str] = []


def request_stop(reason: str) -> None:
    if not STOP.is_set():
        STOP_REASON.append(reason)
    STOP.set()


def _on_signal(signum, frame):
    if STOP.is_set():
        raise KeyboardInterrupt  # a second signal: stop now
    request_stop(f'stopped by {signal.Signals(signum).name}')


def running(node) -> bool:
    """The node's loops go on while this holds."""
    return not STOP.is_set() and node.context.ok()

def steady_clock():
    from rclpy.clock import Clock, ClockType
    return Clock(clock_type=ClockType.STEADY_TIME)


# A SCHED_FIFO thread that runs this long without blocking is a runaway: a loop that cannot
# keep up (real time at a rate the cores cannot carry) or the middleware spinning for room.
# On two cores three such nodes took 95 % of both (the kernel's RT throttling leaves 5 %):
# the recorder, the launcher and every other process starved for minutes, and the nodes
# could not even act on SIGTERM. RLIMIT_RTTIME (as rtkit sets it for audio servers) makes the
# kernel send SIGXCPU after the soft limit: the node then drops to normal scheduling and says
# so; should it not get to run its handler (a thread spinning in C holding the GIL), the
# kernel kills it at the hard limit. A healthy loop blocks at every sample, far below both.
RT_RUNAWAY_SOFT_US = 500_000
RT_RUNAWAY_HARD_US = 3_000_000
FIFO_DROPPED: list[str] = []      # the line saying why SCHED_FIFO was given up in this process's life
NOT_APPLIED: list[str] = []       # the realtime_priority this process was given and never got


def apply_realtime_priority(node, priority: int) -> bool:
    """Put every thread of this process (rclpy's and the middleware's) under
    SCHED_FIFO at ``priority``; threads they start later inherit it. A runaway thread
    (RT_RUNAWAY_SOFT_US without blocking) puts them all back to normal scheduling."""
    if not priority:
        return False
    import resource
    try:
        resource.setrlimit(resource.RLIMIT_RTTIME, (RT_RUNAWAY_SOFT_US, RT_RUNAWAY_HARD_US))
        signal.signal(signal.SIGXCPU, lambda signum, frame: _drop_fifo(node))
        for tid in os.listdir('/proc/self/task'):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError, ValueError) as exc:
        _to_normal_scheduling()
        NOT_APPLIED[:] = [f'{REALTIME_NOT_APPLIED_LOG}: realtime_priority {priority} '
                          f'({exc.__class__.__name__}: needs CAP_SYS_NICE); running with normal '
                          'scheduling']
        node.get_logger().warning(NOT_APPLIED[0])
        return False
    node.get_logger().info(f'running under SCHED_FIFO priority {priority}')
    return True


def _to_normal_scheduling() -> None:
    for tid in os.listdir('/proc/self/task'):
        try:
            os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass   # a thread that ended meanwhile
    if _TIGHT_SLACK:
        # Leaving SCHED_FIFO gives the thread the default 50 us slack back (kernel 6.x).
        tighten_timer_slack()


# Under normal scheduling the kernel may end a timed wait up to the thread's timer slack late
# (50 us by default; SCHED_FIFO threads have none): a real-time tick at 2 kHz lost a tenth of
# its period to it on every sample. cyclictest sets it to 1 ns for the same reason.
_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30
_TIGHT_SLACK: list[bool] = []     # this process asked for it (kept across a FIFO drop)


def _prctl(option: int, value: int = 0) -> int:
    import ctypes
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(option, ctypes.c_ulong(value), ctypes.c_ulong(0), ctypes.c_ulong(0),
                          ctypes.c_ulong(0))
    except (OSError, AttributeError):
        return -1   # no prctl (not Linux)


def tighten_timer_slack() -> None:
    """The calling thread's timer slack to 1 ns (timer_slack_ns() says what the kernel made of it)."""
    _TIGHT_SLACK[:] = [True]
    _prctl(_PR_SET_TIMERSLACK, 1)


def timer_slack_ns() -> int | None:
    """The kernel's timer slack of the calling thread (0 under SCHED_FIFO), None where unknown."""
    value = _prctl(_PR_GET_TIMERSLACK)
    return value if value >= 0 else None


def _drop_fifo(node) -> None:
    """SIGXCPU: a SCHED_FIFO thread of this node ran RT_RUNAWAY_SOFT_US without blocking."""
    _to_normal_scheduling()
    if not FIFO_DROPPED:
        reason = (f'a thread ran {RT_RUNAWAY_SOFT_US / 1e6:g} s without blocking (the loop cannot '
                  'keep up with its rate on this machine); the node runs on with normal scheduling '
                  'so the rest of the machine runs')
        FIFO_DROPPED.append(f'{FIFO_DROPPED_LOG}: {reason}')
        try:
            node.get_logger().error(FIFO_DROPPED[0])
        except Exception:
            pass   # the node is being destroyed: the line stays in FIFO_DROPPED


def remind_scheduling(node) -> None:
    """At the start of each run: log again, word for word, that this process runs without the
    SCHED_FIFO it was given (never applied, or dropped). A session attached to a graph that
    stays up reads it from /rosout, which keeps only a node's last 10 s for a late reader:
    the line of the node's start is gone by then."""
    for line in NOT_APPLIED:
        node.get_logger().warning(line)
    for line in FIFO_DROPPED:
        node.get_logger().error(line)


class CpuWakeupLatency:
    """A PM QoS request on /dev/cpu_dma_latency: while it is held, no CPU enters an idle state
    whose exit takes longer than ``us`` microseconds (0: the CPUs poll instead of halting). The
    kernel drops the request when the file is closed, also when the process dies."""

    PATH = '/dev/cpu_dma_latency'

    def __init__(self):
        self._file = None

    def hold(self, node, us: int) -> bool:
        if us < 0 or self._file is not None:
            return False
        import struct
        try:
            f = open(self.PATH, 'wb', buffering=0)
            f.write(struct.pack('i', int(us)))
        except OSError as exc:
            node.get_logger().warning(f'{REALTIME_NOT_APPLIED_LOG}: cpu_dma_latency {us} '
                                      f'({exc.__class__.__name__}: needs write access to '
                                      f'{self.PATH}); CPUs may idle deeply')
            return False
        self._file = f
        return True

    def release(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def wants_help(argv) -> bool:
    before_ros = argv[1:argv.index('--ros-args')] if '--ros-args' in argv else argv[1:]
    return '-h' in before_ros or '--help' in before_ros


def print_help(name: str, summary: str, specs: Mapping[str, ParamSpec]) -> None:
    print(f'usage: {name} [--ros-args --params-file FILE -p name:=value ...]\n')
    print(summary + '\n')
    print('parameters:')
    for spec in specs.values():
        unit = f' [{spec.unit}]' if spec.unit else ''
        print(f'  {spec.name} (default {spec.default!r}){unit}: {spec.description}. '
              f'Allowed: {spec.allowed()}')


def run_node(name: str, summary: str, specs_fn: Callable[[], Mapping[str, ParamSpec]],
             factory: Callable[[list[str]], Any], argv=None) -> int:
    """Standard main: --help, rclpy.init, build the node, spin, orderly stop.

    The node object may define ``spin()`` (its own loop), ``exit_code`` and
    ``close()`` (called on every exit path, e.g. to finish a bag).
    """
    argv = list(sys.argv if argv is None else argv)
    if wants_help(argv):
        print_help(name, summary, specs_fn())
        return 0
    ensure_ament_prefix()
    import faulthandler
    faulthandler.enable()  # a crash in the middleware still leaves a Python traceback in the log
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    try:
        # The node handles its stop signals itself, so the context stays usable
        # until the run has been wound down (final status, zero command, bag closed).
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # e.g. an unparsable --params-file: rcl says why
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f'{name}: error: {first}', file=sys.stderr, flush=True)
        return 2
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _on_signal)
    node = None
    code = 0
    try:
        node = factory(argv)
        if hasattr(node, 'spin'):
            node.spin()
        else:
            while running(node.node):
                rclpy.spin_once(node.node, timeout_sec=0.1)
        code = getattr(node, 'exit_code', 0)
    except ConfigError as exc:
        print(f'{name}: error: {exc}', file=sys.stderr, flush=True)
        code = 2
    except KeyboardInterrupt:
        code = getattr(node, 'exit_code', 0) if node is not None else 130
    finally:
        if node is not None and hasattr(node, 'close'):
            try:
                node.close()
                code = code or getattr(node, 'exit_code', 0)  # closing can find a problem too
            except Exception as exc:  # a failing close must still let the others run
                print(f'{name}: error while closing: {one_line(exc)}', file=sys.stderr, flush=True)
                code = code or 1
        if os.environ.get(PROCESS_CPU_ENV):
            print(f'{PROCESS_CPU_LOG} {time.process_time():.6f}', flush=True)
        with teardown_watchdog(code):
            if node is not None:
                try:
                    node.node.destroy_node()
                except Exception:  # noqa: BLE001 - the process ends anyway
                    pass
            rclpy.try_shutdown()
    return code


@contextmanager
def teardown_watchdog(code: int, limit: float = TEARDOWN_LIMIT_S):
    """End the process if the middleware teardown hangs.

    Fast DDS 3.2 can deadlock deleting a participant while a discovery
    callback for a departing peer runs (``set_listener`` spins on the callback,
    which waits on a lock the deleting thread holds); the pybind call keeps the
    GIL, so no Python thread can help. The watchdogs here need no GIL: a node
    that finished its work (``code`` 0) ends by SIGALRM, which the launcher
    reads as "done, teardown hung"; a failing node ends through faulthandler
    with exit 1 and the stacks in its log.
    """
    import faulthandler
    sys.stdout.flush()
    sys.stderr.flush()
    if code == 0:
        signal.signal(TEARDOWN_SIGNAL, signal.SIG_DFL)
        signal.setitimer(signal.ITIMER_REAL, limit)
    else:
        faulthandler.dump_traceback_later(limit, exit=True)
    try:
        yield
    finally:
        if code == 0:
            signal.setitimer(signal.ITIMER_REAL, 0)
        else:
            faulthandler.cancel_dump_traceback_later()


def one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else exc.__class__.__name__


class FastSpinner:
    """Serve a node's hot subscriptions straight from a wait set.

    rclpy's executor costs far more per message than the transport itself;
    the per-sample topics are taken here directly (same callbacks, same
    thread, each message exactly once), while services, timers and the other
    subscriptions still go through a normal executor every ``service_period``.
    As in rclpy's executor, the wait set lives only for one wait, with the
    context and every handle held "in use", so a signal-driven shutdown can
    never free them underneath it. Use it as a context manager (or call
    ``destroy``) so it is gone before the node is destroyed.
    """

    def __init__(self, node, subscriptions, service_period: float = 0.01, on_batch=None):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.signals import SignalHandlerGuardCondition
        self.node = node
        self.subs = list(subscriptions)
        self._rclpy = _rclpy
        self.sigint = SignalHandlerGuardCondition(context=node.context)
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self.service_period_ns = int(service_period * 1e9)
        self._last_service = 0
        self._info = [_wants_info(s.callback) for s in self.subs]
        self.on_batch = on_batch  # called after messages may have been taken
        self._idle = True         # the last wait brought no hot message
        from rclpy.exceptions import InvalidHandle
        self._InvalidHandle = InvalidHandle

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.destroy()

    def _held(self, held: ExitStack, entities) -> list:
        handles = []
        for e in entities:
            try:
                held.enter_context(e.handle)
                handles.append(e.handle)
            except self._InvalidHandle:
                pass  # destroyed meanwhile: nothing to wait for
        return handles

    def spin_once(self, timeout_sec: float) -> None:
        ctx = self.node.context
        if not ctx.ok():
            return
        took = False
        # Idle and waiting long (between runs): the node's services, clients, timers and
        # other subscriptions wake this wait too, so a request is answered at once, not when
        # the wait times out (every phase of a graph that stays up paid up to 50-100 ms per
        # call). In a run's hot loop they are served every service_period instead: keeping
        # them out of the wait set keeps the per-sample wait cheap.
        idle = self._idle and timeout_sec * 1e9 >= self.service_period_ns
        other_ready = False
        with ExitStack() as held:
            held.enter_context(ctx.handle)
            handles = [s.handle for s in self.subs]
            for h in handles:
                held.enter_context(h)
            sigint = self.sigint.handle
            held.enter_context(sigint)
            subs, timers, clients, services = handles, [], [], []
            if idle:
                hot = set(id(s) for s in self.subs)
                subs = handles + self._held(held, [s for s in self.node.subscriptions if id(s) not in hot])
                timers = self._held(held, self.node.timers)
                clients = self._held(held, self.node.clients)
                services = self._held(held, self.node.services)
            ws = self._rclpy.WaitSet(len(subs), 1, len(timers), len(clients), len(services), 0, ctx.handle)
            ws.clear_entities()
            for h in subs:
                ws.add_subscription(h)
            for h in timers:
                ws.add_timer(h)
            for h in clients:
                ws.add_client(h)
            for h in services:
                ws.add_service(h)
            ws.add_guard_condition(sigint)
            ws.wait(int(max(timeout_sec, 0.0) * 1e9))
            ready = ws.get_ready_entities('subscription')
            if idle:
                other_ready = bool(len(ready) > sum(1 for h in handles if h.pointer in ready)
                                   or ws.get_ready_entities('timer') or ws.get_ready_entities('client')
                                   or ws.get_ready_entities('service'))
            if ready:
                for s, h, with_info in zip(self.subs, handles, self._info):
                    if h.pointer not in ready:
                        continue
                    while True:
                        taken = h.take_message(s.msg_type, s.raw)
                        if taken is None:
                            break
                        took = True
                        if with_info:
                            s.callback(taken[0], taken[1])
                        else:
                            s.callback(taken[0])
        self._idle = not took
        if took and self.on_batch is not None:
            self.on_batch()
        now = time.monotonic_ns()
        if (other_ready or now - self._last_service >= self.service_period_ns) and ctx.ok():
            self._last_service = now
            self.executor.spin_once(timeout_sec=0.0)
            # The executor waits on every entity of the node, the hot subscriptions
            # too: a message it took must be answered as well.
            if self.on_batch is not None:
                self.on_batch()

    def spin(self, until=lambda: False) -> None:
        while running(self.node) and not until():
            self.spin_once(0.05)

    def destroy(self) -> None:
        self.executor.shutdown(timeout_sec=0.1)
        self.sigint.destroy()


def _wants_info(callback) -> bool:
    import inspect
    try:
        inspect.signature(callback).bind(object(), object())
        return True
    except TypeError:
        return False

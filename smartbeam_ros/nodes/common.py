"""What every smartbeam node shares: parameters from ParamSpecs, QoS, arrays, main().

The nodes are thin: the physics and control live in the pure modules; here we
only turn ParamSpecs into declared ROS parameters (with descriptors and an
on-set validator), check incoming arrays, and run the node with clean
shutdown and one-line errors.
"""
from __future__ import annotations

import math
import os
import sys
import time
from contextlib import ExitStack
from typing import Any, Callable, Mapping

from ..locations import ensure_ament_prefix
from ..params import ConfigError, ParamSpec

# rclpy imports are deferred to functions so `--help` stays fast and ROS-free.

_PARAM_TYPES = {
    'bool': 'PARAMETER_BOOL', 'int': 'PARAMETER_INTEGER', 'double': 'PARAMETER_DOUBLE',
    'string': 'PARAMETER_STRING', 'double_array': 'PARAMETER_DOUBLE_ARRAY',
    'int_array': 'PARAMETER_INTEGER_ARRAY', 'string_array': 'PARAMETER_STRING_ARRAY',
}
_BIG = sys.float_info.max


def steady_clock():
    from rclpy.clock import Clock, ClockType
    return Clock(clock_type=ClockType.STEADY_TIME)


def descriptor(spec: ParamSpec):
    from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                    ParameterType)
    text = spec.description + (f' [{spec.unit}]' if spec.unit else '') + f'. Allowed: {spec.allowed()}'
    d = ParameterDescriptor(name=spec.name, description=text,
                            type=getattr(ParameterType, _PARAM_TYPES[spec.kind]),
                            read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    # ROS ranges are inclusive and need both ends; open bounds are enforced by
    # the on-set callback (spec.validate) as well.
    if spec.kind in ('double', 'double_array') and (spec.low is not None or spec.high is not None):
        d.floating_point_range = [FloatingPointRange(
            from_value=float(spec.low) if spec.low is not None else -_BIG,
            to_value=float(spec.high) if spec.high is not None else _BIG, step=0.0)]
    if spec.kind in ('int', 'int_array') and (spec.low is not None or spec.high is not None):
        d.integer_range = [IntegerRange(
            from_value=int(spec.low) if spec.low is not None else -(2 ** 63),
            to_value=int(spec.high) if spec.high is not None else 2 ** 63 - 1, step=1)]
    return d


def declare_specs(node, specs: Mapping[str, ParamSpec]) -> dict[str, Any]:
    """Declare every spec on the node (read-only as the spec says); return the validated values.

    Overrides from --params-file / -p are applied by rclpy here; a wrong type
    or a value out of the descriptor's range becomes a one-line ConfigError.
    """
    from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                                  ParameterException)
    values = {}
    for name, spec in specs.items():
        default = spec.default
        if spec.kind.endswith('_array') and not default:
            raise AssertionError(f'{name}: empty array defaults cannot be typed in ROS')
        try:
            p = node.declare_parameter(name, default, descriptor(spec))
        except InvalidParameterTypeException as exc:
            raise ConfigError(f'{node.get_name()}: parameter {name} has the wrong type '
                              f'({_type_of(exc)}); allowed: {spec.allowed()}') from None
        except InvalidParameterValueException:
            given = node._parameter_overrides.get(name)
            value = given.value if given is not None else '?'
            raise ConfigError(f'{node.get_name()}: parameter {name} = {value!r} is invalid; '
                              f'allowed: {spec.allowed()}') from None
        except ParameterException as exc:
            raise ConfigError(f'{node.get_name()}: parameter {name}: {exc}') from None
        values[name] = spec.validate(_plain(p.value), node.get_name())
    return values


def _type_of(exc) -> str:
    text = str(exc)
    return text.split('\n')[0][:120]


def _plain(value):
    # rclpy returns array.array / numpy-ish sequences for arrays; specs want lists.
    if isinstance(value, (str, bytes, bool, int, float)) or value is None:
        return value
    try:
        return list(value)
    except TypeError:
        return value


def install_validator(node, specs: Mapping[str, ParamSpec],
                      check: Callable[[dict[str, Any]], None] | None = None,
                      apply: Callable[[dict[str, Any]], None] | None = None):
    """An on-set callback: validate every changed value with its spec, then the
    node's own cross-parameter ``check``; reject with the one-line reason, else
    ``apply`` the changes (at the node's next sample)."""
    from rcl_interfaces.msg import SetParametersResult

    def on_set(parameters):
        changes = {}
        try:
            for p in parameters:
                spec = specs.get(p.name)
                if spec is None:
                    continue  # rclpy-owned parameters such as use_sim_time
                changes[p.name] = spec.validate(_plain(p.value), node.get_name())
            if check is not None and changes:
                check(changes)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if apply is not None and changes:
            apply(changes)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return on_set


def finite_array(values, expected_len: int):
    """The message data as floats, or None when its length or values are bad."""
    if len(values) != expected_len:
        return None
    out = [float(v) for v in values]
    for v in out:
        if not math.isfinite(v):
            return None
    return out


class DropCounter:
    """Counts malformed input and warns at most once per ``period`` seconds."""

    def __init__(self, node, topic: str, period: float = 2.0, what: str = 'dropped malformed message on'):
        self.node, self.topic, self.period, self.what = node, topic, period, what
        self.count = 0
        self._last = -math.inf

    def drop(self, why: str):
        self.count += 1
        now = time.monotonic()
        if now - self._last >= self.period:
            self._last = now
            self.node.get_logger().warning(
                f'{self.what} {self.topic} ({why}); {self.count} so far')


class ArrayPublisher:
    """Publishes Float64MultiArray with a fixed labelled layout (built once)."""

    def __init__(self, node, topic: str, dims, qos=None):
        from std_msgs.msg import Float64MultiArray
        from ..msgs import make_array
        from ..qos import data_qos
        self._msg = make_array([0.0] * dims[0][2], dims)
        self._pub = node.create_publisher(Float64MultiArray, topic, qos or data_qos())
        self.topic = topic
        self.failures = DropCounter(node, topic, what='could not publish on')

    def publish(self, values) -> None:
        self._msg.data = [float(v) for v in values]
        try:
            self._pub.publish(self._msg)
        except Exception as exc:  # rclpy raises RCLError when the middleware refuses
            import rclpy
            if not rclpy.ok():
                raise
            self.failures.drop(f'publish failed: {str(exc).splitlines()[0][:80]}')

    @property
    def publisher(self):
        return self._pub


def apply_realtime_priority(node, priority: int) -> bool:
    """Put every thread of this process (rclpy's and the middleware's) under
    SCHED_FIFO at ``priority``; threads they start later inherit it."""
    if not priority:
        return False
    try:
        for tid in os.listdir('/proc/self/task'):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        node.get_logger().warning(f'realtime_priority {priority} not applied ({exc.__class__.__name__}: '
                                  f'needs CAP_SYS_NICE); running with normal scheduling')
        return False
    node.get_logger().info(f'running under SCHED_FIFO priority {priority}')
    return True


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
    """Standard main: --help, rclpy.init, build the node, spin, clean shutdown.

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
    from rclpy.executors import ExternalShutdownException
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # e.g. an unparsable --params-file: rcl says why
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f'{name}: error: {first}', file=sys.stderr, flush=True)
        return 2
    node = None
    code = 0
    try:
        node = factory(argv)
        if hasattr(node, 'spin'):
            node.spin()
        else:
            rclpy.spin(node.node)
        code = getattr(node, 'exit_code', 0)
    except ConfigError as exc:
        print(f'{name}: error: {exc}', file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        code = getattr(node, 'exit_code', 0) if node is not None else 0
    except Exception:
        if rclpy.ok():
            raise
        # The context was shut down by a signal while a wait was in progress.
        code = getattr(node, 'exit_code', 0) if node is not None else 0
    finally:
        if node is not None and hasattr(node, 'close'):
            try:
                node.close()
            except Exception as exc:  # a failing close must still let the others run
                print(f'{name}: error while closing: {exc}', file=sys.stderr, flush=True)
                code = code or 1
        if node is not None:
            try:
                node.node.destroy_node()
            except Exception:
                pass
        if rclpy.ok():
            rclpy.try_shutdown()
    return code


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

    def __init__(self, node, subscriptions, service_period: float = 0.01):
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

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.destroy()

    def spin_once(self, timeout_sec: float) -> None:
        ctx = self.node.context
        if not ctx.ok():
            return
        with ExitStack() as held:
            held.enter_context(ctx.handle)
            handles = [s.handle for s in self.subs]
            for h in handles:
                held.enter_context(h)
            sigint = self.sigint.handle
            held.enter_context(sigint)
            ws = self._rclpy.WaitSet(len(handles), 1, 0, 0, 0, 0, ctx.handle)
            ws.clear_entities()
            for h in handles:
                ws.add_subscription(h)
            ws.add_guard_condition(sigint)
            ws.wait(int(max(timeout_sec, 0.0) * 1e9))
            ready = ws.get_ready_entities('subscription')
            if ready:
                for s, h, with_info in zip(self.subs, handles, self._info):
                    if h.pointer not in ready:
                        continue
                    while True:
                        taken = h.take_message(s.msg_type, s.raw)
                        if taken is None:
                            break
                        if with_info:
                            s.callback(taken[0], taken[1])
                        else:
                            s.callback(taken[0])
        now = time.monotonic_ns()
        if now - self._last_service >= self.service_period_ns and ctx.ok():
            self._last_service = now
            self.executor.spin_once(timeout_sec=0.0)

    def spin(self, until=lambda: False) -> None:
        try:
            while self.node.context.ok() and not until():
                self.spin_once(0.05)
        except Exception:
            if self.node.context.ok():
                raise
            # SIGINT/SIGTERM shut the context down under us: a normal stop.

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

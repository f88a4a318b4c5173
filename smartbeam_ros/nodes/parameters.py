"""ROS parameters from the ParamSpecs: declaring, checking overrides, validating changes.

Every node declares exactly its table of ``node_params`` with a
ParameterDescriptor (description, range, read-only). On top of rclpy:

- **start-up**: a wrong type or value in a parameter file or ``-p`` is one
  line naming the parameter, the value and what is allowed
  (:func:`declare_specs`); a name in the node's own section of a parameter
  file, or in a ``-p`` override, that the node does not declare is refused
  too, since rclpy would ignore it silently (:func:`check_overrides`);
  names under ``/**`` that another node of the graph declares are not errors;
- **while running**: the node's parameter services answer every refusal in
  the same words, for rclpy's own checks (type, undeclared name, read-only)
  as well as for the node's (:class:`ParameterService`), and an accepted
  change goes to the node's ``check`` then ``apply`` (:func:`install_validator`).
"""
from __future__ import annotations

import difflib
import sys
from typing import Any, Callable, Mapping

from ..node_params import ROS_OWNED
from ..params import ConfigError, ParamSpec, load_param_file, parse_override

_PARAM_TYPES = {
    'bool': 'PARAMETER_BOOL', 'int': 'PARAMETER_INTEGER', 'double': 'PARAMETER_DOUBLE',
    'string': 'PARAMETER_STRING', 'double_array': 'PARAMETER_DOUBLE_ARRAY',
    'int_array': 'PARAMETER_INTEGER_ARRAY', 'string_array': 'PARAMETER_STRING_ARRAY',
}
_BIG = sys.float_info.max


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


def plain(value):
    """rclpy returns array.array / numpy-ish sequences for arrays; specs want lists."""
    if isinstance(value, (str, bytes, bool, int, float)) or value is None:
        return value
    try:
        return list(value)
    except TypeError:
        return value


def declare_specs(node, specs: Mapping[str, ParamSpec]) -> dict[str, Any]:
    """Declare every spec on the node (read-only as the spec says); return the validated values.

    Overrides from --params-file / -p are applied by rclpy here; a wrong type
    or a value out of the descriptor's range becomes a one-line ConfigError.
    """
    from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                                  ParameterException)
    name_of_node = node.get_name()
    values = {}
    for name, spec in specs.items():
        if spec.kind.endswith('_array') and not spec.default:
            raise AssertionError(f'{name}: empty array defaults cannot be typed in ROS')
        try:
            p = node.declare_parameter(name, spec.default, descriptor(spec))
        except (InvalidParameterTypeException, InvalidParameterValueException):
            given = node._parameter_overrides.get(name)  # what the file or -p said
            value = plain(given.value) if given is not None else None
            spec.validate_ros(value, name_of_node)  # raises the one-line reason
            raise ConfigError(f'{name_of_node}: parameter {name} = {value!r} is invalid; '
                              f'allowed: {spec.allowed()}') from None
        except ParameterException as exc:
            raise ConfigError(f'{name_of_node}: parameter {name}: {exc}') from None
        values[name] = spec.validate(plain(p.value), name_of_node)
    return values


# ------------------------------------------------------------------ overrides
def _ros_arguments(argv) -> tuple[list[str], list[str]]:
    """(parameter files, -p overrides) of the --ros-args part of a command line."""
    files, overrides = [], []
    args = list(argv)
    inside = False
    i = 0
    while i < len(args):
        a = args[i]
        if a == '--ros-args':
            inside = True
        elif a == '--' and inside:
            inside = False
        elif inside and a == '--params-file' and i + 1 < len(args):
            files.append(args[i + 1])
            i += 1
        elif inside and a in ('-p', '--param') and i + 1 < len(args):
            overrides.append(args[i + 1])
            i += 1
        i += 1
    return files, overrides


def _hint(name: str, known) -> str:
    close = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.75)
    return f' (did you mean {close[0]}?)' if close else ''


def check_overrides(node_name: str, argv, specs: Mapping[str, ParamSpec]) -> None:
    """Refuse names rclpy would silently ignore: in the node's own sections of its parameter
    files, in ``-p`` overrides, and under ``/**`` when no node of the graph declares them."""
    from ..node_params import all_nodes
    files, overrides = _ros_arguments(argv)
    own = set(specs) | ROS_OWNED
    everywhere = set(own)
    for table in all_nodes().values():
        everywhere |= set(table)
    for path in files:
        try:
            mine = load_param_file(path, [node_name])
            shared = load_param_file(path, [])   # the /** section alone
        except ConfigError:
            continue  # rcl reports unreadable files itself, before we get here
        for name in sorted(mine):
            if name in shared and name in everywhere:
                continue  # /** may carry other nodes' parameters
            if name not in own:
                raise ConfigError(f'{node_name}: {path}: unknown parameter {name}{_hint(name, own)}; '
                                  f'allowed: the parameters of {node_name} (see {node_name} --help)')
    for text in overrides:
        name = text.split(':=', 1)[0].strip()
        if ':' in name and not name.startswith('/'):   # -p node:name:=value, addressed by node
            node, _, name = name.rpartition(':')
            if node.lstrip('/') != node_name:
                continue
        if name not in own:
            raise ConfigError(f'{node_name}: -p {text}: unknown parameter {name}{_hint(name, own)}; '
                              f'allowed: the parameters of {node_name} (see {node_name} --help)')
        try:
            parse_override(text)
        except ConfigError as exc:
            raise ConfigError(f'{node_name}: {exc}') from None


# ------------------------------------------------------------------ changes
def check_change(node_name: str, specs: Mapping[str, ParamSpec], name: str, value,
                 in_run: bool = False) -> Any:
    """The validated new value of ``name`` on a running node, or the one-line reason."""
    spec = specs.get(name)
    if spec is None:
        if name in ROS_OWNED:
            return value
        raise ConfigError(f'{node_name}: {name} is not a parameter of {node_name}'
                          f'{_hint(name, specs)}; allowed: the parameters of {node_name}')
    if spec.read_only:
        raise ConfigError(f'{node_name}: parameter {name} is read-only while the node runs; '
                          'allowed: set it at start-up (--params-file or -p)')
    if spec.between_runs and in_run:
        raise ConfigError(f'{node_name}: parameter {name} is fixed while a run is in progress; '
                          'allowed: set it between runs')
    return spec.validate_ros(value, node_name)


def parameter_service(node, specs: Mapping[str, ParamSpec], in_run: Callable[[], bool] | None = None):
    """The standard parameter services of ``node`` (created with start_parameter_services=False),
    refusing in the project's words what rclpy would refuse in its own; ``in_run`` says whether
    a run is in progress (then "between runs" parameters are refused)."""
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.parameter import Parameter
    from rclpy.parameter_service import ParameterService as RclpyService

    name = node.get_name()

    def precheck(msg) -> str | None:
        param = Parameter.from_parameter_msg(msg)
        try:
            check_change(name, specs, param.name, plain(param.value),
                         bool(in_run and in_run()))
        except ConfigError as exc:
            return str(exc)
        return None

    class ParameterService(RclpyService):
        def _set_parameters_callback(self, request, response):
            for msg in request.parameters:
                reason = precheck(msg)
                if reason:
                    response.results.append(SetParametersResult(successful=False, reason=reason))
                else:
                    one = type(request)(parameters=[msg])
                    response.results.extend(super()._set_parameters_callback(
                        one, type(response)()).results)
            return response

        def _set_parameters_atomically_callback(self, request, response):
            for msg in request.parameters:
                reason = precheck(msg)
                if reason:
                    response.result = SetParametersResult(successful=False, reason=reason)
                    return response
            return super()._set_parameters_atomically_callback(request, response)

    return ParameterService(node)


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
                changes[p.name] = spec.validate(plain(p.value), node.get_name())
            if check is not None and changes:
                check(changes)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if apply is not None and changes:
            apply(changes)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return on_set


def make_node(name: str, argv, specs: Mapping[str, ParamSpec],
              in_run: Callable[[], bool] | None = None, lifecycle: bool = False):
    """An rclpy Node named ``name`` with the project's parameter services, its table declared
    and its overrides checked; returns (node, values). With ``lifecycle`` it is a managed node
    (rclpy.lifecycle: /<name>/change_state, get_state, ...; see :class:`RunControl`)."""
    check_overrides(name, argv, specs)
    if lifecycle:
        node = _lifecycle_node_class()(name, start_parameter_services=False)
    else:
        from rclpy.node import Node
        node = Node(name, start_parameter_services=False)
    from ..claims import claim_name
    try:
        # before any endpoint a twin's peers could mistake for it
        claim_name(node.context.get_domain_id(), node.get_fully_qualified_name(),
                   node.get_logger().warning)
    except ConfigError:
        node.destroy_node()
        raise
    values = declare_specs(node, specs)
    node._smartbeam_parameter_service = parameter_service(node, specs, in_run)
    return node, values


def _lifecycle_node_class():
    from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

    class RunNode(LifecycleNode):
        """A managed node whose activate starts a run and deactivate ends it: the node object
        sets ``on_activate_run`` / ``on_deactivate_run`` (returning None, or the reason the
        transition fails)."""
        on_activate_run = None
        on_deactivate_run = None

        def _hook(self, fn):
            if fn is None:
                return TransitionCallbackReturn.SUCCESS
            reason = fn()
            if reason:
                self.get_logger().error(reason)
                return TransitionCallbackReturn.FAILURE
            return TransitionCallbackReturn.SUCCESS

        def on_configure(self, state):
            return TransitionCallbackReturn.SUCCESS

        def on_activate(self, state):
            return self._hook(self.on_activate_run)

        def on_deactivate(self, state):
            return self._hook(self.on_deactivate_run)

        def on_cleanup(self, state):
            return TransitionCallbackReturn.SUCCESS

        def on_shutdown(self, state):
            return TransitionCallbackReturn.SUCCESS

    return RunNode

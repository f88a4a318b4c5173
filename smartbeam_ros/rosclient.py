"""A client of a running graph: the standard parameter services and the plant's status.

An rclpy node in a context of its own (so it can live beside other nodes in a
process, and a library user's rclpy.init is not touched). What ``ros2 param``
does, without ros2cli: list, get, set and describe through the
``/<node>/list_parameters``, ``get_parameters``, ``set_parameters`` and
``describe_parameters`` services, with values written as ``-p`` writes them
(YAML); and the plant's latched ``/beam/plant_status``.

Used by the application layer (timed parameter changes, a graph that stays
up) and by ``smartbeam param``. It does not import the nodes.
"""
from __future__ import annotations

import json
import os
import time
from typing import Any

from .params import ConfigError

_SERVICE_WAIT_S = 10.0


class GraphClient:
    def __init__(self, name: str = 'smartbeam_client', domain_id: int | None = None):
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        from .locations import ensure_ament_prefix
        ensure_ament_prefix()
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self._rclpy = rclpy
        self.ctx = rclpy.Context()
        from .locations import check_domain_id
        check_domain_id(os.environ.get('ROS_DOMAIN_ID'), 'ROS_DOMAIN_ID')
        rclpy.init(context=self.ctx, domain_id=check_domain_id(domain_id))
        self.node = rclpy.create_node(name, context=self.ctx, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._clients: dict = {}
        self._status_sub = None
        self.statuses: list[dict] = []
        self.recorder_statuses: list[str] = []
        self._log_sub = None
        self.marked: dict[str, list[str]] = {}   # node -> its /rosout lines holding a marker

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self.ctx.try_shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(end - time.monotonic(), 0.0)))

    # ------------------------------------------------------------ services
    def _client(self, node: str, srv: str):
        from rcl_interfaces import srv as srvs
        key = (node, srv)
        if key not in self._clients:
            kind = {'list_parameters': srvs.ListParameters, 'get_parameters': srvs.GetParameters,
                    'set_parameters': srvs.SetParameters,
                    'describe_parameters': srvs.DescribeParameters}[srv]
            self._clients[key] = self.node.create_client(kind, f'/{node.lstrip("/")}/{srv}')
        return self._clients[key]

    def prepare(self, nodes, srv: str = 'set_parameters') -> None:
        """Make the service clients now, so that discovery has matched them with the nodes'
        servers by the time they are called (a client made at a timed event's instant took up
        to 0.6 s before its first call was answered)."""
        for node in nodes:
            self._client(node, srv)

    def wait_prepared(self, timeout: float = _SERVICE_WAIT_S) -> list[str]:
        """Spin until every prepared client has matched its server; the nodes still unmatched
        after ``timeout`` (empty: all ready)."""
        deadline = time.monotonic() + timeout
        while True:
            waiting = sorted({node for (node, _), c in self._clients.items() if not c.service_is_ready()})
            if not waiting or time.monotonic() > deadline:
                return waiting
            self.executor.spin_once(timeout_sec=0.05)

    def _call(self, node: str, srv: str, request, timeout: float = _SERVICE_WAIT_S):
        return self._call_client(self._client(node, srv), node, srv, request, timeout)

    def _call_client(self, client, node: str, srv: str, request, timeout: float = _SERVICE_WAIT_S):
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise ConfigError(f'node {node} not found (no /{node.lstrip("/")}/{srv} service within '
                                  f'{timeout:g} s); allowed: a running node of this ROS domain')
            self.executor.spin_once(timeout_sec=0.05)
        future = client.call_async(request)
        while not future.done():
            if time.monotonic() > deadline:
                raise ConfigError(f'node {node} did not answer {srv} within {timeout:g} s')
            self.executor.spin_once(timeout_sec=0.05)
        return future.result()

    def _call_many(self, calls, timeout: float = _SERVICE_WAIT_S) -> list:
        """Several (client, node, srv, request) calls at once: all sent, then all awaited (a
        graph's nodes answer in parallel); the responses in order."""
        deadline = time.monotonic() + timeout
        for client, node, srv, _ in calls:
            while not client.service_is_ready():
                if time.monotonic() > deadline:
                    raise ConfigError(f'node {node} not found (no /{node.lstrip("/")}/{srv} service '
                                      f'within {timeout:g} s); allowed: a running node of this ROS domain')
                self.executor.spin_once(timeout_sec=0.05)
        futures = [client.call_async(request) for client, _, _, request in calls]
        while not all(f.done() for f in futures):
            if time.monotonic() > deadline:
                late = [node for (_, node, srv, _), f in zip(calls, futures) if not f.done()]
                raise ConfigError(f'node {late[0]} did not answer {calls[0][2]} within {timeout:g} s')
            self.executor.spin_once(timeout_sec=0.05)
        return [f.result() for f in futures]

    def wait_for_all(self, nodes, timeout: float = 30.0) -> None:
        """Until every node's parameter services answer (ConfigError naming the first that does
        not), asked of all at once."""
        self._call_many([(self._client(n, 'list_parameters'), n, 'list_parameters',
                          self._request('list_parameters')) for n in nodes], timeout)

    def set_many_atomically(self, values: dict[str, dict[str, Any]]) -> None:
        """SetParametersAtomically on several nodes at once: each node all of its values or
        none; ConfigError with the first refusal's reason."""
        from rcl_interfaces.srv import SetParametersAtomically
        from rclpy.parameter import Parameter
        calls = []
        for node, vals in values.items():
            client = self._clients.get((node, 'atomic'))
            if client is None:
                client = self._clients[(node, 'atomic')] = self.node.create_client(
                    SetParametersAtomically, f'/{node.lstrip("/")}/set_parameters_atomically')
            msgs = [Parameter(name, value=value).to_parameter_msg() for name, value in vals.items()]
            calls.append((client, node, 'set_parameters_atomically',
                          SetParametersAtomically.Request(parameters=msgs)))
        for (_, node, _, _), r in zip(calls, self._call_many(calls)):
            if not r.result.successful:
                raise ConfigError(r.result.reason or f'{node} refused the run\'s parameters')

    def wait_for(self, node: str, timeout: float = 30.0) -> None:
        """Until ``node``'s parameter services answer (ConfigError naming it after ``timeout``)."""
        self._call(node, 'list_parameters', self._request('list_parameters'), timeout)

    @staticmethod
    def _request(srv: str, **kw):
        from rcl_interfaces import srv as srvs
        kind = {'list_parameters': srvs.ListParameters, 'get_parameters': srvs.GetParameters,
                'set_parameters': srvs.SetParameters,
                'describe_parameters': srvs.DescribeParameters}[srv]
        return kind.Request(**kw)

    def list_parameters(self, node: str) -> list[str]:
        r = self._call(node, 'list_parameters', self._request('list_parameters'))
        return sorted(r.result.names)

    def get_parameters(self, node: str, names: list[str] | None = None) -> dict[str, Any]:
        from rclpy.parameter import parameter_value_to_python
        known = self.list_parameters(node)
        names = known if names is None else list(names)
        for name in set(names) - set(known):
            raise ConfigError(f'{node}: {name} is not a parameter of {node}')
        r = self._call(node, 'get_parameters', self._request('get_parameters', names=names))
        out = {}
        for name, value in zip(names, r.values):
            v = parameter_value_to_python(value)
            out[name] = list(v) if isinstance(v, (list, tuple)) or hasattr(v, 'tolist') else v
        return out

    def describe(self, node: str, names: list[str]) -> dict[str, str]:
        """Each name's descriptor in one line: type, read-only, range, description."""
        from rcl_interfaces.msg import ParameterType
        kinds = {getattr(ParameterType, a): a[len('PARAMETER_'):].lower().replace('_', ' ')
                 for a in dir(ParameterType) if a.startswith('PARAMETER_')}
        for name in set(names) - set(self.list_parameters(node)):
            raise ConfigError(f'{node}: {name} is not a parameter of {node}')
        r = self._call(node, 'describe_parameters', self._request('describe_parameters', names=names))
        out = {}
        for d in r.descriptors:
            parts = [kinds.get(d.type, f'type {d.type}'), 'read-only' if d.read_only else 'adjustable']
            for rng in list(d.floating_point_range) + list(d.integer_range):
                parts.append(f'range [{rng.from_value:g}, {rng.to_value:g}]')
            if d.additional_constraints:
                parts.append(f'allowed: {d.additional_constraints}')
            out[d.name] = f'{d.name} ({", ".join(parts)}): {d.description}'
        return out

    def set_parameters(self, node: str, values: dict[str, Any]) -> list[tuple[str, bool, str]]:
        """Each (name, accepted, reason); the node validates every value itself."""
        from rclpy.parameter import Parameter
        msgs = []
        for name, value in values.items():
            try:
                msgs.append(Parameter(name, value=value).to_parameter_msg())
            except (TypeError, ValueError, AttributeError):
                raise ConfigError(f'{name} = {value!r} is invalid: a ROS parameter is a bool, int, '
                                  'double, string or a list of one of them') from None
        r = self._call(node, 'set_parameters', self._request('set_parameters', parameters=msgs))
        return [(name, res.successful, res.reason) for name, res in zip(values, r.results)]

    def set_or_fail(self, node: str, values: dict[str, Any]) -> None:
        for name, ok, reason in self.set_parameters(node, values):
            if not ok:
                raise ConfigError(reason or f'{node} refused {name} = {values[name]!r}')

    # ------------------------------------------------------------ lifecycle
    def change_state(self, node: str, transition: str, timeout: float = _SERVICE_WAIT_S) -> None:
        """A lifecycle transition ('activate', 'deactivate', ...); ConfigError when refused."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        ids = {'configure': Transition.TRANSITION_CONFIGURE, 'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE, 'cleanup': Transition.TRANSITION_CLEANUP}
        client = self._clients.get((node, 'change_state'))
        if client is None:
            client = self._clients[(node, 'change_state')] = self.node.create_client(
                ChangeState, f'/{node.lstrip("/")}/change_state')
        req = ChangeState.Request()
        req.transition.id = ids[transition]
        r = self._call_client(client, node, 'change_state', req, timeout)
        if not r.success:
            raise ConfigError(f'{node} refused to {transition} (see its log for the reason)')

    def get_state(self, node: str, timeout: float = _SERVICE_WAIT_S) -> str:
        from lifecycle_msgs.srv import GetState
        client = self._clients.get((node, 'get_state'))
        if client is None:
            client = self._clients[(node, 'get_state')] = self.node.create_client(
                GetState, f'/{node.lstrip("/")}/get_state')
        return self._call_client(client, node, 'get_state', GetState.Request(), timeout).current_state.label

    # ------------------------------------------------------------ the plant's and recorder's status
    def watch_status(self) -> None:
        from std_msgs.msg import String
        from .qos import latched_qos
        from .topics import PLANT_STATUS, RECORDER_STATUS
        if self._status_sub is None:
            self._status_sub = self.node.create_subscription(String, PLANT_STATUS, self._on_status,
                                                             latched_qos())
            self._recorder_sub = self.node.create_subscription(
                String, RECORDER_STATUS, lambda msg: self.recorder_statuses.append(msg.data),
                latched_qos())

    def watch_log(self, *markers: str) -> None:
        """Collect in ``marked`` each distinct line holding one of ``markers`` (from the marker
        on) that a node logs on /rosout (rcl's own log topic; its QoS keeps a node's last 10 s
        for a late reader)."""
        from rcl_interfaces.msg import Log
        from rclpy.qos import qos_profile_rosout_default

        def on_log(msg) -> None:
            for marker in markers:
                at = msg.msg.find(marker)
                if at >= 0:
                    lines = self.marked.setdefault(msg.name.lstrip('/'), [])
                    if msg.msg[at:].strip() not in lines:
                        lines.append(msg.msg[at:].strip())
                    return
        if self._log_sub is None:
            self._log_sub = self.node.create_subscription(Log, '/rosout', on_log,
                                                          qos_profile_rosout_default)

    def _on_status(self, msg) -> None:
        try:
            status = json.loads(msg.data)
        except ValueError:
            return
        if isinstance(status, dict):
            self.statuses.append(status)

    def wait_status(self, accept, timeout: float, alive=lambda: True) -> dict | None:
        """The first status (in arrival order) for which ``accept(status)`` holds, or None."""
        seen = 0
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and alive():
            while seen < len(self.statuses):
                status = self.statuses[seen]
                seen += 1
                if accept(status):
                    return status
            self.executor.spin_once(timeout_sec=0.02)
        for status in self.statuses[seen:]:
            if accept(status):
                return status
        return None

    def wait_recorder(self, accept, timeout: float, alive=lambda: True) -> str | None:
        """The first recorder status for which ``accept(text)`` holds, or None."""
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            for text in self.recorder_statuses[seen:]:
                if accept(text):
                    return text
            seen = len(self.recorder_statuses)
            if time.monotonic() >= deadline or not alive():
                return None
            self.executor.spin_once(timeout_sec=0.02)

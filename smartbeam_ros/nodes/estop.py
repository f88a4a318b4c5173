"""The emergency stop: a latched topic and a service, usable from any rclpy client.

``/beam/emergency_stop`` (std_msgs/String, reliable, transient local, so a
node that starts later still sees it) carries JSON ``{"stop": true,
"reason": ..., "source": ..., "run": ..., "k": ...}``. The plant and the
controller subscribe to it: the controller commands zero from then on, the
plant's amplifier output goes to zero and the plant ends the run as
``stopped``. The plant also serves ``/beam/emergency_stop`` of type
lifecycle_msgs/srv/ChangeState (std_srvs/Trigger does not install here; any
transition id or label triggers it, ``transition.label`` is taken as the
reason), which publishes the same message. ``smartbeam estop`` calls it.

Anyone may stop the beam: a stop request is never refused, whoever sends it.
"""
from __future__ import annotations

import json
import time

from ..qos import latched_qos
from ..topics import EMERGENCY_STOP, parse_stop, stop_message


class EmergencyStop:
    """A node's side of the emergency stop: hears requests, can raise one, optionally serves it."""

    def __init__(self, node, on_stop, serve: bool = False):
        from std_msgs.msg import String
        self.node = node
        self.on_stop = on_stop          # called once with the request dict
        self.request: dict | None = None
        self._String = String
        self._started_ns = time.time_ns()
        self.pub = node.create_publisher(String, EMERGENCY_STOP, latched_qos())
        self.sub = node.create_subscription(String, EMERGENCY_STOP, self._on_message, latched_qos())
        self.srv = None
        if serve:
            from lifecycle_msgs.srv import ChangeState
            self.srv = node.create_service(ChangeState, EMERGENCY_STOP, self._on_service)

    def _on_message(self, msg) -> None:
        body = parse_stop(msg.data)
        # A latched stop from before this node started belongs to an earlier run.
        if body is None or (body.get('wall_ns') or 0) < self._started_ns:
            return
        self._trigger(body)

    def _on_service(self, request, response):
        reason = request.transition.label or 'emergency stop service called'
        self.raise_stop(reason, 'the /beam/emergency_stop service')
        response.success = True
        return response

    def raise_stop(self, reason: str, source: str, run: str = '', k: int | None = None) -> None:
        """Publish a stop request (and act on it here)."""
        msg = self._String()
        msg.data = stop_message(reason, source, run, k)
        self.pub.publish(msg)
        self._trigger(json.loads(msg.data))

    def rearm(self) -> None:
        """Listen for the next stop (the one heard belonged to a run that has ended)."""
        self.request = None

    def _trigger(self, body: dict) -> None:
        if self.request is None:
            self.request = body
            self.on_stop(body)

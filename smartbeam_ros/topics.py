"""The topic contract: names, types, Float64MultiArray layouts and sample tags (no ROS import).

Every Float64MultiArray carries a labelled layout so that a recording explains
its own columns. ``layout(topic, ...)`` returns the dims as
(label, size, stride) tuples, outermost first, as MultiArrayDimension wants.

**Sample tags.** Float64MultiArray has no header, so every per-sample message
names its sample in its layout: the last dimension is labelled
``k=<sample index> run=<run id>`` with size 1 and stride 1. It adds no
element (a 2-vector becomes a 2 x 1 array), so readers that ignore it see the
same data. The plant tags sample k of its streams with k; the controller
copies the tag of the sensor sample it answers onto its command and
diagnostics; the disturbance node tags h(t_k) with k. The run id is the
plant's (one per run), so a message of an earlier run is never taken for
one of this run.
"""
from __future__ import annotations

import json
import re
import time

SENSOR = '/beam/sensor_voltage'
ACTUATOR = '/beam/actuator_voltage'
DISTURBANCE = '/beam/disturbance'
MODAL_STATE = '/beam/modal_state'
DIAGNOSTICS = '/beam/controller_diagnostics'
APPLIED = '/beam/applied_voltage'
CLOCK = '/clock'
PLANT_STATUS = '/beam/plant_status'
RECORDER_STATUS = '/beam/recorder_status'
EMERGENCY_STOP = '/beam/emergency_stop'
PARAMETER_CHANGES = '/beam/parameter_changes'
PARAMETER_EVENTS = '/parameter_events'

FLOAT_ARRAY = 'std_msgs/msg/Float64MultiArray'
STRING = 'std_msgs/msg/String'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
PARAMETER_EVENT_TYPE = 'rcl_interfaces/msg/ParameterEvent'

TOPIC_TYPES = {
    SENSOR: FLOAT_ARRAY,
    ACTUATOR: FLOAT_ARRAY,
    DISTURBANCE: FLOAT_ARRAY,
    MODAL_STATE: FLOAT_ARRAY,
    DIAGNOSTICS: FLOAT_ARRAY,
    APPLIED: FLOAT_ARRAY,
    CLOCK: CLOCK_TYPE,
    PLANT_STATUS: STRING,
    EMERGENCY_STOP: STRING,
    PARAMETER_CHANGES: STRING,
    PARAMETER_EVENTS: PARAMETER_EVENT_TYPE,
}

# Topics with one message per sample, each tagged with its sample index.
PER_SAMPLE_TOPICS = (SENSOR, ACTUATOR, DISTURBANCE, MODAL_STATE, DIAGNOSTICS, APPLIED)
# The plant's own per-sample streams: exactly one message for every sample k of a run.
PLANT_STREAMS = (SENSOR, MODAL_STATE, APPLIED)

# Topics a run records by default: the graph's data topics, the plant's status, the
# emergency stop, the parameter changes with the sample each took effect at, and the
# standard /parameter_events (as rosbag2 records them).
RECORDED_TOPICS = (SENSOR, ACTUATOR, DISTURBANCE, MODAL_STATE, DIAGNOSTICS, APPLIED, PLANT_STATUS,
                   EMERGENCY_STOP, PARAMETER_CHANGES, PARAMETER_EVENTS)

_TAG = re.compile(r'^k=(\d+) run=([0-9A-Za-z_-]*)$')


def new_run_id() -> str:
    """A fresh run id: 'r' and 8 hex digits (never a string a YAML reader takes for a number)."""
    import secrets
    return 'r' + secrets.token_hex(4)


def sample_label(k: int, run: str) -> str:
    """The label of the tag dimension of sample ``k`` of run ``run``."""
    return f'k={int(k)} run={run}'


def parse_sample_label(label: str) -> tuple[int, str] | None:
    """(k, run) of a tag label, or None when the label is not a sample tag."""
    m = _TAG.match(label)
    return (int(m.group(1)), m.group(2)) if m else None


def split_tag(dims):
    """(data dims, (k, run) or None): a layout without its sample tag, and the tag."""
    dims = list(dims)
    if dims and dims[-1][1] == 1 and dims[-1][2] == 1:
        tag = parse_sample_label(dims[-1][0])
        if tag is not None:
            return dims[:-1], tag
    return dims, None

# Rows of the diagnostics array, each one value per mode.
DIAGNOSTIC_ROWS = ('proxy_error', 'sliding_force', 'compensator', 'saturated', 'modal_command')


def layout(topic: str, n_modes: int = 0, n_sensors: int = 0, n_actuators: int = 0):
    """Dims (label, size, stride) for a topic's Float64MultiArray."""
    if topic == SENSOR:
        return [('sensor_voltage_V', n_sensors, n_sensors)]
    if topic == ACTUATOR:
        return [('actuator_voltage_V', n_actuators, n_actuators)]
    if topic == DISTURBANCE:
        return [('h_N', 1, 1)]
    if topic == APPLIED:
        return [('applied_voltage_V', n_actuators, n_actuators)]
    if topic == MODAL_STATE:
        return [('q,qdot', 2, 2 * n_modes), ('mode', n_modes, n_modes)]
    if topic == DIAGNOSTICS:
        rows = len(DIAGNOSTIC_ROWS)
        return [(','.join(DIAGNOSTIC_ROWS), rows, rows * n_modes), ('mode', n_modes, n_modes)]
    raise KeyError(topic)



def stop_message(reason: str, source: str, run: str = '', k: int | None = None) -> str:
    """The JSON of an emergency-stop request on EMERGENCY_STOP."""
    return json.dumps({'stop': True, 'reason': reason, 'source': source, 'run': run, 'k': k,
                       'wall_ns': time.time_ns()})


def parse_stop(text: str) -> dict | None:
    """The emergency-stop request in a message, or None when it is not one."""
    try:
        body = json.loads(text)
    except ValueError:
        return None
    return body if isinstance(body, dict) and body.get('stop') is True else None


def parameter_change_message(node: str, run: str, k: int, changes: dict) -> str:
    """The JSON on PARAMETER_CHANGES: ``node`` computed sample ``k`` of run ``run`` first with
    ``changes`` (parameter name -> value)."""
    return json.dumps({'node': node, 'run': run, 'k': int(k), 'set': changes})


def parse_parameter_change(text: str) -> dict | None:
    """A parameter-change record, or None when the text is not one."""
    try:
        body = json.loads(text)
    except ValueError:
        return None
    ok = (isinstance(body, dict) and isinstance(body.get('node'), str)
          and isinstance(body.get('run'), str) and isinstance(body.get('k'), int)
          and not isinstance(body.get('k'), bool) and body['k'] >= 0
          and isinstance(body.get('set'), dict) and body['set'])
    return body if ok else None

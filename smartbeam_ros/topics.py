"""The topic contract: names, types and Float64MultiArray layouts (no ROS import).

Every Float64MultiArray carries a labelled layout so that a recording explains
its own columns. ``layout(topic, ...)`` returns the dims as
(label, size, stride) tuples, outermost first, as MultiArrayDimension wants.
"""
from __future__ import annotations

SENSOR = '/beam/sensor_voltage'
ACTUATOR = '/beam/actuator_voltage'
DISTURBANCE = '/beam/disturbance'
MODAL_STATE = '/beam/modal_state'
DIAGNOSTICS = '/beam/controller_diagnostics'
CLOCK = '/clock'

FLOAT_ARRAY = 'std_msgs/msg/Float64MultiArray'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'

TOPIC_TYPES = {
    SENSOR: FLOAT_ARRAY,
    ACTUATOR: FLOAT_ARRAY,
    DISTURBANCE: FLOAT_ARRAY,
    MODAL_STATE: FLOAT_ARRAY,
    DIAGNOSTICS: FLOAT_ARRAY,
    CLOCK: CLOCK_TYPE,
}

# Topics a run records by default (all of the graph's data topics).
RECORDED_TOPICS = (SENSOR, ACTUATOR, DISTURBANCE, MODAL_STATE, DIAGNOSTICS)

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
    if topic == MODAL_STATE:
        return [('q,qdot', 2, 2 * n_modes), ('mode', n_modes, n_modes)]
    if topic == DIAGNOSTICS:
        rows = len(DIAGNOSTIC_ROWS)
        return [(','.join(DIAGNOSTIC_ROWS), rows, rows * n_modes), ('mode', n_modes, n_modes)]
    raise KeyError(topic)


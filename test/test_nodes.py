"""Each node on its own: start-up, parameter service, malformed input.

A tester rclpy node in this process (own context, own domain) talks to node
processes started from their installed executables; every process is
stopped in a finally block.
"""
import math
import os
import subprocess
import time

import pytest

from ros_helpers import Proc, spin_until, wait_node

from smartbeam_ros.locations import find_executable
from smartbeam_ros.runconfig import build_run_config

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(REPO, 'config')


START_CASES = [
    ('plant_node', []),
    ('plant_node', ['--params-file', f'{CONFIG}/beam.yaml', '--params-file', f'{CONFIG}/plant.yaml']),
    ('controller_node', []),
    ('controller_node', ['--params-file', f'{CONFIG}/beam.yaml',
                         '--params-file', f'{CONFIG}/controller_psmc_aac.yaml']),
    ('disturbance_node', []),
    ('disturbance_node', ['--params-file', f'{CONFIG}/disturbance_impulse_10n.yaml']),
    ('recorder_node', ['-p', 'output:=BAG']),
]


@pytest.mark.parametrize('exe,params', START_CASES)
def test_node_starts_and_stops_cleanly(exe, params, tester, ros_domain, tmp_path):
    params = [a.replace('BAG', str(tmp_path / 'bag')) for a in params]
    proc = Proc(exe, ['--ros-args'] + params, ros_domain, tmp_path)
    try:
        wait_node(tester, exe, proc)
        # The node is in the graph as soon as it exists; wait until it is set up.
        assert spin_until(tester, lambda: '[INFO]' in proc.text() or proc.popen.poll() is not None)
    finally:
        code = proc.stop()
    out = proc.text()
    assert code == 0, out[-800:]
    assert 'Traceback' not in out
    if exe == 'recorder_node':
        from smartbeam_ros.bag import BagReader
        assert not BagReader(str(tmp_path / 'bag')).truncated


def test_bad_parameter_at_start_is_one_line_exit_2(ros_domain, tmp_path):
    for args, word in ((['-p', 'pd.kd:=[-1.0]'], 'pd.kd'), (['-p', 'controller_type:=bogus'], 'controller_type'),
                       (['-p', 'beam.length:=1'], 'beam.length')):
        proc = Proc('controller_node', ['--ros-args'] + args, ros_domain, tmp_path)
        proc.popen.wait(timeout=60)
        out = proc.text().strip()
        assert proc.popen.returncode == 2, out
        assert len(out.splitlines()) == 1 and word in out and 'Traceback' not in out


def _set(tester, node_name, name, value):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    client = tester.create_client(SetParameters, f'/{node_name}/set_parameters')
    assert spin_until(tester, lambda: client.service_is_ready())
    future = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
    assert spin_until(tester, future.done)
    tester.destroy_client(client)
    return future.result().results[0]


def _get(tester, node_name, name):
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    client = tester.create_client(GetParameters, f'/{node_name}/get_parameters')
    assert spin_until(tester, lambda: client.service_is_ready())
    future = client.call_async(GetParameters.Request(names=[name]))
    assert spin_until(tester, future.done)
    tester.destroy_client(client)
    return parameter_value_to_python(future.result().values[0])


def test_parameter_service_rejects_invalid_values(tester, ros_domain, tmp_path):
    proc = Proc('controller_node', ['--ros-args', '-p', 'controller_type:=psmc_aac'], ros_domain, tmp_path)
    try:
        wait_node(tester, 'controller_node', proc)
        r = _set(tester, 'controller_node', 'pd.kd', [-1.0])
        assert not r.successful and 'pd.kd' in r.reason and '-1.0' in r.reason
        assert list(_get(tester, 'controller_node', 'pd.kd')) == [100.0]
        r = _set(tester, 'controller_node', 'controller_type', 'bogus')
        assert not r.successful and 'controller_type' in r.reason and 'psmc_aac' in r.reason
        assert _get(tester, 'controller_node', 'controller_type') == 'psmc_aac'
        r = _set(tester, 'controller_node', 'aac.beta', 0)
        assert not r.successful and 'aac.beta' in r.reason
        r = _set(tester, 'controller_node', 'beam.length', 0.5)  # its model is fixed while running
        assert not r.successful
        r = _set(tester, 'controller_node', 'pd.kp', [300.0, 200.0])
        assert r.successful, r.reason
        assert list(_get(tester, 'controller_node', 'pd.kp')) == [300.0, 200.0]
        r = _set(tester, 'controller_node', 'controller_type', 'off')
        assert r.successful, r.reason
    finally:
        assert proc.stop() == 0


def _array_pub(tester, topic):
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import data_qos
    return tester.create_publisher(Float64MultiArray, topic, data_qos())


def test_controller_drops_malformed_sensor_messages(tester, ros_domain, tmp_path):
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import data_qos
    proc = Proc('controller_node', ['--ros-args', '-p', 'controller_type:=pd'], ros_domain, tmp_path)
    got = []
    try:
        wait_node(tester, 'controller_node', proc)
        pub = _array_pub(tester, '/beam/sensor_voltage')
        tester.create_subscription(Float64MultiArray, '/beam/actuator_voltage',
                                   lambda m: got.append(list(m.data)), data_qos())
        assert spin_until(tester, lambda: pub.get_subscription_count() >= 1
                          and tester.count_publishers('/beam/actuator_voltage') >= 1)
        time.sleep(0.5)
        bad = [[1.0], [1.0, 2.0, 3.0], [math.nan, 0.0], [0.0, math.inf], [-math.inf, 1.0]]
        for data in bad:
            pub.publish(Float64MultiArray(data=data))
        pub.publish(Float64MultiArray(data=[10.0, -5.0]))
        assert spin_until(tester, lambda: len(got) >= 1, 10.0)
        spin_until(tester, lambda: False, 1.0)  # anything else would arrive now
        assert len(got) == 1 and all(math.isfinite(v) for v in got[0]) and any(got[0])
    finally:
        assert proc.stop() == 0
    out = proc.text()
    assert 'dropped malformed message on /beam/sensor_voltage' in out


def test_plant_drops_malformed_inputs_and_never_applies_them(tester, ros_domain, tmp_path):
    """The tester plays controller and disturbance; every answer is preceded by junk."""
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import data_qos
    cfg = build_run_config('pd', 'none', duration=0.05)
    params = str(tmp_path / 'p.yaml')
    cfg.write_node_params(params, {'plant_node': {'progress_interval': 0.0}})
    act = _array_pub(tester, '/beam/actuator_voltage')
    dist = _array_pub(tester, '/beam/disturbance')
    states = []

    def on_sensor(msg):
        act.publish(Float64MultiArray(data=[math.nan, 1.0]))
        act.publish(Float64MultiArray(data=[1.0]))
        act.publish(Float64MultiArray(data=[0.0, 0.0]))

    def on_clock(msg):
        dist.publish(Float64MultiArray(data=[math.inf]))
        dist.publish(Float64MultiArray(data=[1.0, 2.0]))
        dist.publish(Float64MultiArray(data=[0.0]))

    tester.create_subscription(Float64MultiArray, '/beam/sensor_voltage', on_sensor, data_qos())
    tester.create_subscription(Clock, '/clock', on_clock, data_qos())
    tester.create_subscription(Float64MultiArray, '/beam/modal_state',
                               lambda m: states.append(list(m.data)), data_qos())
    proc = Proc('plant_node', ['--ros-args', '--params-file', params], ros_domain, tmp_path)
    try:
        assert spin_until(tester, lambda: proc.popen.poll() is not None, 60.0)
        spin_until(tester, lambda: len(states) >= 50, 5.0)
    finally:
        proc.stop()
    out = proc.text()
    assert proc.popen.returncode == 0, out[-800:]
    assert '"state": "done", "steps": 50' in out
    assert '"/beam/actuator_voltage": 100, "/beam/disturbance": 100' in out
    assert len(states) == 50 and all(v == 0.0 for s in states for v in s)


def test_help_lists_parameters_without_ros(tmp_path):
    for exe in ('plant_node', 'controller_node', 'disturbance_node', 'recorder_node', 'replay_node'):
        out = subprocess.run([find_executable(exe), '--help'], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and 'parameters:' in out.stdout, out.stderr

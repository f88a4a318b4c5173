"""replay_node / `smartbeam replay`: a bag back onto its topics, as ros2 bag play does."""
import signal
import subprocess
import sys

import numpy as np
import pytest

from smartbeam_ros import topics
from smartbeam_ros.bag import BagReader
from smartbeam_ros.experiment import simulate_config
from smartbeam_ros.graph import ros_env
from smartbeam_ros.recordings import write_simulation_bag
from smartbeam_ros.runconfig import build_run_config

from ros_helpers import Proc, spin_until


@pytest.fixture
def sim_bag(tmp_path):
    cfg = build_run_config('psmc_aac', 'sine', duration=0.5)
    result, _ = simulate_config(cfg)
    path = str(tmp_path / 'sim')
    write_simulation_bag(result, path, cfg.to_dict('simulate'))
    return path, cfg


def _replay(bag, domain, *extra):
    return subprocess.Popen([sys.executable, '-m', 'smartbeam_ros.cli', 'replay', bag,
                             '--domain-id', str(domain), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=ros_env(domain), start_new_session=True)


def _finish(p):
    try:
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            p.wait(timeout=10)
    return p.returncode, out, err


def test_replay_reproduces_every_message_in_order_with_timing(sim_bag, tester, ros_domain):
    """Every message, in order, at the recorded pace. The replay's own publication times (the
    message info's source timestamps, so the subscriber's scheduling on a loaded machine does
    not count) run at the recorded pace within 2 % (slope against log time), and 90 % are
    within 10 ms of their recorded time (after removing the constant offset)."""
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import replay_qos
    bag, _ = sim_bag
    got = []
    tester.create_subscription(Float64MultiArray, topics.SENSOR,
                               lambda m, info: got.append((info['source_timestamp'], list(m.data))),
                               replay_qos())
    p = _replay(bag, ros_domain, '--topics', topics.SENSOR, '--wait-for-subscribers', '1')
    assert spin_until(tester, lambda: p.poll() is not None and len(got) >= 500, 60)
    code, _, err = _finish(p)
    assert code == 0, err
    log_ns, recorded = BagReader(bag).arrays(topics.SENSOR)
    assert len(got) == len(recorded) == 500
    np.testing.assert_array_equal(np.array([d for _, d in got]), recorded)
    arrival = np.array([t for t, _ in got], dtype=np.int64)
    rel_arrival = (arrival - arrival[0]) / 1e6
    rel_log = (log_ns - log_ns[0]) / 1e6
    slope = np.polyfit(rel_log, rel_arrival, 1)[0]
    assert abs(slope - 1.0) < 0.02
    lag = rel_arrival - rel_log
    assert np.percentile(np.abs(lag - np.median(lag)), 90) < 10.0


def test_replayed_sensor_stream_drives_controller_to_the_recorded_actuator_stream(
        sim_bag, tester, ros_domain, tmp_path):
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import data_qos
    bag, cfg = sim_bag
    config = BagReader(bag).metadata
    params = str(tmp_path / 'controller.yaml')
    # The controller is started from the bag's own record of its parameters.
    again = build_run_config(controller=config['controller'])
    again.views['controller_node'].update(config['controller_params'])
    # The replay is this controller's plant; it answers every replayed sample in order.
    again.views['controller_node'].update({'peers.plant': 'replay_node', 'queued_samples': 'all'})
    again.write_node_params(params)
    controller = Proc('controller_node', ['--ros-args', '--params-file', params], ros_domain, tmp_path)
    got = []
    tester.create_subscription(Float64MultiArray, topics.ACTUATOR, lambda m: got.append(list(m.data)),
                               data_qos())
    try:
        assert spin_until(tester, lambda: 'controller_node' in tester.get_node_names()
                          and tester.count_publishers(topics.ACTUATOR) >= 1)
        p = _replay(bag, ros_domain, '--topics', topics.SENSOR, '--wait-for-subscribers', '1')
        assert spin_until(tester, lambda: p.poll() is not None and len(got) >= 500, 60)
        code, _, err = _finish(p)
        assert code == 0, err
    finally:
        assert controller.stop() == 0
    _, recorded = BagReader(bag).arrays(topics.ACTUATOR)
    assert len(got) == 500
    np.testing.assert_allclose(np.array(got), recorded, rtol=0, atol=1e-12)


def test_replay_bad_input_is_one_line(tmp_path, ros_domain, sim_bag):
    bag, _ = sim_bag
    for args, word in (([str(tmp_path / 'nope')], 'no such file'),
                       ([bag, '--topics', '/not/recorded'], '/not/recorded'),
                       ([bag, '--rate', '0'], 'rate')):
        p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'replay', *args,
                            '--domain-id', str(ros_domain)], capture_output=True, text=True,
                           timeout=60, env=ros_env(ros_domain))
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and word in lines[0] and 'Traceback' not in p.stderr

"""Guarded actuation and input integrity: only the graph's own nodes drive the beam, within
limits, never on stale or shifted data; the safe state; clear reasons.

Each test reproduces a fault that the first landing let through (the module of the issue
names them) and checks the guard against something independent: the in-process oracle, a
hand computation, the recorded bag read back.
"""
import copy
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from ros_helpers import LOCKSTEP, Proc, spin_until, start_graph, wait_node, wait_progress

from smartbeam_ros import topics
from smartbeam_ros.bag import BagReader
from smartbeam_ros.experiment import simulate_config
from smartbeam_ros.model import BeamModel
from smartbeam_ros.runconfig import build_run_config
from smartbeam_ros.simulation import DiscretePlant

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(REPO, 'config')


def _lockstep(tmp_path, **plant):
    extra = copy.deepcopy(LOCKSTEP)
    extra['recorder_node']['output'] = str(tmp_path / 'bag')
    extra['plant_node'].update(plant)
    return extra


def _set(node, executor, name, value, target='/controller_node'):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    client = node.create_client(SetParameters, f'{target}/set_parameters')
    deadline = time.monotonic() + 30
    while not client.service_is_ready() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    future = client.call_async(SetParameters.Request(
        parameters=[Parameter(name, value=value).to_parameter_msg()]))
    while not future.done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    assert future.done()
    node.destroy_client(client)
    return future.result().results[0]


@pytest.fixture
def client_node(ros_domain):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = rclpy.create_node('switcher', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        ctx.try_shutdown()


# ------------------------------------------------------------------ stability guard at run time
def test_a_run_time_gain_that_destabilises_the_loop_is_refused(tmp_path, ros_domain, client_node):
    """pd.kd = 5000 at 1 kHz: refused at start-up (spectral radius 1.589) and now mid-run too;
    the old gains stay, and the recorded run equals the oracle without any change."""
    from smartbeam_ros.experiment import node_parameters
    node, executor = client_node
    cfg = build_run_config('pd', 'sine', duration=1.5)
    extra = _lockstep(tmp_path)
    extra['controller_node'].update(node_parameters(cfg, str(tmp_path / 'bag'), 'r1')['controller_node'])
    extra['controller_node'].update(use_sim_time=True, qos_depth=0, realtime_priority=0)
    graph, plant, lines, _ = start_graph(cfg, tmp_path, ros_domain, extra)
    try:
        wait_progress(lines, 300)
        r = _set(node, executor, 'pd.kd', [5000.0])
        assert not r.successful
        assert 'spectral radius 1.589' in r.reason and "checked on the plant's model" in r.reason
        accepted = _set(node, executor, 'pd.kd', [100.0])   # the same gain: stable, accepted
        assert accepted.successful, accepted.reason
        plant.popen.wait(timeout=60)
        next(p for p in graph.procs if p.name == 'recorder_node').popen.wait(timeout=30)
    finally:
        graph.stop()
    assert plant.popen.returncode == 0, open(plant.log_path).read()[-500:]
    _, state = BagReader(str(tmp_path / 'bag')).arrays(topics.MODAL_STATE)
    ref, _ = simulate_config(cfg)
    assert np.max(np.abs(state - np.hstack([ref.q, ref.qdot]))) <= 1e-12
    log = open(os.path.join(str(tmp_path), 'controller_node.log')).read()
    assert 'parameter change accepted, in effect from the next sample' in log


def test_the_controller_refuses_unstable_gains_at_start_and_can_be_told_to_allow_them(tmp_path, ros_domain,
                                                                                      tester):
    proc = Proc('controller_node', ['--ros-args', '-p', 'pd.kd:=[5000.0]'], ros_domain, tmp_path)
    proc.popen.wait(timeout=60)
    out = proc.text().strip()
    assert proc.popen.returncode == 2 and len(out.splitlines()) == 1
    assert 'spectral radius 1.589' in out and "controller's own model" in out
    proc = Proc('controller_node', ['--ros-args', '-p', 'pd.kd:=[5000.0]', '-p',
                                    'stability.allow_unstable:=true'], ros_domain, tmp_path)
    try:
        wait_node(tester, 'controller_node', proc)
        assert spin_until(tester, lambda: 'controller_type = pd' in proc.text())
    finally:
        assert proc.stop() == 0


# ------------------------------------------------------------------ the amplifier
def test_the_amplifier_limits_any_finite_command(tmp_path):
    """1e308 V commanded: 100 V applied (the default limit), the beam stays physical, and
    the numbers equal the response to 100 V computed from the ZOH matrices in the test."""
    model = BeamModel()
    plant = DiscretePlant(model, 1000.0)
    Ad, Bd = model.discretize(1e-3)
    x = np.zeros(4)
    for _ in range(200):
        applied = plant.advance([1e308, -1e308], 0.0)
        assert list(applied) == [100.0, -100.0]
        x = Ad @ x + Bd[:, :2] @ np.array([100.0, -100.0])
    np.testing.assert_allclose(plant.x, x, rtol=1e-12, atol=0)
    assert plant.deflection_bound() < 0.01 and plant.diverged() is None
    assert list(plant.clip_count) == [200, 200]


def test_slew_rate_and_gain_errors_against_a_hand_computation():
    model = BeamModel()
    plant = DiscretePlant(model, 1000.0, {'amplifier.slew_rate': 10_000.0, 'actuator.gain_error': [0.1, -0.2],
                                          'sensor.gain_error': [0.05]})
    Ad, Bd = model.discretize(1e-3)
    v_prev, x = np.zeros(2), np.zeros(4)
    for cmd in ([50.0, -50.0], [50.0, -50.0], [3.0, 4.0], [80.0, 80.0]):
        v = np.clip(np.clip(cmd, v_prev - 10.0, v_prev + 10.0), -100, 100)   # 10 V per 1 ms sample
        assert list(plant.advance(cmd, 0.5)) == list(v)
        x = Ad @ x + Bd[:, :2] @ (np.array([1.1, 0.8]) * v) + Bd[:, 2] * 0.5
        v_prev = v
    np.testing.assert_allclose(plant.x, x, rtol=1e-13, atol=1e-20)
    np.testing.assert_allclose(plant.sensor_voltages(), 1.05 * model.alpha @ x[:2], rtol=1e-13)


def test_sensor_noise_is_reproducible_sample_by_sample():
    model = BeamModel()
    p = {'sensor.noise_std': 0.01, 'sensor.noise_seed': 7}
    a, b = DiscretePlant(model, 1000.0, p), DiscretePlant(model, 1000.0, p)
    z = np.random.Generator(np.random.PCG64(7)).standard_normal((50, 2)) * 0.01
    for k in range(50):
        np.testing.assert_array_equal(a.sensor_voltages(), z[k])
        np.testing.assert_array_equal(a.sensor_voltages(), b.sensor_voltages())  # read twice: same
        a.advance([0.0, 0.0], 0.0)
        b.advance([0.0, 0.0], 0.0)


def test_the_paper_runs_do_not_reach_the_default_limit():
    for dist in ('impulse', 'sine'):
        for ctrl in ('pd', 'psmc_aac'):
            res, m = simulate_config(build_run_config(ctrl, dist, duration=3.0))
            assert max(m['v_command_peak']) < 100.0 and m['amplifier_limit_fraction'] == [0.0, 0.0]
    # section 3.2's 10 N reading: PD asks for more than the patches take
    res, m = simulate_config(build_run_config('pd', 'impulse_10n', duration=3.0))
    assert max(m['v_command_peak']) > 300.0 and max(m['v_peak']) == 100.0


# ------------------------------------------------------------------ the safe state
def test_emergency_stop_from_the_command_line_zeroes_and_ends_the_run(tmp_path, ros_domain):
    cfg = build_run_config('pd', 'sine', duration=60.0)
    graph, plant, lines, _ = start_graph(cfg, tmp_path, ros_domain, _lockstep(tmp_path))
    try:
        wait_progress(lines, 200)
        p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'estop', '--domain-id', str(ros_domain),
                            '--reason', 'hand on the beam'], capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stderr
        plant.popen.wait(timeout=30)
        recorder = next(x for x in graph.procs if x.name == 'recorder_node')
        recorder.popen.wait(timeout=30)
    finally:
        graph.stop()
    stats = json.loads(next(line for line in lines if line.startswith('stats '))[6:])
    assert stats['state'] == 'stopped' and 'hand on the beam' in stats['reason']
    assert stats['amplifier_output'] == 'zero'
    assert recorder.popen.returncode == 1  # the run ended early: the recording is incomplete
    reader = BagReader(str(tmp_path / 'bag'))
    from smartbeam_ros.recordings import plant_status
    assert plant_status(reader)['state'] == 'stopped'
    stops = [json.loads(_string(d)) for _, d, _, _ in reader.messages([topics.EMERGENCY_STOP])]
    assert stops and stops[0]['reason'] == 'hand on the beam'
    log = open(os.path.join(str(tmp_path), 'controller_node.log')).read()
    assert 'emergency stop from' in log and 'hand on the beam; commanding zero' in log


def _string(data):
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String
    return deserialize_message(data, String).data


def test_divergence_stops_the_run_with_zero_actuation(tmp_path, ros_domain):
    """A deflection bound of 1 um: the 1 N impulse exceeds it within a few samples."""
    cfg = build_run_config('pd', 'impulse', duration=2.0, overrides={'safety.max_deflection': 1e-6})
    graph, plant, lines, _ = start_graph(cfg, tmp_path, ros_domain, _lockstep(tmp_path))
    try:
        plant.popen.wait(timeout=60)
        next(x for x in graph.procs if x.name == 'recorder_node').popen.wait(timeout=30)
    finally:
        graph.stop()
    assert plant.popen.returncode == 1
    stats = json.loads(next(line for line in lines if line.startswith('stats '))[6:])
    assert stats['state'] == 'failed' and 'diverged' in stats['reason']
    assert 'safety.max_deflection = 1e-06 m' in stats['reason']
    # the same bound in the oracle: the same step
    with pytest.raises(Exception, match='diverged at sample'):
        simulate_config(cfg)


# ------------------------------------------------------------------ peers
@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_two_live_controllers_end_the_run_naming_both(mode, tmp_path, ros_domain):
    """A second controller_node joins mid-run. Real time looks at discovery after each
    sample has gone out (so it stays on its tick), and still ends the run."""
    cfg = build_run_config('pd', 'sine', duration=120.0, mode=mode)
    extra = _lockstep(tmp_path)
    if mode == 'realtime':
        extra = {'controller_node': {'qos_depth': 10000},
                 'disturbance_node': {'trigger': 'timer', 'qos_depth': 10000},
                 'plant_node': {'wait_for_recorder': True, 'progress_interval': 0.1, 'qos_depth': 10000},
                 'recorder_node': {'output': str(tmp_path / 'bag'), 'qos_depth': 10000}}
    graph, plant, lines, args = start_graph(cfg, tmp_path, ros_domain, extra)
    try:
        wait_progress(lines, 200)
        # The same node name from what stands for another machine: nodes of one machine
        # refuse a name already claimed in the domain (test_a_second_graph_on_a_domain...).
        graph.env = dict(graph.env, SMARTBEAM_NODE_LOCKS=str(tmp_path / 'other_machine'))
        graph.start('controller_node', args, 'controller_node_2')
        plant.popen.wait(timeout=60)
    finally:
        graph.stop()
    assert plant.popen.returncode == 1
    stats = json.loads(next(line for line in lines if line.startswith('stats '))[6:])
    assert 'two live publishers on /beam/actuator_voltage claim to be controller_node' in stats['reason']
    assert stats['reason'].count('participant') == 2


# ------------------------------------------------------------------ clear reasons
TYPOS = [
    ('plant_node', 'plant_node:\n  ros__parameters:\n    sample_rat: 1000.0\n', 'sample_rat', 'sample_rate'),
    ('controller_node', 'controller_node:\n  ros__parameters:\n    controler_type: pd\n', 'controler_type',
     'controller_type'),
    ('disturbance_node', 'disturbance_node:\n  ros__parameters:\n    trigerr: clock\n', 'trigerr', 'trigger'),
    ('recorder_node', 'recorder_node:\n  ros__parameters:\n    chunk_sise: 1024\n', 'chunk_sise', 'chunk_size'),
    ('replay_node', 'replay_node:\n  ros__parameters:\n    bagg: x\n', 'bagg', 'bag'),
]


@pytest.mark.parametrize('exe,text,typo,right', TYPOS)
def test_a_misspelt_parameter_in_a_nodes_own_section_is_refused(exe, text, typo, right, tmp_path, ros_domain):
    f = tmp_path / 'p.yaml'
    f.write_text(text)
    proc = Proc(exe, ['--ros-args', '--params-file', str(f)], ros_domain, tmp_path)
    proc.popen.wait(timeout=60)
    out = proc.text().strip()
    assert proc.popen.returncode == 2, out
    assert len(out.splitlines()) == 1 and typo in out and f'did you mean {right}' in out
    # -p addressed to the node: the same
    proc = Proc(exe, ['--ros-args', '-p', f'{typo}:=1'], ros_domain, tmp_path)
    proc.popen.wait(timeout=60)
    out = proc.text().strip()
    assert proc.popen.returncode == 2 and typo in out and len(out.splitlines()) == 1


def test_names_of_other_nodes_under_the_wildcard_are_not_errors(tmp_path, ros_domain, tester):
    # beam.yaml's /** section carries the plant's and controller's model; the disturbance
    # node has none of it and must still start.
    proc = Proc('disturbance_node', ['--ros-args', '--params-file', f'{CONFIG}/beam.yaml'], ros_domain,
                tmp_path)
    try:
        wait_node(tester, 'disturbance_node', proc)
        assert spin_until(tester, lambda: '[INFO]' in proc.text() or proc.popen.poll() is not None)
        assert proc.popen.poll() is None, proc.text()
    finally:
        assert proc.stop() == 0


def test_parameter_service_reasons_are_in_words(tester, ros_domain, tmp_path):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    proc = Proc('controller_node', ['--ros-args'], ros_domain, tmp_path)
    try:
        wait_node(tester, 'controller_node', proc)
        client = tester.create_client(SetParameters, '/controller_node/set_parameters')
        assert spin_until(tester, client.service_is_ready)

        def setp(name, value):
            f = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
            assert spin_until(tester, f.done)
            return f.result().results[0]
        r = setp('pd.kd', 5)                      # an integer where a list of doubles is declared
        assert not r.successful and 'pd.kd = 5' in r.reason and 'a list of doubles' in r.reason
        assert 'Wrong parameter type' not in r.reason
        r = setp('controler_type', 'pd')          # not declared
        assert not r.successful and 'not a parameter of controller_node' in r.reason
        assert 'did you mean controller_type' in r.reason
        r = setp('controller_type', False)        # what an unquoted off becomes
        assert not r.successful and "quote it" in r.reason
        r = setp('beam.length', 0.5)
        assert not r.successful and 'read-only while the node runs' in r.reason
        r = setp('controller_type', 'off')
        assert r.successful, r.reason
    finally:
        assert proc.stop() == 0


def test_unquoted_off_is_refused_with_the_hint_everywhere(tmp_path, ros_domain):
    proc = Proc('controller_node', ['--ros-args', '-p', 'controller_type:=off'], ros_domain, tmp_path)
    proc.popen.wait(timeout=60)
    out = proc.text().strip()
    assert proc.popen.returncode == 2 and len(out.splitlines()) == 1 and 'quote it' in out
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'simulate', '-p', 'controller_type:=off'],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and 'quote it' in p.stderr and len(p.stderr.strip().splitlines()) == 1
    # quoted, it works as the preset file writes it
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'simulate', '-p', "controller_type:='off'",
                        '--duration', '0.1', '--json'], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr and json.loads(p.stdout)['controller'] == 'off'


# ------------------------------------------------------------------ a flood in real time
def _flooder(domain, seconds, rate_hz=2000.0):
    """A foreign node flooding the three input topics with bad and plausible messages (the
    benchmark's flood, smartbeam_ros.bench.flood_main)."""
    from smartbeam_ros.bench import start_flood
    return start_flood(domain, seconds, rate_hz)


def _realtime(tmp_path, name, domain, flood=False):
    from ros_helpers import start_graph
    cfg = build_run_config('pd', 'sine', duration=4.0, mode='realtime')
    extra = {'controller_node': {'qos_depth': 10000, 'realtime_priority': 20},
             'disturbance_node': {'trigger': 'timer', 'qos_depth': 10000},
             'plant_node': {'wait_for_recorder': True, 'progress_interval': 0.1, 'qos_depth': 10000,
                            'realtime_priority': 20, 'max_command_age': 2},
             'recorder_node': {'output': str(tmp_path / name), 'qos_depth': 10000}}
    (tmp_path / name).parent.mkdir(exist_ok=True)
    graph, plant, lines, _ = start_graph(cfg, tmp_path / f'{name}_logs' if False else tmp_path, domain, extra)
    flooder = None
    try:
        if flood:
            flooder = _flooder(domain, 60.0)
        plant.popen.wait(timeout=120)
        next(p for p in graph.procs if p.name == 'recorder_node').popen.wait(timeout=60)
    finally:
        if flooder is not None:
            flooder.kill()
            flooder.wait()
        graph.stop()
    stats = json.loads(next(line for line in lines if line.startswith('stats '))[6:])
    return stats, BagReader(str(tmp_path / name))


def test_a_flood_of_foreign_and_bad_messages_changes_nothing_applied(tmp_path, ros_domain):
    """2 kHz per input topic of NaN, inf, empty, wrong-length and plausible foreign messages
    during a real-time run: nothing bad or foreign is applied, no command older than
    max_command_age = 2 samples is applied, the foreign source is named, and the deadline
    misses are the benchmark's (the first landing: 91.5 % misses)."""
    clean, _ = _realtime(tmp_path, 'clean', ros_domain)
    flooded, reader = _realtime(tmp_path, 'flooded', ros_domain, flood=True)
    assert clean['state'] == flooded['state'] == 'done'
    rt = flooded['realtime']
    assert rt['max_applied_age'] <= 2
    assert flooded['inputs']['/beam/actuator_voltage']['foreign'].get('/rogue', 0) > 1000
    assert flooded['inputs']['/beam/disturbance']['foreign'].get('/rogue', 0) > 1000
    applied = reader.tagged([topics.APPLIED])[topics.APPLIED].data
    assert np.all(np.abs(applied) < 77.0) and np.all(np.isfinite(applied))   # the PD run stays near 25 V
    # What the flood costs the loop in deadline misses is a speed number: smartbeam bench
    # measures it (clean and flooded in one run), not a test on a shared machine.

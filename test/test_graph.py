"""The ROS 2 graph (four node processes) against the in-process oracle.

Every test runs its nodes with loopback discovery and its own ROS domain,
and stops every process it started, also when it fails.
"""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from smartbeam_ros import topics
from smartbeam_ros.bag import BagReader
from smartbeam_ros.experiment import run_graph, simulate_config
from smartbeam_ros.node_params import CONTROLLER_NODE, DISTURBANCE_NODE, PLANT_NODE, RECORDER_NODE
from smartbeam_ros.runconfig import build_run_config

from ros_helpers import start_graph, wait_progress

CASES = [(c, d) for c in ('off', 'pd', 'psmc_aac') for d in ('impulse', 'sine')]


def _state(bag):
    _, a = BagReader(str(bag)).arrays(topics.MODAL_STATE)
    return a


@pytest.mark.parametrize('controller,disturbance', CASES)
def test_lockstep_modal_state_equals_simulation(controller, disturbance, tmp_path, ros_domain):
    # 1.2 s covers the impulse's rising edge, its end at 1 s and the free decay after it.
    duration = 1.2 if disturbance == 'impulse' else 0.4
    cfg = build_run_config(controller, disturbance, duration=duration)
    status = run_graph(cfg, str(tmp_path / 'bag'), domain_id=ros_domain)
    assert status.ok, status.errors
    got = _state(tmp_path / 'bag')
    ref, _ = simulate_config(cfg)
    expected = np.hstack([ref.q, ref.qdot])
    assert got.shape == expected.shape == (cfg.n_steps, 4)
    assert np.max(np.abs(got - expected)) <= 1e-12
    # The graph really controlled the beam: actuator stream equals the oracle's too.
    _, va = BagReader(str(tmp_path / 'bag')).arrays(topics.ACTUATOR)
    np.testing.assert_allclose(va, ref.v_a, rtol=0, atol=1e-9)
    if controller != 'off':
        assert np.max(np.abs(va)) > 1.0


def _node_pids(domain: int) -> list[int]:
    """Processes on this machine that are smartbeam nodes in the given domain."""
    pids = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/cmdline', 'rb') as f:
                cmd = f.read().decode(errors='replace')
            with open(f'/proc/{entry}/environ', 'rb') as f:
                env = f.read().decode(errors='replace').split('\0')
        except OSError:
            continue
        if 'smartbeam_ros' in cmd and f'ROS_DOMAIN_ID={domain}' in env and '_node' in cmd:
            pids.append(int(entry))
    return pids


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, '-m', 'smartbeam_ros.cli', *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_smartbeam_run_cli_records_complete_bag(tmp_path, ros_domain):
    out = tmp_path / 'run'
    p = _cli('run', '--controller', 'psmc_aac', '--disturbance', 'impulse', '--duration', '0.3',
             '--out', str(out), '--json', '--domain-id', str(ros_domain))
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr
    report = json.loads(stdout)
    assert report['ok'] and report['controller'] == 'psmc_aac'
    assert len(report['metrics']['q_rms']) == 2
    reader = BagReader(str(out))
    assert not reader.truncated
    for topic in topics.PER_SAMPLE_TOPICS:
        assert reader.arrays(topic)[1].shape[0] == 300
    assert report['complete'] is True and report['problems'] == []
    assert _node_pids(ros_domain) == []
    # An existing output is refused, never mixed.
    p = _cli('run', '--controller', 'pd', '--disturbance', 'sine', '--duration', '0.1',
             '--out', str(out), '--domain-id', str(ros_domain))
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 2
    assert len(stderr.strip().splitlines()) == 1 and 'already exists' in stderr


def test_smartbeam_run_ctrl_c_stops_every_process(tmp_path, ros_domain):
    p = _cli('run', '--controller', 'pd', '--disturbance', 'sine', '--duration', '120',
             '--out', str(tmp_path / 'long'), '--domain-id', str(ros_domain))
    try:
        deadline = time.monotonic() + 60
        while len(_node_pids(ros_domain)) < 4 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(_node_pids(ros_domain)) == 4
        mcap = tmp_path / 'long' / 'long_0.mcap'
        while not mcap.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(3.0)  # let the plant run a while
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=60)
        assert p.returncode != 0
        assert _node_pids(ros_domain) == []
        # The bag was closed cleanly by the recorder on SIGINT.
        assert not BagReader(str(tmp_path / 'long')).truncated
    finally:
        if p.poll() is None:
            p.kill()
        for pid in _node_pids(ros_domain):
            os.kill(pid, signal.SIGKILL)


def _tree(path):
    return {name: open(os.path.join(path, name), 'rb').read() for name in sorted(os.listdir(path))}


def test_smartbeam_run_overwrite_replaces_only_when_the_run_is_complete(tmp_path, ros_domain):
    out = tmp_path / 'bag'
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'simulate', '--controller', 'off',
                        '--disturbance', 'sine', '--duration', '0.2', '--out', str(out)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    # A bag of the same kind is replaced by a complete graph run.
    p = _cli('run', '--controller', 'pd', '--disturbance', 'sine', '--duration', '0.3',
             '--out', str(out), '--overwrite', '--domain-id', str(ros_domain))
    _, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr
    reader = BagReader(str(out))
    assert reader.metadata['source'] == 'graph' and not reader.truncated
    assert reader.arrays(topics.MODAL_STATE)[1].shape[0] == 300
    assert [e for e in os.listdir(tmp_path) if e.startswith('.smartbeam-staging')] == []
    before = _tree(out)
    # A run that does not complete (Ctrl-C) leaves it byte-identical and says where its bag is.
    p = _cli('run', '--controller', 'pd', '--disturbance', 'sine', '--duration', '120',
             '--out', str(out), '--overwrite', '--domain-id', str(ros_domain))
    try:
        deadline = time.monotonic() + 60
        while len(_node_pids(ros_domain)) < 4 and time.monotonic() < deadline:
            time.sleep(0.2)
        staged = []
        while not staged and time.monotonic() < deadline:
            staged = [e for e in os.listdir(tmp_path) if e.startswith('.smartbeam-staging')]
            time.sleep(0.2)
        partial = tmp_path / staged[0] / 'bag'
        while not (partial / 'bag_0.mcap').exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(2.0)
        p.send_signal(signal.SIGINT)
        _, stderr = p.communicate(timeout=60)
        assert p.returncode != 0
        assert _node_pids(ros_domain) == []
    finally:
        if p.poll() is None:
            p.kill()
        for pid in _node_pids(ros_domain):
            os.kill(pid, signal.SIGKILL)
    assert _tree(out) == before
    assert f'the partial bag is kept in {partial}; {out} is unchanged' in stderr
    assert 'Traceback' not in stderr
    assert BagReader(str(partial)).arrays(topics.MODAL_STATE)[1].shape[0] > 0


def test_lockstep_reports_a_node_that_stops_answering(tmp_path, ros_domain):
    cfg = build_run_config('pd', 'impulse', duration=60.0)
    lockstep = {CONTROLLER_NODE: {'use_sim_time': True}, DISTURBANCE_NODE: {'use_sim_time': True},
                PLANT_NODE: {'wait_for_recorder': True, 'progress_interval': 0.1,
                             'step_timeout': 1.0},
                RECORDER_NODE: {'use_sim_time': True, 'output': str(tmp_path / 'bag')}}
    graph, plant, lines, _ = start_graph(cfg, tmp_path, ros_domain, lockstep)
    try:
        wait_progress(lines, 200)
        controller = next(p for p in graph.procs if p.name == CONTROLLER_NODE)
        controller.popen.kill()
        plant.popen.wait(timeout=30)   # step_timeout, then the orderly end of the run
        assert plant.popen.returncode == 1
        log = open(plant.log_path).read()
        assert 'no answer from controller_node' in log and 'step_timeout = 1 s' in log
        assert 'Traceback' not in log
        recorder = next(p for p in graph.procs if p.name == RECORDER_NODE)
        recorder.popen.wait(timeout=20)
    finally:
        graph.stop()
    reader = BagReader(str(tmp_path / 'bag'))
    assert reader.arrays(topics.MODAL_STATE)[1].shape[0] >= 200


def test_realtime_watchdog_zeroes_and_recovers(tmp_path, ros_domain):
    cfg = build_run_config('pd', 'sine', duration=8.0, mode='realtime')
    realtime = {CONTROLLER_NODE: {'use_sim_time': False, 'qos_depth': 1000},
                DISTURBANCE_NODE: {'trigger': 'timer', 'qos_depth': 1000},
                PLANT_NODE: {'wait_for_recorder': True, 'progress_interval': 0.1,
                             'watchdog_timeout': 0.05, 'qos_depth': 1000},
                RECORDER_NODE: {'output': str(tmp_path / 'bag'), 'qos_depth': 1000}}
    graph, plant, lines, args = start_graph(cfg, tmp_path, ros_domain, realtime)
    try:
        wait_progress(lines, 1500)
        controller = next(p for p in graph.procs if p.name == CONTROLLER_NODE)
        controller.popen.kill()
        controller.popen.wait()
        wait_progress(lines, 2500)
        graph.start('controller_node', args, 'controller_node_2')
        # an event, not a time: the plant hears the new controller
        deadline = time.monotonic() + 60
        while 'commands are back' not in open(plant.log_path).read() and time.monotonic() < deadline:
            time.sleep(0.1)
        plant.popen.wait(timeout=60)
        recorder = next(p for p in graph.procs if p.name == RECORDER_NODE)
        recorder.popen.wait(timeout=30)
    finally:
        graph.stop()
    log = open(plant.log_path).read()
    assert plant.popen.returncode == 0, log[-500:]
    assert 'watchdog: no /beam/actuator_voltage' in log
    assert 'watchdog: commands are back' in log
    stats = json.loads(next(l for l in lines if l.startswith('stats '))[6:])
    assert stats['realtime']['watchdog_trips'] >= 1
    assert stats['realtime']['deadline_misses'] >= 100  # the killed controller's gap
    reader = BagReader(str(tmp_path / 'bag'))
    assert not reader.truncated
    act = reader.tagged([topics.ACTUATOR])[topics.ACTUATOR]
    _, state = reader.arrays(topics.MODAL_STATE)
    assert state.shape[0] == 8000
    # both controllers' commands are in the bag: before the kill and after the restart
    assert act.k.min() < 1500 and act.k.max() > 2500 and len(act.k) > 1500
    from rosbags.rosbag2 import Reader
    with Reader(str(tmp_path / 'bag')) as r:
        assert r.message_count == sum(reader_counts(reader).values())


def reader_counts(reader):
    return {t: sum(1 for _ in reader.messages([t])) for t in reader.topics}


def test_switching_mid_run_through_the_parameter_service(tmp_path, ros_domain):
    """A second rclpy node changes a gain and then controller_type on the running
    controller_node; each change takes effect at one sample, and the recorded
    run equals the oracle with the same changes at those samples."""
    import rclpy
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from smartbeam_ros.simulation import simulate

    cfg = build_run_config('pd', 'sine', duration=3.0)
    lockstep = {CONTROLLER_NODE: {'use_sim_time': True}, DISTURBANCE_NODE: {'use_sim_time': True},
                PLANT_NODE: {'wait_for_recorder': True, 'progress_interval': 0.05},
                RECORDER_NODE: {'use_sim_time': True, 'output': str(tmp_path / 'bag')}}
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = rclpy.create_node('switcher', context=ctx)
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    client = node.create_client(SetParameters, '/controller_node/set_parameters')
    graph, plant, lines, _ = start_graph(cfg, tmp_path, ros_domain, lockstep)

    def call(name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        future = client.call_async(req)
        deadline = time.monotonic() + 20
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert future.done()
        return future.result().results[0]

    try:
        deadline = time.monotonic() + 30
        while not client.service_is_ready() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        wait_progress(lines, 600)
        assert call('pd.kd', [50.0]).successful
        wait_progress(lines, 1600)
        rejected = call('controller_type', 'nonsense')
        assert not rejected.successful and 'controller_type' in rejected.reason
        assert call('controller_type', 'off').successful
        plant.popen.wait(timeout=60)
        next(p for p in graph.procs if p.name == RECORDER_NODE).popen.wait(timeout=30)
    finally:
        graph.stop()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        ctx.try_shutdown()
    reader = BagReader(str(tmp_path / 'bag'))
    _, va = reader.arrays(topics.ACTUATOR)
    _, state = reader.arrays(topics.MODAL_STATE)
    # The gain change: the first sample where the commands leave the kd = 100 run.
    plain, _ = simulate_config(cfg)
    s1 = int(np.argmax(np.any(np.abs(va - plain.v_a) > 1e-9, axis=1)))
    # The switch to off: every command from one sample on is exactly zero.
    nonzero = np.flatnonzero(np.any(va != 0.0, axis=1))
    s2 = int(nonzero[-1]) + 1
    assert 600 <= s1 < s2 < cfg.n_steps
    assert np.all(va[s2:] == 0.0) and np.all(np.any(va[s1:s2] != 0.0, axis=1))
    oracle = simulate(cfg.build_plant(), cfg.build_controller(), cfg.build_disturbance(),
                      cfg.sample_rate, cfg.duration,
                      events={s1: {'pd.kd': [50.0]}, s2: {'controller_type': 'off'}})
    assert np.max(np.abs(state - np.hstack([oracle.q, oracle.qdot]))) <= 1e-12
    np.testing.assert_allclose(va, oracle.v_a, rtol=0, atol=1e-9)


def test_each_nodes_cpu_time_is_reported_within_what_the_kernel_counted(tmp_path, ros_domain):
    """node_cpu_s: each node's own account of its process's CPU; the kernel's account of
    this process's reaped children (the same four processes, their teardown too) bounds it."""
    import resource
    cfg = build_run_config('pd', 'sine', duration=1.0)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = run_graph(cfg, str(tmp_path / 'bag'), domain_id=ros_domain)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert result.ok, result.errors
    kernel = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    cpu = result.node_cpu_s
    assert set(cpu) == {PLANT_NODE, CONTROLLER_NODE, DISTURBANCE_NODE, RECORDER_NODE}
    assert all(s > 0.2 for s in cpu.values()), cpu   # importing rclpy alone takes that
    assert 0.5 * kernel <= sum(cpu.values()) <= kernel, (cpu, kernel)
    assert result.to_dict()['node_cpu_s'] == cpu

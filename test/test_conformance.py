"""`smartbeam conformance`: plant_node keeps the plant contract (docs/plant-contract.md), and a
plant that breaks one rule fails the check of that rule.

Each test runs the command as a user would (its own process, its own ROS domain); the
command starts and stops the plant processes itself, and they die with it (PR_SET_PDEATHSIG)
if a test's timeout kills it.
"""
import json
import subprocess
import sys
import textwrap

import pytest

from smartbeam_ros.conformance import LOCKSTEP_CHECKS, REALTIME_CHECKS, main_duration, peer_names
from smartbeam_ros.graph import ros_env


def conformance(args, domain, timeout=240):
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'conformance', '--domain-id',
                        str(domain)] + args, capture_output=True, text=True, timeout=timeout,
                       env=ros_env(domain))
    return p


def checks_of(p):
    report = json.loads(p.stdout)
    return report, {c['name']: c for c in report['checks']}


def test_plant_node_passes_every_check(ros_domain):
    p = conformance(['--plant', 'plant_node', '--json'], ros_domain)
    report, checks = checks_of(p)
    assert list(checks) == list(LOCKSTEP_CHECKS)
    failed = {n: c['reason'] for n, c in checks.items() if not c['passed']}
    assert not failed and report['passed'] and p.returncode == 0, (failed, p.stderr[-2000:])
    assert report['sessions']['main']['final'] == {'state': 'done', 'steps': 300, 'n_steps': 300}
    assert report['sessions']['emergency_stop']['final']['state'] == 'stopped'
    assert report['sessions']['sigint']['exit_code'] == 0
    # the plant's own account of what it refused: every bad message was counted
    act = report['sessions']['main']['inputs']['/beam/actuator_voltage']
    assert act['refused']['non-finite'] == 2 and act['refused']['untagged'] == 1
    assert act['foreign'] == {'/conformance_rogue': 1}


def test_plant_node_passes_in_real_time(ros_domain):
    p = conformance(['--plant', 'plant_node', '--mode', 'realtime', '--json'], ros_domain)
    report, checks = checks_of(p)
    assert list(checks) == list(REALTIME_CHECKS)
    failed = {n: c['reason'] for n, c in checks.items() if not c['passed']}
    assert not failed and p.returncode == 0, (failed, p.stderr[-2000:])


FAKE_PLANT = '''
    """A broken plant: announces its run as the contract says, but its sensor samples carry no
    sample tag (and it ignores its inputs)."""
    import json, sys, time
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

    rclpy.init(args=sys.argv)
    node = rclpy.create_node('plant_node')
    mode = node.declare_parameter('mode', 'lockstep').value
    duration = node.declare_parameter('duration', 0.0).value
    rate = 1000.0
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    status = node.create_publisher(String, '/beam/plant_status', latched)
    sensor = node.create_publisher(Float64MultiArray, '/beam/sensor_voltage', 10)
    n = round(duration * rate)

    def say(**body):
        status.publish(String(data=json.dumps(dict(body, run='fake1', mode=mode, rate=rate,
                                                   n_steps=n))))

    try:
        while sensor.get_subscription_count() < 1:
            rclpy.spin_once(node, timeout_sec=0.05)
        say(state='running', steps=0, t0_wall_ns=time.time_ns())
        k = 0
        while k < min(n, 100):
            msg = Float64MultiArray(data=[0.0, 0.0])
            msg.layout.dim = [MultiArrayDimension(label='sensor_voltage_V', size=2, stride=2)]
            sensor.publish(msg)
            k += 1
            rclpy.spin_once(node, timeout_sec=0.005)
        say(state='done', steps=k, final_state=[0.0] * 4)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    except KeyboardInterrupt:
        pass
'''


def test_a_plant_with_untagged_samples_fails_the_sample_tag_check(ros_domain, tmp_path):
    fake = tmp_path / 'fake_plant.py'
    fake.write_text(textwrap.dedent(FAKE_PLANT))
    exe = tmp_path / 'fake_plant'
    exe.write_text(f'#!/bin/sh\nexec "{sys.executable}" "{fake}" "$@"\n')
    exe.chmod(0o755)
    p = conformance(['--plant', str(exe), '--json'], ros_domain)
    assert p.returncode == 1, p.stderr[-2000:]
    report, checks = checks_of(p)
    assert not report['passed'] and 'sample_tags' in report['failed']
    assert not checks['sample_tags']['passed']
    assert 'carry no sample tag' in checks['sample_tags']['reason']
    assert '/beam/sensor_voltage' in checks['sample_tags']['reason']
    # what it does right is not held against it
    assert checks['running_status']['passed'], checks['running_status']
    # and what it ignores is found too
    assert not checks['lockstep_stepping']['passed'] and not checks['emergency_stop']['passed']


def test_the_human_report_names_the_failed_checks(ros_domain, tmp_path):
    exe = tmp_path / 'dies_at_once'
    exe.write_text('#!/bin/sh\necho "no amplifier found" >&2\nexit 3\n')
    exe.chmod(0o755)
    p = conformance(['--plant', str(exe)], ros_domain, timeout=120)
    assert p.returncode == 1
    assert "FAIL  running_status: no 'running' status (it exited with 3); plant output: no amplifier found" \
        in p.stdout, p.stdout
    last = p.stdout.strip().splitlines()[-1]
    assert last.startswith('0 of 14 checks passed; the plant does not conform: running_status, qos')


@pytest.mark.parametrize('plant,words', [
    ('/no/such/plant', '--plant /no/such/plant: no such file'),
    ('no_such_plant_exe', '--plant no_such_plant_exe: not found'),
])
def test_a_plant_that_is_not_there_is_one_line_exit_2(plant, words):
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'conformance', '--plant', plant],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert p.stderr.strip() == f'smartbeam conformance: error: {words}' + (
        ' (neither an executable of smartbeam_ros nor on PATH)' if 'not found' in words else ''), p.stderr
    assert p.stdout == ''


def test_not_executable_and_bad_domain_are_exit_2(tmp_path):
    f = tmp_path / 'plant.txt'
    f.write_text('not a program')
    for args, words in ((['--plant', str(f)], 'not executable'),
                        (['--plant', 'plant_node', '--domain-id', '999'], '--domain-id 999 is invalid')):
        p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'conformance'] + args,
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and words in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_the_players_take_the_peer_names_and_the_rate_the_plant_is_given():
    assert peer_names([]) == ('controller_node', 'disturbance_node')
    args = ['-p', 'peers.controller:=rig_ctrl', '--params-file', 'x.yaml',
            '-p', 'plant_node:peers.disturbance:=/lab/shaker', '-p', 'sample_rate:=500.0']
    assert peer_names(args) == ('rig_ctrl', '/lab/shaker')
    assert main_duration(args) == 0.6 and main_duration([]) == 0.3
    assert main_duration([], 'realtime') == 2.0


def _ticks_session(times_ms, t0_ns=10**12, rate=1000.0):
    from smartbeam_ros import topics
    from smartbeam_ros.conformance import Sample, Session
    s = Session('t', 'realtime', 1.0)
    s.statuses.append({'state': 'running', 't0_wall_ns': t0_ns, 'rate': rate})
    s.streams[topics.SENSOR] = [Sample(k, 'r1', (0.0,), [], 0, t0_ns + int(ms * 1e6))
                                for k, ms in enumerate(times_ms)]
    return s


def test_the_tick_check_accepts_a_late_plant_catching_up_and_refuses_one_off_the_rate():
    from smartbeam_ros.conformance import _check_ticks
    # 1 kHz, late by up to 40 ms under load and catching up in bursts: on the rate.
    catching_up = [k + (40.0 if 100 <= k < 140 else 0.0) - (k - 100 if 100 <= k < 140 else 0.0)
                   for k in range(300)]
    ok, reason = _check_ticks(_ticks_session(catching_up), 'realtime')
    assert ok, reason
    # 20 % slow: 1.2 ms per sample.
    ok, reason = _check_ticks(_ticks_session([1.2 * k for k in range(300)]), 'realtime')
    assert not ok and 'mean sample interval 1.200 ms' in reason and 'median 1.200 ms' in reason
    # On the rate, but two stalls of 111 ms each restarted the grid (the contract allows it:
    # no burst): the mean over 2000 samples is 1.111 ms, the median interval 1.000 ms.
    stalled = [k + (111.0 if k >= 700 else 0.0) + (111.0 if k >= 1400 else 0.0) for k in range(2000)]
    ok, reason = _check_ticks(_ticks_session(stalled), 'realtime')
    assert ok and 'mean interval 1.111 ms (median 1.000 ms)' in reason, reason
    # 20 % slow with the same stalls: still refused.
    ok, reason = _check_ticks(_ticks_session([1.2 * t for t in stalled]), 'realtime')
    assert not ok and 'median 1.200 ms' in reason
    # Early: sample 50 published 5 ms before its time.
    early = [float(k) - (5.0 if k == 50 else 0.0) for k in range(300)]
    ok, reason = _check_ticks(_ticks_session(early), 'realtime')
    assert not ok and 'before t0_wall_ns' in reason

"""`smartbeam param` against a running node: what `ros2 param` would show and do.

Each answer is checked through the tester's own service calls (a second client),
and a dump is checked by starting a node from it.
"""
import os
import subprocess
import sys

import yaml

from ros_helpers import Proc, get_param, set_param, wait_node


def param(domain, *args, timeout=60):
    domain_args = ['--domain-id', str(domain)] if domain is not None else []
    return subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'param', *args, *domain_args],
                          capture_output=True, text=True, timeout=timeout)


def one_line_error(proc, *words):
    assert proc.returncode == 2, proc.stdout + proc.stderr
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and 'Traceback' not in err, err
    for word in words:
        assert word in err, err


def test_list_get_set_describe_against_a_running_controller(tester, ros_domain, tmp_path):
    proc = Proc('controller_node', ['--ros-args', '-p', 'controller_type:=pd'], ros_domain, tmp_path)
    try:
        wait_node(tester, 'controller_node', proc)
        listed = param(ros_domain, 'list', 'controller_node')
        assert listed.returncode == 0, listed.stderr
        names = listed.stdout.split()
        assert {'controller_type', 'pd.kp', 'pd.kd', 'aac.beta', 'use_sim_time'} <= set(names)
        assert names == sorted(names)

        got = param(ros_domain, 'get', '/controller_node', 'controller_type')
        assert (got.returncode, got.stdout.strip()) == (0, 'pd')

        changed = param(ros_domain, 'set', 'controller_node', 'pd.kp', '[300.0, 200.0]')
        assert changed.returncode == 0, changed.stderr
        assert list(get_param(tester, 'controller_node', 'pd.kp')) == [300.0, 200.0]
        assert param(ros_domain, 'get', 'controller_node', 'pd.kp').stdout.strip() == '[300.0, 200.0]'

        # The node refuses, with its reason; nothing changes.
        one_line_error(param(ros_domain, 'set', 'controller_node', 'pd.kd', '[-1.0]'), 'pd.kd', '-1.0')
        assert list(get_param(tester, 'controller_node', 'pd.kd')) == [100.0]
        one_line_error(param(ros_domain, 'set', 'controller_node', 'beam.length', '0.5'), 'beam.length')
        one_line_error(param(ros_domain, 'get', 'controller_node', 'pd.kpp'), 'pd.kpp')
        one_line_error(param(ros_domain, 'set', 'controller_node', 'pd.kp'), 'VALUE')

        described = param(ros_domain, 'describe', 'controller_node', 'beam.length')
        assert described.returncode == 0, described.stderr
        assert described.stdout.startswith('beam.length (double, read-only')
        kd = param(ros_domain, 'describe', 'controller_node', 'pd.kd').stdout
        assert 'double array' in kd and 'adjustable' in kd and 'Kd' in kd
    finally:
        assert proc.stop() == 0


def test_a_dump_starts_a_node_with_the_same_values(tester, ros_domain, tmp_path):
    proc = Proc('controller_node', ['--ros-args', '-p', 'controller_type:=psmc_aac'], ros_domain, tmp_path)
    try:
        wait_node(tester, 'controller_node', proc)
        assert set_param(tester, 'controller_node', 'aac.leakage', 0.25).successful
        dumped = param(ros_domain, 'dump', 'controller_node')
        assert dumped.returncode == 0, dumped.stderr
    finally:
        assert proc.stop() == 0
    values = yaml.safe_load(dumped.stdout)['controller_node']['ros__parameters']
    assert values['aac']['leakage'] == 0.25 and values['controller_type'] == 'psmc_aac'
    path = tmp_path / 'dump.yaml'
    path.write_text(dumped.stdout)
    again = Proc('controller_node', ['--ros-args', '--params-file', str(path)], ros_domain, tmp_path)
    try:
        wait_node(tester, 'controller_node', again)
        assert get_param(tester, 'controller_node', 'aac.leakage') == 0.25
        assert get_param(tester, 'controller_node', 'controller_type') == 'psmc_aac'
    finally:
        assert again.stop() == 0


def test_a_missing_node_is_named_quickly(ros_domain):
    one_line_error(param(ros_domain, 'list', 'no_such_node', '--timeout', '1'), 'no_such_node')


def test_bad_arguments_are_one_line_errors():
    for args in (('get', 'controller_node'), ('list', 'controller_node', 'pd.kp'),
                 ('dump', 'controller_node', 'x', 'y'), ('get', 'controller_node', 'pd.kp', '3')):
        one_line_error(param(0, *args))
    one_line_error(param(None, 'list', 'controller_node', '--domain-id', '999'), '999')


def test_a_domain_id_fast_dds_cannot_use_is_refused_by_every_command(tmp_path):
    # 233 and above: Fast DDS's port numbers pass 65535 and the participant cannot start.
    for args in (['run', '--out', str(tmp_path / 'b'), '--domain-id', '233'],
                 ['study', '--out', str(tmp_path / 's'), '--domain-id', '250'],
                 ['up', '--domain-id', '-1'], ['estop', '--domain-id', '300'],
                 ['param', 'list', 'controller_node', '--domain-id', '233']):
        p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', *args], capture_output=True,
                           text=True, timeout=60)
        assert p.returncode == 2, (args, p.stderr)
        assert p.stderr.strip().splitlines() == [p.stderr.strip()] and 'allowed: an integer 0-232' in p.stderr
    assert not (tmp_path / 'b').exists() and not (tmp_path / 's').exists()
    env = dict(os.environ, ROS_DOMAIN_ID='abc')
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'run', '--out', str(tmp_path / 'c')],
                       capture_output=True, text=True, timeout=60, env=env)
    assert p.returncode == 2 and "ROS_DOMAIN_ID 'abc' is invalid" in p.stderr, p.stderr

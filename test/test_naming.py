"""One node of a name per ROS domain on a machine (claims).

ROS 2 itself lets a second plant_node join a domain: the reference here is what the
processes do (their exit codes and errors) and the first graph's runs, checked against the
in-process oracle.
"""
import json
import os
import signal
import subprocess
import sys
import time

from conftest import REPO
from ros_helpers import Proc, assert_bag_equals_oracle
from smartbeam_ros.runconfig import build_run_config

BASE = ['--params-file', f'{REPO}/config/beam.yaml', '--params-file', f'{REPO}/config/plant.yaml']
CLI = [sys.executable, '-m', 'smartbeam_ros.cli']


def test_a_second_graph_on_a_domain_is_refused_and_the_first_runs_on(tmp_path, ros_domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    up = subprocess.Popen(CLI + ['up'] + BASE, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    try:
        assert 'graph up' in up.stdout.readline()
        # `smartbeam up` again: it used to say "graph up" beside the first
        second = subprocess.run(CLI + ['up'] + BASE, env=env, capture_output=True, text=True,
                                timeout=120)
        assert second.returncode == 2 and 'graph up' not in second.stdout, second.stdout
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('smartbeam up: error: the graph did not come up'), lines
        assert 'is running in ROS domain' in lines[0] and '(pid ' in lines[0], lines
        assert 'process cpu_s' not in lines[0]   # a node's last words, not its CPU report
        # a one-shot run on that domain: refused before it has a bag
        one_shot = subprocess.run(CLI + ['run', '--out', str(tmp_path / 'one_shot'), '--duration',
                                         '0.2'] + BASE, env=env, capture_output=True, text=True,
                                  timeout=120)
        assert one_shot.returncode == 1
        for node in ('plant_node', 'controller_node', 'disturbance_node', 'recorder_node'):
            assert f'{node}: error: another /{node} is running in ROS domain {ros_domain}' \
                in one_shot.stderr, one_shot.stderr
        assert 'no bag was written' in one_shot.stderr and not (tmp_path / 'one_shot').exists()
        assert 'process cpu_s' not in one_shot.stderr
        # the first graph was not disturbed
        attached = subprocess.run(CLI + ['run', '--attach', '--out', str(tmp_path / 'attached'),
                                         '--json', '--controller', 'pd', '--disturbance',
                                         'impulse', '--duration', '0.3'] + BASE,
                                  env=env, capture_output=True, text=True, timeout=180)
        assert attached.returncode == 0, attached.stderr
        assert json.loads(attached.stdout)['complete'] is True
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(timeout=60)
    assert up.returncode == 0, up.stderr.read()
    files = [BASE[1], BASE[3], f'{REPO}/config/controller_pd.yaml',
             f'{REPO}/config/disturbance_impulse.yaml']
    assert_bag_equals_oracle(tmp_path / 'attached', build_run_config(duration=0.3, param_files=files))


def _started(proc, timeout=60.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.popen.poll() is None:
        if 'controller_type = ' in proc.text():   # its last line of start-up
            return True
        time.sleep(0.1)
    return False


def test_the_name_of_a_killed_node_is_free_at_once(tmp_path, ros_domain):
    """The claim ends with its process, however it ends: SIGKILL leaves no stale claim (a
    crashed graph is restarted at once), while a live holder refuses the next one."""
    for d in ('renamed', 'again'):
        (tmp_path / d).mkdir()
    first = Proc('controller_node', [], ros_domain, tmp_path)
    try:
        assert _started(first), first.text()[-800:]
        twin = subprocess.run([sys.executable, '-m', 'smartbeam_ros.nodes.controller_node'],
                              env=dict(os.environ, ROS_DOMAIN_ID=str(ros_domain)),
                              capture_output=True, text=True, timeout=60)
        assert twin.returncode == 2
        assert twin.stderr.strip() == (
            f'controller_node: error: another /controller_node is running in ROS domain '
            f'{ros_domain} on this machine (pid {first.popen.pid}); allowed: one /controller_node '
            'per domain: stop that one, or start this one with another ROS_DOMAIN_ID (--domain-id) '
            'or another name (--ros-args -r __node:=NAME)'), twin.stderr
        # another name is another node
        renamed = Proc('controller_node', ['--ros-args', '-r', '__node:=controller_b'], ros_domain,
                       tmp_path / 'renamed')
        try:
            assert _started(renamed), renamed.text()[-800:]
        finally:
            renamed.stop()
        first.popen.kill()
        first.popen.wait()
        after = Proc('controller_node', [], ros_domain, tmp_path / 'again')
        try:
            assert _started(after), after.text()[-800:]
        finally:
            assert after.stop() == 0, after.text()[-800:]
    finally:
        first.stop()


_CLAIM = """
import sys
from smartbeam_ros.claims import claim_name
from smartbeam_ros.params import ConfigError
try:
    claim_name(int(sys.argv[1]), sys.argv[2], print)
except ConfigError as exc:
    print('refused:', exc)
else:
    print('claimed'); sys.stdout.flush(); sys.stdin.read()
"""


def test_a_claim_is_held_by_its_process_and_named_by_its_pid(tmp_path, monkeypatch):
    from smartbeam_ros.claims import holder_pid
    monkeypatch.setenv('SMARTBEAM_NODE_LOCKS', str(tmp_path / 'locks'))
    holder = subprocess.Popen([sys.executable, '-c', _CLAIM, '7', '/ns/plant_node'],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == 'claimed'
        assert holder_pid(7, '/ns/plant_node') == holder.pid
        again = subprocess.run([sys.executable, '-c', _CLAIM, '7', '/ns/plant_node'],
                               capture_output=True, text=True, timeout=30).stdout.strip()
        assert again.startswith(f'refused: another /ns/plant_node is running in ROS domain 7 on '
                                f'this machine (pid {holder.pid})'), again
        for other in (['8', '/ns/plant_node'], ['7', '/plant_node']):   # another domain, name
            out = subprocess.run([sys.executable, '-c', _CLAIM] + other, input='',
                                 capture_output=True, text=True, timeout=30).stdout.strip()
            assert out == 'claimed', (other, out)
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    after = subprocess.run([sys.executable, '-c', _CLAIM, '7', '/ns/plant_node'], input='',
                           capture_output=True, text=True, timeout=30).stdout.strip()
    assert after == 'claimed'
    assert oct(os.stat(tmp_path / 'locks').st_mode & 0o7777) == '0o1777'


def test_no_usable_lock_directory_is_said_and_the_node_runs_on(tmp_path, monkeypatch):
    from smartbeam_ros.claims import claim_name, claims_possible
    (tmp_path / 'a_file').write_text('not a directory')
    monkeypatch.setenv('SMARTBEAM_NODE_LOCKS', str(tmp_path / 'a_file' / 'locks'))
    said = []
    claim_name(3, '/plant_node', said.append)
    assert len(said) == 1 and said[0].startswith('/plant_node: cannot claim its name in ROS domain 3 (')
    assert 'a second /plant_node in this domain would not be refused' in said[0]
    assert not claims_possible()

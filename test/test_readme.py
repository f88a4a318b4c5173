"""The README's shell blocks (the ```sh fences), run as written.

Every block runs in bash with ``set -e`` in a fresh HOME whose ``.venv`` is
this checkout's (so ``. .venv/bin/activate`` works as it does in a clone), in
its own ROS domain. Where this machine differs from a full ROS 2 install there
is one stand-in, no more: ros2cli does not install from wheels, so ``ros2`` is
a script that does what ``ros2 run PKG EXE`` does (exec the package's
``lib/PKG/EXE`` from AMENT_PREFIX_PATH) and refuses everything else; and
``<this repository>`` is this checkout (committed or not). What the blocks
produce is then checked against independent references: the in-process
oracle for the recorded runs, the files the commands promise.
"""
import json
import os
import re
import signal
import subprocess

import pytest

from smartbeam_ros.bag import BagReader
from smartbeam_ros.events import parse_event
from smartbeam_ros.experiment import node_parameters
from smartbeam_ros.recordings import parameter_changes
from smartbeam_ros.runconfig import build_run_config

from conftest import REPO
from ros_helpers import assert_bag_equals_oracle

BLOCK = re.compile(r'^```sh\n(.*?)^```', re.S | re.M)
ROS2_STANDIN = r'''#!/bin/bash
# ros2 run PKG EXE ARGS: the executable ros2 run would start (ros2cli is not installable here)
if [ "$1" = run ]; then
  pkg=$2; exe=$3; shift 3
  IFS=: read -ra prefixes <<< "$AMENT_PREFIX_PATH"
  for p in "${prefixes[@]}"; do
    [ -x "$p/lib/$pkg/$exe" ] && exec "$p/lib/$pkg/$exe" "$@"
  done
  echo "ros2 run: no executable $exe of package $pkg on AMENT_PREFIX_PATH" >&2; exit 1
fi
echo "ros2 $1: ros2cli is not installed here" >&2; exit 1
'''


def readme_blocks():
    with open(os.path.join(REPO, 'README.md'), encoding='utf-8') as f:
        return BLOCK.findall(f.read())


def block_with(text):
    found = [b for b in readme_blocks() if text in b]
    assert len(found) == 1, f'{len(found)} README sh blocks contain {text!r}'
    return found[0]


@pytest.fixture
def home(tmp_path, ros_domain):
    home = tmp_path / 'home'
    (home / 'bin').mkdir(parents=True)
    os.symlink(os.path.join(REPO, '.venv'), home / '.venv')
    (home / 'bin' / 'ros2').write_text(ROS2_STANDIN)
    (home / 'bin' / 'ros2').chmod(0o755)
    return home


def snapshot_repository(dest):
    """This checkout as a git repository (tracked and new files as they are now)."""
    files = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard', '-z'], cwd=REPO,
                           capture_output=True, check=True).stdout.decode().split('\0')
    for name in filter(None, files):
        src = os.path.join(REPO, name)
        if os.path.isfile(src):
            os.makedirs(os.path.dirname(os.path.join(dest, name)), exist_ok=True)
            with open(src, 'rb') as a, open(os.path.join(dest, name), 'wb') as b:
                b.write(a.read())
            os.chmod(os.path.join(dest, name), os.stat(src).st_mode)
    env = dict(os.environ, GIT_AUTHOR_NAME='t', GIT_AUTHOR_EMAIL='t@t', GIT_COMMITTER_NAME='t',
               GIT_COMMITTER_EMAIL='t@t')
    for cmd in (['init', '-q'], ['add', '-A'], ['commit', '-qm', 'snapshot']):
        subprocess.run(['git'] + cmd, cwd=dest, check=True, env=env, capture_output=True)


def run_block(block, home, timeout=900, substitute=None):
    """bash -e on the block, in HOME, with the venv activated; returns the CompletedProcess."""
    text = block.replace('<this repository>', substitute) if substitute else block
    script = ('set -e\n'
              'trap \'for j in $(jobs -p); do kill $j 2>/dev/null || true; done\' EXIT\n'
              f'. {home}/.venv/bin/activate\n'
              f'export PATH={home}/bin:$PATH\n' + text)
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(('AMENT_', 'COLCON_', 'PYTHONPATH', 'VIRTUAL_ENV'))}
    env.update(HOME=str(home), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               AMENT_PREFIX_PATH=os.path.join(REPO, '.venv'))
    proc = subprocess.Popen(['bash', '-c', script], cwd=home, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        out = ''
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)   # whatever the block left behind
        except ProcessLookupError:
            pass
        if proc.poll() is None:
            proc.wait()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, '')




def analysis_json(bag, home):
    out = subprocess.run([os.path.join(REPO, '.venv', 'bin', 'smartbeam'), 'analyze', str(bag), '--json'],
                         capture_output=True, text=True, cwd=home, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    return json.loads(out.stdout)['runs'][0]


def recorded_switches(bag, rate):
    """The switches the bag records (not configuration: k = 0), as events for the oracle."""
    return [parse_event(f'{c["k"] / rate!r}:{name}={json.dumps(value) if not isinstance(value, str) else value}')
            for c in parameter_changes(BagReader(str(bag))) if c['k'] > 0
            for name, value in c['set'].items()]


def test_the_console_script_is_on_path_after_activate(home):
    done = run_block('smartbeam --help >/dev/null && command -v smartbeam', home, timeout=120)
    assert done.returncode == 0, done.stdout
    found = done.stdout.strip().splitlines()[-1]
    # activate puts the venv's own bin on PATH (the venv knows its real location)
    assert os.path.realpath(os.path.dirname(found)) == os.path.realpath(os.path.join(REPO, '.venv', 'bin'))
    assert os.path.basename(found) == 'smartbeam'


def test_every_smartbeam_command_of_the_readme_is_in_a_run_block():
    with open(os.path.join(REPO, 'README.md'), encoding='utf-8') as f:
        fenced = re.findall(r'^```[a-z]*\n(.*?)^```', f.read(), re.S | re.M)
    runnable = '\n'.join(readme_blocks())
    for block in fenced:
        for line in block.splitlines():
            if line.startswith(('smartbeam ', 'ros2 ', 'colcon ')):
                assert line in runnable, f'README command outside an sh block (not tested): {line}'


def test_workspace_build_and_a_hand_started_run_with_a_switch(home):
    """The workspace section: colcon build, source, the four nodes by hand, a switch, analyze."""
    snap = home.parent / 'repository'
    snapshot_repository(snap)
    build = run_block(block_with('colcon build'), home, timeout=600, substitute=str(snap))
    assert build.returncode == 0, build.stdout[-3000:]
    ws = home / 'ros2_ws'
    assert (ws / 'install' / 'setup.bash').is_file()
    assert (ws / 'install' / 'smartbeam_ros' / 'lib' / 'smartbeam_ros' / 'plant_node').is_file()

    done = run_block(block_with('ros2 run smartbeam_ros plant_node'), home, timeout=900)
    assert done.returncode == 0, done.stdout[-4000:]
    bag = ws / 'my_run'
    run = analysis_json(bag, home)
    assert run['complete'] is True and run['mode'] == 'lockstep' and run['samples'] == 10000
    # what the recorder asked of the nodes (the bag has no launcher's configuration)
    assert run['disturbance'] == 'sine'
    stored = BagReader(str(bag)).metadata
    assert stored['plant']['duration'] == 10.0 and stored['plant']['mode'] == 'lockstep'
    switches = recorded_switches(bag, 1000.0)
    files = [f'{REPO}/config/{n}.yaml' for n in ('beam', 'controller_psmc_aac', 'disturbance_sine', 'plant')]
    # The switch lands in the plant's hold before sample 5000 (without the hold, a run of 3 s
    # here was over before the switch came); on a machine that takes more than the block's 15 s
    # to reach the hold, before it: either way in the run, and the oracle says where.
    assert run['controller'] == 'psmc_aac -> pd'
    assert [dict(e.changes) for e in switches] == [{'controller_type': 'pd'}]
    assert 0.0 < switches[0].at <= 5.0
    cfg = build_run_config(param_files=files, duration=10.0, events=switches)
    assert_bag_equals_oracle(bag, cfg)


def test_realtime_preset_sets_what_smartbeam_run_sets():
    """config/realtime.yaml after the other files gives every node what the launcher gives it."""
    files = [f'{REPO}/config/{n}.yaml' for n in ('beam', 'plant', 'controller_pd', 'disturbance_sine')]
    cfg = build_run_config(param_files=files + [f'{REPO}/config/realtime.yaml'])
    assert cfg.mode == 'realtime'
    launcher = node_parameters(build_run_config(param_files=files, mode='realtime'), '/tmp/x', 'r0')
    from smartbeam_ros.params import load_param_files
    for node, values in launcher.items():
        preset = load_param_files([f'{REPO}/config/realtime.yaml'], [node])
        for name in ('qos_depth', 'realtime_priority', 'trigger', 'use_sim_time', 'mode', 'cpu_dma_latency'):
            if name in values:
                assert preset.get(name) == values[name], (node, name)


def test_a_hand_started_plant_with_the_realtime_preset_runs_real_time(home, tester):
    """rcl's own precedence (not ours): the preset given last wins over plant.yaml's section."""
    from ros_helpers import Proc, get_param, wait_node
    c = f'{REPO}/config'
    plant = Proc('plant_node', ['--ros-args', '--params-file', f'{c}/beam.yaml', '--params-file',
                                f'{c}/plant.yaml', '--params-file', f'{c}/realtime.yaml',
                                '-p', 'autostart:=false'], int(os.environ['ROS_DOMAIN_ID']), home)
    try:
        wait_node(tester, 'plant_node', plant)
        assert get_param(tester, 'plant_node', 'mode') == 'realtime'
        assert get_param(tester, 'plant_node', 'qos_depth') == 10000
    finally:
        plant.stop()


def test_events_block(home):
    done = run_block(block_with('--event 1.0:controller_type=psmc_aac \\'), home)
    assert done.returncode == 0, done.stdout[-4000:]
    assert 'pd -> psmc_aac' in done.stdout   # simulate's and analyze's label of the switched run
    bag = home / 'bags' / 'switched'
    run = analysis_json(bag, home)
    assert run['complete'] is True and run['controller'] == 'pd -> psmc_aac'
    assert [(e['k'], e['node']) for e in run['events'] if e['k'] > 0] == [
        (1000, 'controller_node'), (2000, 'controller_node')]
    assert len(run['segments']) == 3
    assert (home / 'bags' / 'switched_analysis' / 'metrics.md').is_file()
    # what the command line's options mean (cli.common.config_from_args)
    cfg = build_run_config(controller='pd', disturbance='impulse_10n', duration=3.0,
                           events=[parse_event('1.0:controller_type=psmc_aac'),
                                                      parse_event('2.0:pd.kd=[50.0]')])
    assert_bag_equals_oracle(str(bag), cfg)


def test_study_block_runs_the_switch_study_on_one_graph(home):
    done = run_block(block_with('smartbeam study --study switch'), home)
    assert done.returncode == 0, done.stdout[-4000:]
    out = home / 'bags' / 'switch_study'
    summary = json.loads((out / 'study.json').read_text())
    assert summary['ok'] is True and summary['node_processes_started'] == 4
    assert [r['controller'] for r in summary['runs']] == ['pd', 'psmc_aac', 'pd -> psmc_aac', 'psmc_aac -> pd']
    report = (out / 'report.md').read_text()
    assert 'Between parameter switches' in report and 'Claim 1' not in report
    cfg = build_run_config(param_files=[f'{REPO}/config/{n}.yaml' for n in
                                        ('beam', 'plant', 'controller_psmc_aac', 'disturbance_impulse_10n')],
                           duration=3.0, events=[parse_event('1.0:controller_type=pd')])
    assert_bag_equals_oracle(str(out / 'psmc_aac_to_pd_impulse_10n'), cfg)


def test_up_and_attach_block(home):
    done = run_block(block_with('smartbeam up'), home)
    assert done.returncode == 0, done.stdout[-4000:]
    # smartbeam param get prints the value alone; up says it stops the graph on SIGTERM
    lines = done.stdout.strip().splitlines()
    assert 'psmc_aac' in lines and lines[-1] == 'smartbeam up: stopping the graph', done.stdout[-1000:]
    for name, controller, disturbance, extra in (('attached_pd', 'pd', 'impulse', {}),
                                                 ('attached_psmc_aac', 'psmc_aac', 'sine', {'psmc.u': [0.5]})):
        bag = home / 'bags' / name
        assert analysis_json(bag, home)['complete'] is True
        cfg = build_run_config(controller=controller, disturbance=disturbance, overrides=extra,
                               duration=3.0)
        assert_bag_equals_oracle(str(bag), cfg)
    assert 'Traceback' not in done.stdout

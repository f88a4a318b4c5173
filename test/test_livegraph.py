"""A graph that stays up: many runs on one start, each equal to the in-process oracle.

The reference for every run is the in-process loop (a second implementation);
the node processes are counted by their pids.
"""
import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from smartbeam_ros import topics
from smartbeam_ros.bag import BagReader
from smartbeam_ros.events import parse_event
from smartbeam_ros.simulation import sample_time_ns
from smartbeam_ros.livegraph import LiveGraph
from smartbeam_ros.node_params import CONTROLLER_NODE
from smartbeam_ros.params import ConfigError
from smartbeam_ros.runconfig import build_run_config

from conftest import REPO
from ros_helpers import assert_bag_equals_oracle

BASE = [f'{REPO}/config/beam.yaml', f'{REPO}/config/plant.yaml']


def cfg_for(controller, disturbance, duration=0.4, events=(), **kw):
    files = BASE + [f'{REPO}/config/controller_{controller}.yaml',
                    f'{REPO}/config/disturbance_{disturbance}.yaml']
    return build_run_config(duration=duration, param_files=files,
                            events=[parse_event(e) for e in events], **kw)




def test_six_runs_on_one_start_each_equal_the_oracle(tmp_path, ros_domain):
    runs = [cfg_for('off', 'impulse'), cfg_for('pd', 'impulse'), cfg_for('psmc_aac', 'sine'),
            cfg_for('pd', 'sine', events=['0.2:controller_type=psmc_aac']),
            cfg_for('psmc_aac', 'impulse', overrides={'psmc.u': [0.2], 'amplifier.voltage_limit': 30.0}),
            cfg_for('pd', 'impulse', events=['0.1:pd.kd=[50.0]', '0.3:disturbance.impulse.peak=3.0'])]
    with LiveGraph(ros_domain) as live:
        live.start(runs[0])
        pids = sorted(p.popen.pid for p in live.graph.procs)
        results = []
        for i, cfg in enumerate(runs):
            results.append(live.run(cfg, str(tmp_path / f'run{i}')))
            assert results[-1].ok, (i, results[-1].errors)
        assert live.starts == 4
        assert sorted(p.popen.pid for p in live.graph.procs) == pids
        assert all(p.popen.poll() is None for p in live.graph.procs)
    for i, (cfg, result) in enumerate(zip(runs, results)):
        assert result.complete is True, (i, result.problems)
        assert result.plant_stats['run'] == result.run_id and result.plant_stats['state'] == 'done'
        assert BagReader(str(tmp_path / f'run{i}')).metadata['run_id'] == result.run_id
        assert_bag_equals_oracle(tmp_path / f'run{i}', cfg)
        # receive times (simulated) are the samples' own t_k: none carries the previous run's
        # clock (a stale clock once stamped sample 0 with 0.399 s), none the recorder's batch
        for topic in (topics.MODAL_STATE, topics.ACTUATOR, topics.DISTURBANCE):
            rec = BagReader(str(tmp_path / f'run{i}')).tagged([topic])[topic]
            assert np.array_equal(rec.log_ns, [sample_time_ns(k, cfg.sample_rate) for k in rec.k]), (i, topic)
    assert len({r.run_id for r in results}) == 6


def test_a_run_needing_another_rate_restarts_the_graph(tmp_path, ros_domain):
    with LiveGraph(ros_domain) as live:
        first = cfg_for('pd', 'impulse', duration=0.2)
        live.start(first)
        a = live.run(first, str(tmp_path / 'a'))
        assert a.ok, (a.errors, a.warnings)
        other = cfg_for('pd', 'impulse', duration=0.2, sample_rate=500.0)
        assert 'sample_rate' in live.needs_restart(other)
        result = live.run(other, str(tmp_path / 'b'))
        assert result.ok, (result.errors, result.warnings)
        assert live.starts == 8, live.starts
    assert_bag_equals_oracle(tmp_path / 'b', other)


def test_a_run_set_up_while_the_plant_is_still_in_a_run_waits_for_it(tmp_path, ros_domain):
    """Plant and recorder announce a run's end before they are back to inactive (the plant
    keeps serving 0.3 s so late readers get its final status). A run set up in that window had
    its between-runs parameters refused ("amplifier.voltage_limit is fixed while a run is in
    progress", seen under load in the six-run test). Here the window is made wide: a 3 s run
    is started by hand (not recorded), and the next run is asked for at once: it waits until
    plant and recorder are inactive, then runs and equals the oracle."""
    from smartbeam_ros.livegraph import run_values
    from smartbeam_ros.node_params import PLANT_NODE
    from smartbeam_ros.topics import new_run_id
    first = cfg_for('pd', 'impulse', duration=3.0)
    with LiveGraph(ros_domain) as live:
        live.start(first)
        values = run_values(first, new_run_id(), str(tmp_path / 'a'))
        values[PLANT_NODE]['wait_for_recorder'] = False
        live.client.set_many_atomically(values)
        live.client.change_state(PLANT_NODE, 'activate')
        nxt = cfg_for('psmc_aac', 'impulse', duration=0.1, overrides={'amplifier.voltage_limit': 30.0})
        result = live.run(nxt, str(tmp_path / 'b'))
        assert result.ok, result.errors
        assert result.timing['inactive'] > 0.5   # it did wait for the run by hand
    assert_bag_equals_oracle(tmp_path / 'b', nxt)


def test_a_node_that_died_between_runs_is_reported_and_nothing_runs(tmp_path, ros_domain):
    cfg = cfg_for('pd', 'impulse', duration=0.2)
    with LiveGraph(ros_domain) as live:
        live.start(cfg)
        a = live.run(cfg, str(tmp_path / 'a'))
        assert a.ok, (a.errors, a.warnings)
        controller = next(p for p in live.graph.procs if p.name == CONTROLLER_NODE)
        controller.popen.kill()
        controller.popen.wait(timeout=10)
        result = live.run(cfg, str(tmp_path / 'b'))
    assert not result.ok
    assert any('controller_node exited' in e and 'not started' in e for e in result.errors), result.errors
    assert not os.path.exists(tmp_path / 'b')


def test_a_node_that_gave_up_sched_fifo_is_reported_in_every_later_run(tmp_path, ros_domain):
    """The kernel's SIGXCPU (a SCHED_FIFO thread ran away, test_nodes reproduces it) sent here
    to the graph's controller: it drops to normal scheduling for the rest of its life, and
    every later run on the graph says so, though the runs themselves are complete: from the
    node's log where this session started the graph, from /rosout where it attached."""
    import time
    cfg = cfg_for('pd', 'impulse', duration=0.2)
    with LiveGraph(ros_domain) as live:
        live.start(cfg)
        first = live.run(cfg, str(tmp_path / 'a'))
        assert first.ok and not any('SCHED_FIFO' in w for w in first.warnings), first.warnings
        controller = next(p for p in live.graph.procs if p.name == CONTROLLER_NODE)
        assert os.sched_getscheduler(controller.popen.pid) == os.SCHED_FIFO
        controller.popen.send_signal(signal.SIGXCPU)
        deadline = time.monotonic() + 10
        while os.sched_getscheduler(controller.popen.pid) != os.SCHED_OTHER and time.monotonic() < deadline:
            time.sleep(0.05)
        later = [live.run(cfg, str(tmp_path / name)) for name in ('b', 'c')]
        with LiveGraph(ros_domain) as attached:
            attached.attach(cfg)
            assert attached.graph is None
            later.append(attached.run(cfg, str(tmp_path / 'd')))
        # A run at another rate restarts the graph: fresh processes, under SCHED_FIFO again.
        fresh = live.run(cfg_for('pd', 'impulse', duration=0.2, sample_rate=500.0), str(tmp_path / 'e'))
        assert live.starts == 8
    assert fresh.ok and not any('SCHED_FIFO' in w for w in fresh.warnings), (fresh.errors, fresh.warnings)
    for result in later:
        assert result.ok and result.complete, result.errors
        assert [w for w in result.warnings if 'SCHED_FIFO' in w] == \
            [f'{CONTROLLER_NODE}: realtime: SCHED_FIFO dropped: a thread ran 0.5 s without blocking '
             '(the loop cannot keep up with its rate on this machine); the node runs on with normal '
             'scheduling so the rest of the machine runs'], result.warnings


def test_attaching_checks_the_graphs_read_only_values(tmp_path, ros_domain):
    cfg = cfg_for('pd', 'impulse', duration=0.2)
    with LiveGraph(ros_domain) as owner:
        owner.start(cfg)
        with LiveGraph(ros_domain) as other:
            with pytest.raises(ConfigError) as err:
                other.attach(cfg_for('pd', 'impulse', duration=0.2, sample_rate=500.0))
            assert 'sample_rate = 1000.0' in str(err.value) and '500.0' in str(err.value)
        with LiveGraph(ros_domain) as other:
            run = cfg_for('psmc_aac', 'sine', duration=0.3)
            other.attach(run)
            result = other.run(run, str(tmp_path / 'attached'))
            assert result.ok, result.errors
            # The latched final status of that run is not the next run's.
            again = other.run(run, str(tmp_path / 'again'))
            assert again.ok and again.run_id != result.run_id
            assert again.plant_stats['run'] == again.run_id
        assert owner.starts == 4
    assert_bag_equals_oracle(tmp_path / 'attached', run)
    assert_bag_equals_oracle(tmp_path / 'again', run)


def test_smartbeam_up_and_run_attach(tmp_path, ros_domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    cli = [sys.executable, '-m', 'smartbeam_ros.cli']
    files = ['--params-file', BASE[0], '--params-file', BASE[1]]
    up = subprocess.Popen(cli + ['up'] + files, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    try:
        assert 'graph up' in up.stdout.readline()
        for i, controller in enumerate(('pd', 'psmc_aac')):
            p = subprocess.run(cli + ['run', '--attach', '--out', str(tmp_path / f'r{i}'), '--json',
                                      '--controller', controller, '--disturbance', 'impulse',
                                      '--duration', '0.3'] + files,
                               env=env, capture_output=True, text=True, timeout=180)
            assert p.returncode == 0, p.stderr
            report = json.loads(p.stdout)
            assert report['ok'] and report['complete'] is True
        bad = subprocess.run(cli + ['run', '--attach', '--out', str(tmp_path / 'bad'), '--mode', 'realtime']
                             + files, env=env, capture_output=True, text=True, timeout=120)
        assert bad.returncode == 2 and 'mode' in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(timeout=60)
    assert up.returncode == 0, up.stderr.read()
    for i, controller in enumerate(('pd', 'psmc_aac')):
        assert_bag_equals_oracle(tmp_path / f'r{i}', cfg_for(controller, 'impulse', duration=0.3))


_NO_NICE_SESSION = """
import json, sys
from smartbeam_ros.livegraph import LiveGraph
from smartbeam_ros.runconfig import build_run_config
cfg = build_run_config('pd', 'impulse', duration=0.2)
with LiveGraph(int(sys.argv[1])) as live:
    live.start(cfg)
    for i in range(2):
        r = live.run(cfg, sys.argv[2] + f'/run{i}')
        print(json.dumps({'ok': r.ok, 'errors': r.errors, 'warnings': r.warnings}), flush=True)
"""


def test_every_run_of_a_graph_that_stays_up_names_the_nodes_that_never_got_sched_fifo(
        tmp_path, ros_domain):
    """Plant and controller are given SCHED_FIFO in lockstep too. With CAP_SYS_NICE dropped
    from the session's process tree (setpriv), each run of the graph that stays up says which
    of them runs without it, for as long as they live."""
    import shutil
    setpriv = shutil.which('setpriv')
    assert setpriv, 'setpriv (util-linux) is needed to drop CAP_SYS_NICE'
    p = subprocess.run([setpriv, '--bounding-set', '-sys_nice', '--inh-caps', '-sys_nice',
                        sys.executable, '-c', _NO_NICE_SESSION, str(ros_domain), str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    runs = [json.loads(line) for line in p.stdout.splitlines() if line.startswith('{')]
    assert p.returncode == 0 and len(runs) == 2, (p.stdout[-1000:], p.stderr[-2000:])
    for r in runs:
        assert r['ok'], r
        named = sorted(w.split(':', 1)[0] for w in r['warnings']
                       if 'realtime: not applied: realtime_priority 20 (PermissionError' in w)
        assert named == ['controller_node', 'plant_node'], r['warnings']


def test_an_attached_run_names_the_nodes_without_sched_fifo_long_after_their_start(
        tmp_path, ros_domain):
    """`smartbeam up` without CAP_SYS_NICE (setpriv), attached to from another process once
    the nodes' start-up lines have left /rosout (it keeps a node's last 10 s): each run still
    names plant and controller, from what they log again at every run's start."""
    import shutil
    import time
    setpriv = shutil.which('setpriv')
    assert setpriv, 'setpriv (util-linux) is needed to drop CAP_SYS_NICE'
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    cli = [sys.executable, '-m', 'smartbeam_ros.cli']
    files = ['--params-file', BASE[0], '--params-file', BASE[1]]
    up = subprocess.Popen([setpriv, '--bounding-set', '-sys_nice', '--inh-caps', '-sys_nice']
                          + cli + ['up'] + files, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    try:
        assert 'graph up' in up.stdout.readline()
        time.sleep(11.0)
        for i in range(2):
            p = subprocess.run(cli + ['run', '--attach', '--out', str(tmp_path / f'r{i}'), '--json',
                                      '--controller', 'pd', '--disturbance', 'impulse',
                                      '--duration', '0.2'] + files,
                               env=env, capture_output=True, text=True, timeout=180)
            assert p.returncode == 0, p.stderr
            report = json.loads(p.stdout)
            assert report['ok'] and report['complete'] is True, report
            named = sorted(w.split(':', 1)[0] for w in report['warnings']
                           if 'realtime: not applied: realtime_priority 20 (PermissionError' in w)
            assert named == ['controller_node', 'plant_node'], report['warnings']
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(timeout=60)
    assert up.returncode == 0, up.stderr.read()


def test_a_setting_not_applied_at_every_run_is_named_once_per_node(tmp_path):
    """cpu_dma_latency is requested at each real-time run: a graph that stays up logs its
    refusal once per run, and a run's warnings name it once (from the log, as written)."""
    from smartbeam_ros.graph import Proc, scheduling_findings
    line = ('[WARN] [1798083000.1] [plant_node]: realtime: not applied: cpu_dma_latency 0 '
            '(PermissionError: needs write access to /dev/cpu_dma_latency); CPUs may idle deeply')
    fifo = ('[WARN] [1798083000.0] [plant_node]: realtime: not applied: realtime_priority 20 '
            '(PermissionError: needs CAP_SYS_NICE); running with normal scheduling')
    (tmp_path / 'plant_node.log').write_text('\n'.join([fifo, line, '[INFO] run 1 complete',
                                                        line.replace('000.1', '009.7')]) + '\n')
    (tmp_path / 'recorder_node.log').write_text('[INFO] all recorded topics connected\n')
    procs = [Proc('plant_node', None, str(tmp_path / 'plant_node.log')),
             Proc('recorder_node', None, str(tmp_path / 'recorder_node.log'))]
    assert scheduling_findings(procs) == {'plant_node': [fifo[fifo.index('realtime:'):],
                                                          line[line.index('realtime:'):]]}

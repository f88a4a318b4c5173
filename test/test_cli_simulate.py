"""`smartbeam simulate` from the command line: output contract and bad input."""
import json
import subprocess
import sys

import pytest


def smartbeam(*args, timeout=120):
    return subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', *args],
                          capture_output=True, text=True, timeout=timeout)


def test_json_contract_and_pd_beats_open_loop():
    runs = {}
    for c in ('off', 'pd'):
        p = smartbeam('simulate', '--controller', c, '--disturbance', 'impulse', '--duration', '2', '--json')
        assert p.returncode == 0, p.stderr
        runs[c] = json.loads(p.stdout)
        assert runs[c]['controller'] == c and runs[c]['disturbance'] == 'impulse'
        m = runs[c]['metrics']
        for key in ('q_peak', 'q_rms', 'settling_time_s'):
            assert len(m[key]) == 2
        for key in ('v_peak', 'v_rms'):
            assert len(m[key]) == 2
    assert runs['pd']['metrics']['q_rms'][0] < 0.6 * runs['off']['metrics']['q_rms'][0]
    assert runs['off']['metrics']['v_peak'] == [0.0, 0.0]


@pytest.mark.parametrize('args,word', [
    (['--controller', 'bogus'], 'bogus'),
    (['--disturbance', 'earthquake'], 'earthquake'),
    (['--controller', 'pd', '-p', 'pd.kd:=[-1.0]'], 'pd.kd'),
    (['--controller', 'psmc_aac', '-p', 'aac.beta:=0'], 'aac.beta'),
    (['--controller', 'pd', '--rate', '0'], '--rate'),
    (['--controller', 'pd', '--rate', '-5'], '--rate'),
    (['--controller', 'pd', '--duration', '0'], '--duration'),
    (['--controller', 'pd', '-p', 'actuation.voltage_limit:=0.0'], 'actuation.voltage_limit'),
    (['--controller', 'pd', '-p', 'actuation.voltage_limit:=-10.0'], 'actuation.voltage_limit'),
    (['--controller', 'pd', '-p', 'pd.kdd:=[1.0]'], 'pd.kdd'),
    (['--controller', 'pd', '--params-file', '/nonexistent.yaml'], '/nonexistent.yaml'),
    # The paper's Kd at 100 Hz gives an unstable sampled loop: refused with the reason.
    (['--controller', 'pd', '--rate', '100'], 'spectral radius'),
    # A force that starts after the last sample: every metric would be 0, and look like a run.
    (['--disturbance', 'impulse', '--duration', '1', '-p', 'disturbance.impulse.start:=5.0'],
     'disturbance.impulse.start = 5 s is after the last sample'),
    (['--disturbance', 'sine', '--duration', '1', '-p', 'disturbance.sine.start:=1.0'],
     'disturbance.sine.start = 1 s is after the last sample'),
])
def test_bad_input_is_one_line_exit_2(args, word):
    p = smartbeam('simulate', *args)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0], p.stderr
    assert 'Traceback' not in p.stderr and p.stdout == ''


def test_allow_unstable_runs_with_a_warning_and_valid_json():
    p = smartbeam('simulate', '--controller', 'pd', '--rate', '100', '--duration', '1', '--json',
                  '--allow-unstable')
    assert p.returncode == 0, p.stderr
    assert 'warning' in p.stderr and 'spectral radius' in p.stderr
    json.loads(p.stdout)


def test_a_scalar_sets_every_mode_of_a_per_mode_list_in_every_command():
    args = ['simulate', '--controller', 'psmc_aac', '--disturbance', 'impulse_10n', '--duration', '1', '--json']
    scalar = smartbeam(*args, '-p', 'psmc.u:=0.3')
    listed = smartbeam(*args, '-p', 'psmc.u:=[0.3, 0.3]')
    default = smartbeam(*args)
    assert scalar.returncode == listed.returncode == default.returncode == 0, scalar.stderr
    assert json.loads(scalar.stdout)['metrics'] == json.loads(listed.stdout)['metrics']
    assert json.loads(scalar.stdout)['metrics'] != json.loads(default.stdout)['metrics']
    from smartbeam_ros.runconfig import build_run_config
    cfg = build_run_config('psmc_aac', overrides={'psmc.u': 0.3, 'actuator.gain_error': 0.1,
                                                  'piezo.roles': 'pair'})
    assert cfg.controller_params['psmc.u'] == [0.3] and cfg.plant['actuator.gain_error'] == [0.1]
    assert cfg.plant['piezo.roles'] == cfg.controller_params['piezo.roles'] == ['pair']


def test_node_prefix_gives_a_value_to_one_node_only():
    from smartbeam_ros.runconfig import build_run_config
    cfg = build_run_config('pd', overrides={'controller_node:piezo.d31': -2.1e-10,
                                            '/plant_node:sensor.gain_error': [0.2]})
    assert cfg.controller_params['piezo.d31'] == -2.1e-10 and cfg.plant['piezo.d31'] == -1.9e-10
    assert cfg.plant['sensor.gain_error'] == [0.2]
    # the same view reaches the graph's nodes: the parameter file carries it per node
    doc = cfg.node_param_document()
    assert doc['controller_node']['ros__parameters']['piezo']['d31'] == -2.1e-10
    assert doc['plant_node']['ros__parameters']['piezo']['d31'] == -1.9e-10
    args = ['simulate', '--controller', 'pd', '--disturbance', 'impulse', '--duration', '1', '--json']
    mismatched = smartbeam(*args, '-p', 'controller_node:piezo.d31:=-2.1e-10')
    both = smartbeam(*args, '-p', 'piezo.d31:=-2.1e-10')
    assert mismatched.returncode == both.returncode == 0, mismatched.stderr
    assert json.loads(mismatched.stdout)['metrics'] != json.loads(both.stdout)['metrics']


@pytest.mark.parametrize('override, words', [
    ('plant_node:psmc.u:=0.5', ['plant_node', 'psmc.u', 'controller_node']),
    ('robot_node:psmc.u:=0.5', ['robot_node', 'controller_node']),
    ('psmc.u:=-0.5', ['psmc.u', '-0.5']),
    ('psmc.u:=abc', ['psmc.u', 'abc']),
])
def test_bad_node_prefixes_and_scalars_are_one_line_exit_2(override, words):
    p = smartbeam('simulate', '--controller', 'psmc_aac', '-p', override)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in p.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_an_event_takes_a_scalar_for_a_per_mode_list_as_p_does():
    args = ['simulate', '--controller', 'pd', '--disturbance', 'sine', '--duration', '1', '--json']
    scalar = smartbeam(*args, '--event', '0.5:pd.kd=50.0')
    listed = smartbeam(*args, '--event', '0.5:pd.kd=[50.0, 50.0]')
    fixed = smartbeam(*args)
    assert scalar.returncode == listed.returncode == fixed.returncode == 0, scalar.stderr
    assert json.loads(scalar.stdout)['metrics'] == json.loads(listed.stdout)['metrics']
    assert json.loads(scalar.stdout)['metrics'] != json.loads(fixed.stdout)['metrics']


def test_overrides_on_a_config_with_events_recheck_them_and_a_batch_refuses_events():
    from smartbeam_ros.events import Event
    from smartbeam_ros.experiment import simulate_batch
    from smartbeam_ros.params import ConfigError
    from smartbeam_ros.runconfig import build_run_config
    cfg = build_run_config('pd', 'sine', duration=1.0, events=[Event(0.5, {'pd.kd': 50.0})])
    moved = cfg.with_overrides({'pd.kp': [2.0]})
    assert [(c.k, c.node, dict(c.changes)) for c in moved.events] == \
        [(500, 'controller_node', {'pd.kd': [50.0]})]
    assert moved.events == build_run_config('pd', 'sine', duration=1.0, overrides={'pd.kp': [2.0]},
                                            events=[Event(0.5, {'pd.kd': 50.0})]).events
    # A 3-mode list for the 2-mode controller: refused before the run, naming the event.
    with pytest.raises(ConfigError, match='event at 0.5 s'):
        build_run_config('pd', 'sine', duration=1.0, events=[Event(0.5, {'pd.kd': [1.0, 2.0, 3.0]})])
    with pytest.raises(ConfigError, match='timed events'):
        simulate_batch([cfg])

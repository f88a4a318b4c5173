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

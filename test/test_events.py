"""Timed parameter changes (events): parsing and checks, the in-process oracle, and the graph.

References: the rectangular pulse written out here, metrics recomputed here with numpy
from the recorded arrays, and the graph against the in-process loop (two implementations).
"""
import subprocess
import sys

import numpy as np
import pytest

from smartbeam_ros import topics
from smartbeam_ros.bag import BagReader
from smartbeam_ros.events import Event, parse_event, parse_event_list
from smartbeam_ros.experiment import run_graph, run_through_graph, simulate_config
from smartbeam_ros.node_params import PLANT_NODE
from smartbeam_ros.params import ConfigError
from smartbeam_ros.recordings import analyze_bags
from smartbeam_ros.runconfig import build_run_config

from conftest import REPO

FILES = [f'{REPO}/config/beam.yaml', f'{REPO}/config/plant.yaml']
SWITCHES = ['0.7:pd.kd=[50.0]', '0.9:disturbance.impulse.peak=2.0', '1.2:controller_type=psmc_aac']


def config(events=SWITCHES, duration=2.0, **kw):
    return build_run_config('pd', 'impulse', duration=duration, param_files=FILES,
                            events=[parse_event(e) for e in events], **kw)


# ----------------------------------------------------------------- parsing and checks
def test_an_event_is_time_name_and_a_value_as_p_writes_it():
    assert parse_event('1.5:controller_type=psmc_aac') == Event(1.5, {'controller_type': 'psmc_aac'})
    assert parse_event('2.5:pd.kd=[50.0, 40.0]') == Event(2.5, {'pd.kd': [50.0, 40.0]})
    assert parse_event("1:aac.enabled=false").changes == {'aac.enabled': False}
    assert parse_event_list([{'at': 0.5, 'set': {'psmc.u': [0.5], 'aac.q': [10.0]}}], 's.yaml') == [
        Event(0.5, {'psmc.u': [0.5], 'aac.q': [10.0]})]


@pytest.mark.parametrize('text, words', [
    ('1.5controller_type', ['T:NAME=VALUE']), ('x:pd.kd=[1.0]', ["'x'", 'seconds']),
    ('-1:pd.kd=[1.0]', ['-1', '>= 0']), ('1:pd.kd=[1.0', ['YAML'])])
def test_a_malformed_event_is_one_line_naming_it(text, words):
    with pytest.raises(ConfigError) as err:
        parse_event(text)
    assert '\n' not in str(err.value) and all(w in str(err.value) for w in words), str(err.value)


@pytest.mark.parametrize('event, words', [
    ('1.0:beam.length=0.3', ['beam.length', 'read-only']),
    ('1.0:mode=realtime', ['mode', 'read-only', 'plant_node']),
    ('1.0:sample_rate=500.0', ['sample_rate', 'read-only']),
    ('1.0:pd.kdd=[1.0]', ['unknown parameter pd.kdd']),
    ('3.0:pd.kd=[1.0]', ['3 s', 'end of the run']),
    ('0.0:pd.kd=[1.0]', ['sample 0']),
    ('1.0:pd.kd=[-1.0]', ['pd.kd', '-1.0']),
    ('1.0:pd.kd=[1.0, 2.0, 3.0]', ['pd.kd', 'one per mode']),
    ('1.0:controller_type=bogus', ['controller_type', 'bogus']),
    ('1.0:disturbance.type=square', ['disturbance.type', 'square']),
])
def test_an_event_a_run_could_not_apply_is_refused_before_it_starts(event, words):
    with pytest.raises(ConfigError) as err:
        config([event], duration=2.0)
    text = str(err.value)
    assert '\n' not in text and all(w in text for w in words), text


def test_two_values_for_one_parameter_at_one_sample_are_refused():
    with pytest.raises(ConfigError) as err:
        config(['1.0:pd.kd=[1.0]', '1.0004:pd.kd=[2.0]'])
    assert 'pd.kd' in str(err.value) and 'same sample 1000' in str(err.value)


def test_an_event_that_makes_the_loop_unstable_is_refused_unless_allowed():
    from smartbeam_ros.experiment import check_stable
    cfg = config(['1.0:pd.kd=[1e9]'])
    with pytest.raises(ConfigError) as err:
        check_stable(cfg, allow_unstable=False)
    assert 'after the event at 1 s (sample 1000)' in str(err.value)
    assert check_stable(cfg, allow_unstable=True)


# ----------------------------------------------------------------- the in-process oracle
def test_the_oracle_applies_a_force_change_from_its_sample_on():
    sim, _ = simulate_config(config(['0.5:disturbance.impulse.peak=2.0'], duration=1.5))
    t = np.arange(1500) / 1000.0
    pulse = np.where(t < 1.0, np.where(t < 0.5, 1.0, 2.0), 0.0)   # 1 N, 2 N from 0.5 s, ends at 1 s
    np.testing.assert_array_equal(sim.h, pulse)


def test_the_oracle_applies_a_controller_change_at_its_sample():
    # In the transient after the pulse starts, where the derivative term matters.
    sim, _ = simulate_config(config(['0.05:pd.kd=[50.0]'], duration=0.2))
    plain, _ = simulate_config(config([], duration=0.2))
    # Identical up to sample 49; from 50 on the command differs (the state one sample later).
    np.testing.assert_array_equal(sim.v_a[:50], plain.v_a[:50])
    assert np.all(np.abs(sim.v_a[50] - plain.v_a[50]) > 1e-6), sim.v_a[50] - plain.v_a[50]
    np.testing.assert_array_equal(sim.q[:51], plain.q[:51])
    assert np.all(np.abs(sim.q[51] - plain.q[51]) > 0)


def test_an_in_process_bag_has_the_switches_and_the_metrics_between_them(tmp_path):
    from smartbeam_ros.experiment import run_in_process
    cfg = config()
    result = run_in_process(cfg, str(tmp_path / 'bag'))
    analysis = analyze_bags([result.bag])
    run = analysis.runs[0]
    assert run.complete is True, run.problems
    assert [(e['k'], e['name']) for e in run.events] == [
        (700, 'pd.kd'), (900, 'disturbance.impulse.peak'), (1200, 'controller_type')]
    assert run.controller == 'pd -> psmc_aac'
    _check_segments(run, result.sim.q)


def _check_segments(run, q):
    bounds = [(0, 700), (700, 900), (900, 1200), (1200, 2000)]
    assert [(s['from_k'], s['to_k']) for s in run.segments] == bounds
    assert [s['after'] for s in run.segments] == [
        'start', 'pd.kd=[50]', 'disturbance.impulse.peak=2', 'controller_type=psmc_aac']
    for seg, (lo, hi) in zip(run.segments, bounds):
        rms = np.sqrt(np.mean(q[lo:hi] ** 2, axis=0))
        np.testing.assert_allclose(seg['metrics']['q_rms'], rms, rtol=1e-12)
        np.testing.assert_allclose(seg['metrics']['q_peak'], np.abs(q[lo:hi]).max(axis=0), rtol=0)


# ----------------------------------------------------------------- through the graph
def test_graph_events_equal_the_oracle_and_the_bag_records_them(tmp_path, ros_domain):
    from rclpy.serialization import deserialize_message
    from rcl_interfaces.msg import ParameterEvent
    cfg = config()
    out = str(tmp_path / 'bag')
    result = run_through_graph(cfg, out, domain_id=ros_domain)
    assert result.ok, result.errors
    assert result.complete is True, result.problems
    reader = BagReader(out)
    _, state = reader.arrays(topics.MODAL_STATE)
    sim, _ = simulate_config(cfg)
    assert np.max(np.abs(state - np.hstack([sim.q, sim.qdot]))) <= 1e-12
    _, h = reader.arrays(topics.DISTURBANCE)
    np.testing.assert_array_equal(h.ravel(), sim.h)

    # /parameter_events, as rosbag2 records it: the owning nodes' changes among them.
    changed = {}
    for _, data, _, _ in reader.messages([topics.PARAMETER_EVENTS]):
        ev = deserialize_message(data, ParameterEvent)
        for p in ev.changed_parameters:
            changed.setdefault((ev.node, p.name), []).append(p)
    assert ('/controller_node', 'pd.kd') in changed
    assert ('/controller_node', 'controller_type') in changed
    assert ('/disturbance_node', 'disturbance.impulse.peak') in changed
    assert changed[('/controller_node', 'controller_type')][-1].value.string_value == 'psmc_aac'

    run = analyze_bags([out]).runs[0]
    assert [(e['k'], e['node'], e['name']) for e in run.events] == [
        (700, 'controller_node', 'pd.kd'), (900, 'disturbance_node', 'disturbance.impulse.peak'),
        (1200, 'controller_node', 'controller_type')]
    _check_segments(run, state[:, :2])
    assert result.events and [e['k'] for e in result.events] == [700, 900, 1200]


def test_a_hold_nobody_releases_fails_the_run_naming_the_sample(tmp_path, ros_domain):
    cfg = config([], duration=0.5)
    result = run_graph(cfg, str(tmp_path / 'bag'), domain_id=ros_domain,
                       extra_params={PLANT_NODE: {'hold_before': [100], 'hold_timeout': 1.0}})
    assert not result.ok
    assert any('held before sample 100' in e and 'without release' in e for e in result.errors), \
        result.errors
    assert result.plant_stats['state'] == 'failed' and result.plant_stats['steps'] == 100


def test_realtime_events_are_applied_and_their_sample_recorded(tmp_path, ros_domain):
    cfg = config(['0.8:pd.kd=[50.0]'], duration=1.5, mode='realtime')
    out = str(tmp_path / 'bag')
    result = run_through_graph(cfg, out, domain_id=ros_domain)
    run = analyze_bags([out]).runs[0]
    assert [e['name'] for e in run.events] == ['pd.kd']
    k = run.events[0]['k']
    # As close to 0.8 s as the loop allows: never before, and within the disturbance lead and
    # a loaded machine's scheduling.
    assert 800 <= k <= 1000, k
    assert not any('event' in p for p in run.problems), run.problems
    assert result.events and result.events[0]['node'] == 'controller_node'


def test_the_command_refuses_a_read_only_event_before_any_node_starts(tmp_path):
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'run', '--out', str(tmp_path / 'b'),
                        '--event', '1.0:beam.length=0.3'], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert 'beam.length is read-only' in p.stderr and not (tmp_path / 'b').exists()

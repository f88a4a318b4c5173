"""smartbeam bench's verdicts: which targets a run met, and that numbers from runs that did not
complete are never a measurement (they meet no target, and the command exits 1).

The results here are written by hand, as a bench run would leave them; no timing is measured
(speed is the bench's business, not a test's)."""
import json

from smartbeam_ros import bench
from smartbeam_ros.cli import main


def _rt(ok, misses, p99_ratio=1.0, rate=1000.0):
    return {'mode': 'realtime', 'rate_hz': rate, 'duration_s': 20.0, 'ok': ok, 'errors': [],
            'steps': int(20 * rate), 'deadline_miss_fraction': misses, 'deadline_misses': int(misses * 20 * rate),
            'latency_us_p50': 300.0, 'latency_us_p99': 700.0 * p99_ratio, 'latency_us_max': 2000.0,
            'p99_ratio_to_ping_pong_p99': p99_ratio}


def results(**change):
    rt1, rt2 = _rt(True, 0.001, 1.05), _rt(True, 0.015, 1.5, 2000.0)
    flooded = _rt(True, 0.008)
    r = {
        'machine': {'cpus': 2, 'load_average_1min_at_start': 0.5},
        'targets': {},
        'ping_pong': {'round_trips_per_s': 3000.0, 'rtt_us_p50': 250.0, 'rtt_us_p99': 700.0},
        'ping_pong_executor': {'round_trips_per_s': 2000.0, 'rtt_us_p50': 400.0, 'rtt_us_p99': 900.0},
        'lockstep': {'mode': 'lockstep', 'ok': True, 'steps': 20000, 'steps_per_s': 2600.0,
                     'ratio_to_ping_pong': 2600.0 / 3000.0},
        'realtime': [rt1, rt2],
        'flood': {'clean': bench._live_row(rt1), 'flooded': bench._live_row(flooded),
                  'refused_foreign': {'/beam/actuator_voltage': 9000, '/beam/disturbance': 9000},
                  'miss_increase_pp': 0.7},
        'live_view': bench.live_view_effect([(rt1, dict(_rt(True, 0.003), live_client={'subscribed': True}))]),
        'persistent_graph': {'runs': [], 'all_ok': True, 'overhead_s_max': 0.4, 'overhead_s_mean': 0.3,
                             'graph_start_s': 3.0, 'run_duration_s': 0.3},
        'startup': {'ok': True, 'wall_s': 4.0, 'to_first_sample_s': 2.5},
        'study': {'ok': True, 'wall_s': 19.0},
    }
    for path, value in change.items():
        *parents, leaf = path.split('__')
        node = r
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        node[leaf] = value
    return r


def test_a_run_that_meets_every_target_says_so_and_lists_nothing_incomplete():
    r = results()
    assert all(bench.graph_targets(r).values()), bench.graph_targets(r)
    assert bench.incomplete_runs(r) == []


def test_the_thresholds_are_the_performance_issues():
    t = bench.graph_targets(results(lockstep__steps_per_s=2499.0))
    assert t['lockstep steps/s >= 2500'] is False and t['lockstep >= 0.8 x the wait-set ping-pong rate']
    t = bench.graph_targets(results(lockstep__ratio_to_ping_pong=0.79))
    assert not t['lockstep >= 0.8 x the wait-set ping-pong rate']
    t = bench.graph_targets(results(realtime__0__deadline_miss_fraction=0.0021))
    assert not t['realtime 1 kHz deadline misses <= 0.2 %']
    t = bench.graph_targets(results(realtime__0__p99_ratio_to_ping_pong_p99=1.11))
    assert not t['realtime 1 kHz p99 latency <= 1.1 x the ping-pong p99']
    t = bench.graph_targets(results(realtime__1__deadline_miss_fraction=0.021))
    assert not t['realtime 2 kHz deadline misses <= 2 %']
    t = bench.graph_targets(results(startup__to_first_sample_s=3.01, study__wall_s=20.5))
    assert not t['cold smartbeam run to the first sample <= 3 s'] and not t['paper study (make study) <= 20 s']
    t = bench.graph_targets(results(flood__miss_increase_pp=1.2))
    assert not t['flood: 1 kHz deadline misses rise <= 1 percentage point']


def test_numbers_of_a_run_that_did_not_complete_meet_no_target_and_are_named():
    # the 2 kHz run of the first bench today: ok false (the recorder lost samples)
    r = results(realtime__1__ok=False, realtime__1__deadline_miss_fraction=0.001)
    assert bench.graph_targets(r)['realtime 2 kHz deadline misses <= 2 %'] is False
    assert bench.incomplete_runs(r) == ['realtime 2 kHz']
    r = results(lockstep__ok=False, startup__ok=False)
    assert not bench.graph_targets(r)['lockstep steps/s >= 2500']
    assert not bench.graph_targets(r)['cold smartbeam run to the first sample <= 3 s']
    assert bench.incomplete_runs(r) == ['lockstep', 'start-up run']


def test_a_flood_that_nothing_refused_did_not_happen():
    r = results(flood__refused_foreign={'/beam/actuator_voltage': 0, '/beam/disturbance': 0})
    assert bench.incomplete_runs(r) == ['flood (the plant refused no foreign message: nothing flooded it)']


def test_the_command_exits_1_and_says_why_when_a_run_did_not_complete(monkeypatch, capsys):
    r = results(realtime__1__ok=False)
    r['targets'] = bench.graph_targets(r)
    r['incomplete'] = bench.incomplete_runs(r)
    monkeypatch.setattr(bench, 'run_bench', lambda *a, **k: r)
    assert main(['bench', '--json', '--domain-id', '7']) == 1
    out = capsys.readouterr()
    assert json.loads(out.out)['incomplete'] == ['realtime 2 kHz']
    assert out.err.strip() == 'smartbeam bench: error: not complete: realtime 2 kHz'
    r['incomplete'] = []
    assert main(['bench']) == 0
    text = capsys.readouterr().out
    assert 'target realtime 2 kHz deadline misses <= 2 %: MISSED' in text
    assert 'NOT COMPLETE' in text   # the row itself still says so


def test_the_baseline_is_the_fastest_ping_pong_round_with_every_round_beside_it():
    rounds = [{'path': 'waitset', 'round_trips_per_s': 1511.0, 'rtt_us_p50': 439.0, 'rtt_us_p99': 3939.0},
              {'path': 'waitset', 'round_trips_per_s': 2556.0, 'rtt_us_p50': 312.0, 'rtt_us_p99': 888.0},
              {'path': 'waitset', 'round_trips_per_s': 2400.0, 'rtt_us_p50': 330.0, 'rtt_us_p99': 950.0}]
    best = bench.fastest(rounds)
    # the rate and the latencies all of the fastest round, not mixed across rounds
    assert (best['round_trips_per_s'], best['rtt_us_p50'], best['rtt_us_p99']) == (2556.0, 312.0, 888.0)
    assert best['rounds_per_s'] == [1511.0, 2556.0, 2400.0]
    assert rounds[1].get('rounds_per_s') is None   # the rounds themselves untouched
    text = bench.format_results(dict(results(), ping_pong=best))
    assert 'fastest of rounds at 1511, 2556, 2400' in text


def test_numbers_taken_without_the_real_time_scheduling_asked_for_say_so():
    """A node that could not get SCHED_FIFO (no CAP_SYS_NICE), or dropped it, makes the
    graph rows' numbers ones taken without it: the report says which, once each."""
    fifo = ('plant_node: realtime: not applied: realtime_priority 20 (PermissionError: needs '
            'CAP_SYS_NICE); running with normal scheduling')
    dropped = 'controller_node: realtime: SCHED_FIFO dropped: a thread ran 0.5 s without blocking'
    r = results(lockstep__warnings=[fifo], realtime__0__warnings=[fifo, dropped, 'real time: 3 watchdog trips'],
                realtime__1__warnings=[fifo])
    text = bench.format_results(r).splitlines()
    said = [line for line in text if line.startswith('measured without its real-time setting: ')]
    assert said == [f'measured without its real-time setting: {fifo}',
                    f'measured without its real-time setting: {dropped}']
    assert not any('measured without' in line for line in bench.format_results(results()).splitlines())


def test_the_recorded_ping_pong_is_the_ceiling_of_a_recorded_lockstep_and_says_so():
    rec = {'path': 'waitset', 'round_trips_per_s': 2400.0, 'rtt_us_p50': 300.0, 'rtt_us_p99': 800.0,
           'ratio_to_ping_pong': 0.8, 'rounds_per_s': [2300.0, 2400.0]}
    r = results(ping_pong_recorded=rec, lockstep__ratio_to_recorded_ping_pong=2600.0 / 2400.0)
    text = bench.format_results(r).splitlines()
    assert ('ping-pong with a third process taking both topics (what any recorder does at least): '
            '2400 round trips/s, 0.80 x the baseline: the most a lockstep with recording can reach '
            'on this transport (fastest of rounds at 2300, 2400)') in text
    assert any(line.startswith('lockstep graph with recording: 2600 steps/s') and
               line.endswith('ratio to ping-pong 0.87, to the recorded ping-pong 1.08') for line in text)


def test_the_third_process_of_the_recorded_ping_pong_takes_both_topics(ros_domain):
    """Its rate is a ceiling only if the third process is really in the loop: it reports what it
    took of each topic (all but what a keep-last writer dropped before it took a batch)."""
    from smartbeam_ros.graph import ros_env
    env = ros_env(ros_domain)
    row = bench.ping_pong(300, env, 'waitset', taker=True)
    sent = 300 + 200   # with the warm-up round trips (the first one sent again while unanswered)
    taken = row['taken']
    assert set(taken) == {bench.PING, bench.PONG}
    assert all(0.5 * sent <= n <= sent + 25 for n in taken.values()), taken   # both, from the start


def test_cpu_per_step_is_the_difference_of_two_runs_and_needs_both_complete():
    short = {'ok': True, 'steps': 2000, 'node_cpu_s': {'plant_node': 1.5, 'controller_node': 1.2}}
    long = {'ok': True, 'steps': 20000, 'node_cpu_s': {'plant_node': 4.8, 'controller_node': 3.0,
                                                        'recorder_node': 2.0}}
    per = bench.cpu_per_step(short, long)
    # (4.8 - 1.5) s / 18,000 steps and (3.0 - 1.2) s / 18,000 steps; the recorder is in one only
    assert per == {'controller_node': 100.0, 'plant_node': 1e6 * 3.3 / 18000}
    assert bench.cpu_per_step(dict(short, ok=False), long) is None
    assert bench.cpu_per_step(short, dict(long, steps=2000)) is None
    r = results(lockstep__cpu_us_per_step=per, lockstep__short_run=short)
    line = next(l for l in bench.format_results(r).splitlines() if 'CPU per lockstep step' in l)
    assert line == ("  CPU per lockstep step, each node's process (the 20000-step run less the 2000-step "
                    "one): controller_node 100 us, plant_node 183 us; 283 us in all, of the 2 x 385 us "
                    "the 2 CPUs have in a step")
    r = results(lockstep__cpu_us_per_step=None, lockstep__short_run=dict(short, ok=False))
    assert "lockstep's 2000-step run (CPU per step)" in bench.incomplete_runs(r)

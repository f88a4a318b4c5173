"""`smartbeam info` and `smartbeam compare` against bags whose contents this test wrote."""
from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from smartbeam_ros import plots, topics
from smartbeam_ros.bag import BagWriter
from smartbeam_ros.cli import main
from smartbeam_ros.model import MODEL_PARAMS
from smartbeam_ros.msgs import make_array
from smartbeam_ros.recordings import write_simulation_bag
from smartbeam_ros.simulation import SimResult, sample_time_ns


def cli(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------ info
T0 = 1_700_000_000_000_000_000   # a wall-clock start (real-time recording), ns


def known_bag(path: str) -> dict:
    """A real-time recording: modal state 500 samples at 1 kHz (k = 0..499), actuator 250 at
    500 Hz, two plant status messages; the plant says done after 500 steps; no sensor stream."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    cfg = {'controller': 'pd', 'disturbance': 'sine', 'mode': 'realtime', 'sample_rate': 1000.0,
           'duration': 0.5, 'n_steps': 500, 'run_id': 'rk1', 'version': '0.1.0', 'source': 'graph',
           'disturbance_info': {'kind': 'sine', 'start': 0.0, 'end_time': None, 'period': 0.05,
                                'parameters': {'disturbance.type': 'sine',
                                               'disturbance.sine.amplitude': 0.5}}}
    status = {'state': 'done', 'run': 'rk1', 'steps': 500, 'n_steps': 500, 'mode': 'realtime',
              'realtime': {'deadline_misses': 3, 'deadline_miss_fraction': 0.006, 'latency_us_p99': 812.0,
                           'steps': 500, 'publish_late_us_p99': 95.4, 'overruns': 2}}
    with BagWriter(path, metadata=cfg, chunk_size=8192) as w:   # small chunks: a cut keeps some
        w.add_topic(topics.MODAL_STATE, topics.FLOAT_ARRAY)
        w.add_topic(topics.ACTUATOR, topics.FLOAT_ARRAY)
        w.add_topic(topics.PLANT_STATUS, topics.STRING)
        w.write(topics.PLANT_STATUS, serialize_message(String(data=json.dumps(
            {'state': 'running', 'run': 'rk1'}))), T0, T0)
        for k in range(500):
            t = T0 + 1_000_000 * k
            dims = [('q,qdot', 2, 4), ('mode', 2, 2), (topics.sample_label(k, 'rk1'), 1, 1)]
            w.write(topics.MODAL_STATE, serialize_message(make_array([1e-5 * k, 0, 0, 0], dims)), t, t)
            if k % 2 == 0:
                a = [('actuator_voltage_V', 2, 2), (topics.sample_label(k, 'rk1'), 1, 1)]
                w.write(topics.ACTUATOR, serialize_message(make_array([0.1, 0.2], a)), t + 300_000, t + 300_000)
        end = T0 + 500_000_000
        w.write(topics.PLANT_STATUS, serialize_message(String(data=json.dumps(status))), end, end)
        w.add_metadata('plant_status', status)
        w.add_metadata('recording', {'complete': False, 'problems': ['drained too early (test)'],
                                     'counts': {}, 'foreign': {topics.SENSOR: {'gid 1': 7}}})
    return {'start': T0, 'end': T0 + 500_000_000}


def test_info_reports_what_the_bag_holds(tmp_path, capsys):
    path = str(tmp_path / 'rt')
    known = known_bag(path)
    code, out, err = cli(['info', path, '--json'], capsys)
    assert code == 1, err    # the recording is incomplete (below)
    (info,) = json.loads(out)['bags']
    size = sum(os.path.getsize(os.path.join(path, f)) for f in os.listdir(path)
               if f.endswith('.mcap') or f == 'metadata.yaml')
    assert info['size_bytes'] == size and info['storage'] == 'mcap' and info['files'] == ['rt_0.mcap']
    assert info['start_ns'] == known['start'] and info['end_ns'] == known['end']
    assert info['duration_s'] == pytest.approx(0.5, abs=1e-12)
    assert info['messages'] == 500 + 250 + 2
    rows = {t['name']: t for t in info['topics']}
    assert rows[topics.MODAL_STATE]['count'] == 500
    assert rows[topics.MODAL_STATE]['rate_hz'] == pytest.approx(499 / 0.499, rel=1e-12)
    assert rows[topics.ACTUATOR]['count'] == 250
    assert rows[topics.ACTUATOR]['rate_hz'] == pytest.approx(249 / 0.498, rel=1e-12)
    assert rows[topics.PLANT_STATUS]['type'] == topics.STRING and rows[topics.PLANT_STATUS]['count'] == 2
    run = info['run']
    assert (run['controller'], run['disturbance'], run['mode'], run['sample_rate']) == \
        ('pd', 'sine', 'realtime', 1000.0)
    assert run['state'] == 'done' and run['steps'] == 500 and run['run_id'] == 'rk1'
    # no sensor stream: the plant's account is not met, and it says which stream
    assert run['complete'] is False
    assert any(topics.SENSOR in p for p in run['problems']), run['problems']
    assert info['recording']['complete'] is False
    assert run['realtime']['deadline_misses'] == 3
    assert run['events'] == []


def test_info_text_reads_like_ros2_bag_info(tmp_path, capsys, monkeypatch):
    path = str(tmp_path / 'rt')
    known_bag(path)
    # events come from run.events (recordings.load_run); one switch here
    import smartbeam_ros.recordings as rec
    real = rec.load_run

    def with_events(p, problems):
        run = real(p, problems)
        run.events = [{'t': 0.25, 'k': 250, 'node': 'controller_node', 'name': 'controller_type',
                       'value': 'psmc_aac'}]
        return run
    monkeypatch.setattr(rec, 'load_run', with_events)
    code, out, err = cli(['info', path], capsys)
    assert code == 1
    lines = out.splitlines()
    field = {ln.split(':', 1)[0]: ln.split(':', 1)[1].strip() for ln in lines if ln and not ln.startswith(' ')}
    assert field['Duration'] == '0.500 s'
    assert field['Messages'] == '752'
    assert field['Storage id'] == 'mcap'
    assert field['Start'].startswith('Nov 14 2023 22:13:20.000 UTC (1700000000.000)')
    assert field['Controller'] == 'pd' and field['Mode'] == 'realtime'
    assert field['Complete'] == 'NO'
    assert field['Recorder'].startswith('INCOMPLETE; drained too early (test)')
    assert field['Events'] == '1'
    assert any('controller_node controller_type = psmc_aac' in ln and 't = 0.2500 s' in ln for ln in lines)
    modal = next(ln for ln in lines if ln.strip().startswith(topics.MODAL_STATE))
    assert ' 500 msgs' in modal and '1000.0 Hz' in modal
    assert 'deadline misses' in out and 'messages of other publishers' in out
    assert field['Real time'] == ('3 deadline misses (0.60 %), latency p99 812 us, samples published '
                                  '95 us after their time (p99), 2 overruns')


def test_info_of_damaged_foreign_and_missing_bags(tmp_path, capsys):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    good = str(tmp_path / 'rt')
    known_bag(good)
    cut = tmp_path / 'cut'
    shutil.copytree(good, cut)
    os.remove(cut / 'metadata.yaml')
    mcap = cut / 'rt_0.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])   # the writer killed mid-file
    foreign = str(tmp_path / 'foreign')
    with BagWriter(foreign) as w:
        w.add_topic('/chatter', topics.STRING)
        for i in range(3):
            w.write('/chatter', serialize_message(String(data='hi')), i * 10**9, i * 10**9)
    code, out, err = cli(['info', str(cut), foreign, str(tmp_path / 'nothing'), '--json'], capsys)
    assert code == 2   # one path is no bag
    doc = json.loads(out)
    cut_info, foreign_info = doc['bags']
    assert cut_info['truncated'] is True and cut_info['metadata_yaml'] is False
    assert 0 < cut_info['messages'] < 752
    assert foreign_info['run'] is None and 'not a smartbeam run' in foreign_info['not_a_run']
    assert foreign_info['topics'][0]['rate_hz'] == pytest.approx(1.0)
    assert doc['errors'] == [f'{tmp_path / "nothing"}: no such file or directory']
    assert 'Traceback' not in err and f'smartbeam info: error: {tmp_path / "nothing"}' in err


# ------------------------------------------------------------------ compare
RATE = 1000.0


def known_run(scale: float, kd: float, K: int = 1500) -> SimResult:
    t_ns = np.array([sample_time_ns(k, RATE) for k in range(K)], dtype=np.int64)
    t = t_ns * 1e-9
    q = scale * 1e-4 * np.exp(-2.0 * t)[:, None] * np.sin(2 * np.pi * np.array([12.0, 49.0]) * t[:, None])
    v_a = -kd * 0.1 * q @ np.array([[1.0, 0.3], [0.3, 1.0]]) * 1e4
    return SimResult(t=t, q=q, qdot=np.gradient(q, t, axis=0), v_s=q @ np.array([[-3e3, 1e3], [-3e3, -1e3]]).T,
                     v_a=v_a, h=(t < 0.5).astype(float), diagnostics={}, rate=RATE, t_ns=t_ns)


def config(kd: float) -> dict:
    plant = {name: spec.default for name, spec in MODEL_PARAMS.items()}
    ctrl = dict(plant, **{'controller_type': 'pd', 'pd.kp': [400.0], 'pd.kd': [kd], 'sample_rate': RATE})
    return {'controller': 'pd', 'disturbance': 'impulse', 'mode': 'simulation', 'sample_rate': RATE,
            'duration': 1.5, 'voltage_limit': None, 'run_id': f'r{int(kd)}',
            'disturbance_info': {'kind': 'impulse', 'start': 0.0, 'end_time': 0.5, 'period': None},
            'plant': plant, 'controller_params': ctrl}


@pytest.fixture
def two_runs(tmp_path):
    a, b = known_run(1.0, 100.0), known_run(0.6, 50.0)
    pa = write_simulation_bag(a, str(tmp_path / 'kd100'), config(100.0))
    pb = write_simulation_bag(b, str(tmp_path / 'kd50'), config(50.0))
    return (pa, a), (pb, b)


def test_compare_gives_every_metric_difference(two_runs, capsys):
    (pa, a), (pb, b) = two_runs
    code, out, err = cli(['compare', pa, pb, '--json'], capsys)
    assert code == 0, err
    doc = json.loads(out)
    assert [d['name'] for d in doc['differences']] == ['pd.kd']
    assert doc['differences'][0]['values'] == [[100.0], [50.0]]
    assert [r['label'] for r in doc['runs']] == ['A: pd.kd=[100]', 'B: pd.kd=[50]']
    rows = {(r['metric'], r['index']): r for r in doc['metrics']}
    want = {'q_peak': lambda r: np.abs(r.q).max(axis=0), 'q_rms': lambda r: np.sqrt((r.q ** 2).mean(axis=0)),
            'v_peak': lambda r: np.abs(r.v_a).max(axis=0), 'v_rms': lambda r: np.sqrt((r.v_a ** 2).mean(axis=0))}
    for key, f in want.items():
        for i in range(2):
            row = rows[(key, i + 1)]
            va, vb = f(a)[i], f(b)[i]
            assert row['values'] == pytest.approx([va, vb], rel=1e-12)
            assert row['diff'][1] == pytest.approx(vb - va, rel=1e-9)
            assert row['percent'][1] == pytest.approx(100 * (vb - va) / abs(va), rel=1e-9)
            assert row['diff'][0] is None and row['of'] == ('mode' if key[0] == 'q' else 'actuator')
    assert rows[('q_peak', 1)]['percent'][1] == pytest.approx(-40.0, abs=0.05)   # 0.6 of A


def test_compare_table_and_overlaid_figures(two_runs, tmp_path, capsys, monkeypatch):
    (pa, _), (pb, _) = two_runs
    figs = []
    real = plots._save
    monkeypatch.setattr(plots, '_save', lambda fig, path: (figs.append((path, fig)), real(fig, path))[1])
    out_dir = tmp_path / 'cmp'
    code, out, err = cli(['compare', pa, pb, '--out', str(out_dir)], capsys)
    assert code == 0, err
    assert '| metric | A | B | B - A | B - A (%) |' in out
    q1 = next(ln for ln in out.splitlines() if ln.startswith('| q_peak [mode 1]'))
    assert q1.endswith('| -40 % |')
    assert '| pd.kd | [100] | [50] |' in out
    assert sorted(os.listdir(out_dir)) == sorted(['.smartbeam-output', 'compare.md', 'compare.json',
                                                  'compare_deflection.png', 'compare_actuator_voltage.png',
                                                  'compare_sensor_voltage.png', 'compare_psd.png'])
    assert len(figs) == 4
    for path, fig in figs:
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        assert labels == ['A: pd.kd=[100]', 'B: pd.kd=[50]'], (path, labels)
        ax = fig.axes[0]
        styles = {(line.get_label(), str(line.get_linestyle()), line.get_color()) for line in ax.lines}
        a = [s for s in styles if s[0].startswith('A:')]
        b = [s for s in styles if s[0].startswith('B:')]
        assert a and b and a[0][1] != b[0][1] and a[0][2] != b[0][2], styles
    code, out, err = cli(['compare', pa, pb, '--out', str(out_dir)], capsys)
    assert code == 2 and 'already exists' in err   # never over an output without --overwrite


def test_compare_needs_two_runs(two_runs, tmp_path, capsys):
    (pa, _), _ = two_runs
    code, out, err = cli(['compare', pa], capsys)
    assert code == 2
    assert err.strip().splitlines() == ['smartbeam compare: error: 1 run(s) to compare; allowed: at least two bags']
    code, out, err = cli(['compare', pa, str(tmp_path / 'missing')], capsys)
    assert code == 2 and 'no such file or directory' in err and 'Traceback' not in err


def test_info_and_compare_of_a_run_with_switches(tmp_path, capsys):
    """Events as a recording carries them (the in-process bag's parameter-change records, the
    schedule this test gives): info lists each at its sample, compare says what differs."""
    from smartbeam_ros.events import parse_event
    from smartbeam_ros.experiment import run_in_process
    from smartbeam_ros.runconfig import build_run_config
    switched = build_run_config('pd', 'impulse', duration=1.0,
                                events=[parse_event('0.3:pd.kd=[50.0]'),
                                        parse_event('0.6:controller_type=psmc_aac')])
    run_in_process(switched, str(tmp_path / 'sw'))
    run_in_process(build_run_config('pd', 'impulse', duration=1.0), str(tmp_path / 'plain'))
    code, out, err = cli(['info', str(tmp_path / 'sw'), '--json'], capsys)
    assert code == 0, err
    (info,) = json.loads(out)['bags']
    events = [(e['k'], e['node'], e['name'], e['value']) for e in info['run']['events']]
    assert events == [(300, 'controller_node', 'pd.kd', [50.0]),
                      (600, 'controller_node', 'controller_type', 'psmc_aac')]
    assert info['run']['complete'] is True and info['run']['controller'] == 'pd -> psmc_aac'
    code, out, err = cli(['info', str(tmp_path / 'sw')], capsys)
    assert code == 0 and 'Events:' in out and 'controller_type = psmc_aac' in out
    code, out, err = cli(['compare', str(tmp_path / 'plain'), str(tmp_path / 'sw'), '--json'], capsys)
    assert code == 0, err
    doc = json.loads(out)
    assert [r['controller'] for r in doc['runs']] == ['pd', 'pd -> psmc_aac']
    assert {'name': 'events', 'values': ['none', '0.3 s pd.kd=[50]; 0.6 s controller_type=psmc_aac']} \
        in doc['differences'], doc['differences']

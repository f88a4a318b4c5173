"""recordings.py, analysis.py, plots.py and `smartbeam analyze` (cli/analyze.py).

Simulation bags are checked with independent readers (rosbags, mcap_ros2);
analysis must reproduce compute_metrics on the arrays that were recorded,
survive bad and truncated bags with one-line problems, and exit 2 only when a
bag is unusable.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from smartbeam_ros import topics
from smartbeam_ros.bag import BagReader, BagWriter
from smartbeam_ros.metrics import compute_metrics
from smartbeam_ros.model import MODEL_PARAMS
from smartbeam_ros.recordings import analyze_bags, write_simulation_bag
from smartbeam_ros.simulation import SimResult, sample_time_ns

RATE = 1000.0
GAIN = {'off': 1.0, 'pd': 0.4, 'psmc_aac': 0.25}
DESCRIBE = {
    'impulse': {'kind': 'impulse', 'start': 0.0, 'end_time': 0.5, 'period': None,
                'parameters': {'disturbance.type': 'impulse'}},
    'sine': {'kind': 'sine', 'start': 0.0, 'end_time': None, 'period': 0.05,
             'parameters': {'disturbance.type': 'sine'}},
}


def fake_result(controller: str, disturbance: str, K: int = 1200, rate: float = RATE) -> SimResult:
    """A deterministic SimResult-like run: 2 modes, 2 sensors, 2 actuators."""
    t_ns = np.array([sample_time_ns(k, rate) for k in range(K)], dtype=np.int64)
    t = t_ns * 1e-9
    g = GAIN[controller]
    w = 2 * np.pi * np.array([12.4, 49.4])
    env = np.exp(-3.0 * t)[:, None] if disturbance == 'impulse' else np.ones((K, 1))
    q = g * 1e-4 * env * np.sin(w[None, :] * t[:, None]) * np.array([1.0, 0.05])
    qdot = np.gradient(q, t, axis=0)
    alpha = np.array([[-3.0e3, 1.5e3], [-3.0e3, -1.5e3]])
    v_a = -(1 - g) * 4e5 * q @ np.array([[1.0, 0.2], [0.2, 1.0]])
    h = (t < 0.5).astype(float) if disturbance == 'impulse' else 0.5 * np.sin(2 * np.pi * 20 * t)
    diag = {name: (i + 1) * q for i, name in enumerate(topics.DIAGNOSTIC_ROWS)}
    return SimResult(t=t, q=q, qdot=qdot, v_s=q @ alpha.T, v_a=v_a, h=h, diagnostics=diag,
                     rate=rate, t_ns=t_ns)


def run_config(controller: str, disturbance: str, voltage_limit=None) -> dict:
    plant = {name: spec.default for name, spec in MODEL_PARAMS.items()}
    plant['duration'] = 1.2  # a node setting, not a model parameter
    ctrl = {name: spec.default for name, spec in MODEL_PARAMS.items()}
    ctrl.update({'controller_type': controller, 'sample_rate': RATE})
    return {'package': 'smartbeam_ros', 'source': 'simulate', 'controller': controller,
            'disturbance': disturbance, 'disturbance_info': DESCRIBE[disturbance],
            'mode': 'simulation', 'sample_rate': RATE, 'duration': 1.2,
            'voltage_limit': voltage_limit, 'plant': plant, 'controller_params': ctrl}


@pytest.fixture(scope='module')
def study(tmp_path_factory):
    """Six bags: 3 controllers x 2 disturbances."""
    root = tmp_path_factory.mktemp('study')
    bags = {}
    for d in DESCRIBE:
        for c in GAIN:
            res = fake_result(c, d)
            path = write_simulation_bag(res, str(root / f'{c}_{d}'), run_config(c, d, 20.0))
            bags[(c, d)] = (path, res)
    return root, bags


def _expected_rows(res: SimResult) -> dict:
    K = len(res.t)
    return {
        topics.MODAL_STATE: np.hstack([res.q, res.qdot]),
        topics.SENSOR: res.v_s,
        topics.DISTURBANCE: res.h.reshape(K, 1),
        topics.ACTUATOR: res.v_a,
        topics.DIAGNOSTICS: np.hstack([res.diagnostics[r] for r in topics.DIAGNOSTIC_ROWS]),
    }


def _run_id(path):
    import yaml
    meta = yaml.safe_load(open(Path(path) / 'metadata.yaml'))['rosbag2_bagfile_information']
    return json.loads(meta['custom_data']['smartbeam_run.config_json'])['run_id']


def test_simulation_bag_with_rosbags_and_mcap_ros2(study):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader
    _, bags = study
    path, res = bags[('pd', 'impulse')]
    expected = _expected_rows(res)
    stamps = [sample_time_ns(k, RATE) for k in range(len(res.t))]
    layouts = {t: topics.layout(t, 2, 2, 2) for t in expected}

    with Reader(Path(path)) as reader:
        assert {c.topic: (c.msgtype, c.msgcount) for c in reader.connections} == {
            **{t: (topics.FLOAT_ARRAY, len(stamps)) for t in expected},
            topics.PARAMETER_CHANGES: (topics.STRING, 0)}   # a run without switches
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        assert all(q.reliability.name == 'RELIABLE' for q in qos.values())

    got = {t: [] for t in expected}
    with AnyReader([Path(path)]) as reader:
        for conn, stamp, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            got[conn.topic].append((stamp, [(d.label, d.size, d.stride) for d in msg.layout.dim],
                                    np.asarray(msg.data)))
    run = _run_id(path)
    for topic, rows in expected.items():
        assert [g[0] for g in got[topic]] == stamps
        # The data layout, then the sample tag k of message k (size 1, stride 1: no elements).
        assert all(g[1] == layouts[topic] + [(f'k={k} run={run}', 1, 1)]
                   for k, g in enumerate(got[topic]))
        np.testing.assert_array_equal(np.array([g[2] for g in got[topic]]), rows)

    with open(Path(path) / f'{Path(path).name}_0.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = {t: [] for t in expected}
        for _, channel, message, msg in reader.iter_decoded_messages():
            assert message.log_time == message.publish_time
            decoded[channel.topic].append(list(msg.data))
    for topic, rows in expected.items():
        np.testing.assert_array_equal(np.array(decoded[topic]), rows)

    cfg = BagReader(path).metadata
    assert cfg['controller'] == 'pd' and cfg['mode'] == 'simulation' and cfg['sample_rate'] == RATE


def test_analysis_reproduces_metrics_and_writes_figures(study, tmp_path):
    _, bags = study
    out = tmp_path / 'report'
    result = analyze_bags([p for p, _ in bags.values()], out_dir=str(out))
    assert not result.fatal and result.exit_code == 0
    assert [p for p in result.problems if p.fatal] == []
    assert len(result.runs) == 6
    for run in result.runs:
        res = next(r for p, r in bags.values() if p == run.bag)
        assert run.time_base.startswith('sample index') and not run.truncated
        np.testing.assert_array_equal(run.t, res.t)  # t_k exactly as the simulation's
        want = compute_metrics(res.t, res.q, res.v_a, DESCRIBE[run.disturbance], 20.0)
        assert run.metrics == want
    names = sorted(os.listdir(out))
    assert names == sorted(['metrics.md', 'metrics.json', 'frequency_response.png', 'mode_shapes.png',
                            'closed_loop_response.png']
                           + [f'{fig}_{d}.png' for d in ('impulse', 'sine')
                              for fig in ('modal_displacement', 'actuator_voltage', 'deflection',
                                          'sensor_voltage', 'psd')])
    for name in names:
        if name.endswith('.png'):
            assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    doc = json.loads((out / 'metrics.json').read_text())
    assert {(r['controller'], r['disturbance']) for r in doc['runs']} == set(bags)
    assert set(doc['runs'][0]['metrics']) >= {'q_peak', 'q_rms', 'settling_time_s', 'v_peak', 'v_rms',
                                              'steady_state_amplitude', 'voltage_limit_fraction'}
    md = (out / 'metrics.md').read_text()
    assert md.count('| psmc_aac |') == 2 and 'settling (s)' in md


def test_analysis_of_a_simulate_run_matches_simulate(tmp_path):
    """`simulate --out` then `analyze` gives the numbers `simulate --json` prints."""
    from smartbeam_ros.experiment import simulate_config
    from smartbeam_ros.runconfig import build_run_config
    cfg = build_run_config(controller='pd', disturbance='impulse', duration=1.5)
    res, metrics = simulate_config(cfg)
    path = write_simulation_bag(res, str(tmp_path / 'sim'), cfg.to_dict('simulate'))
    result = analyze_bags([path])
    assert result.exit_code == 0 and len(result.runs) == 1
    run = result.runs[0]
    assert (run.controller, run.disturbance) == (cfg.controller, cfg.disturbance)
    assert run.metrics == metrics


def test_realtime_bag_uses_log_time_and_holds_the_last_command(tmp_path):
    """Real time: t from log time; v_a is the last command received by each plant sample."""
    from smartbeam_ros.msgs import make_array
    rng = np.random.default_rng(3)
    t0 = 1_790_000_000_000_000_000  # wall-clock epoch ns, as a real-time recorder logs
    q_ns = t0 + np.arange(300) * 1_000_000 + rng.integers(0, 200_000, 300)
    cfg = {'controller': 'pd', 'disturbance': 'impulse', 'mode': 'realtime', 'sample_rate': RATE}
    with BagWriter(str(tmp_path / 'rt'), metadata=cfg) as w:
        for t in (topics.MODAL_STATE, topics.ACTUATOR, topics.DISTURBANCE):
            w.add_topic(t, topics.FLOAT_ARRAY)
        for k, stamp in enumerate(q_ns):
            w.write_message(topics.MODAL_STATE, make_array([k, 0.0, 0.0, 0.0], topics.layout(
                topics.MODAL_STATE, 2)), int(stamp))
            w.write_message(topics.DISTURBANCE, make_array([1.0 if k < 100 else 0.0], [('h_N', 1, 1)]),
                            int(stamp))
            if k % 3 == 0:  # a command every third sample, 0.4 ms after it
                w.write_message(topics.ACTUATOR, make_array([float(k), -k], [('v', 2, 2)]),
                                int(stamp) + 400_000)
    result = analyze_bags([str(tmp_path / 'rt')])
    assert result.exit_code == 0
    run = result.runs[0]
    assert run.time_base == 'log time'
    np.testing.assert_allclose(run.t, (q_ns - q_ns[0]) * 1e-9)
    held = np.array([0.0] + [3 * ((k - 1) // 3) for k in range(1, 300)])  # none before the first
    np.testing.assert_array_equal(run.v_a[:, 0], held)
    # No disturbance description stored: its extent comes from /beam/disturbance.
    assert any('taking start 0 s' in p.message for p in result.problems)


def _cli(argv, capsys):
    from smartbeam_ros.cli import analyze as cli_analyze
    parser = argparse.ArgumentParser(prog='smartbeam')
    cli_analyze.register(parser.add_subparsers(dest='command'))
    args = parser.parse_args(['analyze', *argv])
    code = args.handler(args)
    out, err = capsys.readouterr()
    return code, out, err


def _damaged_bags(root: Path, good: str) -> dict:
    """A byte flipped inside a chunk, with and without the summary."""
    data = bytearray((Path(good) / f'{Path(good).name}_0.mcap').read_bytes())
    data[len(data) // 2] ^= 0xFF
    damaged = {'corrupted': root / 'corrupted.mcap', 'corrupted+cut': root / 'cut_corrupt.mcap'}
    damaged['corrupted'].write_bytes(bytes(data))
    damaged['corrupted+cut'].write_bytes(bytes(data[: len(data) * 3 // 4]))  # truncated too
    return damaged


def _bad_bags(root: Path, good: str) -> dict:
    """Paths of every kind of bad input, by what is wrong with them."""
    bad = {}
    bad['not a bag'] = root / 'notes.txt'
    bad['not a bag'].write_text('just text\n')
    with BagWriter(str(root / 'clock_only'), metadata={'mode': 'lockstep'}) as w:
        w.add_topic(topics.CLOCK, topics.CLOCK_TYPE)
        from rosgraph_msgs.msg import Clock
        w.write_message(topics.CLOCK, Clock(), 0)
    bad['no expected topics'] = root / 'clock_only'
    with BagWriter(str(root / 'empty')) as w:
        for t in (topics.MODAL_STATE, topics.ACTUATOR):
            w.add_topic(t, topics.FLOAT_ARRAY)
    bad['empty'] = root / 'empty'
    return bad


def test_cli_bad_inputs_one_line_each_exit_2(study, tmp_path, capsys):
    _, bags = study
    good = bags[('off', 'sine')][0]
    bad = _bad_bags(tmp_path, good)
    damaged = _damaged_bags(tmp_path, good)
    code, out, err = _cli([good, *map(str, bad.values()), *map(str, damaged.values()), '--json'],
                          capsys)
    assert code == 2
    assert 'Traceback' not in err and 'Traceback' not in out
    doc = json.loads(out)
    lines = err.strip().splitlines()
    for kind, path in bad.items():
        mine = [line for line in lines if str(path) in line and 'error:' in line]
        assert len(mine) == 1, (kind, lines)
    assert any('empty bag' in line for line in lines)
    assert any('not a smartbeam run' in line for line in lines)
    # A byte flipped inside a chunk used to make the bag unusable ('corrupted', an error);
    # now (docs/bags.md, Recovery) the other chunks are analysed, the skipped chunk is one
    # warning line, and the run is marked damaged (and incomplete: samples are missing).
    runs = {r['bag']: r for r in doc['runs']}
    assert set(runs) == {good, str(damaged['corrupted'])}  # the good bag is still analysed
    assert not runs[good]['damaged']
    run = runs[str(damaged['corrupted'])]
    assert run['damaged'] and not run['truncated'] and run['complete'] is False
    assert 0 < run['samples'] <= runs[good]['samples']
    for kind, path in damaged.items():
        mine = [line for line in lines if str(path) in line and 'skipped' in line]
        assert len(mine) == 1 and mine[0].startswith('smartbeam analyze: warning: '), (kind, lines)
        assert 'messages lost' in mine[0]
    # Cut as well, inside the index after the damaged chunk: no complete chunk is left.
    cut = [line for line in lines if str(damaged['corrupted+cut']) in line and 'error:' in line]
    assert len(cut) == 1 and 'empty bag' in cut[0], lines


def test_cli_table_and_outputs(study, tmp_path, capsys):
    _, bags = study
    paths = [bags[(c, 'impulse')][0] for c in GAIN]
    code, out, err = _cli([*paths, '--out', str(tmp_path / 'o')], capsys)
    assert code == 0 and err == ''
    assert out.splitlines()[0].startswith('| bag | controller | disturbance |')
    assert (tmp_path / 'o' / 'modal_displacement_impulse.png').exists()
    code, out, err = _cli([paths[0], '--out', str(tmp_path / 'p'), '--frf-x', '5'], capsys)
    assert code == 2 and 'frequency-response position' in err and len(err.splitlines()) == 1


def test_cli_process_never_prints_a_traceback(tmp_path):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    (tmp_path / 'x.mcap').write_bytes(b'\x89MCAP0\r\n' + b'\x00' * 40)
    proc = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'analyze',
                           str(tmp_path / 'missing'), str(tmp_path / 'x.mcap')],
                          capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 2
    assert 'Traceback' not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) >= 2


_CHILD = textwrap.dedent('''
    import sys
    sys.path.insert(0, sys.argv[2])
    from test_analysis import fake_result, run_config
    from smartbeam_ros.recordings import write_simulation_bag
    res = fake_result('pd', 'impulse', K=400000)  # far more than is written before the kill
    write_simulation_bag(res, sys.argv[1], run_config('pd', 'impulse'), chunk_duration=0.2)
''')


def test_sigkilled_simulation_bag_is_analysed_as_truncated(tmp_path, capsys):
    script = tmp_path / 'child.py'
    script.write_text(_CHILD)
    out = tmp_path / 'killed'
    mcap = out / 'killed_0.mcap'
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(Path(__file__).parent)])
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and proc.poll() is None:
            if mcap.exists() and mcap.stat().st_size > 400_000:  # a few 0.2 s chunks
                break
            time.sleep(0.01)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    code, text, err = _cli([str(out), '--json'], capsys)
    assert code == 0 and 'Traceback' not in err
    assert 'truncated' in err and all(str(out) in line for line in err.splitlines())
    run = json.loads(text)['runs'][0]
    assert run['truncated'] is True and run['controller'] == 'pd'
    n = run['samples']
    assert n >= 200 and n % 200 == 0  # whole 0.2 s chunks of 1 kHz samples
    res = fake_result('pd', 'impulse', K=n)
    # The bag stores the plant, so its settling window is the plant's (3 periods of its
    # slowest mode): the same samples with the same window, computed without the bag. (With
    # no window the two differed whenever the kill left a record ending within a window of
    # the last exceedance: 1 run in 4.)
    from smartbeam_ros.analysis import settling_window_of
    window = settling_window_of(run_config('pd', 'impulse'))
    assert window is not None
    want = compute_metrics(res.t, res.q, res.v_a, DESCRIBE['impulse'], None, settling_window=window)
    assert run['metrics'] == json.loads(json.dumps(want))


def test_an_analysis_takes_runs_analysed_before_instead_of_reading_their_bags_again(tmp_path, monkeypatch):
    """A study analyses each bag as its run ends, then all of them together: the joint analysis
    takes those (``loaded``) and reads only the bags it was not given, with the same result."""
    from smartbeam_ros import recordings
    from smartbeam_ros.experiment import run_in_process
    from smartbeam_ros.runconfig import build_run_config
    bags = []
    for controller in ('off', 'pd', 'psmc_aac'):
        bags.append(str(tmp_path / controller))
        run_in_process(build_run_config(controller, 'impulse', duration=0.3), bags[-1])
    fresh = analyze_bags(bags)
    alone = {b: analyze_bags([b]) for b in bags[:2]}
    read = []
    real = recordings.load_run

    def load_run(path, problems):
        read.append(path)
        return real(path, problems)
    monkeypatch.setattr(recordings, 'load_run', load_run)
    joint = analyze_bags(bags, loaded=alone)
    assert read == [bags[2]]
    assert [r.bag for r in joint.runs] == [r.bag for r in fresh.runs]
    assert joint.runs[0] is alone[bags[0]].runs[0]
    for a, b in zip(joint.runs, fresh.runs):
        assert json.dumps(a.metrics, sort_keys=True) == json.dumps(b.metrics, sort_keys=True)
    assert [p.message for p in joint.problems] == [p.message for p in fresh.problems]

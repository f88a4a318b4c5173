"""`smartbeam analyze` of a directory of runs (a study's output, any folder of bags) and of a
recording of a replay (no /beam/modal_state): sensor and actuator metrics only."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from smartbeam_ros import topics
from smartbeam_ros.bag import BagWriter
from smartbeam_ros.cli import main
from smartbeam_ros.msgs import make_array
from smartbeam_ros.recordings import analyze_bags


def cli(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope='module')
def study_dir(tmp_path_factory):
    """A real study output, in-process (six bags, the report, the figures)."""
    root = tmp_path_factory.mktemp('study')
    out = root / 'study'
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'study', '--study', 'paper',
                        '--out', str(out), '--in-process'], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return out


def test_analyze_a_study_directory_reads_every_run(study_dir, capsys, tmp_path):
    code, out, err = cli(['analyze', str(study_dir), '--json'], capsys)
    assert code == 0, err
    doc = json.loads(out)
    names = [os.path.basename(r['bag']) for r in doc['runs']]
    assert names == sorted(f'{c}_{d}' for c in ('off', 'pd', 'psmc_aac') for d in ('impulse', 'sine'))
    # the study's own numbers
    study = json.loads((study_dir / 'study.json').read_text())
    by_name = {os.path.basename(r['bag']): r for r in doc['runs']}
    for run in study['runs']:
        assert by_name[run['name']]['metrics']['q_rms'] == run['metrics']['q_rms']


def test_directories_of_bags_nested_hidden_and_empty(study_dir, tmp_path, capsys):
    root = tmp_path / 'runs'
    (root / 'b' / 'deeper').mkdir(parents=True)
    (root / '.smartbeam-staging-1').mkdir()
    shutil.copytree(study_dir / 'pd_sine', root / 'a_pd')
    shutil.copytree(study_dir / 'off_impulse', root / 'b' / 'deeper' / 'off')
    shutil.copytree(study_dir / 'psmc_aac_sine', root / '.smartbeam-staging-1' / 'psmc')  # hidden
    (root / 'notes.txt').write_text('not a bag\n')
    code, out, err = cli(['analyze', str(root), str(root / 'a_pd'), '--json'], capsys)
    assert code == 0, err
    assert [r['bag'] for r in json.loads(out)['runs']] == [str(root / 'a_pd'),
                                                           str(root / 'b' / 'deeper' / 'off')]
    (tmp_path / 'empty' / 'x').mkdir(parents=True)
    code, out, err = cli(['analyze', str(tmp_path / 'empty')], capsys)
    assert code == 2 and out == ''
    assert err.strip().splitlines() == [f'smartbeam analyze: error: {tmp_path / "empty"}: not a bag and '
                                        'holds no bag (no metadata.yaml or .mcap file in it or below it)']


# ------------------------------------------------------------------ a replay's recording
RATE = 1000.0


def replay_bag(path: str, tagged: bool = True, config: dict | None = None, k0: int = 0,
               n: int = 800) -> tuple[np.ndarray, np.ndarray]:
    """Sensor voltages (as a replay plays them) and the controller's answers, nothing else:
    v_s = [sin, cos] patterns, v_a = -3 v_s; tags k0 .. k0 + n - 1 of a run 'rabc'."""
    from rclpy.serialization import serialize_message
    from smartbeam_ros.simulation import sample_time_ns
    k = np.arange(n)
    vs = np.column_stack([0.2 * np.sin(2 * np.pi * 12.0 * k / RATE), 0.1 * np.cos(2 * np.pi * 49.0 * k / RATE)])
    va = -3.0 * vs
    with BagWriter(path, metadata=config) as w:
        w.add_topic(topics.SENSOR, topics.FLOAT_ARRAY)
        w.add_topic(topics.ACTUATOR, topics.FLOAT_ARRAY)
        for i in range(n):
            t = 10_000_000_000 + sample_time_ns(i, RATE) + (137_000 if not tagged else 0)
            for topic, row, label in ((topics.SENSOR, vs[i], 'sensor_voltage_V'),
                                      (topics.ACTUATOR, va[i], 'actuator_voltage_V')):
                dims = [(label, 2, 2)] + ([(topics.sample_label(k0 + i, 'rabc'), 1, 1)] if tagged else [])
                w.write(topic, serialize_message(make_array(row, dims)), t, t)
                t += 200_000   # the answer 0.2 ms after the sample
    return vs, va


@pytest.mark.parametrize('tagged', [True, False])
def test_a_replays_recording_has_sensor_and_actuator_metrics(tmp_path, tagged):
    path = str(tmp_path / 'replayed')
    vs, va = replay_bag(path, tagged, config={'mode': 'realtime', 'sample_rate': RATE} if tagged else None)
    result = analyze_bags([path], out_dir=str(tmp_path / 'out'))
    assert not result.fatal, [p.line() for p in result.problems]
    (run,) = result.runs
    assert run.q is None and run.v_s is not None
    m = run.metrics
    if not tagged:
        # log time: the command in force at each sensor sample is the one received at or
        # before it (the plant's hold), here the answer to the previous sample
        va = np.vstack([np.zeros((1, 2)), va[:-1]])
    np.testing.assert_allclose(m['v_s_peak'], np.abs(vs).max(axis=0), rtol=1e-15)
    np.testing.assert_allclose(m['v_s_rms'], np.sqrt((vs ** 2).mean(axis=0)), rtol=1e-14)
    np.testing.assert_allclose(m['v_peak'], np.abs(va).max(axis=0), rtol=1e-15)
    np.testing.assert_allclose(m['v_rms'], np.sqrt((va ** 2).mean(axis=0)), rtol=1e-14)
    assert 'q_peak' not in m and 'settling_time_s' not in m
    assert run.complete is None   # a replay: no plant account to check against
    assert any('no /beam/modal_state' in p.message and not p.fatal for p in result.problems)
    files = sorted(os.listdir(tmp_path / 'out'))
    assert 'actuator_voltage_none.png' in files and 'sensor_voltage_none.png' in files
    assert 'psd_none.png' in files and not any(f.startswith(('modal_', 'deflection_')) for f in files)
    md = (tmp_path / 'out' / 'metrics.md').read_text()
    assert 'v_s peak (V)' in md and '`v_s_rms`' in md
    doc = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert doc['runs'][0]['modal_state'] is False


def test_a_replays_recording_through_the_command(tmp_path, capsys):
    path = str(tmp_path / 'replayed')
    replay_bag(path)
    code, out, err = cli(['analyze', path], capsys)
    assert code == 0
    assert 'v_s peak (V)' in out.splitlines()[0]
    assert err.count('warning:') >= 1 and 'error' not in err


def test_neither_modal_state_nor_sensor_is_not_a_run(tmp_path, capsys):
    from rclpy.serialization import serialize_message
    path = str(tmp_path / 'only_actuator')
    with BagWriter(path) as w:
        w.add_topic(topics.ACTUATOR, topics.FLOAT_ARRAY)
        w.write(topics.ACTUATOR, serialize_message(make_array([1.0], [('actuator_voltage_V', 1, 1)])), 1, 1)
    code, out, err = cli(['analyze', path], capsys)
    assert code == 2
    assert f'no {topics.MODAL_STATE} or {topics.SENSOR} topic, so not a smartbeam run' in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize('args, words', [
    (['--points', '-0.1'], ['--points', '-0.1', 'allowed']),
    (['--points', 'nan'], ['--points', 'nan', 'allowed']),
])
def test_bad_points_are_one_line(tmp_path, capsys, args, words):
    path = str(tmp_path / 'replayed')
    replay_bag(path)
    code, out, err = cli(['analyze', path, *args], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err


def test_points_beyond_the_beam_are_refused_when_drawn(study_dir, tmp_path, capsys):
    code, out, err = cli(['analyze', str(study_dir / 'pd_sine'), '--out', str(tmp_path / 'o'),
                          '--points', '0.1', '0.5'], capsys)
    assert code == 2
    assert 'deflection point x = 0.5 m is invalid; allowed: 0 .. 0.3 m' in err

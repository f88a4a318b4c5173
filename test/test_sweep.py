"""`smartbeam sweep`: files, results, Dask, resume, bad input, a shipped sweep, the graph check."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from smartbeam_ros.params import ConfigError
from smartbeam_ros.sweep import load_sweep, run_sweep

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(REPO, 'config')


def smartbeam(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', *args], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO, **kw)


def write_sweep(tmp_path, name='t', **sweep):
    doc = {'sweep': {'base': {'disturbance': 'impulse_10n', 'duration': 0.5,
                              'params_files': ['beam.yaml', 'plant.yaml']},
                     'controllers': ['pd', 'psmc_aac'],
                     'axes': {'psmc.u': {'from': 0.1, 'to': 2.0, 'num': 3, 'scale': 'log'},
                              'disturbance.impulse.peak': [1.0, 10.0]}}}
    doc['sweep'].update(sweep)
    path = tmp_path / f'sweep_{name}.yaml'
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(path)


def results(out):
    with open(os.path.join(out, 'sweep.json'), encoding='utf-8') as f:
        return json.load(f)


def test_every_point_and_controller_gets_the_simulate_metrics(tmp_path):
    s = load_sweep(write_sweep(tmp_path))
    summary = run_sweep(s, str(tmp_path / 'out'), chunk_runs=5)
    assert summary['points'] == 6 and summary['runs'] == 12 and summary['computed_runs'] == 12
    assert summary['run_steps'] == 12 * 500 and summary['run_steps_per_s'] > 0
    on_disk = results(str(tmp_path / 'out'))
    assert on_disk['results'] == json.loads(json.dumps(summary['results']))
    from smartbeam_ros.experiment import simulate_config
    for entry, run in zip(summary['results'], s.runs):
        assert entry['controller'] == run.controller and entry['params'] == s.points[run.point]
        assert entry['metrics'] == simulate_config(run.config)[1]
    # the axis values reached the nodes that own them, as -p does
    run = s.runs[-1]
    assert run.config.controller_params['psmc.u'] == [2.0]
    assert run.config.disturbance_params['disturbance.impulse.peak'] == 10.0
    assert summary['comparison']['counts']['better'] + summary['comparison']['counts']['comparable'] \
        + summary['comparison']['counts']['worse'] == 6
    for name in ('report.md', 'results.csv', 'sweep.yaml', 'ratio_q_rms.png'):
        assert os.path.isfile(tmp_path / 'out' / name), name
    rows = (tmp_path / 'out' / 'results.csv').read_text().splitlines()
    assert len(rows) == 13 and rows[0].startswith('point,controller,status,psmc.u,disturbance.impulse.peak')


def test_a_local_cluster_gives_the_serial_results_whatever_the_partitioning(tmp_path):
    path = write_sweep(tmp_path, samples=14, seed=3,
                       axes={'psmc.u': {'from': 0.05, 'to': 3.0, 'num': 2, 'scale': 'log'},
                             'disturbance.impulse.peak': {'from': 0.5, 'to': 12.0, 'num': 2},
                             'sensor.noise_std': [0.0, 0.02]})
    s = load_sweep(path)
    serial = run_sweep(s, str(tmp_path / 'serial'), chunk_runs=9)
    dask = run_sweep(s, str(tmp_path / 'dask'), scheduler='local:2', chunk_runs=4)
    assert 'LocalCluster, 2 worker' in dask['execution']
    assert dask['results'] == serial['results']
    # noisy points got their own seed, recorded with the point
    seeds = [r['params'].get('sensor.noise_seed') for r in serial['results'] if r['params']['sensor.noise_std'] > 0]
    assert seeds and len(set(seeds)) == len(seeds) // 2   # one per point, shared by its controllers


def test_an_interrupted_sweep_resumes_computing_only_the_missing_runs(tmp_path):
    path = write_sweep(tmp_path, name='long', base={'disturbance': 'impulse_10n', 'duration': 3.0,
                                                    'params_files': ['beam.yaml', 'plant.yaml']},
                       axes={'psmc.u': {'from': 0.1, 'to': 2.0, 'num': 20, 'scale': 'log'}})
    out = tmp_path / 'out'
    proc = subprocess.Popen([sys.executable, '-m', 'smartbeam_ros.cli', 'sweep', path, '--out', str(out),
                             '--chunk-runs', '1'], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            # saved chunks, not the one being written (chunks finish out of order on a cluster)
            if os.path.isdir(out / 'chunks') and \
                    len([f for f in os.listdir(out / 'chunks') if f.endswith('.json')]) >= 3:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert '--resume' in err and not (out / 'report.md').exists()
    saved = [f for f in os.listdir(out / 'chunks') if f.endswith('.json')]
    assert 3 <= len(saved) < 40
    # a damaged chunk file is not trusted: its run is computed again, with a warning
    damaged = sorted(saved)[0]
    (out / 'chunks' / damaged).write_text('{"sweep_hash": "')
    p = smartbeam('sweep', path, '--out', str(out), '--resume', '--json')
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary['resumed_runs'] == len(saved) - 1
    assert summary['computed_runs'] == 40 - (len(saved) - 1)
    assert damaged in p.stderr and 'computed again' in p.stderr
    fresh = run_sweep(load_sweep(path), str(tmp_path / 'fresh'))
    assert summary['results'] == json.loads(json.dumps(fresh['results']))
    # resuming once more computes nothing; another sweep is refused, nothing touched
    again = smartbeam('sweep', path, '--out', str(out), '--resume', '--json')
    assert again.returncode == 0 and json.loads(again.stdout)['computed_runs'] == 0
    other = write_sweep(tmp_path, name='long', base={'disturbance': 'impulse_10n', 'duration': 3.0,
                                                     'params_files': ['beam.yaml', 'plant.yaml']},
                        axes={'psmc.u': [0.3]})
    p = smartbeam('sweep', other, '--out', str(out), '--resume')
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert 'another sweep' in p.stderr
    p = smartbeam('sweep', path, '--out', str(out))
    assert p.returncode == 2 and 'already exists' in p.stderr


def test_unstable_points_are_listed_and_not_run_unless_allowed(tmp_path):
    path = write_sweep(tmp_path, controllers=['pd'], axes={'pd.kd': [100.0, 2000.0]})
    s = load_sweep(path)
    summary = run_sweep(s, str(tmp_path / 'a'))
    status = [r['status'] for r in summary['results']]
    assert status == ['ok', 'unstable'] and summary['unstable_runs'] == 1
    assert 'spectral radius' in summary['results'][1]['error']
    assert 'unstable' in (tmp_path / 'a' / 'report.md').read_text()
    p = smartbeam('sweep', path, '--out', str(tmp_path / 'b'), '--allow-unstable', '--json')
    assert p.returncode == 0, p.stderr
    ran = json.loads(p.stdout)['results'][1]
    assert ran['status'] in ('ok', 'diverged') and ran['unstable']


@pytest.mark.parametrize('change, words', [
    ({'axes': {'psmc.uu': [1.0]}}, ['psmc.uu', 'unknown parameter']),
    ({'axes': {'psmc.u': []}}, ['psmc.u', 'empty']),
    ({'axes': {'psmc.u': [0.5, -1.0]}}, ['psmc.u', '-1.0', 'out of range']),
    ({'axes': {'plant_node:psmc.u': [0.5]}}, ['plant_node', 'psmc.u']),
    ({'axes': {'amplifier.voltage_limit': {'from': 0.0, 'to': 100.0, 'num': 3}}},
     ['amplifier.voltage_limit', '0.0']),
    ({'controllers': ['pd', 'lqr']}, ['lqr', 'unknown']),
    ({'typo': 1}, ['typo']),
    ({'samples': 0}, ['samples']),
])
def test_bad_sweep_files_are_one_line_exit_2(tmp_path, change, words):
    path = write_sweep(tmp_path, **change)
    p = smartbeam('sweep', path, '--out', str(tmp_path / 'out'))
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in p.stderr, p.stderr
    for w in words:
        assert w in lines[0], lines[0]
    assert not (tmp_path / 'out').exists()


@pytest.mark.parametrize('scheduler, word', [('tcp://127.0.0.1:9', 'cannot reach'),
                                             ('local:0', 'local:N'), ('bogus', 'tcp://')])
def test_a_scheduler_that_cannot_be_used_is_one_line_exit_2(tmp_path, scheduler, word):
    p = smartbeam('sweep', write_sweep(tmp_path), '--out', str(tmp_path / 'out'), '--scheduler', scheduler)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0] and 'Traceback' not in p.stderr, p.stderr
    assert not (tmp_path / 'out').exists()


def shrink(path, tmp_path):
    """A shipped sweep at reduced size: 3 values per range axis, 2 per list axis."""
    doc = yaml.safe_load(open(path, encoding='utf-8'))
    for name, spec in doc['sweep']['axes'].items():
        if isinstance(spec, dict):
            spec['num'] = 3
        else:
            doc['sweep']['axes'][name] = spec[:2]
    doc['sweep'].pop('samples', None)
    doc['sweep'].pop('seed', None)
    small = tmp_path / os.path.basename(path)
    small.write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(small), doc['sweep']


def test_a_shipped_sweep_runs_end_to_end_and_its_points_equal_smartbeam_simulate(tmp_path):
    small, spec = shrink(os.path.join(CONFIG, 'sweep_u_vs_amplitude.yaml'), tmp_path)
    p = smartbeam('sweep', small, '--out', str(tmp_path / 'out'), '--json')
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary['points'] == 9 and summary['runs'] == 18
    assert summary['comparison']['available'] and summary['comparison']['verdict']
    report = (tmp_path / 'out' / 'report.md').read_text()
    assert summary['comparison']['verdict'] in report and '![ratio_q_rms.png]' in report
    base = spec['base']
    for i in (1, 7, 16):   # points of both controllers, checked against the command itself
        r = summary['results'][i]
        args = ['simulate', '--json', '--duration', str(base['duration']), '--disturbance', base['disturbance']]
        for f in base['params_files'] + [f'controller_{r["controller"]}.yaml',
                                         f'disturbance_{base["disturbance"]}.yaml']:
            args += ['--params-file', os.path.join(CONFIG, f)]
        for k, v in {**(base.get('params') or {}), **r['params']}.items():
            args += ['-p', f'{k}:={json.dumps(v)}']
        q = smartbeam(*args)
        assert q.returncode == 0, q.stderr
        assert json.loads(q.stdout)['metrics'] == r['metrics']


def test_verify_reruns_points_through_the_graph_and_they_equal_the_sweep(tmp_path, ros_domain):
    path = write_sweep(tmp_path, base={'disturbance': 'impulse_10n', 'duration': 0.3,
                                       'params_files': ['beam.yaml', 'plant.yaml']},
                       axes={'psmc.u': [0.1, 1.0]})
    p = smartbeam('sweep', path, '--out', str(tmp_path / 'out'), '--verify', '1', '--domain-id',
                  str(ros_domain), '--json', timeout=400)
    assert p.returncode == 0, p.stderr[-3000:]
    v = json.loads(p.stdout)['verify']
    assert v['ok'] and len(v['runs']) == 2 and len(v['points']) == 1
    for run in v['runs']:
        assert run['max_abs_q_diff'] == 0.0 and run['samples'] == 300 and run['metrics_equal']
        assert os.path.isdir(run['bag'])
    assert 'Checked through the ROS 2 graph' in (tmp_path / 'out' / 'report.md').read_text()


def test_an_output_that_is_not_a_sweep_is_never_resumed_into(tmp_path):
    path = write_sweep(tmp_path)
    mine = tmp_path / 'mine'
    mine.mkdir()
    (mine / 'data.txt').write_text('user data')
    with pytest.raises(ConfigError, match='not marked'):
        run_sweep(load_sweep(path), str(mine), resume=True)
    assert os.listdir(mine) == ['data.txt']


def test_every_shipped_sweep_loads_and_names_its_file():
    from smartbeam_ros.sweep import available_sweeps
    names = available_sweeps()
    for required in ('u_vs_amplitude', 'voltage_limit_vs_amplitude', 'gain_error_vs_q'):
        assert required in names
    for name in names:
        s = load_sweep(name)
        assert s.name == name and s.path == os.path.join(CONFIG, f'sweep_{name}.yaml')
        assert set(s.controllers) == {'pd', 'psmc_aac'} and len(s.runs) == 2 * len(s.points) >= 100

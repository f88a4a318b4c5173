"""Presets in config/, study files, `smartbeam study` (in-process) and its bad-input handling."""
import glob
import json
import math
import os
import re

import pytest

from smartbeam_ros import locations, study as st
from smartbeam_ros.study import findings, report, runner
from smartbeam_ros.params import load_param_file, load_param_files

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(REPO, 'config')


def cfg(name):
    return os.path.join(CONFIG, name)


def close(a, b, rel=1e-12):
    if isinstance(a, list):
        return len(a) == len(b) and all(close(x, y, rel) for x, y in zip(a, b))
    return math.isclose(a, b, rel_tol=rel, abs_tol=0.0)


# ------------------------------------------------------------------ presets
# The paper's numbers, written here independently of the code (Table 1, Table 2, section 3).
PAPER_BEAM = {
    'beam.density': 8030.0, 'beam.youngs_modulus': 193e9, 'beam.length': 0.3,
    'beam.width': 0.03, 'beam.thickness': 0.5e-3, 'beam.damping_coefficients': [0.0068, 0.028],
    'beam.boundary_condition': 'simply_supported', 'beam.num_modes': 2,
    'piezo.youngs_modulus': 68e9, 'piezo.length': 0.075, 'piezo.width': 0.025,
    'piezo.thickness': 0.35e-3, 'piezo.centers': [0.3 * 0.3, 0.7 * 0.3],
    'load.distribution': 'linear', 'load.y0': 1.0,
}


def test_beam_preset_is_the_paper_beam_and_the_spec_defaults():
    from smartbeam_ros.model import MODEL_PARAMS
    every = load_param_file(cfg('beam.yaml'), ['some_node'])  # '/**' only
    assert every == load_param_file(cfg('beam.yaml'), None)
    for name, value in PAPER_BEAM.items():
        assert close(every[name], value) if not isinstance(value, str) else every[name] == value, name
    # Patch edges as Table 2 gives them: 0.3 l_b -/+ l_p/2 and 0.7 l_b -/+ l_p/2.
    c, lp = every['piezo.centers'], every['piezo.length']
    assert close([c[0] - lp / 2, c[0] + lp / 2, c[1] - lp / 2, c[1] + lp / 2],
                 [0.0525, 0.1275, 0.1725, 0.2475])
    # It carries the whole model and equals the spec defaults.
    assert set(every) == set(MODEL_PARAMS)
    for name, spec in MODEL_PARAMS.items():
        assert every[name] == spec.default, name


PAPER_CONTROLLERS = {
    'controller_off.yaml': {'controller_type': 'off'},
    'controller_pd.yaml': {'controller_type': 'pd', 'pd.kp': [400.0], 'pd.kd': [100.0]},
    'controller_psmc_aac.yaml': {'controller_type': 'psmc_aac', 'psmc.kchi': [400.0], 'psmc.kd': [100.0],
                                 'psmc.lambda': [20.0], 'psmc.u': [1.0], 'aac.q': [75.0],
                                 'aac.beta': 15, 'aac.enabled': True},
}

PAPER_DISTURBANCES = {
    'impulse': {'disturbance.type': 'impulse', 'disturbance.impulse.peak': 1.0,
                'disturbance.impulse.width': 1.0, 'disturbance.impulse.start': 0.0},
    'impulse_10n': {'disturbance.type': 'impulse', 'disturbance.impulse.peak': 10.0,
                    'disturbance.impulse.width': 2.0, 'disturbance.impulse.start': 0.0},
    'sine': {'disturbance.type': 'sine', 'disturbance.sine.amplitude': 0.5,
             'disturbance.sine.frequency': 20.0, 'disturbance.sine.start': 0.0,
             'disturbance.sine.phase': 0.0},
    'none': {'disturbance.type': 'none'},
}


@pytest.mark.parametrize('fname', sorted(PAPER_CONTROLLERS))
def test_controller_presets_have_the_paper_gains(fname):
    from smartbeam_ros.controllers import CONTROLLER_PARAMS
    got = load_param_file(cfg(fname), ['controller_node'])
    assert load_param_file(cfg(fname), ['plant_node']) == {}  # controller_node only
    for name, value in PAPER_CONTROLLERS[fname].items():
        assert got[name] == value, name
    for name, value in got.items():
        assert name in CONTROLLER_PARAMS, name
    # Kchi is the paper's Kp, the PSMC's Kd the PD's Kd.
    if fname == 'controller_psmc_aac.yaml':
        pd = load_param_file(cfg('controller_pd.yaml'), ['controller_node'])
        assert got['psmc.kchi'] == pd['pd.kp'] and got['psmc.kd'] == pd['pd.kd']


@pytest.mark.parametrize('name', sorted(PAPER_DISTURBANCES))
def test_disturbance_presets_equal_the_paper_and_disturbance_presets(name):
    from smartbeam_ros.runconfig import disturbance_presets
    got = load_param_file(cfg(f'disturbance_{name}.yaml'), ['disturbance_node'])
    assert got == PAPER_DISTURBANCES[name]
    assert disturbance_presets()[name] == PAPER_DISTURBANCES[name]
    # and build_run_config names the preset from the file alone
    from smartbeam_ros.runconfig import build_run_config
    assert build_run_config(param_files=[cfg(f'disturbance_{name}.yaml')]).disturbance == name


def test_plant_preset():
    plant = load_param_file(cfg('plant.yaml'), ['plant_node'])
    assert plant == {'sample_rate': 1000.0, 'mode': 'lockstep'}
    assert load_param_file(cfg('plant.yaml'), ['controller_node'])['sample_rate'] == 1000.0


def _typed_ok(spec, value):
    if spec.kind == 'double':
        return isinstance(value, float)
    if spec.kind == 'double_array':
        return isinstance(value, list) and value and all(isinstance(v, float) for v in value)
    if spec.kind == 'int':
        return isinstance(value, int) and not isinstance(value, bool)
    if spec.kind.endswith('_array'):
        return isinstance(value, list) and len(value) > 0
    return True


@pytest.mark.parametrize('path', sorted(p for p in glob.glob(os.path.join(CONFIG, '*.yaml'))
                                        if not os.path.basename(p).startswith(('study_', 'sweep_'))))
def test_every_parameter_file_is_valid_for_ros(path):
    """Known names, doubles written as doubles (rclpy refuses 1 for a double), no empty lists."""
    from smartbeam_ros.node_params import run_nodes
    from smartbeam_ros.runconfig import build_run_config
    specs = run_nodes()
    for node, table in specs.items():
        for name, value in load_param_files([path], [node]).items():
            if name in table:
                assert _typed_ok(table[name], value), f'{path}: {node}: {name} = {value!r}'
                table[name].validate(value)
    build_run_config(param_files=[cfg('beam.yaml'), path])


# ------------------------------------------------------------------ studies
def test_shipped_studies_load():
    names = st.available_studies()
    assert {'paper', 'model_mismatch', 'spillover'} <= set(names)
    for name in names:
        study = st.load_study(name)
        cfgs = st.build_configs(study)
        assert len(cfgs) == len(study.runs) >= 1
        for c in cfgs:
            assert c.mode == 'lockstep' and c.sample_rate == 1000.0


def test_paper_study_is_the_papers_matrix():
    study = st.load_study('paper')
    pairs = [(r.controller, r.disturbance) for r in study.runs]
    assert sorted(pairs) == sorted((c, d) for c in ('off', 'pd', 'psmc_aac') for d in ('impulse', 'sine'))
    cfgs = st.build_configs(study)
    for r, c in zip(study.runs, cfgs):
        assert c.controller == r.controller and c.disturbance == r.disturbance
        assert c.duration * c.sample_rate <= 3000  # keeps the graph study under 2 minutes
        assert c.plant['beam.num_modes'] == c.controller_params['beam.num_modes'] == 2
    assert [os.path.basename(f) for f in study.runs[1].param_files] == [
        'beam.yaml', 'plant.yaml', 'controller_pd.yaml', 'disturbance_impulse.yaml']


def test_mismatch_and_spillover_studies():
    mis = st.build_configs(st.load_study('model_mismatch'))[1]
    assert close(mis.controller_params['beam.youngs_modulus'], 1.1 * mis.plant['beam.youngs_modulus'])
    assert mis.plant['beam.youngs_modulus'] == 193e9
    spill = st.build_configs(st.load_study('spillover'))[1]
    assert spill.plant['beam.num_modes'] == 4 and spill.controller_params['beam.num_modes'] == 2


def test_config_dir_from_an_installed_package(tmp_path, monkeypatch):
    prefix = tmp_path / 'install'
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages').mkdir(parents=True)
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'smartbeam_ros').write_text('')
    share = prefix / 'share' / 'smartbeam_ros' / 'config'
    share.mkdir(parents=True)
    for f in glob.glob(os.path.join(CONFIG, '*.yaml')):
        (share / os.path.basename(f)).write_text(open(f).read())
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    assert locations.config_dir() == CONFIG  # a source checkout uses its own files
    monkeypatch.setattr(locations, 'repo_config_dir', lambda: None)
    assert os.path.samefile(locations.config_dir(), share)
    assert os.path.dirname(st.load_study('paper').runs[0].param_files[0]) == str(share)


# ------------------------------------------------------------------ running
TINY = """
study:
  name: tiny
  params_files: [beam.yaml, plant.yaml]
  mode: lockstep
  rate: 1000.0
  duration: 0.4
  claims: paper
  runs:
    - {controller: 'off', disturbance: sine}
    - {controller: pd, disturbance: sine}
    - {controller: psmc_aac, disturbance: sine}
    - {controller: pd, disturbance: impulse, duration: 0.3}
    - {controller: psmc_aac, disturbance: impulse, duration: 0.3, name: psmc_short}
"""


def smartbeam(args, capsys):
    from smartbeam_ros.cli import main
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope='module')
def tiny_study(tmp_path_factory):
    from smartbeam_ros.cli import main
    d = tmp_path_factory.mktemp('tiny')
    path = d / 'study_tiny.yaml'
    path.write_text(TINY)
    out = d / 'out'
    code = main(['study', '--study', str(path), '--out', str(out), '--in-process'])
    return code, str(out)


def _table(report):
    rows = {}
    lines = report.splitlines()
    start = next(i for i, l in enumerate(lines) if l.startswith('| run |'))
    head = [c.strip() for c in lines[start].strip('|').split('|')]
    for line in lines[start + 2:]:
        if not line.startswith('|'):
            break
        cells = [c.strip() for c in line.strip('|').split('|')]
        rows[cells[0]] = dict(zip(head, cells))
    return rows


def _nums(cell):
    return [None if c == '-' else float(c) for c in cell.split(' / ')]


def test_in_process_study_writes_bags_and_a_report_matching_the_bags(tiny_study):
    from smartbeam_ros.recordings import analyze_bags
    code, out = tiny_study
    assert code == 0
    names = ['off_sine', 'pd_sine', 'psmc_aac_sine', 'pd_impulse', 'psmc_short']
    for n in names:
        assert os.path.isfile(os.path.join(out, n, 'metadata.yaml')), n
    report = open(os.path.join(out, 'report.md'), encoding='utf-8').read()
    summary = json.load(open(os.path.join(out, 'study.json'), encoding='utf-8'))
    fresh = {os.path.basename(r.bag): r for r in analyze_bags([os.path.join(out, n) for n in names]).runs}
    table = _table(report)
    assert list(table) == names
    for n in names:
        m = fresh[n].metrics
        row = table[n]
        for key, col in (('q_peak', 'q_peak'), ('q_rms', 'q_rms'), ('v_peak', 'v_peak (V)'),
                         ('v_rms', 'v_rms (V)')):
            for got, want in zip(_nums(row[col]), m[key]):
                assert math.isclose(got, want, rel_tol=5e-4, abs_tol=1e-300), (n, key)
        col, key = (('settling (s)', 'settling_time_s') if 'impulse' in row['disturbance']
                    else ('steady-state amp.', 'steady_state_amplitude'))
        for got, want in zip(_nums(row[col]), m[key]):
            assert (got is None and want is None) or math.isclose(got, want, rel_tol=5e-4), (n, key)
        js = next(r for r in summary['runs'] if r['name'] == n)
        assert js['metrics']['q_rms'] == m['q_rms'] and js['metrics']['v_peak'] == m['v_peak']
        assert js['bag'] == n
    # figures from the analysis, embedded with relative links that exist
    links = re.findall(r'!\[[^\]]*\]\(([^)]+)\)', report)
    assert 'modal_displacement_sine.png' in links and 'actuator_voltage_impulse.png' in links
    assert 'frequency_response.png' in links and 'mode_shapes.png' in links
    for link in links:
        assert not os.path.isabs(link) and os.path.isfile(os.path.join(out, link)), link
    # parameters and verdict
    assert '`pd.kp` | [400]' in report and '`beam.youngs_modulus` | 1.93e+11' in report
    assert summary['verdict']['claim2']['results'][0]['disturbance'] == 'sine'
    assert summary['verdict']['claim2']['reproduced'] is True  # PSMC == PD while |f*| < U
    assert 'Claim 1' in report and 'Claim 2' in report
    assert not os.path.exists(os.path.join(out, st.FAILED))


def test_verdict_logic():
    def row(c, d, q_rms, ts=None, ss=None, kind='impulse'):
        info = {'kind': kind, 'end_time': 1.0 if kind == 'impulse' else None,
                'period': None if kind == 'impulse' else 0.05}
        return {'name': f'{c}_{d}', 'controller': c, 'disturbance': d, 'disturbance_kind': kind,
                'disturbance_info': info, 'sample_rate': 1000.0, 'n_modes_plant': 2,
                'n_modes_controller': 2, 'diagnostics': None,
                'metrics': {'q_rms': q_rms, 'q_peak': q_rms, 'v_rms': [1.0, 1.0],
                            'settling_time_s': ts or [None, None],
                            'steady_state_amplitude': ss or [None, None]}}
    v = st.evaluate_claims([row('pd', 'impulse', [1.0, 1.0], [0.1, 0.1]),
                            row('psmc_aac', 'impulse', [0.94, 0.9], [0.1, 0.101])])
    assert v['claim1']['reproduced'] is True
    assert v['claim1']['results'][0]['outcome'] == 'PSMC+AAC better'
    # 4 % lower is not better; within 10 % is comparable
    v = st.evaluate_claims([row('pd', 'impulse', [1.0, 1.0], [0.1, 0.1]),
                            row('psmc_aac', 'impulse', [0.96, 0.9], [0.1, 0.1])])
    assert v['claim1']['reproduced'] is False and v['claim1']['results'][0]['outcome'] == 'comparable'
    # lower q_rms but a longer settling time is not better
    v = st.evaluate_claims([row('pd', 'impulse', [1.0, 1.0], [0.1, 0.1]),
                            row('psmc_aac', 'impulse', [0.5, 0.5], [0.2, 0.1])])
    assert v['claim1']['reproduced'] is False
    assert v['claim1']['results'][0]['outcome'] == 'PSMC+AAC worse'
    v = st.evaluate_claims([row('pd', 's', [1.0, 1.0], ss=[1.0, 1.0], kind='sine'),
                            row('psmc_aac', 's', [1.09, 0.95], ss=[1.0, 0.92], kind='sine')])
    assert v['claim2']['reproduced'] is True and v['claim1']['reproduced'] is None
    v = st.evaluate_claims([row('pd', 's', [1.0, 1.0], ss=[1.0, 1.0], kind='sine'),
                            row('psmc_aac', 's', [0.8, 0.85], ss=[0.8, 0.8], kind='sine')])
    assert v['claim2']['reproduced'] is False and v['claim2']['results'][0]['outcome'] == 'PSMC+AAC better'


# ------------------------------------------------------------------ bad input
def _one_line_error(code, err):
    assert code == 2, err
    assert err.strip() and '\n' not in err.strip(), err
    assert 'Traceback' not in err


def test_unknown_study_lists_the_allowed(capsys, tmp_path):
    code, _, err = smartbeam(['study', '--study', 'nope', '--out', str(tmp_path / 'o'), '--in-process'],
                             capsys)
    _one_line_error(code, err)
    assert 'paper' in err and 'spillover' in err and 'model_mismatch' in err
    assert not os.path.exists(tmp_path / 'o')


def test_unknown_preset_lists_the_allowed(capsys, tmp_path):
    path = tmp_path / 'study_bad.yaml'
    path.write_text(TINY.replace("controller: pd, disturbance: sine", "controller: pid, disturbance: sine"))
    code, _, err = smartbeam(['study', '--study', str(path), '--out', str(tmp_path / 'o'), '--in-process'],
                             capsys)
    _one_line_error(code, err)
    assert "'pid'" in err and 'psmc_aac' in err
    path.write_text(TINY.replace("disturbance: impulse, duration: 0.3}", "disturbance: knock}"))
    code, _, err = smartbeam(['study', '--study', str(path), '--out', str(tmp_path / 'o'), '--in-process'],
                             capsys)
    _one_line_error(code, err)
    assert 'impulse_10n' in err
    assert not os.path.exists(tmp_path / 'o')


def test_existing_output_needs_overwrite_and_only_a_study_dir_is_replaced(capsys, tiny_study, tmp_path):
    code, out = tiny_study
    before = sorted(os.listdir(out))
    code, _, err = smartbeam(['study', '--study', 'paper', '--out', out, '--in-process'], capsys)
    _one_line_error(code, err)
    assert 'already exists' in err and '--overwrite' in err
    assert sorted(os.listdir(out)) == before  # untouched
    other = tmp_path / 'mine'
    other.mkdir()
    (other / 'thesis.tex').write_text('precious')
    code, _, err = smartbeam(['study', '--study', 'paper', '--out', str(other), '--overwrite',
                              '--in-process'], capsys)
    _one_line_error(code, err)
    assert (other / 'thesis.tex').read_text() == 'precious'
    assert not (other / 'report.md').exists()


def test_unwritable_output(capsys, tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    code, _, err = smartbeam(['study', '--out', str(blocker / 'sub' / 'out'), '--in-process'], capsys)
    _one_line_error(code, err)
    assert not os.path.exists(blocker / 'sub')


def test_failed_run_leaves_no_report(capsys, tmp_path, monkeypatch):
    path = tmp_path / 'study_tiny.yaml'
    path.write_text(TINY)
    calls = []

    def flaky(cfg, bag):
        calls.append(bag)
        if len(calls) == 2:
            raise RuntimeError('controller_node exited with 1: boom')
        return real(cfg, bag)
    real = runner._run_in_process
    monkeypatch.setattr(runner, '_run_in_process', flaky)
    out = tmp_path / 'out'
    code, _, err = smartbeam(['study', '--study', str(path), '--out', str(out), '--in-process'], capsys)
    assert code == 1
    assert 'pd_sine' in err and 'boom' in err
    assert not (out / 'report.md').exists() and not (out / 'study.json').exists()
    assert 'run 2/5 pd_sine failed' in (out / 'FAILED').read_text()
    assert len(calls) == 2  # the study stops at the failing run


# ------------------------------------------------------------------ through the ROS graph
GRAPH = """
study:
  name: tiny_graph
  params_files: [beam.yaml, plant.yaml]
  mode: lockstep
  rate: 1000.0
  duration: 0.25
  runs:
    - {controller: pd, disturbance: sine}
    - {controller: psmc_aac, disturbance: impulse}
"""


def test_graph_study_of_two_runs_equals_the_in_process_one(capsys, tmp_path, ros_domain):
    """Two lockstep runs through the four node processes give the in-process numbers."""
    path = tmp_path / 'study_tiny_graph.yaml'
    path.write_text(GRAPH)
    code, out, err = smartbeam(['study', '--study', str(path), '--out', str(tmp_path / 'graph'),
                                '--domain-id', str(ros_domain)], capsys)
    assert code == 0, err
    assert '[1/2] pd_sine' in err and '[2/2] psmc_aac_impulse' in err and '100%' in err
    code, _, err = smartbeam(['study', '--study', str(path), '--out', str(tmp_path / 'sim'),
                              '--in-process'], capsys)
    assert code == 0, err
    g = json.load(open(tmp_path / 'graph' / 'study.json'))
    s = json.load(open(tmp_path / 'sim' / 'study.json'))
    assert g['execution'] == 'graph' and s['execution'] == 'in_process'
    for a, b in zip(g['runs'], s['runs']):
        assert a['mode'] == 'lockstep' and a['samples'] == b['samples'] == 250
        for key in ('q_peak', 'q_rms', 'v_peak', 'v_rms'):
            assert close(a['metrics'][key], b['metrics'][key], rel=1e-9), (a['name'], key)
    assert (tmp_path / 'graph' / 'report.md').exists()


def _sim_rows(study_name, duration=0.3):
    """Rows as run_study builds them, from in-process simulations (no bags)."""
    from smartbeam_ros.experiment import simulate_config
    study = st.load_study(study_name)
    rows = []
    for spec, c in zip(study.runs, st.build_configs(study)):
        c.duration = duration
        _, metrics = simulate_config(c)
        rows.append({'name': spec.name, 'controller': c.controller, 'disturbance': spec.disturbance,
                     'disturbance_kind': c.build_disturbance().kind,
                     'disturbance_info': c.build_disturbance().describe(), 'sample_rate': c.sample_rate,
                     'n_modes_plant': c.plant['beam.num_modes'],
                     'n_modes_controller': c.controller_params['beam.num_modes'],
                     'metrics': metrics, 'diagnostics': None,
                     'stability': findings.stability(c.plant, c.controller_params, c.sample_rate),
                     '_plant_params': c.plant, '_controller_params': c.controller_params,
                     '_disturbance_params': c.disturbance_params})
    return rows


def test_mismatch_summary_says_what_the_stiffness_error_changes():
    rows = _sim_rows('model_mismatch')
    mis = st.model_mismatch(rows)
    assert list(mis['differences']) == ['beam.youngs_modulus']
    assert mis['loop_unchanged'] is True and mis['alpha_rel_diff'] < 1e-12 and mis['mu_rel_diff'] < 1e-12
    assert close(mis['frequency_ratio'], [math.sqrt(1.1)] * 2, rel=1e-9)
    assert 'use only alpha and mu' in report.mismatch_summary(mis)
    assert st.model_mismatch(_sim_rows('paper', 0.05)) is None and st.spillover(rows) is None


def test_spillover_summary():
    rows = _sim_rows('spillover')
    sp = st.spillover(rows)
    assert sp['plant_modes'] == 4 and sp['controller_modes'] == 2
    assert len(sp['uncontrolled_frequencies_hz']) == 2
    by = {e['disturbance']: e for e in sp['per_disturbance']}
    sine = by['sine']['ratios_to_open_loop']['pd']['q_rms']
    assert len(sine) == 2 and sine[0] > 1.0  # control spillover excites mode 3 under the sine
    assert by['sine']['stability']['pd']['stable'] is True
    assert 'mode 3' in report.spillover_summary(sp) and 'spectral radius' in report.spillover_summary(sp)
    # PSMC == PD in the linear region, on the 4-mode plant as well
    v = st.evaluate_claims(rows)
    assert v['claim2']['reproduced'] is True
    assert v['claim1']['results'][0]['outcome'] == 'comparable'


# ------------------------------------------------------------------ params, sweeps, events
SWEEP = """
study:
  name: kd_sweep
  params_files: [beam.yaml, plant.yaml]
  duration: 0.4
  params: {aac.q: [5.0]}
  sweep:
    pd.kd: [[50.0], [100.0]]
    disturbance.impulse.peak: {from: 1.0, to: 2.0, num: 2}
  runs:
    - {controller: pd, disturbance: impulse}
    - {controller: psmc_aac, disturbance: impulse, params: {psmc.u: [0.5]},
       events: [{at: 0.2, set: {controller_type: pd}}], name: switched}
"""


def test_a_sweep_repeats_every_run_per_point_and_the_report_says_what_differs(capsys, tmp_path):
    import numpy as np
    from smartbeam_ros.bag import BagReader
    from smartbeam_ros import topics
    path = tmp_path / 'study_kd.yaml'
    path.write_text(SWEEP)
    study = st.load_study(str(path))
    assert [r.name for r in study.runs] == [
        'pd_impulse_pd.kd-50_disturbance.impulse.peak-1', 'pd_impulse_pd.kd-50_disturbance.impulse.peak-2',
        'pd_impulse_pd.kd-100_disturbance.impulse.peak-1', 'pd_impulse_pd.kd-100_disturbance.impulse.peak-2',
        'switched_pd.kd-50_disturbance.impulse.peak-1', 'switched_pd.kd-50_disturbance.impulse.peak-2',
        'switched_pd.kd-100_disturbance.impulse.peak-1', 'switched_pd.kd-100_disturbance.impulse.peak-2']
    out = tmp_path / 'out'
    code, _, err = smartbeam(['study', '--study', str(path), '--out', str(out), '--in-process'], capsys)
    assert code == 0, err
    report = (out / 'report.md').read_text()
    summary = json.loads((out / 'study.json').read_text())
    # No claims asked for: no verdict, no paper.
    assert summary['verdict'] is None and 'Verdict' not in report and 'reproducing' not in report
    # A column per swept parameter, and the switches.
    header = next(line for line in report.splitlines() if line.startswith('| run |'))
    assert '`pd.kd`' in header and '`disturbance.impulse.peak`' in header and 'switches' in header
    assert '0.2 s controller_type=pd' in report and 'Between parameter switches' in report
    # Each bag ran with its point's values, the study's params and the run's own.
    for run in summary['runs']:
        cfg = BagReader(str(out / run['bag'])).metadata
        assert cfg['controller_params']['pd.kd'] == run['point']['pd.kd']
        assert cfg['disturbance_params']['disturbance.impulse.peak'] == run['point']['disturbance.impulse.peak']
        assert cfg['controller_params']['aac.q'] == [5.0]
        assert (cfg['controller_params']['psmc.u'] == [0.5]) == run['name'].startswith('switched')
        _, h = BagReader(str(out / run['bag'])).arrays(topics.DISTURBANCE)
        assert np.max(h) == run['point']['disturbance.impulse.peak']   # the pulse, at its height
    switched = [r for r in summary['runs'] if r['name'].startswith('switched')]
    assert all([(e['k'], e['name'], e['value']) for e in r['events']] == [(200, 'controller_type', 'pd')]
               for r in switched)
    # The legends say what differs: the four PD runs of one disturbance group differ in pd.kd.
    from smartbeam_ros.analysis import run_labels
    from smartbeam_ros.recordings import analyze_bags
    pd_runs = analyze_bags([str(out / r['bag']) for r in summary['runs'] if r['name'].startswith('pd_')]).runs
    labels = run_labels(pd_runs)
    assert len(set(labels)) == 4 and all(l.startswith('PD, ') and 'pd.kd=' in l for l in labels)


@pytest.mark.parametrize('body, words', [
    ('  sweep: {pd.kd: []}\n', ['pd.kd', 'empty']),
    ('  sweep: {pd.kd: {from: 1, to: 2}}\n', ['pd.kd', 'num']),
    ('  claims: yes_please\n', ['claims', 'paper']),
    ('  params: [1, 2]\n', ['params', 'mapping']),
    ('  params: {pd.kdd: [1.0]}\n', ['unknown parameter pd.kdd']),
    ('  sweep: {beam.lenght: [0.5]}\n', ['unknown parameter beam.lenght']),
])
def test_bad_params_sweeps_and_claims_are_one_line_errors(capsys, tmp_path, body, words):
    path = tmp_path / 'study_bad.yaml'
    path.write_text('study:\n  params_files: [beam.yaml, plant.yaml]\n' + body
                    + "  runs:\n    - {controller: pd, disturbance: impulse}\n")
    code, _, err = smartbeam(['study', '--study', str(path), '--out', str(tmp_path / 'o'), '--in-process'],
                             capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert all(w in err for w in words), err
    assert not (tmp_path / 'o').exists()


def test_an_event_a_run_cannot_take_fails_the_study_before_it_starts(capsys, tmp_path):
    path = tmp_path / 'study_ev.yaml'
    path.write_text('study:\n  params_files: [beam.yaml, plant.yaml]\n  duration: 1.0\n  runs:\n'
                    "    - {controller: pd, disturbance: impulse, events: [{at: 0.5, set: {beam.length: 0.4}}]}\n")
    code, _, err = smartbeam(['study', '--study', str(path), '--out', str(tmp_path / 'o'), '--in-process'],
                             capsys)
    assert code == 2 and 'beam.length is read-only' in err and 'run pd_impulse' in err, err


def test_study_params_and_sweep_keys_take_scalars_and_node_prefixes_as_p_does(tmp_path):
    # One resolution for -p, study params, study sweep keys and smartbeam sweep axes.
    from smartbeam_ros.runconfig import build_run_config
    path = tmp_path / 'study_p.yaml'
    path.write_text('study:\n  params_files: [beam.yaml, plant.yaml]\n  duration: 0.4\n'
                    '  params: {psmc.u: 0.5, controller_node:piezo.d31: -2.1e-10}\n'
                    '  sweep: {pd.kd: [50.0, 100.0]}\n'
                    '  runs:\n    - {controller: psmc_aac, disturbance: impulse}\n')
    study = st.load_study(str(path))
    cfgs = st.build_configs(study)
    assert len(cfgs) == 2
    for run, cfg, kd in zip(study.runs, cfgs, (50.0, 100.0)):
        same = build_run_config(sample_rate=study.rate, duration=0.4, mode=study.mode,
                                param_files=run.param_files,
                                overrides={'psmc.u': [0.5], 'pd.kd': [kd],
                                           'controller_node:piezo.d31': -2.1e-10})
        assert cfg.views == same.views
        assert cfg.controller_params['psmc.u'] == [0.5] and cfg.controller_params['pd.kd'] == [kd]
        assert cfg.controller_params['piezo.d31'] == -2.1e-10 != cfg.plant['piezo.d31']


def test_psmc_diagnostics_of_a_run_are_those_of_its_simulation(tmp_path):
    """The study's PSMC+AAC findings from a Run as the analysis loaded it (no second read of
    the bag) equal those from the bag read again and those of the in-process loop's own
    diagnostics and sensor voltages."""
    import numpy as np
    from smartbeam_ros import topics
    from smartbeam_ros.experiment import run_in_process, simulate_config
    from smartbeam_ros.recordings import load_run
    from smartbeam_ros.runconfig import build_run_config
    from smartbeam_ros.study.findings import psmc_diagnostics
    cfg = build_run_config('psmc_aac', 'impulse', duration=1.2)
    run_in_process(cfg, str(tmp_path / 'b'))
    run = load_run(str(tmp_path / 'b'), [])
    params = run.config['controller_params']
    loaded = psmc_diagnostics(run, params)
    run.diagnostics = None
    assert psmc_diagnostics(run, params) == loaded
    sim, _ = simulate_config(cfg)
    run.diagnostics = np.hstack([sim.diagnostics[name] for name in topics.DIAGNOSTIC_ROWS])
    run.v_s = sim.v_s
    assert psmc_diagnostics(run, params) == loaded
    assert loaded['samples'] == cfg.n_steps
    assert min(loaded['max_f_over_U']) > 0 and min(loaded['max_xi_hat']) > 0 and min(loaded['max_u']) > 0

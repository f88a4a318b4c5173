"""The figures a control engineer reads, against independent references.

- closed-loop response: a closed-loop matrix built here, in other coordinates
  (the error of the previous sample as the controller's state), evaluated with
  scipy.signal.dlti; and the steady state of the simulated loop under a sine;
- poles of `smartbeam model --controller`: eigenvalues of each mode's own
  3 x 3 loop built here, and the spectral radius the start-up check prints;
- deflection: the modal sum with the closed-form shapes of a simply supported
  beam; PSD: Parseval and the peak of a known sine;
- every figure: legends, resonance labels and switch-mark labels clear of the
  plotting areas and of each other (measured on the rendered figure).
"""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from scipy import linalg, signal as sps

from smartbeam_ros import plots, signals
from smartbeam_ros.model import BeamModel
from smartbeam_ros.runconfig import build_run_config


# ------------------------------------------------------------------ an independent loop
def independent_loop(plant: BeamModel, ctrl: BeamModel, kp, kd, T: float, fc: float = 0.0):
    """(A, B, C-row builder) of the sampled PD loop, written here from the loop semantics:
    state [q; qdot; e(k-1)] (plus the filtered velocity d(k-1) with a filter), e = -alpha_c^+ v_s,
    u = Kp e + Kd d, d = a d(k-1) + (1 - a)(e - e(k-1))/T, v_a = mu_c^+ u, ZOH by expm."""
    N, Nc, Na = plant.n_modes, ctrl.n_modes, plant.n_actuators
    Ac = np.zeros((2 * N, 2 * N))
    Ac[:N, N:] = np.eye(N)
    Ac[N:, :N] = -np.diag(plant.k / plant.m)
    Ac[N:, N:] = -np.diag(plant.c / plant.m)
    Bc = np.zeros((2 * N, Na + 1))
    Bc[N:, :Na] = plant.mu / plant.m[:, None]
    Bc[N:, Na] = plant.load_vector / plant.m
    n, m = 2 * N, Na + 1
    E = linalg.expm(np.block([[Ac, Bc], [np.zeros((m, n + m))]]) * T)
    Ad, Bd = E[:n, :n], E[:n, n:]
    P = np.linalg.pinv(ctrl.alpha) @ plant.alpha          # q_hat = P q
    G = np.linalg.pinv(ctrl.mu)
    Kp, Kd = np.diag(np.broadcast_to(kp, Nc)), np.diag(np.broadcast_to(kd, Nc))
    a = math.exp(-2 * math.pi * fc * T) if fc > 0 else 0.0
    Ex = np.hstack([-P, np.zeros((Nc, N))])                # e(k) = Ex x(k)
    if a == 0.0:
        # u = (Kp + Kd/T) e - (Kd/T) e_prev
        Ux, Ue = (Kp + Kd / T) @ Ex, -Kd / T
        A = np.block([[Ad + Bd[:, :Na] @ G @ Ux, Bd[:, :Na] @ G @ Ue], [Ex, np.zeros((Nc, Nc))]])
    else:
        # d = a d_prev + (1-a)/T (e - e_prev); u = Kp e + Kd d
        Dx, De, Dd = (1 - a) / T * Ex, -(1 - a) / T * np.eye(Nc), a * np.eye(Nc)
        Ux, Ue, Ud = Kp @ Ex + Kd @ Dx, Kd @ De, Kd @ Dd
        BG = Bd[:, :Na] @ G
        A = np.block([[Ad + BG @ Ux, BG @ Ue, BG @ Ud],
                      [Ex, np.zeros((Nc, Nc)), np.zeros((Nc, Nc))],
                      [Dx, De, Dd]])
    B = np.vstack([Bd[:, Na:], np.zeros((A.shape[0] - n, 1))])

    def C(x):
        row = np.zeros((1, A.shape[0]))
        row[0, :N] = plant.mode_shape(x)[:, 0]
        return row
    return A, B, C


CASES = {
    'paper_1kHz': ({}, 1000.0, 0.0),
    'filtered_200Hz': ({}, 200.0, 40.0),
    'spillover_4_modes': ({'beam.num_modes': 4}, 1000.0, 0.0),
}


@pytest.mark.parametrize('case', sorted(CASES))
def test_closed_loop_response_equals_an_independent_dlti(case):
    plant_changes, rate, fc = CASES[case]
    plant, ctrl = BeamModel(plant_changes), BeamModel({})
    params = {'controller_type': 'pd', 'pd.kp': [400.0, 300.0], 'pd.kd': [60.0, 40.0],
              'measurement.velocity_filter_hz': fc}
    x = 0.11
    f = np.geomspace(0.5, 0.99 * rate / 2, 700)
    H, loop = signals.closed_loop_response(plant, ctrl, params, rate, x, f)
    A, B, C = independent_loop(plant, ctrl, np.array([400.0, 300.0]), np.array([60.0, 40.0]), 1 / rate, fc)
    sys_ = sps.dlti(A, B, C(x), np.zeros((1, 1)), dt=1 / rate)
    _, want = sys_.freqresp(w=2 * np.pi * f / rate)
    # dlti evaluates through a transfer function (SS -> TF): ~1e-7 relative near cancellations.
    np.testing.assert_allclose(H, want, rtol=1e-6, atol=1e-12 * np.abs(want).max())
    # The resolvent of this test's own matrices (other coordinates) agrees to rounding.
    z = np.exp(2j * np.pi * f / rate)
    direct = np.array([(C(x) @ np.linalg.solve(zk * np.eye(len(A)) - A, B))[0, 0] for zk in z])
    np.testing.assert_allclose(H, direct, rtol=1e-9, atol=1e-15 * np.abs(direct).max())
    assert loop.spectral_radius == pytest.approx(np.abs(np.linalg.eigvals(A)).max(), rel=1e-10)


@pytest.mark.parametrize('controller', ['pd', 'psmc_aac'])
def test_closed_loop_response_is_the_steady_state_of_the_simulated_loop(controller):
    """A 20 Hz sine through the real loop (simulation.simulate, the graph's semantics): the
    deflection's steady state is |H| A sin(w t + arg H), to rounding. PSMC stays in its linear
    region (|f*| <= U) here, and without the compensator it is exactly the linear law."""
    from smartbeam_ros.experiment import simulate_config
    f0, amp, x = 20.0, 0.5, 0.15
    cfg = build_run_config(controller=controller, disturbance='sine', duration=3.0,
                           overrides={'aac.enabled': False})
    sim, _ = simulate_config(cfg)
    plant = cfg.build_plant()
    H, _ = signals.closed_loop_response(plant, cfg.build_controller().model, cfg.controller_params,
                                        cfg.sample_rate, x, [f0])
    w = signals.deflection(plant, sim.q, [x])[:, 0]
    t = sim.t
    last = t >= 2.0
    basis = np.column_stack([np.sin(2 * np.pi * f0 * t[last]), np.cos(2 * np.pi * f0 * t[last])])
    (a, b), *_ = np.linalg.lstsq(basis, w[last], rcond=None)
    assert math.hypot(a, b) == pytest.approx(amp * abs(H[0]), rel=1e-7)
    assert math.atan2(b, a) == pytest.approx(np.angle(H[0]), abs=1e-7)
    if controller == 'psmc_aac':
        assert np.abs(sim.diagnostics['saturated']).max() == 0.0   # the linear region held


# ------------------------------------------------------------------ poles: smartbeam model --controller
def smartbeam_json(*args):
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', *args], capture_output=True,
                       text=True, timeout=120)
    return p


def test_model_controller_poles_are_each_modes_own_loop():
    """The paper's beam: collocated pairs and the controller's own model make the loop decouple
    into one 3 x 3 loop per mode (q_i, qdot_i, e_i(k-1)); the poles listed under mode i must be
    that loop's eigenvalues, and f, zeta those of s = ln(z)/T."""
    p = smartbeam_json('model', '--controller', 'pd', '-p', 'pd.kd:=[80.0, 50.0]', '--json')
    assert p.returncode == 0, p.stderr
    cl = json.loads(p.stdout)['closed_loop']
    model, T = BeamModel({}), 1e-3
    Kp, Kd = 400.0, [80.0, 50.0]
    rows = []
    for i in range(2):
        # decoupled: mu^+ and alpha^+ of the square collocated matrices invert exactly
        wi, ci = model.omega[i], model.c[i] / model.m[i]
        Ac = np.array([[0, 1], [-wi ** 2, -ci]])
        E = linalg.expm(np.block([[Ac, np.array([[0], [1.0]])], [np.zeros((1, 3))]]) * T)
        Ad, bd = E[:2, :2], E[:2, 2:]
        # u_i = (Kp + Kd/T) e_i - Kd/T e_i(k-1), e_i = -q_i: modal force per unit mass
        A = np.block([[Ad - bd @ np.array([[Kp + Kd[i] / T, 0.0]]), -bd * Kd[i] / T],
                      [np.array([[-1.0, 0.0, 0.0]])]])
        z = np.linalg.eigvals(A)
        rows.append(sorted(z, key=lambda v: (v.real, v.imag)))
        listed = [complex(q['z_re'], q['z_im']) for q in cl['poles'] if q['mode'] == i + 1]
        full = listed + [v.conjugate() for v in listed if abs(v.imag) > 0]
        np.testing.assert_allclose(sorted(full, key=lambda v: (v.real, v.imag)), rows[-1], atol=1e-9)
        for q in cl['poles']:
            if q['mode'] == i + 1:
                s = np.log(complex(q['z_re'], q['z_im'])) / T
                assert q['f_hz'] == pytest.approx(abs(s) / (2 * np.pi), rel=1e-9)
                assert q['zeta'] == pytest.approx(-s.real / abs(s), rel=1e-9)
    assert cl['spectral_radius'] == pytest.approx(max(abs(v) for r in rows for v in r), rel=1e-9)
    assert cl['stable'] is True and cl['sample_rate'] == 1000.0


def test_model_controller_agrees_with_the_stability_check_of_a_run():
    """Kd = 100 at 100 Hz: the tuning help and the refusal of `smartbeam simulate` (the guard's
    code) give the same spectral radius."""
    p = smartbeam_json('model', '--controller', 'psmc_aac', '--rate', '100')
    assert p.returncode == 0, p.stderr
    m = re.search(r'spectral radius ([0-9.]+): UNSTABLE', p.stdout)
    assert m, p.stdout
    q = smartbeam_json('simulate', '--controller', 'psmc_aac', '--disturbance', 'impulse', '--rate', '100')
    assert q.returncode == 2
    guard = re.search(r'spectral radius ([0-9.]+) >= 1', q.stderr)
    assert guard and float(m.group(1)) == pytest.approx(float(guard.group(1)), abs=6e-4)
    assert 'PSMC+AAC in its linear region' in p.stdout and 'Kchi' in p.stdout
    for word in ('mode', 'open-loop f [Hz]', 'pole z', '|z|', 'zeta'):
        assert word in p.stdout


@pytest.mark.parametrize('args, words', [
    (['--controller', 'pd', '--rate', '0'], ['--rate', '0', 'allowed']),
    (['--controller', 'pd', '-p', 'pd.kp:=[-1.0]'], ['pd.kp', '-1.0', 'allowed']),
    (['--controller', 'pd', '-p', 'no_such:=1'], ['no_such', 'unknown']),
    (['--controller', 'bang_bang'], ['--controller', 'bang_bang']),
])
def test_model_controller_bad_input_is_one_line(args, words):
    p = smartbeam_json('model', *args)
    assert p.returncode == 2 and p.stdout == '' and 'Traceback' not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    for w in words:
        assert w in p.stderr, (w, p.stderr)


# ------------------------------------------------------------------ deflection, PSD
def test_deflection_is_the_modal_sum_of_the_closed_form_shapes():
    model = BeamModel({'beam.num_modes': 3})
    L, rhoA = 0.3, 8030.0 * 0.03 * 0.5e-3
    rng = np.random.default_rng(7)
    q = rng.normal(size=(50, 3)) * 1e-4
    xs = [0.0, 0.04, 0.15, 0.2999]
    want = np.array([[sum(math.sqrt(2 / (rhoA * L)) * math.sin((i + 1) * math.pi * x / L) * qk[i]
                          for i in range(3)) for x in xs] for qk in q])
    np.testing.assert_allclose(signals.deflection(model, q, xs), want, rtol=1e-12, atol=1e-18)
    assert signals.default_points(BeamModel({})) == [0.09, 0.15, 0.21]
    with pytest.raises(ValueError, match='0.31'):
        signals.check_points([0.1, 0.31], L)


def test_deflection_of_a_recorded_run(tmp_path):
    """Through a bag: the series the deflection figure draws equals the modal sum."""
    from smartbeam_ros.experiment import run_in_process
    from smartbeam_ros.figures import Models, run_series
    from smartbeam_ros.recordings import load_run
    cfg = build_run_config(controller='pd', disturbance='impulse', duration=0.5)
    run_in_process(cfg, str(tmp_path / 'b'))
    run = load_run(str(tmp_path / 'b'), [])
    s = run_series(run, 'PD', Models().plant(run), [0.09, 0.15])
    L, rhoA = 0.3, 8030.0 * 0.03 * 0.5e-3
    want = np.column_stack([sum(math.sqrt(2 / (rhoA * L)) * math.sin((i + 1) * math.pi * x / L) * run.q[:, i]
                                for i in range(2)) for x in (0.09, 0.15)])
    np.testing.assert_allclose(s['w'], want, rtol=1e-12, atol=1e-18)
    assert np.abs(s['w']).max() > 1e-4   # hundreds of um under 1 N


def test_psd_of_a_sine_keeps_its_power_and_its_frequency():
    rate, f0, amp = 1000.0, 37.0, 2.0
    t = np.arange(4000) / rate
    f, P = signals.psd(t, amp * np.sin(2 * np.pi * f0 * t), rate)
    df = f[1] - f[0]
    assert P[:, 0].sum() * df == pytest.approx(amp ** 2 / 2, rel=0.02)    # Parseval: variance
    assert f[np.argmax(P[:, 0])] == pytest.approx(f0, abs=df)
    # log time (jittered) is interpolated onto the nominal grid first
    tj = t + np.random.default_rng(1).uniform(-1e-5, 1e-5, len(t))
    fj, Pj = signals.psd(tj, amp * np.sin(2 * np.pi * f0 * tj), rate)
    assert fj[np.argmax(Pj[:, 0])] == pytest.approx(f0, abs=df)


# ------------------------------------------------------------------ figures: labels clear of curves
@pytest.fixture
def captured(monkeypatch):
    figs = []
    real = plots._save

    def save(fig, path):
        figs.append((path, fig))
        return real(fig, path)
    monkeypatch.setattr(plots, '_save', save)
    return figs


def _boxes(fig):
    """(plotting areas, {kind: [(text, bbox)]}) of a rendered figure."""
    fig.draw_without_rendering()
    r = fig.canvas.get_renderer()
    areas = [ax.get_window_extent(r) for ax in fig.axes if ax.get_visible() and ax.axison
             and type(ax).__name__ != 'SecondaryAxis']
    found = {'legend': [], 'annotation': [], 'title': [], 'resonance': []}
    for leg in fig.legends:
        found['legend'].append(('legend', leg.get_window_extent(r)))
    if fig._suptitle is not None:
        found['title'].append((fig._suptitle.get_text(), fig._suptitle.get_window_extent(r)))
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        for sec in ax.child_axes:   # the resonance axis on top (a SecondaryAxis)
            for lab in sec.get_xticklabels():
                if lab.get_text() and lab.get_visible():
                    found['resonance'].append((lab.get_text(), lab.get_window_extent(r)))
        for t in (ax.title, ax._left_title, ax._right_title):
            if t.get_text():
                found['title'].append((t.get_text(), t.get_window_extent(r)))
        for child in ax.texts:
            if child.get_text():
                found['annotation'].append((child.get_text(), child.get_window_extent(r)))
    return areas, found


def _overlap(a, b, tol=0.5) -> bool:
    return (min(a.x1, b.x1) - max(a.x0, b.x0) > tol) and (min(a.y1, b.y1) - max(a.y0, b.y0) > tol)


def assert_labels_clear(fig, name):
    areas, found = _boxes(fig)
    for kind in ('legend', 'annotation', 'resonance'):
        for text, box in found[kind]:
            for area in areas:
                assert not _overlap(box, area), f'{name}: {kind} {text!r} lies on a plotting area'
    labels = [(k, t, b) for k, items in found.items() for t, b in items]
    for i, (k1, t1, b1) in enumerate(labels):
        for k2, t2, b2 in labels[i + 1:]:
            assert not _overlap(b1, b2), f'{name}: {k1} {t1!r} overlaps {k2} {t2!r}'


def _runs_with_events(tmp_path):
    from smartbeam_ros.experiment import run_in_process
    from smartbeam_ros.recordings import load_run
    runs = []
    for c in ('off', 'pd', 'psmc_aac'):
        cfg = build_run_config(controller=c, disturbance='impulse', duration=1.5)
        run_in_process(cfg, str(tmp_path / c))
        runs.append(load_run(str(tmp_path / c), []))
    # A switch and two gain changes, close together, as the lead's events carry them.
    runs[1].events = [{'t': 0.02, 'k': 20, 'node': 'controller_node', 'name': 'controller_type',
                       'value': 'psmc_aac'},
                      {'t': 0.05, 'k': 50, 'node': 'controller_node', 'name': 'psmc.kd', 'value': [50.0]},
                      {'t': 1.2, 'k': 1200, 'node': 'controller_node', 'name': 'pd.kp', 'value': [300.0]}]
    return runs


def test_every_figure_keeps_its_labels_clear_and_marks_the_switches(tmp_path, captured):
    from smartbeam_ros.analysis import labels_by_disturbance
    from smartbeam_ros.figures import write_analysis_figures
    runs = _runs_with_events(tmp_path)
    problems = []
    out = tmp_path / 'fig'
    out.mkdir()
    paths = write_analysis_figures(runs, labels_by_disturbance(runs), str(out), None, None,
                                   problems.append, problems.append)
    assert problems == []
    names = sorted(p.rsplit('/', 1)[1] for p in paths)
    assert names == sorted(['modal_displacement_impulse.png', 'actuator_voltage_impulse.png',
                            'sensor_voltage_impulse.png', 'deflection_impulse.png', 'psd_impulse.png',
                            'frequency_response.png', 'closed_loop_response.png', 'mode_shapes.png'])
    time_plots = {'modal_displacement_impulse.png', 'actuator_voltage_impulse.png',
                  'sensor_voltage_impulse.png', 'deflection_impulse.png'}
    for path, fig in captured:
        name = path.rsplit('/', 1)[1]
        assert_labels_clear(fig, name)
        if name in time_plots:
            _, found = _boxes(fig)
            texts = [t for t, _ in found['annotation']]
            # each column's top axes carries the three labels; every axes the three lines
            columns = 2 if name.startswith('deflection') else 1
            for label in ('controller_type=psmc_aac', 'psmc.kd=[50]', 'pd.kp=[300]'):
                assert texts.count(label) == columns, (name, texts)
            for ax in fig.axes:
                if ax.get_visible():
                    xs = sorted(round(float(line.get_xdata()[0]), 9) for line in ax.lines
                                if line.get_linestyle() == ':')
                    assert xs == [0.02, 0.05, 1.2], (name, xs)
    fr = next(fig for p, fig in captured if p.endswith('/frequency_response.png'))
    _, found = _boxes(fr)
    assert [t for t, _ in found['resonance']] == ['f1', 'f2']
    cl = next(fig for p, fig in captured if p.endswith('/closed_loop_response.png'))
    legend_text = ' '.join(t.get_text() for t in cl.legends[0].get_texts()) + cl.legends[0].get_title().get_text()
    assert 'linear region' in legend_text and 'open loop' in legend_text and 'PD: Kp 400' in legend_text


def test_no_switch_marks_without_events(tmp_path, captured):
    from smartbeam_ros.figures import write_analysis_figures
    runs = _runs_with_events(tmp_path)
    for r in runs:
        r.events = []
    out = tmp_path / 'fig'
    out.mkdir()
    write_analysis_figures(runs, {id(r): r.controller for r in runs}, str(out), None, None,
                           print, print)
    for path, fig in captured:
        assert not any(ax.texts for ax in fig.axes), path


def test_a_shorter_beam_than_the_points_gets_no_deflection(tmp_path, captured):
    """Runs of two beams in one analysis: the points come from the first run's beam; a run whose
    beam is shorter than a point is left out of the deflection figure with one warning."""
    from smartbeam_ros.figures import write_analysis_figures
    runs = _runs_with_events(tmp_path)[:2]
    for r in runs:
        r.events = []
    runs[1].config = json.loads(json.dumps(runs[1].config))
    runs[1].config['plant'].update({'beam.length': 0.2, 'piezo.centers': [0.06, 0.14]})
    problems = []
    out = tmp_path / 'fig'
    out.mkdir()
    write_analysis_figures(runs, {id(runs[0]): 'off', id(runs[1]): 'short'}, str(out), None, None,
                           problems.append, problems.append)
    assert problems == [f'{runs[1].bag}: its beam is 0.2 m long, shorter than the deflection '
                        'points (0.21 m); no deflection drawn']
    fig = next(fig for p, fig in captured if p.endswith('/deflection_impulse.png'))
    labels = {line.get_label() for ax in fig.axes for line in ax.lines}
    assert 'off' in labels and 'short' not in labels


def test_a_switched_run_has_a_closed_loop_per_stretch(tmp_path, captured):
    """A PD run switched to PSMC+AAC with new gains: one sampled loop per stretch between its
    switches, each the loop of the law and gains then (the loop of a run that starts with
    them), labelled with the switch time."""
    from smartbeam_ros.experiment import run_in_process
    from smartbeam_ros.figures import Models, closed_loop_figure
    from smartbeam_ros.recordings import load_run
    run_in_process(build_run_config(controller='pd', disturbance='impulse', duration=0.3), str(tmp_path / 'pd'))
    run = load_run(str(tmp_path / 'pd'), [])
    run.events = [{'t': 0.1, 'k': 100, 'node': 'controller_node', 'name': 'controller_type', 'value': 'psmc_aac'},
                  {'t': 0.1, 'k': 100, 'node': 'controller_node', 'name': 'psmc.kd', 'value': [50.0, 50.0]},
                  {'t': 0.2, 'k': 200, 'node': 'disturbance_node', 'name': 'disturbance.impulse.peak',
                   'value': 2.0}]
    problems = []
    models = Models()
    plant = models.plant(run)
    closed_loop_figure(plant, 0.09, [run], models, str(tmp_path / 'cl.png'), problems.append)
    assert problems == []
    (_, fig), = captured
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    loops = [lab for lab in labels if 'sampled at' in lab]
    assert len(loops) == 2 and loops[0].startswith('PD: Kp 400') and 'after' not in loops[0]
    assert loops[1].startswith('PSMC+AAC: Kchi 400, Kd 50') and loops[1].endswith('after the switch at 0.1 s')
    # the second curve is the loop of a run that starts with those gains
    cfg = build_run_config(controller='psmc_aac', disturbance='impulse', overrides={'psmc.kd': [50.0, 50.0]})
    mag_line = next(line for line in fig.axes[0].lines if line.get_label() == loops[1])
    f = np.asarray(mag_line.get_xdata())
    want, _ = signals.closed_loop_response(plant, cfg.build_controller().model, cfg.controller_params,
                                           1000.0, 0.09, f)
    np.testing.assert_allclose(mag_line.get_ydata(), np.abs(want), rtol=1e-12)


def test_figures_drawn_by_worker_processes_are_the_figures_drawn_here(tmp_path):
    """figures.Drawings with two worker processes (as the smartbeam command draws them): the
    same files, byte for byte, in the same order as drawn one after another in this process."""
    import os
    from smartbeam_ros.analysis import labels_by_disturbance
    from smartbeam_ros.figures import write_analysis_figures
    runs = _runs_with_events(tmp_path)
    problems, paths = [], {}
    for workers in (1, 2):
        out = tmp_path / f'workers{workers}'
        out.mkdir()
        paths[workers] = write_analysis_figures(runs, labels_by_disturbance(runs), str(out), None,
                                                None, problems.append, problems.append, workers)
    assert not problems
    names = [os.path.basename(p) for p in paths[1]]
    assert names == [os.path.basename(p) for p in paths[2]]
    assert {'closed_loop_response.png', 'mode_shapes.png', 'psd_impulse.png'} <= set(names)
    for here, there in zip(paths[1], paths[2]):
        with open(here, 'rb') as a, open(there, 'rb') as b:
            assert a.read() == b.read(), os.path.basename(here)


@pytest.mark.parametrize('workers', [1, 2])
def test_a_figure_that_fails_in_a_worker_fails_the_drawing_as_it_would_here(tmp_path, workers):
    from smartbeam_ros.figures import Drawings
    drawings = Drawings(workers)
    model = BeamModel({})
    drawings.add(plots.mode_shapes_figure, model, str(tmp_path / 'good.png'))
    drawings.add(plots.frequency_response_figure, model, 'not a position', str(tmp_path / 'bad.png'))
    drawings.start()
    with pytest.raises(ValueError, match='not a position'):
        drawings.paths()
    drawings.close()


def test_figures_are_drawn_here_where_no_worker_process_can_start(tmp_path, monkeypatch):
    """No POSIX semaphores (some containers): the pool cannot be made, the same figures are
    drawn in this process."""
    import concurrent.futures
    from smartbeam_ros.figures import Drawings

    def no_pool(*args, **kwargs):
        raise OSError(38, 'Function not implemented')
    monkeypatch.setattr(concurrent.futures, 'ProcessPoolExecutor', no_pool)
    model = BeamModel({})
    drawings = Drawings(2)
    drawings.add(plots.mode_shapes_figure, model, str(tmp_path / 'a.png'))
    drawings.add(plots.frequency_response_figure, model, 0.09, str(tmp_path / 'b.png'))
    drawings.start()
    assert drawings.paths() == [str(tmp_path / 'a.png'), str(tmp_path / 'b.png')]
    assert (tmp_path / 'a.png').stat().st_size > 0 and (tmp_path / 'b.png').stat().st_size > 0

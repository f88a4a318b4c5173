"""The batched engine equals the scalar loop (smartbeam simulate) run by run.

The reference is ``experiment.simulate_config``, the loop ``smartbeam simulate``
runs, on the same RunConfig; the points are random over every controller option,
plant stage and model structure (test/batch_points.py). Records, metrics and
divergence messages are compared: every float to 1e-12 relative and, as the
engine is built to give them, bit for bit.
"""
import numpy as np
import pytest

from batch_points import random_overrides
from smartbeam_ros.batch import batch_metrics, metrics_row, simulate_batch
from smartbeam_ros.experiment import simulate_batch as simulate_configs
from smartbeam_ros.experiment import simulate_config
from smartbeam_ros.metrics import compute_metrics
from smartbeam_ros.params import ConfigError
from smartbeam_ros.runconfig import build_run_config

FIELDS = ('q', 'qdot', 'v_s', 'v_a', 'v_applied', 'h', 'x_final', 'clip_count')


def configs(seed, n, duration, **kw):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        try:
            out.append(build_run_config(overrides=random_overrides(rng, **kw), duration=duration))
        except ConfigError:   # e.g. psmc.kchi = psmc.kd = 0 drawn: not a valid controller
            continue
    return out


def reference(cfg):
    try:
        sim, metrics = simulate_config(cfg)
        return sim, metrics, ''
    except ConfigError as exc:
        return None, None, str(exc)


def assert_same_run(res, i, cfg):
    sim, metrics, err = reference(cfg)
    assert res.status[i] == err
    if err:
        assert res.metrics(i) is None and res.sim_result(i) is None
        return 'failed'
    got = res.sim_result(i)
    for f in FIELDS:
        want, have = getattr(sim, f), getattr(got, f)
        scale = max(float(np.max(np.abs(want), initial=0.0)), 1e-300)
        assert float(np.max(np.abs(want - have), initial=0.0)) <= 1e-12 * scale, (i, f)
        assert np.array_equal(want, have), (i, f)   # bit for bit, in fact
    for name in sim.diagnostics:
        assert np.array_equal(sim.diagnostics[name], got.diagnostics[name]), (i, name)
    assert res.metrics(i) == metrics
    assert got.metrics() == metrics
    return cfg.controller


@pytest.mark.parametrize('kind', ['off', 'pd', 'psmc_aac'])
def test_random_points_of_each_controller_equal_smartbeam_simulate(kind):
    cfgs = configs({'off': 1, 'pd': 2, 'psmc_aac': 3}[kind], 24, 0.4, kind=kind)
    res = simulate_configs(cfgs, output='arrays', diagnostics=True, chunk_size=7)
    outcomes = [assert_same_run(res, i, c) for i, c in enumerate(cfgs)]
    assert outcomes.count(kind) >= 12   # most of them ran to the end


def test_mixed_batches_failed_runs_and_long_runs_equal_the_scalar_loop():
    cfgs = configs(11, 30, 1.3)
    # a tight deflection bound makes some runs stop: simulate's message, sample and time
    cfgs += [c.with_overrides({'safety.max_deflection': 2e-5}) for c in cfgs[:6]]
    res = simulate_configs(cfgs, output='arrays', diagnostics=True)
    outcomes = [assert_same_run(res, i, c) for i, c in enumerate(cfgs)]
    assert outcomes.count('failed') >= 3
    assert any('safety.max_deflection' in s for s in res.status)


def test_a_run_does_not_depend_on_the_runs_batched_with_it():
    cfgs = configs(5, 12, 0.5, kind='psmc_aac')
    together = simulate_configs(cfgs, output='arrays')
    for i in (0, 5, 11):
        alone = simulate_configs([cfgs[i]], output='arrays')
        assert alone.status[0] == together.status[i]
        if not alone.status[0]:
            for f in FIELDS:
                assert np.array_equal(getattr(alone.sim_result(0), f), getattr(together.sim_result(i), f))
    metrics_only = simulate_configs(cfgs, output='metrics', chunk_size=4)
    assert metrics_only.all_metrics() == together.all_metrics()


def test_the_paper_presets_and_a_compensator_without_a_basis_table():
    files = ['config/beam.yaml', 'config/plant.yaml']
    cfgs = [build_run_config(c, d, duration=1.0, param_files=files)
            for c in ('off', 'pd', 'psmc_aac') for d in ('impulse', 'impulse_10n', 'sine')]
    # A horizon longer than controllers._MAX_TABLE_ROWS samples: phi is evaluated per step.
    cfgs.append(build_run_config('psmc_aac', 'sine', duration=1.0, param_files=files,
                                 overrides={'aac.horizon': 250.0, 'aac.q': 0.01}))
    cfgs.append(build_run_config('psmc_aac', 'impulse', duration=1.0, param_files=files,
                                 overrides={'sensor.noise_std': 0.05, 'sensor.noise_seed': 7,
                                            'psmc.u': 0.05}))
    res = simulate_configs(cfgs, output='arrays', diagnostics=True)
    assert [assert_same_run(res, i, c) for i, c in enumerate(cfgs)] == [c.controller for c in cfgs]


def test_points_simulate_refuses_are_refused_before_anything_runs():
    ok = build_run_config('pd', 'impulse', duration=0.1)
    bad = build_run_config('pd', 'impulse', duration=0.1,
                           overrides={'controller_node:piezo.centers': [0.09]})
    with pytest.raises(ConfigError) as scalar:
        simulate_config(bad)
    with pytest.raises(ConfigError) as batched:
        simulate_configs([ok, bad])
    assert str(batched.value) == f'point 1: {scalar.value}'
    assert 'the same patches' in str(scalar.value)
    with pytest.raises(ConfigError, match='rate'):
        simulate_configs([ok, build_run_config('pd', 'impulse', duration=0.1, sample_rate=2000.0)])
    with pytest.raises(ConfigError, match='output'):
        simulate_batch([ok], 1000.0, 0.1, output='everything')


@pytest.mark.parametrize('n_modes, n_act, persistent', [(2, 2, False), (1, 1, False), (3, 2, True),
                                                         (1, 2, True)])
def test_batch_metrics_equal_compute_metrics_on_any_records(n_modes, n_act, persistent):
    rng = np.random.default_rng(n_modes * 10 + n_act)
    K, B = 1537, 5
    t = np.arange(K) * 1e-3
    q = rng.standard_normal((K, B, n_modes)) * np.exp(-t / 0.2)[:, None, None]
    q[:, 2] = 0.0   # a run that never moves
    v_a = rng.standard_normal((K, B, n_act)) * 50.0
    v_app = np.clip(v_a, -40.0, 40.0)
    if persistent:
        dist = [{'kind': 'sine', 'start': 0.0, 'end_time': None, 'period': 1 / f} for f in (20, 7, 300, 1, 0.3)]
    else:
        dist = [{'kind': 'impulse', 'start': 0.0, 'end_time': e, 'period': None} for e in (0.5, 1.0, 0.0, 2.0, 1.2)]
    limits = [None, 45.0, None, 10.0, 60.0]
    windows = [0.3, None, 0.3, 0.05, 1.0]
    m = batch_metrics(t, q, v_a, dist, limits, v_applied=v_app, settling_windows=windows)
    for b in range(B):
        want = compute_metrics(t, np.ascontiguousarray(q[:, b]), np.ascontiguousarray(v_a[:, b]), dist[b],
                               limits[b], v_applied=np.ascontiguousarray(v_app[:, b]),
                               settling_window=windows[b])
        assert metrics_row(m, b) == want, b

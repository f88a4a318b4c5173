"""Random run configurations covering every option and model structure, as -p overrides.

Used by the batch tests: each point is a dict for ``build_run_config(overrides=...)``,
so the scalar reference (``experiment.simulate_config``) and the batch engine see the
same RunConfig. Plant-only and controller-only model numbers use the ``node:name``
prefix (a model error the plant does not have, or unmodelled plant modes).
"""
from __future__ import annotations

# (overrides for both models, plant-only, controller-only). The controller's patches
# must match the plant's (N_a, N_s); its mode count and numbers may differ.
STRUCTURES = {
    'paper': ({}, {}, {}),
    'modes1': ({'beam.num_modes': 1}, {}, {}),
    'modes3': ({'beam.num_modes': 3}, {}, {}),
    'spillover': ({}, {'beam.num_modes': 4}, {}),
    'three_pairs': ({'piezo.centers': [0.06, 0.15, 0.24]}, {}, {}),
    'split_roles': ({'piezo.roles': ['actuator', 'sensor']}, {}, {}),
    'act2_sen1': ({'piezo.centers': [0.06, 0.15, 0.24],
                   'piezo.roles': ['actuator', 'sensor', 'actuator']}, {}, {}),
    'cantilever': ({'beam.boundary_condition': 'cantilever'}, {}, {}),
    'mismatch': ({}, {}, {'beam.youngs_modulus': 180e9, 'beam.damping_model': 'ratios',
                          'piezo.d31': -210e-12}),
}
N_MODES = {'modes1': 1, 'modes3': 3}
N_ACT = {'three_pairs': 3, 'split_roles': 1, 'act2_sen1': 2}
N_SEN = {'three_pairs': 3, 'split_roles': 1, 'act2_sen1': 1}


def _per_mode(rng, n, lo, hi):
    if rng.random() < 0.5:
        return float(rng.uniform(lo, hi))  # a scalar: every mode (as -p accepts it)
    return [float(v) for v in rng.uniform(lo, hi, n)]


def random_overrides(rng, kind: str | None = None, structure: str | None = None,
                     per_run_model: bool | None = None) -> dict:
    kind = kind or str(rng.choice(['off', 'pd', 'psmc_aac']))
    structure = structure or str(rng.choice(list(STRUCTURES)))
    both, plant_only, ctrl_only = STRUCTURES[structure]
    o = dict(both)
    o.update({f'plant_node:{k}': v for k, v in plant_only.items()})
    o.update({f'controller_node:{k}': v for k, v in ctrl_only.items()})
    if per_run_model if per_run_model is not None else rng.random() < 0.3:
        o['plant_node:beam.length'] = float(rng.uniform(0.28, 0.32))
        o['controller_node:beam.thickness'] = float(rng.uniform(0.48e-3, 0.52e-3))
    n = N_MODES.get(structure, 2)
    na, ns = N_ACT.get(structure, 2), N_SEN.get(structure, 2)
    o['controller_type'] = kind
    o['pd.kp'] = _per_mode(rng, n, 0.0, 800.0)
    o['pd.kd'] = _per_mode(rng, n, 0.0, 150.0)
    o['psmc.kchi'] = _per_mode(rng, n, 10.0, 800.0)
    o['psmc.kd'] = _per_mode(rng, n, 5.0, 150.0)
    o['psmc.lambda_convention'] = str(rng.choice(['time_constant', 'rate']))
    o['psmc.lambda'] = _per_mode(rng, n, 0.5, 30.0)
    o['psmc.u'] = _per_mode(rng, n, 0.02, 2.0)  # small U saturates
    o['aac.enabled'] = bool(rng.random() < 0.8)
    o['aac.q'] = _per_mode(rng, n, 1.0, 100.0)
    o['aac.beta'] = int(rng.choice([1, 3, 15]))
    o['aac.horizon'] = float(rng.choice([0.05, 0.2, 1.0]))
    o['aac.rewindow'] = str(rng.choice(['reset', 'keep', 'carry']))
    o['aac.projection'] = bool(rng.random() < 0.4)
    o['aac.w_max'] = float(10 ** rng.uniform(-7, 0))
    o['aac.leakage'] = float(rng.choice([0.0, 0.0, rng.uniform(0.1, 50.0)]))
    o['aac.freeze_on_saturation'] = bool(rng.random() < 0.5)
    o['psmc_aac.compensator_placement'] = str(rng.choice(['outside', 'inside']))
    o['measurement.velocity_filter_hz'] = float(rng.choice([0.0, rng.uniform(20.0, 400.0)]))
    o['actuation.voltage_limit_enabled'] = bool(rng.random() < 0.4)
    o['actuation.voltage_limit'] = float(rng.uniform(2.0, 60.0))
    o['amplifier.voltage_limit'] = float(rng.choice([100.0, rng.uniform(2.0, 60.0)]))
    o['amplifier.slew_rate'] = float(rng.choice([0.0, rng.uniform(500.0, 50000.0)]))
    if rng.random() < 0.5:
        o['actuator.gain_error'] = [float(v) for v in rng.uniform(-0.3, 0.3, 1 if rng.random() < 0.5 else na)]
    if rng.random() < 0.5:
        o['sensor.gain_error'] = [float(v) for v in rng.uniform(-0.3, 0.3, 1 if rng.random() < 0.5 else ns)]
    if rng.random() < 0.4:
        o['sensor.noise_std'] = float(10 ** rng.uniform(-3, 0.5))
        o['sensor.noise_seed'] = int(rng.integers(0, 2 ** 31))
    if rng.random() < 0.15:  # a tight deflection bound: some runs stop (diverged)
        o['safety.max_deflection'] = float(10 ** rng.uniform(-6, -4))
    dk = str(rng.choice(['none', 'impulse', 'sine']))
    o['disturbance.type'] = dk
    if dk == 'impulse':
        o['disturbance.impulse.peak'] = float(rng.uniform(-10, 10))
        o['disturbance.impulse.width'] = float(rng.uniform(0.01, 1.0))
        o['disturbance.impulse.start'] = float(rng.choice([0.0, rng.uniform(0.0, 0.5)]))
    elif dk == 'sine':
        o['disturbance.sine.amplitude'] = float(rng.uniform(-1, 1))
        o['disturbance.sine.frequency'] = float(rng.uniform(1.0, 60.0))
        o['disturbance.sine.phase'] = float(rng.uniform(-3.2, 3.2))
        o['disturbance.sine.start'] = float(rng.choice([0.0, rng.uniform(0.0, 0.5)]))
    return o

"""A study's findings as numbers: one row per run, and what the runs show together.

Per run (:func:`run_row`): the metrics of its bag, the stability of the
sampled linear loop on the full plant, and for PSMC+AAC what the controller
did (from the bag's diagnostics: how often the sliding force saturated, max
|f|/U, the size of the compensator xi_hat and of one adaptation step
|Delta W| <= max|Delta e|/Q). Across runs: what a model mismatch changes
(alpha, mu, omega of the controller's model against the plant's) and what
happens to the plant modes the controller does not model (spillover). No
prose here: ``report`` writes the words.
"""
from __future__ import annotations

import os

import numpy as np

from .. import topics
from ..locations import config_dir
from ..params import ConfigError, per_mode


# ------------------------------------------------------------- helpers
def ratio(a, b):
    if a is None or b is None or not b:
        return None
    return a / b


def find(rows, controller, disturbance):
    for r in rows:
        if r['controller'] == controller and r['disturbance'] == disturbance:
            return r
    return None


def short_path(path: str) -> str:
    """``config/<file>`` for the package's own config files, else the path."""
    try:
        cdir = config_dir()
    except ConfigError:
        return path
    if os.path.dirname(os.path.abspath(path)) == os.path.abspath(cdir):
        return 'config/' + os.path.basename(path)
    return path


# ------------------------------------------------------------- per run
def run_row(rec: dict, arun, out: str) -> dict:
    """One run's numbers; keys starting with '_' are the node parameter views (see public)."""
    cfg = rec['cfg']
    spec = rec['spec']
    config = arun.config or {}
    plant_p = config.get('plant') or cfg.plant
    ctrl_p = config.get('controller_params') or cfg.controller_params
    dist_info = config.get('disturbance_info') or cfg.build_disturbance().describe()
    row = {
        'name': spec.name,
        'controller': arun.controller,
        'controller_preset': spec.controller,
        'disturbance': spec.disturbance,
        'disturbance_kind': dist_info.get('kind'),
        'disturbance_info': dist_info,
        'bag': os.path.relpath(arun.bag, out),
        'param_files': [short_path(p) for p in spec.param_files],
        'mode': arun.mode,
        'sample_rate': arun.sample_rate,
        'duration': cfg.duration,
        'samples': arun.samples,
        'truncated': arun.truncated,
        'wall_time_s': rec['wall_time_s'],
        'timing': dict(rec.get('timing') or {}),   # s per phase on the graph (docs/graph.md)
        'n_modes_plant': int(plant_p.get('beam.num_modes', 2)),
        'n_modes_controller': int(ctrl_p.get('beam.num_modes', 2)),
        'metrics': arun.metrics,
        'params': dict(spec.params),
        'point': dict(spec.point),
        'events': list(arun.events),
        'segments': list(arun.segments),
        'diagnostics': None,
        'stability': None,
        '_plant_params': plant_p,
        '_controller_params': ctrl_p,
        '_disturbance_params': config.get('disturbance_params') or cfg.disturbance_params,
    }
    try:
        row['stability'] = stability(plant_p, ctrl_p, arun.sample_rate or cfg.sample_rate)
    except Exception as exc:  # noqa: BLE001 - a report detail, never a reason to fail
        row['stability'] = {'error': str(exc)}
    if arun.controller == 'psmc_aac':
        try:
            row['diagnostics'] = psmc_diagnostics(arun, ctrl_p)
        except Exception as exc:  # noqa: BLE001
            row['diagnostics'] = {'error': f'{exc.__class__.__name__}: {exc}'}
    return row


def public(row: dict) -> dict:
    """A row as study.json holds it: the parameter views under 'parameters'."""
    out = {k: v for k, v in row.items() if not k.startswith('_')}
    out['parameters'] = {'plant_node': row['_plant_params'], 'controller_node': row['_controller_params'],
                         'disturbance_node': row['_disturbance_params']}
    return out


def stability(plant_p: dict, ctrl_p: dict, rate: float) -> dict | None:
    """Spectral radius of the sampled linear loop on the full plant (None for off)."""
    from ..controllers import closed_loop_spectral_radius
    from ..model import BeamModel
    rho = closed_loop_spectral_radius(BeamModel(plant_p), BeamModel(ctrl_p), ctrl_p, 1.0 / rate)
    if rho is None:
        return None
    return {'spectral_radius': rho, 'stable': rho < 1.0,
            'note': 'sampled linear loop on the full plant'
                    + (' (PSMC linear region)' if ctrl_p.get('controller_type') == 'psmc_aac' else '')}


def psmc_diagnostics(run, ctrl_p: dict) -> dict:
    """What the PSMC+AAC did, from a run's controller diagnostics and sensor voltages (an
    analysis.Run; as it read them from the bag, else from the bag again)."""
    from ..model import BeamModel
    D, VS = run.diagnostics, run.v_s
    if D is None or VS is None:
        from ..bag import BagReader
        arr = BagReader(run.bag).arrays_many([topics.DIAGNOSTICS, topics.SENSOR])
        D, VS = arr[topics.DIAGNOSTICS][1], arr[topics.SENSOR][1]
    cm = BeamModel(ctrl_p)
    N = cm.n_modes
    rows = {name: D[:, i * N:(i + 1) * N] for i, name in enumerate(topics.DIAGNOSTIC_ROWS)}
    U = np.array(per_mode(ctrl_p['psmc.u'], N, 'psmc.u'), dtype=float)
    Q = np.array(per_mode(ctrl_p['aac.q'], N, 'aac.q'), dtype=float)
    f = np.abs(rows['sliding_force'])
    xi = np.abs(rows['compensator'])
    u = np.abs(rows['modal_command'])
    sat = rows['saturated'] > 0.5
    e = -(np.linalg.pinv(cm.alpha) @ VS.T).T
    de = np.abs(np.diff(e, axis=0)) if len(e) > 1 else np.zeros((1, N))
    max_u = u.max(axis=0)
    return {
        'samples': int(len(D)),
        'saturated_fraction': [float(v) for v in sat.mean(axis=0)],
        'saturated_any_fraction': float(sat.any(axis=1).mean()),
        'max_f_over_U': [float(v) for v in (f.max(axis=0) / U)],
        'U': [float(v) for v in U],
        'Q': [float(v) for v in Q],
        'aac_enabled': bool(ctrl_p.get('aac.enabled', True)),
        'max_xi_hat': [float(v) for v in xi.max(axis=0)],
        'max_u': [float(v) for v in max_u],
        'xi_hat_over_u': [float(a / b) if b > 0 else 0.0 for a, b in zip(xi.max(axis=0), max_u)],
        'max_delta_e': [float(v) for v in de.max(axis=0)],
        'max_weight_step': [float(v) for v in (de.max(axis=0) / Q)],
    }


# ------------------------------------------------------------- across runs
def model_mismatch(rows: list[dict]) -> dict | None:
    """What differs between the controller's own model and the plant (None when nothing)."""
    from ..model import MODEL_PARAMS, BeamModel
    for row in rows:
        if row['controller'] not in ('pd', 'psmc_aac'):
            continue
        pp, cp = row['_plant_params'], row['_controller_params']
        diffs = {k: {'plant': pp.get(k), 'controller': cp.get(k)} for k in MODEL_PARAMS
                 if pp.get(k) != cp.get(k) and k != 'beam.num_modes'}
        if not diffs:
            continue
        plant, cm = BeamModel(pp), BeamModel(cp)
        n = min(plant.n_modes, cm.n_modes)

        def rel(a, b):
            a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
            scale = np.max(np.abs(b)) or 1.0
            return float(np.max(np.abs(a - b)) / scale)
        out = {'run': row['name'], 'differences': diffs,
               'alpha_rel_diff': rel(cm.alpha[:, :n], plant.alpha[:, :n]),
               'mu_rel_diff': rel(cm.mu[:n], plant.mu[:n]),
               'frequency_ratio': [float(a / b) for a, b in zip(cm.frequencies_hz[:n], plant.frequencies_hz[:n])],
               'plant_frequencies_hz': [float(v) for v in plant.frequencies_hz],
               'controller_frequencies_hz': [float(v) for v in cm.frequencies_hz]}
        out['loop_unchanged'] = out['alpha_rel_diff'] < 1e-9 and out['mu_rel_diff'] < 1e-9
        return out
    return None


def spillover(rows: list[dict]) -> dict | None:
    """Modes the plant has and the controller does not model (None when there are none).

    ``largest_effect``: the largest q_rms ratio to the open loop on an
    unmodelled mode (ratio, disturbance, mode, and the controllers within 1 %
    of it under that disturbance); ``max_spectral_radius`` of the sampled
    loops on the full plant.
    """
    from ..model import BeamModel
    extra = [r for r in rows if r['n_modes_plant'] > r['n_modes_controller']]
    if not extra:
        return None
    r0 = extra[0]
    plant, cm = BeamModel(r0['_plant_params']), BeamModel(r0['_controller_params'])
    nc, npl = cm.n_modes, plant.n_modes
    coupling = np.linalg.pinv(cm.alpha) @ plant.alpha        # q_hat = coupling q
    drive = plant.mu @ np.linalg.pinv(cm.mu)                 # plant modal force = drive u
    out = {'plant_modes': npl, 'controller_modes': nc,
           'uncontrolled_frequencies_hz': [float(v) for v in plant.frequencies_hz[nc:]],
           'observation_coupling': coupling.tolist(), 'control_coupling': drive.tolist(),
           'per_disturbance': []}
    for d in dict.fromkeys(r['disturbance'] for r in rows):
        off = find(rows, 'off', d)
        if off is None:
            continue
        entry = {'disturbance': d, 'ratios_to_open_loop': {}}
        for c in ('pd', 'psmc_aac'):
            r = find(rows, c, d)
            if r is None or r['n_modes_plant'] <= nc:
                continue
            entry['ratios_to_open_loop'][c] = {
                'q_rms': [ratio(r['metrics']['q_rms'][i], off['metrics']['q_rms'][i]) for i in range(nc, npl)],
                'q_peak': [ratio(r['metrics']['q_peak'][i], off['metrics']['q_peak'][i]) for i in range(nc, npl)],
            }
            if r.get('stability'):
                entry.setdefault('stability', {})[c] = r['stability']
        out['per_disturbance'].append(entry)
    worst = None
    for e in out['per_disturbance']:
        for c, r in e['ratios_to_open_loop'].items():
            for j, x in enumerate(r['q_rms']):
                if x is not None and (worst is None or x > worst[0]):
                    worst = (x, e['disturbance'], c, nc + 1 + j)
    out['largest_effect'] = None
    if worst is not None:
        who = [worst[2]]
        for e in out['per_disturbance']:
            for c, r in e['ratios_to_open_loop'].items():
                x = r['q_rms'][worst[3] - nc - 1]
                if e['disturbance'] == worst[1] and c != worst[2] and x is not None \
                        and abs(x / worst[0] - 1.0) < 0.01:
                    who.insert(0, c)
        out['largest_effect'] = {'q_rms_ratio': worst[0], 'disturbance': worst[1], 'mode': worst[3],
                                 'controllers': who}
    radii = [st['spectral_radius'] for e in out['per_disturbance']
             for st in (e.get('stability') or {}).values() if st and 'spectral_radius' in st]
    out['max_spectral_radius'] = max(radii) if radii else None
    return out

"""``--verify K``: K points of a sweep rerun through the ROS 2 graph in lockstep.

The points are the best and the worst (by the q_rms ratio PSMC+AAC / PD, else by
the first controller's q_rms) and random ones (seeded by the sweep's hash). Every
controller of each point runs through the four node processes
(``experiment.run_through_graph``, lockstep), its bag in ``OUT/verify/``; the
recorded modal state must equal the batched engine's, run for run
(``experiment.simulate_batch`` with records), and the bag's metrics the sweep's.
"""
from __future__ import annotations

import os
import random

import numpy as np

from .spec import Sweep

VERIFY_DIR = 'verify'


def choose_points(sweep: Sweep, results: list, comparison: dict, k: int) -> list[int]:
    """k point indices: the best, the worst, then random ones (no repeats)."""
    ok_points = sorted({r['point'] for r in results if r['status'] == 'ok'})
    if comparison.get('available'):
        compared = [p for p in comparison['points'] if p['ratios']['q_rms'] is not None]
        ranked = [p['point'] for p in sorted(compared, key=lambda p: p['ratios']['q_rms'])]
    else:
        first = sweep.controllers[0]
        rows = [r for r in results if r['controller'] == first and r['status'] == 'ok']
        ranked = [r['point'] for r in sorted(rows, key=lambda r: sum(v * v for v in r['metrics']['q_rms']))]
    chosen: list[int] = []
    for p in ranked[:1] + ranked[-1:]:
        if p not in chosen and len(chosen) < k:
            chosen.append(p)
    rest = [p for p in ok_points if p not in chosen]
    random.Random(sweep.hash).shuffle(rest)
    chosen += rest[:max(0, k - len(chosen))]
    return chosen


def verify_runs(sweep: Sweep, results: list, comparison: dict, k: int, work: str, public: str,
                domain_id, stream) -> dict:
    from ..experiment import run_through_graph, simulate_batch
    from ..recordings import analyze_bags
    points = choose_points(sweep, results, comparison, k)
    runs = [r for r in sweep.runs if r.point in points and not (r.unstable and not sweep.allow_unstable)]
    cfgs = [r.config.with_overrides({'mode': 'lockstep'}) for r in runs]
    ref = simulate_batch(cfgs, output='arrays') if cfgs else None
    by = {(r['point'], r['controller']): r for r in results}
    out_runs, errors = [], []
    os.makedirs(os.path.join(work, VERIFY_DIR), exist_ok=True)
    for j, (run, cfg) in enumerate(zip(runs, cfgs)):
        name = f'point{run.point:05d}_{run.controller}'
        bag = os.path.join(work, VERIFY_DIR, name)
        print(f'verify [{j + 1}/{len(runs)}] point {run.point} {run.controller} through the graph '
              f'(lockstep, {cfg.n_steps} steps)', file=stream, flush=True)
        entry = {'point': run.point, 'controller': run.controller, 'params': run.params,
                 'bag': os.path.join(public, VERIFY_DIR, name)}
        res = run_through_graph(cfg, bag, domain_id)
        sweep_entry = by[(run.point, run.controller)]
        if ref.status[j]:
            # a diverged run: the graph's plant stops it; compare the outcome only
            entry.update(ok=not res.ok, max_abs_q_diff=None, metrics_equal=None,
                         note='diverged in the sweep; the graph run must fail too')
            if res.ok:
                errors.append(f'point {run.point} {run.controller}: diverged in the sweep but the graph '
                              'run completed')
            out_runs.append(entry)
            continue
        if not res.ok:
            entry.update(ok=False, errors=res.errors)
            errors.append(f'point {run.point} {run.controller}: graph run failed: '
                          + '; '.join(res.errors)[:300])
            out_runs.append(entry)
            continue
        analysis = analyze_bags([bag])
        graph_run = analysis.runs[0] if analysis.runs else None
        if graph_run is None:
            entry.update(ok=False)
            errors.append(f'point {run.point} {run.controller}: the bag could not be analysed')
            out_runs.append(entry)
            continue
        want = ref.run(j)
        q_graph = np.asarray(graph_run.q, dtype=float)
        same_shape = q_graph.shape == want['q'].shape
        diff = float(np.max(np.abs(q_graph - want['q']))) if same_shape else float('inf')
        metrics_equal = graph_run.metrics == sweep_entry['metrics']
        ok = same_shape and diff == 0.0 and metrics_equal
        entry.update(ok=ok, max_abs_q_diff=diff, metrics_equal=metrics_equal,
                     samples=int(q_graph.shape[0]))
        if not (same_shape and diff == 0.0):
            errors.append(f'point {run.point} {run.controller}: recorded q differs from the sweep\'s '
                          f'(max |difference| {diff:.3g}, {q_graph.shape} vs {want["q"].shape})')
        if not metrics_equal:
            diffs = [k for k in sweep_entry['metrics'] if graph_run.metrics.get(k) != sweep_entry['metrics'][k]]
            entry['metrics_differ'] = diffs
            errors.append(f'point {run.point} {run.controller}: the bag\'s metrics differ from the '
                          f'sweep\'s in {", ".join(diffs)}')
        out_runs.append(entry)
    n_ok = sum(1 for e in out_runs if e.get('ok'))
    good = [e for e in out_runs if e.get('max_abs_q_diff') is not None]
    summary = (f'{len(points)} points ({len(out_runs)} runs) rerun through the ROS 2 graph in lockstep: '
               f'{n_ok} of {len(out_runs)} equal the sweep')
    if good:
        summary += (f' (max |q_graph - q_sweep| = {max(e["max_abs_q_diff"] for e in good):.3g}; metrics equal '
                    f'in {sum(1 for e in good if e["metrics_equal"])} of {len(good)})')
    return {'points': points, 'runs': out_runs, 'ok': not errors and n_ok == len(out_runs),
            'errors': errors, 'summary': summary + '.'}

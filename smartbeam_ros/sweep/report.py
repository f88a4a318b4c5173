"""A sweep's comparison of PSMC+AAC against PD, its maps and its words (report.md).

Per run, the per-mode and per-actuator metrics are summarised by scalars
(:data:`SCALARS`):

- ``q_rms``: sqrt(sum_i q_rms_i^2), the RMS over the record of the modal
  displacement vector's norm |q(t)| (exactly: the mean of a sum is the sum of
  the means);
- ``q_peak``: max_i q_peak_i, the largest modal peak;
- ``settling_time_s``: max_i of the per-mode settling times (None when a mode
  has not settled in the record, and for persistent disturbances);
- ``steady_state_amplitude``: max_i (persistent disturbances only);
- ``v_rms``: sqrt(mean_j v_rms_j^2) of the applied voltages, the voltage used;
- ``v_peak``: max_j v_peak_j.

At every point with both a PD and a PSMC+AAC run, the ratio PSMC+AAC / PD of
each scalar; below 1 PSMC+AAC is better (less motion, sooner settled, less
voltage). A point is *better* when the q_rms ratio is at most 0.95 (PSMC+AAC at
least 5 % better), *worse* at 1.05 or more, else *comparable*.
"""
from __future__ import annotations

import math
import os
import numpy as np

from ..formatting import markdown_table, short_value
from .spec import Sweep

SCALARS = ('q_rms', 'q_peak', 'settling_time_s', 'steady_state_amplitude', 'v_rms', 'v_peak')
RATIOS = ('q_rms', 'q_peak', 'settling_time_s', 'steady_state_amplitude', 'v_rms')
RATIO_LABELS = {'q_rms': 'q_rms (RMS of |q|)', 'q_peak': 'q_peak (largest modal peak)',
                'settling_time_s': 'settling time (slowest mode)',
                'steady_state_amplitude': 'steady-state amplitude (largest mode)',
                'v_rms': 'voltage used (RMS of the applied voltages)'}
BETTER = 0.95
WORSE = 1.05
PAIR = ('pd', 'psmc_aac')
MAX_PANELS = 16


def scalars(m: dict) -> dict:
    """The per-run scalars of the module docstring from a metrics dict."""
    def worst(vals):
        return None if not vals or any(v is None for v in vals) else max(vals)
    v = m['v_rms']
    return {'q_rms': math.sqrt(sum(x * x for x in m['q_rms'])),
            'q_peak': max(m['q_peak']),
            'settling_time_s': worst(m['settling_time_s']),
            'steady_state_amplitude': worst(m['steady_state_amplitude']),
            'v_rms': math.sqrt(sum(x * x for x in v) / len(v)),
            'v_peak': max(m['v_peak'])}


def _ratio(a, b):
    if a is None or b is None or b == 0:
        return None
    return a / b


# ------------------------------------------------------------------ numbers
def compare(sweep: Sweep, results: list) -> dict:
    """PSMC+AAC / PD ratios per point, the better / comparable / worse counts, the best and
    worst points and where the better and worse points lie."""
    if not all(c in sweep.controllers for c in PAIR):
        return {'available': False,
                'why': 'the sweep does not run both pd and psmc_aac, so there is no comparison'}
    by = {(r['point'], r['controller']): r for r in results}
    points = []
    for i, params in enumerate(sweep.points):
        pd, ps = by[(i, 'pd')], by[(i, 'psmc_aac')]
        row = {'point': i, 'params': {k: params[k] for k in sweep.axis_values}}
        if pd['status'] != 'ok' or ps['status'] != 'ok':
            row['verdict'] = 'not compared'
            row['why'] = '; '.join(f'{c}: {r["status"]}' for c, r in (('pd', pd), ('psmc_aac', ps))
                                   if r['status'] != 'ok')
            row['ratios'] = {k: None for k in RATIOS}
        else:
            a, b = scalars(ps['metrics']), scalars(pd['metrics'])
            row['ratios'] = {k: _ratio(a[k], b[k]) for k in RATIOS}
            row['psmc_aac'], row['pd'] = a, b
            q = row['ratios']['q_rms']
            row['verdict'] = 'better' if q <= BETTER else 'worse' if q >= WORSE else 'comparable'
        points.append(row)
    compared = [p for p in points if p['verdict'] != 'not compared']
    counts = {v: sum(1 for p in points if p['verdict'] == v)
              for v in ('better', 'comparable', 'worse', 'not compared')}
    out = {'available': True, 'threshold_better': BETTER, 'threshold_worse': WORSE,
           'points': points, 'counts': counts}
    ranges = {}
    for k in RATIOS:
        vals = [p['ratios'][k] for p in compared if p['ratios'][k] is not None]
        ranges[k] = {'min': min(vals), 'max': max(vals), 'median': float(np.median(vals)),
                     'n': len(vals)} if vals else None
    out['ranges'] = ranges
    if compared:
        best = min(compared, key=lambda p: p['ratios']['q_rms'])
        worst = max(compared, key=lambda p: p['ratios']['q_rms'])
        out['best'], out['worst'] = _brief(best), _brief(worst)
    out['better_region'] = region(sweep, [p for p in points if p['verdict'] == 'better'], points)
    out['worse_region'] = region(sweep, [p for p in points if p['verdict'] == 'worse'], points)
    out['verdict'] = verdict(sweep, out)
    return out


def _brief(p: dict) -> dict:
    return {'point': p['point'], 'params': p['params'], 'ratios': p['ratios']}


def region(sweep: Sweep, chosen: list, points: list) -> dict | None:
    """The axis ranges that contain the chosen points (their bounding box on the grid) and
    how many of all points in that box are chosen."""
    if not chosen:
        return None
    box = {}
    for a, values in sweep.axis_values.items():
        vs = [p['params'][a] for p in chosen]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vs):
            box[a] = {'from': min(vs), 'to': max(vs)}
        else:
            box[a] = {'values': sorted({short_value(v) for v in vs})}
    inside = [p for p in points if _in_box(p['params'], box)]
    return {'box': box, 'chosen': len(chosen), 'in_box': len(inside)}


def _in_box(params: dict, box: dict) -> bool:
    for a, b in box.items():
        v = params[a]
        if 'values' in b:
            if short_value(v) not in b['values']:
                return False
        elif not (isinstance(v, (int, float)) and b['from'] <= v <= b['to']):
            return False
    return True


def _box_text(box: dict) -> str:
    parts = []
    for a, b in box.items():
        if 'values' in b:
            parts.append(f'{a} in {{{", ".join(b["values"])}}}')
        elif b['from'] == b['to']:
            parts.append(f'{a} = {short_value(b["from"])}')
        else:
            parts.append(f'{a} {short_value(b["from"])} to {short_value(b["to"])}')
    return ', '.join(parts)


def _params_text(params: dict) -> str:
    return ', '.join(f'{k} = {short_value(v)}' for k, v in params.items())


def _pct(r: float) -> str:
    return f'{100.0 * (r - 1.0):+.3g} %'


def verdict(sweep: Sweep, c: dict) -> str:
    """Where PSMC+AAC pays off and where it is worse, plainly, from the numbers."""
    n = len(c['points'])
    k = c['counts']
    if k['better'] + k['comparable'] + k['worse'] == 0:
        return f'No point could be compared ({k["not compared"]} of {n} points have a failed or unstable run).'
    lines = []
    if k['better'] == 0:
        lines.append(f'PSMC+AAC does not pay off anywhere in this sweep: at none of the {n} points is its '
                     f'q_rms at least 5 % below PD\'s.')
    else:
        r = c['better_region']
        lines.append(f'PSMC+AAC pays off (q_rms at least 5 % below PD\'s) at {k["better"]} of {n} points, '
                     f'all within {_box_text(r["box"])} ({r["chosen"]} of the {r["in_box"]} points '
                     'there).')
    if k['worse']:
        r = c['worse_region']
        lines.append(f'It is at least 5 % worse at {k["worse"]} of {n} points, within '
                     f'{_box_text(r["box"])} ({r["chosen"]} of the {r["in_box"]} points there).')
    else:
        lines.append('It is nowhere more than 5 % worse in q_rms.')
    if k['comparable']:
        lines.append(f'Within +-5 % of PD at {k["comparable"]} points.')
    if k['not compared']:
        lines.append(f'{k["not compared"]} points not compared (a run unstable or diverged).')
    best, worst = c.get('best'), c.get('worst')
    if best:
        lines.append(f'Best: q_rms {_pct(best["ratios"]["q_rms"])} at {_params_text(best["params"])}; '
                     f'worst: {_pct(worst["ratios"]["q_rms"])} at {_params_text(worst["params"])}.')
    rv, rp = c['ranges'].get('v_rms'), c['ranges'].get('q_peak')
    if rp:
        lines.append(f'q_peak ratio {rp["min"]:.3g} to {rp["max"]:.3g} (median {rp["median"]:.3g}).')
    if rv:
        lines.append(f'Voltage used (v_rms) PSMC+AAC / PD: {rv["min"]:.3g} to {rv["max"]:.3g} '
                     f'(median {rv["median"]:.3g}).')
    return ' '.join(lines)


# ------------------------------------------------------------------ figures
def _panels(sweep: Sweep):
    """(x axis, y axis or None, list of (panel title, {point index}) for the other axes)."""
    names = list(sweep.axis_values)
    x = names[0]
    y = names[1] if len(names) > 1 else None
    rest = names[2:]
    if sweep.sampled or not rest:
        return x, y, [('', None)]
    import itertools
    combos = list(itertools.product(*[sweep.axis_values[a] for a in rest]))
    panels = []
    for combo in combos[:MAX_PANELS]:
        sel = dict(zip(rest, combo))
        panels.append((', '.join(f'{a} = {short_value(v)}' for a, v in sel.items()), sel))
    return x, y, panels


def write_figures(sweep: Sweep, summary: dict, work: str) -> list[str]:
    """One PNG per ratio (``ratio_<name>.png``): heat maps over two axes, lines over one,
    points marked where PSMC+AAC is at least 5 % better. Returns the file names."""
    from ..plots import ratio_map_figure
    comp = summary['comparison']
    if not comp.get('available'):
        return []
    x, y, panels = _panels(sweep)
    names = []
    for key in RATIOS:
        if not any(p['ratios'][key] is not None for p in comp['points']):
            continue
        data = []
        for title, sel in panels:
            pts = [p for p in comp['points'] if sel is None or all(p['params'][a] == v for a, v in sel.items())]
            data.append({'title': title,
                         'x': [p['params'][x] for p in pts],
                         'y': None if y is None else [p['params'][y] for p in pts],
                         'ratio': [p['ratios'][key] for p in pts]})
        name = f'ratio_{key}.png'
        ratio_map_figure(os.path.join(work, name), data, x, y,
                         sweep.axis_values[x], None if y is None else sweep.axis_values[y],
                         f'{sweep.name}: PSMC+AAC / PD, {RATIO_LABELS[key]}',
                         scattered=sweep.sampled, better=BETTER, log_x=_is_log(sweep, x),
                         log_y=y is not None and _is_log(sweep, y))
        names.append(name)
    return names


def _is_log(sweep: Sweep, axis: str) -> bool:
    spec = sweep.axes.get(axis)
    return isinstance(spec, dict) and spec.get('scale') == 'log'


# ------------------------------------------------------------------ words
def render(sweep: Sweep, s: dict) -> str:
    """report.md of a sweep."""
    comp = s['comparison']
    lines = [f'# {sweep.title}', '']
    if sweep.description:
        lines += [sweep.description, '']
    lines += [f'Sweep file: `{sweep.path}` (hash `{sweep.hash}`). {s["points"]} points x '
              f'{len(sweep.controllers)} controllers ({", ".join(sweep.controllers)}) = {s["runs"]} runs '
              f'of {sweep.duration:g} s at {sweep.rate:g} Hz ({sweep.n_steps} steps each), in-process on the '
              f'batched engine ({s["execution"]}); {s["computed_runs"]} computed now, '
              f'{s["resumed_runs"]} taken from an earlier, interrupted invocation.', '']
    if s.get('run_steps_per_s'):
        lines += [f'Throughput: {s["computed_run_steps"]:,} run-steps in {s["compute_time_s"]:.1f} s = '
                  f'{s["run_steps_per_s"] / 1e6:.2f} M run-steps/s.', '']
    lines += ['## Verdict', '']
    if not comp.get('available'):
        lines += [comp['why'], '']
    else:
        lines += [comp['verdict'], '']
        k = comp['counts']
        lines += [markdown_table(['PSMC+AAC vs PD (q_rms)', 'points'],
                                 [['at least 5 % better', k['better']], ['within +-5 %', k['comparable']],
                                  ['at least 5 % worse', k['worse']], ['not compared', k['not compared']]])]
        rows = []
        for key in RATIOS:
            r = comp['ranges'].get(key)
            if r:
                rows.append([RATIO_LABELS[key], f'{r["min"]:.3g}', f'{r["median"]:.3g}', f'{r["max"]:.3g}',
                             r['n']])
        lines += ['Ratios PSMC+AAC / PD over the compared points (below 1: PSMC+AAC better):', '',
                  markdown_table(['ratio', 'min', 'median', 'max', 'points'], rows)]
    if s.get('figures'):
        lines += ['## Maps', '', 'Each map shows the ratio PSMC+AAC / PD at every point (blue: PSMC+AAC '
                  'better, red: worse, white: equal); a black dot marks the points where PSMC+AAC is at '
                  'least 5 % better, a cross the points not compared.', '']
        lines += [f'![{f}]({f})' for f in s['figures']] + ['']
    lines += ['## Definitions', '',
              'Per run: q_rms = sqrt(sum_i q_rms_i^2) (RMS of the modal displacement norm), q_peak = '
              'max_i q_peak_i, settling = the slowest mode\'s settling time, steady-state amplitude = '
              'max_i, voltage used = sqrt(mean_j v_rms_j^2) of the applied voltages. Metrics as '
              '`smartbeam simulate --json` defines them (README).', '']
    bad = [r for r in s['results'] if r['status'] != 'ok']
    if bad:
        lines += ['## Runs not run or failed', '']
        shown = bad[:50]
        lines += [markdown_table(['point', 'controller', 'status', 'params', 'why'],
                                 [[r['point'], r['controller'], r['status'], _params_text(r['params']),
                                   (r['error'] or '').replace('|', '/')] for r in shown])]
        if len(bad) > len(shown):
            lines += [f'... and {len(bad) - len(shown)} more (sweep.json).', '']
    if s.get('verify'):
        v = s['verify']
        lines += ['## Checked through the ROS 2 graph', '', v['summary'], '']
        lines += [markdown_table(['point', 'controller', 'params', 'max |q_graph - q_sweep|', 'metrics equal'],
                                 [[x['point'], x['controller'], _params_text(x['params']),
                                   f'{x["max_abs_q_diff"]:.3g}' if x.get('max_abs_q_diff') is not None else '-',
                                   'yes' if x.get('metrics_equal') else 'no'] for x in v['runs']])]
    lines += ['## Axes', '', markdown_table(['axis', 'values'],
                                             [[a, ', '.join(short_value(v) for v in vals[:12])
                                               + (f' ... ({len(vals)} values)' if len(vals) > 12 else '')]
                                              for a, vals in sweep.axis_values.items()])]
    base = sweep.source.get('base') or {}
    lines += ['## Base experiment', '', markdown_table(['key', 'value'],
                                                       [[k, short_value(v)] for k, v in base.items()])]
    lines += ['Every number is in `sweep.json` (per run: controller, params, metrics) and '
              '`results.csv`.', '']
    return '\n'.join(lines)


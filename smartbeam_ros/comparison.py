"""Comparing runs: what differs between them, and every metric's difference (no ROS import).

``differences(runs)``: the configuration entries whose values are not the
same in every run (controller, disturbance, mode, rate, duration, the
recorded parameter switches (``events``), and each
node's parameters as the bag stored them), one entry per parameter name
when the nodes that carry it agree (``beam.length`` rather than
``plant.beam.length`` and ``controller_params.beam.length``). Bookkeeping
that differs between any two runs (run id, package version, parameter file
names) is left out.

``metric_rows(runs)``: per metric and per mode/actuator/sensor, the value in
each run and its difference to the first run (the reference), absolute and in
percent of |reference| (None where the reference is 0 or a value is None).

``legend_labels(runs)``: what a legend says of each run in a comparison (an
analysis labels its runs with ``analysis.run_labels``, which uses ``differences``).
"""
from __future__ import annotations

import math
import os
from typing import Sequence

from .formatting import short_value

# Differ between any two runs and say nothing about the experiment.
_BOOKKEEPING = {'run_id', 'version', 'package', 'source', 'param_files', 'n_steps', 'disturbance_info',
                'controller_params', 'disturbance_params', 'plant', 'output', 'run_config',
                'stability.plant_model'}
_VIEWS = ('plant', 'controller_params', 'disturbance_params')
_TOP = ('controller', 'disturbance', 'mode', 'sample_rate', 'duration', 'voltage_limit')
# Entries at the top level that repeat a node parameter of another name.
_SAME_AS_TOP = {'controller_type': 'controller'}
_METRIC_ORDER = ('q_peak', 'q_rms', 'settling_time_s', 'steady_state_amplitude', 'v_peak', 'v_rms',
                 'v_command_peak', 'amplifier_limit_fraction', 'voltage_limit_fraction',
                 'v_s_peak', 'v_s_rms')
LETTERS = 'ABCDEFGHIJKLMNOPQRSTUVWXYZ'


def _entries(cfg: dict) -> dict[tuple[str, str], object]:
    """{(view, name): value}: the top-level facts (view '') and each node view's parameters."""
    out = {('', k): cfg.get(k) for k in _TOP if k in cfg}
    for view in _VIEWS:
        params = cfg.get(view)
        if isinstance(params, dict):
            for name, value in params.items():
                if name not in _BOOKKEEPING and not name.startswith('peers.'):
                    out[(view, name)] = value
    return out


def _norm(v):
    return tuple(_norm(x) for x in v) if isinstance(v, list) else v


def events_text(events) -> str:
    """A run's recorded switches in one entry: '0.3 s pd.kd=[50]; 0.6 s controller_type=psmc_aac'
    ('none' without), so runs that differ only in their switches say so."""
    if not events:
        return 'none'
    return '; '.join(f"{e['t']:g} s {e['name']}={short_value(e['value'])}" if e.get('t') is not None
                     else f"k={e['k']} {e['name']}={short_value(e['value'])}" for e in events)


def differences(runs) -> list[dict]:
    """[{'name', 'values': [value per run]}] for every entry that is not the same in all runs,
    in the order: top-level facts, then parameters by name."""
    entries = [{**_entries(r.config or {}), ('', 'events'): events_text(getattr(r, 'events', None))}
               for r in runs]
    keys = []
    for e in entries:
        keys += [k for k in e if k not in keys]
    differing = [k for k in keys if len({repr(_norm(e.get(k))) for e in entries}) > 1]
    by_name: dict[str, list] = {}
    for view, name in differing:
        by_name.setdefault(name, []).append(view)
    out, done = [], set()
    for view, name in differing:
        if name in done:
            continue
        done.add(name)
        views = by_name[name]
        top = _SAME_AS_TOP.get(name)
        if top is not None and ('', top) in differing:
            continue  # controller_type repeats controller
        columns = [[e.get((v, name)) for e in entries] for v in views]
        if all(c == columns[0] for c in columns[1:]):
            out.append({'name': name, 'values': columns[0]})
        else:  # the nodes disagree (a mismatched model): name each
            for v, c in zip(views, columns):
                out.append({'name': f'{v}:{name}' if v else name, 'values': c})
    return out


def legend_labels(runs, diffs: list[dict] | None = None, limit: int = 3) -> list[str]:
    """'A: controller=pd, disturbance=sine' per run: its letter and what differs (at most
    ``limit`` entries, then '+N more'); the bag's name when nothing in the configuration does."""
    diffs = differences(runs) if diffs is None else diffs
    out = []
    for i, r in enumerate(runs):
        items = [f'{d["name"]}={short_value(d["values"][i])}' for d in diffs[:limit]]
        if len(diffs) > limit:
            items.append(f'+{len(diffs) - limit} more')
        what = ', '.join(items) if items else os.path.basename(os.path.normpath(r.bag))
        out.append(f'{letter(i)}: {what}')
    return out


def letter(i: int) -> str:
    return LETTERS[i] if i < len(LETTERS) else f'R{i + 1}'


def _unit(key: str) -> str:
    if key.startswith('v_s_'):
        return 'sensor'
    if key.startswith(('v_', 'amplifier', 'voltage')):
        return 'actuator'
    return 'mode'


def _value(v):
    if isinstance(v, bool) or v is None:
        return None
    if isinstance(v, (int, float)) and math.isfinite(v):
        return float(v)
    return None


def metric_rows(runs) -> list[dict]:
    """One row per metric and index: {'metric', 'index' (1-based), 'of' (mode, actuator or
    sensor), 'values' [per run], 'diff' [per run, run - reference; None for the reference],
    'percent' [same, 100 (run - ref) / |ref|]}. Metrics that are not per-index lists of
    numbers are left out."""
    keys = [k for k in _METRIC_ORDER if any(k in (r.metrics or {}) for r in runs)]
    keys += sorted({k for r in runs for k, v in (r.metrics or {}).items()
                    if k not in keys and isinstance(v, list)})
    rows = []
    for key in keys:
        lists = [(r.metrics or {}).get(key) for r in runs]
        if not all(v is None or isinstance(v, list) for v in lists):
            continue
        n = max((len(v) for v in lists if v), default=0)
        for i in range(n):
            values = [_value(v[i]) if v and i < len(v) else None for v in lists]
            ref = values[0]
            diff, pct = [None], [None]
            for v in values[1:]:
                diff.append(None if v is None or ref is None else v - ref)
                pct.append(None if v is None or ref is None or ref == 0 else 100.0 * (v - ref) / abs(ref))
            rows.append({'metric': key, 'index': i + 1, 'of': _unit(key), 'values': values,
                         'diff': diff, 'percent': pct})
    return rows


def _num(v, digits: int = 4) -> str:
    return '-' if v is None else f'{v:.{digits}g}'


def _pct(v) -> str:
    return '-' if v is None else f'{v:+.3g} %'


def markdown(runs, rows: Sequence[dict], diffs: Sequence[dict]) -> str:
    """The runs (letter, bag, what differs), then one table: per metric the value of each run
    and, for B, C, ..., its difference to A, absolute and in percent."""
    from .formatting import cell, markdown_table
    lines = ['# Comparison', '']
    for i, r in enumerate(runs):
        lines.append(f'- **{letter(i)}**: `{r.bag}` ({r.controller}, {r.disturbance})')
    lines.append('')
    if diffs:
        head = ['parameter'] + [letter(i) for i in range(len(runs))]
        lines.append(markdown_table(head, ([cell(d['name'])] + [cell(short_value(v)) for v in d['values']]
                                           for d in diffs)))
    else:
        lines.append('The runs have the same configuration.\n')
    head = ['metric', 'A']
    for i in range(1, len(runs)):
        L = letter(i)
        head += [L, f'{L} - A', f'{L} - A (%)']
    body = []
    for row in rows:
        cells = [f'{row["metric"]} [{row["of"]} {row["index"]}]', _num(row['values'][0])]
        for i in range(1, len(runs)):
            cells += [_num(row['values'][i]), _num(row['diff'][i]), _pct(row['percent'][i])]
        body.append(cells)
    lines.append(markdown_table(head, body))
    return '\n'.join(lines)

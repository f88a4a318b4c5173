"""The study's words: report.md, and the explanations study.json carries.

Everything a reader reads as prose is written here, from the numbers of
``findings`` and ``verdicts``: the verdict on each claim and why, what a
model mismatch changes, what spillover does, the metrics table, figure
captions and the parameter tables.
"""
from __future__ import annotations

import os
import re
from typing import Sequence

from ..formatting import markdown_table, number, numbers, short_value
from .findings import find, short_path
from .spec import STUDY_JSON

PAPER_REFERENCE = ('"Proxy-Based Sliding Mode Vibration Control with an Adaptive Approximation '
                   'Compensator for Euler-Bernoulli Smart Beams" (PSMC+AAC vs PD on a simply '
                   'supported beam with two piezo patches)')

CONTROLLER_NAMES = {'off': 'open loop', 'pd': 'PD', 'psmc_aac': 'PSMC+AAC'}


def _pct(r) -> str:
    return '-' if r is None else f'{100.0 * (r - 1.0):+.3g} %'


def explain(summary: dict, rows: list[dict]) -> None:
    """Add the prose study.json carries: each claim result's ``why`` and the
    ``summary`` of the mismatch and spillover findings."""
    for claim in ('claim1', 'claim2') if summary.get('verdict') else ():
        for item in summary['verdict'][claim]['results']:
            item['why'] = claim_why(item, find(rows, 'psmc_aac', item['disturbance']))
    if summary.get('mismatch'):
        summary['mismatch']['summary'] = mismatch_summary(summary['mismatch'])
    if summary.get('spillover'):
        summary['spillover']['summary'] = spillover_summary(summary['spillover'])


def claim_why(item: dict, ps: dict) -> str:
    """Why PSMC+AAC and PD came out as they did, from the PSMC+AAC run's diagnostics."""
    diag = ps.get('diagnostics') or {}
    if not diag or 'error' in diag:
        return 'no controller diagnostics in the PSMC+AAC bag'
    n = item['controlled_modes']
    sat = diag['saturated_fraction'][:n]
    fmax = diag['max_f_over_U'][:n]
    parts = []
    if max(sat) == 0.0:
        parts.append('the PSMC sliding force never saturated (max |f|/U = '
                     + ', '.join(f'{v:.3g}' for v in fmax)
                     + ' per mode); while |f*| <= U the PSMC output equals the backward-Euler PD '
                       'output exactly (Kchi = Kp, same Kd)')
    else:
        parts.append('the PSMC sliding force saturated at U = '
                     + _same(diag['U'][:n], '{:g}') + ' in '
                     + ', '.join(f'{100 * v:.3g} %' for v in sat)
                     + ' of the samples (per mode); a saturated PSMC pushes with at most U where PD '
                       'keeps growing with the error (v_rms ratio PSMC+AAC/PD = '
                     + ', '.join('-' if v is None else f'{v:.3g}' for v in item['v_rms_ratio']) + ')')
    if diag.get('aac_enabled'):
        parts.append('the compensator stayed small: max |xi_hat| = '
                     + ', '.join(f'{v:.3g}' for v in diag['max_xi_hat'][:n])
                     + ' (' + ', '.join(f'{v:.2g}' for v in diag['xi_hat_over_u'][:n])
                     + ' of max |u|), because with Q = '
                     + _same(diag['Q'][:n], '{:g}')
                     + ' one adaptation step changes W by at most max|Delta e|/Q = '
                     + ', '.join(f'{v:.2g}' for v in diag['max_weight_step'][:n]))
    rr = [r for r in item['q_rms_ratio'] if r is not None]
    if rr:
        parts.append('so PSMC+AAC and PD differ in q_rms by ' + ', '.join(_pct(r) for r in item['q_rms_ratio']))
    return '; '.join(parts)


def mismatch_summary(mis: dict) -> str:
    """What the controller model's difference from the plant changes, in words."""
    changed = ', '.join(f'{k} = {v["controller"]!r} (plant {v["plant"]!r})'
                        for k, v in mis['differences'].items())
    freq = ', '.join(f'{100 * (r - 1):+.3g} %' for r in mis['frequency_ratio'])
    if mis['loop_unchanged']:
        return (f'The controller\'s model differs from the plant in {changed}. That moves '
                f'the controller model\'s natural frequencies by {freq}, but PD and '
                'PSMC+AAC use only alpha and mu of their model (q = alpha^+ v_s, '
                'v_a = mu^+ u), and those are unchanged (max relative difference '
                f'{mis["alpha_rel_diff"]:.1g} and {mis["mu_rel_diff"]:.1g}: with '
                'mass-normalised modes neither depends on the stiffness). The closed '
                'loop is therefore the matched one, and every number equals the '
                'matched study\'s: this mismatch does not test the AAC.')
    return (f'The controller\'s model differs from the plant in {changed}: its alpha '
            f'differs by {100 * mis["alpha_rel_diff"]:.3g} % and its mu by '
            f'{100 * mis["mu_rel_diff"]:.3g} % (relative to the largest entry), '
            f'its natural frequencies by {freq}. The estimate alpha^+ v_s and the '
            'applied modal force mu mu^+ u are scaled accordingly.')


def spillover_summary(sp: dict) -> str:
    """The largest effect on an unmodelled mode and the stability of the full loop, in words."""
    text = []
    worst = sp.get('largest_effect')
    if worst is not None:
        who = worst['controllers']
        names = ' and '.join(CONTROLLER_NAMES.get(c, c) for c in who)
        x = worst['q_rms_ratio']
        word = ('raise' if len(who) > 1 else 'raises') if x > 1 else ('lower' if len(who) > 1 else 'lowers')
        text.append(f'Largest effect on an unmodelled mode: under {worst["disturbance"]}, {names} {word} '
                    f'the q_rms of mode {worst["mode"]} to {x:.3g} times the open loop\'s')
    rho = sp.get('max_spectral_radius')
    if rho is not None:
        text.append(f'the sampled closed loop on the {sp["plant_modes"]}-mode plant has spectral radius '
                    f'{rho:.4f} ' + ('< 1, so spillover degrades but does not destabilise it at these gains'
                                     if rho < 1 else '>= 1: spillover destabilises it'))
    return ('; '.join(text) + '.') if text else ''


def _dist_title(row) -> str:
    info = row['disturbance_info'] or {}
    p = row['_disturbance_params'] or {}
    kind = info.get('kind')
    if kind == 'impulse':
        return (f'impulse ({number(p.get("disturbance.impulse.peak"))} N for '
                f'{number(p.get("disturbance.impulse.width"))} s)')
    if kind == 'sine':
        return (f'sine ({number(p.get("disturbance.sine.amplitude"))} N at '
                f'{number(p.get("disturbance.sine.frequency"))} Hz)')
    return str(kind)


def differing_params(rows: list[dict]) -> list[str]:
    """The parameters that tell runs of one controller preset and disturbance preset apart
    (a sweep's axes, a run's own params): one column each in the table."""
    names: list[str] = []
    groups: dict = {}
    for r in rows:
        groups.setdefault((r['controller_preset'], r['disturbance']), []).append(r)
    for members in groups.values():
        for r in members:
            for name in r['params']:
                values = [short_value(m['params'].get(name)) for m in members]
                if len(set(values)) > 1 and name not in names:
                    names.append(name)
    return names


def switches_text(events: list[dict]) -> str:
    return '; '.join(f"{e['t']:g} s {e['name']}={short_value(e['value'])}" for e in events)


def segments_table(rows: list[dict]) -> str:
    """Each switched run's metrics from its start and from every switch on."""
    head = ['run', 'from', 't (s)', 'q_peak', 'q_rms', 'v_rms (V)']
    body = []
    for r in rows:
        for seg in r.get('segments') or ():
            m = seg['metrics']
            body.append([r['name'], seg['after'], f"{seg['t_start']:.3f} .. {seg['t_end']:.3f}",
                         numbers(m['q_peak']), numbers(m['q_rms']), numbers(m['v_rms'])])
    return markdown_table(head, body)


def metrics_table(rows: list[dict]) -> str:
    """The study's table: one row per run, per-mode values 'mode 1 / mode 2 / ...', a column
    for every parameter that differs between runs of the same presets, and the switches."""
    extra = differing_params(rows)
    switched = any(r.get('events') for r in rows)
    head = (['run', 'controller', 'disturbance'] + [f'`{n}`' for n in extra]
            + (['switches'] if switched else [])
            + ['q_peak', 'q_rms', 'settling (s)', 'steady-state amp.', 'v_peak (V)', 'v_rms (V)'])
    body = []
    for r in rows:
        m = r['metrics']
        transient = r['disturbance_info'].get('end_time') is not None
        cells = [short_value(r['params'].get(n)) if n in r['params'] else '-' for n in extra]
        if switched:
            cells.append(switches_text(r.get('events') or []) or '-')
        body.append([r['name'], CONTROLLER_NAMES.get(r['controller'], r['controller']), r['disturbance']]
                    + cells + [numbers(m['q_peak']), numbers(m['q_rms']),
                     numbers(m['settling_time_s']) if transient else 'n/a',
                     'n/a' if transient else numbers(m['steady_state_amplitude']),
                     numbers(m['v_peak']), numbers(m['v_rms'])])
    return markdown_table(head, body)


_FIGURE_CAPTIONS = (
    (re.compile(r'^modal_displacement_(.+)\.png$'), 'Modal displacements q_i(t), {d} (paper Fig. {fig})',
     {'impulse': '4', 'sine': '6'}),
    (re.compile(r'^actuator_voltage_(.+)\.png$'), 'Actuator voltages v_a(t), {d} (paper Fig. {fig})',
     {'impulse': '5', 'sine': '7'}),
)


def _caption(fname: str, rows) -> str:
    kinds = {r['disturbance']: r['disturbance_kind'] for r in rows}
    for rx, text, figs in _FIGURE_CAPTIONS:
        m = rx.match(fname)
        if m:
            d = m.group(1)
            fig = figs.get(kinds.get(d, d), '-')
            return text.format(d=d, fig=fig).replace(' (paper Fig. -)', '')
    if fname == 'frequency_response.png':
        return 'Deflection frequency response |G(x, jw)| at x = 0.3 L (paper Eq. 37, Section 3.1)'
    if fname == 'mode_shapes.png':
        return 'Mode shapes and patch positions (paper Section 3.1)'
    return fname


def _param_table(params: dict, names: Sequence[str], specs: dict) -> str:
    return markdown_table(['parameter', 'value', 'unit'],
                          ([f'`{k}`', short_value(params[k]), specs[k].unit if k in specs else '']
                           for k in names if k in params))


_GAINS = {
    'off': (),
    'pd': ('pd.kp', 'pd.kd', 'measurement.velocity_filter_hz', 'actuation.voltage_limit_enabled'),
    'psmc_aac': ('psmc.kchi', 'psmc.kd', 'psmc.lambda', 'psmc.lambda_convention', 'psmc.u',
                 'aac.enabled', 'aac.q', 'aac.beta', 'aac.horizon', 'aac.rewindow', 'aac.projection',
                 'aac.leakage', 'aac.freeze_on_saturation', 'psmc_aac.compensator_placement',
                 'measurement.velocity_filter_hz', 'actuation.voltage_limit_enabled'),
}


def _verdict_word(v) -> str:
    return {True: '**reproduced**', False: '**not reproduced**', None: '**not evaluated**'}[v]


def render_report(summary: dict, rows: list[dict]) -> str:
    from ..controllers import CONTROLLER_PARAMS
    from ..disturbance import DISTURBANCE_PARAMS
    from ..metrics import DEFINITIONS
    from ..model import MODEL_PARAMS
    st = summary['study']
    v = summary['verdict']
    out: list[str] = []
    w = out.append
    w(f'# {st["title"]}\n')
    if v is not None:
        w(f'Study `{st["name"]}` ({short_path(st["path"])}) of smartbeam_ros, reproducing the '
          f'comparison of {PAPER_REFERENCE}, paper Section 3.\n')
    else:
        w(f'Study `{st["name"]}` ({short_path(st["path"])}) of smartbeam_ros.\n')
    if st['description']:
        w(st['description'] + '\n')
    execution = ('through the ROS 2 graph (plant_node, controller_node, disturbance_node and '
                 'recorder_node as separate processes)' if summary['execution'] == 'graph'
                 else 'in-process (smartbeam simulate\'s loop, the same sample semantics as the graph\'s '
                      'lockstep mode), recorded as bags with the graph\'s topics')
    modes = sorted({r['mode'] for r in rows if r['mode']})
    w(f'{len(rows)} runs {execution}; mode {", ".join(modes)}; '
      f'{number(rows[0]["sample_rate"])} Hz; total wall time {summary["wall_time_s"]:.1f} s. '
      f'Started {summary["started_utc"]}. Every bag is in this directory (`<run>/`); '
      f'all numbers are also in `{STUDY_JSON}`, the analysis table in `metrics.md`.\n')

    if v is not None:
        w('## Verdict on the paper\'s claims\n')
    for key, label in (('claim1', 'Claim 1'), ('claim2', 'Claim 2')) if v is not None else ():
        c = v[key]
        w(f'**{label}** - {c["text"]}: {_verdict_word(c["reproduced"])}.')
        w(f'Criterion: {c["criterion"]}.\n')
        for item in c['results']:
            row = find(rows, 'psmc_aac', item['disturbance'])
            n = item['controlled_modes']
            desc = [f'- Under {_dist_title(row)}: **{item["outcome"]}**. PSMC+AAC vs PD, modes 1..{n}: '
                    f'q_rms {", ".join(_pct(r) for r in item["q_rms_ratio"])}, '
                    f'q_peak {", ".join(_pct(r) for r in item["q_peak_ratio"])}']
            if 'steady_state_ratio' in item:
                desc.append(f', steady-state amplitude {", ".join(_pct(r) for r in item["steady_state_ratio"])}')
            if 'settling_pd' in item:
                desc.append(f', settling {numbers(item["settling_psmc"], digits=3)} s vs {numbers(item["settling_pd"], digits=3)} s')
            desc.append(f'; actuator v_rms {", ".join(_pct(r) for r in item["v_rms_ratio"])}.')
            if 'pd_vs_open_loop_q_rms' in item:
                desc.append(' Against the open loop, q_rms is '
                            + ', '.join(_pct(r) for r in item['pd_vs_open_loop_q_rms']) + ' with PD and '
                            + ', '.join(_pct(r) for r in item['psmc_vs_open_loop_q_rms'])
                            + ' with PSMC+AAC.')
            w(''.join(desc))
            w(f'  Why: {item["why"]}.')
        if not c['results']:
            w('- The study has no PD and PSMC+AAC pair under such a disturbance.')
        w('')
    if summary.get('mismatch'):
        w('### Model mismatch\n')
        w(summary['mismatch']['summary'] + '\n')
    if summary.get('spillover'):
        sp = summary['spillover']
        w('### Spillover\n')
        nc, npl = sp['controller_modes'], sp['plant_modes']
        w(f'The plant has {npl} modes, the controller models {nc}; modes {nc + 1}..{npl} '
          f'({", ".join(f"{f:.1f} Hz" for f in sp["uncontrolled_frequencies_hz"])}) are not modelled. '
          'The estimate q_hat = alpha_c^+ v_s sees them (observation spillover: q_hat = C q with C = '
          + _matrix(sp['observation_coupling']) + ') and v_a = mu_c^+ u drives them (control spillover: '
          'plant modal force = ' + _matrix(sp['control_coupling']) + ' u).\n')
        if sp.get('summary'):
            w(sp['summary'] + '\n')
        for e in sp['per_disturbance']:
            for c, r in e['ratios_to_open_loop'].items():
                stab = (e.get('stability') or {}).get(c) or {}
                rho = stab.get('spectral_radius')
                w(f'- {_dist_title(find(rows, c, e["disturbance"]))}, {CONTROLLER_NAMES[c]}: unmodelled '
                  f'modes q_rms {", ".join(_pct(x) for x in r["q_rms"])} and q_peak '
                  f'{", ".join(_pct(x) for x in r["q_peak"])} against the open loop'
                  + (f'; sampled linear loop on the {npl}-mode plant: spectral radius {rho:.6f} '
                     f'({"stable" if rho < 1 else "UNSTABLE"})' if rho is not None else '') + '.')
        w('')

    if st.get('sweep'):
        axes = '; '.join(f'`{k}` over {", ".join(short_value(x) for x in vals)}'
                         for k, vals in st['sweep'].items())
        w(f'Sweep: every run once per combination of {axes} ({len(rows)} runs).\n')
    w('## Metrics\n')
    w('Per-mode values are listed mode 1 / mode 2 / ...; per-actuator values actuator 1 / 2. '
      'Modal coordinates are the plant\'s (mass-normalised: q in m kg^1/2). '
      'Settling time for the transient (impulse) runs, steady-state amplitude for the persistent (sine) runs.\n')
    w(metrics_table(rows))
    if any(r.get('segments') for r in rows):
        w('### Between parameter switches\n')
        w(segments_table(rows))
    for key, text in DEFINITIONS.items():
        w(f'- `{key}`: {text}')
    w('')

    w('## Figures\n')
    for rel in summary['figures']:
        cap = _caption(os.path.basename(rel), rows)
        w(f'![{cap}]({rel})\n')
        w(f'*{cap}*\n')

    w('## Parameters\n')
    plant_p = rows[0]['_plant_params']
    w('### Beam, patches and load (plant_node)\n')
    w((_param_table(plant_p, list(MODEL_PARAMS), MODEL_PARAMS)))
    loop = rows[0]
    w(f'Loop: mode {loop["mode"]}, sample rate {number(loop["sample_rate"])} Hz, durations '
      + ', '.join(sorted({f'{r["duration"]:g} s' for r in rows})) + '.\n')
    ctrl_done = set()
    w('### Controllers (controller_node)\n')
    for r in rows:
        if r['controller'] in ctrl_done:
            continue
        ctrl_done.add(r['controller'])
        cp = r['_controller_params']
        names = _GAINS.get(r['controller'], ())
        w(f'**{CONTROLLER_NAMES.get(r["controller"], r["controller"])}** (`controller_type: {r["controller"]}`)'
          + (': no feedback.\n' if not names else '\n'))
        if names:
            w((_param_table(cp, names, CONTROLLER_PARAMS)))
        own = {k: cp[k] for k in MODEL_PARAMS if k in cp and cp[k] != plant_p.get(k)}
        if own:
            w('Controller model differs from the plant: '
              + ', '.join(f'`{k}` = {short_value(x)} (plant {short_value(plant_p.get(k))})' for k, x in own.items())
              + '.\n')
    w('### Disturbances (disturbance_node)\n')
    dist_done = set()
    for r in rows:
        if r['disturbance'] in dist_done:
            continue
        dist_done.add(r['disturbance'])
        dp = r['_disturbance_params']
        kind = dp.get('disturbance.type')
        names = ['disturbance.type'] + [k for k in DISTURBANCE_PARAMS if k.startswith(f'disturbance.{kind}.')]
        w(f'**{r["disturbance"]}**\n')
        w((_param_table(dp, names, DISTURBANCE_PARAMS)))
    w('### Parameter files per run\n')
    for r in rows:
        w(f'- `{r["name"]}`: ' + ', '.join(f'`{p}`' for p in r['param_files']))
    w('')
    if summary.get('analysis_warnings'):
        w('### Analysis warnings\n')
        for msg in summary['analysis_warnings']:
            w(f'- {msg}')
        w('')
    w('## Reproduce\n')
    w('```')
    w(f'smartbeam study --study {st["name"] if short_path(st["path"]).startswith("config/") else st["path"]} '
      f'--out {summary["out"]} --overwrite' + (' --in-process' if summary['execution'] != 'graph' else ''))
    w('```')
    return '\n'.join(out) + '\n'


def _matrix(m) -> str:
    big = max((abs(x) for row in m for x in row), default=1.0) or 1.0
    cell = lambda x: '0' if abs(x) < 1e-9 * big else f'{x:.3g}'  # noqa: E731 - rounding noise
    return '[' + '; '.join(' '.join(cell(x) for x in row) for row in m) + ']'


def _same(vs, fmt: str = '{:.3g}') -> str:
    """'a, b' per mode, or one value when every mode has the same."""
    vs = list(vs)
    if vs and all(v == vs[0] for v in vs):
        return fmt.format(vs[0])
    return ', '.join(fmt.format(v) for v in vs)

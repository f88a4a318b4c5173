"""Verdicts on the paper's two claims, computed from the metrics of the controlled modes.

The controlled modes are 1..min(N_plant, N_controller).

- Claim 1, under each transient disturbance (impulse): PSMC+AAC is **better**
  than PD when, in every controlled mode, its q_rms is at least
  ``BETTER_MARGIN`` (5 %) lower than PD's and its settling time is not worse
  (at most ``SETTLING_TOLERANCE`` (5 %) or 2 samples longer; not settled in the
  record is worse). They are **comparable** when every q_rms is within
  ``COMPARABLE_MARGIN`` (10 %) and every settling time within 10 % (or 2
  samples). The claim is reproduced only if "better" holds.
- Claim 2, under each persistent disturbance (sine): PSMC+AAC and PD are
  **comparable** when q_rms and the steady-state amplitude of every
  controlled mode are within 10 %. The claim is reproduced if so.
"""
from __future__ import annotations

from .findings import find, ratio

BETTER_MARGIN = 0.05
COMPARABLE_MARGIN = 0.10
SETTLING_TOLERANCE = 0.05
SETTLING_SAMPLES = 2


def thresholds() -> dict:
    return {'better_margin': BETTER_MARGIN, 'comparable_margin': COMPARABLE_MARGIN,
            'settling_tolerance': SETTLING_TOLERANCE, 'settling_samples': SETTLING_SAMPLES}


def _controlled(row) -> int:
    return min(row['n_modes_plant'], row['n_modes_controller'])


def _settling_cmp(ts_new, ts_ref, rate: float, rel: float) -> bool:
    """True when ts_new is not worse than ts_ref (within rel or SETTLING_SAMPLES samples)."""
    if ts_new is None:
        return ts_ref is None
    if ts_ref is None:
        return True
    return ts_new <= ts_ref + max(rel * ts_ref, SETTLING_SAMPLES / rate)


def _settling_close(a, b, rate: float) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return abs(a - b) <= max(COMPARABLE_MARGIN * max(a, b), SETTLING_SAMPLES / rate)


def evaluate_claims(rows: list[dict]) -> dict:
    """Both claims, per disturbance that has a pd and a psmc_aac run (module docstring)."""
    disturbances = list(dict.fromkeys(r['disturbance'] for r in rows))
    claim1, claim2 = [], []
    for d in disturbances:
        pd, ps = find(rows, 'pd', d), find(rows, 'psmc_aac', d)
        off = find(rows, 'off', d)
        if pd is None or ps is None:
            continue
        n = min(_controlled(pd), _controlled(ps))
        rate = pd['sample_rate'] or 1000.0
        mp, ms = pd['metrics'], ps['metrics']
        r_rms = [ratio(ms['q_rms'][i], mp['q_rms'][i]) for i in range(n)]
        r_peak = [ratio(ms['q_peak'][i], mp['q_peak'][i]) for i in range(n)]
        r_v = [ratio(a, b) for a, b in zip(ms['v_rms'], mp['v_rms'])]
        item = {'disturbance': d, 'controlled_modes': n, 'q_rms_ratio': r_rms, 'q_peak_ratio': r_peak,
                'v_rms_ratio': r_v}
        if off is not None:
            mo = off['metrics']
            item['pd_vs_open_loop_q_rms'] = [ratio(mp['q_rms'][i], mo['q_rms'][i]) for i in range(n)]
            item['psmc_vs_open_loop_q_rms'] = [ratio(ms['q_rms'][i], mo['q_rms'][i]) for i in range(n)]
        valid = [r for r in r_rms if r is not None]
        if not valid:
            item.update(outcome='not evaluated', reproduced=None,
                        reason='q_rms of PD is zero (no disturbance?)')
        elif ps['disturbance_kind'] == 'sine' or ps['disturbance_info'].get('period'):
            r_ss = [ratio(ms['steady_state_amplitude'][i], mp['steady_state_amplitude'][i])
                    for i in range(n)]
            item['steady_state_ratio'] = r_ss
            both = [r for r in valid + r_ss if r is not None]
            comparable = all(abs(r - 1.0) <= COMPARABLE_MARGIN for r in both)
            if comparable:
                outcome = 'comparable'
            elif all(r < 1.0 for r in both):
                outcome = 'PSMC+AAC better'
            elif all(r > 1.0 for r in both):
                outcome = 'PD better'
            else:
                outcome = 'mixed'
            item.update(outcome=outcome, reproduced=comparable)
            claim2.append(item)
        else:
            ts_p, ts_s = mp['settling_time_s'][:n], ms['settling_time_s'][:n]
            item['settling_pd'], item['settling_psmc'] = ts_p, ts_s
            settle_ok = [_settling_cmp(ts_s[i], ts_p[i], rate, SETTLING_TOLERANCE) for i in range(n)]
            settle_close = [_settling_close(ts_s[i], ts_p[i], rate) for i in range(n)]
            better = all(r is not None and r <= 1.0 - BETTER_MARGIN for r in r_rms) and all(settle_ok)
            comparable = all(abs(r - 1.0) <= COMPARABLE_MARGIN for r in valid) and all(settle_close)
            worse = any(r >= 1.0 + BETTER_MARGIN for r in valid) or not all(settle_ok)
            if better:
                outcome = 'PSMC+AAC better'
            elif comparable:
                outcome = 'comparable'
            elif worse:
                outcome = 'PSMC+AAC worse'
            else:
                outcome = 'mixed'
            item.update(outcome=outcome, reproduced=better, settling_not_worse=settle_ok)
            claim1.append(item)
    return {
        'claim1': {'text': 'PSMC+AAC damps the impulse response better than PD',
                   'criterion': f'PSMC+AAC q_rms at least {BETTER_MARGIN:.0%} lower than PD in every '
                                f'controlled mode and settling time not worse (within '
                                f'{SETTLING_TOLERANCE:.0%} or {SETTLING_SAMPLES} samples)',
                   'results': claim1,
                   'reproduced': (all(c['reproduced'] for c in claim1) if claim1 else None)},
        'claim2': {'text': 'PSMC+AAC and PD are comparable under the sine (no clear superiority)',
                   'criterion': f'q_rms and steady-state amplitude of every controlled mode within '
                                f'{COMPARABLE_MARGIN:.0%}',
                   'results': claim2,
                   'reproduced': (all(c['reproduced'] for c in claim2) if claim2 else None)},
    }

"""Running a study: every run through the application layer, then analysis, study.json, report.md.

Every run goes through the ROS 2 graph (``livegraph.LiveGraph``: the four
node processes started once for the whole study, lockstep by default, and
restarted only when a run needs other read-only values) or, with
``in_process``, through ``experiment.run_in_process`` (the same loop
semantics, no ROS processes), recorded as one bag per run under
``OUT/<name>``. Then
``recordings.analyze_bags(bags, out_dir=OUT)`` writes metrics.md,
metrics.json and the figures into OUT, and the study writes
``OUT/study.json`` (every number) and, last, ``OUT/report.md``, each through a
temporary file and a rename. **The study is complete if and only if
report.md exists**: a failing run stops the study, leaves no report.md (and
no study.json) and writes ``OUT/FAILED`` naming the run and the node errors.
OUT follows the project's output policy (``outputs.OutputDir``, kind study):
``--overwrite`` replaces only a study output (or uses an empty directory),
and the new study is built beside the old one and swapped in only when
report.md is written; a failed study leaves the old one untouched.
"""
from __future__ import annotations

import datetime
import os
import sys
import time

from ..formatting import dump_json, progress_printer
from ..outputs import OutputDir, atomic_write, os_error_line
from ..params import ConfigError
from . import findings, report, verdicts
from .spec import FAILED, REPORT, STUDY_JSON, Study, build_configs


def _run_in_process(cfg, bag: str):
    from ..experiment import run_in_process
    return run_in_process(cfg, bag, source='study (in-process)')


def _run_on_graph(live, cfg, bag: str, progress):
    if live.base is None:
        live.start(cfg)
    return live.run(cfg, bag, progress)


def run_study(study: Study, out: str, overwrite: bool = False, domain_id: int | None = None,
              in_process: bool = False, stream=None, out_stream=None, figure_workers: int = 1) -> dict:
    """Run every run, analyse, write study.json and report.md. Returns the summary dict.

    ``figure_workers``: processes drawing the figures (figures.Drawings: more than one only
    from a main module that is safe to import, as the smartbeam command's).
    Raises ConfigError for bad input (before anything is written). A failing
    run stops the study: the returned dict has ``ok`` False, ``errors``, ``out``
    (where the partial study and its FAILED are) and ``note`` (what was kept).
    """
    cfgs = build_configs(study)
    with OutputDir(out, 'study', overwrite) as od:
        summary = _run(study, cfgs, od.work, od.path, domain_id, in_process, stream or sys.stderr,
                       figure_workers)
        if summary['ok']:
            od.commit()
        else:
            summary['note'] = od.abandon()
    if summary['ok']:
        print(f'report: {os.path.join(od.path, REPORT)} ({summary["wall_time_s"]:.0f} s in total)',
              file=out_stream or sys.stdout, flush=True)
    summary['warnings'] = od.warnings
    return summary


def _run(study: Study, cfgs, work: str, out: str, domain_id, in_process: bool, stream,
         figure_workers: int = 1) -> dict:
    """The study written into ``work``, described as it will be at ``out``."""
    from ..livegraph import LiveGraph
    n = len(study.runs)
    how = 'in-process simulation' if in_process else f'ROS 2 graph ({cfgs[0].mode})'
    print(f'study {study.name}: {n} runs, {how}, output {out}', file=stream, flush=True)
    live = None if in_process else LiveGraph(domain_id)
    try:
        return _run_all(study, cfgs, work, out, live, in_process, stream, figure_workers)
    finally:
        if live is not None:
            live.stop()


def _run_all(study: Study, cfgs, work: str, out: str, live, in_process: bool, stream,
             figure_workers: int) -> dict:
    n = len(study.runs)
    started = time.monotonic()
    t_start = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
    records = []
    for i, (spec, cfg) in enumerate(zip(study.runs, cfgs), 1):
        bag = os.path.join(work, spec.name)
        label = f'[{i}/{n}] {spec.name}'
        print(f'{label}: controller {cfg.controller}, disturbance {cfg.disturbance}, '
              f'{cfg.duration:g} s at {cfg.sample_rate:g} Hz ({cfg.n_steps} steps)', file=stream, flush=True)
        try:
            if in_process:
                result = _run_in_process(cfg, bag)
            else:
                result = _run_on_graph(live, cfg, bag, progress_printer(label, stream))
        except ConfigError as exc:
            return _fail(work, study, i, spec, [str(exc)])
        except OSError as exc:  # a full disk, say: the path and the reason
            return _fail(work, study, i, spec, [os_error_line(exc, bag)])
        except Exception as exc:  # noqa: BLE001 - report which run failed, never half a study
            return _fail(work, study, i, spec, [f'{exc.__class__.__name__}: {exc}'.splitlines()[0]])
        if not result.ok or not result.metrics:
            return _fail(work, study, i, spec,
                         result.errors or ['no metrics (the bag could not be analysed)'])
        for warning in result.warnings:
            print(f'{label}: warning: {warning}', file=stream, flush=True)
        print(f'{label}: done in {result.wall_time_s:.1f} s (q_rms '
              + ', '.join(f'{v:.3g}' for v in result.metrics['q_rms']) + ')', file=stream, flush=True)
        records.append({'spec': spec, 'cfg': cfg, 'bag': bag, 'wall_time_s': result.wall_time_s,
                        'timing': result.timing, 'analysis': result.analysis})

    print(f'analysis: metrics table and figures into {out}', file=stream, flush=True)
    from ..recordings import analyze_bags
    # Written into work; the paths it records name the files at out.
    # Each run's bag was analysed as it ended (its ok says so): not read a second time.
    analysis = analyze_bags([r['bag'] for r in records], out_dir=work, final_dir=out,
                            loaded={r['bag']: r['analysis'] for r in records if r['analysis']},
                            workers=figure_workers)
    fatal = [p.message for p in analysis.problems if p.fatal]
    if fatal or len(analysis.runs) != len(records):
        return _fail(work, study, None, None, fatal or ['analysis lost a run'])
    by_bag = {os.path.abspath(r.bag): r for r in analysis.runs}
    rows = []
    for rec in records:
        arun = by_bag.get(os.path.abspath(rec['bag']))
        if arun is None:
            return _fail(work, study, None, None, [f'analysis has no result for {rec["bag"]}'])
        rows.append(findings.run_row(rec, arun, work))
    summary = {
        'study': study.to_dict(),
        'execution': 'in_process' if in_process else 'graph',
        'node_processes_started': 0 if live is None else live.starts,
        'graph_start_s': [] if live is None else list(live.start_times),
        'out': out,
        'started_utc': t_start,
        'wall_time_s': None,
        'thresholds': verdicts.thresholds(),
        'runs': [findings.public(r) for r in rows],
        'verdict': verdicts.evaluate_claims(rows) if study.claims == 'paper' else None,
        'mismatch': findings.model_mismatch(rows),
        'spillover': findings.spillover(rows),
        'figures': [os.path.relpath(p, out) for p in analysis.outputs if p.endswith('.png')],
        'analysis_outputs': [os.path.relpath(p, out) for p in analysis.outputs],
        'analysis_warnings': [p.message.replace(work, out) for p in analysis.problems if not p.fatal],
        'ok': True,
        'errors': [],
    }
    report.explain(summary, rows)
    summary['wall_time_s'] = time.monotonic() - started
    text = report.render_report(summary, rows)
    atomic_write(os.path.join(work, STUDY_JSON), dump_json(summary) + '\n')
    atomic_write(os.path.join(work, REPORT), text)
    return summary


def _fail(work, study, i, spec, errors) -> dict:
    where = f'run {i}/{len(study.runs)} {spec.name}' if spec is not None else 'analysis'
    lines = [f'study {study.name}: {where} failed'] + [f'  {e}' for e in errors]
    try:
        atomic_write(os.path.join(work, FAILED), '\n'.join(lines) + '\n')
    except OSError:
        pass
    for name in (REPORT, STUDY_JSON):
        try:
            os.remove(os.path.join(work, name))
        except OSError:
            pass
    return {'ok': False, 'failed': where, 'errors': [f'{where} failed: {e}' for e in errors],
            'out': work}

"""Running a sweep: chunks of runs on the batched engine, serially or on a Dask cluster.

Every run of the sweep (a point of the axes with one controller) is simulated
in-process by the batched engine (``experiment.simulate_batch``: per run the
numbers of ``smartbeam simulate``). Runs are cut into chunks of at most
``chunk_runs`` runs of one controller; a chunk is computed in this process or,
with a scheduler, as one task on a Dask distributed cluster (``local:N``
starts a LocalCluster of N worker processes on 127.0.0.1; ``tcp://HOST:PORT``
uses a running scheduler, whose workers need this package installed). A run's
numbers do not depend on the chunk it is computed in, so the result is the
same for any partitioning and any cluster.

Each chunk's results are written (atomically) to ``OUT/chunks/`` as soon as
the chunk completes, so nothing finished is lost when a worker or this process
dies; ``resume`` continues an interrupted sweep in place and computes only the
runs that have no result yet. The output's marker records the sweep's hash
(``Sweep.hash``): resuming into the output of another sweep is refused. The
sweep is complete when ``report.md`` exists: then ``sweep.json`` (every run's
metrics), ``results.csv`` and the figures are there too.
"""
from __future__ import annotations

import csv
import io
import json
import os
import sys
import time

from ..formatting import dump_json, jsonable
from ..outputs import OutputDir, atomic_write
from ..params import ConfigError
from .spec import Sweep

CHUNKS = 'chunks'
SWEEP_JSON = 'sweep.json'
RESULTS_CSV = 'results.csv'
REPORT = 'report.md'
SWEEP_COPY = 'sweep.yaml'
DEFAULT_CHUNK_RUNS = 512
DEFAULT_OUT_DIR = os.path.join('bags', 'sweeps')


class SweepFailed(Exception):
    """A sweep that could not be completed (not bad input): one line, exit 1."""


# ------------------------------------------------------------ the work
def compute_chunk(items) -> dict:
    """One chunk on the batched engine: ``items`` are (run index, RunConfig) pairs of one
    rate and duration. Returns plain data (picklable, JSON-able). Runs on Dask workers."""
    from ..experiment import simulate_batch
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate_batch([cfg for _, cfg in items], output='metrics')
    runs = []
    for j, (index, _) in enumerate(items):
        err = res.status[j]
        runs.append({'run': index, 'status': 'diverged' if err else 'ok', 'error': err or None,
                     'metrics': res.metrics(j)})
    return {'runs': runs, 'run_steps': len(items) * res.n_steps,
            'wall_time_s': time.perf_counter() - t0, 'cpu_time_s': time.process_time() - c0,
            'step_time_s': res.step_time_s}


class SerialExecutor:
    """Chunks computed one after the other in this process."""

    description = 'in-process (serial)'

    def imap(self, chunks):
        for i, items in enumerate(chunks):
            yield i, compute_chunk(items)

    def close(self):
        pass


class DaskExecutor:
    """Chunks as tasks on a Dask distributed cluster, results as they complete."""

    def __init__(self, scheduler: str):
        import logging
        try:
            from distributed import Client, LocalCluster
        except ImportError:  # pragma: no cover - pinned in requirements.txt
            raise ConfigError('--scheduler needs dask[distributed] (pip install -r requirements.txt)') \
                from None
        self.cluster = None
        self.scheduler = scheduler
        if scheduler.startswith('local:'):
            n = _workers(scheduler)
            # Loopback only, no dashboard: nothing listens beyond this machine.
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                        host='127.0.0.1', dashboard_address=None,
                                        silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
            self.description = f'Dask LocalCluster, {n} worker processes'
        else:
            if not scheduler.startswith(('tcp://', 'tls://', 'inproc://', 'ws://', 'wss://')):
                raise ConfigError(f'--scheduler {scheduler!r} is invalid; allowed: local:N or a Dask '
                                  'scheduler address such as tcp://HOST:PORT')
            logging.getLogger('distributed').setLevel(logging.CRITICAL)
            try:
                self.client = Client(scheduler, timeout='10s')
            except (OSError, TimeoutError, ValueError) as exc:
                reason = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
                raise ConfigError(f'--scheduler {scheduler}: cannot reach the Dask scheduler '
                                  f'({reason}); allowed: the address of a running scheduler, '
                                  'or local:N') from None
            n = len(self.client.scheduler_info().get('workers', {}))
            self.description = f'Dask scheduler {scheduler}, {n} workers'
        # Workers import the engine before the clock starts (as the serial path has it loaded).
        self.client.run(_warm_up)

    def imap(self, chunks):
        from distributed import as_completed
        futures = {}
        for i, items in enumerate(chunks):
            futures[self.client.submit(compute_chunk, items, pure=False)] = i
        try:
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
        finally:
            for fut in futures:
                if not fut.done():
                    fut.cancel()

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def _warm_up() -> bool:
    from .. import experiment, batch  # noqa: F401
    return True


def _workers(spec: str) -> int:
    text = spec.split(':', 1)[1]
    if not text.isdigit() or not 1 <= int(text) <= 256:
        raise ConfigError(f'--scheduler {spec!r} is invalid; allowed: local:N with N = 1..256 '
                          'worker processes, or a Dask scheduler address tcp://HOST:PORT')
    return int(text)


def make_executor(scheduler: str | None):
    """SerialExecutor, or a DaskExecutor connected now (ConfigError when unreachable)."""
    return SerialExecutor() if not scheduler else DaskExecutor(scheduler)


# ------------------------------------------------------------ chunks on disk
def chunk_name(items) -> str:
    return f'runs_{items[0][0]:06d}_{items[-1][0]:06d}.json'


def load_chunks(work: str, sweep: Sweep, warnings: list) -> dict:
    """{run index: entry} of the chunk files in ``work`` that belong to this sweep."""
    folder = os.path.join(work, CHUNKS)
    done: dict = {}
    if not os.path.isdir(folder):
        return done
    runs = sweep.runs
    for name in sorted(os.listdir(folder)):
        if not (name.startswith('runs_') and name.endswith('.json')):
            continue
        path = os.path.join(folder, name)
        try:
            with open(path, encoding='utf-8') as f:
                doc = json.load(f)
            if doc.get('sweep_hash') != sweep.hash:
                raise ValueError('another sweep')
            for e in doc['runs']:
                r = runs[e['run']]
                if (r.point, r.controller) != (e['point'], e['controller']):
                    raise ValueError(f'run {e["run"]} does not match')
                done[r.index] = e
        except (OSError, ValueError, KeyError, IndexError, TypeError) as exc:
            warnings.append(f'{path}: not a result of this sweep ({exc.__class__.__name__}: {exc}); '
                            'its runs are computed again')
    return done


def _chunks(todo, chunk_runs: int):
    """Runs in chunks of one controller each (the batch steps one law per group)."""
    by_ctrl: dict = {}
    for r in todo:
        by_ctrl.setdefault(r.controller, []).append(r)
    out = []
    for runs in by_ctrl.values():
        for i in range(0, len(runs), chunk_runs):
            out.append(runs[i:i + chunk_runs])
    return out


# ------------------------------------------------------------ progress
class Progress:
    """``runs done/total, run-steps/s, time left`` on one updating line (a terminal), else a
    line every 10 % or 30 s."""

    def __init__(self, label: str, total: int, steps_per_run: int, stream):
        self.label, self.total, self.k = label, total, steps_per_run
        self.stream = stream
        self.tty = hasattr(stream, 'isatty') and stream.isatty()
        self.t0 = time.monotonic()
        self.last_line = self.t0
        self.last_decile = -1

    def update(self, done: int) -> None:
        now = time.monotonic()
        dt = max(now - self.t0, 1e-9)
        rate = done * self.k / dt
        left = (self.total - done) * self.k / rate if rate > 0 else float('nan')
        pct = 100.0 * done / self.total if self.total else 100.0
        text = (f'{self.label}: {done}/{self.total} runs ({pct:.0f} %), '
                f'{rate / 1e6:.2f} M run-steps/s, {_clock(left)} left')
        if self.tty:
            bar = '#' * int(pct // 5) + '.' * (20 - int(pct // 5))
            self.stream.write(f'\r{self.label} [{bar}] {text[len(self.label) + 2:]}   ')
            if done >= self.total:
                self.stream.write('\n')
            self.stream.flush()
        elif int(pct // 10) > self.last_decile or now - self.last_line > 30 or done >= self.total:
            self.last_decile, self.last_line = int(pct // 10), now
            self.stream.write(text + '\n')
            self.stream.flush()


def _clock(s: float) -> str:
    if s != s or s == float('inf'):
        return '?'
    s = int(round(s))
    return f'{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}' if s >= 3600 else f'{s // 60}:{s % 60:02d}'


# ------------------------------------------------------------ the sweep
def run_sweep(sweep: Sweep, out: str, scheduler: str | None = None, resume: bool = False,
              overwrite: bool = False, verify: int = 0, domain_id: int | None = None,
              chunk_runs: int = DEFAULT_CHUNK_RUNS, stream=None) -> dict:
    """Compute every run that has no result yet, then write sweep.json, results.csv, the
    figures and report.md. Returns the sweep.json object. Raises ConfigError for bad input
    (before anything is written), SweepFailed when the sweep cannot be completed."""
    from . import report
    stream = stream or sys.stderr
    if isinstance(chunk_runs, bool) or not isinstance(chunk_runs, int) or chunk_runs < 1:
        raise ConfigError(f'--chunk-runs {chunk_runs!r} is invalid; allowed: an integer >= 1')
    if isinstance(verify, bool) or not isinstance(verify, int) or verify < 0:
        raise ConfigError(f'--verify {verify!r} is invalid; allowed: an integer >= 0')
    od = OutputDir(out, 'sweep', overwrite, marker={'sweep_hash': sweep.hash}, resume=resume).check()
    executor = make_executor(scheduler)   # an unreachable scheduler is refused before any output
    try:
        with od:
            summary = _run(sweep, od, executor, verify, domain_id, chunk_runs, stream, report)
            od.commit()
    finally:
        executor.close()
    summary['warnings'] = summary.get('warnings', []) + od.warnings
    return summary


def _run(sweep: Sweep, od: OutputDir, executor, verify, domain_id, chunk_runs, stream, report):
    started = time.monotonic()
    work = od.work
    warnings: list[str] = []
    os.makedirs(os.path.join(work, CHUNKS), exist_ok=True)
    if not os.path.exists(os.path.join(work, SWEEP_COPY)):
        with open(sweep.path, encoding='utf-8') as f:
            atomic_write(os.path.join(work, SWEEP_COPY), f.read())
    done = load_chunks(work, sweep, warnings)
    resumed = len(done)
    unstable = [r for r in sweep.runs if r.unstable and not sweep.allow_unstable]
    todo = [r for r in sweep.runs if r.index not in done and not (r.unstable and not sweep.allow_unstable)]
    K = sweep.n_steps
    print(f'sweep {sweep.name}: {len(sweep.points)} points x {len(sweep.controllers)} controllers = '
          f'{len(sweep.runs)} runs of {K} steps; {resumed} done before, {len(unstable)} unstable '
          f'(not run), {len(todo)} to compute, {executor.description}; output {od.path}',
          file=stream, flush=True)
    chunks = _chunks(todo, chunk_runs)
    payloads = [[(r.index, r.config) for r in c] for c in chunks]
    progress = Progress(f'sweep {sweep.name}', len(todo), K, stream)
    computed = steps = 0
    t_compute = time.monotonic()
    try:
        for i, result in executor.imap(payloads):
            items = chunks[i]
            by_index = {e['run']: e for e in result['runs']}
            entries = []
            for r in items:
                e = by_index[r.index]
                e.update(point=r.point, controller=r.controller)
                entries.append(e)
            atomic_write(os.path.join(work, CHUNKS, chunk_name(payloads[i])),
                         dump_json({'sweep_hash': sweep.hash, 'runs': entries}, indent=None) + '\n',
                         fsync=False)
            for e in entries:
                done[e['run']] = e
            computed += len(items)
            steps += result['run_steps']
            progress.update(computed)
    except KeyboardInterrupt:
        print(f'sweep {sweep.name}: interrupted after {computed} of {len(todo)} runs; the '
              f'{len(done)} finished runs are saved in {work} (continue with --resume)',
              file=stream, flush=True)
        raise
    except Exception as exc:  # noqa: BLE001 - a worker's failure, reported in one line
        raise SweepFailed(f'a chunk failed ({exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ""}); '
                          f'{len(done)} finished runs are saved in {work} (continue with --resume)') \
            from None
    compute_s = time.monotonic() - t_compute
    skipped = {r.index for r in unstable}
    missing = [r.index for r in sweep.runs if r.index not in done and r.index not in skipped]
    if missing:
        raise SweepFailed(f'{len(missing)} runs have no result (first: run {missing[0]}); '
                          f'continue with --resume')
    results = []
    for r in sweep.runs:
        if r.unstable and not sweep.allow_unstable:
            e = {'status': 'unstable', 'error': r.unstable, 'metrics': None}
        else:
            e = done[r.index]
        results.append({'point': r.point, 'controller': r.controller, 'params': r.params,
                        'status': e['status'], 'error': e.get('error'),
                        'unstable': r.unstable, 'metrics': e.get('metrics')})
    ran = sum(1 for r in results if r['status'] != 'unstable')
    summary = {
        'sweep': sweep.to_dict(),
        'execution': executor.description,
        'points': len(sweep.points),
        'controllers': list(sweep.controllers),
        'runs': len(results),
        'run_steps': ran * K,
        'computed_runs': computed,
        'resumed_runs': resumed,
        'unstable_runs': len(unstable),
        'diverged_runs': sum(1 for r in results if r['status'] == 'diverged'),
        'computed_run_steps': steps,
        'compute_time_s': compute_s,
        'run_steps_per_s': steps / compute_s if computed and compute_s > 0 else None,
        'results': results,
    }
    summary['comparison'] = report.compare(sweep, results)
    if verify:
        from .verify import verify_runs
        summary['verify'] = verify_runs(sweep, results, summary['comparison'], verify, work, od.path,
                                        domain_id, stream)
    summary['wall_time_s'] = time.monotonic() - started
    summary['warnings'] = warnings
    summary['figures'] = report.write_figures(sweep, summary, work)
    atomic_write(os.path.join(work, SWEEP_JSON), dump_json(summary) + '\n')
    atomic_write(os.path.join(work, RESULTS_CSV), results_csv(sweep, results))
    atomic_write(os.path.join(work, REPORT), report.render(sweep, summary))
    if summary.get('verify') and not summary['verify']['ok']:
        raise SweepFailed('verification through the graph failed: '
                          + '; '.join(summary['verify']['errors'])[:2000])
    return summary


def results_csv(sweep: Sweep, results: list) -> str:
    """One row per run: point, controller, status, the axis values, every metric per mode
    or actuator (``q_rms.1`` is mode 1), and the scalars the report compares."""
    from .report import scalars, SCALARS
    axes = list(sweep.axis_values)
    extra = sorted({k for r in results for k in r['params'] if k not in axes})
    metric_cols = []
    for r in results:
        if r['metrics']:
            for name, vals in r['metrics'].items():
                metric_cols += [f'{name}.{i + 1}' for i in range(len(vals))]
            break
    metric_cols = list(dict.fromkeys(metric_cols))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow(['point', 'controller', 'status'] + axes + extra + list(SCALARS) + metric_cols)
    for r in results:
        m = r['metrics'] or {}
        s = scalars(m) if m else {}
        row = [r['point'], r['controller'], r['status']]
        row += [_cell(r['params'].get(a)) for a in axes + extra]
        row += [_cell(s.get(k)) for k in SCALARS]
        for col in metric_cols:
            name, _, i = col.rpartition('.')
            vals = m.get(name) or []
            row.append(_cell(vals[int(i) - 1] if int(i) <= len(vals) else None))
        w.writerow(row)
    return buf.getvalue()


def _cell(v):
    if v is None:
        return ''
    if isinstance(v, list):
        return json.dumps(jsonable(v))
    if isinstance(v, float):
        return repr(v)
    return v

"""`smartbeam sweep`: a parameter sweep on the batched engine (serial or Dask), with its report."""
from __future__ import annotations

import os
import sys

PROG = 'smartbeam sweep'


def register(subparsers):
    from ..sweep import DEFAULT_CHUNK_RUNS, DEFAULT_OUT_DIR
    p = subparsers.add_parser(
        'sweep', help='run a parameter sweep in-process (batched) and map PSMC+AAC against PD',
        description='Run every point of a sweep file (config/sweep_<name>.yaml or a path; schema in '
                    'smartbeam_ros/sweep/spec.py) with each of its controllers on the batched '
                    'in-process engine (each run equals smartbeam simulate with the same parameters), '
                    'serially or on a Dask cluster, and write OUT/sweep.json (every run\'s metrics), '
                    'OUT/results.csv, the maps and, last, OUT/report.md with the verdict. Results are '
                    'saved as chunks complete; --resume computes only what is missing.')
    p.add_argument('sweep', metavar='FILE', help='sweep file or name')
    p.add_argument('--out', default=None, metavar='DIR',
                   help=f'output directory (default {DEFAULT_OUT_DIR}/<name>)')
    p.add_argument('--scheduler', default=None, metavar='ADDRESS|local:N',
                   help='run the chunks on Dask: local:N starts a LocalCluster of N worker processes '
                        '(loopback only), tcp://HOST:PORT uses a running scheduler (its workers need '
                        'smartbeam_ros installed); default: serially in this process')
    p.add_argument('--resume', action='store_true',
                   help='continue an interrupted sweep in --out (the same sweep: its marker records '
                        'the hash); only the missing runs are computed')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing --out sweep output (nothing else); the new one replaces it '
                        'only when complete')
    p.add_argument('--verify', type=int, default=0, metavar='K',
                   help='rerun K points (the best, the worst and random ones) through the ROS 2 graph in '
                        'lockstep and check that they equal the in-process results')
    p.add_argument('--domain-id', type=int, default=None, metavar='N',
                   help='ROS_DOMAIN_ID for --verify (default: the environment\'s)')
    p.add_argument('--allow-unstable', action='store_true',
                   help='also run points whose sampled loop is unstable (listed as unstable otherwise)')
    p.add_argument('--chunk-runs', type=int, default=DEFAULT_CHUNK_RUNS, metavar='N',
                   help=f'runs per chunk, the unit of work and of saving (default {DEFAULT_CHUNK_RUNS})')
    p.add_argument('--json', action='store_true', help='print sweep.json to stdout')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..formatting import dump_json
    from ..outputs import OutputError
    from ..params import ConfigError
    from ..sweep import DEFAULT_OUT_DIR, REPORT, SweepFailed, load_sweep, run_sweep
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise ConfigError(f'--domain-id {args.domain_id} is invalid; allowed: 0..232')
    if args.resume and args.overwrite:
        raise ConfigError('--resume and --overwrite contradict each other; allowed: one of them')
    sweep = load_sweep(args.sweep, allow_unstable=args.allow_unstable or None)
    out = args.out or os.path.join(DEFAULT_OUT_DIR, sweep.name)
    try:
        summary = run_sweep(sweep, out, scheduler=args.scheduler, resume=args.resume,
                            overwrite=args.overwrite, verify=args.verify, domain_id=args.domain_id,
                            chunk_runs=args.chunk_runs)
    except SweepFailed as exc:
        raise OutputError(f'sweep {sweep.name} incomplete: {exc}') from None
    for warning in summary.get('warnings', ()):
        print(f'{PROG}: warning: {warning}', file=sys.stderr)
    done = summary['runs'] - summary['unstable_runs']
    rate = summary['run_steps_per_s']
    print(f'sweep {sweep.name}: {summary["runs"]} runs ({summary["computed_runs"]} computed, '
          f'{summary["resumed_runs"]} resumed, {summary["unstable_runs"]} unstable not run, '
          f'{summary["diverged_runs"]} diverged), {done} with results'
          + (f', {rate / 1e6:.2f} M run-steps/s' if rate else '')
          + f'; report: {os.path.join(os.path.abspath(out), REPORT)}', file=sys.stderr)
    if summary['comparison'].get('available'):
        print(f'verdict: {summary["comparison"]["verdict"]}', file=sys.stderr)
    if args.json:
        print(dump_json(summary))
    return 0

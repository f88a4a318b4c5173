"""`smartbeam simulate`: the in-process loop (the oracle the ROS graph is checked against)."""
from __future__ import annotations

import sys

from ..formatting import dump_json
from .common import add_run_arguments, check_stable, config_from_args, print_metrics


def register(subparsers):
    p = subparsers.add_parser(
        'simulate', help='run one experiment in-process and print its metrics',
        description='Run the plant, controller and disturbance in one process with the exact '
                    'ZOH loop (docs/architecture.md) and print the metrics; --out records the '
                    'run as a bag with the same topics as the ROS graph.')
    add_run_arguments(p)
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--out', metavar='DIR', help='record the run as a bag directory')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing --out bag written by smartbeam (nothing else)')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..experiment import run_in_process
    from ..outputs import OutputDir
    cfg = config_from_args(args)
    check_stable(cfg, args.allow_unstable, 'simulate')
    if args.out:
        # The bag is built where `out` says and put in place only when complete.
        with OutputDir(args.out, 'bag', args.overwrite, create=False) as out:
            result = run_in_process(cfg, out.work, source='simulate')
            out.commit()
        for warning in out.warnings:
            print(f'smartbeam simulate: warning: {warning}', file=sys.stderr)
    else:
        result = run_in_process(cfg, None, source='simulate')
    from ..analysis import switched_label
    report = {'controller': switched_label(cfg.controller, result.events), 'disturbance': cfg.disturbance,
              'sample_rate': cfg.sample_rate, 'duration': cfg.duration, 'metrics': result.metrics,
              'events': result.events, 'segments': result.segments}
    if args.out:
        report['bag'] = out.path
    if args.json:
        print(dump_json(report))
    else:
        print_metrics(report, sys.stdout)
        if args.out:
            print(f'bag: {out.path}')
    return 0

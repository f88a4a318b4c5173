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
    p.add_argument('--overwrite', action='store_true', help='replace an existing --out directory')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..experiment import run_in_process
    from ..outputs import prepare_output
    cfg = config_from_args(args)
    check_stable(cfg, args.allow_unstable, 'simulate')
    out = prepare_output(args.out, args.overwrite) if args.out else None
    result = run_in_process(cfg, out, source='simulate')
    report = {'controller': cfg.controller, 'disturbance': cfg.disturbance,
              'sample_rate': cfg.sample_rate, 'duration': cfg.duration, 'metrics': result.metrics}
    if out:
        report['bag'] = out
    if args.json:
        print(dump_json(report))
    else:
        print_metrics(report, sys.stdout)
        if out:
            print(f'bag: {out}')
    return 0

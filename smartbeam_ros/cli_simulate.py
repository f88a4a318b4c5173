"""`smartbeam simulate`: the in-process loop (the oracle the ROS graph is checked against)."""
from __future__ import annotations

import sys

from .cli_common import (add_run_arguments, check_stable, config_from_args, dump_json,
                         prepare_output, print_metrics)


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


def simulate_config(cfg):
    """Run a RunConfig in-process: (SimResult, metrics dict)."""
    from .metrics import compute_metrics
    from .simulation import simulate
    dist = cfg.build_disturbance()
    result = simulate(cfg.build_plant(), cfg.build_controller(), dist, cfg.sample_rate, cfg.duration)
    metrics = compute_metrics(result.t, result.q, result.v_a, dist.describe(), cfg.voltage_limit())
    return result, metrics


def run(args) -> int:
    cfg = config_from_args(args)
    check_stable(cfg, args.allow_unstable, 'simulate')
    out = prepare_output(args.out, args.overwrite) if args.out else None
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)  # overflow of a diverging run
        result, metrics = simulate_config(cfg)
    report = {'controller': cfg.controller, 'disturbance': cfg.disturbance,
              'sample_rate': cfg.sample_rate, 'duration': cfg.duration, 'metrics': metrics}
    if out:
        from .recording import write_simulation_bag
        write_simulation_bag(result, out, cfg.to_dict('simulate'))
        report['bag'] = out
    if args.json:
        print(dump_json(report))
    else:
        print_metrics(report, sys.stdout)
        if out:
            print(f'bag: {out}')
    return 0

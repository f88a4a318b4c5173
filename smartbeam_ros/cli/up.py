"""`smartbeam up`: the four nodes started once and kept up, for `smartbeam run --attach`."""
from __future__ import annotations

import sys
import time


def register(subparsers):
    from .common import add_run_arguments
    p = subparsers.add_parser(
        'up', help='start the graph (plant, controller, disturbance, recorder) and keep it up',
        description='Start plant_node, controller_node, disturbance_node and recorder_node once, '
                    'inactive (autostart false), and keep them up until Ctrl-C; each `smartbeam '
                    'run --attach` then runs one experiment on them (docs/graph.md). The mode, '
                    'rate, beam and the nodes\' loop settings given here are fixed for the '
                    "graph's life; everything else is each run's. A node that exits is reported "
                    'and ends the graph (exit 1). Discovery stays on localhost unless '
                    'ROS_AUTOMATIC_DISCOVERY_RANGE is set.')
    add_run_arguments(p, with_mode=True)
    p.add_argument('--domain-id', type=int, default=None, metavar='N',
                   help="ROS_DOMAIN_ID for the graph (default: the environment's)")
    p.add_argument('--keep-logs', metavar='DIR', default=None,
                   help='write the node logs into DIR (default: a temporary directory, removed)')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..livegraph import LiveGraph, NODES
    from .common import config_from_args
    cfg = config_from_args(args)
    with LiveGraph(args.domain_id, keep_logs=args.keep_logs) as live:
        live.start(cfg)
        domain = args.domain_id if args.domain_id is not None else 'of the environment'
        print(f'graph up (ROS domain {domain}): {", ".join(NODES)}; {cfg.mode} at '
              f'{cfg.sample_rate:g} Hz. Run experiments on it with: smartbeam run --attach --out DIR '
              '[--controller ...] [--disturbance ...] [--event ...]; Ctrl-C stops it.', flush=True)
        try:
            while True:
                time.sleep(0.5)
                dead = live._dead()
                if dead:
                    print(f'smartbeam up: error: {dead}; the graph is stopped', file=sys.stderr)
                    return 1
        except KeyboardInterrupt:
            print('smartbeam up: stopping the graph', file=sys.stderr)
    return 0

"""`smartbeam run`: one experiment through the ROS 2 graph (four node processes), recorded."""
from __future__ import annotations

import os
import sys

from ..formatting import dump_json, progress_printer
from .common import add_run_arguments, check_stable, config_from_args, print_metrics


def register(subparsers):
    p = subparsers.add_parser(
        'run', help='run one experiment through the ROS 2 graph and record it',
        description='Start plant_node, controller_node, disturbance_node and recorder_node as '
                    'separate processes (their installed executables, as ros2 run would), run '
                    'the experiment, stop every process, and leave a complete bag in --out. '
                    'Discovery stays on localhost unless ROS_AUTOMATIC_DISCOVERY_RANGE is set.')
    add_run_arguments(p, with_mode=True)
    p.add_argument('--out', metavar='DIR', required=True, help='bag directory to create')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing --out bag written by smartbeam (nothing else)')
    p.add_argument('--domain-id', type=int, default=None, metavar='N',
                   help='ROS_DOMAIN_ID for the graph (default: the environment\'s)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--keep-logs', metavar='DIR', default=None,
                   help='keep the node logs in DIR (default: removed after a good run)')
    p.add_argument('--attach', action='store_true',
                   help='run on a graph that is already up (smartbeam up, or the four nodes started '
                        'with autostart:=false) instead of starting one; its read-only values (mode, '
                        'rate, beam) must be the run\'s')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..experiment import run_through_graph
    from ..outputs import OutputDir
    cfg = config_from_args(args)
    check_stable(cfg, args.allow_unstable, 'run')
    show = None if args.json else progress_printer(f'{cfg.controller}/{cfg.disturbance}', sys.stderr)
    # Refused before any node starts; the recorder creates the bag in out.work,
    # which is put in place only when the run is complete.
    with OutputDir(args.out, 'bag', args.overwrite, create=False) as out:
        if args.attach:
            from ..livegraph import LiveGraph
            with LiveGraph(args.domain_id) as live:
                live.attach(cfg)
                result = live.run(cfg, out.work, show)
        else:
            result = run_through_graph(cfg, out.work, args.domain_id, show, args.keep_logs,
                                       allow_unstable=args.allow_unstable)
        if result.ok:
            out.commit()
        else:
            out.abandon()
    report = result.to_dict()
    report['bag'] = out.path if result.ok else (out.work if os.path.isdir(out.work) else None)
    if args.json:
        print(dump_json(report))
    else:
        if result.metrics:
            print_metrics(report, sys.stdout)
        if result.realtime:
            rt = result.realtime
            print(f"real time: {rt.get('deadline_misses', 0)} deadline misses in {rt.get('steps')} "
                  f"samples ({100 * rt.get('deadline_miss_fraction', 0.0):.2f} %), latency p50 "
                  f"{rt.get('latency_us_p50', float('nan')):.0f} us, p99 "
                  f"{rt.get('latency_us_p99', float('nan')):.0f} us")
        if report['bag']:
            state = {True: 'complete', False: 'INCOMPLETE', None: 'not checked'}[result.complete]
            print(f'bag: {report["bag"]} ({state}{", truncated" if result.truncated else ""})')
    for warning in result.warnings + out.warnings:
        print(f'smartbeam run: warning: {warning}', file=sys.stderr)
    for err in result.errors:
        print(f'smartbeam run: error: {err}', file=sys.stderr)
    if not result.ok and out.note:
        print(f'smartbeam run: error: run incomplete; {out.note}', file=sys.stderr)
    return 0 if result.ok else 1

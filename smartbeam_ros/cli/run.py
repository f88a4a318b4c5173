"""`smartbeam run`: one experiment through the ROS 2 graph (four node processes), recorded."""
from __future__ import annotations

import os
import sys

from ..formatting import dump_json, progress_printer
from ..node_params import LIVE_DEFAULT_PORT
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
    live = p.add_argument_group('live view', 'watch the run in the Foxglove app (live_node: Foxglove '
                                'WebSocket protocol, read-only, rate-bounded; layout '
                                'config/foxglove_layout.json)')
    live.add_argument('--live', action='store_true',
                      help='also serve the graph\'s topics live on ws://HOST:PORT')
    live.add_argument('--live-host', default='127.0.0.1', metavar='HOST',
                      help='address to serve on (default 127.0.0.1: this machine only)')
    live.add_argument('--live-port', type=int, default=None, metavar='PORT',
                      help=f'TCP port (default {LIVE_DEFAULT_PORT}; 0: any free port, printed)')
    live.add_argument('--live-rate', type=float, default=None, metavar='HZ',
                      help='most messages per topic and second (default 50)')
    p.set_defaults(handler=run)
    return p


def live_options(args) -> dict | None:
    """live_node's options from --live-*, checked as the node checks them (one-line errors)."""
    from ..node_params import LIVE_NODE, node_table
    given = {'--live-host': args.live_host != '127.0.0.1', '--live-port': args.live_port is not None,
             '--live-rate': args.live_rate is not None}
    if not args.live:
        extra = [name for name, set_ in given.items() if set_]
        if extra:
            from ..params import ConfigError
            raise ConfigError(f'{extra[0]} is invalid without --live; allowed: --live {extra[0]} ...')
        return None
    if getattr(args, 'attach', False):
        from ..params import ConfigError
        # The graph that stays up is not this command's to extend: a live view beside it is
        # started by hand (it serves whatever runs on the graph).
        raise ConfigError('--live is invalid with --attach; allowed: --live on a graph this command '
                          'starts, or live_node started beside the attached graph '
                          '(ros2 run smartbeam_ros live_node)')
    table = node_table(LIVE_NODE)
    options = {'host': args.live_host,
               'port': LIVE_DEFAULT_PORT if args.live_port is None else args.live_port}
    if args.live_rate is not None:
        options['max_rate_hz'] = args.live_rate
    option_of = {'host': '--live-host', 'port': '--live-port', 'max_rate_hz': '--live-rate'}
    for name, value in options.items():
        options[name] = table[name].validate(value, option_of[name])
    return options


def run(args) -> int:
    from ..experiment import run_through_graph
    from ..outputs import OutputDir
    cfg = config_from_args(args)
    check_stable(cfg, args.allow_unstable, 'run')
    live = live_options(args)
    show = None if args.json else progress_printer(f'{cfg.controller}/{cfg.disturbance}', sys.stderr)

    def on_live(url: str) -> None:
        # stderr: stdout carries the metrics (or the JSON)
        from urllib.parse import quote
        print(f'smartbeam run: live view on {url} (Foxglove: open a "Foxglove WebSocket" connection '
              f'to it, or https://app.foxglove.dev/?ds=foxglove-websocket&ds.url={quote(url, safe="")}; '
              'layout: config/foxglove_layout.json)', file=sys.stderr, flush=True)
    # Refused before any node starts; the recorder creates the bag in out.work,
    # which is put in place only when the run is complete.
    with OutputDir(args.out, 'bag', args.overwrite, create=False) as out:
        if args.attach:
            from ..livegraph import LiveGraph
            with LiveGraph(args.domain_id) as graph:
                graph.attach(cfg)
                result = graph.run(cfg, out.work, show)
        else:
            result = run_through_graph(cfg, out.work, args.domain_id, show, args.keep_logs,
                                       allow_unstable=args.allow_unstable, live=live, on_live=on_live)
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
                  f"{rt.get('latency_us_p99', float('nan')):.0f} us; samples published "
                  f"{rt.get('publish_late_us_p50', float('nan')):.0f} us (p50), "
                  f"{rt.get('publish_late_us_p99', float('nan')):.0f} us (p99) after their time")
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

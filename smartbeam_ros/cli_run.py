"""`smartbeam run`: one experiment through the ROS 2 graph (four node processes), recorded."""
from __future__ import annotations

import sys

from .cli_common import (add_run_arguments, check_stable, config_from_args, dump_json,
                         prepare_output, print_metrics)


def register(subparsers):
    p = subparsers.add_parser(
        'run', help='run one experiment through the ROS 2 graph and record it',
        description='Start plant_node, controller_node, disturbance_node and recorder_node as '
                    'separate processes (their installed executables, as ros2 run would), run '
                    'the experiment, stop every process, and leave a complete bag in --out. '
                    'Discovery stays on localhost unless ROS_AUTOMATIC_DISCOVERY_RANGE is set.')
    add_run_arguments(p, with_mode=True)
    p.add_argument('--out', metavar='DIR', required=True, help='bag directory to create')
    p.add_argument('--overwrite', action='store_true', help='replace an existing --out directory')
    p.add_argument('--domain-id', type=int, default=None, metavar='N',
                   help='ROS_DOMAIN_ID for the graph (default: the environment\'s)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--keep-logs', metavar='DIR', default=None,
                   help='keep the node logs in DIR (default: removed after a good run)')
    p.set_defaults(handler=run)
    return p


def progress_printer(label: str, stream=sys.stderr):
    """A one-line progress display for a terminal (plain lines otherwise)."""
    last = {'pct': -1, 'quarter': -1}
    tty = stream.isatty()

    def show(k: int, n: int):
        pct = int(100 * k / n) if n else 0
        if pct == last['pct']:
            return
        last['pct'] = pct
        if tty:
            bar = '#' * (pct // 5) + '.' * (20 - pct // 5)
            stream.write(f'\r{label} [{bar}] {pct:3d}% ({k}/{n} steps)')
            if k >= n:
                stream.write('\n')
            stream.flush()
        elif pct // 25 > last['quarter']:  # plain lines: one per quarter reached
            last['quarter'] = pct // 25
            stream.write(f'{label}: {pct}% ({k}/{n} steps)\n')
            stream.flush()
    return show


def run_and_analyze(cfg, out, domain_id=None, progress=None, keep_logs=None):
    from .analysis import analyze_bags
    from .graph import run_graph
    status = run_graph(cfg, out, domain_id=domain_id, progress=progress, keep_logs=keep_logs)
    report = {'controller': cfg.controller, 'disturbance': cfg.disturbance, 'mode': cfg.mode,
              'sample_rate': cfg.sample_rate, 'duration': cfg.duration, 'bag': out,
              'ok': status['ok'], 'errors': status['errors'], 'warnings': status.get('warnings', []),
              'wall_time_s': status['wall_time_s']}
    try:
        analysis = analyze_bags([out])
        runs = analysis['runs'] if isinstance(analysis, dict) else analysis.to_dict()['runs']
        if runs:
            report['metrics'] = runs[0].get('metrics')
            report['truncated'] = runs[0].get('truncated', False)
            if runs[0].get('realtime'):
                report['realtime'] = runs[0]['realtime']
    except Exception as exc:  # the bag may be missing when a node failed early
        report['errors'].append(f'analysis of {out} failed: {exc}')
        report['ok'] = False
    return report


def run(args) -> int:
    cfg = config_from_args(args)
    check_stable(cfg, args.allow_unstable, 'run')
    out = prepare_output(args.out, args.overwrite)
    show = None if args.json else progress_printer(f'{cfg.controller}/{cfg.disturbance}')
    report = run_and_analyze(cfg, out, args.domain_id, show, args.keep_logs)
    if args.json:
        print(dump_json(report))
    else:
        if report.get('metrics'):
            print_metrics(report, sys.stdout)
        print(f'bag: {out}')
    for warning in report['warnings']:
        print(f'smartbeam run: warning: {warning}', file=sys.stderr)
    for err in report['errors']:
        print(f'smartbeam run: error: {err}', file=sys.stderr)
    return 0 if report['ok'] else 1

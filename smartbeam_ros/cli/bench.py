"""`smartbeam bench`: throughput and real-time latency of the graph (smartbeam_ros.bench)."""
from __future__ import annotations

from ..formatting import dump_json


def register(subparsers):
    p = subparsers.add_parser(
        'bench', help='measure graph throughput and real-time latency',
        description='Measure, in one run: the bare rclpy ping-pong between two processes (the '
                    'transport baseline, on the wait set the nodes use and on rclpy\'s executor), '
                    'lockstep throughput of the full graph with recording, '
                    'real-time mode at 1 kHz and 2 kHz, the 1 kHz run flooded by a foreign node, '
                    'the live view\'s effect on the 1 kHz '
                    'deadline misses (the same run with live_node and a WebSocket client), '
                    'a graph that stays up (overhead per run), a cold smartbeam run to its first '
                    'sample, the paper study, and the batched in-process '
                    'engine of smartbeam sweep (serial and on a Dask LocalCluster of 2 workers); '
                    'then which targets were met. Exit 1 when a run it measured did not complete.')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--lockstep-steps', type=int, default=20000, metavar='N')
    p.add_argument('--realtime-seconds', type=float, default=20.0, metavar='S')
    p.add_argument('--domain-id', type=int, default=None, metavar='N')
    p.add_argument('--live-pairs', type=int, default=1, metavar='N',
                   help='1 kHz real-time runs without and with the live view and a client, in '
                        'alternating pairs (default 1)')
    p.add_argument('--batch-only', action='store_true',
                   help='only the batched engine (key batch): no graph runs')
    p.add_argument('--batch-runs', type=int, default=2000, metavar='N',
                   help='runs per controller for the batched engine (default 2000)')
    p.add_argument('--no-study', action='store_true',
                   help='leave out the paper study (about a minute)')
    p.set_defaults(handler=_run)
    return p


def _run(args) -> int:
    from ..bench import format_results, run_bench
    from ..params import ConfigError
    if args.lockstep_steps < 100:
        raise ConfigError(f'--lockstep-steps {args.lockstep_steps} is invalid; allowed: >= 100')
    if not args.realtime_seconds > 0:
        raise ConfigError(f'--realtime-seconds {args.realtime_seconds!r} is invalid; allowed: > 0')
    if not 1 <= args.live_pairs <= 20:
        raise ConfigError(f'--live-pairs {args.live_pairs} is invalid; allowed: 1 .. 20')
    if args.batch_runs < 10:
        raise ConfigError(f'--batch-runs {args.batch_runs} is invalid; allowed: >= 10')
    from ..locations import check_domain_id
    if args.domain_id is not None:
        check_domain_id(args.domain_id)
    r = run_bench(args.lockstep_steps, args.realtime_seconds, args.domain_id,
                  live_pairs=args.live_pairs, graph=not args.batch_only, batch_runs=args.batch_runs,
                  study=not args.no_study)
    print(dump_json(r) if args.json else format_results(r))
    if r.get('incomplete'):
        import sys
        print('smartbeam bench: error: not complete: ' + ', '.join(r['incomplete']), file=sys.stderr)
        return 1
    return 0

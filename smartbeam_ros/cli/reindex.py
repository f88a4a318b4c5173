"""`smartbeam reindex BAG [--json]`: rebuild the summary, index and metadata.yaml of a bag
whose recorder did not close (what `ros2 bag reindex` does)."""
from __future__ import annotations

import sys

from ..formatting import dump_json

PROG = 'smartbeam reindex'


def register(subparsers):
    p = subparsers.add_parser(
        'reindex', help="repair a bag whose recorder crashed (as ros2 bag reindex)",
        description='Rebuild the MCAP summary, index and metadata.yaml of a bag whose recorder '
                    'was killed or stopped by a full disk, so that rosbag2 and MCAP readers open '
                    'it with every complete chunk; damaged ranges are skipped and reported. The '
                    'repaired file is written beside the original, read back and verified, and '
                    'only then replaces it; the original bytes are kept as <file>.mcap.orig '
                    'unless the repair only appended to them. Exit status 0: repaired or nothing '
                    'to do; 1: could not repair (one line why; the original data is kept); 2: not a bag.')
    p.add_argument('bag', metavar='BAG', help='bag directory (the one holding the .mcap file)')
    p.add_argument('--json', action='store_true',
                   help='print the report as JSON (action, chunks, messages, topics, skipped, '
                        'messages_lost, truncated, tail_cut, original, notes)')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    """Handler: 0 repaired or nothing to do, 1 could not repair, 2 bad input (one line)."""
    from ..bag.errors import BagError
    from ..bag.reindex import ReindexError, reindex

    try:
        report = reindex(args.bag)
    except BagError as exc:
        code = 1 if isinstance(exc, ReindexError) else 2
        line = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        print(f'{PROG}: error: {line}', file=sys.stderr)
        if args.json:
            print(dump_json({'bag': args.bag, 'action': 'failed', 'error': line, 'exit_code': code}))
        return code
    except Exception as exc:  # noqa: BLE001 - never a traceback; the bag is left as it was
        line = f'{args.bag}: reindex failed ({exc.__class__.__name__}: {exc})'.splitlines()[0]
        print(f'{PROG}: error: {line}', file=sys.stderr)
        return 1
    if args.json:
        print(dump_json(report.to_dict()))
    else:
        print(report)
    return 0

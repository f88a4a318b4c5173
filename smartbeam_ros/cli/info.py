"""`smartbeam info BAG [BAG ...] [--json]`: what `ros2 bag info` shows, and the run's own facts."""
from __future__ import annotations

import sys

from ..formatting import dump_json

PROG = 'smartbeam info'


def register(subparsers):
    p = subparsers.add_parser(
        'info', help='summary of a bag: topics, counts, rates, time span, and the run',
        description='Print what `ros2 bag info` shows (files, size, storage, distro, duration, '
                    'start and end, message counts, rates and types per topic) and the run\'s own '
                    'facts: controller, disturbance, mode, sample rate, the plant\'s status, whether '
                    'the recording is complete and why not, the recorder\'s own check, real-time '
                    'statistics, timed parameter changes (events). A directory that is not a bag '
                    'stands for every bag below it. Exit status 2 when a path is no bag, 1 when a '
                    'recording is incomplete.')
    p.add_argument('bags', nargs='+', metavar='BAG', help='bag directory, .mcap file, or a directory of bags')
    p.add_argument('--json', action='store_true', help='print {"bags": [{...}], "problems": [...]}')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..analysis import one_line
    from ..bag import BagError
    from ..baginfo import bag_info, exit_code, format_text
    from ..recordings import find_bags
    paths, problems = find_bags(args.bags)
    errors = [p.message for p in problems]
    infos = []
    for path in paths:
        try:
            infos.append(bag_info(path))
        except BagError as exc:
            errors.append(one_line(exc))
        except Exception as exc:  # noqa: BLE001 - one bad bag must not hide the others
            errors.append(f'{path}: cannot be read ({exc.__class__.__name__}: {one_line(exc)})')
    for info in infos:
        for w in info['warnings']:
            print(f'{PROG}: warning: {w}', file=sys.stderr)
    for e in errors:
        print(f'{PROG}: error: {e}', file=sys.stderr)
    if args.json:
        print(dump_json({'bags': infos, 'errors': errors}))
    else:
        print('\n\n'.join(format_text(i) for i in infos))
    return exit_code(infos, len(errors))

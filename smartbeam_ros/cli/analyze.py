"""`smartbeam analyze BAG [BAG ...] [--json] [--out DIR]`: metrics and figures from bags."""
from __future__ import annotations

import sys

from ..formatting import dump_json

PROG = 'smartbeam analyze'


def register(subparsers):
    p = subparsers.add_parser(
        'analyze', help='metrics, table and figures from recorded bags',
        description='Read bags (from `smartbeam simulate --out`, `smartbeam run` or any '
                    'rosbag2 MCAP recording of the beam topics; a directory that is not a bag '
                    'stands for every bag below it, e.g. a study\'s output), compute the run '
                    'metrics with the same code as `smartbeam simulate`, print a table (or '
                    '--json), and with --out write metrics.md, metrics.json and PNG figures per '
                    'disturbance (modal displacements, deflection in um at points, actuator and '
                    'sensor voltages, PSDs) and of the plant (open-loop and closed-loop frequency '
                    'responses, mode shapes). A recording of a replay (no /beam/modal_state) gets '
                    'sensor and actuator metrics only. Exit status 2 when any bag is unusable; '
                    'the others are still analysed.')
    p.add_argument('bags', nargs='+', metavar='BAG',
                   help='bag directory, .mcap file, or a directory of bags')
    p.add_argument('--json', action='store_true',
                   help='print {"runs": [{"bag", "controller", "disturbance", "metrics", ...}]}')
    p.add_argument('--out', metavar='DIR',
                   help='write the table, metrics JSON and figures into this new directory')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing --out directory written by smartbeam analyze (nothing '
                        'else); it is replaced only when the analysis is complete')
    p.add_argument('--frf-x', type=float, default=None, metavar='X',
                   help='position along the beam of the frequency responses, m (default 0.3 L)')
    p.add_argument('--points', type=float, nargs='+', default=None, metavar='X',
                   help='positions along the beam of the deflection plots and spectra, m '
                        '(default: the patch centres and mid-span)')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    """Handler: 0 when every bag was usable, 2 otherwise, 1 when the outputs could not be
    written; problems go to stderr, one line each."""
    import math
    from ..analysis import markdown_table, segments_table
    from ..outputs import OutputDir, relocate
    from ..params import ConfigError
    from ..figures import worker_count
    from ..recordings import analyze_bags

    for x in args.points or ():
        if not (math.isfinite(x) and x >= 0.0):
            raise ConfigError(f'--points {x!r} is invalid; allowed: positions along the beam, '
                              '>= 0 m (at most its length)')

    out = None
    if args.out:
        # The analysis replaces an old one (or is put in place) only when it is complete.
        with OutputDir(args.out, 'analysis', args.overwrite) as out:
            result = analyze_bags(args.bags, out_dir=out.work, frf_x=args.frf_x, final_dir=out.path,
                                  points=args.points, workers=worker_count())
            if result.exit_code == 0:
                out.commit()
            else:
                out.abandon()
                # Name the files where they are, not where they would have gone.
                result.outputs = [relocate(p, out.path, out.work) for p in result.outputs]
    else:
        result = analyze_bags(args.bags, frf_x=args.frf_x, points=args.points)
    for problem in result.problems:
        print(f'{PROG}: {problem.line()}', file=sys.stderr)
    if out is not None:
        for warning in out.warnings:
            print(f'{PROG}: warning: {warning}', file=sys.stderr)
        if out.state == 'abandoned' and (out.replacing or result.write_error) and out.note:
            print(f'{PROG}: error: analysis incomplete; {out.note}', file=sys.stderr)
    if args.json:
        print(dump_json(result.to_dict()))
    else:
        if result.runs:
            sys.stdout.write(markdown_table(result.runs))
            segments = segments_table(result.runs)
            if segments:
                sys.stdout.write('\nBetween parameter switches:\n' + segments)
        for path in result.outputs:
            print(f'wrote {path}')
    return result.exit_code

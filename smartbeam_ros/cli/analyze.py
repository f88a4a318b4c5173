"""`smartbeam analyze BAG [BAG ...] [--json] [--out DIR]`: metrics and figures from bags."""
from __future__ import annotations

import sys

from ..formatting import dump_json

PROG = 'smartbeam analyze'


def register(subparsers):
    p = subparsers.add_parser(
        'analyze', help='metrics, table and figures from recorded bags',
        description='Read bags (from `smartbeam simulate --out`, `smartbeam run` or any '
                    'rosbag2 MCAP recording of the beam topics), compute the run metrics with '
                    'the same code as `smartbeam simulate`, print a table (or --json), and with '
                    '--out write metrics.md, metrics.json and PNG figures (modal displacements '
                    'and actuator voltages per disturbance, frequency response, mode shapes). '
                    'Exit status 2 when any bag is unusable; the others are still analysed.')
    p.add_argument('bags', nargs='+', metavar='BAG', help='bag directory or .mcap file')
    p.add_argument('--json', action='store_true',
                   help='print {"runs": [{"bag", "controller", "disturbance", "metrics", ...}]}')
    p.add_argument('--out', metavar='DIR',
                   help='write the table, metrics JSON and figures into this new directory')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing --out directory written by smartbeam analyze (nothing '
                        'else); it is replaced only when the analysis is complete')
    p.add_argument('--frf-x', type=float, default=None, metavar='X',
                   help='position along the beam of the frequency response, m (default 0.3 L)')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    """Handler: 0 when every bag was usable, 2 otherwise, 1 when the outputs could not be
    written; problems go to stderr, one line each."""
    from ..analysis import markdown_table, segments_table
    from ..outputs import OutputDir, relocate
    from ..recordings import analyze_bags

    out = None
    if args.out:
        # The analysis replaces an old one (or is put in place) only when it is complete.
        with OutputDir(args.out, 'analysis', args.overwrite) as out:
            result = analyze_bags(args.bags, out_dir=out.work, frf_x=args.frf_x, final_dir=out.path)
            if result.exit_code == 0:
                out.commit()
            else:
                out.abandon()
                # Name the files where they are, not where they would have gone.
                result.outputs = [relocate(p, out.path, out.work) for p in result.outputs]
    else:
        result = analyze_bags(args.bags, frf_x=args.frf_x)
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

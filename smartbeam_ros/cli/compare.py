"""`smartbeam compare A B [...] [--json] [--out DIR]`: runs side by side, with every difference."""
from __future__ import annotations

import os
import sys

from ..formatting import dump_json

PROG = 'smartbeam compare'


def register(subparsers):
    p = subparsers.add_parser(
        'compare', help='compare runs: per-metric differences, and figures overlaid',
        description='Read two or more bags (as `smartbeam analyze` reads them; a directory that '
                    'is not a bag stands for every bag below it) and print one table: every metric '
                    'per mode, actuator or sensor in each run and, for B, C, ..., its difference '
                    'to the first run A, absolute and in percent; and the configuration entries '
                    'that differ between the runs. With --out also compare.md, compare.json and '
                    'figures with the runs overlaid (one colour and line style each; the legends '
                    'say what differs). Exit status 2 when a bag is unusable or fewer than two '
                    'runs remain, 1 when a recording is incomplete.')
    p.add_argument('bags', nargs='+', metavar='BAG', help='bag directory, .mcap file, or a directory of bags')
    p.add_argument('--json', action='store_true',
                   help='print {"runs", "differences", "metrics", "problems", "outputs"}')
    p.add_argument('--out', metavar='DIR', help='write compare.md, compare.json and the figures here')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing --out directory written by smartbeam compare (nothing else)')
    p.add_argument('--points', type=float, nargs='+', default=None, metavar='X',
                   help='positions of the deflection plots and spectra, m (default: patch centres '
                        'and mid-span)')
    p.set_defaults(handler=run)
    return p


def comparison_doc(runs, diffs, rows, labels) -> dict:
    from ..comparison import letter
    return {'runs': [{'name': letter(i), 'bag': r.bag, 'label': labels[i], 'controller': r.controller,
                      'disturbance': r.disturbance, 'complete': r.complete, 'problems': r.problems}
                     for i, r in enumerate(runs)],
            'differences': diffs, 'metrics': rows}


def run(args) -> int:
    import math
    from ..analysis import Problem
    from ..comparison import differences, legend_labels, markdown, metric_rows
    from ..outputs import OutputDir, atomic_write
    from ..params import ConfigError
    from ..recordings import analyze_bags

    for x in args.points or ():
        if not (math.isfinite(x) and x >= 0.0):
            raise ConfigError(f'--points {x!r} is invalid; allowed: positions along the beam, '
                              '>= 0 m (at most its length)')
    result = analyze_bags(args.bags)
    runs = result.runs
    problems = list(result.problems)
    if len(runs) < 2 and not result.fatal:
        problems.append(Problem('', f'{len(runs)} run(s) to compare; allowed: at least two bags', True))
    doc, text, outputs = None, '', []
    if len(runs) >= 2:
        diffs = differences(runs)
        rows = metric_rows(runs)
        labels = legend_labels(runs, diffs)
        doc = comparison_doc(runs, diffs, rows, labels)
        text = markdown(runs, rows, diffs)
    fatal = any(p.fatal for p in problems)
    out = None
    if args.out and doc is not None and not fatal:
        from ..figures import write_comparison_figures
        with OutputDir(args.out, 'comparison', args.overwrite) as out:
            def warn(message):
                problems.append(Problem(out.path, message, False))

            def bad(message):
                problems.append(Problem(out.path, message, True))
            paths = write_comparison_figures(runs, labels, out.work, args.points, warn, bad)
            md, js = os.path.join(out.work, 'compare.md'), os.path.join(out.work, 'compare.json')
            atomic_write(md, text)
            doc['outputs'] = [out.public(p) for p in paths + [md, js]]
            atomic_write(js, dump_json({**doc, 'problems': [p.to_dict() for p in problems]}) + '\n')
            fatal = any(p.fatal for p in problems)
            if fatal:
                out.abandon()
            else:
                out.commit()
            outputs = doc['outputs'] if not fatal else []
    for p in problems:
        print(f'{PROG}: {p.line()}', file=sys.stderr)
    if out is not None:
        for w in out.warnings:
            print(f'{PROG}: warning: {w}', file=sys.stderr)
        if out.state == 'abandoned' and out.note:
            print(f'{PROG}: error: comparison incomplete; {out.note}', file=sys.stderr)
    if args.json:
        print(dump_json({**(doc or {'runs': [], 'differences': [], 'metrics': []}),
                         'problems': [p.to_dict() for p in problems], 'outputs': outputs}))
    elif doc is not None:
        sys.stdout.write(text)
        for path in outputs:
            print(f'wrote {path}')
    if fatal:
        return 2
    return 1 if any(r.complete is False for r in runs) else 0

"""`smartbeam study`: the paper's matrix (or another study) run, recorded, analysed and reported."""
from __future__ import annotations

import sys

PROG = 'smartbeam study'


def register(subparsers):
    from ..study import DEFAULT_OUT, DEFAULT_STUDY
    p = subparsers.add_parser(
        'study', help='run a study (default: the paper\'s 3 controllers x 2 disturbances) and report',
        description='Run every run of a study through the ROS 2 graph (lockstep by default), one '
                    'bag per run under OUT/<run>, analyse the bags (metrics table and figures into '
                    'OUT), and write OUT/study.json and, last, OUT/report.md with the table, the '
                    'figures, the parameters and a verdict on the paper\'s two claims. The study '
                    'is complete if and only if report.md exists. Study files: '
                    'config/study_<name>.yaml (schema in smartbeam_ros/study/spec.py). Discovery stays '
                    'on localhost unless ROS_AUTOMATIC_DISCOVERY_RANGE is set.')
    p.add_argument('--study', default=DEFAULT_STUDY, metavar='NAME|FILE',
                   help=f'study name (config/study_NAME.yaml) or study file (default {DEFAULT_STUDY})')
    p.add_argument('--out', default=DEFAULT_OUT, metavar='DIR',
                   help=f'output directory to create (default {DEFAULT_OUT})')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing output directory written by an earlier study (nothing '
                        'else); the new study replaces it only when complete')
    p.add_argument('--domain-id', type=int, default=None, metavar='N',
                   help='ROS_DOMAIN_ID for the graph (default: the environment\'s)')
    p.add_argument('--in-process', action='store_true',
                   help='simulate each run in this process instead of the ROS graph (same loop '
                        'semantics and bag format; no ROS processes)')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..locations import check_domain_id
    from ..figures import worker_count
    from ..study import load_study, run_study
    check_domain_id(args.domain_id)
    study = load_study(args.study)
    summary = run_study(study, args.out, overwrite=args.overwrite, domain_id=args.domain_id,
                        in_process=args.in_process, figure_workers=worker_count())
    for warning in summary.get('warnings', ()):
        print(f'{PROG}: warning: {warning}', file=sys.stderr)
    if not summary['ok']:
        for err in summary['errors']:
            print(f'{PROG}: error: {err}', file=sys.stderr)
        kept = f'; {summary["note"]}' if summary.get('note') else ''
        print(f'{PROG}: error: study incomplete, no report written (see {summary["out"]}/FAILED){kept}',
              file=sys.stderr)
        return 1
    return 0

"""`smartbeam conformance --plant EXE`: does a plant keep the plant contract? (conformance.py)"""
from __future__ import annotations

import argparse
import sys

from ..formatting import dump_json


def register(subparsers):
    p = subparsers.add_parser(
        'conformance', help='check a plant executable (plant_node or a DAQ driver) against the '
                            'plant contract',
        description='Start EXE as the plant three times (a short run with probes, one stopped by '
                    'the emergency stop service, one stopped by SIGINT), play the controller and '
                    'the disturbance from this process (named as the plant expects its peers: '
                    'controller_node and disturbance_node, or what -p peers.controller:=... / '
                    '-p peers.disturbance:=... after --ros-args say) plus a foreign node '
                    '(conformance_rogue), and check each rule of docs/plant-contract.md: one line '
                    'per check, PASS or FAIL with the reason. The plant is started with --ros-args '
                    '-p mode:=MODE -p duration:=S followed by the arguments given after --ros-args '
                    'here. Use a ROS domain no other graph uses: the checks send inputs and an '
                    'emergency stop. Exit 0 when every check passed, 1 when one failed, 2 for bad '
                    'input. Discovery stays on localhost unless ROS_AUTOMATIC_DISCOVERY_RANGE is set.')
    p.add_argument('--plant', required=True, metavar='EXE',
                   help='the plant executable: a path, or an installed name such as plant_node')
    p.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                   help='the plant mode to check (default lockstep)')
    p.add_argument('--domain-id', type=int, default=None, metavar='N',
                   help='ROS_DOMAIN_ID for the plant and the players (default: $ROS_DOMAIN_ID, else 0)')
    p.add_argument('--actuators', type=int, default=None, metavar='N',
                   help='actuator count of the plant (default: its sensor count, as for collocated '
                        'patch pairs)')
    p.add_argument('--json', action='store_true',
                   help='print {"passed", "failed", "checks": [{"name", "passed", "reason"}], '
                        '"sessions"}')
    p.add_argument('--ros-args', dest='ros_args', nargs=argparse.REMAINDER, default=[],
                   metavar='ARG', help='everything after it is passed to the plant after its own '
                                       '--ros-args (parameter files, -p overrides); must come last')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..conformance import format_report, resolve_plant, run_conformance
    exe = resolve_plant(args.plant)
    log = (lambda text: print(f'smartbeam conformance: {text}', file=sys.stderr, flush=True))
    report = run_conformance(exe, args.ros_args, args.mode, args.domain_id, args.actuators,
                             log=None if args.json else log)
    if args.json:
        print(dump_json(report.to_dict()))
    else:
        print(format_report(report))
    return 0 if report.passed else 1

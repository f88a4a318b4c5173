"""`smartbeam replay BAG`: replay_node from the command line (as `ros2 bag play`)."""
from __future__ import annotations

import json
import os


def register(subparsers):
    p = subparsers.add_parser(
        'replay', help='publish a bag\'s messages on their recorded topics at the recorded timing',
        description='Play a bag back as ros2 bag play does (runs replay_node in this process). '
                    'Discovery stays on localhost unless ROS_AUTOMATIC_DISCOVERY_RANGE is set.')
    p.add_argument('bag', metavar='BAG', help='bag directory')
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor (default 1.0)')
    p.add_argument('--loop', action='store_true', help='start again when the bag ends')
    p.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                   help='topics to play (default: all recorded topics)')
    p.add_argument('--clock', action='store_true', help='publish /clock with the bag time')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                   help='skip this many seconds at the start')
    p.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                   help='wait until every played topic has N subscribers before starting')
    p.add_argument('--domain-id', type=int, default=None, metavar='N', help='ROS_DOMAIN_ID')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..nodes.replay_node import main as replay_main
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if args.domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    ros = ['-p', f'bag:={json.dumps(args.bag)}', '-p', f'rate:={float(args.rate)!r}',
           '-p', f'loop:={str(args.loop).lower()}', '-p', f'clock:={str(args.clock).lower()}',
           '-p', f'start_offset:={float(args.start_offset)!r}',
           '-p', f'wait_for_subscribers:={int(args.wait_for_subscribers)}']
    if args.topics:
        ros += ['-p', 'topics:=' + json.dumps(args.topics)]
    return replay_main(['replay_node', '--ros-args'] + ros)

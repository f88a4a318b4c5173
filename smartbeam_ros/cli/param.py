"""`smartbeam param`: what `ros2 param` does, over the standard parameter services.

    smartbeam param list NODE
    smartbeam param get NODE NAME
    smartbeam param set NODE NAME VALUE     (VALUE as -p writes it: 50.0, [50.0], "'off'", true)
    smartbeam param describe NODE NAME      (type, read-only, range, description)
    smartbeam param dump NODE               (a ROS 2 parameter file of the node's values)

ros2cli does not install from the pip wheels; this is its stand-in for the
nodes of this package (and any other ROS 2 node). A refused set prints the
node's reason and exits 2.
"""
from __future__ import annotations

import sys


def register(subparsers):
    p = subparsers.add_parser(
        'param', help='list, get, set, describe and dump parameters of a running node (ros2 param)',
        description='List, get, set, describe and dump the parameters of a running node through its '
                    'standard parameter services, as ros2 param does. VALUE is written as -p '
                    "writes it (YAML): 50.0, [50.0, 40.0], true, \"'off'\". A refused set prints the "
                    "node's reason and exits 2. Discovery stays on localhost unless "
                    'ROS_AUTOMATIC_DISCOVERY_RANGE is set.')
    p.add_argument('verb', choices=('list', 'get', 'set', 'describe', 'dump'))
    p.add_argument('node', metavar='NODE', help='node name, e.g. controller_node')
    p.add_argument('name', nargs='?', metavar='NAME', help='parameter name (get, set, describe)')
    p.add_argument('value', nargs='?', metavar='VALUE', help='new value (set)')
    p.add_argument('--domain-id', type=int, default=None, metavar='N', help='ROS_DOMAIN_ID')
    p.add_argument('--timeout', type=float, default=10.0, metavar='S',
                   help='how long to wait for the node (default 10 s)')
    p.set_defaults(handler=run)
    return p


def run(args) -> int:
    from ..formatting import param_value
    from ..params import ConfigError, parse_override
    from ..rosclient import GraphClient
    if args.verb in ('get', 'set', 'describe') and not args.name:
        raise ConfigError(f'param {args.verb} needs NAME; allowed: smartbeam param {args.verb} NODE NAME'
                          + (' VALUE' if args.verb == 'set' else ''))
    if args.verb == 'set' and args.value is None:
        raise ConfigError('param set needs VALUE; allowed: smartbeam param set NODE NAME VALUE')
    if args.verb != 'set' and args.value is not None:
        raise ConfigError(f'param {args.verb} takes no VALUE; allowed: smartbeam param set NODE NAME VALUE')
    if args.verb in ('list', 'dump') and args.name:
        raise ConfigError(f'param {args.verb} takes no NAME; allowed: smartbeam param {args.verb} NODE')
    from ..locations import check_domain_id
    check_domain_id(args.domain_id)
    node = args.node.lstrip('/')
    with GraphClient('smartbeam_param', args.domain_id) as client:
        client.wait_for(node, args.timeout)
        if args.verb == 'list':
            for name in client.list_parameters(node):
                print(name)
        elif args.verb == 'get':
            value = client.get_parameters(node, [args.name])[args.name]
            print(param_value(value))
        elif args.verb == 'describe':
            print(client.describe(node, [args.name])[args.name])
        elif args.verb == 'dump':
            import yaml
            from ..runconfig import _NoAliasDumper, unflatten
            values = client.get_parameters(node)
            sys.stdout.write(yaml.dump({node: {'ros__parameters': unflatten(values)}},
                                       Dumper=_NoAliasDumper, sort_keys=True))
        else:
            name, value = parse_override(f'{args.name}:={args.value}')
            (_, ok, reason), = client.set_parameters(node, {name: value})
            if not ok:
                raise ConfigError(reason or f'{node} refused {name} = {value!r}')
            print(f'set {name} = {param_value(value)} on {node}')
    return 0

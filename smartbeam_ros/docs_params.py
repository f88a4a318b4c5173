"""The README's parameter reference, generated from the ParamSpecs (no ROS import).

Every node's parameters come from ``node_params`` (plant_node,
controller_node, disturbance_node, recorder_node, replay_node): the same
tables the nodes declare and the command line validates with. Parameters
that several nodes declare (the beam model and ``sample_rate``, which
plant_node and controller_node each have their own copy of) are listed once,
in a table naming those nodes. The
generated text sits in the README between ``<!-- params:begin -->`` and
``<!-- params:end -->``.

    python -m smartbeam_ros.docs_params --check README.md   # exit 1 when out of date
    python -m smartbeam_ros.docs_params --write README.md   # regenerate in place
    python -m smartbeam_ros.docs_params                     # print the block
"""
from __future__ import annotations

import argparse
import sys
from typing import Any

from .formatting import cell as _cell, param_value
from .outputs import atomic_write

BEGIN = '<!-- params:begin -->'
END = '<!-- params:end -->'


def all_node_specs() -> dict:
    """node name -> {param name: ParamSpec}, every node including replay_node."""
    from .node_params import all_nodes
    return all_nodes()


def format_default(value: Any) -> str:
    """A default as it would be written in a ROS 2 parameter file."""
    return param_value(value)


def _groups(specs: dict) -> list[tuple[tuple[str, ...], list]]:
    """Parameters grouped by the set of nodes that declare them (the same spec), first-seen order.

    Two nodes share a row only when their specs are equal; a name with
    different specs in two nodes (recorder_node's and replay_node's
    ``topics``) is listed under each node.
    """
    entries: list[list] = []   # [spec, [nodes]]
    for node, table in specs.items():
        for name, spec in table.items():
            for entry in entries:
                if entry[0].name == name and entry[0] == spec:
                    entry[1].append(node)
                    break
            else:
                entries.append([spec, [node]])
    groups: dict[tuple[str, ...], list] = {}
    for spec, nodes in entries:
        groups.setdefault(tuple(nodes), []).append(spec)
    return list(groups.items())


def generate() -> str:
    """The markdown between the markers (without them), ending in a newline."""
    specs = all_node_specs()
    out = ['Generated from the parameter specifications by `python -m smartbeam_ros.docs_params '
           '--write README.md` (a test checks that it is current). Doubles must be written as '
           'doubles in a parameter file (`1.0`, not `1`). Per-mode gain lists take 1 value '
           '(every mode) or one per mode. "while running": whether the parameter service of a running '
           'node accepts a new value (`ros2 param set`); read-only ones are fixed at start-up; '
           '"between runs" ones are fixed while a run is in progress (a graph that stays up '
           'takes each run\'s values before the run starts).', '']
    for nodes, params in _groups(specs):
        if len(nodes) == 1:
            title = f'`{nodes[0]}`'
        else:
            names = [f'`{n}`' for n in nodes]
            title = ', '.join(names[:-1]) + ' and ' + names[-1] + ' (each node has its own copy)'
        out.append(f'#### {title}')
        out.append('')
        out.append('| name | default | unit | allowed | while running | description |')
        out.append('|---|---|---|---|---|---|')
        for s in params:
            out.append(f'| `{s.name}` | `{_cell(format_default(s.default))}` | {_cell(s.unit)} | '
                       f'{_cell(s.allowed())} | {"read-only" if s.read_only else "between runs" if s.between_runs else "adjustable"} | '
                       f'{_cell(s.description)} |')
        out.append('')
    return '\n'.join(out)


def split(text: str, path: str = 'README') -> tuple[str, str, str]:
    """(before BEGIN incl., block, END incl. and after); raises ValueError without markers."""
    i, j = text.find(BEGIN), text.find(END)
    if i < 0 or j < 0 or j < i:
        raise ValueError(f'{path}: markers {BEGIN} ... {END} not found')
    head = text[:i + len(BEGIN)]
    return head, text[i + len(BEGIN):j], text[j:]


def current_block(text: str, path: str = 'README') -> str:
    return split(text, path)[1].strip('\n')


def render(text: str, path: str = 'README') -> str:
    head, _, tail = split(text, path)
    return head + '\n' + generate().rstrip('\n') + '\n' + tail


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='python -m smartbeam_ros.docs_params',
                                description='Generate or check the README parameter reference.')
    g = p.add_mutually_exclusive_group()
    g.add_argument('--check', metavar='README', help='exit 1 when the block is out of date')
    g.add_argument('--write', metavar='README', help='regenerate the block in place')
    args = p.parse_args(argv)
    prog = 'docs_params'
    if not args.check and not args.write:
        sys.stdout.write(generate())
        return 0
    path = args.check or args.write
    try:
        with open(path, encoding='utf-8') as f:
            text = f.read()
        new = render(text, path)
    except (OSError, ValueError) as exc:
        print(f'{prog}: error: {exc}' if isinstance(exc, ValueError) else
              f'{prog}: error: {path}: cannot read ({exc.strerror})', file=sys.stderr)
        return 2
    if args.check:
        if new != text:
            print(f'{prog}: {path}: parameter reference is out of date; run python -m '
                  f'smartbeam_ros.docs_params --write {path}', file=sys.stderr)
            return 1
        return 0
    if new != text:
        atomic_write(path, new, fsync=False)
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""The `smartbeam` command: model, simulate, analyze, run, bench, study, replay, reindex.

Each subcommand lives in its own module of this package with
``register(subparsers)``; this file only dispatches and turns expected failures
into one-line errors with
exit code 2 (argparse errors included), never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from ..params import ConfigError

# One module per command, each with register(subparsers), in help order.
SUBCOMMAND_MODULES = ('model', 'simulate', 'analyze', 'run', 'bench', 'study', 'replay',
                      'reindex')


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error on one line (exit 2)."""

    def error(self, message):
        self.exit(2, f'{self.prog}: error: {message}\n')


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog='smartbeam',
        description='Piezo smart beam vibration control (PSMC+AAC vs PD): '
                    'model, in-process simulation, ROS 2 graph runs, bag analysis.')
    sub = parser.add_subparsers(dest='command', required=True, parser_class=OneLineParser,
                                metavar='COMMAND')
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(f'{__package__}.{name}').register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except ConfigError as exc:
        print(f'smartbeam {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'smartbeam {args.command}: interrupted', file=sys.stderr)
        return 130


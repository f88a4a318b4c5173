"""The `smartbeam` command: model, simulate, analyze, info, compare, run, bench, study, replay,
reindex, estop, conformance, param, up.

Each subcommand lives in its own module of this package with
``register(subparsers)``; this file only dispatches and turns expected failures
into one-line errors, never a traceback: bad input exit code 2 (argparse
errors included), an output that could not be written during the run
(outputs.OutputError, or as a last resort any OSError a command let escape:
the path and the OS reason) exit code 1.
"""
from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys

from ..outputs import OutputError, os_error_line
from ..params import ConfigError

# One module per command, each with register(subparsers), in help order.
SUBCOMMAND_MODULES = ('model', 'simulate', 'analyze', 'info', 'compare', 'run', 'bench', 'study',
                      'sweep', 'replay', 'reindex', 'estop', 'conformance', 'param', 'up')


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


def _interrupt(signum, frame):
    # SIGTERM (timeout, systemd, CI runners) and SIGHUP (a closed terminal) stop a command
    # the way Ctrl-C does: every process it started is stopped, outputs are closed.
    raise KeyboardInterrupt


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # This process's own ROS nodes (graph clients, estop, param) get the graph's profile too.
    from ..locations import with_fastdds_profile
    with_fastdds_profile(os.environ)
    import threading
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGHUP):
            previous[sig] = signal.signal(sig, _interrupt)
    try:
        return int(args.handler(args) or 0)
    except OutputError as exc:   # first: a failed bag write is both a BagError and this
        print(f'smartbeam {args.command}: error: {exc}', file=sys.stderr)
        return 1
    except ConfigError as exc:
        print(f'smartbeam {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        # Last resort: the commands name their outputs themselves.
        print(f'smartbeam {args.command}: error: {os_error_line(exc)}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'smartbeam {args.command}: interrupted', file=sys.stderr)
        return 130
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


"""Numbers, values and tables as the project prints them (no ROS import).

One copy of each: JSON sanitising (numpy types, non-finite floats), number
formats, parameter values written as a ROS 2 parameter file would write
them, and markdown tables.
"""
from __future__ import annotations

import json
import math
from typing import Any, Iterable, Sequence

import numpy as np


def jsonable(obj):
    """Plain JSON types; numpy scalars/arrays converted, NaN and inf become None
    (strict JSON has no NaN; a diverged run reports None)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def dump_json(obj, indent: int | None = 2) -> str:
    """Strict JSON text of ``obj`` after :func:`jsonable`."""
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False)


def number(v, digits: int = 4) -> str:
    """A value for a table: '-' for None, yes/no for bools, ``digits`` significant digits."""
    if v is None:
        return '-'
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, float):
        return f'{v:.{digits}g}' if math.isfinite(v) else str(v)
    return str(v)


def numbers(vs, sep: str = ' / ', digits: int = 4) -> str:
    """Per-mode values joined with ``sep`` ('-' for None)."""
    if vs is None:
        return '-'
    if isinstance(vs, (list, tuple)):
        return sep.join(number(v, digits) for v in vs)
    return number(vs, digits)


def param_value(value: Any) -> str:
    """A parameter value as it would be written in a ROS 2 parameter file
    (doubles stay doubles: ``1.0``, ``1.0e-05``)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        short = f'{value:.6g}'
        text = short if float(short) == value else repr(value)
        if 'inf' in text or 'nan' in text:
            return text
        mantissa, e, exponent = text.partition('e')
        if '.' not in mantissa:
            mantissa += '.0'  # YAML would read 1e-05 as a string
        return mantissa + e + exponent
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(param_value(v) for v in value) + ']'
    if isinstance(value, str):
        return repr(value) if value == '' else value
    return str(value)


def short_value(v) -> str:
    """A parameter value for prose and reports (6 significant digits)."""
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return f'{v:.6g}'
    if isinstance(v, list):
        return '[' + ', '.join(short_value(x) for x in v) + ']'
    return str(v)


def cell(text) -> str:
    """Text that fits in one markdown table cell."""
    return str(text).replace('|', '\\|').replace('\n', ' ').strip()


def markdown_table(head: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A markdown table (cells already formatted), ending in a newline."""
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for row in rows:
        lines.append('| ' + ' | '.join(str(c) for c in row) + ' |')
    return '\n'.join(lines) + '\n'


def progress_printer(label: str, stream):
    """A progress display ``show(k, n)``: one updating line on a terminal, else a
    plain line per quarter reached."""
    last = {'pct': -1, 'quarter': -1}
    tty = stream.isatty()

    def show(k: int, n: int):
        pct = int(100 * k / n) if n else 0
        if pct == last['pct']:
            return
        last['pct'] = pct
        if tty:
            bar = '#' * (pct // 5) + '.' * (20 - pct // 5)
            stream.write(f'\r{label} [{bar}] {pct:3d}% ({k}/{n} steps)')
            if k >= n:
                stream.write('\n')
            stream.flush()
        elif pct // 25 > last['quarter']:
            last['quarter'] = pct // 25
            stream.write(f'{label}: {pct}% ({k}/{n} steps)\n')
            stream.flush()
    return show

"""Output directories and files the project writes (no ROS import).

One policy for every command that writes a directory (a bag, a study, an
analysis): an existing output is refused unless the user asked to replace
it, and replacing is refused for a directory this project did not write
(its marker file says which kind of output it is). Files that must appear
complete or not at all are written through a temporary file and a rename.
"""
from __future__ import annotations

import os
import shutil

from .params import ConfigError

MARKER = '.smartbeam-study'


def atomic_write(path: str, text: str, fsync: bool = True) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename, so a
    reader sees the old content or the whole new one, never a part."""
    tmp = f'{path}.tmp{os.getpid()}'
    try:
        with open(tmp, 'w', encoding='utf-8') as f:
            f.write(text)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise


def check_parent(path: str) -> None:
    """Create the parent directory of ``path`` if needed and check it is writable."""
    parent = os.path.dirname(path) or '.'
    if not os.path.isdir(parent):
        try:
            os.makedirs(parent, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f'output {path}: cannot create parent directory ({exc.strerror})') from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f'output {path}: directory {parent} is not writable')


def prepare_output(path: str, overwrite: bool) -> str:
    """Refuse to mix runs: an existing output needs ``overwrite``; check writability."""
    path = os.path.abspath(path)
    if os.path.lexists(path):
        if not overwrite:
            raise ConfigError(f'output {path} already exists; allowed: a new path, or --overwrite')
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.remove(path)
    check_parent(path)
    return path


def prepare_marked_output(path: str, overwrite: bool, marker: str = MARKER,
                          what: str = 'smartbeam study', note: str = '') -> str:
    """Create the output directory ``path`` with its ``marker`` file; an existing
    one is replaced (with ``overwrite``) only when it carries that marker or is empty."""
    path = os.path.abspath(path)
    if os.path.lexists(path) and overwrite:
        if not os.path.isdir(path) or os.path.islink(path):
            raise ConfigError(f'output {path} exists and is not a study directory; '
                              'allowed: a new path, or a directory a study wrote')
        try:
            entries = os.listdir(path)
        except OSError as exc:
            raise ConfigError(f'output {path}: cannot read ({exc.strerror})') from None
        if entries and marker not in entries:
            raise ConfigError(f'output {path} exists and was not written by {what} '
                              f'(no {marker}); refusing to delete it; allowed: a new path')
    try:
        path = prepare_output(path, overwrite)
        os.makedirs(path)
        with open(os.path.join(path, marker), 'w', encoding='utf-8') as f:
            f.write(note or f'{what} output\n')
    except OSError as exc:
        raise ConfigError(f'output {path}: cannot create ({exc.strerror or exc})') from None
    return path

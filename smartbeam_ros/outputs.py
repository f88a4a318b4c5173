"""Output directories and files the project writes (no ROS import).

One policy for every directory the project writes (a bag, a study, an
analysis, a sweep), in :class:`OutputDir`:

- a new path, or an empty existing directory, is used as if new;
- ``resume``: an existing output of the same kind whose marker carries the same
  extra lines (a sweep's ``sweep_hash``) is continued in place (what it holds
  stays); anything else is refused, untouched;
- an existing output is refused unless the user asked to replace it
  (``--overwrite``), and even then only a directory this project wrote as
  the same kind of output is replaced: it carries the marker file
  ``.smartbeam-output`` (``kind: bag``, the package version, the creation
  time; the ``.smartbeam-study`` of earlier versions counts as kind study).
  A file, a symbolic link, a directory without the marker or with a marker
  of another kind is refused, and nothing is deleted;
- a replacement is built beside the old output, under
  ``<parent>/.smartbeam-staging-<pid>-<random>/<name>`` (the same basename:
  a bag's file is ``<name>/<name>_0.mcap``), and swapped in only when it is
  complete (:meth:`OutputDir.commit`: two renames in the same parent, then
  the old output is removed). A run that fails leaves the old output
  untouched, and its partial output where :meth:`OutputDir.abandon` says.

Files that must appear complete or not at all are written through a
temporary file and a rename (:func:`atomic_write`).
"""
from __future__ import annotations

import datetime
import errno
import os
import shutil
import stat
import tempfile

from . import __version__
from .params import ConfigError

MARKER = '.smartbeam-output'
LEGACY_MARKERS = {'.smartbeam-study': 'study'}   # written by earlier versions
MARKER_NAMES = (MARKER, *LEGACY_MARKERS)
KINDS = ('bag', 'study', 'analysis', 'sweep', 'comparison')
STAGING_PREFIX = '.smartbeam-staging-'


class OutputError(Exception):
    """Writing an output failed during a run (not bad input): one line naming the
    path, the OS reason and where the partial output is kept; the command exits 1."""


def os_reason(exc: OSError) -> str:
    """An OSError's reason as one line: 'No space left on device [ENOSPC]'."""
    import errno
    name = errno.errorcode.get(exc.errno or 0, '')
    text = exc.strerror or (str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__)
    return f'{text} [{name}]' if name else text


def os_error_line(exc: OSError, path: str | None = None) -> str:
    """``<file>: <OS reason>`` for an OSError; ``path`` when the error names no file
    (a failed write or flush of an open file does not)."""
    where = exc.filename if exc.filename is not None else path
    if isinstance(where, bytes):
        where = os.fsdecode(where)
    if where is not None and exc.filename2 is not None:
        where = f'{where} -> {exc.filename2}'
    reason = exc.strerror or (str(exc).strip().splitlines() or [exc.__class__.__name__])[0]
    return f'{where}: {reason}' if where is not None else reason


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


# ------------------------------------------------------------------ markers
def _a(kind: str) -> str:
    return ('an ' if kind[0] in 'aeiou' else 'a ') + kind


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f'output kind {kind!r} is unknown; allowed: ' + ', '.join(KINDS))


def marker_text(kind: str, extra: dict | None = None) -> str:
    """The marker file's content: YAML, one ``key: value`` per line; ``extra`` adds
    plain ``key: value`` lines (a sweep's ``sweep_hash``)."""
    _check_kind(kind)
    created = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
    lines = ''.join(f'{k}: {v}\n' for k, v in (extra or {}).items())
    return (f'# written by smartbeam_ros: --overwrite replaces this directory only as a {kind} output\n'
            f'kind: {kind}\npackage: smartbeam_ros\nversion: {__version__}\ncreated: {created}\n'
            + lines)


def write_marker(directory: str, kind: str, extra: dict | None = None) -> None:
    """Mark ``directory`` as a project output of ``kind``."""
    with open(os.path.join(directory, MARKER), 'w', encoding='utf-8') as f:
        f.write(marker_text(kind, extra))


def marker_fields(path: str) -> dict:
    """The ``key: value`` lines of the marker in directory ``path`` ({} when none)."""
    text = _read_regular(os.path.join(path, MARKER))
    out = {}
    for line in (text or '').splitlines():
        key, sep, value = line.partition(':')
        if sep and not key.startswith('#'):
            out[key.strip()] = value.strip()
    return out


def _read_regular(path: str) -> str | None:
    """The text of ``path`` if it is a regular file (a symbolic link is not trusted)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, 'O_NOFOLLOW', 0))
    except OSError:
        return None
    with os.fdopen(fd, encoding='utf-8', errors='replace') as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            return None
        return f.read(4096)


def output_kind(path: str) -> str | None:
    """The kind of project output the directory ``path`` declares, or None when it
    carries no (readable) marker."""
    text = _read_regular(os.path.join(path, MARKER))
    if text is not None:
        for line in text.splitlines():
            key, sep, value = line.partition(':')
            if sep and key.strip() == 'kind':
                return value.strip() or None
        return None   # a marker without a kind is not trusted
    for name, kind in LEGACY_MARKERS.items():
        if _read_regular(os.path.join(path, name)) is not None:
            return kind
    return None


def relocate(path: str, src: str, dst: str) -> str:
    """``path`` with its prefix ``src`` replaced by ``dst`` (unchanged when not under src)."""
    rel = os.path.relpath(os.path.abspath(path), os.path.abspath(src))
    if rel == os.curdir:
        return dst
    if rel == os.pardir or rel.startswith(os.pardir + os.sep):
        return path
    return os.path.join(dst, rel)


# ------------------------------------------------------------------ the policy
class OutputDir:
    """One output directory written under the module's policy::

        with OutputDir(path, 'bag', overwrite) as out:   # ConfigError: refused, nothing touched
            ... write into out.work ...
            out.commit()                                  # only when the output is complete

    Leaving the block without :meth:`commit` (an exception, or a run that
    reported failure) abandons it: an old output stays untouched, the partial
    new one stays where :attr:`note` says (never deleted: a partial bag is
    still readable). An OSError escaping the block becomes an
    :class:`OutputError` naming the path, the OS reason and that place.

    ``create``: make ``out.work`` and put the marker in it; False for a bag,
    whose writer (BagWriter, the recorder node) creates the directory and its
    marker itself and wants a path that does not exist yet (then only the
    parent is created, and proved writable). ``option`` names the way to ask
    for a replacement in messages.
    """

    def __init__(self, path: str, kind: str, overwrite: bool = False, *, create: bool = True,
                 option: str = '--overwrite', marker: dict | None = None, resume: bool = False):
        _check_kind(kind)
        self.path = os.path.abspath(path)
        self.kind = kind
        self.overwrite = bool(overwrite)
        self.create = create
        self.option = option
        # ``marker``: extra marker lines; with ``resume`` an existing output is continued in
        # place, but only one of this kind whose marker carries these same lines.
        self.marker = dict(marker or {})
        self.resume = bool(resume)
        if self.resume and (self.overwrite or not self.create):
            raise ValueError('OutputDir: resume continues a directory in place; not with '
                             'overwrite or create=False')
        self.work: str | None = None      # where to write
        self.staging: str | None = None   # the staging directory, when not writing in place
        self.existing: str | None = None  # 'empty' or 'output' when path existed
        self.state = 'new'                # new -> open -> committed | abandoned
        self.note = ''                    # where a partial output is kept (after abandon)
        self.warnings: list[str] = []

    @property
    def replacing(self) -> bool:
        """The output is built under a staging directory, not in place."""
        return self.staging is not None

    # ------------------------------------------------------------ opening
    def _allowed(self) -> str:
        return (f'allowed: a new path, an empty directory, or {self.option} to replace '
                f'{_a(self.kind)} output smartbeam wrote (marked by {MARKER})')

    def check(self) -> 'OutputDir':
        """Refuse now (ConfigError) what :meth:`open` would refuse; touches nothing."""
        self._check()
        return self

    def _check(self) -> None:
        """Decide new / empty / replace, or refuse (ConfigError); touches nothing."""
        self.existing = None
        p = self.path
        if not os.path.lexists(p):
            return
        is_dir = os.path.isdir(p) and not os.path.islink(p)
        if is_dir:
            try:
                entries = os.listdir(p)
            except OSError as exc:
                raise ConfigError(f'output {p}: cannot read it ({exc.strerror}); {self._allowed()}') from None
            if not entries:
                self.existing = 'empty'
                return
        if self.resume:
            self._check_resume()
            return
        if not self.overwrite:
            raise ConfigError(f'output {p} already exists; {self._allowed()}')
        if os.path.islink(p):
            what = 'is a symbolic link'
        elif not is_dir:
            what = 'is not a directory'
        else:
            kind = output_kind(p)
            if kind == self.kind:
                self.existing = 'output'
                return
            what = (f'is not marked as a smartbeam output (no {MARKER})' if kind is None
                    else f'is a smartbeam {kind} output, not {_a(self.kind)} output')
        raise ConfigError(f'output {p} {what}; not replacing it; {self._allowed()}')

    def _check_resume(self) -> None:
        """An existing output may be continued only if it is this kind, marked with the
        same ``marker`` lines (a sweep's hash): anything else is refused, untouched."""
        p = self.path
        allowed = (f'allowed: an output of the same {self.kind} (its {MARKER} names it), '
                   'or a new path')
        if os.path.islink(p) or not os.path.isdir(p):
            raise ConfigError(f'output {p} is not a directory; cannot resume it; {allowed}')
        kind = output_kind(p)
        if kind != self.kind:
            what = (f'is not marked as a smartbeam output (no {MARKER})' if kind is None
                    else f'is a smartbeam {kind} output, not {_a(self.kind)} output')
            raise ConfigError(f'output {p} {what}; cannot resume it; {allowed}')
        fields = marker_fields(p)
        for key, value in self.marker.items():
            if fields.get(key) != str(value):
                raise ConfigError(f'output {p} holds another {self.kind} ({key} {fields.get(key)}, '
                                  f'this one {value}); not resuming it; {allowed}')
        self.existing = 'resume'

    def open(self) -> 'OutputDir':
        """Check the path (ConfigError when refused) and prepare ``work``."""
        if self.state != 'new':
            raise RuntimeError(f'OutputDir {self.path} opened twice')
        self._check()
        p, parent = self.path, os.path.dirname(self.path)
        made = []
        try:
            if os.path.lexists(parent) and not os.path.isdir(parent):
                # makedirs would say "File exists"
                raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), parent)
            os.makedirs(parent, exist_ok=True)
            if self.existing == 'output' or (self.existing == 'empty' and not self.create):
                # Beside the old output (or the empty directory the bag writer may not
                # reuse), in the same parent, so the swap is a rename.
                self.staging = tempfile.mkdtemp(prefix=f'{STAGING_PREFIX}{os.getpid()}-', dir=parent)
                made.append(self.staging)
                self.work = os.path.join(self.staging, os.path.basename(p))
                if self.create:
                    os.mkdir(self.work)
                    write_marker(self.work, self.kind, self.marker)
            elif self.existing == 'resume':
                self.work = p
            else:
                self.work = p
                if self.existing is None:
                    os.mkdir(p)
                    made.append(p)
                if self.create:
                    write_marker(p, self.kind, self.marker)
                elif made:
                    os.rmdir(p)   # only proved that the writer can create it
                    made.pop()
        except OSError as exc:
            for d in reversed(made):
                shutil.rmtree(d, ignore_errors=True)
            if self.existing == 'empty' and self.create:
                try:
                    os.remove(os.path.join(p, MARKER))
                except OSError:
                    pass
            reason = os_error_line(exc) if exc.filename not in (None, p) else (exc.strerror or str(exc))
            raise ConfigError(f'output {p} cannot be written: {reason}; '
                              'allowed: a path in a writable directory') from None
        self.state = 'open'
        return self

    # ------------------------------------------------------------ closing
    def public(self, path: str) -> str:
        """Where ``path`` (inside ``work``) is once committed."""
        return relocate(path, self.work, self.path) if self.work else path

    def commit(self) -> None:
        """The output is complete: move it to ``path`` (replacing the old one)."""
        if self.state != 'open':
            raise RuntimeError(f'OutputDir {self.path} is not open')
        p = self.path
        old = None
        try:
            if not os.path.isfile(os.path.join(self.work, MARKER)):
                write_marker(self.work, self.kind, self.marker)
            if self.staging:
                if self.existing == 'output':
                    old = os.path.join(self.staging, os.path.basename(p) + '.replaced')
                    os.rename(p, old)
                try:
                    os.rename(self.work, p)
                except OSError:
                    if old:
                        os.rename(old, p)
                        old = None
                    raise
        except OSError as exc:
            self.state = 'abandoned'
            self.note = (f'the new {self.kind} is kept in {self.work}; '
                         + (f'{p} is unchanged' if old is None else f'the old one is in {old}'))
            raise OutputError(f'cannot finish {self.kind} output {p}: {os_error_line(exc)}; '
                              f'{self.note}') from None
        self.state = 'committed'
        if self.staging:
            try:
                shutil.rmtree(self.staging)
            except OSError as exc:
                self.warnings.append(f'{p} was replaced, but the old {self.kind} output could not be '
                                     f'removed from {self.staging} ({exc.strerror})')

    def abandon(self) -> str:
        """The run failed: keep the old output and the partial new one; returns :attr:`note`."""
        if self.state != 'open':
            return self.note
        self.state = 'abandoned'
        if self.work and os.path.lexists(self.work):
            self.note = f'the partial {self.kind} is kept in {self.work}'
            if self.existing == 'resume' or (self.kind == 'sweep' and not self.staging):
                self.note += ' (continue it with --resume)'
            if self.staging:
                self.note += f'; {self.path} is unchanged'
        elif self.staging:
            shutil.rmtree(self.staging, ignore_errors=True)   # nothing was written
            self.note = f'{self.path} is unchanged'
        return self.note

    def __enter__(self) -> 'OutputDir':
        return self.open()

    def __exit__(self, exc_type, exc, tb):
        self.abandon()
        if isinstance(exc, OSError):
            raise OutputError(f'writing the {self.kind} failed: {os_error_line(exc, self.work)}'
                              + (f'; {self.note}' if self.note else '')) from exc
        if isinstance(exc, OutputError) and self.note:   # a failed write (BagWriteError): exit 1
            raise OutputError(f'{exc}; {self.note}') from exc
        if isinstance(exc, ConfigError) and self.note:
            raise ConfigError(f'{exc}; {self.note}') from exc
        return False

"""File handling of the bag package: the guarded output stream, and small safe-file helpers."""
from __future__ import annotations

import errno
import os

_os_write = os.write   # the one system call GuardedFile writes with (tests inject failures here)


class GuardedFile:
    """The stream mcap's Writer writes to: unbuffered, each ``write`` (one record group: the
    header, a metadata record, a chunk, its message indexes, the summary) reaches the OS
    whole or raises. On the first failure the partial write is cut off again (ftruncate), so
    the file ends after its last complete write, and every later write or flush raises the
    same error: after a partial write the mcap writer's idea of the position is wrong, and
    any later byte could land after half a chunk."""

    def __init__(self, path: str, mode: str = 'xb'):
        self._raw = open(path, mode, buffering=0)
        self._pos = self._raw.tell()
        self.error: OSError | None = None

    def write(self, data) -> int:
        if self.error is not None:
            raise self.error
        mv = memoryview(data).cast('B')
        start, fd = self._pos, self._raw.fileno()
        try:
            while mv:
                n = _os_write(fd, mv)
                if n <= 0:
                    raise OSError(errno.EIO, os.strerror(errno.EIO))
                mv = mv[n:]
                self._pos += n
        except OSError as exc:
            self.error = exc
            try:
                os.ftruncate(fd, start)   # no half record group at the end of the file
                self._pos = start
            except OSError:
                pass
            raise
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        if self.error is not None:
            raise self.error

    def fileno(self) -> int:
        return self._raw.fileno()

    def fsync(self) -> None:
        if self.error is not None:
            raise self.error
        os.fsync(self._raw.fileno())

    def close(self) -> None:
        """Close without writing anything more (quiet; there is no buffer to flush)."""
        try:
            self._raw.close()
        except OSError:
            pass

    @property
    def closed(self) -> bool:
        return self._raw.closed


def fsync_dir(path: str) -> None:
    """Make a rename in ``path`` durable (best effort: not every file system allows it)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def remove_quietly(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def is_prefix(a: str, b: str) -> bool:
    """Whether file ``a`` is exactly the first bytes of file ``b``."""
    if os.path.getsize(a) > os.path.getsize(b):
        return False
    with open(a, 'rb') as fa, open(b, 'rb') as fb:
        while True:
            x = fa.read(1 << 20)
            if not x:
                return True
            if fb.read(len(x)) != x:
                return False


def try_lock(fd: int) -> bool:
    """Take an exclusive advisory lock (flock) on an open file: False when another open file
    holds it (a BagWriter writing it). Where locks are not supported, True: no lock is no
    reason to refuse. The lock goes with the file's last descriptor (also on SIGKILL)."""
    import fcntl
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError:
        return True
    return True

"""The errors of the bag package: an unreadable bag or a misuse of a writer, and a failed write."""
from __future__ import annotations

from ..outputs import OutputError
from ..params import ConfigError


class BagError(ConfigError):
    """An unreadable bag or a misuse of a writer; one line naming the file."""


class BagWriteError(BagError, OutputError):
    """Writing a bag failed during a run (a full disk, a read-only file system): one line
    naming the file, the OS reason and what is on disk; a command exits 1, not 2."""

"""The one error type of the bag package: an unreadable bag or a misuse of a writer."""
from __future__ import annotations

from ..params import ConfigError


class BagError(ConfigError):
    """An unreadable bag or a misuse of a writer; one line naming the file."""

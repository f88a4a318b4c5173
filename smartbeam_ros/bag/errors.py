"""The one error type of the bag package: an unreadable bag or a misuse of a writer."""
from __future__ import annotations

import errno

from ..params import ConfigError


class BagError(ConfigError):
    """An unreadable bag or a misuse of a writer; one line naming the file."""


def os_reason(exc: OSError) -> str:
    """An OSError as one line: 'No space left on device [ENOSPC]'."""
    name = errno.errorcode.get(exc.errno or 0, '')
    text = exc.strerror or (str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__)
    return f'{text} [{name}]' if name else text

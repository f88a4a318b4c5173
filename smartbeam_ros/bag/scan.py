"""Reading an MCAP file record by record, as a crashed writer left it.

A chunk's records are yielded only once the whole chunk is read and its CRC
checks, so a file cut off in the middle of a chunk yields exactly the
complete chunks before the cut.
"""
from __future__ import annotations

import struct

from .errors import BagError

_SCAN_ERRORS = (Exception,)  # parsing untrusted bytes: every failure is classified below


def why(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ''
    return f'{exc.__class__.__name__}: {text}' if text else exc.__class__.__name__


def _chunk_records(chunk):
    from mcap.stream_reader import breakup_chunk
    if chunk.compression == '' and len(chunk.data) != chunk.uncompressed_size:
        raise ValueError(f'chunk holds {len(chunk.data)} of {chunk.uncompressed_size} bytes')
    return breakup_chunk(chunk, validate_crc=True)


def scan(path: str, size: int, state: dict):
    """Yield the records of an MCAP file in order, a chunk's records only once the whole
    chunk is read and its CRC checks. Stops quietly where the file is cut off
    (state: complete False, stop = offset); raises BagError where it is corrupt."""
    from mcap.records import Chunk, DataEnd
    from mcap.stream_reader import StreamReader

    state.update(complete=False, stop=0, note='')
    data_end = False
    with open(path, 'rb') as f:
        records = StreamReader(f, emit_chunks=True, validate_crcs=False).records
        while True:
            at = f.tell()
            try:
                rec = next(records)
                out = _chunk_records(rec) if isinstance(rec, Chunk) else [rec]
            except StopIteration:
                state.update(complete=True, stop=f.tell())
                return
            except _SCAN_ERRORS as exc:
                if _cut_off(f, at, size):
                    state.update(complete=False, stop=at)
                    return
                if data_end:
                    # Every data record was read; only the summary is damaged.
                    state.update(complete=True, stop=at,
                                 note=f'summary section unreadable at byte {at} ({why(exc)})')
                    return
                raise BagError(f'{path}: corrupted MCAP record at byte {at} ({why(exc)})') from None
            if isinstance(rec, DataEnd):
                data_end = True
            yield from out


def _cut_off(f, at: int, size: int) -> bool:
    """True when the record starting at ``at`` runs past the end of the file."""
    f.seek(at)
    head = f.read(9)
    if len(head) < 9:
        return True
    _, length = struct.unpack('<BQ', head)
    return at + 9 + length > size


"""Reading an MCAP file through its summary, chunk by chunk, around damaged chunks.

mcap's iterator stops at the first chunk whose CRC fails. Here every chunk the
summary's chunk index names is read and verified on its own; one that fails
is skipped (a ``scan.Skip`` with the exact loss from the index) and the others
are read. The order is mcap's log-time order: chunks whose time ranges overlap
are merged, and messages are sorted by (log time, chunk offset, position).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Callable, Iterator

from mcap.opcode import Opcode
from mcap.records import ChunkIndex, Header, Message

from ..outputs import os_reason
from .errors import BagError
from .records import Bad, Summary, index_counts, pread, read_chunk, read_record, read_summary
from .scan import Skip


@dataclass
class Index:
    """What an intact summary gives without reading the data: definitions, counts, chunk
    indexes, and the Header and Metadata records it points at."""
    summary: Summary
    header: Header | None = None
    records: list = field(default_factory=list)    # Metadata records that read
    skipped: list = field(default_factory=list)    # scan.Skip of the records that did not


def read_index(fd: int, size: int) -> tuple[str, Index | None]:
    """(state, Index) for a file whose summary (with statistics) is intact, else
    (state, None); state as ``records.read_summary`` gives it."""
    state, summary = read_summary(fd, size)
    if summary is None or summary.statistics is None:
        return state, None
    index = Index(summary)
    head = pread(fd, 8, 9)
    length = 9 + int.from_bytes(head[1:9], 'little') if len(head) == 9 else 9
    try:
        index.header = read_record(fd, 8, length, Opcode.HEADER)
    except Bad as exc:
        end = 8 + length if 8 + length <= summary.start else 8 + 9
        index.skipped.append(Skip(8, end, str(exc), what='Header record', estimate=0))
    for mi in summary.metadata_indexes:
        try:
            index.records.append(read_record(fd, mi.offset, mi.length, Opcode.METADATA))
        except Bad as exc:
            index.skipped.append(Skip(mi.offset, mi.offset + mi.length, str(exc),
                                      what=f'Metadata record {mi.name!r}', estimate=0))
    return state, index


def messages(path: str, summary: Summary, wanted: set | None,
             skipped: Callable[[Skip], None]) -> Iterator[tuple[str, Message]]:
    """(topic, Message) of every chunk that verifies, in log-time order; ``wanted`` topics
    (None: all). ``skipped(skip)`` is called for each chunk that does not verify."""
    channels = summary.channels
    ids = None if wanted is None else {c for c, ch in channels.items() if ch.topic in wanted}
    order = sorted(summary.chunk_indexes, key=lambda ci: (ci.message_start_time, ci.chunk_start_offset))
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise BagError(f'{path}: cannot read ({os_reason(exc)})') from None
    try:
        group: list = []
        group_end = None
        for ci in order + [None]:
            if ci is not None and ids is not None and ci.message_index_offsets and \
                    not ids & set(ci.message_index_offsets):
                continue
            if ci is not None and (group_end is None or ci.message_start_time <= group_end):
                group.append(ci)
                group_end = max(group_end or 0, ci.message_end_time)
                continue
            rows = []
            for g in group:
                for k, m in _chunk_messages(fd, g, skipped):
                    if (ids is None or m.channel_id in ids) and m.channel_id in channels:
                        rows.append((m.log_time, g.chunk_start_offset, k, m))
            rows.sort(key=lambda r: r[:3])
            for _, _, _, m in rows:
                yield channels[m.channel_id].topic, m
            group = [ci] if ci is not None else []
            group_end = ci.message_end_time if ci is not None else None
    except OSError as exc:
        raise BagError(f'{path}: cannot read ({os_reason(exc)})') from None
    finally:
        os.close(fd)


def _chunk_messages(fd: int, ci: ChunkIndex, skipped) -> list[tuple[int, Message]]:
    raw = pread(fd, ci.chunk_start_offset, ci.chunk_length)
    try:
        if len(raw) != ci.chunk_length:
            raise Bad('the chunk index points past the end of the file')
        # The record header (opcode, length) is outside the CRC and not needed: the index
        # gives the length, and the CRC vouches for the data.
        _, inner = read_chunk(raw)
    except Bad as exc:
        skipped(Skip(ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, str(exc),
                     kind='chunk', what='Chunk record', lost=index_counts(ci),
                     lost_source='the summary chunk index', log_start=ci.message_start_time,
                     log_end=ci.message_end_time))
        return []
    return [(k, r) for k, (_, r) in enumerate(inner) if isinstance(r, Message)]


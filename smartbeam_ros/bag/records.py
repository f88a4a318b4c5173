"""MCAP records parsed strictly from untrusted bytes, and a file's summary section.

mcap's own ReadDataStream returns short reads silently (a string whose length
runs past its record comes back truncated), which is fine for files its writer
made but not for a damaged one. Here every field must fit, a map must end
exactly where its byte length says, strings must be UTF-8, and a chunk counts
only with its declared size, a matching CRC32 and inner records that fill it
exactly. The results are the ordinary ``mcap.records`` objects.

MCAP facts this relies on (https://mcap.dev/spec): every record is opcode u8 +
length u64 + body; a Chunk holds Schema/Channel/Message records and a CRC32 of
its uncompressed data; MessageIndex records follow their chunk; DataEnd ends
the data section; the summary (Schema, Channel, Statistics, ChunkIndex,
MetadataIndex, AttachmentIndex, SummaryOffset) and the Footer (with a CRC of
the summary) end the file, followed by the magic again. Opcode, length and the
time fields of a Chunk are outside its CRC.
"""
from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any

from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer,
                          Header, Message, MessageIndex, Metadata, MetadataIndex, Schema, Statistics,
                          SummaryOffset)

MAGIC = b'\x89MCAP0\r\n'
HDR = struct.Struct('<BQ')            # opcode, length
MSG = struct.Struct('<HIQQ')          # Message: channel id, sequence, log time, publish time
FOOTER_SIZE = 9 + 20
MAX_RECORD = 4 << 30                  # as mcap's StreamReader; longer is taken for damage
DATA_OPS = frozenset(range(0x01, 0x10))
SUMMARY_OPS = frozenset({Opcode.CHUNK_INDEX, Opcode.STATISTICS, Opcode.METADATA_INDEX,
                         Opcode.ATTACHMENT_INDEX, Opcode.SUMMARY_OFFSET})

_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
_Q2, _Q3I, _Q4, _Q5 = (struct.Struct('<QQ'), struct.Struct('<QQQI'), struct.Struct('<QQQQ'),
                       struct.Struct('<QQQQQ'))
_STATS = struct.Struct('<QHIIIIQQ')
_SUMMARY_OFFSET = struct.Struct('<BQQ')


class Bad(Exception):
    """A record that does not parse or verify (its message is the reason, one line)."""


def op_name(op: int | None) -> str:
    if op is None:
        return 'record'
    try:
        return Opcode(op).name.title().replace('_', '')
    except ValueError:
        return f'opcode 0x{op:02x}'


def pread(fd: int, offset: int, n: int) -> bytes:
    """Up to ``n`` bytes at ``offset`` (fewer only at the end of the file)."""
    parts, got = [], 0
    while got < n:
        b = os.pread(fd, n - got, offset + got)
        if not b:
            break
        parts.append(b)
        got += len(b)
    return b''.join(parts)


class _Cur:
    """Strict little-endian reader over ``buf[i:n]``: every field must fit."""
    __slots__ = ('b', 'i', 'n')

    def __init__(self, buf: bytes, i: int = 0, n: int | None = None):
        self.b, self.i, self.n = buf, i, len(buf) if n is None else n

    def take(self, k: int) -> bytes:
        j = self.i + k
        if k < 0 or j > self.n:
            raise Bad(f'a field of {k} B runs past the record end')
        out = self.b[self.i:j]
        self.i = j
        return out

    def unpack(self, st: struct.Struct):
        if self.i + st.size > self.n:
            raise Bad('record too short')
        out = st.unpack_from(self.b, self.i)
        self.i += st.size
        return out

    def u16(self) -> int:
        return self.unpack(_U16)[0]

    def u32(self) -> int:
        return self.unpack(_U32)[0]

    def u64(self) -> int:
        return self.unpack(_U64)[0]

    def string(self) -> str:
        raw = self.take(self.u32())
        try:
            return raw.decode('utf-8')
        except UnicodeDecodeError:
            raise Bad('a string field is not UTF-8') from None

    def strmap(self) -> dict:
        length = self.u32()
        end = self.i + length
        if end > self.n:
            raise Bad('a map field runs past the record end')
        out = {}
        while self.i < end:
            k = self.string()
            out[k] = self.string()
        if self.i != end:
            raise Bad('a map field overruns its declared length')
        return out

    def rest(self) -> bytes:
        return self.take(self.n - self.i)

    def done(self) -> None:
        if self.i != self.n:
            raise Bad(f'{self.n - self.i} unexpected trailing bytes')


def parse(op: int, body: bytes, strict: bool = False, start: int = 0, end: int | None = None):
    """The mcap record for ``op`` parsed from ``body[start:end]``; None for an unknown opcode.
    ``strict``: no trailing bytes (for resync candidates; MCAP allows them otherwise)."""
    c = _Cur(body, start, end)
    if op == Opcode.MESSAGE:
        cid, seq, log, pub = c.unpack(MSG)
        return Message(channel_id=cid, log_time=log, data=c.rest(), publish_time=pub, sequence=seq)
    if op == Opcode.CHUNK:
        t0, t1, usize, crc = c.unpack(_Q3I)
        comp = c.string()
        data = c.take(c.u64())
        rec = Chunk(compression=comp, data=data, message_start_time=t0, message_end_time=t1,
                    uncompressed_crc=crc, uncompressed_size=usize)
    elif op == Opcode.MESSAGE_INDEX:
        cid, n = c.u16(), c.u32()
        if n % 16:
            raise Bad('message index length is not a multiple of 16')
        rec = MessageIndex(cid, list(struct.iter_unpack('<QQ', c.take(n))))
    elif op == Opcode.SCHEMA:
        sid = c.u16()
        name, enc = c.string(), c.string()
        rec = Schema(id=sid, name=name, encoding=enc, data=c.take(c.u32()))
    elif op == Opcode.CHANNEL:
        cid, sid = c.u16(), c.u16()
        topic, enc = c.string(), c.string()
        rec = Channel(id=cid, topic=topic, message_encoding=enc, metadata=c.strmap(), schema_id=sid)
    elif op == Opcode.METADATA:
        name = c.string()
        rec = Metadata(name=name, metadata=c.strmap())
    elif op == Opcode.HEADER:
        profile = c.string()
        rec = Header(profile, c.string())
    elif op == Opcode.DATA_END:
        rec = DataEnd(c.u32())
    elif op == Opcode.FOOTER:
        a, b = c.unpack(_Q2)
        rec = Footer(summary_start=a, summary_offset_start=b, summary_crc=c.u32())
    elif op == Opcode.ATTACHMENT:
        log, create = c.unpack(_Q2)
        name, media = c.string(), c.string()
        data = c.take(c.u64())
        upto = c.i
        crc = c.u32()
        if crc and zlib.crc32(body[start:upto]) != crc:
            raise Bad('attachment CRC mismatch')
        rec = Attachment(create_time=create, log_time=log, name=name, media_type=media, data=data)
    elif op == Opcode.CHUNK_INDEX:
        t0, t1, off, length = c.unpack(_Q4)
        n = c.u32()
        if n % 10:
            raise Bad('chunk index offsets length is not a multiple of 10')
        offsets = dict(struct.iter_unpack('<HQ', c.take(n)))
        mil = c.u64()
        comp = c.string()
        csize, usize = c.unpack(_Q2)
        rec = ChunkIndex(chunk_length=length, chunk_start_offset=off, compression=comp,
                         compressed_size=csize, message_end_time=t1, message_index_length=mil,
                         message_index_offsets=offsets, message_start_time=t0, uncompressed_size=usize)
    elif op == Opcode.STATISTICS:
        mc, sc, cc, ac, mdc, chc, t0, t1 = c.unpack(_STATS)
        n = c.u32()
        if n % 10:
            raise Bad('statistics counts length is not a multiple of 10')
        counts = dict(struct.iter_unpack('<HQ', c.take(n)))
        rec = Statistics(attachment_count=ac, channel_count=cc, channel_message_counts=counts,
                         chunk_count=chc, message_count=mc, message_end_time=t1,
                         message_start_time=t0, metadata_count=mdc, schema_count=sc)
    elif op == Opcode.METADATA_INDEX:
        off, length = c.unpack(_Q2)
        rec = MetadataIndex(offset=off, length=length, name=c.string())
    elif op == Opcode.ATTACHMENT_INDEX:
        off, length, log, create, dsize = c.unpack(_Q5)
        name = c.string()
        rec = AttachmentIndex(offset=off, length=length, log_time=log, create_time=create,
                              data_size=dsize, name=name, media_type=c.string())
    elif op == Opcode.SUMMARY_OFFSET:
        g, a, b = c.unpack(_SUMMARY_OFFSET)
        rec = SummaryOffset(group_opcode=g, group_start=a, group_length=b)
    else:
        return None
    if strict:
        c.done()
    return rec


def chunk_content(chunk: Chunk) -> bytes:
    """The uncompressed records of a chunk, after its size and CRC check (else Bad)."""
    comp = chunk.compression
    if comp == '':
        data = chunk.data
    elif comp in ('zstd', 'lz4'):   # as mcap's readers decompress (its zstandard/lz4)
        from mcap.stream_reader import get_chunk_data_stream
        try:
            stream, n = get_chunk_data_stream(chunk, validate_crc=False)
            data = stream.read(n)
        except Exception as exc:  # noqa: BLE001 - a decompressor on damaged bytes
            raise Bad(f'{comp} data does not decompress ({exc.__class__.__name__})') from None
    else:
        raise Bad(f'unknown chunk compression {comp!r}')
    if len(data) != chunk.uncompressed_size:
        raise Bad(f'chunk holds {len(data)} of its {chunk.uncompressed_size} declared bytes')
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise Bad('chunk CRC mismatch')
    return data


def chunk_records(data: bytes, salvage: bool = False) -> list[tuple[int, Any]]:
    """[(offset in the chunk data, Schema | Channel | Message)] of a chunk's records.
    ``salvage``: stop quietly at the first record that does not parse (unverified bytes)."""
    out = []
    i, n = 0, len(data)
    while i < n:
        try:
            if n - i < 9:
                raise Bad('a record header is cut off at the chunk end')
            op, length = HDR.unpack_from(data, i)
            j = i + 9 + length
            if j > n:
                raise Bad(f'a {op_name(op)} record runs past the chunk end')
            if op == Opcode.MESSAGE:
                if length < MSG.size:
                    raise Bad('a Message record is too short')
                cid, seq, log, pub = MSG.unpack_from(data, i + 9)
                out.append((i, Message(channel_id=cid, log_time=log, data=data[i + 31:j],
                                       publish_time=pub, sequence=seq)))
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                out.append((i, parse(op, data, strict=salvage, start=i + 9, end=j)))
            elif op in DATA_OPS:
                raise Bad(f'a {op_name(op)} record inside a chunk')
            # opcodes >= 0x10 are unknown/private records: skipped, as the spec says
        except Bad:
            if salvage:
                return out
            raise
        i = j
    return out


def read_chunk(raw: bytes) -> tuple[Chunk, list]:
    """A whole Chunk record (header included) parsed and verified: (chunk, inner records)."""
    chunk = parse(Opcode.CHUNK, raw, strict=True, start=9)
    return chunk, chunk_records(chunk_content(chunk))


# ----------------------------------------------------------------- the summary section
@dataclass
class Summary:
    """An MCAP file's summary section, read only when its CRC checks."""
    start: int
    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    statistics: Statistics | None = None
    chunk_indexes: list = field(default_factory=list)
    metadata_indexes: list = field(default_factory=list)
    attachment_indexes: list = field(default_factory=list)

    def known_offsets(self) -> list[int]:
        """Where the summary says records start (resync points for the scan)."""
        out = {self.start}
        for ci in self.chunk_indexes:
            out.update((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length))
        out.update(m.offset for m in self.metadata_indexes)
        out.update(a.offset for a in self.attachment_indexes)
        return sorted(out)


def read_summary(fd: int, size: int) -> tuple[str, Summary | None]:
    """('intact', summary) | ('empty', None) | ('none', None) | ('damaged: why', None).
    mcap's own get_summary does not check the summary CRC; this does."""
    if size < 8 + 9 + FOOTER_SIZE + 8:
        return 'none', None
    tail = pread(fd, size - FOOTER_SIZE - 8, FOOTER_SIZE + 8)
    if tail[-8:] != MAGIC or tail[:9] != HDR.pack(Opcode.FOOTER, 20):
        return 'none', None
    start, _, crc = struct.unpack_from('<QQI', tail, 9)
    footer_at = size - FOOTER_SIZE - 8
    if start == 0:
        return 'empty', None
    if not 8 < start <= footer_at:
        return f'damaged: the footer points the summary at byte {start}', None
    data = pread(fd, start, footer_at - start)
    if crc and zlib.crc32(tail[:25], zlib.crc32(data)) != crc:
        return 'damaged: summary CRC mismatch', None
    s = Summary(start)
    i = 0
    try:
        while i < len(data):
            if len(data) - i < 9:
                raise Bad('cut record header')
            op, length = HDR.unpack_from(data, i)
            j = i + 9 + length
            if j > len(data):
                raise Bad(f'{op_name(op)} record runs past the footer')
            rec = parse(op, data, start=i + 9, end=j)
            if isinstance(rec, Schema):
                s.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                s.channels[rec.id] = rec
            elif isinstance(rec, Statistics):
                s.statistics = rec
            elif isinstance(rec, ChunkIndex):
                s.chunk_indexes.append(rec)
            elif isinstance(rec, MetadataIndex):
                s.metadata_indexes.append(rec)
            elif isinstance(rec, AttachmentIndex):
                s.attachment_indexes.append(rec)
            i = j
    except Bad as exc:
        return f'damaged: summary record at byte {start + i} ({exc})', None
    for ci in s.chunk_indexes:
        if not (8 < ci.chunk_start_offset and ci.chunk_length >= 49
                and ci.chunk_start_offset + ci.chunk_length <= start):
            return f'damaged: a chunk index points at byte {ci.chunk_start_offset}', None
    return 'intact', s


def index_counts(ci: ChunkIndex) -> dict:
    """Messages per channel of a chunk from its index (as rosbags computes them)."""
    items = sorted((o, c) for c, o in ci.message_index_offsets.items())
    ends = [o for o, _ in items[1:]] + [ci.chunk_start_offset + ci.chunk_length + ci.message_index_length]
    return {c: (e - o - 15) // 16 for (o, c), e in zip(items, ends) if e - o - 15 >= 16}


def read_record(fd: int, offset: int, length: int, op: int):
    """The record of opcode ``op`` stored at ``offset`` (``length`` bytes with its header)."""
    raw = pread(fd, offset, length)
    if len(raw) != length or length < 9 or raw[0] != op or HDR.unpack_from(raw)[1] != length - 9:
        raise Bad(f'no {op_name(op)} record at byte {offset}')
    return parse(op, raw, strict=True, start=9)

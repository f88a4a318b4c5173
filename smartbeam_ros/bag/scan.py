"""Reading an MCAP file record by record without its summary: the resynchronising scan.

Used for a file a crashed writer left (no summary), one whose summary is
damaged, and by reindex. A chunk's records are yielded only once the whole
chunk is read and its CRC checks, so a file cut off in the middle of a chunk
yields exactly the complete chunks before the cut. Damage does not stop the
scan: each byte range it cannot use becomes one ``Skip`` (range, reason, the
record it was, messages lost) and the scan goes on at the next record it can
trust. Records are parsed strictly (``records``).

When a record fails, in this order:

1. a Chunk whose header (opcode, length, times: outside the CRC) is damaged is
   read again with the length the summary's chunk index gives, or the one its
   own data length field implies, and accepted only if its CRC checks;
2. resync at a record start an intact summary names (chunks, metadata,
   attachments), if a plausible record starts there;
3. resync at the damaged record's declared end, if a plausible record starts there;
4. a forward byte search for a *strong* record: a Chunk whose fixed fields are
   sane and whose CRC checks, an Attachment whose CRC checks, an exactly formed
   printable Metadata record, DataEnd followed by a valid record, or the Footer
   right before the closing magic.

"Plausible" is the end of the file, a strong record, or a chain of up to 8
strictly parsed index/summary records leading to one; a top-level Message never
counts (a damaged length could land inside a chunk, whose unverified messages
would then be read as top-level ones).

The messages a skip lost come from the summary's chunk index (exact), from the
damaged chunk's own MessageIndex records after it (exact unless those are hit
too), or are estimated from its size (``~N``). A record running past the end
of the file with nothing valid after it is the cut tail (``kind='tail'``); a
file that simply ends after its last complete record, as a SIGKILLed writer
leaves it, is truncated but not cut.

Definitions only a damaged chunk held (chunk 0 of a crashed bag holds every
Schema and Channel) are salvaged from its unverified bytes, checked (type and
topic names, encodings, QoS YAML) and compared with the installed definition;
a schema lost entirely is rebuilt from its channel's ``topic_type_hash``.
"""
from __future__ import annotations

import os
import re
import struct
from dataclasses import dataclass, field
from typing import Any, Iterator, NamedTuple

import yaml
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Message, Schema

from ..outputs import os_reason
from .errors import BagError
from .format import SCHEMA_ENCODING, SERIALIZATION
from .msgdefs import message_definition, type_for_hash
from .records import (DATA_OPS, HDR, MAGIC, MAX_RECORD, SUMMARY_OPS, Bad, Summary,
                      chunk_content, chunk_records, index_counts, op_name, parse, pread, read_summary)

_SEARCH_BLOCK = 1 << 20
# Candidate record starts for the forward search: Footer, Chunk, Attachment, Metadata and
# DataEnd opcodes whose length is < 4 GiB (high 4 bytes zero). The regex runs in C.
_CANDIDATE = re.compile(rb'(?=[\x02\x06\x09\x0c\x0f][\x00-\xff]{4}\x00\x00\x00\x00)', re.S)
_TOPIC = re.compile(r'^/?[A-Za-z0-9_~{}]+(/[A-Za-z0-9_~{}]+)*$')
_TYPE = re.compile(r'^[A-Za-z][A-Za-z0-9_]*/(msg|srv|action)/[A-Za-z][A-Za-z0-9_]*$')
_CHUNK_FIELDS = 49   # a Chunk record without data: header 9 + times 16 + size 8 + CRC 4 + 4 + 8


def why(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ''
    return f'{exc.__class__.__name__}: {text}' if text else exc.__class__.__name__


@dataclass
class Skip:
    """A byte range of a file the scan (or the indexed reader) could not use."""
    start: int
    end: int
    reason: str
    kind: str = 'record'        # 'chunk' | 'record' | 'tail'
    what: str = ''              # 'Chunk record', 'Metadata record', ...
    lost: dict = field(default_factory=dict)   # channel id -> messages (from an index)
    lost_source: str = ''       # 'the summary chunk index' | 'its message index records'
    estimate: int | None = None  # messages, estimated from the size, when no index says
    log_start: int | None = None
    log_end: int | None = None
    declared_length: int | None = None
    salvaged: list = field(default_factory=list, repr=False)  # Schema/Channel records (checked)

    @property
    def messages(self) -> int | None:
        """Messages lost (exact from an index, else estimated; None when unknown)."""
        return sum(self.lost.values()) if self.lost_source else self.estimate

    @property
    def exact(self) -> bool:
        return bool(self.lost_source)

    def line(self, topics: dict | None = None) -> str:
        topics = topics or {}
        where = (f'bytes {self.start}-{self.end} ({self.end - self.start} B)' if self.kind != 'tail'
                 else f'tail cut: bytes {self.start}-{self.end} ({self.end - self.start} B)')
        if self.lost_source:
            parts = ', '.join(f'{topics.get(c, f"channel {c}")} {n}' for c, n in sorted(self.lost.items()))
            lost = f'{sum(self.lost.values())} messages lost ({parts}; from {self.lost_source})'
        elif self.estimate is not None:
            lost = (f'~{self.estimate} messages lost (estimated from its size)' if self.estimate
                    else 'no messages lost')
        else:
            lost = 'messages lost: unknown'
        span = ''
        if self.log_start is not None and self.log_end is not None and self.log_end >= self.log_start:
            span = f', log time {self.log_start / 1e9:.3f}-{self.log_end / 1e9:.3f} s'
        what = f'{self.what}: ' if self.what else ''
        return f'{where} skipped: {what}{self.reason}; {lost}{span}'

    def to_dict(self, topics: dict | None = None) -> dict:
        topics = topics or {}
        return {'start': self.start, 'end': self.end, 'kind': self.kind, 'record': self.what,
                'reason': self.reason, 'messages_lost': self.messages, 'exact': self.exact,
                'lost_by_topic': {topics.get(c, f'channel {c}'): n for c, n in sorted(self.lost.items())},
                'log_start_ns': self.log_start, 'log_end_ns': self.log_end}


@dataclass
class ScanReport:
    """What a scan read and what it skipped."""
    path: str
    size: int
    header: Header | None = None
    footer: bool = False          # reached the Footer and the closing magic
    data_end: bool = False        # reached DataEnd: the whole data section was read
    stop: int = 0                 # where reading stopped
    summary: str = 'none'         # 'intact' | 'empty' | 'none' (no footer) | 'damaged: ...'
    chunks: int = 0               # chunks that verified
    messages: int = 0             # messages in them (and outside chunks)
    counts: dict = field(default_factory=dict)   # channel id -> messages recovered
    chunk_bytes: int = 0
    chunk_messages: int = 0
    skipped: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    topics: dict = field(default_factory=dict)   # channel id -> topic (for the lines)
    summary_record: Summary | None = field(default=None, repr=False)
    cut_in_summary: bool = False  # the file ends inside the summary section

    @property
    def tail_cut(self) -> bool:
        return any(s.kind == 'tail' for s in self.skipped)

    @property
    def truncated(self) -> bool:
        """No DataEnd: the writer did not close (or the end was lost)."""
        return not self.data_end

    @property
    def damaged(self) -> bool:
        """Some range before the end of the data could not be used."""
        return any(s.kind != 'tail' for s in self.skipped)

    @property
    def complete(self) -> bool:
        """As BagReader has always defined it: the Footer was reached, or only the summary is
        damaged (a file cut off anywhere before its Footer is truncated)."""
        return self.footer or (self.data_end and not self.cut_in_summary)

    def lines(self) -> list[str]:
        out = [s.line(self.topics) for s in self.skipped]
        if self.truncated and not self.tail_cut:
            out.append(f'ends at byte {self.stop} after its last complete record, without a summary '
                       '(the writer did not close)')
        return out + list(self.notes)


class Item(NamedTuple):
    kind: str          # header metadata chunk def message attachment data_end skip
    offset: int
    length: int
    record: Any        # the mcap record, or a Skip
    inner: list | None = None   # chunk: [(offset in chunk data, record)]
    section: str = 'data'       # def: 'data' | 'summary'


# ----------------------------------------------------------------- salvaged definitions
def valid_schema(s: Schema) -> bool:
    """A salvaged Schema record that looks like one this format writes."""
    if not (s.id and _TYPE.match(s.name) and s.encoding == SCHEMA_ENCODING):
        return False
    try:
        s.data.decode('utf-8')
    except UnicodeDecodeError:
        return False
    return True


def valid_channel(c: Channel) -> bool:
    """A salvaged Channel record that looks like one this format writes."""
    if not (c.id and _TOPIC.match(c.topic) and c.message_encoding == SERIALIZATION):
        return False
    qos = c.metadata.get('offered_qos_profiles')
    if qos is not None:
        try:
            return isinstance(yaml.safe_load(qos) or [], list)
        except yaml.YAMLError:
            return False
    return True


def checked_schema(s: Schema) -> tuple[Schema, str]:
    """A salvaged schema compared with the installed definition of its type."""
    try:
        text = message_definition(s.name).encode('utf-8')
    except BagError:
        return s, 'unverified (type not installed)'
    if text == s.data:
        return s, 'matches the installed definition'
    return (Schema(id=s.id, name=s.name, encoding=s.encoding, data=text),
            'salvaged text differs from the installed definition; using the installed one')


def schema_from_hash(channel: Channel) -> Schema | None:
    """A channel's lost schema rebuilt from the installed type its topic_type_hash names."""
    name = type_for_hash(channel.metadata.get('topic_type_hash', ''))
    if not name or not channel.schema_id:
        return None
    try:
        text = message_definition(name)
    except BagError:
        return None
    return Schema(id=channel.schema_id, name=name, encoding=SCHEMA_ENCODING, data=text.encode('utf-8'))


# ----------------------------------------------------------------- the walk
class _Walker:
    def __init__(self, fd: int, report: ScanReport, summary: Summary | None):
        self.fd, self.rep, self.summary = fd, report, summary
        self.size = report.size
        self.known = summary.known_offsets() if summary else []

    def read(self, at: int, n: int) -> bytes:
        return pread(self.fd, at, n)

    # ------------------------------------------------------------ validity
    def _chunk_head_ok(self, at: int, length: int) -> bool:
        """Cheap checks on a Chunk record's fixed fields, before reading and CRC-ing it."""
        if length < 40:
            return False
        head = self.read(at + 9, 40 + 16)
        if len(head) < 40:
            return False
        usize = struct.unpack_from('<Q', head, 16)[0]
        clen = struct.unpack_from('<I', head, 28)[0]
        if clen > 16 or 40 + clen > length or len(head) < 40 + clen:
            return False
        comp = head[32:32 + clen]
        if comp not in (b'', b'zstd', b'lz4'):
            return False
        dlen = struct.unpack_from('<Q', self.read(at + 9 + 32 + clen, 8).ljust(8, b'\xff'))[0]
        if dlen != length - 40 - clen:
            return False
        return comp != b'' or usize == dlen

    def _strong(self, at: int) -> bool:
        """A record at ``at`` that cannot be there by chance (see the module docstring)."""
        head = self.read(at, 9)
        if len(head) < 9:
            return False
        op, length = HDR.unpack(head)
        end = at + 9 + length
        if end > self.size or length > MAX_RECORD:
            return False
        if op == Opcode.FOOTER:
            return length == 20 and end + 8 == self.size and self.read(end, 8) == MAGIC
        if op == Opcode.DATA_END:
            return length == 4 and self._plausible(end, 4)
        if op == Opcode.CHUNK and not self._chunk_head_ok(at, length):
            return False
        if op not in (Opcode.CHUNK, Opcode.METADATA, Opcode.ATTACHMENT):
            return False
        try:
            rec = parse(op, self.read(at + 9, length), strict=True)
            if op == Opcode.CHUNK:
                data = chunk_content(rec)
                if not rec.uncompressed_crc:
                    chunk_records(data)
            elif op == Opcode.METADATA:
                return rec.name.isprintable() and all(k.isprintable() for k in rec.metadata)
        except Bad:
            return False
        return True

    def _plausible(self, at: int, depth: int = 8) -> bool:
        """Whether a record boundary is at ``at``: the end of the file, a strong record, or a
        chain of well-formed index records leading to one. A record that runs past the end
        of the file counts when it is a Chunk whose fixed fields are sane (a cut tail)."""
        if at == self.size or depth <= 0:
            return at <= self.size
        head = self.read(at, 9)
        if len(head) < 9:
            return False
        op, length = HDR.unpack(head)
        end = at + 9 + length
        if end > self.size:
            return op == Opcode.CHUNK and length >= 40 and self._chunk_head_ok(at, min(length, 1 << 40))
        if op in (Opcode.FOOTER, Opcode.DATA_END, Opcode.CHUNK, Opcode.METADATA, Opcode.ATTACHMENT):
            return self._strong(at)
        if op in (Opcode.MESSAGE_INDEX, Opcode.SCHEMA, Opcode.CHANNEL) or op in SUMMARY_OPS:
            try:
                parse(op, self.read(at + 9, length), strict=True)
            except Bad:
                return False
            return self._plausible(end, depth - 1)
        return False  # Header mid-file, a top-level Message, unknown opcodes

    def _search(self, start: int) -> int | None:
        """The first strong record at or after ``start`` (byte-wise forward search)."""
        at = start
        while at < self.size:
            block = self.read(at, _SEARCH_BLOCK + 8)
            for m in _CANDIDATE.finditer(block):
                if m.start() >= _SEARCH_BLOCK:
                    break
                pos = at + m.start()
                if self._strong(pos):
                    return pos
            at += _SEARCH_BLOCK
        return None

    def _resync(self, at: int, declared_end: int) -> int | None:
        for k in self.known:   # an intact summary says where records start
            if k > at and self._plausible(k):
                return k
        if at < declared_end <= self.size and self._plausible(declared_end):
            return declared_end
        return self._search(at + 1)

    def _repair_chunk(self, at: int):
        """A Chunk record at ``at`` whose header (opcode, length: outside the CRC) is damaged
        but whose data verifies, read with the length the summary's chunk index gives or the
        one its own fields imply: (chunk, inner, record length, source) or None."""
        tries = []
        if self.summary:
            for ci in self.summary.chunk_indexes:
                if ci.chunk_start_offset == at:
                    tries.append((ci.chunk_length - 9, 'the summary chunk index'))
        head = self.read(at + 9, 40)
        if len(head) == 40:
            clen = struct.unpack_from('<I', head, 28)[0]
            if clen <= 16:
                tail = self.read(at + 9 + 32 + clen, 8)
                if len(tail) == 8:
                    tries.append((40 + clen + struct.unpack('<Q', tail)[0], 'its data length field'))
        for length, source in tries:
            if length < 40 or at + 9 + length > self.size or length > MAX_RECORD:
                continue
            try:
                rec = parse(Opcode.CHUNK, self.read(at + 9, length), strict=True)
                if not rec.uncompressed_crc:
                    continue   # without a CRC nothing vouches for it
                return rec, chunk_records(chunk_content(rec)), length, source
            except Bad:
                continue
        return None

    # ------------------------------------------------------------ skips
    def _skip(self, start: int, end: int, reason: str, op: int | None, body: bytes | None,
              kind: str = 'record', header_times: bool = True) -> Skip:
        what = f'{op_name(op)} record' if op in DATA_OPS else ''
        sk = Skip(start, end, reason, kind=kind if kind == 'tail' else (
            'chunk' if op == Opcode.CHUNK else 'record'), what=what)
        if op == Opcode.CHUNK and header_times and body is not None and len(body) >= 16:
            sk.log_start, sk.log_end = struct.unpack_from('<QQ', body, 0)  # unverified
        if self.summary:
            for ci in self.summary.chunk_indexes:
                if start <= ci.chunk_start_offset < end:
                    for c, n in index_counts(ci).items():
                        sk.lost[c] = sk.lost.get(c, 0) + n
                    sk.lost_source = 'the summary chunk index'
                    sk.log_start, sk.log_end = ci.message_start_time, ci.message_end_time
        if op == Opcode.CHUNK:
            self._salvage(sk, start, end)
        elif op is not None and op in DATA_OPS and kind != 'tail':
            sk.estimate = 0 if op in (Opcode.METADATA, Opcode.HEADER, Opcode.ATTACHMENT,
                                      Opcode.MESSAGE_INDEX, Opcode.DATA_END) else None
        self.rep.skipped.append(sk)
        return sk

    def _salvage(self, sk: Skip, start: int, end: int) -> None:
        """Schema/Channel records from the start of a damaged, uncompressed chunk (unverified:
        used only for ids no intact record defines, and checked)."""
        head = self.read(start + 9, 40)
        if len(head) < 40 or struct.unpack_from('<I', head, 28)[0] != 0:
            return
        data = self.read(start + 9 + 40, min(end, self.size) - start - 9 - 40)
        for _, rec in chunk_records(data, salvage=True):
            if isinstance(rec, Schema) and valid_schema(rec):
                sk.salvaged.append(rec)
            elif isinstance(rec, Channel) and valid_channel(rec):
                sk.salvaged.append(rec)
            elif isinstance(rec, Message):
                break  # definitions come first in a chunk; past them, stop trusting the bytes

    # ------------------------------------------------------------ walk
    def _good_chunk(self, pos: int, length: int, rec: Chunk, inner: list) -> Iterator[Item]:
        rep = self.rep
        n = 0
        for _, r in inner:
            if isinstance(r, Message):
                rep.counts[r.channel_id] = rep.counts.get(r.channel_id, 0) + 1
                n += 1
                rep.chunk_bytes += 31 + len(r.data)
        rep.chunks += 1
        rep.messages += n
        rep.chunk_messages += n
        yield Item('chunk', pos, 9 + length, rec, inner)

    def items(self) -> Iterator[Item]:
        rep, size = self.rep, self.size
        pos, section, pending = 8, 'data', None
        while True:
            if pos >= size:
                rep.stop = size
                rep.cut_in_summary = section == 'summary'   # no Footer after the summary
                return
            head = self.read(pos, 9)
            if len(head) < 9:
                rep.stop = pos
                if section == 'data':
                    yield Item('skip', pos, size - pos, self._skip(
                        pos, size, 'incomplete record header at the end of the file', None, None, 'tail'))
                else:
                    rep.notes.append(f'summary section cut off at byte {pos}')
                    rep.cut_in_summary = True
                return
            op, length = HDR.unpack(head)
            end = pos + 9 + length
            if op == Opcode.FOOTER and length == 20 and end + 8 > size and section == 'summary':
                rep.notes.append(f'closing magic cut off after the Footer at byte {pos}')
                rep.cut_in_summary, rep.stop = True, pos
                return
            past_end = end > size or length > MAX_RECORD
            rec, inner, bad, body = None, None, None, b''
            if not past_end:
                body = self.read(pos + 9, length)
                try:
                    rec = parse(op, body)
                    if op == Opcode.CHUNK:
                        inner = chunk_records(chunk_content(rec))
                    elif op == Opcode.HEADER and pos != 8:
                        raise Bad('a Header record after the start of the file')
                    elif op == Opcode.FOOTER and (end + 8 != size or self.read(end, 8) != MAGIC):
                        raise Bad('a Footer record before the end of the file')
                except Bad as exc:
                    bad = str(exc)
                if bad is None and rec is None and not self._plausible(end):
                    bad = f'unknown record opcode 0x{op:02x} not followed by a valid record'
            if section == 'data' and (past_end or bad is not None):
                fixed = self._repair_chunk(pos)
                if fixed is not None:   # a damaged Chunk header over intact, CRC-checked data
                    rec, inner, length, source = fixed
                    rep.notes.append(f'the Chunk record at byte {pos} has a damaged header (opcode '
                                     f'0x{op:02x}, length {HDR.unpack(head)[1]}); read with the '
                                     f'length from {source}, its CRC checks')
                    yield from self._good_chunk(pos, length, rec, inner)
                    pos, pending = pos + 9 + length, None
                    continue
            if past_end:
                nxt = self._resync(pos, size + 1) if section == 'data' else None
                if nxt is None:
                    rep.stop = pos
                    if section == 'summary':
                        rep.notes.append(f'summary section cut off at byte {pos}')
                        rep.cut_in_summary = True
                        return
                    sk = self._skip(pos, size, 'the record runs past the end of the file and no '
                                    'valid record follows (a write cut off, or damage)', op,
                                    self.read(pos + 9, 40), 'tail')
                    if op == Opcode.CHUNK:
                        sk.declared_length = 9 + length
                    yield Item('skip', pos, size - pos, sk)
                    return
                sk = self._skip(pos, nxt, f'declared length {length} B runs past the end of the '
                                'file, and valid records follow', op, self.read(pos + 9, 40),
                                header_times=False)   # a damaged header: its times are noise
                yield Item('skip', pos, nxt - pos, sk)
                pos, pending = nxt, sk
                continue
            if bad is not None:
                if section == 'summary':
                    rep.notes.append(f'summary section unreadable at byte {pos} ({bad})')
                    rep.stop = pos
                    return
                nxt = self._resync(pos, end)
                sk = self._skip(pos, size if nxt is None else nxt, bad, op, body)
                if nxt is None:
                    sk.reason += '; no valid record follows'
                yield Item('skip', pos, sk.end - pos, sk)
                if nxt is None:
                    rep.stop = size
                    return
                pos, pending = nxt, sk
                continue
            if op == Opcode.MESSAGE_INDEX:
                if pending is not None and pending.kind == 'chunk' and (
                        not pending.lost_source or pending.lost_source.startswith('its')):
                    pending.lost[rec.channel_id] = pending.lost.get(rec.channel_id, 0) + len(rec.records)
                    pending.lost_source = 'its message index records'
                    if rec.records:
                        t = [r[0] for r in rec.records]
                        lo = min(t) if pending.log_start is None else min(pending.log_start, min(t))
                        pending.log_start, pending.log_end = lo, max(t)
                pos = end
                continue
            pending = None
            if op == Opcode.CHUNK:
                yield from self._good_chunk(pos, length, rec, inner)
            elif op == Opcode.HEADER:
                rep.header = rec
                yield Item('header', pos, 9 + length, rec)
            elif op == Opcode.FOOTER:
                rep.footer = True
                rep.stop = size
                return
            elif op == Opcode.DATA_END:
                rep.data_end, section = True, 'summary'
                yield Item('data_end', pos, 9 + length, rec)
            elif op in SUMMARY_OPS:
                section = 'summary'
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                yield Item('def', pos, 9 + length, rec, section=section)
            elif op == Opcode.MESSAGE:
                if section == 'data':
                    rep.counts[rec.channel_id] = rep.counts.get(rec.channel_id, 0) + 1
                    rep.messages += 1
                    yield Item('message', pos, 9 + length, rec)
            elif op == Opcode.METADATA:
                yield Item('metadata', pos, 9 + length, rec)
            elif op == Opcode.ATTACHMENT:
                yield Item('attachment', pos, 9 + length, rec)
            pos = end


def iter_items(path: str, report: ScanReport | None = None) -> Iterator[Item]:
    """The records of an MCAP file in file order, grouped (a chunk with its records), with
    damaged ranges as 'skip' items; fills ``report``. An intact summary's Schema/Channel
    records come first (section 'summary'), so definitions precede every message.
    Raises BagError only for a file that is not MCAP or cannot be read."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise BagError(f'{path}: cannot read ({os_reason(exc)})') from None
    try:
        size = os.fstat(fd).st_size
        rep = report if report is not None else ScanReport(path, size)
        rep.path, rep.size = path, size
        if pread(fd, 0, 8) != MAGIC:
            raise BagError(f'{path}: not an MCAP file (bad magic)')
        rep.summary, summary = read_summary(fd, size)
        rep.summary_record = summary
        if summary is not None:
            for rec in list(summary.schemas.values()) + list(summary.channels.values()):
                yield Item('def', summary.start, 0, rec, section='summary')
        try:
            yield from _Walker(fd, rep, summary).items()
        except OSError as exc:
            raise BagError(f'{path}: cannot read ({os_reason(exc)})') from None
        _finish_report(rep, summary)
    finally:
        os.close(fd)


def _finish_report(rep: ScanReport, summary: Summary | None) -> None:
    per = rep.chunk_bytes / rep.chunk_messages if rep.chunk_messages else None
    for sk in rep.skipped:
        if sk.lost_source or sk.estimate is not None or per is None:
            continue
        basis = sk.declared_length if sk.declared_length else sk.end - sk.start
        sk.estimate = int(max(0, basis - _CHUNK_FIELDS) // per)
    if summary is not None:
        for c in summary.channels.values():
            rep.topics.setdefault(c.id, c.topic)


def scan(path: str, size: int | None = None, state: dict | None = None) -> Iterator[Any]:
    """Yield the records of an MCAP file in order (Header, Metadata, Schema, Channel,
    Message, ...), a chunk's records only once the whole chunk is read and its CRC checks;
    damaged ranges are skipped, and the definitions only a damaged chunk held are salvaged
    or rebuilt (with a note). Fills ``state``: complete (``ScanReport.complete``), stop (the
    byte where reading stopped), note (the report's notes, '; '-joined) and report (the
    ScanReport). Raises BagError only for a file that is not MCAP or cannot be read."""
    state = {} if state is None else state
    rep = ScanReport(path, size or 0)
    state.update(complete=False, stop=0, note='', report=rep)
    schemas, channels = set(), set()
    for it in iter_items(path, rep):
        if it.kind == 'chunk':
            for _, r in it.inner:
                if isinstance(r, Schema):
                    schemas.add(r.id)
                elif isinstance(r, Channel):
                    channels.add(r.id)
                    rep.topics.setdefault(r.id, r.topic)
                yield r
        elif it.kind == 'def':
            (schemas if isinstance(it.record, Schema) else channels).add(it.record.id)
            if isinstance(it.record, Channel):
                rep.topics.setdefault(it.record.id, it.record.topic)
            yield it.record
        elif it.kind == 'skip':
            yield from _salvaged(it, rep, schemas, channels)
        else:
            yield it.record
    state.update(complete=rep.complete, stop=rep.stop, note='; '.join(rep.notes))


def _salvaged(it: Item, rep: ScanReport, schemas: set, channels: set) -> Iterator[Any]:
    """The definitions a damaged chunk held that no intact record gives (checked, noted)."""
    for r in it.record.salvaged:
        ids = schemas if isinstance(r, Schema) else channels
        if isinstance(r, Channel) and r.id not in ids and r.schema_id not in schemas:
            s = schema_from_hash(r)
            if s is not None:
                schemas.add(s.id)
                rep.notes.append(f'schema {s.name} (id {s.id}) rebuilt from the installed '
                                 f'type named by channel {r.topic}\'s topic_type_hash')
                yield s
        if r.id in ids:
            continue
        if isinstance(r, Schema):
            r, how = checked_schema(r)
            rep.notes.append(f'schema {r.name} (id {r.id}) salvaged from the damaged '
                             f'chunk at byte {it.offset}: {how}')
        else:
            rep.topics.setdefault(r.id, r.topic)
            rep.notes.append(f'channel {r.topic} (id {r.id}) salvaged from the damaged '
                             f'chunk at byte {it.offset} (unverified)')
        ids.add(r.id)
        yield r


def scan_file(path: str) -> ScanReport:
    """Scan a whole file (nothing kept but the report)."""
    state: dict = {}
    for _ in scan(path, None, state):
        pass
    return state['report']


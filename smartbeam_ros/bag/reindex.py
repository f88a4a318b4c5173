"""reindex: what ``ros2 bag reindex`` does, for a bag whose writer did not close.

A recorder killed by SIGKILL, or stopped by a full disk, leaves an MCAP file
without summary, index or metadata.yaml; damage can leave chunks that do not
verify. ``reindex(bag_dir)`` rebuilds the summary, the indexes and
metadata.yaml so that any MCAP or rosbag2 reader opens the bag with every
complete chunk, and never destroys the original data:

1. pass 1 is the resynchronising scan (``scan.iter_items``), keeping offsets,
   counts, time spans and the small records;
2. a complete MCAP file whose metadata.yaml agrees is left alone ("nothing to
   do"); a complete MCAP file with a missing, unreadable or stale metadata.yaml
   gets only metadata.yaml (what rosbag2's reindex does); otherwise
3. pass 2 writes ``<name>_0.mcap.reindex.tmp``: the Header, definitions that
   survived only outside the intact data (summary, salvaged, rebuilt) as
   top-level records, Metadata records in place, every chunk verified again and
   copied byte for byte with its MessageIndex records rebuilt, then DataEnd and
   the summary laid out as mcap's ``Writer.finish`` does;
4. the new file is read back and verified (mcap's seeking reader with CRCs:
   counts and a CRC over every message's channel, sequence, times and bytes;
   mcap's streaming reader); only then
5. it replaces the original. The original bytes are kept as
   ``<name>_0.mcap.orig`` (a hard link: no copy) unless they are exactly the
   first bytes of the repaired file (a killed writer: the repair only appended
   a summary, nothing is lost); a replaced metadata.yaml is kept as
   ``metadata.yaml.orig``;
6. metadata.yaml is written as BagWriter.close writes it (``metadata.bag_info``
   on the recovered values, then an atomic rename).

Failures are one line. Input that is not a bag raises BagError; a bag that
cannot be repaired raises ReindexError, and the original is still in place
(or, after the MCAP file was replaced, beside it as ``.orig``). A rerun after an
interrupted reindex removes its leftovers and continues.
"""
from __future__ import annotations

import errno
import os
import struct
import time
import zlib
from dataclasses import dataclass, field

import yaml
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header,
                          Message, MessageIndex, Metadata, MetadataIndex, Schema, Statistics,
                          SummaryOffset)

from ..outputs import atomic_write
from ..outputs import os_reason
from .errors import BagError
from .files import fsync_dir, is_prefix, remove_quietly, try_lock
from .format import CONFIG_KEY, CONFIG_RECORD, CUSTOM_DATA_KEY, PROFILE, ROSBAG2_RECORD
from .metadata import bag_info, dump_yaml, inspect_bag_info, metadata_text
from .records import HDR, MAGIC, MSG, Bad, parse, pread, read_chunk
from .scan import ScanReport, checked_schema, iter_items, schema_from_hash

NOTHING_TO_DO = 'nothing to do'
METADATA_WRITTEN = 'metadata.yaml written'
REWRITTEN = 'rewritten'
# metadata.yaml fields that follow from the data (custom_data and ros_distro do not)
_DERIVED_KEYS = ('version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
                 'topics_with_message_count', 'relative_file_paths', 'files')


class ReindexError(BagError):
    """A bag reindex could not repair (one line: why, and what state the bag is in)."""


@dataclass
class ReindexReport:
    bag: str
    mcap: str
    action: str = ''             # NOTHING_TO_DO | METADATA_WRITTEN | REWRITTEN
    chunks: int = 0              # chunks recovered (verified) and written
    messages: int = 0
    topics: dict = field(default_factory=dict)   # topic -> messages
    skipped: list = field(default_factory=list)  # scan.Skip: byte ranges of the original
    tail_cut: bool = False       # the file ended inside a record (its bytes are in .orig)
    truncated: bool = False      # the original had no summary (the writer did not close)
    original: str | None = None  # where the original .mcap bytes are kept, if they are
    metadata_backup: str | None = None
    notes: list = field(default_factory=list)
    seconds: float = 0.0
    scan: ScanReport | None = field(default=None, repr=False)

    @property
    def messages_lost(self) -> int | None:
        """Messages in the skipped ranges (None when some range's count is unknown)."""
        counts = [s.messages for s in self.skipped]
        return None if any(n is None for n in counts) else sum(counts)

    def lines(self) -> list[str]:
        topics = self.scan.topics if self.scan else {}
        per = ', '.join(f'{t} {n}' for t, n in self.topics.items()) or 'no topics'
        out = [f'{self.bag}: {self.action}: {self.messages} messages in {self.chunks} chunks ({per})']
        out += [f'  {s.line(topics)}' for s in self.skipped]
        if self.truncated and not self.tail_cut:
            stop = self.scan.stop if self.scan else 0
            out.append(f'  tail not cut: the file ended after its last complete record at byte '
                       f'{stop} (no summary: the writer did not close)')
        if self.original:
            out.append(f'  original bytes kept as {self.original}')
        if self.metadata_backup:
            out.append(f'  previous metadata.yaml kept as {self.metadata_backup}')
        out += [f'  {n}' for n in self.notes]
        return out

    def __str__(self) -> str:
        return '\n'.join(self.lines())

    def to_dict(self) -> dict:
        topics = self.scan.topics if self.scan else {}
        return {'bag': self.bag, 'mcap': self.mcap, 'action': self.action, 'chunks': self.chunks,
                'messages': self.messages, 'topics': dict(self.topics),
                'skipped': [s.to_dict(topics) for s in self.skipped],
                'messages_lost': self.messages_lost, 'truncated': self.truncated,
                'tail_cut': self.tail_cut, 'original': self.original,
                'metadata_backup': self.metadata_backup, 'notes': list(self.notes),
                'seconds': round(self.seconds, 3)}


def _fault(stage: str) -> None:
    """Failure injection point for tests (stages: write, verify, link, replace, metadata)."""


# ----------------------------------------------------------------- pass 1: the plan
@dataclass
class _ChunkPlan:
    offset: int
    length: int
    counts: dict
    n: int
    spans: dict   # channel id -> (first, last) log time


@dataclass
class _Plan:
    header: Header | None = None
    # in file order: ('metadata', rec) ('rosbag2', rec) ('chunk', _ChunkPlan) ('message', rec)
    # ('attachment', offset, length)
    entries: list = field(default_factory=list)
    verified_schemas: dict = field(default_factory=dict)
    verified_channels: dict = field(default_factory=dict)
    summary_schemas: dict = field(default_factory=dict)
    summary_channels: dict = field(default_factory=dict)
    salvaged: list = field(default_factory=list)   # (Skip, record)
    old_rosbag2: list = field(default_factory=list)

    @property
    def chunk_offsets(self) -> list[int]:
        return [e[1].offset for e in self.entries if e[0] == 'chunk']


def _plan(path: str) -> tuple[_Plan, ScanReport]:
    """Pass 1: scan the file, keep what pass 2 needs (offsets, counts, small records)."""
    plan, rep = _Plan(), ScanReport(path, 0)
    for it in iter_items(path, rep):
        if it.kind == 'header':
            plan.header = it.record
        elif it.kind == 'metadata':
            if it.record.name == ROSBAG2_RECORD:
                plan.old_rosbag2.append(it.record)
                plan.entries.append(('rosbag2', it.record))
            else:
                plan.entries.append(('metadata', it.record))
        elif it.kind == 'chunk':
            counts: dict = {}
            spans: dict = {}
            for _, r in it.inner:
                if isinstance(r, Message):
                    counts[r.channel_id] = counts.get(r.channel_id, 0) + 1
                    lo, hi = spans.get(r.channel_id, (r.log_time, r.log_time))
                    spans[r.channel_id] = (min(lo, r.log_time), max(hi, r.log_time))
                elif isinstance(r, Schema):
                    plan.verified_schemas.setdefault(r.id, r)
                elif isinstance(r, Channel):
                    plan.verified_channels.setdefault(r.id, r)
            plan.entries.append(('chunk', _ChunkPlan(it.offset, it.length, counts,
                                                     sum(counts.values()), spans)))
        elif it.kind == 'def':
            r = it.record
            if it.section == 'summary':
                if rep.summary != 'intact':
                    continue   # a damaged summary's definitions are not trusted
                target = plan.summary_schemas if isinstance(r, Schema) else plan.summary_channels
            else:
                target = plan.verified_schemas if isinstance(r, Schema) else plan.verified_channels
            target.setdefault(r.id, r)
        elif it.kind == 'message':
            plan.entries.append(('message', it.record))
        elif it.kind == 'attachment':
            plan.entries.append(('attachment', it.offset, it.length))
        elif it.kind == 'skip':
            plan.salvaged += [(it.record, r) for r in it.record.salvaged]
    return plan, rep


def _resolve_defs(plan: _Plan, rep: ScanReport, notes: list) -> tuple[dict, dict, list, set]:
    """Schemas and channels for the output, best source first (intact data records, the
    intact summary, then salvaged from a damaged chunk, then rebuilt from the installed
    type); ``extra``: the ones not in an intact data record, written as top-level records
    after the Header; ``dropped``: channel ids whose messages cannot be kept."""
    schemas, channels, extra = dict(plan.verified_schemas), dict(plan.verified_channels), []
    for sid, s in plan.summary_schemas.items():
        if sid not in schemas:
            schemas[sid] = s
            extra.append(s)
    for cid, c in plan.summary_channels.items():
        if cid not in channels:
            channels[cid] = c
            extra.append(c)
            notes.append(f'channel {c.topic} (id {c.id}) taken from the intact summary '
                         '(its chunk was damaged)')
    for sk, r in plan.salvaged:
        if isinstance(r, Schema) and r.id not in schemas:
            r2, how = checked_schema(r)
            schemas[r.id] = r2
            extra.append(r2)
            notes.append(f'schema {r.name} (id {r.id}) salvaged from the damaged chunk at byte '
                         f'{sk.start}: {how}')
    for sk, r in plan.salvaged:
        if isinstance(r, Channel) and r.id not in channels:
            channels[r.id] = r
            extra.append(r)
            notes.append(f'channel {r.topic} (id {r.id}) salvaged from the damaged chunk at byte '
                         f'{sk.start} (unverified)')
    for cid, c in sorted(channels.items()):
        if c.schema_id and c.schema_id not in schemas:
            s = schema_from_hash(c)
            if s is not None:
                schemas[s.id] = s
                extra.append(s)
                notes.append(f'schema {s.name} (id {s.id}) rebuilt from the installed type named '
                             f'by channel {c.topic}\'s topic_type_hash')
    for cid, c in list(channels.items()):
        if c.schema_id and c.schema_id not in schemas:
            notes.append(f'channel {c.topic} (id {cid}) dropped: its schema {c.schema_id} was lost')
            del channels[cid]
    extra = [r for r in extra if not (isinstance(r, Channel) and r.id not in channels)]
    used = {c for e in plan.entries if e[0] == 'chunk' for c in e[1].counts}
    used |= {e[1].channel_id for e in plan.entries if e[0] == 'message'}
    dropped = {c for c in used if c not in channels}
    for c in sorted(dropped):
        n = sum(e[1].counts.get(c, 0) for e in plan.entries if e[0] == 'chunk')
        n += sum(1 for e in plan.entries if e[0] == 'message' and e[1].channel_id == c)
        notes.append(f'{n} messages on channel id {c} dropped: no Channel record survived')
    for c in channels.values():
        rep.topics[c.id] = c.topic
    return schemas, channels, extra, dropped


def _times(plan: _Plan, dropped: set) -> tuple[int | None, int | None]:
    """Log-time range of the messages kept (from the messages themselves: the chunk
    headers' times are outside the CRC)."""
    t0 = t1 = None
    for e in plan.entries:
        if e[0] == 'chunk':
            spans = [v for c, v in e[1].spans.items() if c not in dropped]
        elif e[0] == 'message' and e[1].channel_id not in dropped:
            spans = [(e[1].log_time, e[1].log_time)]
        else:
            continue
        for lo, hi in spans:
            t0 = lo if t0 is None else min(t0, lo)
            t1 = hi if t1 is None else max(t1, hi)
    return t0, t1


def _recovered_info(mcap_path: str, channels: dict, schemas: dict, counts: dict, times,
                    custom_data: dict, ros_distro: str) -> dict:
    """metadata.yaml's body for the recovered data, by the function BagWriter uses."""
    topics: dict = {}
    for cid in sorted(channels):
        c = channels[cid]
        s = schemas.get(c.schema_id)
        text = c.metadata.get('offered_qos_profiles', '')
        try:
            qos = (yaml.safe_load(text) or []) if text else []
        except yaml.YAMLError:
            qos = []
        t = topics.setdefault(c.topic, {'type': s.name if s else '', 'qos': qos,
                                        'hash': c.metadata.get('topic_type_hash', ''), 'count': 0})
        t['count'] += counts.get(cid, 0)
    n = sum(counts.get(c, 0) for c in channels)
    return bag_info(os.path.basename(mcap_path), topics, n, times[0], times[1], custom_data,
                    ros_distro)


def _custom_and_distro(plan: _Plan, old_info: dict | None) -> tuple[dict, str, str]:
    """custom_data and ros_distro: from a readable metadata.yaml, else the rosbag2 record the
    writer left at close, else the smartbeam_run record (what BagWriter would have written)."""
    if old_info is not None:
        return (dict(old_info.get('custom_data') or {}), str(old_info.get('ros_distro') or 'kilted'),
                'metadata.yaml')
    for rec in reversed(plan.old_rosbag2):
        try:
            doc = yaml.safe_load(rec.metadata.get('serialized_metadata', ''))
        except yaml.YAMLError:
            continue
        if isinstance(doc, dict):
            return (dict(doc.get('custom_data') or {}), str(doc.get('ros_distro') or 'kilted'),
                    f'the {ROSBAG2_RECORD} metadata record')
    custom = {}
    for e in plan.entries:
        if e[0] == 'metadata' and e[1].name == CONFIG_RECORD and CONFIG_KEY in e[1].metadata:
            custom = {CUSTOM_DATA_KEY: e[1].metadata[CONFIG_KEY]}
    return custom, os.environ.get('ROS_DISTRO') or 'kilted', f'the {CONFIG_RECORD} record'


# ----------------------------------------------------------------- pass 2: the new file
class _Out:
    """Sequential MCAP output: position and data-section CRC."""

    def __init__(self, f):
        self.f, self.pos, self.crc = f, 0, 0

    def write(self, data: bytes) -> None:
        _fault('write')
        self.f.write(data)
        self.crc = zlib.crc32(data, self.crc)
        self.pos += len(data)

    def record(self, rec) -> int:
        rb = RecordBuilder()
        rec.write(rb)
        data = rb.end()
        self.write(data)
        return len(data)


def _message_digest(crc: int, m: Message) -> int:
    return zlib.crc32(m.data, zlib.crc32(MSG.pack(m.channel_id, m.sequence, m.log_time,
                                                  m.publish_time), crc))


def _encode_chunk(records: list) -> tuple[Chunk, list]:
    rb, inner = RecordBuilder(), []
    for r in records:
        inner.append((rb.count, r))
        r.write(rb)
    data = rb.end()
    times = [r.log_time for r in records if isinstance(r, Message)] or [0]
    return Chunk(compression='', data=data, message_start_time=min(times),
                 message_end_time=max(times), uncompressed_crc=zlib.crc32(data),
                 uncompressed_size=len(data)), inner


def _write_mcap(src: str, dst, plan: _Plan, schemas: dict, channels: dict, extra: list,
                dropped: set, info: dict, notes: list) -> dict:
    """Pass 2: the repaired file. Chunks that verify again are copied byte for byte (with
    MessageIndex records rebuilt); a chunk is re-encoded only to drop unattributable messages
    or fix a damaged header. Returns what the verification expects."""
    out = _Out(dst)
    out.write(MAGIC)
    out.record(plan.header or Header(PROFILE, 'smartbeam_ros reindex (original header lost)'))
    for r in sorted(extra, key=lambda r: (isinstance(r, Channel), r.id)):
        out.record(r)
    chunk_indexes, metadata_indexes, attachment_indexes = [], [], []
    counts: dict = {}
    digest, t0, t1, n_total = 0, None, None, 0
    loose: list = []

    def emit_chunk(raw: bytes | None, chunk: Chunk, inner: list) -> None:
        nonlocal digest, t0, t1, n_total
        start = out.pos
        if raw is None:
            rb = RecordBuilder()
            chunk.write(rb)
            raw = rb.end()
        out.write(raw)
        mi_start = out.pos
        index: dict = {}
        for off, r in inner:
            if isinstance(r, Message):
                index.setdefault(r.channel_id, []).append((r.log_time, off))
                counts[r.channel_id] = counts.get(r.channel_id, 0) + 1
                digest = _message_digest(digest, r)
                n_total += 1
                t0 = r.log_time if t0 is None else min(t0, r.log_time)
                t1 = r.log_time if t1 is None else max(t1, r.log_time)
        offsets = {}
        for cid, recs in index.items():
            offsets[cid] = out.pos
            out.record(MessageIndex(cid, recs))
        chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
            chunk_start_offset=start, chunk_length=len(raw), message_index_offsets=offsets,
            message_index_length=out.pos - mi_start, compression=chunk.compression,
            compressed_size=len(chunk.data), uncompressed_size=chunk.uncompressed_size))

    def flush_loose() -> None:
        if loose:
            emit_chunk(None, *_encode_chunk(loose))
            notes.append(f'{len(loose)} messages outside chunks written into a new chunk')
            loose.clear()

    current = dump_yaml(info)
    kept_rosbag2 = False
    fd = os.open(src, os.O_RDONLY)
    try:
        for e in plan.entries:
            if e[0] == 'rosbag2':   # kept where it is if it is still right, else replaced
                if e[1].metadata.get('serialized_metadata') != current or kept_rosbag2:
                    continue
                kept_rosbag2 = True
                e = ('metadata', e[1])
            if e[0] == 'message':
                if e[1].channel_id not in dropped:
                    loose.append(e[1])
                continue
            flush_loose()
            if e[0] == 'metadata':
                at = out.pos
                n = out.record(e[1])
                metadata_indexes.append(MetadataIndex(offset=at, length=n, name=e[1].name))
            elif e[0] == 'attachment':
                raw = pread(fd, e[1], e[2])
                rec = parse(raw[0], raw, start=9)
                at = out.pos
                out.write(raw)
                attachment_indexes.append(AttachmentIndex(
                    offset=at, length=len(raw), log_time=rec.log_time, create_time=rec.create_time,
                    data_size=len(rec.data), name=rec.name, media_type=rec.media_type))
            elif e[0] == 'chunk':
                cp: _ChunkPlan = e[1]
                raw = pread(fd, cp.offset, cp.length)
                try:
                    chunk, inner = read_chunk(raw)
                except Bad as exc:
                    raise ReindexError(f'{src}: the chunk at byte {cp.offset} verified on the first '
                                       f'pass but not now ({exc}); is the file being written?') from None
                msgs = [r for _, r in inner if isinstance(r, Message)]
                if len(msgs) != cp.n:
                    raise ReindexError(f'{src}: the chunk at byte {cp.offset} changed during reindex')
                keep = [r for _, r in inner if not (isinstance(r, Message) and r.channel_id in dropped)]
                times = [m.log_time for m in msgs if m.channel_id not in dropped]
                exact = (raw[:9] == HDR.pack(Opcode.CHUNK, len(raw) - 9) and len(keep) == len(inner)
                         and (not times or (min(times), max(times))
                              == (chunk.message_start_time, chunk.message_end_time)))
                if exact:
                    emit_chunk(raw, chunk, inner)
                elif times:
                    emit_chunk(None, *_encode_chunk(keep))
        flush_loose()
        if not kept_rosbag2:
            at = out.pos
            n = out.record(Metadata(name=ROSBAG2_RECORD, metadata={'serialized_metadata': current}))
            metadata_indexes.append(MetadataIndex(offset=at, length=n, name=ROSBAG2_RECORD))
    finally:
        os.close(fd)
    out.record(DataEnd(out.crc))
    _write_summary(out, schemas, channels, counts, chunk_indexes, metadata_indexes,
                   attachment_indexes, t0, t1, n_total)
    return {'counts': counts, 'digest': digest, 'messages': n_total, 'chunks': len(chunk_indexes),
            'metadata': [m.name for m in metadata_indexes], 'size': out.pos}


def _write_summary(out: _Out, schemas, channels, counts, chunk_indexes, metadata_indexes,
                   attachment_indexes, t0, t1, n_total) -> None:
    """The summary section and footer, laid out as mcap.writer.Writer.finish does."""
    start = out.pos
    rb = RecordBuilder()
    offsets = []

    def group(op, records):
        g = rb.count
        for r in records:
            r.write(rb)
        offsets.append(SummaryOffset(group_opcode=op, group_start=start + g, group_length=rb.count - g))

    group(Opcode.SCHEMA, [schemas[k] for k in sorted(schemas)])
    group(Opcode.CHANNEL, [channels[k] for k in sorted(channels)])
    group(Opcode.STATISTICS, [Statistics(
        attachment_count=len(attachment_indexes), channel_count=len(channels),
        channel_message_counts=dict(counts), chunk_count=len(chunk_indexes), message_count=n_total,
        message_end_time=t1 or 0, message_start_time=t0 or 0, metadata_count=len(metadata_indexes),
        schema_count=len(schemas))])
    group(Opcode.CHUNK_INDEX, chunk_indexes)
    group(Opcode.ATTACHMENT_INDEX, attachment_indexes)
    group(Opcode.METADATA_INDEX, metadata_indexes)
    offset_start = start + rb.count
    for o in offsets:
        o.write(rb)
    data = rb.end()
    crc = zlib.crc32(struct.pack('<BQQQ', Opcode.FOOTER, 20, start, offset_start), zlib.crc32(data))
    out.write(data)
    out.record(Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc))
    out.write(MAGIC)


def _verify(path: str, expect: dict) -> str:
    """'' when the file reads back as written with mcap's seeking reader (CRCs on: the
    summary, every message's bytes, the metadata records) and its streaming reader (every
    record in file order); else the problem."""
    from mcap.reader import NonSeekingReader, make_reader
    nonzero = {c: n for c, n in expect['counts'].items() if n}
    try:
        with open(path, 'rb') as f:
            r = make_reader(f, validate_crcs=True)
            st = r.get_summary().statistics
            if st.message_count != expect['messages']:
                return f'summary lists {st.message_count} messages, {expect["messages"]} were written'
            if {c: n for c, n in st.channel_message_counts.items() if n} != nonzero:
                return 'summary per-channel counts differ from what was written'
            crc, n, per = 0, 0, {}
            for _, _, m in r.iter_messages(log_time_order=False):
                crc = _message_digest(crc, m)
                n += 1
                per[m.channel_id] = per.get(m.channel_id, 0) + 1
            if (n, per, crc) != (expect['messages'], nonzero, expect['digest']):
                return f'read back {n} messages, not the {expect["messages"]} written (or other bytes)'
            if [m.name for m in r.iter_metadata()] != expect['metadata']:
                return 'metadata records differ from what was written'
        with open(path, 'rb') as f:
            n = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False))
            if n != expect['messages']:
                return f'streaming read gives {n} messages'
    except Exception as exc:  # noqa: BLE001 - any reader failure is a verification failure
        return f'mcap reader: {exc.__class__.__name__}: {str(exc)[:200]}'
    return ''


# ----------------------------------------------------------------- reindex
def _locate(bag_dir: str) -> tuple[str, dict | None, str]:
    """(the one .mcap file, the readable metadata.yaml body or None, its problem)."""
    if not os.path.exists(bag_dir):
        raise BagError(f'{bag_dir}: no such file or directory')
    if not os.path.isdir(bag_dir):
        raise BagError(f'{bag_dir}: not a bag directory (reindex takes the directory that holds '
                       'the .mcap file)')
    meta = os.path.join(bag_dir, 'metadata.yaml')
    try:
        old_info, meta_problem = (inspect_bag_info(meta) if os.path.lexists(meta)
                                  else (None, f'{meta}: missing'))
    except BagError as exc:   # a newer, well-formed metadata.yaml: not ours to rewrite
        raise ReindexError(f'{exc}; not reindexing') from None
    mcaps = sorted(n for n in os.listdir(bag_dir) if n.endswith('.mcap'))
    if old_info is not None:
        listed = [os.path.basename(n) for n in old_info['relative_file_paths']]
        if len(listed) == 1 and listed[0] in mcaps:
            mcaps = listed
    if not mcaps:
        raise BagError(f'{bag_dir}: not a bag (no .mcap file)')
    if len(mcaps) > 1:
        raise ReindexError(f'{bag_dir}: holds {len(mcaps)} .mcap files; reindex handles one-file '
                           'bags (what BagWriter writes)')
    mcap = os.path.join(bag_dir, mcaps[0])
    try:
        with open(mcap, 'rb') as f:
            magic = f.read(8)
    except OSError as exc:
        raise ReindexError(f'{mcap}: cannot read ({os_reason(exc)})') from None
    if magic != MAGIC:
        raise BagError(f'{mcap}: not an MCAP file (bad magic)')
    return mcap, old_info, meta_problem


def _clear_leftovers(mcap: str, rep: ReindexReport) -> None:
    """What an interrupted reindex can leave: its tmp file, and .orig links to unchanged files."""
    tmp = mcap + '.reindex.tmp'
    if os.path.lexists(tmp):
        remove_quietly(tmp)  # ours: the original was never replaced by it
        rep.notes.append(f'removed {os.path.basename(tmp)} left by an interrupted reindex')
    meta = os.path.join(os.path.dirname(mcap), 'metadata.yaml')
    for path in (mcap, meta):
        orig = path + '.orig'
        if os.path.isfile(orig) and os.path.isfile(path) and os.path.samefile(orig, path):
            remove_quietly(orig)  # a second name of the same file, left between link and replace
            rep.notes.append(f'removed {os.path.basename(orig)}: a hard link to the unchanged '
                             'file, left by an interrupted reindex')


def reindex(bag_dir: str, *, keep_original: bool | None = None) -> ReindexReport:
    """Rebuild the summary, indexes and metadata.yaml of the bag in ``bag_dir`` (see the
    module docstring). ``keep_original`` None: keep the original bytes as
    ``<name>_0.mcap.orig`` unless they are exactly the first bytes of the repaired file;
    True: always; False: never (accepting that skipped bytes are gone).
    Raises BagError for input that is not a bag, ReindexError when it cannot repair."""
    t_start = time.monotonic()
    bag_dir = os.path.abspath(bag_dir)
    mcap, old_info, meta_problem = _locate(bag_dir)
    meta = os.path.join(bag_dir, 'metadata.yaml')
    tmp, orig = mcap + '.reindex.tmp', mcap + '.orig'
    rep = ReindexReport(bag=bag_dir, mcap=mcap)
    try:
        lock_fd = os.open(mcap, os.O_RDONLY)
    except OSError as exc:
        raise ReindexError(f'{mcap}: cannot read ({os_reason(exc)})') from None
    try:
        if not try_lock(lock_fd):
            raise ReindexError(f'{mcap}: is being written (a BagWriter holds its lock); stop the '
                               'recorder first')
        _clear_leftovers(mcap, rep)
        try:
            plan, scanrep = _plan(mcap)
        except BagError as exc:   # the magic was checked: this is an I/O error
            raise ReindexError(str(exc)) from None
        _reindex(rep, plan, scanrep, mcap, tmp, orig, meta, old_info, meta_problem, keep_original)
    finally:
        os.close(lock_fd)
    rep.seconds = time.monotonic() - t_start
    return rep


def _reindex(rep: ReindexReport, plan: _Plan, scanrep: ScanReport, mcap: str, tmp: str, orig: str,
             meta: str, old_info: dict | None, meta_problem: str, keep_original: bool | None) -> None:
    bag_dir = rep.bag
    rep.scan = scanrep
    schemas, channels, extra, dropped = _resolve_defs(plan, scanrep, rep.notes)
    counts = {c: n for c, n in scanrep.counts.items() if c in channels}
    custom, distro, source = _custom_and_distro(plan, old_info)
    info = _recovered_info(mcap, channels, schemas, counts, _times(plan, dropped), custom, distro)
    rep.skipped = list(scanrep.skipped)
    rep.tail_cut, rep.truncated = scanrep.tail_cut, scanrep.truncated
    rep.messages = info['message_count']
    rep.topics = {t['topic_metadata']['name']: t['message_count']
                  for t in info['topics_with_message_count']}
    rep.chunks = scanrep.chunks

    summary = scanrep.summary_record
    mcap_ok = (scanrep.footer and summary is not None and not scanrep.skipped and not dropped
               and not any(e[0] == 'message' for e in plan.entries)
               and summary.statistics is not None
               and summary.statistics.message_count == scanrep.messages
               and {c: n for c, n in summary.statistics.channel_message_counts.items() if n}
               == {c: n for c, n in scanrep.counts.items() if n}
               and sorted(ci.chunk_start_offset for ci in summary.chunk_indexes) == plan.chunk_offsets)
    yaml_ok = old_info is not None and all(old_info.get(k) == info.get(k) for k in _DERIVED_KEYS)
    if mcap_ok and yaml_ok:
        rep.action = NOTHING_TO_DO
        rep.notes.append('the MCAP file is complete (summary intact, every chunk verifies) and '
                         'metadata.yaml agrees with it')
        return
    if not mcap_ok and rep.messages == 0 and (scanrep.damaged or scanrep.messages):
        why = ('no chunk verifies' if not scanrep.messages else
               f'{scanrep.messages} messages in {scanrep.chunks} chunks verify, but the Channel '
               'records that name their topics were lost')
        raise ReindexError(f'{mcap}: nothing recoverable ({why}; {len(scanrep.skipped)} damaged '
                           f'range(s) from byte {scanrep.skipped[0].start}); nothing was changed')
    meta_backup = meta + '.orig'
    if os.path.isfile(meta) and os.path.lexists(meta_backup):
        raise ReindexError(f'{meta_backup} exists from an earlier reindex; move it away first')
    if not mcap_ok and os.path.lexists(orig) and keep_original is not False:
        raise ReindexError(f'{orig} exists from an earlier reindex; move it away first')

    if mcap_ok:
        rep.action = METADATA_WRITTEN
        rep.notes.append('the MCAP file is complete; only metadata.yaml was ' +
                         (f'unreadable ({meta_problem})' if old_info is None else 'out of date'))
    else:
        rep.notes.append(f'custom_data and ros_distro from {source}')
        if CUSTOM_DATA_KEY in custom and not any(e[0] == 'metadata' and e[1].name == CONFIG_RECORD
                                                 for e in plan.entries):
            plan.entries.insert(0, ('metadata', Metadata(
                name=CONFIG_RECORD, metadata={CONFIG_KEY: custom[CUSTOM_DATA_KEY]})))
            rep.notes.append(f'the {CONFIG_RECORD} record (lost) written again from {source}')
        if plan.old_rosbag2 and all(r.metadata.get('serialized_metadata') != dump_yaml(info)
                                    for r in plan.old_rosbag2):
            rep.notes.append(f'the old {ROSBAG2_RECORD} metadata record (counts before the '
                             'damage) is replaced by a new one')
        _rewrite(rep, plan, schemas, channels, extra, dropped, info, counts, mcap, tmp, orig,
                 keep_original)
        rep.action = REWRITTEN

    if os.path.isfile(meta):
        try:
            os.link(meta, meta_backup)
            rep.metadata_backup = meta_backup
        except OSError as exc:
            raise ReindexError(f'{meta}: cannot keep a backup ({os_reason(exc)}); metadata.yaml '
                               'not written' + _state(rep)) from None
    try:
        _fault('metadata')
        atomic_write(meta, metadata_text(info), fsync=True)
    except OSError as exc:
        raise ReindexError(f'{meta}: cannot write ({os_reason(exc)})' + _state(rep)
                           + '; run reindex again to write metadata.yaml') from None
    fsync_dir(bag_dir)


def _state(rep: ReindexReport) -> str:
    if rep.action == REWRITTEN:
        return ('; the MCAP file is repaired' +
                (f', the original bytes are in {rep.original}' if rep.original else ''))
    return '; the MCAP file is unchanged'


def _rewrite(rep, plan, schemas, channels, extra, dropped, info, counts, mcap, tmp, orig,
             keep_original) -> None:
    """Write the repaired file, verify it, keep the original as asked, replace."""
    linked = ''
    try:
        f = open(tmp, 'xb')
    except OSError as exc:
        raise ReindexError(f'{tmp}: cannot create ({os_reason(exc)}); nothing was changed') from None
    try:
        with f:
            written = _write_mcap(mcap, f, plan, schemas, channels, extra, dropped, info, rep.notes)
            f.flush()
            os.fsync(f.fileno())
        _fault('verify')
        problem = _verify(tmp, written)
        if not problem and {c: n for c, n in written['counts'].items() if n} != \
                {c: n for c, n in counts.items() if n}:
            problem = 'per-channel counts differ from what the scan recovered'
        if problem:
            raise ReindexError(f'{tmp}: verification failed ({problem}); nothing was changed')
        rep.chunks = written['chunks']
        keep = keep_original
        if keep is None:
            keep = not is_prefix(mcap, tmp)
            if not keep:
                rep.notes.append(f'the original bytes are the first {os.path.getsize(mcap)} bytes '
                                 'of the repaired file; no .orig kept')
        if keep:
            _fault('link')
            try:
                os.link(mcap, orig)
                linked = 'link'
            except OSError as exc:
                if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EXDEV, errno.EMLINK):
                    raise
                os.rename(mcap, orig)   # no hard links here: two renames, never a copy
                linked = 'rename'
            rep.original = orig
        _fault('replace')
        os.replace(tmp, mcap)
        linked = ''
        fsync_dir(rep.bag)
    except ReindexError:
        remove_quietly(tmp)
        raise
    except OSError as exc:
        remove_quietly(tmp)
        _undo_keep(mcap, orig, linked)
        rep.original = None
        where = 'the original is unchanged' if os.path.isfile(mcap) else f'the original is at {orig}'
        raise ReindexError(f'{mcap}: reindex failed ({os_reason(exc)}); {where}') from None
    except BaseException:
        remove_quietly(tmp)
        _undo_keep(mcap, orig, linked)
        raise


def _undo_keep(mcap: str, orig: str, how: str) -> None:
    """Undo keeping the original when the replace did not happen (the original is unchanged)."""
    try:
        if how == 'link' and os.path.samefile(mcap, orig):
            os.unlink(orig)
        elif how == 'rename' and not os.path.exists(mcap):
            os.rename(orig, mcap)
    except OSError:
        pass

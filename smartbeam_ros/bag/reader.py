"""BagReader: a bag directory (or one .mcap file) read with the mcap package."""
from __future__ import annotations

import json
import os
from typing import Iterable, Iterator

import yaml

from .arrays import first_dims, read_arrays, read_tagged
from .errors import BagError
from .format import CONFIG_KEY, CONFIG_RECORD, CUSTOM_DATA_KEY, STORAGE_ID
from .indexed import messages as indexed_messages, read_index
from .metadata import inspect_bag_info
from .records import MAGIC
from .scan import Skip, scan


class BagReader:
    """Read a bag directory (or one .mcap file) with the mcap package.

    Attributes: ``topics`` {name: type}, ``message_counts`` {name: n},
    ``qos`` {name: [offered profile dicts]}, ``metadata`` (the run config dict,
    or {}), ``truncated`` (no summary: read up to the last complete chunk),
    ``warnings`` (one-line strings), ``bag_info`` (metadata.yaml body or None),
    ``start_ns``/``end_ns``, ``files``. Unreadable input raises BagError.

    Damage does not stop it: every chunk that verifies is read, each range it could not
    use is one warning line and a ``scan.Skip`` in ``skipped``, and ``damaged`` says so. A
    metadata.yaml that cannot be read is a warning, and the .mcap files are read directly.
    With an intact summary a damaged chunk is found only when it is read (``messages``),
    as mcap's reader finds it, so ``message_counts`` still include it until then;
    ``verify=True`` checks every chunk on opening instead (counts exact, file order).
    """

    def __init__(self, path: str, verify: bool = False):
        self.path = str(path)
        self.verify = verify
        self.skipped: list[Skip] = []
        self._summaries: dict = {}   # path -> records.Summary, for the indexed files
        self._skipped_chunks: set = set()
        self.warnings: list[str] = []
        self.bag_info: dict | None = None
        self.files = self._locate()
        self.topics: dict[str, str] = {}
        self.message_counts: dict[str, int] = {}
        self.qos: dict[str, list] = {}
        self.metadata: dict = {}
        self.records: dict[str, dict] = {}   # Metadata records by name (last wins)
        self.truncated = False
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.library = ''
        self.profile = ''
        self._scan_files: set[str] = set()
        for f in self.files:
            self._index(f)
        self._load_config()
        self._check_counts()

    # -------------------------------------------------------------- locating
    def _locate(self) -> list[str]:
        p = self.path
        if not os.path.exists(p):
            raise BagError(f'{p}: no such file or directory')
        if os.path.isfile(p):
            return [p]
        meta = os.path.join(p, 'metadata.yaml')
        present = sorted(os.path.join(p, n) for n in os.listdir(p) if n.endswith('.mcap'))
        if os.path.lexists(meta):
            info, problem = inspect_bag_info(meta)
            if info is not None:
                if info.get('storage_identifier') != STORAGE_ID:
                    raise BagError(f'{meta}: storage {info.get("storage_identifier")!r} '
                                   'is not supported; allowed: mcap')
                files = [os.path.join(p, os.path.basename(n)) for n in info['relative_file_paths']]
                missing = [f for f in files if not os.path.isfile(f)]
                if not missing:
                    self.bag_info = info
                    return files
                problem = (f'{p}: storage file {os.path.basename(missing[0])} listed in '
                           'metadata.yaml is missing')
            if not present:
                raise BagError(f'{problem}, and the directory holds no .mcap file')
            self.warnings.append(f'{problem}; reading the .mcap file(s) of the directory directly')
            return present
        files = present
        if not files:
            raise BagError(f'{p}: not a bag (no metadata.yaml and no .mcap file)')
        self.warnings.append(f'{p}: no metadata.yaml (the recording was not closed cleanly); '
                             'reading the MCAP file directly')
        return files

    # -------------------------------------------------------------- indexing
    def _index(self, path: str) -> None:
        try:
            self._index_file(path)
        except OSError as exc:
            raise BagError(f'{path}: cannot read ({exc.strerror or exc.__class__.__name__})') from None

    def _index_file(self, path: str) -> None:
        size = os.path.getsize(path)
        with open(path, 'rb') as f:
            if f.read(8) != MAGIC:
                raise BagError(f'{path}: not an MCAP file (bad magic)')
            state, index = read_index(f.fileno(), size)   # checks the summary CRC
        if state.startswith('damaged'):
            self.warnings.append(f'{path}: summary {state}; reading the file by scanning it')
        if index is None or self.verify:
            self._scan_files.add(path)
            self._index_by_scan(path, size)
            return
        summary, stats = index.summary, index.summary.statistics
        self._summaries[path] = summary
        for sk in index.skipped:   # a damaged Header or Metadata record: no message lost
            self._skip(path, sk)
        if index.header is not None:
            self.profile, self.library = index.header.profile, index.header.library
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            self._add_channel(ch, schema, stats.channel_message_counts.get(cid, 0))
        for rec in index.records:
            self.records[rec.name] = dict(rec.metadata)
        if stats.message_count:
            self._extend_time(stats.message_start_time, stats.message_end_time)

    def _add_channel(self, ch, schema, count: int) -> None:
        type_name = schema.name if schema is not None else ''
        self.topics[ch.topic] = type_name
        self.message_counts[ch.topic] = self.message_counts.get(ch.topic, 0) + count
        text = ch.metadata.get('offered_qos_profiles', '')
        try:
            self.qos[ch.topic] = (yaml.safe_load(text) or []) if text else []
        except yaml.YAMLError:
            self.qos[ch.topic] = []
            self.warnings.append(f'{self.path}: channel {ch.topic} has unreadable offered_qos_profiles')

    def _extend_time(self, start: int, end: int) -> None:
        self.start_ns = start if self.start_ns is None else min(self.start_ns, start)
        self.end_ns = end if self.end_ns is None else max(self.end_ns, end)

    def _index_by_scan(self, path: str, size: int) -> None:
        from mcap.records import Channel, Header, Message, Metadata, Schema
        schemas, counts, channels = {}, {}, {}
        start = end = None
        state = {}
        for rec in scan(path, size, state):
            if isinstance(rec, Message):
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
                start = rec.log_time if start is None else min(start, rec.log_time)
                end = rec.log_time if end is None else max(end, rec.log_time)
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Metadata):
                self.records[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Header):
                self.profile, self.library = rec.profile, rec.library
        for cid, ch in channels.items():
            self._add_channel(ch, schemas.get(ch.schema_id), counts.get(cid, 0))
        if start is not None:
            self._extend_time(start, end)
        rep = state['report']
        self.skipped += rep.skipped
        self.warnings += [f'{path}: {sk.line(rep.topics)}' for sk in rep.skipped if sk.kind != 'tail']
        if not state['complete']:
            self.truncated = True
            n = sum(n for c, n in counts.items() if c in channels)
            tail = ''.join(f'; {sk.line(rep.topics)}' for sk in rep.skipped if sk.kind == 'tail')
            self.warnings.append(
                f'{path}: truncated at byte {state["stop"]} of {size} (no summary; the writer did '
                f'not close); read {n} messages up to the last complete chunk{tail}')
        self.warnings += [f'{path}: {note}' for note in rep.notes]
        orphans = {c: n for c, n in counts.items() if c not in channels}
        if orphans:
            self.warnings.append(f'{path}: {sum(orphans.values())} messages on channel id(s) '
                                 f'{sorted(orphans)} have no Channel record (it was in a damaged '
                                 'chunk); skipped')

    def _load_config(self) -> None:
        text = self.records.get(CONFIG_RECORD, {}).get(CONFIG_KEY)
        source = f'MCAP metadata record {CONFIG_RECORD}'
        if text is None and self.bag_info:
            text = (self.bag_info.get('custom_data') or {}).get(CUSTOM_DATA_KEY)
            source = f'metadata.yaml custom_data {CUSTOM_DATA_KEY}'
        if text is None:
            return
        try:
            cfg = json.loads(text)
        except ValueError:
            self.warnings.append(f'{self.path}: run configuration ({source}) is not valid JSON')
            return
        if isinstance(cfg, dict):
            self.metadata = cfg
        else:
            self.warnings.append(f'{self.path}: run configuration ({source}) is not a JSON object')

    def _check_counts(self) -> None:
        if not self.bag_info or self.truncated:
            return
        listed = self.bag_info.get('message_count')
        total = sum(self.message_counts.values())
        if listed != total:
            self.warnings.append(f'{self.path}: metadata.yaml lists {listed} messages, '
                                 f'the MCAP file holds {total}')

    # -------------------------------------------------------------- reading
    def messages(self, topics: Iterable[str] | str | None = None
                 ) -> Iterator[tuple[str, bytes, int, int]]:
        """(topic, CDR bytes, log_time_ns, publish_time_ns) in log-time order (file order
        for a truncated file: the recorder's order of taking, which in lockstep runs ahead of
        log time by the batch it takes at once, since samples carry their own t_k)."""
        if isinstance(topics, str):
            topics = [topics]
        wanted = None if topics is None else set(topics)
        for path in self.files:
            if path in self._scan_files:
                yield from self._scan_messages(path, wanted)
            else:
                yield from self._indexed_messages(path, wanted)

    def _indexed_messages(self, path: str, wanted):
        summary = self._summaries[path]
        for topic, msg in indexed_messages(path, summary, wanted, lambda sk: self._skip(path, sk)):
            yield topic, msg.data, msg.log_time, msg.publish_time

    def _skip(self, path: str, sk: Skip) -> None:
        """A chunk behind an intact index that does not verify: one warning, once."""
        if (path, sk.start) in self._skipped_chunks:
            return
        self._skipped_chunks.add((path, sk.start))
        self.skipped.append(sk)
        topics = {c: ch.topic for c, ch in self._summaries[path].channels.items()}
        self.warnings.append(f'{path}: {sk.line(topics)}')

    @property
    def damaged(self) -> bool:
        """Some range of the data could not be used (messages lost, or a damaged record);
        a file that merely ends early is ``truncated``."""
        return any(sk.kind != 'tail' for sk in self.skipped)

    def _scan_messages(self, path: str, wanted):
        from mcap.records import Channel, Message
        topic_of = {}
        for rec in scan(path, os.path.getsize(path), {}):
            if isinstance(rec, Channel):
                topic_of[rec.id] = rec.topic
            elif isinstance(rec, Message):
                topic = topic_of.get(rec.channel_id)
                if topic is not None and (wanted is None or topic in wanted):
                    yield topic, rec.data, rec.log_time, rec.publish_time

    def arrays(self, topic: str):
        """(log_ns (n,) int64, data (n, width) float64) of a Float64MultiArray topic."""
        return read_arrays(self, [topic])[topic]

    def arrays_many(self, topics: Iterable[str]) -> dict:
        """{topic: (log_ns, data)} for several Float64MultiArray topics in one pass over the file."""
        return read_arrays(self, topics)

    def tagged(self, topics: Iterable[str]) -> dict:
        """{topic: arrays.Tagged} (data with sample tags and both times), one pass."""
        return read_tagged(self, topics)

    def dims(self, topic: str) -> list[tuple[str, int, int]]:
        """The data layout (label, size, stride) of the first message on ``topic`` (without
        its sample tag), or []."""
        return first_dims(self, topic)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


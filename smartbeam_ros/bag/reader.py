"""BagReader: a bag directory (or one .mcap file) read with the mcap package."""
from __future__ import annotations

import json
import os
from typing import Iterable, Iterator

import yaml

from .arrays import first_dims, read_arrays, read_tagged
from .errors import BagError
from .format import CONFIG_KEY, CONFIG_RECORD, CUSTOM_DATA_KEY, STORAGE_ID
from .metadata import read_bag_info
from .scan import scan, why


class BagReader:
    """Read a bag directory (or one .mcap file) with the mcap package.

    Attributes: ``topics`` {name: type}, ``message_counts`` {name: n},
    ``qos`` {name: [offered profile dicts]}, ``metadata`` (the run config dict,
    or {}), ``truncated`` (no summary: read up to the last complete chunk),
    ``warnings`` (one-line strings), ``bag_info`` (metadata.yaml body or None),
    ``start_ns``/``end_ns``, ``files``. Unreadable input raises BagError.
    """

    def __init__(self, path: str):
        self.path = str(path)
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
        if os.path.isfile(meta):
            self.bag_info = read_bag_info(meta)
            names = self.bag_info.get('relative_file_paths') or []
            if not isinstance(names, list) or not names:
                raise BagError(f'{meta}: lists no storage files (relative_file_paths)')
            files = [os.path.join(p, os.path.basename(str(n))) for n in names]
            missing = [f for f in files if not os.path.isfile(f)]
            if missing:
                raise BagError(f'{p}: storage file {os.path.basename(missing[0])} listed in '
                               'metadata.yaml is missing')
            if self.bag_info.get('storage_identifier') != STORAGE_ID:
                raise BagError(f'{meta}: storage {self.bag_info.get("storage_identifier")!r} '
                               'is not supported; allowed: mcap')
            return files
        files = sorted(os.path.join(p, n) for n in os.listdir(p) if n.endswith('.mcap'))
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
        from mcap.reader import make_reader
        size = os.path.getsize(path)
        with open(path, 'rb') as f:
            if f.read(8) != b'\x89MCAP0\r\n':
                raise BagError(f'{path}: not an MCAP file (bad magic)')
            f.seek(0)
            try:
                reader = make_reader(f, validate_crcs=True)
                summary = reader.get_summary()
                stats = summary.statistics if summary is not None else None
                if stats is not None:
                    header = reader.get_header()
                    records = list(reader.iter_metadata())
            except Exception:  # noqa: BLE001 - no usable footer/summary: scan instead
                stats = None
        if stats is None:
            self._scan_files.add(path)
            self._index_by_scan(path, size)
            return
        self.profile, self.library = header.profile, header.library
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            self._add_channel(ch, schema, stats.channel_message_counts.get(cid, 0))
        for rec in records:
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
        if not state['complete']:
            self.truncated = True
            n = sum(counts.values())
            self.warnings.append(
                f'{path}: truncated at byte {state["stop"]} of {size} (no summary; the writer did '
                f'not close); read {n} messages up to the last complete chunk')
        elif state.get('note'):
            self.warnings.append(f'{path}: {state["note"]}')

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
        for a truncated file, which this writer keeps in log-time order too)."""
        if isinstance(topics, str):
            topics = [topics]
        wanted = None if topics is None else set(topics)
        for path in self.files:
            if path in self._scan_files:
                yield from self._scan_messages(path, wanted)
            else:
                yield from self._indexed_messages(path, wanted)

    def _indexed_messages(self, path: str, wanted):
        from mcap.reader import make_reader
        with open(path, 'rb') as f:
            reader = make_reader(f, validate_crcs=True)
            it = reader.iter_messages(topics=None if wanted is None else sorted(wanted),
                                      log_time_order=True)
            while True:
                try:
                    _, channel, msg = next(it)
                except StopIteration:
                    return
                except Exception as exc:  # noqa: BLE001 - corrupt chunk behind a valid index
                    raise BagError(f'{path}: corrupted MCAP data ({why(exc)})') from None
                yield channel.topic, msg.data, msg.log_time, msg.publish_time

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


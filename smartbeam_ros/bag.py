"""rosbag2-compatible MCAP bags, written and read without rosbag2.

A bag is what ``ros2 bag record -s mcap`` leaves behind (rosbag2_storage_mcap,
Kilted):

    <dir>/<name>_0.mcap    MCAP, profile ``ros2``, chunked, uncompressed
    <dir>/metadata.yaml    rosbag2_bagfile_information, version 9

- one Schema per type, name ``pkg/msg/Type``, encoding ``ros2msg``, data = the
  installed .msg text with every dependency appended once, depth first, as
  rosbag2's LocalMessageDefinitionSource does
  ("\\n" + "=" * 80 + "\\nMSG: std_msgs/MultiArrayLayout\\n" + text);
- one Channel per topic, encoding ``cdr``, metadata ``offered_qos_profiles``
  (YAML text) and ``topic_type_hash`` (RIHS01 hash from the installed .json);
- Message data = the CDR bytes of ``rclpy.serialization.serialize_message`` (or
  raw subscription bytes); log_time = receive time, publish_time = send time (ns);
- a ``rosbag2`` Metadata record (``serialized_metadata``) at close, as
  rosbag2's ``update_metadata`` writes it, and our run configuration as a
  ``smartbeam_run`` Metadata record (``config_json``) right after the header,
  repeated in metadata.yaml ``custom_data``.

Crash safety: the writer closes a chunk (and hands it to the OS) when it holds
``chunk_size`` bytes, spans ``chunk_duration`` seconds of log time, or
``flush_interval`` seconds of wall time have passed since the last chunk. A
killed writer therefore loses only the chunk it was filling; metadata.yaml and
the summary exist only after a clean ``close()``, so an interrupted bag never
looks complete. BagReader reads such a bag by streaming its records up to the
last complete chunk and sets ``truncated``.
"""
from __future__ import annotations

import json
import os
import re
import struct
import sys
import time
from typing import Any, Iterable, Iterator, Mapping

import yaml

from . import __version__
from .params import ConfigError, read_yaml

VERSION = 9                      # rosbag2_bagfile_information version (Jazzy, Kilted)
STORAGE_ID = 'mcap'
PROFILE = 'ros2'
SERIALIZATION = 'cdr'
SCHEMA_ENCODING = 'ros2msg'
DEFAULT_CHUNK_SIZE = 768 * 1024  # libmcap's default, which rosbag2_storage_mcap keeps
DEFAULT_CHUNK_DURATION = 1.0     # s of log time per chunk at most
DEFAULT_FLUSH_INTERVAL = 1.0     # s of wall time between chunks at most (while writing)

CONFIG_RECORD = 'smartbeam_run'           # MCAP Metadata record holding the run config
CONFIG_KEY = 'config_json'
CUSTOM_DATA_KEY = 'smartbeam_run.config_json'  # the same JSON in metadata.yaml custom_data

_INF_SEC, _INF_NSEC = 9223372036, 854775807  # RMW_DURATION_INFINITE as {sec, nsec}
_INFINITE = {'sec': _INF_SEC, 'nsec': _INF_NSEC}

# What rosbag2 records for a default reliable/volatile publisher: the offer as
# discovery reports it (DDS does not carry history/depth, hence unknown/0).
DISCOVERED_DEFAULT_QOS = {
    'history': 'unknown', 'depth': 0, 'reliability': 'reliable', 'durability': 'volatile',
    'deadline': dict(_INFINITE), 'lifespan': dict(_INFINITE), 'liveliness': 'automatic',
    'liveliness_lease_duration': dict(_INFINITE), 'avoid_ros_namespace_conventions': False,
}
_QOS_KEYS = tuple(DISCOVERED_DEFAULT_QOS)


class BagError(ConfigError):
    """An unreadable bag or a misuse of a writer; one line naming the file."""


# ----------------------------------------------------------------- YAML
class _Dumper(yaml.SafeDumper):
    """Block style with indented sequences and ``~`` for null, as yaml-cpp writes."""

    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)

    def ignore_aliases(self, data):
        return True  # never &id001 anchors for repeated QoS durations


_Dumper.add_representer(type(None), lambda d, _: d.represent_scalar('tag:yaml.org,2002:null', '~'))


def _yaml(obj) -> str:
    return yaml.dump(obj, Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=1 << 30)


# ------------------------------------------------------ message definitions
# rosbag2's regexes (local_message_definition_source.cpp), so the dependency
# set and its order (std::set: sorted) are the same.
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
               'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_2 = re.compile(rf'^({_NAME})/({_NAME})$')
_TYPE_3 = re.compile(rf'^({_NAME})/({_NAME})/({_NAME})$')


def _share_dir(package: str) -> str:
    # The wheels do not set AMENT_PREFIX_PATH; their share/ is under sys.prefix.
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory(package)
    except (ImportError, LookupError, ValueError):
        fallback = os.path.join(sys.prefix, 'share', package)
        if os.path.isdir(fallback):
            return fallback
        raise BagError(f'message package {package} is not installed '
                       '(no share directory on AMENT_PREFIX_PATH)') from None


def _split_type(type_name: str) -> tuple[str, str, str]:
    m = _TYPE_3.match(type_name)
    if m:
        return m.group(1), m.group(2), m.group(3)
    m = _TYPE_2.match(type_name)
    if m:
        return m.group(1), 'msg', m.group(2)
    raise BagError(f'message type {type_name!r} is invalid; allowed: package/msg/Type')


def _read_msg(type_name: str) -> tuple[str, str]:
    pkg, ns, name = _split_type(type_name)
    path = os.path.join(_share_dir(pkg), ns, name + '.msg')
    try:
        with open(path, encoding='utf-8', newline='') as f:  # bytes as installed, no newline mapping
            return f.read(), pkg
    except OSError:
        raise BagError(f'no .msg definition for {type_name} ({path})') from None


def _msg_dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if '/' in t else f'{package}/{t}')
    return sorted(deps)


def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text rosbag2 stores for ``type_name``."""
    seen: set[str] = set()

    def full(t: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f'message definition of {type_name} nests too deeply')
        text, pkg = _read_msg(t)
        out = text
        for dep in _msg_dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + '=' * 80 + '\nMSG: ' + dep + '\n' + full(dep, depth - 1)
        return out

    return full(type_name, 50)


def type_description_hash(type_name: str) -> str:
    """RIHS01 hash of the installed type (what discovery reports), or ''."""
    try:
        pkg, ns, name = _split_type(type_name)
        with open(os.path.join(_share_dir(pkg), ns, name + '.json'), encoding='utf-8') as f:
            doc = json.load(f)
    except (BagError, OSError, ValueError):
        return ''
    full = f'{pkg}/{ns}/{name}'
    for entry in doc.get('type_hashes', []):
        if entry.get('type_name') == full:
            return entry.get('hash_string', '')
    return ''


# ----------------------------------------------------------------- QoS
def _duration_dict(value) -> dict:
    if isinstance(value, Mapping):
        return {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
    ns = int(getattr(value, 'nanoseconds', value))  # rclpy Duration or int ns
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def _policy_name(value) -> str:
    # rclpy enums' names lower-cased are rmw's *_policy_to_str names.
    if isinstance(value, str):
        return value.lower()
    name = getattr(value, 'name', None)
    if name is None:
        raise BagError(f'QoS policy {value!r} is invalid; allowed: a name or an rclpy policy')
    return name.lower()


def qos_dict(qos) -> dict:
    """One offered profile as rosbag2 version 9 writes it (from a dict or an rclpy QoSProfile)."""
    if isinstance(qos, Mapping):
        src = {**DISCOVERED_DEFAULT_QOS, **qos}
        get = src.__getitem__
    else:
        def get(key):
            return getattr(qos, key)
    try:
        return {
            'history': _policy_name(get('history')),
            'depth': int(get('depth')),
            'reliability': _policy_name(get('reliability')),
            'durability': _policy_name(get('durability')),
            'deadline': _duration_dict(get('deadline')),
            'lifespan': _duration_dict(get('lifespan')),
            'liveliness': _policy_name(get('liveliness')),
            'liveliness_lease_duration': _duration_dict(get('liveliness_lease_duration')),
            'avoid_ros_namespace_conventions': bool(get('avoid_ros_namespace_conventions')),
        }
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise BagError(f'QoS profile {qos!r} is invalid ({exc.__class__.__name__}: {exc})') from None


def qos_profiles(qos) -> list[dict]:
    """None -> the discovered default offer; one profile or a list of them -> list of dicts."""
    if qos is None:
        return [dict(DISCOVERED_DEFAULT_QOS)]
    if isinstance(qos, (list, tuple)):
        return [qos_dict(q) for q in qos]
    return [qos_dict(qos)]


# ----------------------------------------------------------------- writer
class BagWriter:
    """Write one rosbag2-compatible MCAP bag directory (see the module docstring).

    ``path`` is the bag directory; it must not exist or be empty, unless
    ``overwrite`` (then only an existing bag's own files are replaced).
    ``metadata`` is the run configuration (JSON-able dict), stored in the bag.
    Chunks close at ``chunk_size`` bytes, ``chunk_duration`` s of log time or
    ``flush_interval`` s of wall time, whichever comes first; ``fsync`` also
    forces each chunk to disk (power loss, not only a killed process).
    Used as a context manager, an exception in the body aborts: the chunks
    written so far stay readable, but the bag is left truncated, not complete.
    """

    def __init__(self, path: str, chunk_size: int = DEFAULT_CHUNK_SIZE, metadata: dict | None = None,
                 *, chunk_duration: float = DEFAULT_CHUNK_DURATION,
                 flush_interval: float = DEFAULT_FLUSH_INTERVAL, fsync: bool = False,
                 overwrite: bool = False, custom_data: Mapping[str, str] | None = None,
                 ros_distro: str | None = None):
        from mcap.writer import CompressionType, Writer

        if not (isinstance(chunk_size, int) and chunk_size > 0):
            raise BagError(f'{path}: chunk_size = {chunk_size!r} is invalid; allowed: bytes > 0')
        for name, value in (('chunk_duration', chunk_duration), ('flush_interval', flush_interval)):
            if not (isinstance(value, (int, float)) and value > 0):
                raise BagError(f'{path}: {name} = {value!r} is invalid; allowed: seconds > 0')
        self.path = os.path.abspath(path)
        self.name = os.path.basename(self.path.rstrip(os.sep))
        self._prepare_dir(overwrite)
        self.mcap_path = os.path.join(self.path, f'{self.name}_0.mcap')
        self.metadata = dict(metadata or {})
        try:
            config_json = json.dumps(self.metadata, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise BagError(f'{self.path}: run configuration is not JSON-serialisable ({exc})') from None
        self.custom_data = {CUSTOM_DATA_KEY: config_json} if self.metadata else {}
        self.custom_data.update({str(k): str(v) for k, v in (custom_data or {}).items()})
        self.ros_distro = ros_distro or os.environ.get('ROS_DISTRO') or 'kilted'
        self.chunk_size = chunk_size
        self.chunk_duration_ns = int(chunk_duration * 1e9)
        self.flush_interval = float(flush_interval)
        self.fsync = fsync

        try:
            self._file = open(self.mcap_path, 'xb')
        except OSError as exc:
            raise BagError(f'{self.mcap_path}: cannot create ({exc.strerror})') from None
        # The mcap writer's own size trigger would close a chunk into Python's
        # file buffer only, where a SIGKILL loses it; so it is disabled and
        # chunks are closed here with Writer.flush(), which also hands them to the OS.
        self._writer = Writer(self._file, chunk_size=1 << 62, compression=CompressionType.NONE,
                              enable_crcs=True)
        self._writer.start(profile=PROFILE,
                           library=f'smartbeam_ros {__version__} (mcap-python {_mcap_version()})')
        if self.metadata:
            self._writer.add_metadata(CONFIG_RECORD, {CONFIG_KEY: config_json})
        self._file.flush()  # header and run config survive even a crash before the first chunk

        self._schemas: dict[str, int] = {}
        self._topics: dict[str, dict] = {}   # name -> {type, channel, qos, hash, count, seq}
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.chunk_count = 0
        self.flushed_message_count = 0       # messages handed to the OS (survive SIGKILL)
        self._pending = 0                    # messages in the open chunk
        self._pending_bytes = 0
        self._chunk_start_ns = 0
        self._last_flush = time.monotonic()
        self.closed = False

    # -------------------------------------------------------------- set-up
    def _prepare_dir(self, overwrite: bool) -> None:
        p = self.path
        if os.path.lexists(p) and not os.path.isdir(p):
            raise BagError(f'{p}: exists and is not a directory')
        if os.path.isdir(p):
            entries = os.listdir(p)
            if entries:
                ours = [e for e in entries if e == 'metadata.yaml' or e.endswith('.mcap')]
                if not overwrite:
                    raise BagError(f'{p}: already exists and is not empty; allowed: a new '
                                   'directory, or overwrite')
                if len(ours) != len(entries):
                    raise BagError(f'{p}: exists and holds files other than a bag; not overwriting')
                for e in ours:
                    os.remove(os.path.join(p, e))
        else:
            try:
                os.makedirs(p)
            except OSError as exc:
                raise BagError(f'{p}: cannot create bag directory ({exc.strerror})') from None

    def add_topic(self, name: str, type_name: str, qos=None) -> None:
        """Register a topic: its schema (once per type) and channel. ``qos`` is the offer:
        an rclpy QoSProfile, a dict, a list of either, or None (a default publisher's offer)."""
        self._check_open()
        if name in self._topics:
            if self._topics[name]['type'] != type_name:
                raise BagError(f'{self.path}: topic {name} already added with type '
                               f'{self._topics[name]["type"]}, not {type_name}')
            return
        profiles = qos_profiles(qos)
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            text = message_definition(type_name)
            schema_id = self._writer.register_schema(type_name, SCHEMA_ENCODING, text.encode('utf-8'))
            self._schemas[type_name] = schema_id
        type_hash = type_description_hash(type_name)
        channel = self._writer.register_channel(
            name, SERIALIZATION, schema_id,
            {'offered_qos_profiles': _yaml(profiles).rstrip('\n'), 'topic_type_hash': type_hash})
        self._topics[name] = {'type': type_name, 'channel': channel, 'qos': profiles,
                              'hash': type_hash, 'count': 0, 'seq': 0}

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """An MCAP Metadata record; non-string values are stored as JSON text."""
        self._check_open()
        clean = {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
                 for k, v in data.items()}
        self._writer.add_metadata(name, clean)
        self._file.flush()

    # -------------------------------------------------------------- writing
    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int | None = None) -> None:
        """Append one serialized (CDR) message."""
        self._check_open()
        info = self._topics.get(topic)
        if info is None:
            raise BagError(f'{self.path}: topic {topic} was not added (add_topic first)')
        log_time_ns = int(log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or publish_time_ns < 0:
            raise BagError(f'{self.path}: negative time on {topic} ({log_time_ns}, {publish_time_ns})')
        if self._pending and log_time_ns - self._chunk_start_ns >= self.chunk_duration_ns:
            self.flush()  # keep every chunk within chunk_duration of log time
        if not self._pending:
            self._chunk_start_ns = log_time_ns
        info['seq'] += 1
        data = bytes(data)
        self._writer.add_message(info['channel'], log_time_ns, data, publish_time_ns,
                                 sequence=info['seq'] if sequence is None else int(sequence))
        info['count'] += 1
        self.message_count += 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)
        self._pending += 1
        self._pending_bytes += 31 + len(data)  # Message record: 9 header + 22 fields + data
        if (self._pending_bytes >= self.chunk_size
                or time.monotonic() - self._last_flush >= self.flush_interval):
            self.flush()

    def write_message(self, topic: str, msg, log_time_ns: int, publish_time_ns: int | None = None,
                      sequence: int | None = None) -> None:
        """Serialize a ROS message with rclpy and append it."""
        from rclpy.serialization import serialize_message
        self.write(topic, serialize_message(msg), log_time_ns, publish_time_ns, sequence)

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (a recorder may call this
        from a timer, so an idle stream is durable too)."""
        self._check_open()
        had = self._pending
        self._writer.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        if had:
            self.chunk_count += 1
        self.flushed_message_count = self.message_count
        self._pending = self._pending_bytes = 0
        self._last_flush = time.monotonic()

    # -------------------------------------------------------------- closing
    def bag_metadata(self) -> dict:
        """The rosbag2_bagfile_information body (what metadata.yaml holds)."""
        empty = self.message_count == 0
        start = (1 << 63) - 1 if empty else self.start_ns  # rosbag2's "no message yet"
        duration = 0 if empty else self.end_ns - self.start_ns
        rel = os.path.basename(self.mcap_path)
        return {
            'version': VERSION,
            'storage_identifier': STORAGE_ID,
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': name, 'type': t['type'],
                                    'serialization_format': SERIALIZATION,
                                    'offered_qos_profiles': t['qos'],
                                    'type_description_hash': t['hash']},
                 'message_count': t['count']}
                for name, t in self._topics.items()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [rel],
            'files': [{'path': rel, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': self.message_count}],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': self.ros_distro,
        }

    def close(self) -> None:
        """Finish the MCAP (summary, indexes) and write metadata.yaml. Idempotent."""
        if self.closed:
            return
        info = self.bag_metadata()
        self._writer.add_metadata('rosbag2', {'serialized_metadata': _yaml(info)})
        if self._pending:
            self.chunk_count += 1  # finish() closes the open chunk
        self._writer.finish()
        self._file.close()
        self.closed = True
        target = os.path.join(self.path, 'metadata.yaml')
        tmp = target + '.tmp'
        with open(tmp, 'w', encoding='utf-8') as f:
            f.write(_yaml({'rosbag2_bagfile_information': info}))
        os.replace(tmp, target)  # metadata.yaml appears complete or not at all

    def abort(self) -> None:
        """Stop without summary or metadata.yaml: what is written reads as truncated."""
        if self.closed:
            return
        try:
            self._writer.flush()
        finally:
            self._file.close()
            self.closed = True

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f'{self.path}: bag writer is closed')

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


def _mcap_version() -> str:
    try:
        from importlib.metadata import version
        return version('mcap')
    except Exception:  # noqa: BLE001 - only a label
        return '?'


# ----------------------------------------------------------------- reader
_SCAN_ERRORS = (Exception,)  # parsing untrusted bytes: every failure is classified below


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
            self.bag_info = self._read_bag_info(meta)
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

    @staticmethod
    def _read_bag_info(meta: str) -> dict:
        doc = read_yaml(meta, error=BagError)
        info = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
        if not isinstance(info, dict):
            raise BagError(f'{meta}: not a rosbag2 metadata file (no rosbag2_bagfile_information)')
        version = info.get('version')
        if not isinstance(version, int) or version > VERSION:
            raise BagError(f'{meta}: rosbag2 metadata version {version!r} is not supported; '
                           f'allowed: <= {VERSION}')
        return info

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
        for rec in _scan(path, size, state):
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
                    raise BagError(f'{path}: corrupted MCAP data ({_why(exc)})') from None
                yield channel.topic, msg.data, msg.log_time, msg.publish_time

    def _scan_messages(self, path: str, wanted):
        from mcap.records import Channel, Message
        topic_of = {}
        for rec in _scan(path, os.path.getsize(path), {}):
            if isinstance(rec, Channel):
                topic_of[rec.id] = rec.topic
            elif isinstance(rec, Message):
                topic = topic_of.get(rec.channel_id)
                if topic is not None and (wanted is None or topic in wanted):
                    yield topic, rec.data, rec.log_time, rec.publish_time

    def arrays(self, topic: str):
        """(log_ns (n,) int64, data (n, width) float64) of a Float64MultiArray topic."""
        return self.arrays_many([topic])[topic]

    def arrays_many(self, topics: Iterable[str]) -> dict:
        """{topic: (log_ns, data)} for several Float64MultiArray topics in one pass over the file."""
        import numpy as np
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import Float64MultiArray

        topics = list(topics)
        for topic in topics:
            self._check_array_topic(topic)
        times = {t: [] for t in topics}
        rows = {t: [] for t in topics}
        for topic, data, log_ns, _ in self.messages(topics):
            r = rows[topic]
            try:
                msg = deserialize_message(data, Float64MultiArray)
            except Exception as exc:  # noqa: BLE001 - bad CDR bytes
                raise BagError(f'{self.path}: {topic} message {len(r)} does not decode as '
                               f'Float64MultiArray ({_why(exc)})') from None
            if r and len(msg.data) != len(r[0]):
                raise BagError(f'{self.path}: {topic} message {len(r)} has {len(msg.data)} values, '
                               f'the first had {len(r[0])}')
            times[topic].append(log_ns)
            r.append(msg.data)
        out = {}
        for topic in topics:
            r = rows[topic]
            width = len(r[0]) if r else 0
            out[topic] = (np.array(times[topic], dtype=np.int64),
                          np.array(r, dtype=float).reshape(len(r), width))
        return out

    def dims(self, topic: str) -> list[tuple[str, int, int]]:
        """The layout (label, size, stride) of the first message on ``topic``, or []."""
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import Float64MultiArray
        from .msgs import array_dims

        self._check_array_topic(topic)
        for _, data, _, _ in self.messages([topic]):
            try:
                return array_dims(deserialize_message(data, Float64MultiArray))
            except Exception as exc:  # noqa: BLE001
                raise BagError(f'{self.path}: {topic} message 0 does not decode ({_why(exc)})') from None
        return []

    def _check_array_topic(self, topic: str) -> None:
        if topic not in self.topics:
            have = ', '.join(sorted(self.topics)) or 'none'
            raise BagError(f'{self.path}: no topic {topic} (topics: {have})')
        if self.topics[topic] != 'std_msgs/msg/Float64MultiArray':
            raise BagError(f'{self.path}: topic {topic} has type {self.topics[topic]}, '
                           'not std_msgs/msg/Float64MultiArray')

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _why(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ''
    return f'{exc.__class__.__name__}: {text}' if text else exc.__class__.__name__


def _chunk_records(chunk):
    from mcap.stream_reader import breakup_chunk
    if chunk.compression == '' and len(chunk.data) != chunk.uncompressed_size:
        raise ValueError(f'chunk holds {len(chunk.data)} of {chunk.uncompressed_size} bytes')
    return breakup_chunk(chunk, validate_crc=True)


def _scan(path: str, size: int, state: dict):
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
                                 note=f'summary section unreadable at byte {at} ({_why(exc)})')
                    return
                raise BagError(f'{path}: corrupted MCAP record at byte {at} ({_why(exc)})') from None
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

"""BagWriter: one rosbag2-compatible MCAP bag directory, chunk by chunk (see the package docstring)."""
from __future__ import annotations

import json
import os
import time
from typing import Any, Mapping

from .. import __version__
from ..outputs import OutputDir, atomic_write
from ..params import ConfigError
from .errors import BagError
from .format import (CONFIG_KEY, CONFIG_RECORD, CUSTOM_DATA_KEY, DEFAULT_CHUNK_DURATION,
                     DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_INTERVAL, PROFILE, SCHEMA_ENCODING,
                     SERIALIZATION, STORAGE_ID, VERSION)
from .metadata import dump_yaml
from .msgdefs import message_definition, type_description_hash
from .qos import qos_profiles


class BagWriter:
    """Write one rosbag2-compatible MCAP bag directory (see the module docstring).

    ``path`` is the bag directory; it must not exist or be empty, unless
    ``overwrite``: then an existing bag this project wrote (its marker file,
    outputs.OutputDir) is replaced when this one closes; until then the new
    bag is written beside it, in ``self.work``. The directory gets the
    project's marker file (kind bag) next to the rosbag2 files.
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
        self.metadata = dict(metadata or {})
        try:
            config_json = json.dumps(self.metadata, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise BagError(f'{self.path}: run configuration is not JSON-serialisable ({exc})') from None
        self._prepare_dir(overwrite)  # after every check of the arguments: nothing created for bad ones
        self.mcap_path = os.path.join(self.work, f'{self.name}_0.mcap')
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
            self._output.abandon()
            raise BagError(f'{self.mcap_path}: cannot create ({exc.strerror})') from None
        # The mcap writer's own size trigger would close a chunk into Python's
        # file buffer only, where a SIGKILL loses it; so it is disabled and
        # chunks are closed here with Writer.flush(), which also hands them to the OS.
        self._writer = Writer(self._file, chunk_size=1 << 62, compression=CompressionType.NONE,
                              enable_crcs=True)
        try:
            self._writer.start(profile=PROFILE,
                               library=f'smartbeam_ros {__version__} (mcap-python {_mcap_version()})')
            if self.metadata:
                self._writer.add_metadata(CONFIG_RECORD, {CONFIG_KEY: config_json})
            self._file.flush()  # header and run config survive even a crash before the first chunk
        except BaseException:
            try:
                self._file.close()
            except OSError:
                pass  # the first error is the one to report
            self._output.abandon()
            raise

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
        # The project's one output policy; the bag is built in self.work.
        self._output = OutputDir(self.path, 'bag', overwrite, option='overwrite')
        try:
            self._output.open()
        except ConfigError as exc:
            raise BagError(str(exc)) from None
        self.work = self._output.work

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
            {'offered_qos_profiles': dump_yaml(profiles).rstrip('\n'), 'topic_type_hash': type_hash})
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
        """Finish the MCAP (summary, indexes) and write metadata.yaml, then put the bag in
        place (replacing an old one with ``overwrite``). Idempotent. When finishing fails
        (a full disk), the bag is aborted: it stays readable as truncated."""
        if self.closed:
            return
        info = self.bag_metadata()
        try:
            self._writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(info)})
            if self._pending:
                self.chunk_count += 1  # finish() closes the open chunk
            self._writer.finish()
            self._file.close()
        except BaseException:
            self._abort_quietly()
            raise
        self.closed = True
        try:
            # metadata.yaml appears complete or not at all
            atomic_write(os.path.join(self.work, 'metadata.yaml'),
                         dump_yaml({'rosbag2_bagfile_information': info}), fsync=self.fsync)
        except BaseException:
            self._output.abandon()
            raise
        self._output.commit()
        self.work = self.path
        self.mcap_path = os.path.join(self.path, os.path.basename(self.mcap_path))

    def abort(self) -> None:
        """Stop without summary or metadata.yaml: what is written reads as truncated.
        The partial bag stays in ``self.work`` (an old bag it was to replace is untouched)."""
        if self.closed:
            return
        try:
            self._writer.flush()
        finally:
            try:
                self._file.close()
            finally:
                self.closed = True
                self._output.abandon()

    def _abort_quietly(self) -> None:
        # Aborting after a failed write (a full disk) fails the same way; the
        # first error is the one to report, and the complete chunks are on disk.
        try:
            self.abort()
        except OSError:
            pass

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f'{self.path}: bag writer is closed')

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self._abort_quietly()
        return False


def _mcap_version() -> str:
    try:
        from importlib.metadata import version
        return version('mcap')
    except Exception:  # noqa: BLE001 - only a label
        return '?'


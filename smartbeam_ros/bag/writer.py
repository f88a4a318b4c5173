"""BagWriter: one rosbag2-compatible MCAP bag directory, chunk by chunk (see the package docstring).

Write failures (ENOSPC, EIO, EROFS, any OSError) stop the recording in one line:
the mcap Writer writes to a ``files.GuardedFile``, which hands each record group
to the OS whole or cuts the partial write off again, so the file ends after its
last complete record group; the writer then aborts (no summary, no
metadata.yaml: the bag reads as truncated, and ``reindex`` repairs it) and raises
one BagWriteError naming the file, the OS reason and what is on disk.

The bag directory follows the project's output policy (``outputs.OutputDir``,
kind bag): a new or empty directory, or with ``overwrite`` a bag the project
wrote; a replacement is built beside the old bag (``work``) and put in its
place by ``close``, so a failed or aborted bag never replaces a good one.
"""
from __future__ import annotations

import json
import os
import time
from typing import Any, Mapping

from .. import __version__
from ..outputs import OutputDir, atomic_write, os_reason
from ..params import ConfigError
from .errors import BagError, BagWriteError
from .files import GuardedFile, remove_quietly, try_lock
from .format import (CONFIG_KEY, CONFIG_RECORD, CUSTOM_DATA_KEY, DEFAULT_CHUNK_DURATION,
                     DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_INTERVAL, PROFILE, ROSBAG2_RECORD,
                     SCHEMA_ENCODING, SERIALIZATION)
from .metadata import bag_info, dump_yaml, metadata_text
from .msgdefs import message_definition, type_description_hash
from .qos import qos_profiles


class BagWriter:
    """Write one rosbag2-compatible MCAP bag directory (see the module docstring).

    ``path`` is the bag directory (module docstring: new, empty, or with ``overwrite``
    a bag the project wrote, replaced when this one is complete).
    ``metadata`` is the run configuration (JSON-able dict), stored in the bag.
    Chunks close at ``chunk_size`` bytes, ``chunk_duration`` s of log time or
    ``flush_interval`` s of wall time, whichever comes first; ``fsync`` also
    forces each chunk to disk (power loss, not only a killed process).
    Used as a context manager, an exception in the body aborts: the chunks
    written so far stay readable, but the bag is left truncated, not complete.
    An OSError while writing (full disk, I/O error, read-only file system) aborts the
    same way and raises one BagError; ``failed`` then holds it, and every later write
    raises "stopped by an earlier error" (close and abort do nothing). The writer holds
    an advisory lock (flock) on the .mcap file while it is open, so ``reindex`` refuses a
    bag being written.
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

        self.failed: str | None = None
        try:
            self._file = GuardedFile(self.mcap_path, 'xb')
        except OSError as exc:
            self._output.abandon()
            raise BagWriteError(f'{self.mcap_path}: cannot create ({os_reason(exc)})') from None
        try_lock(self._file.fileno())
        # The mcap writer's own size trigger is disabled and chunks are closed here with
        # Writer.flush(). The stream is unbuffered: what the writer writes is at the OS at
        # once, so the header and run config survive even a crash before the first chunk.
        self._writer = Writer(self._file, chunk_size=1 << 62, compression=CompressionType.NONE,
                              enable_crcs=True)
        try:
            self._writer.start(profile=PROFILE,
                               library=f'smartbeam_ros {__version__} (mcap-python {_mcap_version()})')
            if self.metadata:
                self._writer.add_metadata(CONFIG_RECORD, {CONFIG_KEY: config_json})
        except OSError as exc:
            self._file.close()
            remove_quietly(self.mcap_path)
            self._output.abandon()
            raise BagWriteError(f'{self.mcap_path}: cannot write the MCAP header ({os_reason(exc)}); '
                                'no bag written') from None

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

    def set_run_config(self, config: dict) -> None:
        """Store the run configuration of a bag opened without one (a recorder that learnt it
        from the nodes after the start); a bag that has one keeps it."""
        if self.metadata:
            return
        try:
            config_json = json.dumps(config, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise BagError(f'{self.path}: run configuration is not JSON-serialisable ({exc})') from None
        self.add_metadata(CONFIG_RECORD, {CONFIG_KEY: config_json})
        self.metadata = dict(config)
        self.custom_data[CUSTOM_DATA_KEY] = config_json

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """An MCAP Metadata record; non-string values are stored as JSON text."""
        self._check_open()
        clean = {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
                 for k, v in data.items()}
        try:
            self._writer.add_metadata(name, clean)
        except OSError as exc:
            self._fail(f'writing metadata record {name!r}', exc)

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
        pos = self._file.tell()
        try:
            self._writer.flush()
        except OSError as exc:
            what = f'writing chunk {self.chunk_count + 1}'
            if had and self._file.tell() > pos:
                # The chunk record went through (writes are whole or cut back); only its
                # MessageIndex records failed: its messages are in the file.
                self._chunk_on_disk()
                what = f'writing the index of chunk {self.chunk_count}'
            self._fail(what, exc)
        if self.fsync:
            try:
                self._file.fsync()
            except OSError as exc:
                self._fail(f'fsync after chunk {self.chunk_count + bool(had)} (the kernel may '
                           'have dropped written pages)', exc)
        if had:
            self._chunk_on_disk()
        self._last_flush = time.monotonic()

    def _chunk_on_disk(self) -> None:
        self.chunk_count += 1
        self.flushed_message_count = self.message_count
        self._pending = self._pending_bytes = 0

    # -------------------------------------------------------------- closing
    def bag_metadata(self) -> dict:
        """The rosbag2_bagfile_information body (what metadata.yaml holds)."""
        return bag_info(os.path.basename(self.mcap_path), self._topics, self.message_count,
                        self.start_ns, self.end_ns, self.custom_data, self.ros_distro)

    def close(self) -> None:
        """Finish the MCAP (summary, indexes) and write metadata.yaml. Idempotent. A write
        failure raises one BagError: in the MCAP file the bag is left truncated (every chunk
        that reached the disk readable, reindex repairs it); in metadata.yaml the MCAP file
        is complete and reindex writes metadata.yaml. After a failure (raised once, kept in
        ``failed``) close() does nothing, as abort()."""
        if self.closed:
            return
        info = self.bag_metadata()
        pending, pos = self._pending, None
        try:
            self._writer.add_metadata(ROSBAG2_RECORD, {'serialized_metadata': dump_yaml(info)})
            pos = self._file.tell()
            self._writer.finish()   # the open chunk first, then DataEnd, summary, footer
            if self.fsync:
                self._file.fsync()
        except OSError as exc:
            if pending and pos is not None and self._file.tell() > pos:
                self._chunk_on_disk()   # the last chunk reached the file; the summary did not
            self._fail('writing the summary at close', exc)
        if pending:
            self._chunk_on_disk()
        self._file.close()
        self.closed = True
        target = os.path.join(self.work, 'metadata.yaml')
        try:   # metadata.yaml appears complete or not at all
            atomic_write(target, metadata_text(info), fsync=self.fsync)
        except OSError as exc:
            self.failed = (f'{target}: cannot write ({os_reason(exc)}); the MCAP file is '
                           'complete, reindex writes metadata.yaml')
            self._output.abandon()
            raise BagWriteError(self.failed) from None
        self._output.commit()   # only a complete bag takes the place of an old one
        self.work = self.path
        self.mcap_path = os.path.join(self.path, os.path.basename(self.mcap_path))

    def abort(self) -> None:
        """Stop without summary or metadata.yaml: what is written reads as truncated.
        Quiet: a write failure here leaves the file as it was before the failing write."""
        if self.closed:
            return
        try:
            self._writer.flush()
        except OSError:
            pass   # the GuardedFile has cut the partial write back and stopped
        finally:
            self._file.close()
            self.closed = True
            self._output.abandon()   # the partial bag stays in work; an old one is untouched

    def _fail(self, what: str, exc: OSError):
        """Stop for good after a write failure: one BagError saying what is on disk."""
        self.failed = (f'{self.mcap_path}: {what} failed: {os_reason(exc)}; recording stopped, '
                       f'the {self.flushed_message_count} messages in {self.chunk_count} chunks '
                       'before it are on disk (no summary, no metadata.yaml: the bag reads as '
                       'truncated; smartbeam reindex repairs it)')
        self._file.close()
        self.closed = True
        self._output.abandon()
        raise BagWriteError(self.failed) from None

    def _check_failed(self) -> None:
        if self.failed:
            raise BagError(f'bag writer stopped by an earlier error: {self.failed}')

    def _check_open(self) -> None:
        self._check_failed()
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


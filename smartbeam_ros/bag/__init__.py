"""rosbag2-compatible MCAP bags, written and read without rosbag2.

A bag is what ``ros2 bag record -s mcap`` leaves behind (rosbag2_storage_mcap,
Kilted):

    <dir>/<name>_0.mcap    MCAP, profile ``ros2``, chunked, uncompressed
    <dir>/metadata.yaml    rosbag2_bagfile_information, version 9

- one Schema per type, name ``pkg/msg/Type``, encoding ``ros2msg``, data = the
  installed .msg text with every dependency appended once (``msgdefs``);
- one Channel per topic, encoding ``cdr``, metadata ``offered_qos_profiles``
  (YAML text, ``qos``) and ``topic_type_hash`` (RIHS01 hash from the installed .json);
- Message data = the CDR bytes of ``rclpy.serialization.serialize_message`` (or
  raw subscription bytes); log_time = receive time, publish_time = send time (ns);
- a ``rosbag2`` Metadata record (``serialized_metadata``) at close, as
  rosbag2's ``update_metadata`` writes it, and our run configuration as a
  ``smartbeam_run`` Metadata record (``config_json``) right after the header,
  repeated in metadata.yaml ``custom_data`` (``metadata``).

Crash safety: the writer closes a chunk (and hands it to the OS) when it holds
``chunk_size`` bytes, spans ``chunk_duration`` seconds of log time, or
``flush_interval`` seconds of wall time have passed since the last chunk. A
killed writer therefore loses only the chunk it was filling; metadata.yaml and
the summary exist only after a clean ``close()``, so an interrupted bag never
looks complete. A write failure (full disk, I/O error) stops the writer the
same way, in one BagError. BagReader reads such a bag by scanning its records
up to the last complete chunk (``scan``) and sets ``truncated``; it reads around
damaged chunks (``damaged``, one warning per skipped range), and ``reindex``
rebuilds the summary, index and metadata.yaml (docs/bags.md, Recovery).

Modules: ``writer`` (BagWriter), ``reader`` (BagReader), ``records`` (strict MCAP
record parsing, the summary), ``scan`` (the resynchronising scan), ``indexed``
(reading through the summary around damaged chunks), ``reindex``, ``metadata``,
``msgdefs``, ``qos``, ``arrays`` (Float64MultiArray topics as numpy arrays),
``files`` (the guarded output stream), ``format`` (constants), ``errors`` (BagError).
"""
from __future__ import annotations

from .errors import BagError
from .format import (CONFIG_KEY, CONFIG_RECORD, CUSTOM_DATA_KEY, DEFAULT_CHUNK_DURATION,
                     DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_INTERVAL, PROFILE, SCHEMA_ENCODING,
                     SERIALIZATION, STORAGE_ID, VERSION)
from .msgdefs import message_definition, type_description_hash
from .qos import DISCOVERED_DEFAULT_QOS, qos_dict, qos_profiles
from .reader import BagReader
from .writer import BagWriter

__all__ = ['BagError', 'BagReader', 'BagWriter', 'CONFIG_KEY', 'CONFIG_RECORD', 'CUSTOM_DATA_KEY',
           'DEFAULT_CHUNK_DURATION', 'DEFAULT_CHUNK_SIZE', 'DEFAULT_FLUSH_INTERVAL',
           'DISCOVERED_DEFAULT_QOS', 'PROFILE', 'SCHEMA_ENCODING', 'SERIALIZATION', 'STORAGE_ID',
           'VERSION', 'message_definition', 'qos_dict', 'qos_profiles', 'type_description_hash']

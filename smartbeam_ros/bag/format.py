"""Constants of the rosbag2 MCAP format as rosbag2_storage_mcap (Kilted) writes it."""
from __future__ import annotations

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
ROSBAG2_RECORD = 'rosbag2'                # MCAP Metadata record rosbag2 writes at close

"""metadata.yaml (rosbag2_bagfile_information, version 9): building, writing and reading it."""
from __future__ import annotations

import yaml

from ..params import read_yaml
from .errors import BagError
from .format import SERIALIZATION, STORAGE_ID, VERSION

NO_MESSAGE_YET = (1 << 63) - 1   # rosbag2's starting time of a bag without messages


class _Dumper(yaml.SafeDumper):
    """Block style with indented sequences and ``~`` for null, as yaml-cpp writes."""

    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)

    def ignore_aliases(self, data):
        return True  # never &id001 anchors for repeated QoS durations


_Dumper.add_representer(type(None), lambda d, _: d.represent_scalar('tag:yaml.org,2002:null', '~'))


def dump_yaml(obj) -> str:
    return yaml.dump(obj, Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=1 << 30)


def bag_info(file_name: str, topics: dict, message_count: int, start_ns: int | None,
             end_ns: int | None, custom_data: dict, ros_distro: str) -> dict:
    """The rosbag2_bagfile_information body for one storage file. ``topics``: {name: {type,
    qos (list of offered profiles), hash, count}} in the order the topics were added."""
    empty = message_count == 0
    start = NO_MESSAGE_YET if empty else start_ns
    duration = 0 if empty else end_ns - start_ns
    return {
        'version': VERSION,
        'storage_identifier': STORAGE_ID,
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': message_count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': name, 'type': t['type'],
                                'serialization_format': SERIALIZATION,
                                'offered_qos_profiles': t['qos'],
                                'type_description_hash': t['hash']},
             'message_count': t['count']}
            for name, t in topics.items()],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': message_count}],
        'custom_data': dict(custom_data) or None,
        'ros_distro': ros_distro,
    }


def metadata_text(info: dict) -> str:
    """The text of metadata.yaml holding ``info``."""
    return dump_yaml({'rosbag2_bagfile_information': info})


def inspect_bag_info(meta: str) -> tuple[dict | None, str]:
    """(info, '') for a usable metadata.yaml; (None, one-line problem) for one that cannot be
    read, is not UTF-8 or YAML, is not a rosbag2 metadata file, has no integer version or no
    list of storage files. A well-formed file of a newer version is not 'unreadable': it
    raises BagError (this code does not know what it may hold)."""
    try:
        doc = read_yaml(meta, error=BagError)
    except BagError as exc:
        return None, str(exc)
    except Exception as exc:  # noqa: BLE001 - a YAML constructor on odd input
        return None, f'{meta}: not valid YAML ({exc.__class__.__name__})'
    info = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        return None, f'{meta}: not a rosbag2 metadata file (no rosbag2_bagfile_information)'
    version = info.get('version')
    if not isinstance(version, int) or isinstance(version, bool):
        return None, f'{meta}: rosbag2 metadata has no valid version ({version!r})'
    if version > VERSION:
        raise BagError(f'{meta}: rosbag2 metadata version {version!r} is not supported; '
                       f'allowed: <= {VERSION}')
    names = info.get('relative_file_paths')
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        return None, f'{meta}: lists no storage files (relative_file_paths)'
    if not isinstance(info.get('custom_data') or {}, dict):
        return None, f'{meta}: custom_data is not a mapping'
    return info, ''


def read_bag_info(meta: str) -> dict:
    """The rosbag2_bagfile_information body of a metadata.yaml; BagError when it is not one."""
    info, problem = inspect_bag_info(meta)
    if info is None:
        raise BagError(problem)
    return info

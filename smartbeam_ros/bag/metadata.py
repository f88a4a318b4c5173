"""metadata.yaml (rosbag2_bagfile_information, version 9): writing its YAML and reading it."""
from __future__ import annotations

import yaml

from ..params import read_yaml
from .errors import BagError
from .format import VERSION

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



def read_bag_info(meta: str) -> dict:
    """The rosbag2_bagfile_information body of a metadata.yaml; BagError when it is not one."""
    doc = read_yaml(meta, error=BagError)
    info = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'{meta}: not a rosbag2 metadata file (no rosbag2_bagfile_information)')
    version = info.get('version')
    if not isinstance(version, int) or version > VERSION:
        raise BagError(f'{meta}: rosbag2 metadata version {version!r} is not supported; '
                       f'allowed: <= {VERSION}')
    return info

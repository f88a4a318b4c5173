"""Message definitions as rosbag2 stores them: ``ros2msg`` schema text and RIHS01 type hashes.

One Schema per type, name ``pkg/msg/Type``, data = the installed .msg text
with every dependency appended once, depth first, as rosbag2's
LocalMessageDefinitionSource does
("\\n" + "=" * 80 + "\\nMSG: std_msgs/MultiArrayLayout\\n" + text).
"""
from __future__ import annotations

import glob
import json
import os
import re
import sys

from ..locations import ensure_ament_prefix, share_dir
from .errors import BagError

# rosbag2's regexes (local_message_definition_source.cpp), so the dependency
# set and its order (std::set: sorted) are the same.
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
               'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_2 = re.compile(rf'^({_NAME})/({_NAME})$')
_TYPE_3 = re.compile(rf'^({_NAME})/({_NAME})/({_NAME})$')




def _share_dir(package: str) -> str:
    path = share_dir(package)
    if path is None:
        raise BagError(f'message package {package} is not installed '
                       '(no share directory on AMENT_PREFIX_PATH)')
    return path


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


_HASH_TYPES: dict[str, str] | None = None


def type_for_hash(type_hash: str) -> str:
    """The installed message type whose RIHS01 hash is ``type_hash``, or '': the reverse of
    ``type_description_hash``, so a channel whose schema was lost names its type again.
    Looks through <prefix>/share/*/msg/*.json on AMENT_PREFIX_PATH and sys.prefix (once)."""
    global _HASH_TYPES
    if not type_hash:
        return ''
    if _HASH_TYPES is None:
        ensure_ament_prefix()
        found: dict[str, str] = {}
        prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
        for prefix in dict.fromkeys(prefixes + [sys.prefix]):
            for path in sorted(glob.glob(os.path.join(prefix, 'share', '*', 'msg', '*.json'))):
                name = f'{path.split(os.sep)[-3]}/msg/{os.path.basename(path)[:-5]}'
                try:
                    with open(path, encoding='utf-8') as f:
                        doc = json.load(f)
                except (OSError, ValueError):
                    continue
                for entry in doc.get('type_hashes', []) if isinstance(doc, dict) else []:
                    if isinstance(entry, dict) and entry.get('type_name') == name:
                        found.setdefault(str(entry.get('hash_string', '')), name)
        _HASH_TYPES = found
    return _HASH_TYPES.get(type_hash, '')

"""ROS messages of the topic contract: classes by type name, labelled Float64MultiArrays.

``dims`` are (label, size, stride) tuples, outermost first, as ``topics.layout``
returns them; data_offset is always 0.
"""
from __future__ import annotations

import importlib
from typing import Sequence


def message_class(type_name: str):
    """The message class of a ROS type name such as ``std_msgs/msg/Float64MultiArray``."""
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def make_array(data, dims: Sequence[tuple[str, int, int]] = ()):
    """A std_msgs/Float64MultiArray holding ``data`` (floats) with layout ``dims``.

    With dims, len(data) must equal the outermost stride (the element count).
    """
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray()
    dims = list(dims)
    if dims:
        total = int(dims[0][2])
        if len(data) != total:
            raise ValueError(f'{len(data)} values do not fit layout {dims!r} ({total} expected)')
    msg.layout.dim = [MultiArrayDimension(label=str(label), size=int(size), stride=int(stride))
                      for label, size, stride in dims]
    msg.layout.data_offset = 0
    msg.data = [float(v) for v in data]
    return msg


def array_dims(msg) -> list[tuple[str, int, int]]:
    """The layout of a Float64MultiArray as (label, size, stride) tuples."""
    return [(d.label, int(d.size), int(d.stride)) for d in msg.layout.dim]

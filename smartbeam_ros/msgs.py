"""Float64MultiArray with a labelled layout, built and read back (nodes, recording, bags).

``dims`` are (label, size, stride) tuples, outermost first, as ``topics.layout``
returns them; data_offset is always 0.
"""
from __future__ import annotations

from typing import Sequence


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

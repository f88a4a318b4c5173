"""Message classes from their ROS type names (e.g. std_msgs/msg/Float64MultiArray)."""
from __future__ import annotations

import importlib


def message_class(type_name: str):
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)

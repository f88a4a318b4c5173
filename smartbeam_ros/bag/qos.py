"""Offered QoS profiles as rosbag2 version 9 writes them (channel metadata and metadata.yaml)."""
from __future__ import annotations

from typing import Mapping

from .errors import BagError

_INF_SEC, _INF_NSEC = 9223372036, 854775807  # RMW_DURATION_INFINITE as {sec, nsec}
_INFINITE = {'sec': _INF_SEC, 'nsec': _INF_NSEC}

# What rosbag2 records for a default reliable/volatile publisher: the offer as
# discovery reports it (DDS does not carry history/depth, hence unknown/0).
DISCOVERED_DEFAULT_QOS = {
    'history': 'unknown', 'depth': 0, 'reliability': 'reliable', 'durability': 'volatile',
    'deadline': dict(_INFINITE), 'lifespan': dict(_INFINITE), 'liveliness': 'automatic',
    'liveliness_lease_duration': dict(_INFINITE), 'avoid_ros_namespace_conventions': False,
}
_QOS_KEYS = tuple(DISCOVERED_DEFAULT_QOS)


def _duration_dict(value) -> dict:
    if isinstance(value, Mapping):
        return {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
    ns = int(getattr(value, 'nanoseconds', value))  # rclpy Duration or int ns
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def _policy_name(value) -> str:
    # rclpy enums' names lower-cased are rmw's *_policy_to_str names.
    if isinstance(value, str):
        return value.lower()
    name = getattr(value, 'name', None)
    if name is None:
        raise BagError(f'QoS policy {value!r} is invalid; allowed: a name or an rclpy policy')
    return name.lower()


def qos_dict(qos) -> dict:
    """One offered profile as rosbag2 version 9 writes it (from a dict or an rclpy QoSProfile)."""
    if isinstance(qos, Mapping):
        src = {**DISCOVERED_DEFAULT_QOS, **qos}
        get = src.__getitem__
    else:
        def get(key):
            return getattr(qos, key)
    try:
        return {
            'history': _policy_name(get('history')),
            'depth': int(get('depth')),
            'reliability': _policy_name(get('reliability')),
            'durability': _policy_name(get('durability')),
            'deadline': _duration_dict(get('deadline')),
            'lifespan': _duration_dict(get('lifespan')),
            'liveliness': _policy_name(get('liveliness')),
            'liveliness_lease_duration': _duration_dict(get('liveliness_lease_duration')),
            'avoid_ros_namespace_conventions': bool(get('avoid_ros_namespace_conventions')),
        }
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise BagError(f'QoS profile {qos!r} is invalid ({exc.__class__.__name__}: {exc})') from None


def qos_profiles(qos) -> list[dict]:
    """None -> the discovered default offer; one profile or a list of them -> list of dicts."""
    if qos is None:
        return [dict(DISCOVERED_DEFAULT_QOS)]
    if isinstance(qos, (list, tuple)):
        return [qos_dict(q) for q in qos]
    return [qos_dict(qos)]


"""An in-process simulation run (simulation.SimResult) recorded as a bag.

The bag has what recorder_node records from the ROS graph: the same topics,
types, labelled layouts (topics.layout) and offered QoS (the graph's data QoS),
so `smartbeam analyze`, Foxglove and rosbags treat both alike. Time is
simulated time: message k of every per-sample topic has log_time =
publish_time = simulation.sample_time_ns(k, rate). Within a sample the order
follows the loop (docs/architecture.md): plant outputs (modal state, sensor),
the disturbance, then the controller's actuator command and diagnostics.

The run configuration (RunConfig.to_dict) is stored in the bag; ``mode``
(``simulation``), ``sample_rate`` and the package version are filled in when
the caller left them out, because analysis needs them for the time base.
"""
from __future__ import annotations

import numpy as np

from . import __version__, topics
from .bag import BagWriter
from .simulation import sample_time_ns

# Order of the topics within one sample (causal order of the loop).
_SAMPLE_ORDER = (topics.MODAL_STATE, topics.SENSOR, topics.DISTURBANCE, topics.ACTUATOR,
                 topics.DIAGNOSTICS)


def _rows(result) -> dict[str, np.ndarray]:
    """Per-topic (K, width) arrays in each topic's layout order."""
    K = len(result.t)
    q = np.asarray(result.q, dtype=float).reshape(K, -1)
    qdot = np.asarray(result.qdot, dtype=float).reshape(K, -1)
    rows = {
        topics.MODAL_STATE: np.hstack([q, qdot]),
        topics.SENSOR: np.asarray(result.v_s, dtype=float).reshape(K, -1),
        topics.DISTURBANCE: np.asarray(result.h, dtype=float).reshape(K, 1),
        topics.ACTUATOR: np.asarray(result.v_a, dtype=float).reshape(K, -1),
    }
    diag = getattr(result, 'diagnostics', None) or {}
    if diag:
        missing = [r for r in topics.DIAGNOSTIC_ROWS if r not in diag]
        if missing:
            raise ValueError(f'simulation result diagnostics lack {", ".join(missing)}')
        # Row-major (row, mode), as the layout's outer dimension is the row.
        rows[topics.DIAGNOSTICS] = np.hstack(
            [np.asarray(diag[r], dtype=float).reshape(K, -1) for r in topics.DIAGNOSTIC_ROWS])
    return rows


def write_simulation_bag(result, out_dir: str, run_config: dict, overwrite: bool = False,
                         **writer_options) -> str:
    """Record ``result`` as a bag directory ``out_dir``; returns its absolute path.

    ``writer_options`` go to BagWriter (chunk_size, chunk_duration, ...). An
    error while writing leaves a truncated bag (no metadata.yaml), never a
    complete-looking one.
    """
    from rclpy.serialization import serialize_message
    from .msgs import make_array
    from .nodes.common import data_qos  # the offer the graph's publishers make

    K = len(result.t)
    rate = float(result.rate)
    n_modes = np.asarray(result.q).reshape(K, -1).shape[1]
    n_sensors = np.asarray(result.v_s).reshape(K, -1).shape[1]
    n_actuators = np.asarray(result.v_a).reshape(K, -1).shape[1]
    rows = _rows(result)
    config = dict(run_config or {})
    config.setdefault('mode', 'simulation')
    config.setdefault('sample_rate', rate)
    config.setdefault('version', __version__)

    # One message per topic, built once with its layout; only .data changes.
    templates = {}
    for name in _SAMPLE_ORDER:
        if name in rows:
            # Diagnostics are in the controller's modes, which may be fewer
            # than the plant's (spillover studies).
            modes = rows[name].shape[1] // len(topics.DIAGNOSTIC_ROWS) if name == topics.DIAGNOSTICS \
                else n_modes
            dims = topics.layout(name, modes, n_sensors, n_actuators)
            if dims[0][2] != rows[name].shape[1]:
                raise ValueError(f'{name}: {rows[name].shape[1]} values per sample do not fit '
                                 f'its layout {dims!r}')
            templates[name] = make_array(rows[name][0] if K else [0.0] * dims[0][2], dims)

    qos = data_qos()
    with BagWriter(out_dir, metadata=config, overwrite=overwrite, **writer_options) as writer:
        for name in templates:
            writer.add_topic(name, topics.TOPIC_TYPES[name], qos=qos)
        for k in range(K):
            stamp = sample_time_ns(k, rate)
            for name, msg in templates.items():
                msg.data = rows[name][k]
                writer.write(name, serialize_message(msg), stamp, stamp)
    return writer.path

"""Runs and bags: an in-process run written as a bag, and bags read back as runs.

The bridge between the numerical core (``simulation.SimResult``,
``analysis.Run``) and the ``bag`` package; it sits above both.

Writing (:func:`write_simulation_bag`): the bag has what recorder_node records
from the ROS graph: the same topics, types, labelled layouts (topics.layout)
and offered QoS (the graph's data QoS), so `smartbeam analyze`, Foxglove and
rosbags treat both alike. Time is simulated time: message k of every
per-sample topic has log_time = publish_time = simulation.sample_time_ns(k,
rate). Within a sample the order follows the loop (docs/architecture.md):
plant outputs (modal state, sensor), the disturbance, then the controller's
actuator command and diagnostics. The run configuration (RunConfig.to_dict)
is stored in the bag; ``mode`` (``simulation``), ``sample_rate`` and the
package version are filled in when the caller left them out, because analysis
needs them for the time base.

Reading (:func:`load_run`, :func:`analyze_bags`): each bag through
``bag.BagReader``; the arrays and the stored run configuration go to
``analysis.run_from_arrays``. Problems are one line each and name the bag;
analysis of the other bags always goes on.
"""
from __future__ import annotations

import os
from typing import Iterable

import numpy as np

from . import __version__, topics
from .analysis import Analysis, Problem, Unusable, one_line, run_from_recording, write_outputs
from .bag import BagError, BagReader, BagWriter
from .simulation import sample_time_ns

# Order of the topics within one sample (causal order of the loop).
_SAMPLE_ORDER = (topics.MODAL_STATE, topics.SENSOR, topics.DISTURBANCE, topics.ACTUATOR,
                 topics.DIAGNOSTICS, topics.APPLIED)


# ------------------------------------------------------------- writing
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
    if getattr(result, 'v_applied', None) is not None:
        rows[topics.APPLIED] = np.asarray(result.v_applied, dtype=float).reshape(K, -1)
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
    from .qos import data_qos, events_qos  # the offers the graph's publishers make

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
    run = config.setdefault('run_id', topics.new_run_id())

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
            templates[name] = make_array(rows[name][0] if K else [0.0] * dims[0][2],
                                         dims + [(topics.sample_label(0, run), 1, 1)])

    # The switches, as controller_node and disturbance_node announce them: at the sample each
    # change took effect (the in-process loop applies it exactly there).
    from std_msgs.msg import String
    announced: dict[int, list] = {}
    for item in config.get('events') or ():
        text = topics.parameter_change_message(item['node'], run, item['k'], item['set'])
        announced.setdefault(int(item['k']), []).append(serialize_message(String(data=text)))

    qos = data_qos()
    with BagWriter(out_dir, metadata=config, overwrite=overwrite, **writer_options) as writer:
        for name in templates:
            writer.add_topic(name, topics.TOPIC_TYPES[name], qos=qos)
        writer.add_topic(topics.PARAMETER_CHANGES, topics.STRING, qos=events_qos())
        tags = {name: msg.layout.dim[-1] for name, msg in templates.items()}
        for k in range(K):
            stamp = sample_time_ns(k, rate)
            label = topics.sample_label(k, run)
            for name, msg in templates.items():
                msg.data = rows[name][k]
                tags[name].label = label
                writer.write(name, serialize_message(msg), stamp, stamp)
            for data in announced.get(k, ()):
                writer.write(topics.PARAMETER_CHANGES, data, stamp, stamp)
        writer.add_metadata('plant_status', simulation_status(result, run))
    return writer.path


def simulation_status(result, run: str) -> dict:
    """The plant's final status of an in-process run, as plant_node reports it."""
    x, clipped = getattr(result, 'x_final', None), getattr(result, 'clip_count', None)
    return {'state': 'done', 'run': run, 'steps': int(len(result.t)), 'n_steps': int(len(result.t)),
            'mode': 'simulation',
            'final_state': None if x is None else [float(v) for v in np.asarray(x).ravel()],
            'amplifier': {'clipped_samples': None if clipped is None else [int(c) for c in clipped]}}


# ------------------------------------------------------------- reading
def metadata_record(reader, name: str) -> dict | None:
    """A Metadata record the recorder wrote (``plant_status``, ``recording``), its JSON values
    decoded (text kept as it is where it is not JSON); None when the bag has none."""
    import json
    record = reader.records.get(name)
    if not record:
        return None
    out = {}
    for key, text in record.items():
        try:
            out[key] = json.loads(text)
        except (TypeError, ValueError):
            out[key] = text
    return out


def plant_status(reader) -> dict | None:
    """The plant's final status of a bag: the recorder's Metadata record, else the last
    message on /beam/plant_status ('running' when the run never ended in the recording)."""
    import json
    record = metadata_record(reader, 'plant_status')
    if record:
        return record
    if reader.topics.get(topics.PLANT_STATUS) != topics.STRING:
        return None
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String
    final = None
    for _, data, _, _ in reader.messages([topics.PLANT_STATUS]):
        try:
            status = json.loads(deserialize_message(data, String).data)
        except Exception:  # noqa: BLE001 - a foreign message on the topic
            continue
        if isinstance(status, dict) and status.get('state') in ('running', 'done', 'failed', 'stopped'):
            final = status   # the last one; 'running' when the plant never announced an end
    return final


def load_run(path: str, problems: list[Problem]):
    """Read one bag into an analysis.Run; raises analysis.Unusable or BagError; appends warnings."""
    reader = BagReader(path)
    for w in reader.warnings:
        problems.append(Problem(path, w, False))
    have = ', '.join(sorted(reader.topics)) or 'none'
    if not any(reader.message_counts.values()):
        cut = '; truncated before the first chunk' if reader.truncated else ''
        raise Unusable(f'{path}: empty bag (no messages{cut})')
    # The run's samples come from the modal state, or in a recording of a replay (which has
    # no plant) from the sensor voltages; either way with the controller's answers.
    base = topics.MODAL_STATE if topics.MODAL_STATE in reader.topics else topics.SENSOR
    for topic in (base, topics.ACTUATOR):
        if topic not in reader.topics:
            need = (f'{topics.MODAL_STATE} or {topics.SENSOR} topic' if topic == base
                    else f'{topic} topic')
            raise Unusable(f'{path}: no {need}, so not a smartbeam run (topics: {have})')
        if not reader.message_counts.get(topic):
            raise Unusable(f'{path}: no messages on {topic}')
    cfg = reader.metadata
    if not cfg:
        problems.append(Problem(path, f'{path}: no run configuration stored; controller and '
                                      'disturbance unknown, time from log time', False))
    wanted = [t for t in topics.PER_SAMPLE_TOPICS if reader.topics.get(t) == topics.FLOAT_ARRAY]
    seen = len(reader.warnings)
    tagged = reader.tagged(wanted)  # one pass over the file
    dims = reader.dims(topics.MODAL_STATE) if base == topics.MODAL_STATE else []
    status = plant_status(reader)
    # a damaged chunk behind an intact index is found while reading
    problems += [Problem(path, w, False) for w in reader.warnings[seen:]]
    return run_from_recording(path, cfg, tagged, dims, status, reader.truncated, problems,
                              damaged=reader.damaged, changes=parameter_changes(reader))


def parameter_changes(reader) -> list[dict]:
    """The parameter-change records of a bag (topics.PARAMETER_CHANGES), in log order."""
    if reader.topics.get(topics.PARAMETER_CHANGES) != topics.STRING:
        return []
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String
    out = []
    for _, data, _, _ in reader.messages([topics.PARAMETER_CHANGES]):
        try:
            body = topics.parse_parameter_change(deserialize_message(data, String).data)
        except Exception:  # noqa: BLE001 - not a String: not a record
            body = None
        if body is not None:
            out.append(body)
    return out


def is_bag(path: str) -> bool:
    """A bag directory (metadata.yaml or an .mcap file in it) or an .mcap file."""
    if os.path.isfile(path):
        return True
    try:
        names = os.listdir(path)
    except OSError:
        return False
    return 'metadata.yaml' in names or any(n.endswith('.mcap') for n in names)


def find_bags(paths: Iterable[str]) -> tuple[list[str], list[Problem]]:
    """Every bag named by ``paths``: a bag itself, or every bag below a directory that is
    not one (a study's output, any folder of runs), in name order, without descending into
    bags or hidden directories (a replacement being staged). A directory that holds no bag
    is a fatal problem; a path that does not exist stays, for the reader to name."""
    found, problems = [], []
    for path in paths:
        path = str(path)
        if not os.path.isdir(path) or is_bag(path):
            found.append(path)
            continue
        inside = []
        for root, dirs, _files in os.walk(path):
            dirs[:] = sorted(d for d in dirs if not d.startswith('.'))
            for d in list(dirs):
                sub = os.path.join(root, d)
                if is_bag(sub):
                    inside.append(sub)
                    dirs.remove(d)   # a bag's own directory holds nothing more to find
        if inside:
            found += inside
        else:
            problems.append(Problem(path, f'{path}: not a bag and holds no bag (no metadata.yaml '
                                          'or .mcap file in it or below it)', True))
    return list(dict.fromkeys(found)), problems


def analyze_bags(paths: Iterable[str], out_dir: str | None = None,
                 frf_x: float | None = None, final_dir: str | None = None,
                 points=None, loaded: dict | None = None, workers: int = 1) -> Analysis:
    """Analyse every bag (a directory that is not a bag: every bag below it, ``find_bags``);
    with ``out_dir`` write metrics.md, metrics.json and the figures.

    ``frf_x`` is the position (m) of the frequency responses, default 0.3 L; ``points`` the
    positions (m) of the deflection plots and spectra, default the patch centres and mid-span.
    ``final_dir``: where ``out_dir`` will be put (analysis.write_outputs).
    ``loaded``: {bag path: the Analysis of that bag alone}, made before (a study's runs):
    its run and problems are taken instead of reading the bag again. ``workers``: processes
    drawing the figures (figures.Drawings: more than one only from a main module that is safe
    to import, as the smartbeam command's).
    Never raises for bad bags: they become Problems (see Analysis.fatal).
    """
    result = Analysis()
    paths, result.problems = find_bags(paths)
    known = {os.path.abspath(p): a for p, a in (loaded or {}).items()}
    for path in paths:
        path = str(path)
        before = known.get(os.path.abspath(path))
        if before is not None:
            result.runs += before.runs
            result.problems += before.problems
            continue
        try:
            result.runs.append(load_run(path, result.problems))
        except (BagError, Unusable) as exc:
            result.problems.append(Problem(path, one_line(exc), True))
        except Exception as exc:  # noqa: BLE001 - one bad bag must not stop the others
            result.problems.append(Problem(path, f'{path}: cannot be analysed '
                                                 f'({exc.__class__.__name__}: {one_line(exc)})', True))
    if out_dir is not None:
        final = final_dir or out_dir
        try:
            write_outputs(result, out_dir, frf_x, final_dir, points, workers)
        except OSError as exc:
            result.write_error = f'{final}: cannot write the analysis ({exc.strerror or exc})'
            result.problems.append(Problem(final, result.write_error, True))
        except Exception as exc:  # noqa: BLE001 - the table on stdout is still worth having
            result.write_error = (f'{final}: cannot write the analysis '
                                  f'({exc.__class__.__name__}: {one_line(exc)})')
            result.problems.append(Problem(final, result.write_error, True))
    return result

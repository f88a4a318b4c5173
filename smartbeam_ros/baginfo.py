"""What a bag holds, as `ros2 bag info` tells it, plus the run's own facts (`smartbeam info`).

The bag's side comes from the bag package: ``BagReader`` (which reads
metadata.yaml through ``bag.metadata``, and a file without a summary or with
damaged chunks through ``bag.scan``) gives the files, storage, distro, time
span and topics with types and offered QoS; one pass over the messages gives
each topic's count, first and last log time and so its rate, and finds the
damage an intact index hides. The run's side comes from ``recordings``: the
plant's final status (``recordings.plant_status``), the recorder's own check
(its ``recording`` Metadata record: complete, problems, counts, foreign
publishers), and the run as ``smartbeam analyze`` reads it
(``recordings.load_run``: controller, disturbance, mode, rate, the
completeness check of the sample tags and why, timed parameter changes).
"""
from __future__ import annotations

import os

from .analysis import Problem, Unusable, one_line


def _size(path: str, files) -> int:
    if os.path.isfile(path):
        return os.path.getsize(path)
    total = 0
    for name in os.listdir(path):
        full = os.path.join(path, name)
        if os.path.isfile(full) and (name.endswith('.mcap') or name == 'metadata.yaml'):
            total += os.path.getsize(full)
    return total


def _qos_summary(profiles) -> str:
    """'reliable, volatile, keep_last 10' of the first offered profile ('' when none)."""
    if not profiles or not isinstance(profiles[0], dict):
        return ''
    p = profiles[0]
    hist = p.get('history')
    depth = p.get('depth')
    parts = [str(p.get('reliability', '?')), str(p.get('durability', '?'))]
    if hist is not None:
        parts.append(f'{hist} {depth}' if hist == 'keep_last' and depth is not None else str(hist))
    return ', '.join(parts)


def recording_record(reader) -> dict | None:
    """The recorder's own account of the recording (its ``recording`` Metadata record)."""
    from .recordings import metadata_record
    return metadata_record(reader, 'recording')


def bag_facts(path: str) -> dict:
    """The `ros2 bag info` part of ``path`` (raises bag.BagError for something that is no bag)."""
    from .bag import BagReader
    reader = BagReader(path)
    stats = {name: [0, None, None] for name in reader.topics}
    for topic, _data, log_ns, _pub in reader.messages():
        s = stats.setdefault(topic, [0, None, None])
        s[0] += 1
        s[1] = log_ns if s[1] is None else min(s[1], log_ns)
        s[2] = log_ns if s[2] is None else max(s[2], log_ns)
    info = reader.bag_info or {}
    rosbag2 = reader.records.get('rosbag2') or {}
    distro = info.get('ros_distro')
    if not distro and rosbag2.get('serialized_metadata'):
        import yaml
        try:
            distro = (yaml.safe_load(rosbag2['serialized_metadata']) or {}).get('ros_distro')
        except yaml.YAMLError:
            distro = None
    counted = {t: s[0] for t, s in stats.items()}
    starts = [s[1] for s in stats.values() if s[1] is not None]
    ends = [s[2] for s in stats.values() if s[2] is not None]
    start, end = (min(starts), max(ends)) if starts else (None, None)
    topic_rows = []
    for name in reader.topics:
        n, first, last = stats[name]
        rate = (n - 1) / ((last - first) * 1e-9) if n > 1 and last > first else None
        topic_rows.append({'name': name, 'type': reader.topics[name] or 'unknown',
                           'count': n, 'rate_hz': rate,
                           'first_s': None if first is None else first * 1e-9,
                           'last_s': None if last is None else last * 1e-9,
                           'serialization_format': 'cdr', 'qos': _qos_summary(reader.qos.get(name))})
    warnings = list(reader.warnings)
    listed = {t: reader.message_counts.get(t, 0) for t in reader.topics}
    if not reader.truncated and listed != counted:
        lost = {t: listed[t] - counted.get(t, 0) for t in listed if listed[t] != counted.get(t, 0)}
        warnings.append(f'{path}: the index lists more messages than could be read: '
                        + ', '.join(f'{t} {n}' for t, n in lost.items()))
    return {
        'bag': path,
        'files': [os.path.basename(f) for f in reader.files],
        'size_bytes': _size(path, reader.files),
        'storage': info.get('storage_identifier', 'mcap'),
        'ros_distro': distro or 'unknown',
        'compression': info.get('compression_format') or 'none',
        'metadata_yaml': reader.bag_info is not None,
        'start_ns': start, 'end_ns': end,
        'duration_s': None if start is None else (end - start) * 1e-9,
        'messages': sum(counted.values()),
        'topics': topic_rows,
        'truncated': reader.truncated,
        'damaged': reader.damaged,
        'warnings': warnings,
        'recording': recording_record(reader),
        'plant_status': _status(reader),
    }


def _status(reader):
    from .recordings import plant_status
    try:
        return plant_status(reader)
    except Exception:  # noqa: BLE001 - a foreign message on the status topic
        return None


def run_facts(path: str, facts: dict) -> tuple[dict | None, str | None, list[Problem]]:
    """(the run's facts, why it is not a smartbeam run, warnings) from ``recordings.load_run``."""
    from .bag import BagError
    from .recordings import load_run
    problems: list[Problem] = []
    try:
        run = load_run(path, problems)
    except (BagError, Unusable) as exc:
        return None, one_line(exc), problems
    cfg = run.config or {}
    status = run.status or facts.get('plant_status') or {}
    rt = run.realtime or {}
    out = {
        'controller': run.controller, 'disturbance': run.disturbance,
        'disturbance_info': cfg.get('disturbance_info'),
        'mode': run.mode, 'sample_rate': run.sample_rate,
        'duration': cfg.get('duration'), 'n_steps': cfg.get('n_steps'),
        'run_id': cfg.get('run_id'), 'source': cfg.get('source'), 'version': cfg.get('version'),
        'samples': run.samples, 'time_base': run.time_base,
        'modal_state': run.q is not None,
        'state': status.get('state'), 'steps': status.get('steps'), 'reason': status.get('reason'),
        'complete': run.complete, 'problems': list(run.problems),
        'events': run.events,
        'realtime': {k: rt.get(k) for k in ('deadline_misses', 'deadline_miss_fraction', 'latency_us_p50',
                                            'latency_us_p99', 'latency_us_max', 'watchdog_trips',
                                            'publish_late_us_p50', 'publish_late_us_p99', 'overruns')
                     if k in rt} or None,
    }
    return out, None, problems


def bag_info(path: str) -> dict:
    """Everything `smartbeam info` says of one bag; raises bag.BagError when it is none."""
    facts = bag_facts(path)
    run, why_not, problems = run_facts(path, facts)
    facts['run'] = run
    facts['not_a_run'] = why_not
    facts['warnings'] += [p.message for p in problems if p.message not in facts['warnings']]
    return facts


def exit_code(infos: list[dict], unreadable: int) -> int:
    """2 when a path was no bag, 1 when a recorded run is incomplete, else 0 (as analyze)."""
    if unreadable:
        return 2
    return 1 if any((i.get('run') or {}).get('complete') is False for i in infos) else 0


def _when(ns: int | None) -> str:
    import datetime
    if ns is None:
        return '-'
    t = datetime.datetime.fromtimestamp(ns / 1e9, datetime.timezone.utc)
    return f'{t.strftime("%b %d %Y %H:%M:%S")}.{t.microsecond // 1000:03d} UTC ({ns / 1e9:.3f})'


def _bytes(n: int) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{n} B'
        n /= 1024
    return f'{n} B'


def _value(v) -> str:
    from .formatting import short_value
    return short_value(v)


def format_text(info: dict) -> str:
    """The `ros2 bag info` layout, then the run."""
    w = 20
    lines = [f'{"Bag:":<{w}}{info["bag"]}',
             f'{"Files:":<{w}}' + ', '.join(info['files']),
             f'{"Bag size:":<{w}}{_bytes(info["size_bytes"])}',
             f'{"Storage id:":<{w}}{info["storage"]}' + ('' if info['metadata_yaml']
                                                         else ' (no metadata.yaml)'),
             f'{"ROS Distro:":<{w}}{info["ros_distro"]}',
             f'{"Compression:":<{w}}{info["compression"]}']
    dur = info['duration_s']
    run = info.get('run') or {}
    sim = run.get('mode') in ('simulation', 'lockstep')
    clock = ' (simulated time)' if sim else ''
    lines += [f'{"Duration:":<{w}}' + ('-' if dur is None else f'{dur:.3f} s') + clock,
              f'{"Start:":<{w}}{_when(info["start_ns"])}',
              f'{"End:":<{w}}{_when(info["end_ns"])}',
              f'{"Messages:":<{w}}{info["messages"]}',
              f'{"State:":<{w}}' + ('truncated (the writer did not close); ' if info['truncated'] else '')
              + ('damaged (byte ranges skipped); ' if info['damaged'] else '')
              + ('closed cleanly' if not info['truncated'] else 'read up to the last complete chunk')]
    lines.append('Topic information:')
    name_w = max([len(t['name']) for t in info['topics']] + [5])
    for t in info['topics']:
        rate = '-' if t['rate_hz'] is None else f'{t["rate_hz"]:.1f} Hz'
        lines.append(f'  {t["name"]:<{name_w}}  {t["type"]:<30}  {t["count"]:>8} msgs  {rate:>10}'
                     + (f'  [{t["qos"]}]' if t['qos'] else ''))
    lines.append('')
    if not info.get('run'):
        lines.append(f'{"Run:":<{w}}not a smartbeam run ({info.get("not_a_run")})')
    else:
        r = info['run']
        complete = {True: 'yes', False: 'NO', None: 'unknown'}[r['complete']]
        dinfo = r.get('disturbance_info') or {}
        params = dinfo.get('parameters') if isinstance(dinfo, dict) else None
        params = {k: v for k, v in (params or {}).items() if k != 'disturbance.type'}
        dist = r['disturbance'] + (f' ({", ".join(f"{k}={_value(v)}" for k, v in params.items())})'
                                   if params else '')
        lines += [f'{"Controller:":<{w}}{r["controller"]}',
                  f'{"Disturbance:":<{w}}{dist}',
                  f'{"Mode:":<{w}}{r["mode"] or "unknown"}',
                  f'{"Sample rate:":<{w}}' + ('unknown' if r['sample_rate'] is None
                                               else f'{r["sample_rate"]:g} Hz'),
                  f'{"Planned:":<{w}}' + (f'{_value(r["duration"])} s, {r["n_steps"]} steps'
                                           if r.get('duration') is not None else 'unknown'),
                  f'{"Plant:":<{w}}' + (f'{r["state"]}, {r["steps"]} steps' if r.get('state')
                                         else 'no status recorded')
                  + (f' ({r["reason"]})' if r.get('reason') else ''),
                  f'{"Samples:":<{w}}{r["samples"]} ({r["time_base"]})'
                  + ('' if r['modal_state'] else '; no modal state (a replay\'s recording)'),
                  f'{"Run id:":<{w}}{r.get("run_id") or "-"}'
                  + (f' (smartbeam_ros {r["version"]}, {r["source"]})' if r.get('version') else ''),
                  f'{"Complete:":<{w}}{complete}']
        for p in r['problems']:
            lines.append(f'{"":<{w}}- {p}')
        rec = info.get('recording')
        if rec:
            word = 'complete' if rec.get('complete') else 'INCOMPLETE'
            lines.append(f'{"Recorder:":<{w}}{word}' + ''.join(f'; {p}' for p in rec.get('problems') or []))
            foreign = rec.get('foreign') or {}
            if foreign:
                lines.append(f'{"":<{w}}messages of other publishers, not recorded: '
                             + ', '.join(f'{t} {sum(v.values()) if isinstance(v, dict) else v}'
                                         for t, v in foreign.items()))
        rt = r.get('realtime')
        if rt:
            lines.append(f'{"Real time:":<{w}}{rt.get("deadline_misses")} deadline misses '
                         f'({100 * (rt.get("deadline_miss_fraction") or 0):.2f} %), latency p99 '
                         f'{rt.get("latency_us_p99", float("nan")):.0f} us'
                         + (f', samples published {rt["publish_late_us_p99"]:.0f} us after their '
                            'time (p99)' if rt.get('publish_late_us_p99') is not None else '')
                         + (f', {rt["overruns"]} overruns' if rt.get('overruns') else ''))
        events = r.get('events') or []
        lines.append(f'{"Events:":<{w}}' + ('none' if not events else f'{len(events)}'))
        for e in events:
            lines.append(f'{"":<{w}}t = {float(e.get("t", float("nan"))):.4f} s (k = {e.get("k")}): '
                         f'{e.get("node", "?")} {e.get("name")} = {_value(e.get("value"))}')
    return '\n'.join(lines)

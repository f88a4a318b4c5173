"""bag.py: rosbag2-compatible MCAP, checked with readers nobody here wrote.

rosbags (rosbag2.Reader, highlevel.AnyReader) and mcap_ros2's DecoderFactory
must open every bag and decode the values written; metadata.yaml must agree
with the file; a writer killed with SIGKILL must leave a readable prefix.
"""
from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from smartbeam_ros.bag import (CONFIG_KEY, CONFIG_RECORD, CUSTOM_DATA_KEY, DISCOVERED_DEFAULT_QOS,
                               BagError, BagReader, BagWriter, message_definition, qos_dict)
from smartbeam_ros.msgs import array_dims, make_array

FLOAT_ARRAY = 'std_msgs/msg/Float64MultiArray'
CLOCK = 'rosgraph_msgs/msg/Clock'
DIMS = [('q,qdot', 2, 4), ('mode', 2, 2)]
CONFIG = {'controller': 'pd', 'mode': 'simulation', 'sample_rate': 1000.0, 'nested': {'a': [1, 2]}}


def _share(pkg):
    return Path(sys.prefix) / 'share' / pkg / 'msg'


def _row(k):
    return [float(k), 2.0 * k, -0.5 * k, k / 7.0]


def _write_bag(path, n=2500, **options):
    """modal_state with a labelled layout, a raw-bytes topic and /clock; returns what was written."""
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    written = {'/beam/modal_state': [], '/raw': [], '/clock': []}
    with BagWriter(str(path), metadata=CONFIG, **options) as w:
        w.add_topic('/beam/modal_state', FLOAT_ARRAY)
        w.add_topic('/raw', FLOAT_ARRAY)
        w.add_topic('/clock', CLOCK)
        for k in range(n):
            t = k * 1_000_000
            w.write_message('/beam/modal_state', make_array(_row(k), DIMS), t, t + 17)
            raw = serialize_message(make_array([k * 0.25], [('h_N', 1, 1)]))
            w.write('/raw', raw, t, t)
            c = Clock()
            c.clock.sec, c.clock.nanosec = divmod(t, 1_000_000_000)
            w.write_message('/clock', c, t)
            written['/beam/modal_state'].append((t, t + 17, _row(k)))
            written['/raw'].append((t, t, [k * 0.25]))
            written['/clock'].append((t, t, (c.clock.sec, c.clock.nanosec)))
    return written


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('bags') / 'run1'
    return path, _write_bag(path)


def test_layout_on_disk_is_rosbag2s(bag):
    path, _ = bag
    # rosbag2's two files, plus the project's output marker (rosbag2 and its readers ignore it)
    assert sorted(os.listdir(path)) == ['.smartbeam-output', 'metadata.yaml', 'run1_0.mcap']
    assert 'kind: bag\n' in (path / '.smartbeam-output').read_text()


def test_rosbags_reader_decodes_what_was_written(bag):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    path, written = bag
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(path) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in conns.items()} == {
            '/beam/modal_state': FLOAT_ARRAY, '/raw': FLOAT_ARRAY, '/clock': CLOCK}
        assert all(c.msgcount == len(written[t]) for t, c in conns.items())
        qos = conns['/beam/modal_state'].ext.offered_qos_profiles[0]
        assert (qos.reliability.name, qos.durability.name, qos.deadline.sec) == (
            'RELIABLE', 'VOLATILE', 9223372036)
        got = {t: [] for t in written}
        for conn, stamp, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            value = (msg.clock.sec, msg.clock.nanosec) if conn.topic == '/clock' else list(msg.data)
            got[conn.topic].append((stamp, value))
    for topic, rows in written.items():
        assert got[topic] == [(log, value) for log, _, value in rows]


def test_anyreader_decodes_layout_and_values(bag):
    from rosbags.highlevel import AnyReader
    path, written = bag
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == '/beam/modal_state']
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
    assert len(msgs) == len(written['/beam/modal_state'])
    assert [(d.label, d.size, d.stride) for d in msgs[0].layout.dim] == DIMS
    np.testing.assert_array_equal(np.array([m.data for m in msgs]),
                                  np.array([r for _, _, r in written['/beam/modal_state']]))


def test_mcap_ros2_decoder_and_mcap_records(bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    path, written = bag
    with open(path / 'run1_0.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        got = {t: [] for t in written}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            value = ((decoded.clock.sec, decoded.clock.nanosec) if channel.topic == '/clock'
                     else list(decoded.data))
            got[channel.topic].append((message.log_time, message.publish_time, value))
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == 'ros2' and header.library.startswith('smartbeam_ros')
    for topic, rows in written.items():
        assert got[topic] == [(log, pub, value) for log, pub, value in rows]
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {FLOAT_ARRAY, CLOCK} and {s.encoding for s in schemas.values()} == {'ros2msg'}
    for ch in summary.channels.values():
        assert ch.message_encoding == 'cdr'
        assert yaml.safe_load(ch.metadata['offered_qos_profiles']) == [DISCOVERED_DEFAULT_QOS]
        assert ch.metadata['topic_type_hash'].startswith('RIHS01_')
    import json
    assert json.loads(records[CONFIG_RECORD][CONFIG_KEY]) == CONFIG
    # rosbag2's own record: the bag metadata, as update_metadata writes it
    assert yaml.safe_load(records['rosbag2']['serialized_metadata'])['message_count'] == 3 * 2500


def test_schema_text_is_rosbag2s_concatenation():
    read = lambda pkg, name: (_share(pkg) / f'{name}.msg').read_text()  # noqa: E731
    sep = '\n' + '=' * 80 + '\n'
    assert message_definition(FLOAT_ARRAY) == (
        read('std_msgs', 'Float64MultiArray') + sep + 'MSG: std_msgs/MultiArrayLayout\n'
        + read('std_msgs', 'MultiArrayLayout') + sep + 'MSG: std_msgs/MultiArrayDimension\n'
        + read('std_msgs', 'MultiArrayDimension'))
    assert message_definition(CLOCK) == (
        read('rosgraph_msgs', 'Clock') + sep + 'MSG: builtin_interfaces/Time\n'
        + read('builtin_interfaces', 'Time'))


def test_metadata_yaml_matches_the_file(bag):
    from mcap.reader import make_reader
    path, written = bag
    doc = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert (doc['version'], doc['storage_identifier'], doc['ros_distro']) == (9, 'mcap', 'kilted')
    assert doc['relative_file_paths'] == ['run1_0.mcap'] and (path / 'run1_0.mcap').is_file()
    assert (doc['compression_format'], doc['compression_mode']) == ('', '')
    with open(path / 'run1_0.mcap', 'rb') as f:
        summary = make_reader(f).get_summary()
    stats = summary.statistics
    by_topic = {ch.topic: stats.channel_message_counts[cid] for cid, ch in summary.channels.items()}
    assert doc['message_count'] == stats.message_count == sum(len(v) for v in written.values())
    counts = {t['topic_metadata']['name']: t['message_count'] for t in doc['topics_with_message_count']}
    assert counts == by_topic
    assert doc['starting_time']['nanoseconds_since_epoch'] == stats.message_start_time == 0
    assert doc['duration']['nanoseconds'] == stats.message_end_time - stats.message_start_time
    assert doc['files'] == [{'path': 'run1_0.mcap', 'starting_time': doc['starting_time'],
                             'duration': doc['duration'], 'message_count': doc['message_count']}]
    for t in doc['topics_with_message_count']:
        meta = t['topic_metadata']
        assert meta['serialization_format'] == 'cdr'
        assert meta['offered_qos_profiles'] == [DISCOVERED_DEFAULT_QOS]
        assert meta['type_description_hash'].startswith('RIHS01_')
    import json
    assert json.loads(doc['custom_data'][CUSTOM_DATA_KEY]) == CONFIG


def test_bag_reader_round_trip(bag):
    path, written = bag
    r = BagReader(str(path))
    assert not r.truncated and r.warnings == [] and r.metadata == CONFIG
    assert r.message_counts == {t: len(v) for t, v in written.items()}
    log_ns, data = r.arrays('/beam/modal_state')
    np.testing.assert_array_equal(log_ns, [w[0] for w in written['/beam/modal_state']])
    np.testing.assert_array_equal(data, [w[2] for w in written['/beam/modal_state']])
    assert r.dims('/beam/modal_state') == DIMS
    pub = [m[3] for m in r.messages('/beam/modal_state')]
    assert pub == [w[1] for w in written['/beam/modal_state']]


def test_chunks_hold_at_most_chunk_duration_of_log_time(bag):
    from mcap.reader import make_reader
    path, _ = bag
    with open(path / 'run1_0.mcap', 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    # 2.5 s of data with the default 1 s chunk duration: three chunks, each < 1 s.
    assert len(chunks) == 3
    assert all(c.message_end_time - c.message_start_time < 1_000_000_000 for c in chunks)


def test_size_trigger_and_qos_from_rclpy(tmp_path):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    profile = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT)
    d = qos_dict(profile)
    assert (d['history'], d['depth'], d['reliability'], d['durability']) == (
        'keep_last', 7, 'best_effort', 'volatile')
    with BagWriter(str(tmp_path / 'small'), chunk_size=4096) as w:
        w.add_topic('/x', FLOAT_ARRAY, qos=profile)
        for k in range(300):
            w.write_message('/x', make_array(_row(k), DIMS), k)
    from mcap.reader import make_reader
    with open(tmp_path / 'small' / 'small_0.mcap', 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    # ~130 B per message record: a chunk closes at the first message past 4 KiB
    assert len(chunks) == w.chunk_count >= 8
    # (the first chunk also carries the schema and channel records)
    assert all(c.uncompressed_size < 4096 + 200 for c in chunks[1:])
    r = BagReader(str(tmp_path / 'small'))
    assert r.qos['/x'] == [d] and r.message_counts == {'/x': 300}


def test_exception_aborts_leaving_a_truncated_bag(tmp_path):
    path = tmp_path / 'aborted'
    with pytest.raises(RuntimeError):
        with BagWriter(str(path), metadata=CONFIG) as w:
            w.add_topic('/x', FLOAT_ARRAY)
            for k in range(10):
                w.write_message('/x', make_array(_row(k), DIMS), k)
            raise RuntimeError('boom')
    assert not (path / 'metadata.yaml').exists()  # never looks complete
    r = BagReader(str(path))
    assert r.truncated and r.message_counts == {'/x': 10} and r.metadata == CONFIG


def test_writer_refuses_existing_bag(tmp_path, bag):
    path, _ = bag
    with pytest.raises(BagError, match='already exists'):
        BagWriter(str(path))
    other = tmp_path / 'other'
    other.mkdir()
    (other / 'notes.txt').write_text('x')
    with pytest.raises(BagError, match='not marked as a smartbeam output'):
        BagWriter(str(other), overwrite=True)
    assert os.listdir(other) == ['notes.txt']
    again = tmp_path / 'again'
    _write_bag(again, n=5)
    _write_bag(again, n=3, overwrite=True)
    assert BagReader(str(again)).message_counts['/raw'] == 3


def test_writer_overwrite_replaces_the_old_bag_only_when_closed(tmp_path):
    path = tmp_path / 'again'
    _write_bag(path, n=5)
    old = {n: (path / n).read_bytes() for n in os.listdir(path)}
    w = BagWriter(str(path), metadata=CONFIG, overwrite=True)
    w.add_topic('/raw', FLOAT_ARRAY)
    w.write('/raw', b'\x00\x01\x00\x00' + b'\x00' * 28, 1, 1)
    # Built beside the old bag, under the same basename; the old one is untouched meanwhile.
    assert os.path.basename(w.work) == 'again' and w.work != str(path)
    assert os.path.dirname(os.path.dirname(w.work)) == str(tmp_path)
    assert {n: (path / n).read_bytes() for n in os.listdir(path)} == old
    w.abort()
    assert {n: (path / n).read_bytes() for n in os.listdir(path)} == old
    assert BagReader(w.work).truncated   # the partial bag is kept, readable
    _write_bag(path, n=3, overwrite=True)
    assert BagReader(str(path)).message_counts['/raw'] == 3
    assert [e for e in os.listdir(tmp_path) if e.startswith('.smartbeam-staging')] == \
        [os.path.basename(os.path.dirname(w.work))]


def _one_line_error(path):
    with pytest.raises(BagError) as info:
        BagReader(str(path))
    text = str(info.value)
    assert '\n' not in text and str(path) in text
    return text


def test_bad_inputs_are_one_line_errors(tmp_path, bag):
    good, _ = bag
    assert 'no such file' in _one_line_error(tmp_path / 'missing')
    (tmp_path / 'empty').mkdir()
    assert 'not a bag' in _one_line_error(tmp_path / 'empty')
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'hello, not an mcap file at all' * 10)
    assert 'not an MCAP file' in _one_line_error(junk)
    badyaml = tmp_path / 'badyaml'
    badyaml.mkdir()
    (badyaml / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
    assert 'not valid YAML' in _one_line_error(badyaml)
    # A byte flipped inside a chunk: the CRC catches it when the chunk is read. This used to
    # raise BagError('corrupted MCAP data'); the contract is now "reading around damage"
    # (docs/bags.md, Recovery): that chunk is skipped with one warning line (its byte range
    # and the messages lost, exact from the chunk index), and every other chunk is read.
    data = bytearray((good / 'run1_0.mcap').read_bytes())
    data[len(data) // 3] ^= 0xFF
    corrupt = tmp_path / 'corrupt.mcap'
    corrupt.write_bytes(bytes(data))
    r = BagReader(str(corrupt))
    got = list(r.messages())
    skips = [w for w in r.warnings if 'skipped' in w]
    assert r.damaged and not r.truncated and len(skips) == 1 and '\n' not in skips[0]
    assert 'CRC' in skips[0] and str(corrupt) in skips[0]
    lost = r.skipped[0].messages
    assert 0 < lost < 3 * 2500 and len(got) == 3 * 2500 - lost
    assert f'{lost} messages lost' in skips[0]


_CHILD = textwrap.dedent('''
    import os, struct, sys, time
    from rclpy.serialization import serialize_message
    from smartbeam_ros.bag import BagWriter
    from smartbeam_ros.msgs import make_array
    out, progress = sys.argv[1], os.open(sys.argv[2], os.O_RDWR | os.O_CREAT)
    w = BagWriter(out, chunk_duration=0.1, metadata={'mode': 'simulation'})
    w.add_topic('/beam/modal_state', 'std_msgs/msg/Float64MultiArray')
    msg = make_array([0.0, 0.0], [('x', 2, 2)])
    k, flushed = 0, 0
    while True:
        msg.data = [float(k), 2.0 * k]
        w.write('/beam/modal_state', serialize_message(msg), k * 1_000_000)
        k += 1
        os.pwrite(progress, struct.pack('<Q', k), 0)  # messages handed to the writer
        if w.flushed_message_count != flushed:
            flushed = w.flushed_message_count
            print(flushed, flush=True)
        time.sleep(0.0002)
''')


def test_sigkill_leaves_a_bag_readable_up_to_its_last_chunk(tmp_path):
    script = tmp_path / 'child.py'
    script.write_text(_CHILD)
    out, progress = tmp_path / 'killed', tmp_path / 'progress'
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(progress)],
                            stdout=subprocess.PIPE, text=True)
    try:
        seen = [int(proc.stdout.readline()) for _ in range(3)]  # three chunks on disk
        time.sleep(0.037)  # kill somewhere inside the next chunk, not at a boundary
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        proc.stdout.close()
    written = struct.unpack('<Q', progress.read_bytes()[:8])[0]
    assert not (out / 'metadata.yaml').exists()
    r = BagReader(str(out))
    assert r.truncated and r.metadata == {'mode': 'simulation'}
    assert any('truncated' in w for w in r.warnings)
    log_ns, data = r.arrays('/beam/modal_state')
    n = len(log_ns)
    # Everything flushed before the kill is there; at most the open chunk is lost.
    assert seen[-1] <= n <= written and written - n <= 101  # 0.1 s chunks at 1 ms steps
    np.testing.assert_array_equal(data, np.column_stack([np.arange(n), 2.0 * np.arange(n)]))
    np.testing.assert_array_equal(log_ns, np.arange(n) * 1_000_000)


def test_cut_at_any_byte_reads_the_complete_chunks_before_the_cut(tmp_path):
    from mcap.reader import make_reader
    src = tmp_path / 'full'
    with BagWriter(str(src), chunk_duration=0.05, metadata={'mode': 'simulation'}) as w:
        w.add_topic('/x', FLOAT_ARRAY)
        for k in range(400):
            w.write_message('/x', make_array(_row(k), DIMS), k * 1_000_000)
    data = (src / 'full_0.mcap').read_bytes()
    with open(src / 'full_0.mcap', 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    ends = [(c.chunk_start_offset + c.chunk_length, (c.message_end_time // 1_000_000) + 1)
            for c in chunks]  # (byte where the chunk ends, messages up to and including it)
    cuts = sorted({5, 8, 30, 200, len(data) - 1, len(data) - 40}
                  | {e for e, _ in ends} | {e - 1 for e, _ in ends} | set(range(9, len(data), 997)))
    for cut in cuts:
        path = tmp_path / f'cut{cut}.mcap'
        path.write_bytes(data[:cut])
        if cut < 8:
            assert 'not an MCAP file' in _one_line_error(path)
            continue
        r = BagReader(str(path))
        want = max([n for e, n in ends if e <= cut], default=0)
        assert r.truncated and r.message_counts.get('/x', 0) == want, cut
        if want:
            _, got = r.arrays('/x')
            np.testing.assert_array_equal(got, [_row(k) for k in range(want)])


def test_msgs_helpers():
    msg = make_array([1, 2, 3, 4], DIMS)
    assert array_dims(msg) == DIMS and list(msg.data) == [1.0, 2.0, 3.0, 4.0]
    with pytest.raises(ValueError):
        make_array([1.0, 2.0], DIMS)


def test_messages_of_another_width_or_undecodable_are_left_out_and_named(tmp_path):
    """A publisher that claimed a peer's name with 3-value arrays, and a message that is not a
    Float64MultiArray: the rest of the topic stays readable, the odd ones are named."""
    with BagWriter(str(tmp_path / 'mixed')) as w:
        w.add_topic('/beam/actuator_voltage', FLOAT_ARRAY)
        for k in range(20):
            values = [1.0, 2.0, 3.0] if k in (4, 9) else [float(k), -float(k)]
            w.write_message('/beam/actuator_voltage', make_array(values, [('actuator_voltage_V', len(values),
                                                                            len(values))]), k)
        w.write('/beam/actuator_voltage', b'\x00\x01\x00\x00garbage', 20)
    reader = BagReader(str(tmp_path / 'mixed'))
    arr = reader.tagged(['/beam/actuator_voltage'])['/beam/actuator_voltage']
    kept = [k for k in range(20) if k not in (4, 9)]
    np.testing.assert_array_equal(arr.data, [[float(k), -float(k)] for k in kept])
    np.testing.assert_array_equal(arr.log_ns, kept)
    assert any('2 messages (2 with 3 values; the other 18 have 2) left out' in w for w in reader.warnings), \
        reader.warnings
    assert any('does not decode as Float64MultiArray' in w for w in reader.warnings), reader.warnings

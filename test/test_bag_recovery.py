"""Crash recovery: damaged bags read around the damage, reindexed, and checked with readers
nobody here wrote (rosbags Reader and AnyReader, mcap's default seekable reader).

What must hold (docs/bags.md, Crash safety and Recovery): a SIGKILLed or ENOSPC-stopped
writer leaves a bag reindex repairs with every complete chunk; BagReader recovers every
intact chunk around a corrupt one and reports the skip in one line; an unreadable
metadata.yaml is a warning; the writer fails in one line on ENOSPC/EIO/EROFS; reindex
never destroys the original, also when it is interrupted.
"""
from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from smartbeam_ros.bag import BagError, BagReader, BagWriter
from smartbeam_ros.bag import files as bag_files
from smartbeam_ros.bag import reindex as reindex_mod
from smartbeam_ros.bag import writer as writer_mod
from smartbeam_ros.bag.metadata import inspect_bag_info
from smartbeam_ros.bag.reindex import ReindexError, reindex
from smartbeam_ros.bag.scan import scan_file
from smartbeam_ros.msgs import make_array

HERE = Path(__file__).resolve().parent
FLOAT_ARRAY = 'std_msgs/msg/Float64MultiArray'
CLOCK = 'rosgraph_msgs/msg/Clock'
CONFIG = {'controller': 'pd', 'mode': 'simulation'}
TOPICS = (('/beam/modal_state', FLOAT_ARRAY), ('/raw', FLOAT_ARRAY), ('/clock', CLOCK))


# ----------------------------------------------------------------- helpers


def _files(path):
    """A bag directory's files; the project's output marker is part of every bag it writes."""
    return sorted(e for e in os.listdir(path) if e != '.smartbeam-output')

def messages(n):
    """[(topic, cdr, log_ns, pub_ns)] for k < n, three topics per step of 1 ms."""
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    out = []
    for k in range(n):
        t = k * 1_000_000
        out.append(('/beam/modal_state', serialize_message(make_array(
            [float(k), 2.0 * k, -0.5 * k, k / 7.0], [('q,qdot', 2, 4), ('mode', 2, 2)])), t, t + 17))
        out.append(('/raw', serialize_message(make_array([k * 0.25], [('h_N', 1, 1)])), t, t))
        c = Clock()
        c.clock.sec, c.clock.nanosec = divmod(t, 1_000_000_000)
        out.append(('/clock', serialize_message(c), t, t))
    return out


def write(path, msgs, close=True, **options):
    """A bag of ``msgs`` in 50 ms chunks; ``close=False``: aborted (no summary, as a crash)."""
    options.setdefault('chunk_duration', 0.05)
    options.setdefault('flush_interval', 1e6)  # chunk boundaries by log time only: reproducible
    w = BagWriter(str(path), metadata=CONFIG, **options)
    for topic, type_name in TOPICS:
        w.add_topic(topic, type_name)
    for topic, data, log, pub in msgs:
        w.write(topic, data, log, pub)
    if close:
        w.close()
    else:
        w.abort()
    return Path(path) / f'{Path(path).name}_0.mcap'


def layout(mcap):
    """[(offset, opcode, record length)] of a good file, by a plain walk (not the package)."""
    data = Path(mcap).read_bytes()
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from('<BQ', data, pos)
        out.append((pos, op, 9 + length))
        if op == 0x02:
            break
        pos += 9 + length
    return out


def chunk_messages(mcap):
    """[(offset, length, [(topic, log, data)])] per chunk, decoded with mcap's own code."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import breakup_chunk
    data = Path(mcap).read_bytes()
    topic_of, out = {}, []
    for off, op, length in layout(mcap):
        if op != 0x06:
            continue
        chunk = Chunk.read(ReadDataStream(io.BytesIO(data[off + 9:off + length])))
        rows = []
        for r in breakup_chunk(chunk, validate_crc=True):
            if isinstance(r, Channel):
                topic_of[r.id] = r.topic
            elif isinstance(r, Message):
                rows.append((topic_of[r.channel_id], r.log_time, r.data))
        out.append((off, length, rows))
    return out


def by_topic(rows):
    out = {}
    for topic, log, data in rows:
        out.setdefault(topic, []).append((log, bytes(data)))
    return out


def read_with_others(bag_dir):
    """{reader: {topic: [(log, bytes)]}} from rosbags Reader, AnyReader and mcap make_reader."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader
    got = {}
    with Reader(bag_dir) as r:
        got['rosbags.Reader'] = by_topic((c.topic, t, raw) for c, t, raw in r.messages())
        counts = {c.topic: c.msgcount for c in r.connections if c.msgcount}
        assert counts == {t: len(v) for t, v in got['rosbags.Reader'].items()}
    with AnyReader([Path(bag_dir)]) as r:
        got['AnyReader'] = by_topic((c.topic, t, raw) for c, t, raw in r.messages())
        for c, _, raw in r.messages():   # messages deserialise with their recorded schema
            r.deserialize(raw, c.msgtype)
            break
    mcap = next(Path(bag_dir).glob('*.mcap'))
    with open(mcap, 'rb') as f:
        got['mcap'] = by_topic((ch.topic, m.log_time, m.data)
                               for _, ch, m in make_reader(f).iter_messages())
    return got


def assert_all_read(bag_dir, expected_rows):
    want = by_topic(expected_rows)
    for name, got in read_with_others(bag_dir).items():
        assert got == want, name


def read(path, **kw):
    r = BagReader(str(path), **kw)
    rows = [(t, log, data) for t, data, log, _ in r.messages()]
    return r, rows


def sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def one_line(exc):
    text = str(exc)
    assert '\n' not in text and text
    return text


def corrupt(mcap, at, n=16, seed=0):
    data = bytearray(Path(mcap).read_bytes())
    data[at:at + n] = random.Random(seed).randbytes(n)
    Path(mcap).write_bytes(bytes(data))


def rows_of(msgs):
    return [(t, log, d) for t, d, log, _ in msgs]


# ----------------------------------------------------------------- fixtures
@pytest.fixture(scope='module')
def msgs():
    return messages(400)   # 1200 messages, 8 chunks of 50 ms


@pytest.fixture(scope='module')
def good(tmp_path_factory, msgs):
    path = tmp_path_factory.mktemp('good') / 'run'
    write(path, msgs)
    return path


def copy(src, dst):
    """A copy of a bag directory (file names unchanged: run_0.mcap, as metadata.yaml lists)."""
    shutil.copytree(src, dst)
    return Path(dst)


# ----------------------------------------------------------------- good bags
def test_good_bag_reads_as_mcap_reads_it(good, msgs):
    from mcap.reader import make_reader
    r, rows = read(good)
    assert r.warnings == [] and r.skipped == [] and not r.truncated and not r.damaged
    assert r.metadata == CONFIG and sum(r.message_counts.values()) == 1200
    with open(good / 'run_0.mcap', 'rb') as f:
        want = [(ch.topic, m.log_time, m.data)
                for _, ch, m in make_reader(f).iter_messages(log_time_order=True)]
    assert rows == want
    rv = BagReader(str(good), verify=True)   # every chunk checked on opening
    assert rv.message_counts == r.message_counts and rv.warnings == []
    rep = scan_file(str(good / 'run_0.mcap'))
    assert (rep.summary, rep.footer, rep.chunks, rep.messages, rep.lines()) == ('intact', True, 8, 1200, [])


def test_reindex_leaves_a_complete_bag_alone(tmp_path, good):
    bag = copy(good, tmp_path / 'done')
    before = {p.name: (sha(p), p.stat().st_mtime_ns) for p in bag.iterdir()}
    rep = reindex(str(bag))
    assert rep.action == 'nothing to do' and rep.messages == 1200 and rep.skipped == []
    assert {p.name: (sha(p), p.stat().st_mtime_ns) for p in bag.iterdir()} == before
    # a complete MCAP without metadata.yaml: only metadata.yaml is written (rosbag2's reindex)
    text = (bag / 'metadata.yaml').read_text()
    (bag / 'metadata.yaml').unlink()
    mcap_sha = sha(bag / 'run_0.mcap')
    rep = reindex(str(bag))
    assert rep.action == 'metadata.yaml written' and rep.original is None
    assert sha(bag / 'run_0.mcap') == mcap_sha
    assert (bag / 'metadata.yaml').read_text() == text   # byte-identical to BagWriter's
    assert reindex(str(bag)).action == 'nothing to do'
    assert _files(bag) == ['metadata.yaml', 'run_0.mcap']


# ----------------------------------------------------------------- SIGKILL
_CHILD = textwrap.dedent('''
    import os, struct, sys, time
    from rclpy.serialization import serialize_message
    from smartbeam_ros.bag import BagWriter
    from smartbeam_ros.msgs import make_array
    out, progress, sent = sys.argv[1], os.open(sys.argv[2], os.O_RDWR | os.O_CREAT), open(sys.argv[3], 'wb')
    w = BagWriter(out, chunk_duration=0.1, metadata={'mode': 'simulation'})
    w.add_topic('/beam/modal_state', 'std_msgs/msg/Float64MultiArray')
    w.add_topic('/idle', 'std_msgs/msg/Float64MultiArray')
    msg = make_array([0.0, 0.0], [('x', 2, 2)])
    k, flushed = 0, 0
    while True:
        msg.data = [float(k), 2.0 * k]
        data = serialize_message(msg)
        sent.write(struct.pack('<I', len(data)) + data)   # the bytes handed to the writer
        sent.flush()
        w.write('/beam/modal_state', data, k * 1_000_000, k * 1_000_000 + 5)
        k += 1
        os.pwrite(progress, struct.pack('<Q', k), 0)
        if w.flushed_message_count != flushed:
            flushed = w.flushed_message_count
            print(flushed, flush=True)
        time.sleep(0.0002)
''')


def _sent(path):
    data, out, i = Path(path).read_bytes(), [], 0
    while i + 4 <= len(data):
        n = struct.unpack_from('<I', data, i)[0]
        if i + 4 + n > len(data):
            break
        out.append(data[i + 4:i + 4 + n])
        i += 4 + n
    return out


def test_sigkill_writer_then_reindex(tmp_path):
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    script = tmp_path / 'child.py'
    script.write_text(_CHILD)
    out, progress, sent = tmp_path / 'killed', tmp_path / 'progress', tmp_path / 'sent'
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(progress), str(sent)],
                            stdout=subprocess.PIPE, text=True)
    try:
        seen = [int(proc.stdout.readline()) for _ in range(4)]
        time.sleep(0.037)   # inside the next chunk, not at a boundary
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        proc.stdout.close()
    written = struct.unpack('<Q', progress.read_bytes()[:8])[0]
    payloads = _sent(sent)
    mcap = out / 'killed_0.mcap'
    original = mcap.read_bytes()
    # before reindex: rosbags refuses the directory, mcap's default reader fails (no footer)
    with pytest.raises(Exception):
        Reader(out).open()
    with pytest.raises(Exception):
        with open(mcap, 'rb') as f:
            list(make_reader(f).iter_messages())
    r, rows = read(out)
    n = len(rows)
    assert r.truncated and not r.damaged and seen[-1] <= n <= written and written - n <= 101
    rep = reindex(str(out))
    assert rep.action == 'rewritten' and rep.messages == n and rep.truncated
    assert rep.topics == {'/beam/modal_state': n, '/idle': 0}
    print(f'\nSIGKILL after {written} writes: {n} messages recovered\n' + str(rep))
    # every recovered message: the bytes that were written, in all three readers
    expected = [('/beam/modal_state', k * 1_000_000, payloads[k]) for k in range(n)]
    assert rows == expected
    assert_all_read(out, expected)
    with open(mcap, 'rb') as f:
        got = [(m.sequence, m.log_time, m.publish_time) for _, _, m in make_reader(f).iter_messages()]
    assert got == [(k + 1, k * 1_000_000, k * 1_000_000 + 5) for k in range(n)]
    # the original bytes are kept: as the prefix of the repaired file, or as .orig
    new = mcap.read_bytes()
    if rep.original:
        assert Path(rep.original).read_bytes() == original and rep.tail_cut
    else:
        assert new[:len(original)] == original and not rep.tail_cut
    # metadata.yaml exactly as BagWriter.close writes it for the same messages
    ref = tmp_path / 'ref' / 'killed'
    w = BagWriter(str(ref), chunk_duration=0.1, metadata={'mode': 'simulation'})
    w.add_topic('/beam/modal_state', FLOAT_ARRAY)
    w.add_topic('/idle', FLOAT_ARRAY)
    for k in range(n):
        w.write('/beam/modal_state', payloads[k], k * 1_000_000, k * 1_000_000 + 5)
    w.close()
    assert (out / 'metadata.yaml').read_text() == (ref / 'metadata.yaml').read_text()
    assert reindex(str(out)).action == 'nothing to do'
    assert BagReader(str(out)).message_counts == {'/beam/modal_state': n, '/idle': 0}


# ----------------------------------------------------------------- corrupt chunks
@pytest.mark.parametrize('closed', [True, False], ids=['summary', 'no-summary'])
@pytest.mark.parametrize('which', [0, 3, 7])
def test_16_bytes_inside_chunk_i(tmp_path, msgs, closed, which):
    bag = tmp_path / 'bag'
    mcap = write(bag, msgs, close=closed)
    chunks = chunk_messages(mcap)
    assert len(chunks) == 8
    off, length, lost = chunks[which]
    corrupt(mcap, off + length // 2, seed=which)   # middle of the chunk: message records
    damaged = mcap.read_bytes()
    expected = [row for i, (_, _, rows) in enumerate(chunks) if i != which for row in rows]
    r, rows = read(bag)
    assert rows == expected   # every other chunk, in order, the bytes written
    assert r.damaged and r.truncated == (not closed)
    skips = [w for w in r.warnings if 'skipped' in w]
    assert len(skips) == 1 and '\n' not in skips[0]
    assert f'bytes {off}-{off + length} ' in skips[0]
    assert f'{len(lost)} messages lost' in skips[0] and 'CRC' in skips[0]
    assert len(r.skipped) == 1 and r.skipped[0].messages == len(lost)
    rv = BagReader(str(bag), verify=True)   # checked on opening: the counts are exact
    assert sum(rv.message_counts.values()) == len(expected) and rv.damaged
    rep = reindex(str(bag))
    print(f'\nchunk {which} ({"summary" if closed else "no summary"}): {rep.messages} of 1200 '
          f'recovered; {rep.skipped[0].line()}')
    assert rep.action == 'rewritten' and rep.messages == len(expected) == 1200 - len(lost)
    assert [(s.start, s.end, s.messages) for s in rep.skipped] == [(off, off + length, len(lost))]
    assert Path(rep.original).read_bytes() == damaged   # the damaged bytes are kept
    assert_all_read(bag, expected)
    if which == 0 and not closed:   # the definitions were only in the damaged chunk
        assert any('salvaged' in n and 'matches the installed definition' in n for n in rep.notes)
    r2 = BagReader(str(bag))
    assert r2.warnings == [] and r2.metadata == CONFIG and not r2.damaged


@pytest.mark.parametrize('closed', [True, False], ids=['summary', 'no-summary'])
def test_damaged_chunk_header_over_intact_data_is_read(tmp_path, msgs, closed):
    """The opcode, length and time fields are outside the chunk CRC: with the length from the
    chunk index (or from the chunk's own data length field) the CRC still vouches for the data."""
    bag = tmp_path / 'bag'
    mcap = write(bag, msgs, close=closed)
    chunks = chunk_messages(mcap)
    off, length, _ = chunks[2]
    corrupt(mcap, off, seed=5)   # opcode, length, most of message_start_time
    expected = [row for _, _, rows in chunks for row in rows]
    r, rows = read(bag)
    assert rows == expected and r.skipped == []
    if not closed:
        assert any(f'Chunk record at byte {off} has a damaged header' in w for w in r.warnings)
    rep = reindex(str(bag))
    assert rep.skipped == [] and rep.messages == 1200
    assert_all_read(bag, expected)
    info = inspect_bag_info(str(bag / 'metadata.yaml'))[0]
    assert info['starting_time']['nanoseconds_since_epoch'] == 0   # times from the messages


@pytest.mark.parametrize('closed', [True, False], ids=['summary', 'no-summary'])
def test_destroyed_chunk_header_resyncs(tmp_path, msgs, closed):
    bag = tmp_path / 'bag'
    mcap = write(bag, msgs, close=closed)
    chunks = chunk_messages(mcap)
    off, length, lost = chunks[2]
    corrupt(mcap, off + 1, n=56, seed=5)   # every fixed field, the CRC and the data length
    expected = [row for i, (_, _, rows) in enumerate(chunks) if i != 2 for row in rows]
    r, rows = read(bag)
    assert rows == expected
    assert len(r.skipped) == 1 and r.skipped[0].start == off
    if closed:   # the summary's chunk index says exactly where it ends and what it held
        assert r.skipped[0].end == off + length and r.skipped[0].messages == len(lost)
    else:        # found by searching forward: the next chunk; messages estimated from the size
        assert r.skipped[0].end == chunks[3][0]
        assert abs(r.skipped[0].messages - len(lost)) <= len(lost) * 0.2
    reindex(str(bag))
    assert_all_read(bag, expected)


@pytest.mark.parametrize('closed', [True, False], ids=['summary', 'no-summary'])
def test_damaged_run_config_record(tmp_path, msgs, closed):
    bag = tmp_path / 'bag'
    mcap = write(bag, msgs[:300], close=closed)
    rec = next(x for x in layout(mcap) if x[1] == 0x0C)  # smartbeam_run, right after the header
    corrupt(mcap, rec[0] + 9 + 4, n=4, seed=1)              # its name length
    r, rows = read(bag)
    assert len(rows) == 300 and r.damaged
    assert r.metadata == (CONFIG if closed else {})   # closed: from metadata.yaml custom_data
    skips = [w for w in r.warnings if 'skipped' in w]
    assert len(skips) == 1 and 'Metadata record' in skips[0] and 'no messages lost' in skips[0]
    rep = reindex(str(bag))
    assert rep.messages == 300
    assert_all_read(bag, rows_of(msgs[:300]))
    if closed:   # the run config is in the MCAP file again
        assert any('smartbeam_run record (lost) written again' in n for n in rep.notes)
        from mcap.reader import make_reader
        with open(mcap, 'rb') as f:
            names = [m.name for m in make_reader(f).iter_metadata()]
        assert names == ['smartbeam_run', 'rosbag2']


# ----------------------------------------------------------------- cut files
def test_cut_anywhere_reads_complete_chunks_and_reindexes(tmp_path, msgs):
    src = tmp_path / 'full'
    mcap = write(src, msgs)
    data = mcap.read_bytes()
    chunks = chunk_messages(mcap)
    ends = [(off + length, sum(len(c[2]) for c in chunks[:i + 1]))
            for i, (off, length, _) in enumerate(chunks)]
    cuts = sorted({e for e, _ in ends} | {e - 1 for e, _ in ends} | {e + 20 for e, _ in ends}
                  | set(range(9, len(data), 4999)) | {len(data) - 1})
    for cut in cuts:
        path = tmp_path / f'cut{cut}.mcap'
        path.write_bytes(data[:cut])
        want = max([n for e, n in ends if e <= cut], default=0)
        r = BagReader(str(path))
        assert sum(r.message_counts.values()) == want, cut
        assert not r.damaged, cut   # a cut is truncation, not damage
        path.unlink()
    for cut in (ends[2][0] + 100, ends[5][0], len(data) - 30):
        bag = tmp_path / f'bag{cut}'
        bag.mkdir()
        (bag / f'bag{cut}_0.mcap').write_bytes(data[:cut])
        want = max(n for e, n in ends if e <= cut)
        rep = reindex(str(bag))
        assert rep.messages == want
        assert_all_read(bag, [row for _, _, rows in chunks for row in rows][:want])


# ----------------------------------------------------------------- metadata.yaml
@pytest.mark.parametrize('garbage', [
    os.urandom(300),
    b'rosbag2_bagfile_information: [unclosed\n',
    b'- just\n- a list\n',
    b'rosbag2_bagfile_information: {version: 9, storage_identifier: mcap}\n',
    b'\x00\x01\x02binary\xff\xfe',
    b'rosbag2_bagfile_information: {version: 9, storage_identifier: mcap, '
    b'relative_file_paths: [run_0.mcap], custom_data: 5}\n',
], ids=['random', 'not-yaml', 'list', 'no-files', 'nul', 'custom-data'])
def test_unreadable_metadata_yaml_is_a_warning(tmp_path, good, msgs, garbage):
    bag = copy(good, tmp_path / 'bag')
    text = (bag / 'metadata.yaml').read_text()
    (bag / 'metadata.yaml').write_bytes(garbage)
    r, rows = read(bag)
    assert sorted(rows) == sorted(rows_of(msgs))
    assert len(r.warnings) == 1 and 'metadata.yaml' in r.warnings[0]
    assert 'reading the .mcap file(s) of the directory directly' in one_line(r.warnings[0])
    assert r.metadata == CONFIG and not r.damaged and not r.truncated
    rep = reindex(str(bag))
    assert rep.action == 'metadata.yaml written'
    assert (bag / 'metadata.yaml.orig').read_bytes() == garbage
    assert (bag / 'metadata.yaml').read_text() == text
    assert_all_read(bag, rows_of(msgs))


def test_unreadable_metadata_yaml_and_no_mcap_is_one_error(tmp_path):
    bag = tmp_path / 'empty'
    bag.mkdir()
    (bag / 'metadata.yaml').write_bytes(b'rosbag2_bagfile_information: [unclosed\n')
    with pytest.raises(BagError) as info:
        BagReader(str(bag))
    text = one_line(info.value)
    assert 'not valid YAML' in text and 'no .mcap file' in text


def test_metadata_yaml_listing_a_missing_file(tmp_path, good):
    bag = copy(good, tmp_path / 'renamed')
    (bag / 'run_0.mcap').rename(bag / 'renamed_0.mcap')   # metadata.yaml still lists run_0.mcap
    r = BagReader(str(bag))
    assert sum(r.message_counts.values()) == 1200
    assert any('run_0.mcap listed in metadata.yaml is missing' in w for w in r.warnings)


# ----------------------------------------------------------------- writer failures
def failing_write(monkeypatch, err, after, half=False):
    """The guarded file's os.write: fine `after` times, then (optionally half a write, then) err."""
    calls = {'n': 0}
    real = os.write

    def fake(fd, data):
        calls['n'] += 1
        if calls['n'] > after:
            if half and calls['n'] == after + 1 and len(data) > 1:
                return real(fd, bytes(data[:len(data) // 2]))
            raise OSError(err, os.strerror(err))
        return real(fd, data)
    monkeypatch.setattr(bag_files, '_os_write', fake)


def new_writer(bag):
    w = BagWriter(str(bag), metadata=CONFIG, chunk_duration=0.05, flush_interval=1e6)
    for topic, type_name in TOPICS:
        w.add_topic(topic, type_name)
    return w


@pytest.mark.parametrize('err', [errno.ENOSPC, errno.EIO, errno.EROFS])
def test_writer_io_error_is_one_line_and_aborts(tmp_path, monkeypatch, msgs, err):
    bag = tmp_path / 'bag'
    w = new_writer(bag)
    failing_write(monkeypatch, err, after=6, half=True)   # a chunk and its indexes = 2 writes
    with pytest.raises(BagError) as info:
        with w:
            for topic, data, log, pub in msgs:
                w.write(topic, data, log, pub)
    text = one_line(info.value)
    assert text.startswith(str(bag / 'bag_0.mcap')) and os.strerror(err) in text
    assert errno.errorcode[err] in text and 'reindex' in text and w.closed and w.failed
    with pytest.raises(BagError, match='earlier error'):
        w.write('/raw', b'x', 10**12)
    w.close()   # quiet: the failure was raised once (a recorder closes in a finally)
    monkeypatch.undo()
    assert _files(bag) == ['bag_0.mcap']   # never looks complete
    n = w.flushed_message_count
    assert n > 0 and w.chunk_count == 3
    rep = scan_file(str(bag / 'bag_0.mcap'))
    assert not rep.tail_cut and rep.messages == n   # the half-written chunk was cut back
    r, rows = read(bag)
    assert r.truncated and not r.damaged and rows == rows_of(msgs[:n])
    reindex(str(bag))
    assert_all_read(bag, rows)


def test_full_disk_while_writing_the_summary(tmp_path, monkeypatch, msgs):
    bag = tmp_path / 'bag'
    w = new_writer(bag)
    for topic, data, log, pub in msgs:
        w.write(topic, data, log, pub)
    real = os.write

    def fake(fd, data):
        if bytes(data[:1]) == b'\x0f':   # the DataEnd record: the last chunk is already written
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, data)
    monkeypatch.setattr(bag_files, '_os_write', fake)
    with pytest.raises(BagError) as info:
        w.close()
    monkeypatch.undo()
    text = one_line(info.value)
    assert 'writing the summary at close failed: No space left on device' in text
    assert 'the 1200 messages in 8 chunks' in text and w.flushed_message_count == 1200
    assert _files(bag) == ['bag_0.mcap']
    r, rows = read(bag)
    assert r.truncated and len(rows) == 1200
    rep = reindex(str(bag))
    assert rep.messages == 1200 and rep.original is None   # the repair only appended
    assert_all_read(bag, rows_of(msgs))


def test_metadata_yaml_write_failure_at_close(tmp_path, monkeypatch, msgs):
    bag = tmp_path / 'bag'
    w = new_writer(bag)
    for topic, data, log, pub in msgs:
        w.write(topic, data, log, pub)

    def full(path, text, fsync=True):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(writer_mod, 'atomic_write', full)
    with pytest.raises(BagError) as info:
        w.close()
    monkeypatch.undo()
    assert 'metadata.yaml: cannot write (No space left on device' in one_line(info.value)
    assert _files(bag) == ['bag_0.mcap']
    rep = reindex(str(bag))
    assert rep.action == 'metadata.yaml written'
    ref = tmp_path / 'ref' / 'bag'
    write(ref, msgs)
    assert (bag / 'metadata.yaml').read_text() == (ref / 'metadata.yaml').read_text()


def test_header_write_failure_leaves_no_file(tmp_path, monkeypatch):
    failing_write(monkeypatch, errno.EIO, after=0)
    with pytest.raises(BagError) as info:
        BagWriter(str(tmp_path / 'bag'), metadata=CONFIG)
    monkeypatch.undo()
    assert 'cannot write the MCAP header (Input/output error [EIO])' in one_line(info.value)
    assert _files(tmp_path / 'bag') == []


# ----------------------------------------------------------------- reindex failing midway
@pytest.mark.parametrize('stage', ['write', 'verify', 'link', 'replace', 'metadata'])
def test_reindex_failing_midway_destroys_nothing(tmp_path, monkeypatch, msgs, stage):
    bag = tmp_path / 'bag'
    mcap = write(bag, msgs, close=False)
    chunks = chunk_messages(mcap)
    corrupt(mcap, chunks[4][0] + chunks[4][1] // 2)
    original = mcap.read_bytes()
    expected = [row for i, (_, _, rows) in enumerate(chunks) if i != 4 for row in rows]
    calls = {'n': 0}

    def fault(where):
        if where == stage == 'write':
            calls['n'] += 1
            if calls['n'] == 12:   # midway through writing the repaired file
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        elif where == stage == 'verify':
            corrupt(str(mcap) + '.reindex.tmp', 2000, seed=9)   # the new file goes bad on disk
        elif where == stage:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
    monkeypatch.setattr(reindex_mod, '_fault', fault)
    with pytest.raises(ReindexError) as info:
        reindex(str(bag))
    print(f'\n{stage}: {one_line(info.value)}')
    monkeypatch.undo()
    assert not Path(str(mcap) + '.reindex.tmp').exists()
    kept = Path(str(mcap) + '.orig')
    if stage == 'metadata':   # the repaired file is in place, the original beside it
        assert kept.read_bytes() == original and not (bag / 'metadata.yaml').exists()
        assert 'the MCAP file is repaired' in str(info.value)
    else:
        assert mcap.read_bytes() == original and not kept.exists()
        assert 'unchanged' in str(info.value) or 'nothing was changed' in str(info.value)
    assert not [p for p in os.listdir(bag) if '.tmp' in p]
    rep = reindex(str(bag))
    assert rep.action == ('metadata.yaml written' if stage == 'metadata' else 'rewritten')
    assert Path(str(mcap) + '.orig').read_bytes() == original
    assert_all_read(bag, expected)


def test_reindex_interrupted_between_link_and_replace_reruns(tmp_path, msgs):
    """A crash (not an exception) after the hard link: the .orig is a second name of the
    unchanged original and a stale tmp file exists; a rerun removes both and repairs."""
    bag = tmp_path / 'bag'
    mcap = write(bag, msgs, close=False)
    corrupt(mcap, chunk_messages(mcap)[1][0] + 3000)
    original = mcap.read_bytes()
    os.link(mcap, str(mcap) + '.orig')
    Path(str(mcap) + '.reindex.tmp').write_bytes(b'half a file')
    rep = reindex(str(bag))
    assert rep.action == 'rewritten'
    assert any('interrupted reindex' in n for n in rep.notes)
    assert Path(str(mcap) + '.orig').read_bytes() == original
    assert not Path(str(mcap) + '.reindex.tmp').exists()


def test_reindex_refuses_to_overwrite_an_earlier_orig(tmp_path, msgs):
    bag = tmp_path / 'bag'
    mcap = write(bag, msgs[:300], close=False)
    Path(str(mcap) + '.orig').write_bytes(b'earlier')
    before = sha(mcap)
    with pytest.raises(ReindexError, match='exists from an earlier reindex'):
        reindex(str(bag))
    assert Path(str(mcap) + '.orig').read_bytes() == b'earlier' and sha(mcap) == before


def test_reindex_refuses_a_bag_being_written(tmp_path, msgs):
    bag = tmp_path / 'bag'
    w = new_writer(bag)
    for topic, data, log, pub in msgs[:300]:
        w.write(topic, data, log, pub)
    w.flush()
    with pytest.raises(ReindexError, match='is being written'):
        reindex(str(bag))
    w.close()
    assert reindex(str(bag)).action == 'nothing to do'


# ----------------------------------------------------------------- the command
def test_cli_process_exit_code_and_one_line(tmp_path):
    """The installed command as a process: exit status and stderr (no traceback)."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'reindex', str(tmp_path / 'nope')],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 2 and p.stdout == ''
    assert p.stderr == f'smartbeam reindex: error: {tmp_path / "nope"}: no such file or directory\n'


def test_cli_reindex_exit_codes_and_one_line_errors(tmp_path, msgs, good, capsys):
    from smartbeam_ros.cli import main

    def smartbeam(*argv):
        code = main(list(argv))
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(argv, code, out, err)

    bag = tmp_path / 'bag'
    mcap = write(bag, msgs, close=False)
    chunks = chunk_messages(mcap)
    corrupt(mcap, chunks[5][0] + chunks[5][1] // 2)
    # repaired: 0, a plain summary of chunks, topics, the skipped range and the tail
    p = smartbeam('reindex', str(bag))
    assert p.returncode == 0 and p.stderr == '', p.stderr
    lines = p.stdout.splitlines()
    assert lines[0] == (f'{bag}: rewritten: {1200 - len(chunks[5][2])} messages in 7 chunks '
                        f'(/beam/modal_state 350, /raw 350, /clock 350)')
    assert any(f'bytes {chunks[5][0]}-{chunks[5][0] + chunks[5][1]} ' in ln
               and '150 messages lost' in ln for ln in lines)
    assert any('tail not cut' in ln for ln in lines)
    # nothing to do: 0, --json has the same report
    p = smartbeam('reindex', str(bag), '--json')
    doc = json.loads(p.stdout)
    assert p.returncode == 0 and doc['action'] == 'nothing to do' and doc['messages'] == 1050
    assert doc['topics'] == {'/beam/modal_state': 350, '/raw': 350, '/clock': 350}
    # bad input: 2, one line
    (tmp_path / 'notabag').mkdir()
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'junk_0.mcap').write_bytes(b'not an mcap file')
    for path, why in ((tmp_path / 'missing', 'no such file or directory'),
                      (tmp_path / 'notabag', 'not a bag'),
                      (tmp_path / 'junk', 'not an MCAP file'),
                      (good / 'run_0.mcap', 'not a bag directory')):
        p = smartbeam('reindex', str(path))
        assert p.returncode == 2 and p.stdout == '', (path, p.stderr)
        assert len(p.stderr.splitlines()) == 1 and why in p.stderr and 'Traceback' not in p.stderr
        assert p.stderr.startswith('smartbeam reindex: error: ')
    # could not repair: 1, one line, nothing changed
    lost = tmp_path / 'lost'
    mcap = write(lost, msgs[:300], close=False)   # two chunks; the first (the definitions) destroyed
    data = bytearray(mcap.read_bytes())
    off, length, _ = chunk_messages(mcap)[0]
    data[off:off + length] = random.Random(3).randbytes(length)
    mcap.write_bytes(bytes(data))
    p = smartbeam('reindex', str(lost), '--json')
    assert p.returncode == 1 and len(p.stderr.splitlines()) == 1, p.stderr
    assert 'nothing recoverable' in p.stderr and 'Channel records' in p.stderr
    assert json.loads(p.stdout)['exit_code'] == 1
    assert mcap.read_bytes() == bytes(data) and _files(lost) == ['lost_0.mcap']
    refused = tmp_path / 'refused'
    mcap = write(refused, msgs[:300], close=False)
    Path(str(mcap) + '.orig').write_bytes(b'earlier')
    p = smartbeam('reindex', str(refused))
    assert p.returncode == 1 and 'move it away first' in p.stderr and len(p.stderr.splitlines()) == 1


# ----------------------------------------------------------------- ENOSPC on a real tmpfs
_ENOSPC_SCRIPT = textwrap.dedent('''
    import hashlib, json, os, subprocess, sys
    from smartbeam_ros.bag import BagError, BagReader, BagWriter
    from smartbeam_ros.bag.reindex import ReindexError, reindex
    from smartbeam_ros.msgs import make_array
    from rclpy.serialization import serialize_message
    mnt = sys.argv[1]
    out = {}
    def payload(k):
        return serialize_message(make_array([float(k)] * 8, [('q', 8, 8)]))
    bag = os.path.join(mnt, 'bag')
    w = BagWriter(bag, chunk_size=16384, metadata={'mode': 'simulation'})
    w.add_topic('/x', 'std_msgs/msg/Float64MultiArray')
    k, sent = 0, []   # the bytes written (CDR padding bytes are not deterministic)
    try:
        with w:
            while True:
                sent.append(payload(k))
                w.write('/x', sent[-1], k * 1000)
                k += 1
    except BagError as exc:
        out['error'] = str(exc)
    out['written'], out['flushed'], out['chunks'] = k, w.flushed_message_count, w.chunk_count
    try:
        w.write('/x', payload(0), 0)
    except BagError as exc:
        out['later'] = str(exc)
    out['files'] = sorted(e for e in os.listdir(bag) if e != '.smartbeam-output')
    mcap = os.path.join(bag, 'bag_0.mcap')
    crashed = open(mcap, 'rb').read()
    sha = hashlib.sha256(crashed).hexdigest()
    out['df'] = subprocess.run(['df', '-k', mnt], capture_output=True, text=True).stdout.splitlines()[-1]
    r = BagReader(bag)
    rows = [(t, log, data) for t, data, log, _ in r.messages()]
    out['read'], out['truncated'], out['damaged'] = len(rows), r.truncated, r.damaged
    out['values_ok'] = rows == [('/x', j * 1000, sent[j]) for j in range(len(rows))]
    # reindex on the full disk: fails in one line, changes nothing
    try:
        reindex(bag)
    except ReindexError as exc:
        out['reindex_full'] = str(exc)
    out['unchanged'] = hashlib.sha256(open(mcap, 'rb').read()).hexdigest() == sha
    out['files_after_fail'] = sorted(e for e in os.listdir(bag) if e != '.smartbeam-output')
    # space freed (remount bigger): reindex, then the readers nobody here wrote
    subprocess.run(['mount', '-o', 'remount,size=4m', mnt], check=True)
    rep = reindex(bag)
    out['reindex'] = rep.lines()
    out['files_after'] = sorted(e for e in os.listdir(bag) if e != '.smartbeam-output')
    from rosbags.rosbag2 import Reader
    with Reader(bag) as rr:
        out['rosbags_ok'] = [(c.topic, t, bytes(d)) for c, t, d in rr.messages()] == rows
    from mcap.reader import make_reader
    with open(mcap, 'rb') as f:
        out['mcap_ok'] = [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()] == rows
    # a read-only file system: EROFS, one line, nothing changed
    ro = os.path.join(mnt, 'ro')
    os.makedirs(ro)
    with open(os.path.join(ro, 'ro_0.mcap'), 'wb') as f:
        f.write(crashed)
    subprocess.run(['mount', '-o', 'remount,ro', mnt], check=True)
    try:
        reindex(ro)
    except ReindexError as exc:
        out['reindex_ro'] = str(exc)
    try:
        BagWriter(os.path.join(mnt, 'new'))
    except BagError as exc:
        out['writer_ro'] = str(exc)
    print(json.dumps(out))
''')


def test_enospc_on_a_small_tmpfs(tmp_path):
    if shutil.which('unshare') is None:
        pytest.skip('unshare(1) is not installed')
    mnt = tmp_path / 'mnt'
    mnt.mkdir()
    mount = ['unshare', '-m', '--propagation', 'private', 'sh', '-c',
             f'mount -t tmpfs -o size=256k tmpfs "{mnt}" && ']
    probe = subprocess.run(mount[:-1] + [mount[-1] + f'umount "{mnt}"'], capture_output=True,
                           text=True, timeout=60)
    if probe.returncode != 0:   # no private mount namespace here (not root, no CAP_SYS_ADMIN)
        pytest.skip(f'unshare -m / mount tmpfs not permitted: {probe.stderr.strip()}')
    script = tmp_path / 'enospc.py'
    script.write_text(_ENOSPC_SCRIPT)
    proc = subprocess.run(mount[:-1] + [mount[-1] + f'exec "{sys.executable}" "{script}" "{mnt}"'],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    print('\n' + json.dumps(out, indent=1))
    err = out['error']
    assert '\n' not in err and err.startswith(f'{mnt}/bag/bag_0.mcap: writing ')
    assert 'No space left on device [ENOSPC]' in err
    assert f'the {out["flushed"]} messages in {out["chunks"]} chunks' in err
    assert 'earlier error' in out['later']
    assert out['files'] == ['bag_0.mcap']   # no metadata.yaml: reads as truncated
    assert out['read'] == out['flushed'] > 1000 and out['truncated'] and not out['damaged']
    assert out['values_ok']
    assert 'No space left on device' in out['reindex_full'] and '\n' not in out['reindex_full']
    assert out['unchanged'] and out['files_after_fail'] == ['bag_0.mcap']
    assert out['files_after'] == ['bag_0.mcap', 'metadata.yaml']   # original = prefix: no .orig
    assert out['rosbags_ok'] and out['mcap_ok']
    assert 'Read-only file system' in out['reindex_ro'] and 'nothing was changed' in out['reindex_ro']
    assert 'Read-only file system' in out['writer_ro']
    # nothing leaked out of the private mount namespace
    assert str(mnt) not in Path('/proc/self/mounts').read_text()


# ----------------------------------------------------------------- random damage anywhere
def test_random_damage_fuzz():
    """bag_fuzz.py's properties on 40 random cases (python test/bag_fuzz.py N SEED for more)."""
    sys.path.insert(0, str(HERE))
    try:
        import bag_fuzz
    finally:
        sys.path.remove(str(HERE))
    assert bag_fuzz.main(40, 7) == 0

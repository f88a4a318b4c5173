"""The live view: live_node (and `smartbeam run --live`) against a Foxglove WebSocket client.

A WebSocket client (the websockets package, not the server's library) connects
with the foxglove.sdk.v1 subprotocol, receives the server's advertisement of
the /beam/* channels, subscribes and decodes the CDR payloads with
rclpy.serialization; values, rates, the derived deflection (against the
closed-form modal sum) and the read-only server are checked. The server binds
127.0.0.1 on a free port (port 0, the bound port read from the node's line);
every process a test starts is stopped by its pid, also when the test fails.
"""
from __future__ import annotations

import asyncio
import json
import math
import os
import re
import signal
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time

import pytest
import websockets

from smartbeam_ros import topics
from smartbeam_ros.locations import find_executable
from smartbeam_ros.nodes import live_node

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, HERE)
import live_publisher  # noqa: E402

SDK = 'foxglove.sdk.v1'
OLD = 'foxglove.websocket.v1'
SERVED = list(topics.RECORDED_TOPICS) + [topics.LIVE_DEFLECTION]
L, RHOA = 0.3, 8030.0 * 0.03 * 0.5e-3


def phi(i: int, x: float) -> float:
    """Mass-normalised simply supported shape (the paper beam), closed form."""
    return math.sqrt(2 / (RHOA * L)) * math.sin(i * math.pi * x / L)


class Proc:
    """A child process with stdout and stderr collected by threads."""

    def __init__(self, args, env=None):
        self.popen = subprocess.Popen(args, env=env or dict(os.environ, PYTHONUNBUFFERED='1'),
                                      cwd=REPO, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True)
        self.pid = self.popen.pid
        self.err: list[str] = []
        self.out: list[str] = []
        self._threads = [threading.Thread(target=self._read, args=(self.popen.stderr, self.err), daemon=True),
                         threading.Thread(target=self._read, args=(self.popen.stdout, self.out), daemon=True)]
        for t in self._threads:
            t.start()

    @staticmethod
    def _read(stream, into):
        for line in stream:
            into.append(line)

    def wait_for_line(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        rx = re.compile(pattern)
        while time.monotonic() < deadline:
            for line in list(self.err) + list(self.out):
                m = rx.search(line)
                if m:
                    return m
            if self.popen.poll() is not None:
                time.sleep(0.2)   # the reader threads catch up
                for line in list(self.err) + list(self.out):
                    m = rx.search(line)
                    if m:
                        return m
                break
            time.sleep(0.05)
        raise AssertionError(f'pid {self.pid}: no line matching {pattern!r} within {timeout} s; '
                             f'rc={self.popen.poll()}; stderr: {"".join(self.err)[-2000:]}')

    def stop(self, sig=signal.SIGINT, timeout: float = 15.0):
        """Signal by pid; wait; SIGKILL if it hangs. Returns (rc, seconds to exit)."""
        if self.popen.poll() is not None:
            return self.popen.returncode, 0.0
        t0 = time.monotonic()
        os.kill(self.pid, sig)
        try:
            rc = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            os.kill(self.pid, signal.SIGKILL)
            self.popen.wait(5)
            return 'hung', time.monotonic() - t0
        for t in self._threads:
            t.join(2)
        return rc, time.monotonic() - t0


@pytest.fixture
def procs(ros_domain):
    started: list[Proc] = []
    yield started
    for p in reversed(started):
        p.stop(signal.SIGINT)


def start_live(procs, *params: str) -> tuple[Proc, int]:
    args = [find_executable('live_node'), '--ros-args', '-p', 'port:=0', '-p', 'host:=127.0.0.1']
    for p in params:
        args += ['-p', p]
    proc = Proc(args)
    procs.append(proc)
    m = proc.wait_for_line(r'^live ws://127\.0\.0\.1:(\d+)$', 60.0)
    return proc, int(m.group(1))


def start_publisher(procs, rate: float = 1000.0) -> Proc:
    proc = Proc([sys.executable, os.path.join(HERE, 'live_publisher.py'), str(rate)])
    procs.append(proc)
    return proc


# ------------------------------------------------------------------ client
async def recv_json(ws, timeout=15.0) -> dict:
    msg = await asyncio.wait_for(ws.recv(), timeout)
    assert isinstance(msg, str), f'expected a JSON text frame, got {msg[:40]!r}'
    return json.loads(msg)


async def handshake(ws, want) -> tuple[dict, dict]:
    info = await recv_json(ws)
    assert info['op'] == 'serverInfo'
    channels = {}
    deadline = time.monotonic() + 20.0
    while set(channels) < set(want):   # advertise may come in several messages
        adv = await recv_json(ws, max(0.1, deadline - time.monotonic()))
        if adv['op'] == 'advertise':
            for ch in adv['channels']:
                channels[ch['topic']] = ch
    return info, channels


def message_data(frame: bytes) -> tuple[int, int, bytes]:
    """Binary opcode 1: u8 opcode, u32 subscription id, u64 log time (ns), payload (little endian)."""
    assert len(frame) >= 13, frame
    op, sub_id, log_time = struct.unpack_from('<BIQ', frame, 0)
    assert op == 1, f'opcode {op}'
    return sub_id, log_time, frame[13:]


async def collect(port: int, seconds: float, wanted=None, want_channels=SERVED, until_closed=False):
    """Connect, subscribe to ``wanted`` (default every advertised channel), collect frames."""
    async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=[SDK], open_timeout=15,
                                  max_size=None) as ws:
        assert ws.subprotocol == SDK
        info, channels = await handshake(ws, want_channels)
        chosen = [channels[t] for t in (wanted or channels)]
        subs = {100 + i: ch for i, ch in enumerate(chosen)}
        await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': sid, 'channelId': ch['id']} for sid, ch in subs.items()]}))
        frames = {ch['topic']: [] for ch in chosen}
        texts = []
        t0 = time.monotonic()
        while (left := seconds - (time.monotonic() - t0)) > 0:
            try:
                msg = await asyncio.wait_for(ws.recv(), left)
            except asyncio.TimeoutError:
                break
            except websockets.exceptions.ConnectionClosed:
                if until_closed:
                    break
                raise
            if isinstance(msg, str):
                texts.append(json.loads(msg))
                continue
            sub_id, log_time, payload = message_data(msg)
            assert sub_id in subs, f'frame for unknown subscription {sub_id}'
            frames[subs[sub_id]['topic']].append((log_time, payload))
        return info, channels, frames, texts


def max_in_window(times_ns, window_ns=1_000_000_000) -> int:
    best, j = 0, 0
    for i, t in enumerate(times_ns):
        while t - times_ns[j] >= window_ns:
            j += 1
        best = max(best, i - j + 1)
    return best


# ------------------------------------------------------------------ tests
def test_rate_window_allows_at_most_rate_per_second():
    w = live_node.RateWindow(50.0)
    sent = []
    for t in range(0, 5_000_000_000, 1_000_000):   # offer 1 kHz for 5 s
        if w.allow(t):
            w.record(t)
            sent.append(t)
    assert max_in_window(sent) == 50 and len(sent) == 250
    slow = live_node.RateWindow(0.5)
    assert slow.allow(0)
    slow.record(0)
    assert not slow.allow(1_999_999_999) and slow.allow(2_000_000_000)


def test_advertisement_schemas_and_a_read_only_server(procs):
    from smartbeam_ros.bag.msgdefs import message_definition
    live, port = start_live(procs)

    async def run():
        results = {}
        for offer in ([OLD], [SDK, OLD], [OLD, SDK]):
            try:
                async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=offer,
                                              open_timeout=15) as ws:
                    results[str(offer)] = ws.subprotocol
            except websockets.exceptions.InvalidStatus as exc:
                results[str(offer)] = exc.response.status_code
        async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=[SDK]) as ws:
            info, channels = await handshake(ws, SERVED)
            replies = {}
            for op, msg in (
                    ('advertise', {'op': 'advertise', 'channels': [{
                        'id': 1, 'topic': topics.ACTUATOR, 'encoding': 'cdr',
                        'schemaName': topics.FLOAT_ARRAY}]}),
                    ('getParameters', {'op': 'getParameters', 'parameterNames': ['port'], 'id': 'p'}),
                    ('setParameters', {'op': 'setParameters', 'parameters': [
                        {'name': 'max_rate_hz', 'value': 1000.0}], 'id': 'q'}),
                    ('subscribeConnectionGraph', {'op': 'subscribeConnectionGraph'})):
                await ws.send(json.dumps(msg))
                replies[op] = await recv_json(ws)
            await ws.send(struct.pack('<BI', 1, 1) + b'\x00\x01\x00\x00')   # a client message
            replies['publish'] = await recv_json(ws)
        return results, info, channels, replies

    results, info, channels, replies = asyncio.run(run())
    # foxglove-sdk 0.30 speaks foxglove.sdk.v1 (the Foxglove app offers it and the old name)
    assert results == {str([OLD]): 400, str([SDK, OLD]): SDK, str([OLD, SDK]): SDK}
    assert info['capabilities'] == []
    assert set(channels) == set(SERVED)
    for topic, ch in channels.items():
        type_name = topics.FLOAT_ARRAY if topic == topics.LIVE_DEFLECTION else topics.TOPIC_TYPES[topic]
        assert (ch['encoding'], ch['schemaName'], ch['schemaEncoding']) == ('cdr', type_name, 'ros2msg')
        assert ch['schema'] == message_definition(type_name)   # as the bags store it
    assert json.loads(channels[topics.LIVE_DEFLECTION]['metadata']['x_m']) == [0.09, 0.15, 0.21]
    for op, reply in replies.items():
        assert reply['op'] == 'status' and reply['level'] == 2, (op, reply)   # 2 = error
    assert live.popen.poll() is None


@pytest.mark.parametrize('max_rate', [50.0, 10.0])
def test_live_values_rate_bound_and_deflection(procs, max_rate):
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray, String

    pub = start_publisher(procs, 1000.0)
    live, port = start_live(procs, f'max_rate_hz:={max_rate}')
    seconds = 5.0
    info, channels, frames, texts = asyncio.run(collect(port, seconds))
    assert not [t for t in texts if t.get('op') == 'status' and t.get('level', 0) >= 2], texts
    report = {}
    for i, topic in enumerate(live_publisher.DATA_TOPICS):
        got = frames[topic]
        # flowing (how many a loaded machine delivers is the benchmark's business, not a test's)
        assert len(got) >= 5, f'{topic}: only {len(got)} messages'
        ks, ages = [], []
        for log_time, payload in got:
            data = list(deserialize_message(payload, Float64MultiArray).data)
            k = int(data[0])
            assert data[1] == float(i)
            assert data[3:] == [live_publisher.value(k, i, j) for j in range(live_publisher.N_VALUES[topic])]
            ks.append(k)
            ages.append(log_time / 1e9 - data[2])
        assert ks == sorted(set(ks)), f'{topic}: repeated or out of order'
        log_times = [lt for lt, _ in got]
        # The bound is on the node's receive times of what it forwarded (the frames' log times);
        # +1: a receive precedes its forward by up to a millisecond at 1 kHz.
        assert max_in_window(log_times) <= max_rate + 1, topic
        gaps = [b - a for a, b in zip(ks, ks[1:])]
        # the newest sample is taken, the rest dropped: samples skipped, never bunched
        assert statistics.median(gaps) >= 0.5 * 1000 / max_rate, gaps[:20]
        report[topic] = dict(n=len(got), most_per_s=max_in_window(log_times), median_gap=statistics.median(gaps),
                             median_age_s=statistics.median(ages))
    # the derived deflection: w(x_j) = sum_i phi_i(x_j) q_i(k) in um, k from the modal state's tag
    defl = frames[topics.LIVE_DEFLECTION]
    assert len(defl) >= 5
    for _, payload in defl:
        msg = deserialize_message(payload, Float64MultiArray)
        assert msg.layout.dim[0].label == 'w_um x_m=0.09,0.15,0.21'
        k, run = topics.parse_sample_label(msg.layout.dim[-1].label)
        assert run == 'rlive'
        want = [1e6 * sum(phi(i + 1, x) * live_publisher.modal(k, i) for i in range(2))
                for x in (0.09, 0.15, 0.21)]
        assert list(msg.data) == pytest.approx(want, rel=1e-12, abs=1e-9)
    status = frames[topics.PLANT_STATUS]
    assert status, 'the latched plant status was not forwarded'
    assert json.loads(deserialize_message(status[0][1], String).data)['state'] == 'running'
    rc, secs = live.stop(signal.SIGINT)
    assert rc == 0 and secs < 10.0, (rc, secs, ''.join(live.err)[-1500:])
    summary = json.loads(live.wait_for_line(r'stopped; forwarded \(messages, most in one second\) (.*)$',
                                            5.0).group(1))
    for topic in list(live_publisher.DATA_TOPICS) + [topics.LIVE_DEFLECTION]:
        forwarded, most = summary[topic]
        assert forwarded >= len(frames[topic])
        assert most <= max_rate, f'{topic}: {most} forwarded within one second'   # the strict bound
    rc, _ = pub.stop(signal.SIGINT)
    stats = json.loads(pub.out[-1])
    print(json.dumps({'frames': report, 'node': summary, 'publisher': stats}, indent=1))
    assert rc == 0, stats   # its effect on the loop's timing: smartbeam bench (live_view)


def test_stop_with_a_client_connected(procs):
    start_publisher(procs, 1000.0)
    live, port = start_live(procs)

    async def run():
        async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=[SDK]) as ws:
            _, channels = await handshake(ws, SERVED)
            await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                {'id': 1, 'channelId': channels[topics.MODAL_STATE]['id']}]}))
            n = 0
            while n < 20:
                if isinstance(await asyncio.wait_for(ws.recv(), 15), bytes):
                    n += 1
            result = await asyncio.to_thread(live.stop, signal.SIGTERM, 15.0)
            closed = None
            try:
                while True:
                    await asyncio.wait_for(ws.recv(), 10)
            except websockets.exceptions.ConnectionClosed as exc:
                closed = exc.rcvd.code if exc.rcvd else 'no close frame'
            return result, closed

    (rc, secs), closed = asyncio.run(run())
    assert rc == 0, ''.join(live.err)[-2000:]
    assert secs < 10.0 and closed is not None


def busy_port():
    s = socket.socket()
    s.bind(('127.0.0.1', 0))
    s.listen()
    return s, s.getsockname()[1]


def test_a_busy_port_is_a_one_line_error(procs):
    s, port = busy_port()
    with s:
        proc = Proc([find_executable('live_node'), '--ros-args', '-p', f'port:={port}'])
        procs.append(proc)
        rc = proc.popen.wait(60)
        proc.stop()
    err = ''.join(proc.err)
    assert rc == 2 and 'Traceback' not in err
    line = next(ln for ln in err.splitlines() if 'error' in ln)
    assert f'cannot serve on 127.0.0.1:{port}' in line and 'Address already in use' in line


def test_points_off_the_beam_are_refused(procs):
    proc = Proc([find_executable('live_node'), '--ros-args', '-p', 'port:=0',
                 '-p', 'deflection.points:=[0.1, 0.4]'])
    procs.append(proc)
    assert proc.popen.wait(60) == 2
    assert "deflection.points = [0.1, 0.4] is invalid (0.4 m is off the beam); allowed: 0 .. 0.3 m" \
        in ''.join(proc.err)


def test_the_shipped_layout_plots_what_the_live_view_serves():
    with open(os.path.join(REPO, 'config', 'foxglove_layout.json'), encoding='utf-8') as f:
        layout = json.load(f)
    sizes = {topics.MODAL_STATE: 4, topics.SENSOR: 2, topics.ACTUATOR: 2, topics.DISTURBANCE: 1,
             topics.LIVE_DEFLECTION: 3}   # the paper beam: 2 modes, 2 pairs; 3 deflection points
    seen = set()
    for panel in layout['configById'].values():
        for path in panel['paths']:
            m = re.fullmatch(r'(/[\w/]+)\.data\[(\d+)\]', path['value'])
            assert m, path
            topic, index = m.group(1), int(m.group(2))
            assert topic in SERVED and index < sizes[topic], path
            seen.add(topic)
    assert seen == set(sizes)   # modal state, sensor, actuator (and h), deflection


# ------------------------------------------------------------------ smartbeam run --live
def test_smartbeam_run_live_serves_the_running_graph(tmp_path, ros_domain):
    """The real graph, lockstep, with the live view: a client sees the /beam/* channels while the
    run goes, decodes them, and the deflection it gets is the modal sum of the recorded state."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.recordings import load_run
    bag = tmp_path / 'run'
    proc = Proc([sys.executable, '-m', 'smartbeam_ros.cli', 'run', '--controller', 'pd', '--disturbance',
                 'sine', '--duration', '6', '--out', str(bag), '--live', '--live-port', '0',
                 '--live-rate', '20', '--domain-id', str(ros_domain)])
    try:
        port = int(proc.wait_for_line(r'live view on ws://127\.0\.0\.1:(\d+) ', 90.0).group(1))
        wanted = [topics.MODAL_STATE, topics.SENSOR, topics.ACTUATOR, topics.LIVE_DEFLECTION]
        info, channels, frames, _ = asyncio.run(collect(port, 120.0, wanted, until_closed=True))
        rc = proc.popen.wait(120)
    finally:
        proc.stop()
    assert rc == 0, ''.join(proc.err)[-3000:]
    assert info['capabilities'] == [] and set(SERVED) <= set(channels)
    run = load_run(str(bag), [])
    assert run.complete is True
    for topic in (topics.MODAL_STATE, topics.SENSOR, topics.ACTUATOR):
        got = frames[topic]
        assert len(got) >= 5, (topic, len(got))
        ks = []
        for _, payload in got:
            msg = deserialize_message(payload, Float64MultiArray)
            k, _ = topics.parse_sample_label(msg.layout.dim[-1].label)
            ks.append(k)
            if topic == topics.MODAL_STATE:
                assert list(msg.data[:2]) == pytest.approx(list(run.q[k]), rel=0, abs=0)
        assert ks == sorted(set(ks))
        # from the run's start: the plant's first sample waited for the live view's readers
        # (without that, under load, its readers matched seconds late: 3 frames of a 6 s run)
        assert ks[0] < len(run.q) // 4, (topic, ks[:3], len(run.q))
        assert max_in_window([lt for lt, _ in got]) <= 21
    defl = frames[topics.LIVE_DEFLECTION]
    assert len(defl) >= 5
    for _, payload in defl:
        msg = deserialize_message(payload, Float64MultiArray)
        k, _ = topics.parse_sample_label(msg.layout.dim[-1].label)
        want = [1e6 * sum(phi(i + 1, x) * run.q[k, i] for i in range(2)) for x in (0.09, 0.15, 0.21)]
        assert list(msg.data) == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_smartbeam_run_live_on_a_busy_port_is_refused_before_the_run(tmp_path, ros_domain):
    s, port = busy_port()
    with s:
        p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'run', '--controller', 'pd',
                            '--disturbance', 'impulse', '--duration', '1', '--out', str(tmp_path / 'b'),
                            '--live', '--live-port', str(port), '--domain-id', str(ros_domain)],
                           capture_output=True, text=True, timeout=180)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.strip().splitlines() if 'error' in ln]
    assert len(lines) == 1 and 'Traceback' not in p.stderr
    assert lines[0].startswith('smartbeam run: error: live_node: cannot serve on 127.0.0.1:')
    assert not (tmp_path / 'b').exists()


@pytest.mark.parametrize('args, words', [
    (['--live-port', '70000', '--live'], ['--live-port', '70000', 'allowed']),
    (['--live-rate', '0', '--live'], ['--live-rate', '0', 'allowed']),
    (['--live-port', '9000'], ['--live-port', 'without --live']),
    (['--live', '--attach'], ['--live is invalid with --attach', 'allowed', 'live_node']),
])
def test_run_live_options_bad_input(tmp_path, args, words):
    p = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'run', '--controller', 'pd',
                        '--disturbance', 'impulse', '--out', str(tmp_path / 'b'), *args],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    for w in words:
        assert w in p.stderr


def test_the_bench_client_counts_what_the_live_view_sends(procs):
    """smartbeam bench's LiveClient (the live view's cost is measured with it) subscribes to
    every channel and counts frames at the bounded rate."""
    from smartbeam_ros.bench import LiveClient, live_view_effect
    start_publisher(procs, 1000.0)
    served_from = time.monotonic()
    live, port = start_live(procs, 'max_rate_hz:=20.0')
    client = LiveClient()
    assert client.start(f'ws://127.0.0.1:{port}'), client.error
    time.sleep(4.0)
    live.stop(signal.SIGINT)
    served_s = time.monotonic() - served_from   # the live view sent nothing outside this
    stats = client.close()
    assert stats['subscribed'] and stats['channels'] == len(SERVED) and stats['error'] is None
    assert stats['closed_by_server'] is True
    flowing = [t for t in live_publisher.DATA_TOPICS] + [topics.MODAL_STATE, topics.LIVE_DEFLECTION]
    # Counted per channel: every flowing channel arrived, and never more than the rate bound
    # allows while the server ran (at most 20 in any second; no lower bound: a loaded machine
    # may deliver fewer).
    for t in flowing:
        assert 1 <= stats['frames_by_channel'][t] <= 20 * (math.ceil(served_s) + 1), (t, served_s, stats)
    assert stats['frames'] == sum(stats['frames_by_channel'].values())
    effect = live_view_effect([({'deadline_miss_fraction': 0.02}, {'deadline_miss_fraction': 0.0215,
                                                                    'live_client': stats})])
    assert effect['miss_increase_pp'] == pytest.approx(0.15) and effect['client_subscribed']
    # more pairs: the target is judged on their mean, each pair reported
    two = live_view_effect([({'deadline_miss_fraction': 0.02}, {'deadline_miss_fraction': 0.0215}),
                            ({'deadline_miss_fraction': 0.03}, {'deadline_miss_fraction': 0.0295})])
    assert [p['miss_increase_pp'] for p in two['pairs']] == [pytest.approx(0.15), pytest.approx(-0.05)]
    assert two['mean_miss_increase_pp'] == pytest.approx(0.05) and two['client_subscribed'] is False

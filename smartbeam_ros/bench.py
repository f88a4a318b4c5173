"""`smartbeam bench`: throughput and latency of the graph, measured in one run.

1. transport baseline: bare rclpy ping-pong between two processes
   (std_msgs/Float64MultiArray of 2 doubles, reliable) on the wait-set path
   the graph's nodes use (``nodes.common.FastSpinner``, key ``ping_pong``:
   what the ratios are taken to) and, beside it, on rclpy's executor
   (``ping_pong_executor``); round trips per second, p50/p99 round-trip time,
   of the fastest of PING_PONG_ROUNDS alternating rounds per path; and the wait-set
   ping-pong again with a third process taking both topics as the recorder takes
   its own (``ping_pong_recorded``, ``taker_main``): no lockstep with recording
   can be faster than that on this transport;
2. lockstep throughput of the full graph with recording (steps/s over the
   stepping loop, start-up excluded), and its ratio to the ping-pong rate; and
   the CPU each node's process uses per step (``cpu_us_per_step``: the run
   against a shorter one, ``cpu_per_step``), beside what the CPUs have in a step;
3. real-time mode at 1 kHz and 2 kHz: deadline-miss fraction and
   p50/p99/max sensor-to-actuator latency, from the plant's own counters,
   and the p99 against the ping-pong's p99; a run that is not complete
   counts for nothing;
4. the flood of the guarded-actuation issue: the 1 kHz run again while a
   foreign node sends bad and plausible messages at 2 kHz on each input
   topic (``flood_main``); the rise in deadline misses;
5. the live view's cost: the 1 kHz real-time run again with live_node and a
   Foxglove WebSocket client subscribed to every channel (the client runs in
   this process, as the app would on this machine), right after the run
   without it; the rise in deadline misses in percentage points. More pairs
   (``live_pairs``) alternate without/with, since runs on a shared machine
   differ by more than the effect.
6. (key ``batch``) the batched in-process engine of ``smartbeam sweep``:
   run-steps per second for PD and PSMC+AAC, serially and on a Dask
   LocalCluster of 2 workers, and the scalar loop's steps per second.
7. a graph that stays up: the start-up once, then the overhead of each run (every phase
   of the run protocol but the run and its analysis, docs/graph.md).
8. start-up: a cold ``smartbeam run`` (a new process, as a user types it) to its
   first sample; and the paper study (``smartbeam study``, as ``make study``
   runs it) end to end.

Ratios, not absolute numbers, are what compares across these shared machines;
``targets`` says which of the performance issue's targets this run met.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time

PING = '/smartbeam_bench/ping'
PONG = '/smartbeam_bench/pong'


def _qos():
    from .qos import replay_qos
    return replay_qos(10)  # reliable, keep-last 10: the default publisher profile


def echo_main(path: str = 'executor') -> int:
    """The echo side of the ping-pong (run as a separate process), on ``path``: 'executor'
    (rclpy.spin) or 'waitset' (nodes.common.FastSpinner, the nodes' own path)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Float64MultiArray
    rclpy.init()
    node = rclpy.create_node('smartbeam_bench_echo')
    pub = node.create_publisher(Float64MultiArray, PONG, _qos())
    sub = node.create_subscription(Float64MultiArray, PING, pub.publish, _qos())
    try:
        if path == 'waitset':
            from .nodes.common import FastSpinner
            with FastSpinner(node, [sub]) as spinner:
                while rclpy.ok():
                    spinner.spin_once(0.1)
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def taker_main() -> int:
    """A third process that takes both ping-pong topics, in batches every 2 ms as the recorder
    takes its topics, and does nothing else (it writes no bag): any recorder costs the loop at
    least this much. Prints how many messages it took of each topic when stopped."""
    import rclpy
    from std_msgs.msg import Float64MultiArray
    from .nodes.common import FastSpinner
    from .qos import data_qos
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    node = rclpy.create_node('smartbeam_bench_taker')
    taken = {PING: 0, PONG: 0}
    # the recorder's real-time profile (reliable, keep-last): deep enough for a batch
    qos = data_qos(1000)

    def taker(topic):
        def take(raw):
            taken[topic] += 1
        return take
    subs = [node.create_subscription(Float64MultiArray, t, taker(t), qos, raw=True)
            for t in (PING, PONG)]
    with FastSpinner(node, subs) as spinner:
        # The ping side starts only once both topics' publishers are matched here: before, the
        # pongs of a short run all went by (one test round took 488 pings and no pong).
        while not stop and rclpy.ok() and not all(s.get_publisher_count() for s in subs):
            spinner.spin_once(0.01)
        print('ready', flush=True)
        while not stop and rclpy.ok():
            spinner.spin_once(0.1)
            time.sleep(0.002)
    print(json.dumps(taken), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def ping_pong(n: int = 5000, env=None, path: str = 'waitset', taker: bool = False) -> dict:
    """Round trips between two processes, both on ``path`` ('waitset': the wait-set loop the
    graph's nodes use, nodes.common.FastSpinner; 'executor': rclpy's SingleThreadedExecutor
    through spin_once). With ``taker``, a third process takes both topics (taker_main): the
    most a loop of one round trip a step can do with its messages recorded."""
    import numpy as np
    import rclpy
    from std_msgs.msg import Float64MultiArray
    echo = subprocess.Popen([sys.executable, '-m', 'smartbeam_ros.bench', 'echo', path], env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    third = subprocess.Popen([sys.executable, '-m', 'smartbeam_ros.bench', 'taker'], env=env,
                             stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, start_new_session=True,
                             text=True) if taker else None
    readers = 2 if taker else 1
    spinner = node = None
    try:
        rclpy.init()
        node = rclpy.create_node('smartbeam_bench_ping')
        got = []
        pub = node.create_publisher(Float64MultiArray, PING, _qos())
        sub = node.create_subscription(Float64MultiArray, PONG,
                                       lambda m: got.append(time.perf_counter_ns()), _qos())
        if path == 'waitset':
            from .nodes.common import FastSpinner
            spinner = FastSpinner(node, [sub])
            spin_once = spinner.spin_once
        else:
            def spin_once(timeout):
                rclpy.spin_once(node, timeout_sec=timeout)
        deadline = time.monotonic() + 30
        while (pub.get_subscription_count() < readers or node.count_publishers(PONG) < 1
               or node.count_subscribers(PONG) < readers) and time.monotonic() < deadline:
            spin_once(0.05)
        if third is not None:
            import select
            ready = select.select([third.stdout], [], [], max(deadline - time.monotonic(), 0.1))[0]
            if not ready or third.stdout.readline().strip() != 'ready':
                raise RuntimeError(f'ping-pong ({path}, recorded): the third process did not match '
                                   'both topics within 30 s')
        msg = Float64MultiArray(data=[1.0, 2.0])
        rtt = np.zeros(n)
        # warm-up round trips are not counted
        for i in range(-200, n):
            start = time.perf_counter_ns()
            before = len(got)
            pub.publish(msg)
            # The counts above can be met by the endpoints of a round's processes just gone
            # (discovery forgets them late): until the echo answers, a ping lost to a pong
            # sent before it matched is sent again. The warm-up round trips are not counted.
            resend_ns = start + 200_000_000 if i == -200 else None
            while len(got) == before:
                spin_once(0.05 if resend_ns else 1.0)
                now = time.perf_counter_ns()
                if now - start > 5e9:
                    raise RuntimeError(f'ping-pong ({path}): echo did not answer within 5 s')
                if resend_ns and now > resend_ns:
                    pub.publish(msg)
                    resend_ns = now + 200_000_000
            if i == 0:
                t0 = start
            if i >= 0:
                rtt[i] = (got[-1] - start) / 1e3
        total = (time.perf_counter_ns() - t0) / 1e9
        row = {'path': path, 'round_trips': n, 'round_trips_per_s': n / total,
               'rtt_us_p50': float(np.percentile(rtt, 50)), 'rtt_us_p99': float(np.percentile(rtt, 99))}
        if third is not None:
            _end(third, 5)
            out = third.stdout.read().strip().splitlines()
            try:
                taken = json.loads(out[-1]) if out else {}
            except ValueError:
                taken = {}   # killed before it could say (its last line is 'ready')
            row['taken'] = taken
            if not (taken.get(PING) and taken.get(PONG)):
                raise RuntimeError(f'ping-pong ({path}, recorded): the third process took '
                                   f'{taken or "nothing"}: it was not in the loop')
        return row
    finally:
        if spinner is not None:
            spinner.destroy()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        _end(echo, 5)
        if third is not None and third.poll() is None:
            _end(third, 5)


PING_PONG_ROUNDS = 3


def fastest(rounds: list[dict]) -> dict:
    """The round with the most round trips per second, with every round's rate beside it
    (``rounds_per_s``): the baseline is what the transport can do, not its worst moment."""
    best = dict(max(rounds, key=lambda r: r['round_trips_per_s']))
    best['rounds_per_s'] = [r['round_trips_per_s'] for r in rounds]
    return best


def _end(proc, timeout: float) -> None:
    """A helper process of the bench ends: SIGTERM, then SIGKILL after ``timeout``."""
    proc.terminate()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


FLOODED_TOPICS = ('/beam/actuator_voltage', '/beam/disturbance', '/beam/sensor_voltage')


def flood_main(domain: int, seconds: float, rate_hz: float) -> int:
    """A foreign node ('rogue') sending, at ``rate_hz`` on each input topic of the loop, NaN,
    inf, empty, wrong-length and plausible but foreign messages (run as its own process)."""
    import math
    import rclpy
    from std_msgs.msg import Float64MultiArray
    from .msgs import make_array
    from .qos import data_qos
    rclpy.init(domain_id=domain)
    node = rclpy.create_node('rogue')
    pubs = [node.create_publisher(Float64MultiArray, t, data_qos(1000)) for t in FLOODED_TOPICS]
    junk = [Float64MultiArray(data=[math.nan, 1.0]), Float64MultiArray(data=[math.inf]),
            Float64MultiArray(data=[]), Float64MultiArray(data=[1.0, 2.0, 3.0]),
            make_array([77.0, -77.0], [('x', 2, 2), ('k=0 run=x', 1, 1)])]
    period, end, i = 1.0 / rate_hz, time.monotonic() + seconds, 0
    try:
        while time.monotonic() < end:
            for p in pubs:
                p.publish(junk[i % len(junk)])
            i += 1
            time.sleep(period)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def start_flood(domain: int, seconds: float, rate_hz: float = 2000.0, env=None):
    """The flooding node as a process of its own (Popen); the caller ends it."""
    return subprocess.Popen([sys.executable, '-m', 'smartbeam_ros.bench', 'flood', str(domain),
                             str(seconds), str(rate_hz)], env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


class LiveClient:
    """A Foxglove WebSocket client (websockets), subscribed to every channel the live view
    advertises, counting the frames it receives; runs in a thread of this process."""

    SUBPROTOCOL = 'foxglove.sdk.v1'

    def __init__(self):
        import threading
        self.subscribed = threading.Event()
        self.stop = threading.Event()
        self.frames: dict[str, int] = {}
        self.error: str | None = None
        self.closed_by_server = False
        self.first = self.last = None   # monotonic times of the first and last frame
        self.thread = None

    def start(self, url: str, timeout: float = 30.0) -> bool:
        """Connect and subscribe (True), or give up after ``timeout`` (False, ``error`` says why)."""
        import threading
        self.thread = threading.Thread(target=self._run, args=(url,), daemon=True)
        self.thread.start()
        if not self.subscribed.wait(timeout) and self.error is None:
            self.error = f'not subscribed within {timeout:g} s'
        return self.subscribed.is_set()

    def _run(self, url: str) -> None:
        import json
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect
        try:
            with connect(url, subprotocols=[self.SUBPROTOCOL], open_timeout=30, max_size=None) as ws:
                channels, names, deadline = {}, {}, time.monotonic() + 30
                while time.monotonic() < deadline and not self.stop.is_set():
                    msg = json.loads(ws.recv(timeout=30))
                    if msg.get('op') == 'advertise':
                        channels.update({c['id']: c['topic'] for c in msg['channels']})
                    elif channels:
                        break
                    if len(channels) >= 9:   # every recorded topic and the deflection
                        break
                subs = {i + 1: cid for i, cid in enumerate(channels)}
                names = {sid: channels[cid] for sid, cid in subs.items()}
                ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                    {'id': sid, 'channelId': cid} for sid, cid in subs.items()]}))
                self.frames = {t: 0 for t in names.values()}
                self.subscribed.set()
                while not self.stop.is_set():
                    try:
                        msg = ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    if isinstance(msg, bytes) and len(msg) >= 5 and msg[0] == 1:
                        topic = names.get(int.from_bytes(msg[1:5], 'little'))
                        if topic is not None:
                            self.frames[topic] += 1
                            self.last = time.monotonic()
                            self.first = self.first or self.last
        except ConnectionClosed:
            self.closed_by_server = True   # the run ended: live_node stopped and closed us
        except Exception as exc:  # noqa: BLE001 - reported in the bench's JSON
            if not self.stop.is_set() and self.error is None:
                self.error = f'{exc.__class__.__name__}: {exc}'

    def close(self) -> dict:
        self.stop.set()
        if self.thread is not None:
            self.thread.join(5)
        total = sum(self.frames.values())
        span = (self.last - self.first) if self.first is not None else 0.0
        # frames per second while data flowed (first to last frame), every channel together
        return {'subscribed': self.subscribed.is_set(), 'channels': len(self.frames),
                'frames': total, 'frames_per_s': (total - 1) / span if span > 0 else None,
                'frames_by_channel': dict(self.frames), 'closed_by_server': self.closed_by_server,
                'error': self.error}


def _graph_run(mode: str, rate: float, duration: float, domain_id, work: str,
               live: bool = False, tag: str = '', flood: bool = False) -> dict:
    from .experiment import run_graph
    from .graph import ros_env
    from .runconfig import build_run_config
    cfg = build_run_config(controller='pd', disturbance='sine', sample_rate=rate, duration=duration,
                           mode=mode)
    out = os.path.join(work, f'{mode}_{int(rate)}{tag}')
    client = LiveClient() if live else None
    # The flood runs from before the graph starts until after it ended (start-up included).
    flooder = start_flood(domain_id, duration + 120.0, env=ros_env(domain_id)) if flood else None
    try:
        result = run_graph(cfg, out, domain_id=domain_id,
                           live={'port': 0} if live else None,
                           on_live=(lambda url: client.start(url)) if live else None)
    finally:
        if flooder is not None:
            _end(flooder, 10)
    stats = result.plant_stats or {}
    row = {'mode': mode, 'rate_hz': rate, 'duration_s': duration, 'ok': result.ok,
           'errors': result.errors, 'warnings': result.warnings, 'steps': stats.get('steps'),
           'loop_wall_s': stats.get('loop_wall_s'), 'node_cpu_s': result.node_cpu_s}
    if client is not None:
        row['live_client'] = client.close()
        row['live_url'] = result.live_url
    if stats.get('steps') and stats.get('loop_wall_s'):
        row['steps_per_s'] = stats['steps'] / stats['loop_wall_s']
    if stats.get('realtime'):
        row.update(stats['realtime'])
    if flood:
        inputs = stats.get('inputs') or {}
        row['flood_refused_foreign'] = {t: sum((inputs.get(t) or {}).get('foreign', {}).values())
                                        for t in FLOODED_TOPICS[:2]}
    return row


def cpu_per_step(short: dict, long: dict) -> dict | None:
    """{node: CPU us per step} of two complete lockstep runs of different lengths: the
    difference of each node's process CPU over the difference of their steps, so start-up
    and teardown, the same in both, drop out. None unless both runs are complete."""
    if not (short.get('ok') and long.get('ok')) or not short.get('steps') or not long.get('steps'):
        return None
    steps = long['steps'] - short['steps']
    nodes = sorted(set(short.get('node_cpu_s') or {}) & set(long.get('node_cpu_s') or {}))
    if steps <= 0 or not nodes:
        return None
    return {n: 1e6 * (long['node_cpu_s'][n] - short['node_cpu_s'][n]) / steps for n in nodes}


LOCKSTEP_SHORT_STEPS = 2000   # the shorter run of the CPU-per-step difference


def persistent_graph(domain_id, work: str, runs: int = 5, duration: float = 0.3) -> dict:
    """Many runs on one graph (livegraph.LiveGraph, as a study runs them): the start-up once,
    then per run the overhead (every phase but the run itself and its analysis) beside the
    run; the target is at most 0.5 s of overhead per run."""
    from .livegraph import LiveGraph
    from .runconfig import build_run_config
    cfg = build_run_config(controller='pd', disturbance='impulse', duration=duration)
    rows = []
    with LiveGraph(domain_id) as live:
        live.start(cfg)
        for i in range(runs):
            result = live.run(cfg, os.path.join(work, f'persistent_{i}'))
            t = dict(result.timing)
            rows.append({'ok': result.ok, 'errors': result.errors, 'timing': t,
                         'overhead_s': sum(v for k, v in t.items() if k not in ('run', 'analysis'))})
        start = live.start_times[0] if live.start_times else None
    over = [r['overhead_s'] for r in rows if r['ok']]
    return {'runs': rows, 'run_duration_s': duration, 'graph_start_s': start,
            'overhead_s_mean': sum(over) / len(over) if over else None,
            'overhead_s_max': max(over) if over else None,
            'all_ok': all(r['ok'] for r in rows)}


def _live_row(row: dict) -> dict:
    keys = ('ok', 'steps', 'deadline_misses', 'deadline_miss_fraction', 'latency_us_p50',
            'latency_us_p99', 'latency_us_max')
    out = {k: row.get(k) for k in keys}
    if 'live_client' in row:
        out['client'] = row['live_client']
    return out


def live_view_effect(pairs: list[tuple[dict, dict]]) -> dict:
    """Without/with rows of the 1 kHz real-time run -> the live view's JSON section."""
    def pp(without, with_):
        a, b = without.get('deadline_miss_fraction'), with_.get('deadline_miss_fraction')
        return None if a is None or b is None else 100.0 * (b - a)
    rises = [pp(a, b) for a, b in pairs]
    valid = [r for r in rises if r is not None]
    clients = [b.get('live_client') or {} for _, b in pairs]
    return {
        'without': _live_row(pairs[0][0]), 'with_client': _live_row(pairs[0][1]),
        'miss_increase_pp': rises[0],
        'pairs': [{'without': _live_row(a), 'with_client': _live_row(b), 'miss_increase_pp': r}
                  for (a, b), r in zip(pairs, rises)],
        'mean_miss_increase_pp': sum(valid) / len(valid) if valid else None,
        'client_subscribed': all(c.get('subscribed') for c in clients),
    }


def _batch_configs(controller: str, runs: int, duration: float, seed: int = 0) -> list:
    """The paper's beam and presets, ``runs`` runs with different gains, bounds and
    disturbances (half impulses, half sines), as a sweep would vary them."""
    import numpy as np
    from .locations import preset_file
    from .runconfig import build_run_config, disturbance_presets
    files = [preset_file('', 'beam'), preset_file('', 'plant'), preset_file('controller_', controller)]
    base = build_run_config(duration=duration, param_files=files)
    presets = disturbance_presets()
    rng = np.random.default_rng(seed)
    cfgs = []
    for b in range(runs):
        o = {'pd.kp': float(rng.uniform(200, 600)), 'pd.kd': float(rng.uniform(50, 150)),
             'psmc.kchi': float(rng.uniform(200, 600)), 'psmc.kd': float(rng.uniform(50, 150)),
             'psmc.u': float(rng.uniform(0.2, 2.0)), 'aac.q': float(rng.uniform(20, 150))}
        if b % 2:
            o.update({'disturbance.type': 'impulse', 'disturbance.impulse.peak': float(rng.uniform(0.5, 10)),
                      'disturbance.impulse.width': float(rng.uniform(0.2, 2.0))})
        else:
            o.update({'disturbance.type': 'sine', 'disturbance.sine.amplitude': float(rng.uniform(0.1, 1)),
                      'disturbance.sine.frequency': float(rng.uniform(5, 40))})
        cfgs.append(base.with_overrides(o, presets))
    return cfgs


def batch_throughput(runs: int = 2000, duration: float = 3.0, workers: int = 2,
                     chunk_runs: int = 500) -> dict:
    """Run-steps per second of the batched engine as ``smartbeam sweep`` uses it (chunks of
    ``chunk_runs`` runs: preparation, stepping and metrics included), serially and on a
    Dask LocalCluster of ``workers`` processes, for PD and PSMC+AAC; and the scalar loop
    (``smartbeam simulate``'s) for comparison."""
    from .experiment import simulate_config
    from .sweep.runner import DaskExecutor, SerialExecutor
    out: dict = {'runs': runs, 'duration_s': duration, 'chunk_runs': chunk_runs}
    for controller in ('pd', 'psmc_aac'):
        cfgs = _batch_configs(controller, runs, duration)
        K = cfgs[0].n_steps
        payload = [[(i, c) for i, c in enumerate(cfgs[j:j + chunk_runs], j)]
                   for j in range(0, runs, chunk_runs)]
        row: dict = {'run_steps': runs * K}
        t0 = time.perf_counter()
        done = list(SerialExecutor().imap(payload))
        row['serial_run_steps_per_s'] = runs * K / (time.perf_counter() - t0)
        # per CPU second of the processes that computed: what a machine of its own would give
        row['serial_run_steps_per_cpu_s'] = runs * K / sum(r['cpu_time_s'] for _, r in done)
        ex = DaskExecutor(f'local:{workers}')
        try:
            t0 = time.perf_counter()
            done = list(ex.imap(payload))
            row[f'local_cluster_{workers}_run_steps_per_s'] = runs * K / (time.perf_counter() - t0)
            row[f'local_cluster_{workers}_run_steps_per_cpu_s'] = \
                runs * K / sum(r['cpu_time_s'] for _, r in done)
        finally:
            ex.close()
        row['load_average_1min'] = os.getloadavg()[0]
        t0 = time.perf_counter()
        n = 3
        for c in cfgs[:n]:
            simulate_config(c)
        row['scalar_steps_per_s'] = n * K / (time.perf_counter() - t0)
        out[controller] = row
    return out


def _cli(args: list[str], env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', *args], env=env,
                          stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=900)


def startup(domain_id: int, work: str, env) -> dict:
    """A cold ``smartbeam run`` (a new process, lockstep, 0.5 s): from starting it to the source
    timestamp of its first sample in the bag (the plant's wall clock at publishing sample 0)."""
    from .bag import BagReader
    from . import topics
    out = os.path.join(work, 'startup')
    t_start = time.time_ns()
    p = _cli(['run', '--duration', '0.5', '--out', out, '--domain-id', str(domain_id), '--json'], env)
    wall = (time.time_ns() - t_start) / 1e9
    row = {'ok': p.returncode == 0, 'wall_s': wall}
    if p.returncode != 0:
        row['error'] = (p.stderr.strip().splitlines() or [f'exit {p.returncode}'])[-1]
        return row
    first = min(publish for _, _, _, publish in BagReader(out).messages([topics.SENSOR]))
    row['to_first_sample_s'] = (first - t_start) / 1e9
    return row


def study_time(domain_id: int, work: str, env) -> dict:
    """The paper study as ``make study`` runs it (through the graph), end to end."""
    t0 = time.perf_counter()
    p = _cli(['study', '--study', 'paper', '--out', os.path.join(work, 'study'),
              '--domain-id', str(domain_id)], env)
    row = {'ok': p.returncode == 0, 'wall_s': time.perf_counter() - t0}
    if p.returncode != 0:
        row['error'] = (p.stderr.strip().splitlines() or [f'exit {p.returncode}'])[-1]
    return row


def _complete(row: dict | None) -> bool:
    """Only a run the reliability issue counts as complete counts for a target."""
    return bool(row) and row.get('ok') is True


def run_bench(lockstep_steps: int = 20000, realtime_s: float = 20.0, domain_id=None,
              pingpong_n: int = 5000, live_pairs: int = 1, graph: bool = True,
              batch_runs: int = 2000, study: bool = True) -> dict:
    from .graph import ros_env
    env = ros_env(domain_id)
    # This process's own nodes (the ping side, the live client's graph) get what the graph gets.
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                            'FASTDDS_DEFAULT_PROFILES_FILE') if k in env})
    if domain_id is None:
        domain_id = int(env.get('ROS_DOMAIN_ID') or 0)
    os.environ['ROS_DOMAIN_ID'] = env['ROS_DOMAIN_ID'] = str(domain_id)
    results = {'machine': {'cpus': os.cpu_count(), 'load_average_1min_at_start': os.getloadavg()[0]}}
    results['batch'] = batch = batch_throughput(batch_runs)
    targets = results['targets'] = {}
    for c in ('pd', 'psmc_aac'):
        targets[f'batch {c} run-steps/s >= 1e6 (serial)'] = batch[c]['serial_run_steps_per_s'] >= 1e6
        targets[f'batch {c} run-steps/s >= 1e6 (LocalCluster(2))'] = \
            batch[c]['local_cluster_2_run_steps_per_s'] >= 1e6
    if not graph:
        return results
    # The baseline is the fastest bare round trip: rounds of both paths alternate, and each
    # path's fastest round counts (one round right after the batched engine's cluster once
    # gave the wait set 1,511 round trips/s, p99 3.9 ms, and a lockstep ratio of 1.08).
    rounds = {'waitset': [], 'executor': [], 'recorded': []}
    for _ in range(PING_PONG_ROUNDS):
        for path in rounds:
            rounds[path].append(ping_pong(pingpong_n, env, 'waitset', taker=True) if path == 'recorded'
                                else ping_pong(pingpong_n, env, path))
    results['ping_pong'] = pp = fastest(rounds['waitset'])
    results['ping_pong_executor'] = fastest(rounds['executor'])
    results['ping_pong_recorded'] = rec = fastest(rounds['recorded'])
    rec['ratio_to_ping_pong'] = rec['round_trips_per_s'] / pp['round_trips_per_s']
    with tempfile.TemporaryDirectory(prefix='smartbeam_bench_') as work:
        short = _graph_run('lockstep', 1000.0, LOCKSTEP_SHORT_STEPS / 1000.0, domain_id, work,
                           tag='_short')
        lock = _graph_run('lockstep', 1000.0, lockstep_steps / 1000.0, domain_id, work)
        results['lockstep'] = lock
        lock['cpu_us_per_step'] = cpu_per_step(short, lock)
        lock['short_run'] = {k: short.get(k) for k in ('ok', 'steps', 'node_cpu_s', 'errors')}
        if lock.get('steps_per_s'):
            lock['ratio_to_ping_pong'] = lock['steps_per_s'] / pp['round_trips_per_s']
            lock['ratio_to_recorded_ping_pong'] = lock['steps_per_s'] / rec['round_trips_per_s']
        rt1 = _graph_run('realtime', 1000.0, realtime_s, domain_id, work)
        # The flood's cost, right after the clean run: the same run with a foreign node flooding.
        flooded = _graph_run('realtime', 1000.0, realtime_s, domain_id, work, tag='_flood', flood=True)
        # The live view's cost: the same run with live_node and a subscribed client, right after.
        pairs = [(rt1, _graph_run('realtime', 1000.0, realtime_s, domain_id, work, live=True,
                                  tag='_live'))]
        for i in range(1, max(1, live_pairs)):
            pairs.append((_graph_run('realtime', 1000.0, realtime_s, domain_id, work, tag=f'_{i}'),
                          _graph_run('realtime', 1000.0, realtime_s, domain_id, work, live=True,
                                     tag=f'_live{i}')))
        rt2 = _graph_run('realtime', 2000.0, realtime_s, domain_id, work)
        results['realtime'] = [rt1, rt2]
        for row in results['realtime']:
            if row.get('latency_us_p99') is not None:
                row['p99_ratio_to_ping_pong_p99'] = row['latency_us_p99'] / pp['rtt_us_p99']
        results['flood'] = {
            'clean': _live_row(rt1), 'flooded': _live_row(flooded),
            'refused_foreign': flooded.get('flood_refused_foreign'),
            'miss_increase_pp': (100.0 * (flooded['deadline_miss_fraction'] - rt1['deadline_miss_fraction'])
                                 if _complete(rt1) and _complete(flooded) else None)}
        results['live_view'] = live_view_effect(pairs)
        results['persistent_graph'] = persistent_graph(domain_id, work)
        results['startup'] = startup(domain_id, work, env)
        if study:
            results['study'] = study_time(domain_id, work, env)
    targets.update(graph_targets(results))
    results['incomplete'] = incomplete_runs(results)
    return results


def graph_targets(r: dict) -> dict[str, bool]:
    """The performance issue's targets for the graph, met or not, from the results of one run;
    a run that did not complete meets none."""
    lock, (rt1, rt2) = r['lockstep'], r['realtime']
    fl, lv, pg, su = r['flood'], r['live_view'], r['persistent_graph'], r['startup']
    lock_ok = _complete(lock)
    out = {
        'lockstep steps/s >= 2500': lock_ok and (lock.get('steps_per_s') or 0) >= 2500,
        'lockstep >= 0.8 x the wait-set ping-pong rate':
            lock_ok and (lock.get('ratio_to_ping_pong') or 0) >= 0.8,
        'realtime 1 kHz deadline misses <= 0.2 %':
            _complete(rt1) and rt1.get('deadline_miss_fraction', 1.0) <= 0.002,
        'realtime 1 kHz p99 latency <= 1.1 x the ping-pong p99':
            _complete(rt1) and (rt1.get('p99_ratio_to_ping_pong_p99') or 1e9) <= 1.1,
        'realtime 2 kHz deadline misses <= 2 %':
            _complete(rt2) and rt2.get('deadline_miss_fraction', 1.0) <= 0.02,
        'flood: 1 kHz deadline misses rise <= 1 percentage point':
            fl['miss_increase_pp'] is not None and fl['miss_increase_pp'] <= 1.0,
        'live view: 1 kHz deadline misses rise <= 0.3 percentage points with a client (mean of the pairs)':
            bool(lv['client_subscribed'] and lv['mean_miss_increase_pp'] is not None
                 and lv['mean_miss_increase_pp'] <= 0.3),
        'persistent graph overhead per run <= 0.5 s':
            bool(pg.get('all_ok')) and (pg.get('overhead_s_max') or 1e9) <= 0.5,
        'cold smartbeam run to the first sample <= 3 s':
            su['ok'] and su.get('to_first_sample_s', 1e9) <= 3.0,
    }
    if 'study' in r:
        out['paper study (make study) <= 20 s'] = r['study']['ok'] and r['study']['wall_s'] <= 20.0
    return out


def incomplete_runs(r: dict) -> list[str]:
    """What this bench measured on runs that did not complete (their numbers are no
    measurement), in words; empty when every run completed."""
    fl, lv = r['flood'], r['live_view']
    out = [name for name, row in (('lockstep', r['lockstep']), ('realtime 1 kHz', r['realtime'][0]),
                                  ('realtime 1 kHz flooded', fl['flooded']),
                                  ('realtime 2 kHz', r['realtime'][1]))
           if not _complete(row)]
    short = r['lockstep'].get('short_run')
    if short is not None and not short.get('ok'):
        out.append(f"lockstep's {short.get('steps') or LOCKSTEP_SHORT_STEPS}-step run (CPU per step)")
    if _complete(fl['flooded']) and not all((fl['refused_foreign'] or {}).values()):
        out.append('flood (the plant refused no foreign message: nothing flooded it)')
    out += [f'live view pair {i + 1}' for i, p in enumerate(lv['pairs'])
            if not (_complete(p['without']) and _complete(p['with_client']))]
    if not r['persistent_graph'].get('all_ok'):
        out.append('graph that stays up')
    if not r['startup']['ok']:
        out.append('start-up run')
    if 'study' in r and not r['study']['ok']:
        out.append('paper study')
    return out


def scheduling_warnings(r: dict) -> list[str]:
    """The graph runs' warnings that their nodes ran without the real-time scheduling they were
    given (never applied, or dropped), each once: the numbers were taken without it."""
    from .node_params import FIFO_DROPPED_LOG, REALTIME_NOT_APPLIED_LOG
    rows = [r['lockstep'], *r['realtime']]
    found = [w for row in rows for w in row.get('warnings') or []
             if REALTIME_NOT_APPLIED_LOG in w or FIFO_DROPPED_LOG in w]
    return list(dict.fromkeys(found))


def format_results(r: dict) -> str:
    lines = []
    b = r.get('batch')
    if b:
        for c in ('pd', 'psmc_aac'):
            row = b[c]
            lines.append(f"batched engine, {c}, {b['runs']} runs x {b['duration_s']:g} s: "
                         f"{row['serial_run_steps_per_s'] / 1e6:.2f} M run-steps/s serial, "
                         f"{row['local_cluster_2_run_steps_per_s'] / 1e6:.2f} M on LocalCluster(2) "
                         f"({row['serial_run_steps_per_cpu_s'] / 1e6:.2f} / "
                         f"{row['local_cluster_2_run_steps_per_cpu_s'] / 1e6:.2f} M per CPU second, "
                         f"load average {row['load_average_1min']:.1f}); "
                         f"scalar loop {row['scalar_steps_per_s']:.0f} steps/s")
    if 'ping_pong' not in r:
        lines += [f"target {name}: {'met' if ok else 'MISSED'}" for name, ok in r['targets'].items()]
        return '\n'.join(lines)
    pp, lock = r['ping_pong'], r['lockstep']
    nan = float('nan')
    lines.insert(0, f"machine: {r['machine']['cpus']} CPUs, load average "
                    f"{r['machine']['load_average_1min_at_start']:.1f} at the start")
    for key, what in (('ping_pong', 'wait set, the baseline'), ('ping_pong_executor', "rclpy's executor")):
        p = r[key]
        others = ', '.join(f'{v:.0f}' for v in p.get('rounds_per_s', []))
        lines.append(f"ping-pong, 2 processes ({what}): {p['round_trips_per_s']:.0f} round trips/s, "
                     f"rtt p50 {p['rtt_us_p50']:.0f} us, p99 {p['rtt_us_p99']:.0f} us"
                     + (f" (fastest of rounds at {others})" if others else ''))
    rec = r.get('ping_pong_recorded')
    if rec:
        others = ', '.join(f'{v:.0f}' for v in rec.get('rounds_per_s', []))
        lines.append(f"ping-pong with a third process taking both topics (what any recorder does at "
                     f"least): {rec['round_trips_per_s']:.0f} round trips/s, "
                     f"{rec['ratio_to_ping_pong']:.2f} x the baseline: the most a lockstep with "
                     f"recording can reach on this transport"
                     + (f" (fastest of rounds at {others})" if others else ''))
    lines.append(
        f"lockstep graph with recording: {lock.get('steps_per_s') or nan:.0f} steps/s "
        f"({lock.get('steps')} steps), ratio to ping-pong {lock.get('ratio_to_ping_pong') or nan:.2f}"
        + (f", to the recorded ping-pong {lock.get('ratio_to_recorded_ping_pong') or nan:.2f}"
           if rec else '')
        + ('' if lock.get('ok') else ' - NOT COMPLETE'))
    cpu = lock.get('cpu_us_per_step')
    if cpu and lock.get('steps_per_s'):
        step_us = 1e6 / lock['steps_per_s']
        cpus = r['machine']['cpus']
        lines.append(f"  CPU per lockstep step, each node's process (the {lock.get('steps')}-step run less "
                     f"the {(lock.get('short_run') or {}).get('steps')}-step one): "
                     + ', '.join(f'{n} {v:.0f} us' for n, v in cpu.items())
                     + f"; {sum(cpu.values()):.0f} us in all, of the {cpus} x {step_us:.0f} us the "
                       f"{cpus} CPUs have in a step")
    for rt in r['realtime']:
        lines.append(
            f"realtime {rt['rate_hz']:.0f} Hz for {rt['duration_s']:g} s: deadline misses "
            f"{100 * rt.get('deadline_miss_fraction', nan):.2f} %, latency p50 "
            f"{rt.get('latency_us_p50', nan):.0f} us, p99 {rt.get('latency_us_p99', nan):.0f} us "
            f"({rt.get('p99_ratio_to_ping_pong_p99') or nan:.2f} x the ping-pong p99), "
            f"max {rt.get('latency_us_max', nan):.0f} us, watchdog trips {rt.get('watchdog_trips')}; "
            f"samples published after their nominal time by p50 {rt.get('publish_late_us_p50', nan):.0f} us, "
            f"p99 {rt.get('publish_late_us_p99', nan):.0f} us"
            + ('' if rt.get('ok') else ' - NOT COMPLETE'))
    fl = r.get('flood')
    if fl:
        c, f = fl['clean'], fl['flooded']
        lines.append(
            f"flood (a foreign node, 2 kHz of bad messages per input topic), realtime 1 kHz: deadline misses "
            f"{100 * (c.get('deadline_miss_fraction') or nan):.2f} % clean, "
            f"{100 * (f.get('deadline_miss_fraction') or nan):.2f} % flooded "
            f"(refused as foreign: {fl.get('refused_foreign')}): "
            + ('-' if fl['miss_increase_pp'] is None else f"{fl['miss_increase_pp']:+.2f} percentage points"))
    pg = r.get('persistent_graph')
    if pg:
        phases = {}
        for row in pg['runs']:
            for k, v in row['timing'].items():
                phases.setdefault(k, []).append(v)
        lines.append(
            f"graph that stays up: start {pg['graph_start_s'] or float('nan'):.2f} s once, then "
            f"{len(pg['runs'])} runs of {pg['run_duration_s']:g} s: overhead per run mean "
            f"{pg['overhead_s_mean'] or float('nan'):.2f} s, max {pg['overhead_s_max'] or float('nan'):.2f} s ("
            + ', '.join(f'{k} {sum(v) / len(v):.2f}' for k, v in phases.items()) + ')'
            + ('' if pg['all_ok'] else ' - NOT ALL RUNS OK'))
    lv = r.get('live_view')
    if lv:
        w, c = lv['without'], lv['with_client']
        client = c.get('client') or {}
        fps = client.get('frames_per_s')
        lines.append(
            f"live view, realtime 1 kHz: deadline misses {100 * (w.get('deadline_miss_fraction') or float('nan')):.2f} % "
            f"without, {100 * (c.get('deadline_miss_fraction') or float('nan')):.2f} % with a client "
            f"({client.get('channels')} channels, {fps if fps is None else round(fps)} frames/s"
            + (f", client error: {client['error']}" if client.get('error') else '') + '): '
            + ('-' if lv['miss_increase_pp'] is None else f"{lv['miss_increase_pp']:+.2f} percentage points"))
        if len(lv['pairs']) > 1:
            lines.append('  pairs: ' + ', '.join('-' if p['miss_increase_pp'] is None
                                                 else f"{p['miss_increase_pp']:+.2f}" for p in lv['pairs'])
                         + f" pp; mean {lv['mean_miss_increase_pp']:+.2f} pp")
    su = r.get('startup')
    if su:
        lines.append(f"start-up: cold smartbeam run to its first sample "
                     f"{su.get('to_first_sample_s') or nan:.2f} s (the whole 0.5 s run {su['wall_s']:.2f} s)"
                     + ('' if su['ok'] else f" - FAILED: {su.get('error')}"))
    st = r.get('study')
    if st:
        lines.append(f"paper study through the graph: {st['wall_s']:.1f} s"
                     + ('' if st['ok'] else f" - FAILED: {st.get('error')}"))
    for name, ok in r['targets'].items():
        lines.append(f"target {name}: {'met' if ok else 'MISSED'}")
    for warning in scheduling_warnings(r):
        lines.append(f'measured without its real-time setting: {warning}')
    if r.get('incomplete'):
        lines.append('NOT COMPLETE (their numbers are not measurements): ' + ', '.join(r['incomplete']))
    return '\n'.join(lines)


if __name__ == '__main__':
    if len(sys.argv) == 2 and sys.argv[1] == 'taker':
        sys.exit(taker_main())
    if len(sys.argv) > 1 and sys.argv[1] == 'echo':
        sys.exit(echo_main(sys.argv[2] if len(sys.argv) > 2 else 'executor'))
    if len(sys.argv) == 5 and sys.argv[1] == 'flood':
        sys.exit(flood_main(int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])))

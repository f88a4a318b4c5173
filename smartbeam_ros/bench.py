"""`smartbeam bench`: throughput and latency of the graph, measured in one run.

1. transport baseline: bare rclpy ping-pong between two processes
   (std_msgs/Float64MultiArray of 2 doubles, reliable, default executor,
   spin_once loop), round trips per second and p50/p99 round-trip time;
2. lockstep throughput of the full graph with recording (steps/s over the
   stepping loop, start-up excluded), and its ratio to the ping-pong rate;
3. real-time mode at 1 kHz and 2 kHz: deadline-miss fraction and
   p50/p99/max sensor-to-actuator latency, from the plant's own counters;
4. (key ``batch``) the batched in-process engine of ``smartbeam sweep``:
   run-steps per second for PD and PSMC+AAC, serially and on a Dask
   LocalCluster of 2 workers, and the scalar loop's steps per second.

Ratios, not absolute numbers, are what compares across these shared machines.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

PING = '/smartbeam_bench/ping'
PONG = '/smartbeam_bench/pong'


def _qos():
    from .qos import replay_qos
    return replay_qos(10)  # reliable, keep-last 10: the default publisher profile


def echo_main(argv=None) -> int:
    """The echo side of the ping-pong (run as a separate process)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Float64MultiArray
    rclpy.init()
    node = rclpy.create_node('smartbeam_bench_echo')
    pub = node.create_publisher(Float64MultiArray, PONG, _qos())
    node.create_subscription(Float64MultiArray, PING, pub.publish, _qos())
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def ping_pong(n: int = 5000, env=None) -> dict:
    import numpy as np
    import rclpy
    from std_msgs.msg import Float64MultiArray
    echo = subprocess.Popen([sys.executable, '-m', 'smartbeam_ros.bench', 'echo'], env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        rclpy.init()
        node = rclpy.create_node('smartbeam_bench_ping')
        got = []
        pub = node.create_publisher(Float64MultiArray, PING, _qos())
        node.create_subscription(Float64MultiArray, PONG, lambda m: got.append(time.perf_counter_ns()),
                                 _qos())
        deadline = time.monotonic() + 30
        while (pub.get_subscription_count() < 1 or node.count_publishers(PONG) < 1) \
                and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        msg = Float64MultiArray(data=[1.0, 2.0])
        rtt = np.zeros(n)
        # warm-up round trips are not counted
        for i in range(-200, n):
            start = time.perf_counter_ns()
            before = len(got)
            pub.publish(msg)
            while len(got) == before:
                rclpy.spin_once(node, timeout_sec=1.0)
                if time.perf_counter_ns() - start > 5e9:
                    raise RuntimeError('ping-pong: echo did not answer within 5 s')
            if i == 0:
                t0 = start
            if i >= 0:
                rtt[i] = (got[-1] - start) / 1e3
        total = (time.perf_counter_ns() - t0) / 1e9
        node.destroy_node()
        rclpy.try_shutdown()
        return {'round_trips': n, 'round_trips_per_s': n / total,
                'rtt_us_p50': float(np.percentile(rtt, 50)), 'rtt_us_p99': float(np.percentile(rtt, 99))}
    finally:
        echo.terminate()
        try:
            echo.wait(timeout=5)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait()


def _graph_run(mode: str, rate: float, duration: float, domain_id, work: str) -> dict:
    from .experiment import run_graph
    from .runconfig import build_run_config
    cfg = build_run_config(controller='pd', disturbance='sine', sample_rate=rate, duration=duration,
                           mode=mode)
    out = os.path.join(work, f'{mode}_{int(rate)}')
    result = run_graph(cfg, out, domain_id=domain_id)
    stats = result.plant_stats or {}
    row = {'mode': mode, 'rate_hz': rate, 'duration_s': duration, 'ok': result.ok,
           'errors': result.errors, 'steps': stats.get('steps'),
           'loop_wall_s': stats.get('loop_wall_s')}
    if stats.get('steps') and stats.get('loop_wall_s'):
        row['steps_per_s'] = stats['steps'] / stats['loop_wall_s']
    if stats.get('realtime'):
        row.update(stats['realtime'])
    return row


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


def run_bench(lockstep_steps: int = 20000, realtime_s: float = 20.0, domain_id=None,
              pingpong_n: int = 5000, graph: bool = True, batch_runs: int = 2000) -> dict:
    from .graph import ros_env
    env = ros_env(domain_id)
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE',) if k in env})
    if domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    results = {'machine': {'cpus': os.cpu_count()}}
    results['batch'] = batch = batch_throughput(batch_runs)
    results['targets'] = {}
    for c in ('pd', 'psmc_aac'):
        results['targets'][f'batch {c} run-steps/s >= 1e6 (serial)'] = \
            batch[c]['serial_run_steps_per_s'] >= 1e6
        results['targets'][f'batch {c} run-steps/s >= 1e6 (LocalCluster(2))'] = \
            batch[c]['local_cluster_2_run_steps_per_s'] >= 1e6
    if not graph:
        return results
    results['ping_pong'] = ping_pong(pingpong_n, env)
    with tempfile.TemporaryDirectory(prefix='smartbeam_bench_') as work:
        lock = _graph_run('lockstep', 1000.0, lockstep_steps / 1000.0, domain_id, work)
        results['lockstep'] = lock
        if lock.get('steps_per_s'):
            lock['ratio_to_ping_pong'] = lock['steps_per_s'] / results['ping_pong']['round_trips_per_s']
        results['realtime'] = [_graph_run('realtime', r, realtime_s, domain_id, work)
                               for r in (1000.0, 2000.0)]
    results['targets'].update({
        'lockstep_steps_per_s >= 2000': (lock.get('steps_per_s') or 0) >= 2000,
        'lockstep ratio >= 0.6': (lock.get('ratio_to_ping_pong') or 0) >= 0.6,
        'realtime 1 kHz deadline misses <= 0.5 %':
            (results['realtime'][0].get('deadline_miss_fraction', 1.0) <= 0.005),
        'realtime 1 kHz p99 latency <= 1 ms':
            (results['realtime'][0].get('latency_us_p99', 1e9) <= 1000.0),
    })
    return results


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
    lines += [
        f"ping-pong (2 processes): {pp['round_trips_per_s']:.0f} round trips/s, "
        f"rtt p50 {pp['rtt_us_p50']:.0f} us, p99 {pp['rtt_us_p99']:.0f} us",
        f"lockstep graph with recording: {lock.get('steps_per_s', float('nan')):.0f} steps/s "
        f"({lock.get('steps')} steps), ratio to ping-pong {lock.get('ratio_to_ping_pong', float('nan')):.2f}",
    ]
    for rt in r['realtime']:
        lines.append(
            f"realtime {rt['rate_hz']:.0f} Hz for {rt['duration_s']:g} s: deadline misses "
            f"{100 * rt.get('deadline_miss_fraction', float('nan')):.2f} %, latency p50 "
            f"{rt.get('latency_us_p50', float('nan')):.0f} us, p99 {rt.get('latency_us_p99', float('nan')):.0f} us, "
            f"max {rt.get('latency_us_max', float('nan')):.0f} us, watchdog trips {rt.get('watchdog_trips')}")
    for name, ok in r['targets'].items():
        lines.append(f"target {name}: {'met' if ok else 'MISSED'}")
    return '\n'.join(lines)


if __name__ == '__main__':
    if len(sys.argv) > 1 and sys.argv[1] == 'echo':
        sys.exit(echo_main())

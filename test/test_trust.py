"""Trustworthy runs: nothing lost, nothing silent, no orphan, no hang.

Each test reproduces a case the first landing got wrong (see the reliability issue) and
checks the run's own account against something independent: the in-process oracle, the
bag read back by rosbags, the test's own clock and bookkeeping, the process table.
"""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from ros_helpers import Proc, assert_bag_equals_oracle, spin_until, tag_of, tagged

from smartbeam_ros import metrics, topics
from smartbeam_ros.bag import BagReader
from smartbeam_ros.experiment import simulate_config
from smartbeam_ros.runconfig import build_run_config


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, '-m', 'smartbeam_ros.cli', *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def node_pids(domain: int) -> list[int]:
    """Processes on this machine that are smartbeam nodes in the given domain."""
    pids = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/cmdline', 'rb') as f:
                cmd = f.read().decode(errors='replace')
            with open(f'/proc/{entry}/environ', 'rb') as f:
                env = f.read().decode(errors='replace').split('\0')
        except OSError:
            continue
        if 'smartbeam_ros' in cmd and f'ROS_DOMAIN_ID={domain}' in env and '_node' in cmd:
            pids.append(int(entry))
    return pids


def _kill_all(domain):
    for pid in node_pids(domain):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _wait_nodes(domain, n, timeout=60.0):
    deadline = time.monotonic() + timeout
    while len(node_pids(domain)) < n and time.monotonic() < deadline:
        time.sleep(0.1)
    return len(node_pids(domain)) >= n


def _nodes_up(p, domain, n=4):
    """'' once ``n`` nodes of ``domain`` run at once, else what `smartbeam run` (``p``) said
    (it is ended): a failure names its cause instead of a bare False."""
    if _wait_nodes(domain, n):
        return ''
    if p.poll() is None:
        p.kill()
    out, err = p.communicate(timeout=30)
    return f'{len(node_pids(domain))} of {n} nodes up; exit {p.returncode}; {out[-800:]} {err[-1500:]}'


def _node_states(pids) -> str:
    """Command, state and wait channel of each process, for a failure message."""
    lines = []
    for pid in pids:
        try:
            with open(f'/proc/{pid}/cmdline', 'rb') as f:
                cmd = f.read().split(b'\0')[1].decode(errors='replace').rsplit('/', 1)[-1]
            with open(f'/proc/{pid}/stat') as f:
                state = f.read().rsplit(')', 1)[1].split()[0]
            with open(f'/proc/{pid}/wchan') as f:
                wchan = f.read()
        except (OSError, IndexError):
            continue
        lines.append(f'{pid} {cmd} state {state} wchan {wchan}')
    return '; '.join(lines)


def _wait_gone(domain, timeout=20.0):
    deadline = time.monotonic() + timeout
    while node_pids(domain) and time.monotonic() < deadline:
        time.sleep(0.1)
    return node_pids(domain) == []


def _node_pid(domain, exe):
    for pid in node_pids(domain):
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            if exe.encode() in f.read():
                return pid
    return None


# ------------------------------------------------------------------ settling
def test_a_ringing_record_that_ends_near_a_zero_crossing_is_not_settled():
    rate, f = 1000.0, 12.35
    t = np.arange(0, 2000) / rate
    end = 1.0
    # decays slowly: still 10 % of its peak at the end; the record ends at a zero crossing
    q = np.where(t < end, 0.0, np.exp(-(t - end) / 0.5) * np.sin(2 * np.pi * f * (t - end)))
    n = int(np.flatnonzero(np.diff(np.sign(q[-200:])) != 0)[-1]) + len(t) - 200 + 1
    t, q = t[:n], q[:n]
    assert abs(q[-1]) < 0.02 * np.abs(q).max()        # the last sample is inside the band
    window = metrics.settling_window([f])
    assert window == pytest.approx(3 / f)
    assert metrics.settling_times(t, q[:, None], end)[0] is not None  # the old rule: "settled" ...
    assert metrics.settling_times(t, q[:, None], end, window) == [None]   # ... the band rule does not
    # a record that goes on in the band for three periods settles at its last exceedance
    t2 = np.arange(0, 4000) / rate
    q2 = np.where(t2 < end, 0.0, np.exp(-(t2 - end) / 0.05) * np.sin(2 * np.pi * f * (t2 - end)))
    outside = np.flatnonzero((t2 >= end) & (np.abs(q2) > 0.02 * np.abs(q2).max()))
    expected = round(float(t2[outside[-1]] - end), 9)
    assert metrics.settling_times(t2, q2[:, None], end, window) == [expected]


# ------------------------------------------------------------------ real-time statistics
def test_realtime_statistics_against_the_commands_the_test_sent(tester, ros_domain, tmp_path):
    """The tester is the controller (and the disturbance): it answers every sample at once,
    except samples 300..399 (never) and 600..649 (5 samples late). The plant must count, per
    sample, 100 + 50 deadline misses plus whatever the machine's scheduling adds, refuse the 50
    late commands as older than max_command_age = 2, and its latency must agree with the
    tester's own clock. (The first landing counted every tick after a gap as a miss.)"""
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import data_qos
    cfg = build_run_config('pd', 'none', duration=1.0, mode='realtime')
    params = str(tmp_path / 'p.yaml')
    cfg.write_node_params(params, {'plant_node': {'peers.controller': 'tester', 'peers.disturbance': 'tester',
                                                  'qos_depth': 1000, 'max_command_age': 2,
                                                  'watchdog_timeout': 1.0, 'start_settle': 2.0}})
    qos = data_qos(1000)
    act = tester.create_publisher(Float64MultiArray, '/beam/actuator_voltage', qos)
    dist = tester.create_publisher(Float64MultiArray, '/beam/disturbance', qos)
    late, sent, sent_from, sensor_at = {}, {}, {}, {}
    running, slack = [], []
    from std_msgs.msg import String
    from smartbeam_ros.qos import latched_qos
    tester.create_subscription(String, '/beam/plant_status', lambda m: running.extend(
        [json.loads(m.data)] if json.loads(m.data).get('state') == 'running' else []), latched_qos())

    def on_sensor(msg, info):
        k, run = tag_of(msg)
        sensor_at[k] = info['source_timestamp']   # the plant's clock: when it published sample k
        if k == 500:   # the kernel's timer slack of the plant's loop thread (its main thread)
            with open(f'/proc/{proc.popen.pid}/timerslack_ns') as f:
                slack.append(int(f.read()))
        if k in late or 300 <= k < 400:
            pass
        elif 600 <= k < 650:
            late[k] = run
        else:
            sent_from[k] = time.time_ns()   # the command leaves between these two readings
            act.publish(tagged([0.0, 0.0], k, run))
            sent[k] = time.time_ns()
        for j in [j for j in late if j <= k - 5]:
            act.publish(tagged([0.0, 0.0], j, late.pop(j)))
        dist.publish(tagged([0.0], k + 1, run))

    tester.create_subscription(Float64MultiArray, '/beam/sensor_voltage', on_sensor, qos)
    proc = Proc('plant_node', ['--ros-args', '--params-file', params], ros_domain, tmp_path)
    try:
        assert spin_until(tester, lambda: proc.popen.poll() is not None, 90.0)
    finally:
        proc.stop()
    out = proc.text()
    assert proc.popen.returncode == 0, out[-800:]
    rt = json.loads(next(line for line in out.splitlines() if line.startswith('stats '))[6:])['realtime']
    assert rt['steps'] == 1000
    # An independent count from the tester's own timestamps: sample k is certainly missed when
    # its command began to go out after the plant published sample k + 1 (or never went out),
    # and possibly missed when its publish ended less than 2 ms before that or later (delivery
    # takes time; on a loaded machine a publish call itself can outlast a period: a CI run
    # counted 920 certain misses from the end of the call, where the plant had 905).
    certain = sum(1 for k in range(999) if k not in sent or sent_from[k] > sensor_at.get(k + 1, 0))
    maybe = sum(1 for k in range(999) if k in sent and sent_from[k] <= sensor_at.get(k + 1, 0)
                and sent[k] > sensor_at.get(k + 1, 0) - 2_000_000)
    assert certain >= 150  # the gap and the late ones, as designed
    assert certain <= rt['deadline_misses'] <= certain + maybe + 1, (rt, certain, maybe)
    # Late (older than max_command_age when the plant takes it): the 50 held back, and on a
    # loaded machine prompt answers the plant could not take in time - at most those that
    # went out after (or just before) it published the next sample, which are misses too.
    assert 45 <= rt['commands_late'] <= 50 + (certain - 150) + maybe + 5, (rt, certain, maybe)
    # every command sent was accepted, or refused as late or as older than one already taken
    # (a late one overtaken by the next prompt answer): none lost, none applied twice
    stats = json.loads(next(line for line in out.splitlines() if line.startswith('stats '))[6:])
    refused = stats['inputs']['/beam/actuator_voltage']['refused']
    accounted = rt['commands_received'] + refused.get('late', 0) + refused.get('out of order', 0)
    # (answers that left the tester about when the plant published its last sample may arrive
    # after its run has ended; on a loaded machine the plant publishes its samples in bursts)
    last = sensor_at[max(sensor_at)]
    after_end = sum(1 for k in sent if sent[k] >= last - 2_000_000)
    assert len(sent) + 50 - after_end - 5 <= accounted <= len(sent) + 50, (rt, refused, len(sent), after_end)
    # latency: the plant's median against the tester's (publication to answer), same clock
    mine = np.array([(sent[k] - sensor_at[k]) / 1e3 for k in sent])
    assert rt['latency_us_p50'] >= np.percentile(mine, 50) * 0.5
    assert rt['latency_us_p50'] <= np.percentile(mine, 50) + 5000
    # Each sample's publication against its nominal time t0 + k T, from the tester's side: the
    # middleware's source timestamps against the t0 the plant announced (wall clock). The
    # plant times it just after its publish returns, so it may read a little later.
    t0 = running[0]['t0_wall_ns']
    theirs = np.array([(sensor_at[k] - t0 - k * 1_000_000) / 1e3 for k in sorted(sensor_at)])
    assert np.percentile(theirs, 50) - 50 <= rt['publish_late_us_p50'] <= np.percentile(theirs, 50) + 250, \
        (rt, np.percentile(theirs, [50, 99]))
    assert rt['publish_late_us_max'] >= rt['publish_late_us_p99'] >= rt['publish_late_us_p50'] >= 0
    # The loop thread waits with 1 ns of timer slack (normal scheduling here: the kernel's
    # default would be 50 us), as the kernel reports it during the run and the plant after.
    assert slack == [1] and rt['timer_slack_ns'] == 1, (slack, rt)


def test_a_plant_stopped_mid_run_reports_the_overrun_and_how_late_its_samples_came(
        tester, ros_domain, tmp_path):
    """SIGSTOP the real-time plant for 150 ms at sample 300 (a loop preempted or paged out):
    it does not catch up in a burst; it counts the overrun, and every later sample is ~150 ms
    behind its nominal time t0 + k T, as the tester sees it from the middleware's source
    timestamps against the t0 the plant announced."""
    import threading
    from std_msgs.msg import Float64MultiArray, String
    from smartbeam_ros.qos import data_qos, latched_qos
    cfg = build_run_config('pd', 'none', duration=1.0, mode='realtime')
    params = str(tmp_path / 'p.yaml')
    cfg.write_node_params(params, {'plant_node': {'peers.controller': 'tester', 'peers.disturbance': 'tester',
                                                  'qos_depth': 1000, 'watchdog_timeout': 1.0,
                                                  'start_settle': 2.0}})
    qos = data_qos(1000)
    act = tester.create_publisher(Float64MultiArray, '/beam/actuator_voltage', qos)
    dist = tester.create_publisher(Float64MultiArray, '/beam/disturbance', qos)
    sensor_at, running = {}, []
    tester.create_subscription(String, '/beam/plant_status', lambda m: running.extend(
        [json.loads(m.data)] if json.loads(m.data).get('state') == 'running' else []), latched_qos())

    def on_sensor(msg, info):
        k, run = tag_of(msg)
        sensor_at[k] = info['source_timestamp']
        act.publish(tagged([0.0, 0.0], k, run))
        dist.publish(tagged([0.0], k + 1, run))
        if k == 300:
            os.kill(proc.popen.pid, signal.SIGSTOP)
            threading.Timer(0.15, os.kill, (proc.popen.pid, signal.SIGCONT)).start()

    tester.create_subscription(Float64MultiArray, '/beam/sensor_voltage', on_sensor, qos)
    proc = Proc('plant_node', ['--ros-args', '--params-file', params], ros_domain, tmp_path)
    try:
        assert spin_until(tester, lambda: proc.popen.poll() is not None, 90.0)
    finally:
        if proc.popen.poll() is None:
            os.kill(proc.popen.pid, signal.SIGCONT)   # never leave it stopped
        proc.stop()
    out = proc.text()
    assert proc.popen.returncode == 0, out[-800:]
    rt = json.loads(next(line for line in out.splitlines() if line.startswith('stats '))[6:])['realtime']
    assert rt['steps'] == 1000 and rt['overruns'] >= 1, rt
    t0 = running[0]['t0_wall_ns']
    theirs = {k: (sensor_at[k] - t0 - k * 1_000_000) / 1e3 for k in sensor_at}
    after = np.median([theirs[k] for k in theirs if k > 400])
    assert 120_000 <= after <= 400_000, after           # the 150 ms are not made up
    assert np.median([theirs[k] for k in theirs if k < 300]) < 60_000   # (a loaded machine's own overruns)
    assert rt['publish_late_us_max'] >= 120_000
    mid = np.median(list(theirs.values()))   # over the same samples as the plant's
    assert mid - 50 <= rt['publish_late_us_p50'] <= mid + 250, (rt, mid)


def test_a_realtime_run_without_cap_sys_nice_names_each_node_that_ran_without_sched_fifo(
        tmp_path, ros_domain):
    """`smartbeam run --mode realtime` asks plant, controller and disturbance for SCHED_FIFO.
    With CAP_SYS_NICE dropped from the whole process tree (setpriv; an unprivileged user has
    none either) the run is still complete, and its report says which node ran without it:
    its numbers were taken under normal scheduling (before, only the node logs said so)."""
    import shutil
    setpriv = shutil.which('setpriv')
    assert setpriv, 'setpriv (util-linux) is needed to drop CAP_SYS_NICE'
    out = tmp_path / 'bag'
    p = subprocess.run([setpriv, '--bounding-set', '-sys_nice', '--inh-caps', '-sys_nice',
                        sys.executable, '-m', 'smartbeam_ros.cli', 'run', '--controller', 'pd',
                        '--disturbance', 'sine', '--duration', '1', '--mode', 'realtime',
                        '--out', str(out), '--json', '--domain-id', str(ros_domain)],
                       capture_output=True, text=True, timeout=180)
    report = json.loads(p.stdout)
    assert p.returncode == 0 and report['ok'] and report['complete'] is True, (p.stderr[-1500:], report)
    ran_without = sorted(w.split(':', 1)[0] for w in report['warnings']
                         if 'realtime: not applied: realtime_priority 20 (PermissionError: needs '
                            'CAP_SYS_NICE); running with normal scheduling' in w)
    assert ran_without == ['controller_node', 'disturbance_node', 'plant_node'], report['warnings']
    assert report['realtime']['timer_slack_ns'] == 1   # normal scheduling: the plant's own 1 ns
    assert 'smartbeam run: warning: plant_node: realtime: not applied' in p.stderr


# ------------------------------------------------------------------ one time base
def test_realtime_impulse_matches_lockstep(tmp_path, ros_domain):
    """t = 0 of the disturbance is the plant's sample 0 in real time too: the impulse run's
    mode-1 q_rms is within 5 % of the oracle's, and the recorded h(k) equals h(t_k)."""
    out = tmp_path / 'rt'
    p = _cli('run', '--controller', 'pd', '--disturbance', 'impulse', '--duration', '3', '--mode', 'realtime',
             '--out', str(out), '--json', '--domain-id', str(ros_domain))
    try:
        stdout, stderr = p.communicate(timeout=180)
    finally:
        if p.poll() is None:
            p.kill()
        _kill_all(ros_domain)
    report = json.loads(stdout)
    assert report['complete'] is True, (report['problems'], stderr[-500:])
    cfg = build_run_config('pd', 'impulse', duration=3.0)
    _, ref = simulate_config(cfg)
    assert report['metrics']['q_rms'][0] == pytest.approx(ref['q_rms'][0], rel=0.05)
    reader = BagReader(str(out))
    h = reader.tagged([topics.DISTURBANCE])[topics.DISTURBANCE]
    dist = cfg.build_disturbance()
    from smartbeam_ros.simulation import sample_time_ns
    expected = np.array([dist.value(sample_time_ns(int(k), 1000.0) * 1e-9) for k in h.k])
    np.testing.assert_array_equal(h.data[:, 0], expected)
    assert sorted(h.k.tolist()) == list(range(3000))


def test_two_realtime_graphs_at_once(tmp_path, ros_domain):
    """Two real-time runs side by side on two domains: each is complete, or fails loudly with
    a non-zero exit; both end in bounded time."""
    from conftest import next_domain_id
    domains = [ros_domain, next_domain_id()]   # both in the test range (ports below 32768)
    procs = [(_cli('run', '--controller', 'pd', '--disturbance', 'sine', '--duration', '5', '--mode', 'realtime',
                   '--out', str(tmp_path / f'rt{i}'), '--json', '--domain-id', str(domains[i]),
                   '--keep-logs', str(tmp_path / f'logs{i}')), i)
             for i in (0, 1)]
    start = time.monotonic()
    try:
        for p, i in procs:
            try:
                stdout, stderr = p.communicate(timeout=max(5 + 120 - (time.monotonic() - start), 1))
            except subprocess.TimeoutExpired:
                logs = {f.name: f.read_text()[-600:] for f in (tmp_path / f'logs{i}').glob('*.log')}
                pytest.fail(f'graph {i} did not end: {_node_states(node_pids(domains[i]))}; logs {logs}')
            report = json.loads(stdout)
            if p.returncode == 0:
                assert report['ok'] and report['complete'] is True
                assert BagReader(str(tmp_path / f'rt{i}')).arrays(topics.SENSOR)[1].shape[0] == 5000
            else:
                assert report['errors'], report
    finally:
        for p, i in procs:
            if p.poll() is None:
                p.kill()
            _kill_all(domains[i])
    assert time.monotonic() - start < 5 + 120


# ------------------------------------------------------------------ dead nodes
@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
@pytest.mark.parametrize('victim', ['controller_node', 'plant_node', 'recorder_node'])
def test_a_node_killed_mid_run(victim, mode, tmp_path, ros_domain):
    """SIGKILL one node in the middle of a 10 s run: `smartbeam run` ends in bounded time with
    a non-zero exit naming what happened; analyze marks the bag incomplete with the reason;
    the bag the recorder left reads with rosbags (after `smartbeam reindex` when the recorder
    itself was killed)."""
    out = tmp_path / 'bag'
    p = _cli('run', '--controller', 'pd', '--disturbance', 'sine', '--duration', '10', '--mode', mode,
             '--out', str(out), '--json', '--domain-id', str(ros_domain))
    try:
        up = _nodes_up(p, ros_domain)
        assert not up, up
        mcap = out / 'bag_0.mcap'
        deadline = time.monotonic() + 60
        while (not mcap.exists() or mcap.stat().st_size < 200_000) and time.monotonic() < deadline:
            time.sleep(0.1)
        killed_at = time.monotonic()
        os.kill(_node_pid(ros_domain, victim), signal.SIGKILL)
        stdout, stderr = p.communicate(timeout=90)
        ended = time.monotonic() - killed_at
    finally:
        if p.poll() is None:
            p.kill()
        _kill_all(ros_domain)
    assert p.returncode != 0
    report = json.loads(stdout)
    assert any(victim in e for e in report['errors']), report['errors']
    from smartbeam_ros.experiment import _RECORDER_DRAIN_S
    assert ended < 5.0 + 5.0 + _RECORDER_DRAIN_S  # step_timeout + the launcher's slack + the recorder's drain
    assert node_pids(ros_domain) == []
    if victim == 'recorder_node':
        assert report.get('truncated') or not (out / 'metadata.yaml').exists()
        r = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'reindex', str(out)],
                           capture_output=True, text=True, timeout=120)
        if r.returncode == 2 and 'invalid choice' in r.stderr:
            pytest.skip('smartbeam reindex is not part of this build')
        assert r.returncode == 0, r.stderr
    from rosbags.rosbag2 import Reader
    with Reader(str(out)) as reader:
        assert reader.message_count > 0
    a = subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', 'analyze', str(out), '--json'],
                       capture_output=True, text=True, timeout=120)
    run = json.loads(a.stdout)['runs'][0]
    assert run['complete'] is False and run['problems'] and a.returncode == 1


# ------------------------------------------------------------------ no orphans
def test_sigterm_of_smartbeam_run_stops_every_node(tmp_path, ros_domain):
    p = _cli('run', '--controller', 'pd', '--disturbance', 'sine', '--duration', '120', '--mode', 'realtime',
             '--out', str(tmp_path / 'long'), '--domain-id', str(ros_domain))
    try:
        up = _nodes_up(p, ros_domain)
        assert not up, up
        time.sleep(2.0)
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=60)
        assert p.returncode != 0
        assert _wait_gone(ros_domain, 10.0), _node_states(node_pids(ros_domain))
        assert not BagReader(str(tmp_path / 'long')).truncated  # closed by the recorder
    finally:
        if p.poll() is None:
            p.kill()
        _kill_all(ros_domain)


def test_nodes_exit_when_smartbeam_run_is_killed(tmp_path, ros_domain):
    p = _cli('run', '--controller', 'pd', '--disturbance', 'sine', '--duration', '120',
             '--out', str(tmp_path / 'long'), '--domain-id', str(ros_domain))
    try:
        up = _nodes_up(p, ros_domain)
        assert not up, up
        p.kill()  # SIGKILL: no chance to stop anything itself
        p.wait()
        assert _wait_gone(ros_domain, 15.0), _node_states(node_pids(ros_domain))
    finally:
        _kill_all(ros_domain)


# ------------------------------------------------------------------ logs
def test_keep_logs_leaves_no_temporary_directory(tmp_path, ros_domain):
    import glob
    import tempfile
    before = set(glob.glob(os.path.join(tempfile.gettempdir(), 'smartbeam_run_*')))
    p = _cli('run', '--controller', 'pd', '--disturbance', 'sine', '--duration', '0.2', '--out',
             str(tmp_path / 'b'), '--keep-logs', str(tmp_path / 'logs'), '--domain-id', str(ros_domain))
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert set(glob.glob(os.path.join(tempfile.gettempdir(), 'smartbeam_run_*'))) == before
    assert (tmp_path / 'logs' / 'plant_node.log').exists()


# ------------------------------------------------------------------ nothing lost under load
def test_nothing_lost_in_lockstep_with_cpu_hogs(tmp_path, ros_domain):
    hogs = [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(2)]
    try:
        p = _cli('run', '--controller', 'psmc_aac', '--disturbance', 'sine', '--duration', '1.5', '--out',
                 str(tmp_path / 'b'), '--json', '--domain-id', str(ros_domain))
        stdout, stderr = p.communicate(timeout=300)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
        _kill_all(ros_domain)
    report = json.loads(stdout)
    assert p.returncode == 0 and report['complete'] is True, (report['errors'], stderr[-500:])
    cfg = build_run_config('psmc_aac', 'sine', duration=1.5)
    ref, _ = simulate_config(cfg)
    assert_bag_equals_oracle(tmp_path / 'b', cfg)


# ------------------------------------------------------------------ back-pressure in lockstep
def _backpressure(role: str, n: int, domain: int) -> tuple[dict, dict]:
    """A keep-all publisher (``role``) and a reader that is stopped (SIGSTOP) while the first
    samples go out and resumed 1.5 s later: (publisher's account, reader's account)."""
    import threading
    from smartbeam_ros.graph import ros_env
    peer = os.path.join(os.path.dirname(__file__), 'backpressure_peer.py')
    env = ros_env(domain)
    reader = subprocess.Popen([sys.executable, peer, 'reader', str(n)], env=env, stdout=subprocess.PIPE,
                              text=True)
    pub = subprocess.Popen([sys.executable, peer, role, str(n)], env=env, stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True)
    resume = threading.Timer(1.5, lambda: os.kill(reader.pid, signal.SIGCONT))
    try:
        assert pub.stdout.readline().strip() == 'ready'
        os.kill(reader.pid, signal.SIGSTOP)
        resume.start()
        pub.stdin.write('go\n')
        pub.stdin.flush()
        sent = json.loads(pub.stdout.readline())
        if sent['failure'] is not None:
            return sent, {}   # the reader would wait for samples that are gone
        resume.join()
        return sent, json.loads(reader.stdout.readline() or '{}')
    finally:
        resume.cancel()
        for p in (pub, reader):
            try:
                os.kill(p.pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
            p.kill()
            p.wait()


def test_a_lockstep_publisher_waits_for_a_stopped_reader_instead_of_dropping(ros_domain):
    """Keep-all history fills with samples a reader has not acknowledged (5000 in Fast DDS);
    rclpy's bare publish then fails and the sample is gone (the fault, shown first); the
    nodes' publisher waits for room and loses nothing (the reader counts every sample)."""
    n = 6000
    sent, _ = _backpressure('raw', n, ros_domain)
    assert sent['failure'] is not None and sent['sent'] < n, sent
    sent, got = _backpressure('tagged', n, ros_domain)
    assert sent == {'sent': n, 'failure': None, 'dropped': 0}
    assert got == {'received': n, 'in_order': True}


# ------------------------------------------------------------------ a full disk
def _unshare_ok() -> str | None:
    probe = subprocess.run(['unshare', '-m', 'sh', '-c', 'mkdir -p /tmp/.sb_probe && mount -t tmpfs -o '
                            'size=64k tmpfs /tmp/.sb_probe && umount /tmp/.sb_probe'],
                           capture_output=True, text=True)
    return None if probe.returncode == 0 else (probe.stderr.strip() or 'unshare -m not permitted')


def test_the_recorder_on_a_full_disk_says_so_in_one_line_and_leaves_a_readable_bag(tmp_path, ros_domain):
    why = _unshare_ok()
    if why:
        print(f'skipped: {why}')
        pytest.skip(why)
    mnt = tmp_path / 'small'
    mnt.mkdir()
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    script = (f'mount -t tmpfs -o size=400k tmpfs {mnt} && '
              f'{sys.executable} -m smartbeam_ros.cli run --controller pd --disturbance sine --duration 20 '
              f'--out {mnt}/bag --json --domain-id {ros_domain} > {tmp_path}/out.json 2> {tmp_path}/err.txt; '
              f'echo $? > {tmp_path}/rc; {sys.executable} -c "import sys; from smartbeam_ros.bag import BagReader; '
              f'r = BagReader(sys.argv[1]); print(sum(r.message_counts.values()), r.truncated)" {mnt}/bag '
              f'> {tmp_path}/read.txt 2>&1')
    try:
        subprocess.run(['unshare', '-m', 'sh', '-c', script], env=env, timeout=300)
    finally:
        _kill_all(ros_domain)
    assert int((tmp_path / 'rc').read_text()) == 1
    err = (tmp_path / 'err.txt').read_text()
    assert 'No space left on device' in err and 'Traceback' not in err
    n, truncated = (tmp_path / 'read.txt').read_text().split()
    assert int(n) > 100 and truncated == 'True'


def test_strings_that_look_like_numbers_reach_the_nodes_as_strings(tmp_path):
    """A run id such as 27290e32 (8 hex digits) was written unquoted into the nodes' parameter
    file and read back by rcl as the float 2.729e+36: that run failed at start-up."""
    from smartbeam_ros.params import load_param_file
    from smartbeam_ros.topics import new_run_id, parse_sample_label, sample_label
    cfg = build_run_config('off', 'none', duration=0.1)
    path = str(tmp_path / 'p.yaml')
    cfg.write_node_params(path, {'plant_node': {'run_id': '27290e32'},
                                 'controller_node': {'controller_type': 'off'}})
    assert load_param_file(path, ['plant_node'])['run_id'] == '27290e32'
    assert load_param_file(path, ['controller_node'])['controller_type'] == 'off'
    for _ in range(100):
        run = new_run_id()
        assert isinstance(__import__('yaml').safe_load(run), str)
        assert parse_sample_label(sample_label(3, run)) == (3, run)


# ------------------------------------------------------------------ a run that says ok is right
def test_a_lockstep_run_is_checked_against_the_in_process_loop():
    from smartbeam_ros.experiment import oracle_mismatch
    cfg = build_run_config('pd', 'impulse', duration=0.3)
    sim, _ = simulate_config(cfg)
    assert oracle_mismatch(cfg, sim.q) is None
    q = sim.q.copy()
    q[123, 1] += 1e-9
    why = oracle_mismatch(cfg, q)
    assert why.startswith('the recorded run differs from the in-process loop of its configuration '
                          'from sample 123 on') and '1 samples' in why, why
    assert 'shape (299, 2)' in oracle_mismatch(cfg, sim.q[:-1])


def test_a_graph_that_ran_other_gains_than_its_configuration_is_not_ok(tmp_path, ros_domain):
    """Complete and recorded, but not the experiment it was given (a node that took another
    value than the run's): the run fails, naming the sample where it parts from the oracle
    (sample 2: Kd first acts on v_a(1), since the velocity estimate starts at 0)."""
    from smartbeam_ros.experiment import analyse, run_graph
    cfg = build_run_config('pd', 'impulse', duration=0.3)
    out = str(tmp_path / 'bag')
    result = run_graph(cfg, out, domain_id=ros_domain,
                       extra_params={'controller_node': {'pd.kd': [50.0, 50.0]}})
    assert result.ok, result.errors
    analyse(result, out)
    assert result.complete is True and not result.ok
    assert any(e.startswith('the recorded run differs from the in-process loop of its configuration '
                            'from sample 2 on') for e in result.errors), result.errors

"""Each node on its own: start-up, parameter service, malformed input.

A tester rclpy node in this process (own context, own domain) talks to node
processes started from their installed executables; every process is
stopped in a finally block.
"""
import math
import os
import subprocess
import sys

import pytest

import json

from ros_helpers import Proc, get_param, set_param, spin_until, tag_of, tagged, wait_node

from smartbeam_ros.locations import find_executable
from smartbeam_ros.runconfig import build_run_config

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(REPO, 'config')


START_CASES = [
    ('plant_node', []),
    ('plant_node', ['--params-file', f'{CONFIG}/beam.yaml', '--params-file', f'{CONFIG}/plant.yaml']),
    ('controller_node', []),
    ('controller_node', ['--params-file', f'{CONFIG}/beam.yaml',
                         '--params-file', f'{CONFIG}/controller_psmc_aac.yaml']),
    ('disturbance_node', []),
    ('disturbance_node', ['--params-file', f'{CONFIG}/disturbance_impulse_10n.yaml']),
    ('recorder_node', ['-p', 'output:=BAG']),
]


@pytest.mark.parametrize('exe,params', START_CASES)
def test_node_starts_and_stops_cleanly(exe, params, tester, ros_domain, tmp_path):
    params = [a.replace('BAG', str(tmp_path / 'bag')) for a in params]
    proc = Proc(exe, ['--ros-args'] + params, ros_domain, tmp_path)
    try:
        wait_node(tester, exe, proc)
        # The node is in the graph as soon as it exists; wait until it is set up.
        assert spin_until(tester, lambda: '[INFO]' in proc.text() or proc.popen.poll() is not None)
    finally:
        code = proc.stop()
    out = proc.text()
    assert code == 0, out[-800:]
    assert 'Traceback' not in out
    if exe == 'recorder_node':
        from smartbeam_ros.bag import BagReader
        assert not BagReader(str(tmp_path / 'bag')).truncated


def test_bad_parameter_at_start_is_one_line_exit_2(ros_domain, tmp_path):
    for args, word in ((['-p', 'pd.kd:=[-1.0]'], 'pd.kd'), (['-p', 'controller_type:=bogus'], 'controller_type'),
                       (['-p', 'beam.length:=1'], 'beam.length')):
        proc = Proc('controller_node', ['--ros-args'] + args, ros_domain, tmp_path)
        proc.popen.wait(timeout=60)
        out = proc.text().strip()
        assert proc.popen.returncode == 2, out
        assert len(out.splitlines()) == 1 and word in out and 'Traceback' not in out


def test_parameter_service_rejects_invalid_values(tester, ros_domain, tmp_path):
    proc = Proc('controller_node', ['--ros-args', '-p', 'controller_type:=psmc_aac'], ros_domain, tmp_path)
    try:
        wait_node(tester, 'controller_node', proc)
        r = set_param(tester, 'controller_node', 'pd.kd', [-1.0])
        assert not r.successful and 'pd.kd' in r.reason and '-1.0' in r.reason
        assert list(get_param(tester, 'controller_node', 'pd.kd')) == [100.0]
        r = set_param(tester, 'controller_node', 'controller_type', 'bogus')
        assert not r.successful and 'controller_type' in r.reason and 'psmc_aac' in r.reason
        assert get_param(tester, 'controller_node', 'controller_type') == 'psmc_aac'
        r = set_param(tester, 'controller_node', 'aac.beta', 0)
        assert not r.successful and 'aac.beta' in r.reason
        r = set_param(tester, 'controller_node', 'beam.length', 0.5)  # its model is fixed while running
        assert not r.successful
        r = set_param(tester, 'controller_node', 'pd.kp', [300.0, 200.0])
        assert r.successful, r.reason
        assert list(get_param(tester, 'controller_node', 'pd.kp')) == [300.0, 200.0]
        r = set_param(tester, 'controller_node', 'controller_type', 'off')
        assert r.successful, r.reason
    finally:
        assert proc.stop() == 0


def _array_pub(tester, topic):
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import data_qos
    return tester.create_publisher(Float64MultiArray, topic, data_qos())


def test_controller_drops_malformed_sensor_messages(tester, ros_domain, tmp_path):
    """Only tagged, finite, right-sized samples of its plant (here the tester) are answered;
    the reasons are in words, and a foreign publisher is named."""
    import rclpy
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import data_qos
    proc = Proc('controller_node', ['--ros-args', '-p', 'controller_type:=pd', '-p', 'peers.plant:=tester'],
                ros_domain, tmp_path)
    got = []
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    rogue = rclpy.create_node('rogue', context=ctx)
    try:
        wait_node(tester, 'controller_node', proc)
        pub = _array_pub(tester, '/beam/sensor_voltage')
        rogue_pub = rogue.create_publisher(Float64MultiArray, '/beam/sensor_voltage', data_qos())
        tester.create_subscription(Float64MultiArray, '/beam/actuator_voltage',
                                   lambda m: got.append((tag_of(m), list(m.data))), data_qos())
        assert spin_until(tester, lambda: pub.get_subscription_count() >= 1
                          and rogue_pub.get_subscription_count() >= 1
                          and tester.count_publishers('/beam/actuator_voltage') >= 1)
        bad = [tagged([1.0], 0, 'r1'), tagged([1.0, 2.0, 3.0], 1, 'r1'), tagged([math.nan, 0.0], 2, 'r1'),
               tagged([0.0, math.inf], 3, 'r1'), Float64MultiArray(data=[1.0, 2.0])]
        for msg in bad:
            pub.publish(msg)
        rogue_pub.publish(tagged([5.0, 5.0], 4, 'r1'))
        pub.publish(tagged([10.0, -5.0], 5, 'r1'))
        assert spin_until(tester, lambda: len(got) >= 1, 30.0)
        spin_until(tester, lambda: False, 1.0)  # anything else would arrive now
        assert len(got) == 1, got
        (k, run), v = got[0]
        assert (k, run) == (5, 'r1')  # the command answers the sample it was computed from
        assert all(math.isfinite(x) for x in v) and any(v)
    finally:
        rogue.destroy_node()
        ctx.try_shutdown()
        assert proc.stop() == 0
    out = proc.text()
    # One warning per kind (throttled per kind), each saying what was wrong in words.
    for reason in ('1 values, expected 2', 'value 0 is NaN', 'no sample tag',
                   'from foreign publisher /rogue'):
        assert reason in out, (reason, out[-2000:])


@pytest.mark.parametrize('wait', [False, True])
def test_controller_holds_its_first_sample_until_plant_and_recorder_have_matched(wait, tester, ros_domain,
                                                                                  tmp_path):
    """DDS matches a writer to a reader separately from the reader to the writer, and a sample
    published before the writer matched a reader never reaches it. Here the readers of the
    command (plant and recorder) and of the diagnostics appear 1 s after sample 0 came in.
    Without wait_for_recorder they never get sample 0 (the fault: a run under load lost its
    first 78 commands to the recorder); with it the controller waits for two readers of the
    command and one of the diagnostics, and each gets sample 0."""
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import data_qos
    proc = Proc('controller_node', ['--ros-args', '-p', 'controller_type:=pd', '-p', 'peers.plant:=tester',
                                    '-p', f'wait_for_recorder:={str(wait).lower()}'], ros_domain, tmp_path)
    try:
        wait_node(tester, 'controller_node', proc)
        pub = _array_pub(tester, '/beam/sensor_voltage')
        assert spin_until(tester, lambda: pub.get_subscription_count() >= 1)
        pub.publish(tagged([10.0, -5.0], 0, 'r1'))
        spin_until(tester, lambda: False, 1.0)
        got = {name: [] for name in ('plant', 'recorder', 'diagnostics')}
        for name, topic in (('plant', '/beam/actuator_voltage'), ('recorder', '/beam/actuator_voltage'),
                            ('diagnostics', '/beam/controller_diagnostics')):
            tester.create_subscription(Float64MultiArray, topic,
                                       lambda m, into=got[name]: into.append(tag_of(m)), data_qos())
        spin_until(tester, lambda: all(got.values()), 5.0)
        spin_until(tester, lambda: False, 0.5)   # anything else would arrive now
    finally:
        assert proc.stop() == 0
    if wait:
        assert got == {name: [(0, 'r1')] for name in got}, got
        assert 'publishing anyway' not in proc.text()
    else:
        assert got == {name: [] for name in got}, got


def test_plant_refuses_bad_and_foreign_inputs_and_never_applies_them(tester, ros_domain, tmp_path):
    """The tester plays controller and disturbance (the plant's configured peers); every answer
    is preceded by junk of its own and by plausible messages from a foreign node. The run
    completes, nothing bad or foreign is applied (the beam stays at rest: zero answers, h = 0),
    and the plant counts the refusals per reason and per source."""
    import rclpy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray
    from smartbeam_ros.qos import data_qos
    cfg = build_run_config('pd', 'none', duration=0.05)
    params = str(tmp_path / 'p.yaml')
    # start_settle: time for the plant's discovery to name the rogue node before sample 0
    cfg.write_node_params(params, {'plant_node': {'progress_interval': 0.0, 'peers.controller': 'tester',
                                                  'peers.disturbance': 'tester', 'run_id': 'r7',
                                                  'start_settle': 5.0}})
    act = _array_pub(tester, '/beam/actuator_voltage')
    dist = _array_pub(tester, '/beam/disturbance')
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    rogue = rclpy.create_node('rogue', context=ctx)
    rogue_act = rogue.create_publisher(Float64MultiArray, '/beam/actuator_voltage', data_qos())
    rogue_dist = rogue.create_publisher(Float64MultiArray, '/beam/disturbance', data_qos())
    states = []

    def on_sensor(msg):
        k, run = tag_of(msg)
        act.publish(tagged([math.nan, 1.0], k, run))
        act.publish(tagged([1.0], k, run))
        act.publish(Float64MultiArray(data=[1e308, 1e308]))       # no tag
        rogue_act.publish(tagged([90.0, -90.0], k, run))           # plausible, foreign
        act.publish(tagged([0.0, 0.0], k, run))

    def on_clock(msg):
        t_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        k = round(t_ns * 1000 / 1e9)
        dist.publish(tagged([math.inf], k, 'r7'))
        dist.publish(tagged([1.0, 2.0], k, 'r7'))
        rogue_dist.publish(tagged([7.0], k, 'r7'))
        dist.publish(tagged([0.0], k - 1, 'r7') if k else tagged([0.0], k, 'other-run'))
        dist.publish(tagged([0.0], k, 'r7'))

    tester.create_subscription(Float64MultiArray, '/beam/sensor_voltage', on_sensor, data_qos())
    tester.create_subscription(Clock, '/clock', on_clock, data_qos())
    tester.create_subscription(Float64MultiArray, '/beam/modal_state',
                               lambda m: states.append(list(m.data)), data_qos())
    proc = Proc('plant_node', ['--ros-args', '--params-file', params], ros_domain, tmp_path)
    try:
        assert spin_until(tester, lambda: proc.popen.poll() is not None, 90.0)
        spin_until(tester, lambda: len(states) >= 50, 5.0)
    finally:
        proc.stop()
        rogue.destroy_node()
        ctx.try_shutdown()
    out = proc.text()
    assert proc.popen.returncode == 0, out[-800:]
    stats = json.loads(next(l for l in out.splitlines() if l.startswith('stats '))[6:])
    assert stats['state'] == 'done' and stats['steps'] == 50
    assert len(states) == 50 and all(v == 0.0 for s in states for v in s)
    act_in, dist_in = stats['inputs']['/beam/actuator_voltage'], stats['inputs']['/beam/disturbance']
    assert act_in['foreign'] == {'/rogue': 50} and dist_in['foreign'] == {'/rogue': 50}
    assert act_in['refused']['non-finite'] == 50 and act_in['refused']['length'] == 50
    assert act_in['refused']['untagged'] == 50
    assert dist_in['refused']['non-finite'] == 50 and dist_in['refused']['length'] == 50
    assert dist_in['refused']['duplicate'] + dist_in['refused'].get('other run', 0) == 50


def test_help_lists_parameters_without_ros(tmp_path):
    for exe in ('plant_node', 'controller_node', 'disturbance_node', 'recorder_node', 'replay_node'):
        out = subprocess.run([find_executable(exe), '--help'], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and 'parameters:' in out.stdout, out.stderr


def test_disturbance_sends_ahead_of_the_clock_but_never_past_a_hold(tester, ros_domain, tmp_path):
    """Lockstep: from the tick of sample 0 the force goes out for samples 0 .. lookahead (20),
    stopping short of the plant's hold at 15; after the tick of the held sample (the plant
    resumed) the next values carry a parameter change made during the hold, from sample 15 on.
    Each value is h(t_k) of disturbance.Disturbance, each sample exactly once, in order."""
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray, String
    from smartbeam_ros.disturbance import Disturbance
    from smartbeam_ros.qos import data_qos, latched_qos
    from smartbeam_ros.simulation import sample_time_ns
    sine = {'disturbance.type': 'sine', 'disturbance.sine.amplitude': 0.5,
            'disturbance.sine.frequency': 20.0}
    proc = Proc('disturbance_node', ['--ros-args', '-p', 'peers.plant:=tester', '-p', 'lookahead:=20']
                + [a for k, v in sine.items() for a in ('-p', f'{k}:={v}')], ros_domain, tmp_path)
    got = []
    try:
        wait_node(tester, 'disturbance_node', proc)
        status = tester.create_publisher(String, '/beam/plant_status', latched_qos())
        clock = tester.create_publisher(Clock, '/clock', data_qos())
        tester.create_subscription(Float64MultiArray, '/beam/disturbance',
                                   lambda m: got.append((tag_of(m), m.data[0])), data_qos())
        assert spin_until(tester, lambda: clock.get_subscription_count() >= 1
                          and status.get_subscription_count() >= 1
                          and tester.count_publishers('/beam/disturbance') >= 1)
        status.publish(String(data=json.dumps({'state': 'running', 'run': 'r1', 'mode': 'lockstep',
                                               'rate': 1000.0, 'steps': 0, 'n_steps': 100,
                                               't0_wall_ns': 0, 'hold_before': [15]})))

        def tick(k):
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(sample_time_ns(k, 1000.0), 1_000_000_000)
            clock.publish(msg)
        tick(0)
        assert spin_until(tester, lambda: len(got) >= 15, 30.0)
        spin_until(tester, lambda: False, 1.0)   # anything past the hold would arrive now
        assert [k for (k, _), _ in got] == list(range(15))
        for k in range(1, 15):                   # ticks up to the hold send nothing past it
            tick(k)
        spin_until(tester, lambda: False, 1.0)
        assert len(got) == 15
        set_param(tester, 'disturbance_node', 'disturbance.sine.amplitude', 2.0)   # during the hold
        tick(15)
        assert spin_until(tester, lambda: len(got) >= 36, 30.0)
        spin_until(tester, lambda: False, 0.5)
    finally:
        assert proc.stop() == 0
    assert [tag for tag, _ in got] == [(k, 'r1') for k in range(36)]   # 15 .. 15 + lookahead
    before, after = Disturbance(sine), Disturbance(dict(sine, **{'disturbance.sine.amplitude': 2.0}))
    expected = [(before if k < 15 else after).value(sample_time_ns(k, 1000.0) * 1e-9) for k in range(36)]
    assert [v for _, v in got] == pytest.approx(expected, rel=0, abs=1e-15)
    assert 'in effect from sample 15: disturbance.sine.amplitude = 2.0' in proc.text()


def test_the_cpu_wakeup_latency_request_is_the_kernels_while_held_and_gone_after():
    """realtime: cpu_dma_latency 0 is a PM QoS request the kernel reports back through
    /dev/cpu_dma_latency while the plant holds it, and drops when released; where the device
    is not writable, the node says so in a warning and runs on."""
    import struct
    from smartbeam_ros.nodes.common import CpuWakeupLatency

    class Logger:
        def __init__(self):
            self.warnings = []

        def warning(self, text):
            self.warnings.append(text)

    class Node:
        logger = Logger()

        def get_logger(self):
            return self.logger

    def kernel_value():
        with open(CpuWakeupLatency.PATH, 'rb') as f:
            return struct.unpack('i', f.read(4))[0]

    node, request = Node(), CpuWakeupLatency()
    writable = os.access(CpuWakeupLatency.PATH, os.W_OK)
    before = kernel_value()
    assert request.hold(node, 0) is writable
    if writable:
        assert kernel_value() == 0 and node.logger.warnings == []
        request.release()
        assert kernel_value() == before
    else:
        assert 'realtime: not applied: cpu_dma_latency 0' in node.logger.warnings[0]
    assert request.hold(node, -1) is False   # -1: the system is left as it is
    assert kernel_value() == before
    request.PATH = '/proc/self'              # a path nobody can write a request to
    assert request.hold(node, 0) is False and 'not applied' in node.logger.warnings[-1]


_SLACK_CHILD = """
import os, sys
from smartbeam_ros.nodes import common
if sys.argv[1] == 'tighten':
    common.tighten_timer_slack()
if sys.argv[1] == 'fifo_drop':
    common.tighten_timer_slack()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        print('no-fifo', flush=True)
    else:
        print('fifo', common.timer_slack_ns(), flush=True)
        common._to_normal_scheduling()   # what SIGXCPU does
print('ready', common.timer_slack_ns(), flush=True)
sys.stdin.read()
"""


def test_timer_slack_one_nanosecond_as_the_kernel_reports_it_also_after_a_fifo_drop():
    """The real-time plant's loop thread asks for 1 ns of timer slack: read by this process
    from /proc/<pid>/timerslack_ns (the kernel's value for the child's main thread). A thread
    leaving SCHED_FIFO (where the kernel gives it none) gets the kernel's default back unless
    the node asks again, which it does when it drops FIFO."""
    def child(mode):
        p = subprocess.Popen([sys.executable, '-c', _SLACK_CHILD, mode], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
        lines = []
        while not lines or not lines[-1].startswith('ready'):
            lines.append(p.stdout.readline().strip())
            assert lines[-1], f'child {mode} ended early'
        with open(f'/proc/{p.pid}/timerslack_ns') as f:
            kernel = int(f.read())
        p.communicate('')
        return lines, kernel

    lines, default = child('plain')
    assert lines == [f'ready {default}']          # the module itself changes nothing
    lines, kernel = child('tighten')
    assert kernel == 1 and lines == ['ready 1']
    lines, kernel = child('fifo_drop')
    if lines[0] == 'no-fifo':                      # without CAP_SYS_NICE: nothing to drop
        assert kernel == 1
    else:
        assert lines == ['fifo 0', 'ready 1'] and kernel == 1


def test_publish_lateness_is_against_each_samples_nominal_time():
    """RealtimeLoopStats: sample k is due at t0 + k T; hand-made publication times."""
    from smartbeam_ros.steps import RealtimeLoopStats
    stats = RealtimeLoopStats(10, max_age=2)
    t0, T = 5_000_000, 1_000_000
    stats.start(t0, T)
    late_us = [12, 30, 7, 950, 18]
    for k, late in enumerate(late_us):
        stats.published(k, t0 + k * T + late * 1000)
    out = stats.summary(5, 1000.0)
    assert out['publish_late_us_p50'] == 18
    assert out['publish_late_us_max'] == 950
    assert out['publish_late_us_p99'] == pytest.approx(30 + 0.96 * (950 - 30))   # 4 gaps: 99 % at 3.96
    assert 'publish_late_us_p50' not in RealtimeLoopStats(10, 2).summary(0, 1000.0)


# ------------------------------------------------------------------ between runs
def _idle_spinner_node(domain):
    """A node served by FastSpinner as the nodes are: one hot subscription, its parameter
    services, a timer; in a context of its own."""
    import rclpy
    from std_msgs.msg import Float64
    from smartbeam_ros.nodes.common import FastSpinner
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('served', context=ctx)
    sub = node.create_subscription(Float64, '/hot', lambda msg: None, 10)
    return ctx, node, FastSpinner(node, [sub])


def _spin_once_in_thread(spinner, timeout):
    import threading
    t = threading.Thread(target=spinner.spin_once, args=(timeout,), daemon=True)
    t.start()
    return t


def test_an_idle_node_answers_a_service_call_without_waiting_out_its_wait(tester, ros_domain):
    """Between runs no hot message wakes a node: its services must (a graph that stays up
    made 6-8 calls per run, each waiting up to 50-100 ms for the wait to time out)."""
    from rcl_interfaces.srv import ListParameters
    ctx, node, spinner = _idle_spinner_node(ros_domain)
    try:
        client = tester.create_client(ListParameters, '/served/list_parameters')
        assert spin_until(tester, client.service_is_ready, 30.0)
        spinner.spin_once(0.0)       # the first wait, before any request
        waiting = _spin_once_in_thread(spinner, 120.0)
        future = client.call_async(ListParameters.Request())
        assert spin_until(tester, future.done, 30.0), 'the idle node did not answer within 30 s'
        waiting.join(30.0)
        assert not waiting.is_alive(), 'the request was answered but did not end the wait'
        assert 'use_sim_time' in future.result().result.names
    finally:
        spinner.destroy()
        node.destroy_node()
        ctx.try_shutdown()


def test_an_idle_node_runs_its_timers_when_they_are_due(ros_domain):
    """A timer of an idle node (the recorder's readiness check) is due: the wait ends then,
    not at its timeout."""
    import threading
    ctx, node, spinner = _idle_spinner_node(ros_domain)
    fired = threading.Event()
    timer = node.create_timer(0.2, fired.set)
    try:
        spinner.spin_once(0.0)
        waiting = _spin_once_in_thread(spinner, 120.0)
        waiting.join(30.0)
        assert not waiting.is_alive(), 'a 0.2 s timer did not end a 120 s wait within 30 s'
        assert fired.is_set()
    finally:
        node.destroy_timer(timer)
        spinner.destroy()
        node.destroy_node()
        ctx.try_shutdown()


_FIFO_CHILD = '''
import os, sys, time
from smartbeam_ros.nodes import common
class Log:
    def info(self, m): print('log', m, flush=True)
    warning = error = info
class Node:
    def get_logger(self): return Log()
assert common.apply_realtime_priority(Node(), 1)
print('policy', os.sched_getscheduler(0), flush=True)
# healthy: short work, then a block at every "sample", for 1.5 s
end = time.monotonic() + 1.5
while time.monotonic() < end:
    t = time.monotonic()
    while time.monotonic() - t < 2e-4:
        pass
    time.sleep(5e-4)
print('healthy', len(common.FIFO_DROPPED), os.sched_getscheduler(0), flush=True)
if sys.argv[1] == 'python':
    end = time.monotonic() + 30
    while not common.FIFO_DROPPED and time.monotonic() < end:
        pass   # a runaway in bytecode: the SIGXCPU handler runs
    print('runaway', len(common.FIFO_DROPPED), os.sched_getscheduler(0), flush=True)
else:
    sum(range(10 ** 13))   # a runaway in C holding the GIL: no handler can run
    print('survived', flush=True)
'''


@pytest.mark.parametrize('where', ['python', 'c'])
def test_a_runaway_sched_fifo_node_gives_the_machine_back(where):
    """A node under SCHED_FIFO whose thread stops blocking (a loop that cannot keep up, the
    middleware spinning) once took 95 % of both cores for minutes: the recorder, the launcher
    and SIGTERM starved. A loop that blocks at every sample keeps SCHED_FIFO; a runaway in
    Python drops to normal scheduling and says why; one in C that holds the GIL is killed by
    the kernel at RLIMIT_RTTIME's hard limit."""
    from smartbeam_ros.nodes.common import RT_RUNAWAY_HARD_US
    p = subprocess.run([sys.executable, '-c', _FIFO_CHILD, where], capture_output=True, text=True,
                       timeout=120, env={**os.environ, 'PYTHONUNBUFFERED': '1'})
    lines = p.stdout.splitlines()
    assert f'policy {os.SCHED_FIFO}' in lines, (p.stdout, p.stderr)
    assert f'healthy 0 {os.SCHED_FIFO}' in lines, (p.stdout, p.stderr)
    if where == 'python':
        assert p.returncode == 0, (p.stdout, p.stderr)
        assert f'runaway 1 {os.SCHED_OTHER}' in lines, (p.stdout, p.stderr)
        assert any('realtime: SCHED_FIFO dropped: a thread ran 0.5 s without blocking' in l for l in lines)
    else:
        assert RT_RUNAWAY_HARD_US <= 5_000_000
        assert p.returncode == -9 and 'survived' not in lines, (p.returncode, p.stdout, p.stderr)

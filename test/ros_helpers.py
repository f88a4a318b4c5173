"""Helpers for tests that talk to node processes (see conftest.py for the tester fixture)."""
import signal
import subprocess
import time

from smartbeam_ros.graph import ros_env
from smartbeam_ros.locations import find_executable


class Proc:
    def __init__(self, exe, args, domain, tmp_path):
        self.log = open(tmp_path / f'{exe}.log', 'w+')
        self.popen = subprocess.Popen([find_executable(exe)] + args, env=ros_env(domain),
                                      stdout=self.log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)

    def text(self):
        self.log.flush()
        self.log.seek(0)
        return self.log.read()

    def stop(self):
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        return self.popen.returncode


def spin_until(node, cond, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        node.executor_.spin_once(timeout_sec=0.05)
    return cond()


def wait_node(tester, name, proc, timeout=30.0):
    ok = spin_until(tester, lambda: name in tester.get_node_names() or proc.popen.poll() is not None,
                    timeout)
    assert ok and proc.popen.poll() is None, proc.text()[-800:]


def tagged(data, k, run, label='x'):
    """A Float64MultiArray carrying ``data`` and the sample tag of sample k of run ``run``."""
    from smartbeam_ros.msgs import make_array
    from smartbeam_ros.topics import sample_label
    return make_array(data, [(label, len(data), len(data)), (sample_label(k, run), 1, 1)])


def tag_of(msg):
    """(k, run) of a received Float64MultiArray's sample tag, or None."""
    from smartbeam_ros.topics import parse_sample_label
    return parse_sample_label(msg.layout.dim[-1].label) if msg.layout.dim else None


LOCKSTEP = {'controller_node': {'use_sim_time': True}, 'disturbance_node': {'use_sim_time': True},
            'plant_node': {'wait_for_recorder': True, 'progress_interval': 0.05},
            'recorder_node': {'use_sim_time': True}}


def start_graph(cfg, tmp_path, domain, extra):
    params = str(tmp_path / 'params.yaml')
    cfg.write_node_params(params, extra)
    from smartbeam_ros.graph import Graph
    graph = Graph(ros_env(domain), str(tmp_path))
    args = ['--ros-args', '--params-file', params]
    lines = []
    graph.start('recorder_node', args, 'recorder_node')
    graph.start('controller_node', args, 'controller_node')
    graph.start('disturbance_node', args, 'disturbance_node')
    plant = graph.start('plant_node', args, 'plant_node', on_line=lines.append)
    return graph, plant, lines, args


def wait_progress(lines, k, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in list(lines):
            if line.startswith('progress ') and int(line.split()[1].split('/')[0]) >= k:
                return
        time.sleep(0.05)
    raise AssertionError(f'plant did not reach step {k}: {lines[-3:]}')


def set_param(tester, node_name, name, value):
    """One SetParameters call from the tester node; the SetParametersResult."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    client = tester.create_client(SetParameters, f'/{node_name}/set_parameters')
    assert spin_until(tester, lambda: client.service_is_ready())
    future = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
    assert spin_until(tester, future.done)
    tester.destroy_client(client)
    return future.result().results[0]


def get_param(tester, node_name, name):
    """One GetParameters call from the tester node; the value as Python."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    client = tester.create_client(GetParameters, f'/{node_name}/get_parameters')
    assert spin_until(tester, lambda: client.service_is_ready())
    future = client.call_async(GetParameters.Request(names=[name]))
    assert spin_until(tester, future.done)
    tester.destroy_client(client)
    return parameter_value_to_python(future.result().values[0])


def assert_bag_equals_oracle(bag, cfg):
    """The recorded modal state of ``bag``, sample by sample (by its tags: a message held until
    discovery named its publisher is written later in the file, with its receive time), equals
    the in-process loop of ``cfg`` to 1e-12."""
    import numpy as np
    from smartbeam_ros import topics
    from smartbeam_ros.bag import BagReader
    from smartbeam_ros.experiment import simulate_config
    ms = BagReader(str(bag)).tagged([topics.MODAL_STATE])[topics.MODAL_STATE]
    order = np.argsort(ms.k, kind='stable')
    assert ms.k[order].tolist() == list(range(cfg.n_steps)), 'every sample once'
    state = ms.data[order]
    sim, _ = simulate_config(cfg)
    assert state.shape == (cfg.n_steps, 2 * sim.q.shape[1])
    assert np.max(np.abs(state - np.hstack([sim.q, sim.qdot]))) <= 1e-12

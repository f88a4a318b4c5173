"""Start the four nodes as separate processes, as `ros2 run` would, and supervise them.

Executables are looked up the way `ros2 run smartbeam_ros <exe>` does: the
first prefix on AMENT_PREFIX_PATH whose ament index lists smartbeam_ros, then
``<prefix>/lib/smartbeam_ros/<exe>``; without such a prefix (the development
venv), ``<sys.prefix>/lib/smartbeam_ros/<exe>`` where the editable install
puts them. Every process this module starts is stopped by it: on success, on
a node's failure, on timeout and on Ctrl-C (SIGINT first, SIGKILL after a
grace period), and only those processes, by their pid.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field

from .params import ConfigError
from .runconfig import (CONTROLLER_NODE, DISTURBANCE_NODE, PLANT_NODE, RECORDER_NODE, RunConfig)

PACKAGE = 'smartbeam_ros'


def find_executable(name: str) -> str:
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in prefixes:
        marker = os.path.join(prefix, 'share', 'ament_index', 'resource_index', 'packages', PACKAGE)
        exe = os.path.join(prefix, 'lib', PACKAGE, name)
        if os.path.isfile(marker) and os.access(exe, os.X_OK):
            return exe
    exe = os.path.join(sys.prefix, 'lib', PACKAGE, name)
    if os.access(exe, os.X_OK):
        return exe
    found = shutil.which(name)
    if found:
        return found
    raise ConfigError(f'executable {name} of {PACKAGE} not found (looked in AMENT_PREFIX_PATH '
                      f'and {os.path.join(sys.prefix, "lib", PACKAGE)}); install the package first')


def ros_env(domain_id: int | None = None) -> dict[str, str]:
    env = dict(os.environ)
    # Loopback unless the user chose otherwise: never multicast on the network.
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log_path: str
    lines: list = field(default_factory=list)

    def tail(self, n: int = 5) -> str:
        try:
            with open(self.log_path, encoding='utf-8', errors='replace') as f:
                text = f.read().strip().splitlines()
        except OSError:
            return ''
        return ' | '.join(text[-n:])


class Graph:
    """A supervised set of node processes."""

    def __init__(self, env: dict[str, str], log_dir: str):
        self.env = env
        self.log_dir = log_dir
        self.procs: list[Proc] = []

    def start(self, exe: str, node_args: list[str], name: str | None = None,
              on_line=None) -> Proc:
        name = name or exe
        log_path = os.path.join(self.log_dir, f'{name}.log')
        log = open(log_path, 'w', encoding='utf-8')
        cmd = [find_executable(exe)] + node_args
        popen = subprocess.Popen(cmd, env=self.env, stdout=subprocess.PIPE if on_line else log,
                                 stderr=log, stdin=subprocess.DEVNULL, text=True,
                                 start_new_session=True)
        proc = Proc(name, popen, log_path)
        self.procs.append(proc)
        if on_line:
            def pump():
                for line in popen.stdout:
                    log.write(line)
                    log.flush()
                    on_line(line.rstrip('\n'))
            threading.Thread(target=pump, daemon=True).start()
        return proc

    def failed(self) -> list[Proc]:
        return [p for p in self.procs if p.popen.poll() not in (None, 0)]

    def stop(self, procs=None, grace: float = 5.0) -> None:
        procs = [p for p in (procs or self.procs) if p.popen.poll() is None]
        for p in procs:
            try:
                p.popen.send_signal(signal.SIGINT)
            except ProcessLookupError:
                pass
        end = time.monotonic() + grace
        for p in procs:
            try:
                p.popen.wait(timeout=max(end - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait()


def run_graph(cfg: RunConfig, out_dir: str, domain_id: int | None = None,
              timeout: float | None = None, progress=None, extra_params: dict | None = None,
              keep_logs: str | None = None, realtime_priority: int = 20) -> dict:
    """Run one experiment through the ROS graph; returns a status dict.

    Raises ConfigError for set-up problems; node failures are reported in the
    returned dict (``ok`` False, ``errors`` one line per failing node).
    """
    if cfg.duration <= 0:
        raise ConfigError(f'duration {cfg.duration!r} is invalid; allowed: > 0 s for a recorded run')
    lockstep = cfg.mode == 'lockstep'
    work = tempfile.mkdtemp(prefix='smartbeam_run_')
    params_file = os.path.join(work, 'params.yaml')
    run_config = cfg.to_dict('graph')
    # Real time must never block on a slow or dead subscriber: bounded queues (1 s).
    qos_depth = 0 if lockstep else max(int(cfg.sample_rate), 10)
    # In real time the loop's two ends get SCHED_FIFO where the machine allows
    # it, so the recorder and the rest of the machine cannot delay a command.
    priority = 0 if lockstep else realtime_priority
    extra = {
        PLANT_NODE: {'wait_for_recorder': True, 'progress_interval': 0.2,
                     'use_sim_time': False, 'qos_depth': qos_depth, 'realtime_priority': priority},
        CONTROLLER_NODE: {'use_sim_time': lockstep, 'qos_depth': qos_depth,
                          'realtime_priority': priority},
        DISTURBANCE_NODE: {'use_sim_time': lockstep, 'trigger': 'clock' if lockstep else 'timer',
                           'publish_rate': cfg.sample_rate, 'qos_depth': qos_depth},
        RECORDER_NODE: {'use_sim_time': lockstep, 'output': os.path.abspath(out_dir),
                        'run_config': json.dumps(run_config), 'qos_depth': qos_depth},
    }
    for node, values in (extra_params or {}).items():
        extra.setdefault(node, {}).update(values)
    cfg.write_node_params(params_file, extra)
    env = ros_env(domain_id)
    if keep_logs:
        os.makedirs(keep_logs, exist_ok=True)
    graph = Graph(env, keep_logs or work)
    n_steps = cfg.n_steps
    state = {'k': 0}

    def on_plant_line(line: str):
        if line.startswith('stats '):
            try:
                state['stats'] = json.loads(line[6:])
            except ValueError:
                pass
        elif line.startswith('progress '):
            try:
                state['k'] = int(line.split()[1].split('/')[0])
            except (IndexError, ValueError):
                return
            if progress:
                progress(state['k'], n_steps)

    args = ['--ros-args', '--params-file', params_file]
    started = time.monotonic()
    result = {'ok': False, 'errors': [], 'bag': out_dir, 'steps': 0, 'wall_time_s': None}
    if timeout is None:
        timeout = 60.0 + (cfg.duration * (3.0 if not lockstep else 1.0)) + n_steps / 300.0
    interrupted = False
    finished = set()   # procs still running when a completed run was wound down
    try:
        recorder = graph.start('recorder_node', args, RECORDER_NODE)
        graph.start('controller_node', args, CONTROLLER_NODE)
        graph.start('disturbance_node', args, DISTURBANCE_NODE)
        plant = graph.start('plant_node', args, PLANT_NODE, on_line=on_plant_line)
        deadline = started + timeout
        while plant.popen.poll() is None:
            bad = [p for p in graph.failed() if p is not plant]
            if bad or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        # The recorder drains and closes by itself after the plant's final status.
        while recorder.popen.poll() is None and plant.popen.poll() is not None \
                and time.monotonic() < deadline + 15.0:
            if graph.failed():
                break
            time.sleep(0.05)
        if time.monotonic() > deadline:
            result['errors'].append(f'run did not finish within {timeout:.0f} s')
        elif plant.popen.poll() == 0 and recorder.popen.poll() == 0:
            finished = {p.name for p in graph.procs if p.popen.poll() is None}
    except KeyboardInterrupt:
        interrupted = True
        result['errors'].append('interrupted')
    finally:
        graph.stop()
    result['wall_time_s'] = time.monotonic() - started
    result['steps'] = state['k']
    result['plant_stats'] = state.get('stats')
    result['warnings'] = []
    for p in graph.procs:
        code = p.popen.returncode
        if code == 0:
            continue
        if p.name in finished:
            # The plant completed and the recorder closed a complete bag before
            # this node was asked to stop: a failure to shut down cleanly does
            # not touch the run's data, but it is reported.
            if code not in (-signal.SIGINT, 130):
                result['warnings'].append(f'{p.name} did not shut down cleanly after the run '
                                          f'(exit {code}); the bag is complete')
            continue
        # Nodes we stopped with SIGINT exit 0 (or -SIGINT if they were not yet spinning).
        if code not in (-signal.SIGINT, 130) or p.name in (PLANT_NODE, RECORDER_NODE):
            result['errors'].append(f'{p.name} exited with {code}: {p.tail(3)}')
    result['ok'] = not result['errors'] and not interrupted
    result['logs'] = keep_logs or work
    if result['ok'] and not keep_logs:
        shutil.rmtree(work, ignore_errors=True)
    return result

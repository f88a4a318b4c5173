"""A graph that stays up: the four nodes started once, many runs on them (application layer).

The run protocol (docs/graph.md, and the topic contract in docs/plant-contract.md):

1. every node is alive (its parameter services answer; a process this
   module started has not exited) - else the run does not start;
2. the run's values go to each node through its standard parameter service,
   atomically: the controller's law and gains, the disturbance's force, the
   plant's run settings (``run_id``, ``duration``, ``hold_before``, its
   amplifier and sensor stage), the recorder's ``output`` and ``run_config``;
3. ``recorder_node`` is activated (lifecycle) and reports ``ready <run id>``;
4. ``plant_node`` is activated: it resets the beam to rest and runs; the
   controller resets at the first sample of the new run id; the run's events
   are applied as in a one-shot run (``timed.EventDriver``);
5. the plant announces the end of the run (its final status carries the run
   id) and returns to inactive; the recorder drains, closes the bag, reports
   ``closed <run id> complete|incomplete`` and returns to inactive.

Every status carries the run id, so the latched status of one run is never
read as the next run's. A run that needs a read-only parameter (mode, sample
rate, the beam, the node loops) other than the graph's restarts the graph
when this module started it; an attached graph refuses it, naming the
parameter. The same protocol serves ``smartbeam up`` + ``smartbeam run
--attach`` and the study runner.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time

from .node_params import (CONTROLLER_NODE, DISTURBANCE_NODE, PLANT_BETWEEN_RUNS, PLANT_NODE,
                          RECORDER_NODE, node_table)
from .params import ConfigError
from .runconfig import RunConfig

NODES = (PLANT_NODE, CONTROLLER_NODE, DISTURBANCE_NODE, RECORDER_NODE)
_READY_S = 30.0          # the recorder's 'ready' after activate (discovery of a new graph)
_CLOSE_S = 20.0          # the recorder's 'closed' after the plant's end
_INACTIVE_S = 10.0       # plant and recorder back to inactive after the run before
_SLACK_S = 5.0
_ATTACH_S = 30.0         # attach: how long each node may take to appear
# Set by the launcher per graph, not by the run: not compared between runs.
_LAUNCHER_OWNED = {'use_sim_time', 'qos_depth', 'realtime_priority', 'trigger', 'autostart',
                   'progress_interval', 'stability.plant_model', 'stability.allow_unstable',
                   'wait_for_recorder', 'output', 'run_config', 'run_id', 'hold_before', 'release'}


def structural(cfg: RunConfig) -> dict[str, dict]:
    """Each node's read-only values of a run: what a running graph cannot change."""
    out = {}
    for node in (PLANT_NODE, CONTROLLER_NODE, DISTURBANCE_NODE):
        table = node_table(node)
        out[node] = {name: cfg.views[node][name] for name, spec in table.items()
                     if spec.read_only and name not in _LAUNCHER_OWNED and name in cfg.views[node]}
    return out


def run_values(cfg: RunConfig, run_id: str, out_dir: str) -> dict[str, dict]:
    """What each node takes, before a run, through its parameter service."""
    from .controllers import CONTROLLER_PARAMS
    from .disturbance import DISTURBANCE_PARAMS
    from .simulation import PLANT_IO_PARAMS
    lockstep = cfg.mode == 'lockstep'
    run_config = cfg.to_dict('graph')
    run_config['run_id'] = run_id
    plant = {k: v for k, v in cfg.plant.items() if k in PLANT_BETWEEN_RUNS or k in PLANT_IO_PARAMS}
    plant.update(run_id=run_id, wait_for_recorder=True,
                 hold_before=sorted({c.k for c in cfg.events}) if lockstep and cfg.events else [-1])
    return {
        CONTROLLER_NODE: {k: v for k, v in cfg.controller_params.items() if k in CONTROLLER_PARAMS},
        DISTURBANCE_NODE: {k: v for k, v in cfg.disturbance_params.items() if k in DISTURBANCE_PARAMS},
        PLANT_NODE: plant,
        RECORDER_NODE: {'output': os.path.abspath(out_dir), 'run_config': json.dumps(run_config)},
    }


class LiveGraph:
    """The four nodes of a graph that stays up, started here (``start``) or found running
    (``attach``); ``run`` runs one experiment on them."""

    def __init__(self, domain_id: int | None = None, keep_logs: str | None = None,
                 realtime_priority: int = 20, allow_unstable: bool = False):
        self.domain_id = domain_id
        self.keep_logs = keep_logs
        self.realtime_priority = realtime_priority
        self.allow_unstable = allow_unstable
        self.graph = None              # graph.Graph when this module started the nodes
        self.base: RunConfig | None = None
        self.client = None
        self.starts = 0                # node processes started, over the graph's life
        self.start_times: list[float] = []   # s from starting the processes to all answering
        self.work = None
        self._plant_lines: list[str] = []

    # ------------------------------------------------------------ life
    def start(self, cfg: RunConfig) -> None:
        """Start the four nodes with ``cfg``'s read-only values, inactive, and wait for them."""
        from .experiment import node_parameters
        from .graph import Graph, ros_env
        if self.graph is not None:
            self.stop()
        began = time.monotonic()
        self.work = tempfile.mkdtemp(prefix='smartbeam_graph_')
        log_dir = self.keep_logs or self.work
        if self.keep_logs:
            os.makedirs(self.keep_logs, exist_ok=True)
        extra = node_parameters(cfg, os.path.join(self.work, 'unused'), 'rinit0000',
                                self.allow_unstable, self.realtime_priority)
        extra[PLANT_NODE].update(autostart=False, duration=cfg.duration)
        extra[RECORDER_NODE].update(autostart=False, output='', run_config='')
        params_file = os.path.join(self.work, 'params.yaml')
        cfg.write_node_params(params_file, extra)
        self.graph = Graph(ros_env(self.domain_id), log_dir)
        args = ['--ros-args', '--params-file', params_file]
        self._plant_lines = []
        for node in (RECORDER_NODE, CONTROLLER_NODE, DISTURBANCE_NODE):
            self.graph.start(node, args, node)
        self.graph.start(PLANT_NODE, args, PLANT_NODE, on_line=self._plant_lines.append)
        self.starts += 4
        self.base = cfg
        self._connect()
        self._wait_claimed(30.0 + _SLACK_S)
        try:
            self.client.wait_for_all(NODES, 30.0 + _SLACK_S)
        except ConfigError:
            dead = self._dead()
            self.stop()
            raise ConfigError('the graph did not come up: ' + (dead or 'a node did not answer')) from None
        self.start_times.append(time.monotonic() - began)

    def _wait_claimed(self, timeout: float) -> None:
        """Until each node started here holds its name in the domain (claims): the
        graph's names answering is no proof, a graph already up on the domain answers to
        them too. ConfigError naming the nodes that refused to start."""
        from .claims import claims_possible, holder_pid
        if not claims_possible():
            return   # the nodes say so in their logs; the services are all there is to wait on
        domain = int(self.graph.env.get('ROS_DOMAIN_ID') or 0)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            dead = self._dead()
            if dead:
                self.stop()
                raise ConfigError(f'the graph did not come up: {dead}')
            if all(holder_pid(domain, '/' + p.name) == p.popen.pid for p in self.graph.procs):
                return
            time.sleep(0.05)

    def attach(self, cfg: RunConfig) -> None:
        """Use nodes started elsewhere (smartbeam up, ros2 run); ConfigError naming a missing
        node or a read-only value that differs from the run's."""
        self._connect()
        # `smartbeam up &` just before: the nodes may still be starting (discovery).
        self.client.wait_for_all(NODES, _ATTACH_S)
        have = {}
        for node, wanted in structural(cfg).items():
            have = self.client.get_parameters(node, list(wanted))
            for name, value in wanted.items():
                if have.get(name) != value:
                    raise ConfigError(f'the running {node} has {name} = {have.get(name)!r}, this run '
                                      f'needs {value!r} (read-only on a running graph); allowed: '
                                      'restart the graph with it (smartbeam up ...)')
        self.base = cfg

    def _connect(self) -> None:
        if self.client is None:
            from .rosclient import GraphClient
            self.client = GraphClient('smartbeam_session', self.domain_id)
            self.client.watch_status()
            from .node_params import FIFO_DROPPED_LOG, REALTIME_NOT_APPLIED_LOG
            self.client.watch_log(FIFO_DROPPED_LOG, REALTIME_NOT_APPLIED_LOG)

    def stop(self) -> None:
        from .experiment import _stop_in_order
        if self.graph is not None:
            _stop_in_order(self.graph)
            self.graph = None
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.work and not self.keep_logs:
            shutil.rmtree(self.work, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def _dead(self) -> str | None:
        if self.graph is None:
            return None
        dead = [p for p in self.graph.procs if p.popen.poll() is not None]
        if not dead:
            return None
        return '; '.join(f'{p.name} exited with {p.popen.returncode} ({p.tail(2)})' for p in dead)

    def needs_restart(self, cfg: RunConfig) -> str | None:
        """Why ``cfg`` cannot run on this graph (a read-only value differs), or None."""
        if self.base is None:
            return 'not started'
        now, want = structural(self.base), structural(cfg)
        for node in want:
            for name, value in want[node].items():
                if now[node].get(name) != value:
                    return f'{node} {name} = {value!r} (the graph has {now[node].get(name)!r})'
        return None

    # ------------------------------------------------------------ one run
    def run(self, cfg: RunConfig, out_dir: str, progress=None):
        """One experiment on the graph, recorded in ``out_dir`` (a path that does not exist yet,
        or an empty directory) and analysed: an experiment.ExperimentResult."""
        from .experiment import ExperimentResult, analyse
        from .topics import new_run_id
        if cfg.duration <= 0:
            raise ConfigError(f'duration {cfg.duration!r} is invalid; allowed: > 0 s for a recorded run')
        why = self.needs_restart(cfg)
        if why and self.graph is not None:
            self.start(cfg)            # the graph this module started: restarted with the run's values
        elif why:
            raise ConfigError(f'this run needs {why}, a read-only value of the running graph; '
                              'allowed: restart the graph with it (smartbeam up ...)')
        run_id = new_run_id()
        result = ExperimentResult(config=cfg, execution='graph', bag=out_dir, run_id=run_id)
        started = time.monotonic()
        if self.client is not None:
            self.client.marked.clear()   # the nodes say it again at the run's start
        try:
            self._run(cfg, out_dir, run_id, result, progress)
        except KeyboardInterrupt:
            result.errors.append('interrupted')
            self._abort()
        result.wall_time_s = time.monotonic() - started
        # A node that runs without the real-time scheduling it was given (never applied, or
        # SCHED_FIFO given up) runs every later run of the graph without it too: from the logs
        # of the nodes started here, and from /rosout for nodes started elsewhere (each node
        # says it again at every run's start: nodes.common.remind_scheduling).
        from .graph import scheduling_findings
        found = scheduling_findings(self.graph.procs) if self.graph is not None else {}
        for node, lines in (self.client.marked if self.client is not None else {}).items():
            for line in lines:
                if line not in found.setdefault(node, []):
                    found[node].append(line)
        result.warnings += [f'{node}: {line}' for node, lines in sorted(found.items())
                            if node in NODES for line in lines]
        result.ok = not result.errors
        if result.ok:
            t0 = time.monotonic()
            analyse(result, out_dir)
            result.timing['analysis'] = time.monotonic() - t0
        return result

    def _abort(self) -> None:
        for node in (PLANT_NODE, RECORDER_NODE):
            try:
                if self.client.get_state(node, 2.0) == 'active':
                    self.client.change_state(node, 'deactivate', 5.0)
            except (ConfigError, Exception):  # noqa: BLE001 - best effort: the nodes stop themselves too
                pass

    def _run(self, cfg: RunConfig, out_dir: str, run_id: str, result, progress) -> None:
        client = self.client
        dead = self._dead()
        if dead:
            result.errors.append(f'the graph is down: {dead}; the run was not started')
            return
        mark = time.monotonic()
        timing = result.timing

        def lap(name):
            nonlocal mark
            now = time.monotonic()
            timing[name] = now - mark
            mark = now

        try:
            client.wait_for_all(NODES, 5.0)
        except ConfigError as exc:
            result.errors.append(f'{exc}; the run was not started')
            return
        lap('alive')
        busy = self._still_active(_INACTIVE_S)
        if busy:
            result.errors.append(f'{busy}; the run was not started')
            return
        lap('inactive')
        values = run_values(cfg, run_id, out_dir)
        try:
            client.set_many_atomically(values)
            client.change_state(RECORDER_NODE, 'activate')
        except ConfigError as exc:
            result.errors.append(f'{exc}; the run was not started')
            return
        lap('parameters')
        ready = client.wait_recorder(lambda s: s == f'ready {run_id}', _READY_S, self._alive)
        lap('recorder_ready')
        if not ready:
            result.errors.append(f'recorder_node did not report ready for run {run_id} within '
                                 f'{_READY_S:g} s' + self._dead_suffix())
            self._abort()
            return
        driver = None
        if cfg.events:
            from .timed import EventDriver
            driver = EventDriver(client, cfg.events, run_id, cfg.mode == 'lockstep')
        try:
            client.change_state(PLANT_NODE, 'activate')
        except ConfigError as exc:
            result.errors.append(str(exc))
            self._abort()
            return
        lap('plant_activate')
        final = self._follow(cfg, run_id, result, driver, progress)
        lap('run')
        if final is None:
            self._abort()
            return
        result.plant_stats = final
        result.steps = final.get('steps', 0)
        result.realtime = final.get('realtime')
        if driver is not None:
            result.events_set = driver.applied
            if final.get('state') == 'done' and not driver.error:
                result.errors += driver.missing()
        if final.get('state') != 'done':
            result.errors.append(f"plant_node ended run {run_id} as {final.get('state')}: "
                                 f"{final.get('reason', 'no reason given')}")
        closed = client.wait_recorder(lambda s: s.startswith(f'closed {run_id} '), _CLOSE_S, self._alive)
        lap('recorder_close')
        if closed is None:
            result.errors.append(f'recorder_node did not close the bag of run {run_id} within '
                                 f'{_CLOSE_S:g} s' + self._dead_suffix())
        elif not closed.endswith(' complete'):
            result.errors.append(f'recorder_node closed an incomplete bag ({out_dir})')

    def _still_active(self, timeout: float) -> str | None:
        """Until plant and recorder are back to inactive after their last run (None), or which
        is not. Each announces the end of a run before it deactivates; a run set up in between
        had its between-runs parameters refused ("fixed while a run is in progress")."""
        deadline = time.monotonic() + timeout
        waiting = [PLANT_NODE, RECORDER_NODE]
        while waiting:
            try:
                state = self.client.get_state(waiting[0], 2.0)
            except ConfigError as exc:
                return str(exc)
            if state == 'inactive':
                waiting.pop(0)
            elif time.monotonic() > deadline:
                return f"{waiting[0]} is still '{state}' {timeout:g} s after its last run"
            else:
                self.client.spin(0.01)
        return None

    def _alive(self) -> bool:
        return self._dead() is None

    def _dead_suffix(self) -> str:
        dead = self._dead()
        return f' ({dead})' if dead else ''

    def _follow(self, cfg, run_id, result, driver, progress):
        """Until the plant's final status for ``run_id``; None when the run had to be ended."""
        client = self.client
        lockstep = cfg.mode == 'lockstep'
        plant = cfg.plant
        step_limit = plant['step_timeout'] + _SLACK_S
        start_limit = plant['start_timeout'] + _SLACK_S
        deadline = time.monotonic() + start_limit + (cfg.n_steps * step_limit if lockstep else cfg.duration)
        seen = len(client.statuses)
        line_seen = len(self._plant_lines)
        running_at = last_progress = None
        t_start = time.monotonic()
        while True:
            client.spin(0.01 if driver is not None and driver.pending else 0.05)
            now = time.monotonic()
            for status in client.statuses[seen:]:
                if status.get('run') != run_id:
                    continue
                state = status.get('state')
                if state in ('running', 'held'):
                    running_at = running_at or now
                    last_progress = now
                if state in ('done', 'failed', 'stopped'):
                    if driver is not None:
                        driver.poll()
                    # The final status can overtake the last progress line: end the display
                    # at the steps the plant reports it made.
                    if progress and isinstance(status.get('steps'), int):
                        progress(status['steps'], cfg.n_steps)
                    return status
            seen = len(client.statuses)
            for line in self._plant_lines[line_seen:]:
                if line.startswith('progress '):
                    try:
                        k = int(line.split()[1].split('/')[0])
                    except (IndexError, ValueError):
                        continue
                    last_progress = now
                    if progress:
                        progress(k, cfg.n_steps)
            line_seen = len(self._plant_lines)
            if driver is not None:
                driver.poll()
                if driver.error:
                    result.errors.append(driver.error)
                    return None
            dead = self._dead()
            if dead:
                result.errors.append(f'{dead} during run {run_id}')
                return None
            if running_at is None and now - t_start > start_limit:
                result.errors.append(f'the plant did not start run {run_id} within {start_limit:.0f} s')
                return None
            if lockstep and self.graph is not None and last_progress and now - last_progress > step_limit \
                    and (driver is None or not driver.pending):
                result.errors.append(f'no step for {now - last_progress:.0f} s in run {run_id}; the '
                                     'plant neither stepped nor ended its run')
                return None
            if now > deadline:
                result.errors.append(f'run {run_id} did not finish within its time limit')
                return None

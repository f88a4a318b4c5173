"""The application layer: run one experiment, in-process or through the ROS 2 graph.

An experiment is a :class:`runconfig.RunConfig` (every node's parameters,
controller, disturbance, rate, duration, mode). This module is the one place
that runs it:

- :func:`run_in_process`: the in-process loop (``simulation.simulate``, the
  oracle), optionally recorded as a bag with the graph's topics;
- :func:`run_through_graph`: the four node processes (plant, controller,
  disturbance, recorder) started as ``ros2 run`` would (``graph.Graph``),
  supervised until the plant has finished and the recorder has closed its
  bag, every process stopped afterwards, then the bag analysed.

Both return an :class:`ExperimentResult`. The command line (``cli``), the
study runner (``study``) and the benchmark call these functions; nothing
else orchestrates runs.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable

from .node_params import (CONTROLLER_NODE, DISTURBANCE_NODE, LIVE_NODE,
                          PLANT_NODE, RECORDER_DRAIN_TIMEOUT_S, RECORDER_NODE, TEARDOWN_LIMIT_S,
                          TEARDOWN_SIGNAL)
from .params import ConfigError
from .runconfig import RunConfig

# Long enough to see the 1 s impulse end and PD bring the beam to rest.
DEFAULT_DURATION = 3.0

Progress = Callable[[int, int], None]


@dataclass
class ExperimentResult:
    """What one experiment produced and whether it is complete and right.

    ``ok`` is True only when every node finished cleanly and the recording
    (if any) was analysed; ``errors`` and ``warnings`` are one line each.
    """

    config: RunConfig
    execution: str                     # 'in_process' or 'graph'
    ok: bool = False
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    bag: str | None = None
    metrics: dict | None = None
    truncated: bool = False
    realtime: dict | None = None       # the plant's real-time statistics
    plant_stats: dict | None = None    # the plant's final status line
    steps: int = 0
    wall_time_s: float = 0.0
    logs: str | None = None            # where the node logs are (graph runs)
    sim: object | None = field(default=None, repr=False)   # simulation.SimResult (in-process)
    run_id: str = ''
    complete: bool | None = None       # the recording holds everything the plant says it must
    problems: list[str] = field(default_factory=list)     # why it is not complete
    live_url: str | None = None        # the live view's address (run with live_node)
    # The run's switches as recorded (or simulated): {'t', 'k', 'node', 'name', 'value'}.
    events: list[dict] = field(default_factory=list)
    segments: list[dict] = field(default_factory=list)    # metrics between switches
    events_set: list[dict] = field(default_factory=list)  # graph: what the session set, when
    timing: dict = field(default_factory=dict)            # s per phase of a run on a graph that stays up
    node_cpu_s: dict = field(default_factory=dict)        # graph: CPU seconds of each node's process
    # recordings.Analysis of the bag alone, as analysed for this result: a study's joint
    # analysis takes it instead of reading the bag again.
    analysis: object | None = field(default=None, repr=False)

    @property
    def controller(self) -> str:
        return self.config.controller

    @property
    def disturbance(self) -> str:
        return self.config.disturbance

    def to_dict(self) -> dict:
        """The JSON report of a graph run (``smartbeam run --json``)."""
        cfg = self.config
        from .analysis import switched_label
        out = {'controller': switched_label(cfg.controller, self.events), 'disturbance': cfg.disturbance,
               'mode': cfg.mode,
               'sample_rate': cfg.sample_rate, 'duration': cfg.duration, 'bag': self.bag,
               'ok': self.ok, 'errors': list(self.errors), 'warnings': list(self.warnings),
               'wall_time_s': self.wall_time_s}
        if self.metrics is not None:
            out['metrics'] = self.metrics
            out['truncated'] = self.truncated
        out['complete'] = self.complete
        out['problems'] = list(self.problems)
        out['run_id'] = self.run_id
        out['events'] = list(self.events)
        out['segments'] = list(self.segments)
        if self.events_set:
            out['events_set'] = list(self.events_set)
        if self.realtime:
            out['realtime'] = self.realtime
        if self.node_cpu_s:
            out['node_cpu_s'] = dict(self.node_cpu_s)
        if self.logs:
            out['logs'] = self.logs
        if self.live_url:
            out['live'] = self.live_url
        return out


# ------------------------------------------------------------- checks
def stability_warning(cfg: RunConfig) -> str | None:
    """The reason the sampled loop of ``cfg`` is unstable, or None (controllers.check_stability
    on the plant's model with the controller's own model and gains), for the gains at the start
    and after each of its events."""
    from .controllers import check_stability
    from .events import segment_views
    from .node_params import CONTROLLER_NODE
    ctrl = cfg.build_controller()
    plant = cfg.build_plant()
    checked = []
    for k, view, _ in segment_views(cfg.views, [c for c in cfg.events if c.node == CONTROLLER_NODE]):
        if view in checked:
            continue
        checked.append(view)
        warning = check_stability(plant, ctrl.model, view, 1.0 / cfg.sample_rate)
        if warning:
            return warning if k == 0 else f'after the event at {k / cfg.sample_rate:g} s (sample {k}): {warning}'
    return None


def check_stable(cfg: RunConfig, allow_unstable: bool) -> str | None:
    """An unstable sampled loop is refused (ConfigError) unless allowed; returns the warning."""
    warning = stability_warning(cfg)
    if warning and not allow_unstable:
        raise ConfigError(warning + '; pass --allow-unstable to run it anyway')
    return warning


# ------------------------------------------------------------- in-process
def simulate_config(cfg: RunConfig, events: dict | None = None):
    """Run a RunConfig in-process, with its events: (SimResult, metrics dict).

    ``events`` (k -> controller changes) replaces the config's own controller
    events (tests that probe a switch found in a recording)."""
    from .disturbance import DISTURBANCE_PARAMS, Disturbance
    from .node_params import CONTROLLER_NODE, DISTURBANCE_NODE
    from .simulation import simulate
    controller_events: dict = {}
    forces: dict = {}
    force = dict(cfg.disturbance_params)
    for change in cfg.events:
        if change.node == CONTROLLER_NODE:
            controller_events.setdefault(change.k, {}).update(change.changes)
        elif change.node == DISTURBANCE_NODE:
            force.update(change.changes)
            forces[change.k] = Disturbance({k: v for k, v in force.items() if k in DISTURBANCE_PARAMS})
    if events is not None:
        controller_events = events
    result = simulate(cfg.build_plant(), cfg.build_controller(), cfg.build_disturbance(),
                      cfg.sample_rate, cfg.duration, events=controller_events, plant_io=cfg.plant,
                      disturbance_events=forces)
    return result, result.metrics()


def simulate_batch(cfgs, output: str = 'metrics', diagnostics: bool = False,
                   chunk_size: int = 1024):
    """Many RunConfigs in-process at once with the batched engine (``batch.simulate_batch``):
    per run the records, metrics and divergence message :func:`simulate_config` gives,
    bit for bit. The runs must share rate and duration."""
    from .batch import simulate_batch as run_batch
    cfgs = list(cfgs)
    if not cfgs:
        raise ConfigError('no runs to simulate; allowed: at least one run')
    rate, duration = cfgs[0].sample_rate, cfgs[0].duration
    for i, c in enumerate(cfgs):
        if c.sample_rate != rate or c.duration != duration:
            raise ConfigError(f'run {i}: rate {c.sample_rate:g} Hz, duration {c.duration:g} s differ '
                              f'from run 0 ({rate:g} Hz, {duration:g} s); allowed: one rate and '
                              'duration for a batch')
        if c.events:
            # The batched engine steps fixed gains; a switched run is simulate_config's.
            raise ConfigError(f'run {i} has timed events ({c.events[0].label()} at {c.events[0].at:g} s); '
                              'allowed: runs without events in a batch')
    return run_batch(cfgs, rate, duration, output=output, diagnostics=diagnostics,
                     chunk_size=chunk_size)


def run_in_process(cfg: RunConfig, out: str | None = None, source: str = 'simulate') -> ExperimentResult:
    """The in-process loop; with ``out`` (a prepared path) the run is recorded as a bag."""
    t0 = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)  # overflow of a diverging run
        sim, metrics = simulate_config(cfg)
    result = ExperimentResult(config=cfg, execution='in_process', ok=True, metrics=metrics,
                              steps=sim.n_samples, sim=sim, complete=True)
    if cfg.events:
        from .analysis import simulation_segments
        result.events = [{'t': c.k / cfg.sample_rate, 'k': c.k, 'node': c.node, 'name': name,
                          'value': value} for c in cfg.events for name, value in c.changes.items()]
        result.segments = simulation_segments(sim, result.events)
    if out:
        from .recordings import write_simulation_bag
        from .topics import new_run_id
        result.run_id = new_run_id()
        run_config = cfg.to_dict(source)
        run_config['run_id'] = result.run_id
        result.bag = write_simulation_bag(sim, out, run_config)
    result.wall_time_s = time.monotonic() - t0
    return result


# ------------------------------------------------------------- graph
_START_ALLOWANCE_S = 30.0   # starting four processes and discovery, on a loaded machine
_SLACK_S = 5.0              # beyond a node's own timeouts before the launcher steps in
# the recorder's drain after the plant's end, its close and its process teardown (on a loaded
# machine each takes its whole allowance)
_RECORDER_DRAIN_S = RECORDER_DRAIN_TIMEOUT_S + TEARDOWN_LIMIT_S + _SLACK_S
_EXIT_GRACE_S = TEARDOWN_LIMIT_S + _SLACK_S   # a plant's exit after announcing its end


def _work_done(returncode: int | None) -> bool:
    """A node exited after finishing its work (cleanly, or ended by its teardown watchdog)."""
    return returncode in (0, -TEARDOWN_SIGNAL)


def _plant_line_reader(state: dict, n_steps: int, progress: Progress | None):
    def on_plant_line(line: str):
        if line.startswith('stats '):
            try:
                state['stats'] = json.loads(line[6:])
            except ValueError:
                pass
        elif line.startswith('status '):
            try:
                state['statuses'].append(json.loads(line[7:]))
            except ValueError:
                pass
        elif line.startswith('progress '):
            try:
                state['k'] = int(line.split()[1].split('/')[0])
            except (IndexError, ValueError):
                return
            state['progress_at'] = time.monotonic()
            if progress:
                progress(state['k'], n_steps)
    return on_plant_line


def node_parameters(cfg: RunConfig, out_dir: str, run_id: str, allow_unstable: bool = False,
                    realtime_priority: int = 20) -> dict:
    """What the launcher sets on each node of a run, beyond the run's own views."""
    from .model import MODEL_PARAMS
    lockstep = cfg.mode == 'lockstep'
    run_config = cfg.to_dict('graph')
    run_config['run_id'] = run_id
    # Real time must never block on a slow or dead subscriber: bounded queues (qos.realtime_depth).
    from .qos import realtime_depth
    qos_depth = 0 if lockstep else realtime_depth(cfg.sample_rate)
    # The loop's critical path gets SCHED_FIFO where the machine allows it, so the recorder and
    # the rest of the machine never preempt it: plant and controller in both modes (in lockstep
    # each step waits on them alone; measured 1.7x the steps/s on 2 cores), the force in real
    # time only (in lockstep it is sent ahead, off the critical path).
    priority = realtime_priority
    force_priority = 0 if lockstep else realtime_priority
    plant_model = {k: v for k, v in cfg.plant.items() if k in MODEL_PARAMS}
    return {
        PLANT_NODE: {'wait_for_recorder': True, 'progress_interval': 0.2, 'run_id': run_id,
                     'use_sim_time': False, 'qos_depth': qos_depth, 'realtime_priority': priority,
                     # real time: CPUs that never halt during the run (0.7 % instead of 15-30 %
                     # deadline misses at 1 kHz on this VM); lockstep gains nothing from it
                     'cpu_dma_latency': -1 if lockstep else 0},
        # Only the recorder keeps simulated time (its receive times); the controller and the
        # force need no /clock of rclpy's own, one delivery less per step each.
        # Their first samples wait until plant and recorder have matched their publishers.
        CONTROLLER_NODE: {'use_sim_time': False, 'qos_depth': qos_depth,
                          'realtime_priority': priority, 'wait_for_recorder': True,
                          # the run-time stability guard checks on the plant, as the start-up check
                          'stability.plant_model': json.dumps(plant_model),
                          'stability.allow_unstable': bool(allow_unstable)},
        DISTURBANCE_NODE: {'use_sim_time': False, 'trigger': 'clock' if lockstep else 'timer',
                           'qos_depth': qos_depth, 'realtime_priority': force_priority,
                           'wait_for_recorder': True},
        RECORDER_NODE: {'use_sim_time': lockstep, 'output': os.path.abspath(out_dir),
                        'run_config': json.dumps(run_config), 'qos_depth': qos_depth},
    }


def live_parameters(cfg: RunConfig, options: dict | None = None) -> dict:
    """live_node's parameters for a run: the plant's beam model (its modal state is in those
    shapes), the deflection at the plant's patch centres and mid-span, the server options."""
    from .model import MODEL_PARAMS
    from .signals import default_points
    values = {k: v for k, v in cfg.plant.items() if k in MODEL_PARAMS}
    values['deflection.points'] = default_points(cfg.build_plant())
    values.update(options or {})
    return values


_LIVE_START_S = 30.0   # the live view's server up, on a loaded machine


def _start_live(graph, args, on_live) -> tuple:
    """live_node started and serving ((proc, url)), before any other node; a live view that
    cannot serve (a busy port) is the user's input: ConfigError with its one-line reason."""
    found = {}
    ready = __import__('threading').Event()

    def on_line(line: str):
        if line.startswith('live ws://') and 'url' not in found:
            found['url'] = line.split(' ', 1)[1].strip()
            ready.set()
    proc = graph.start('live_node', args, LIVE_NODE, on_line=on_line)
    deadline = time.monotonic() + _LIVE_START_S
    while not ready.wait(0.05):
        if proc.popen.poll() is not None or time.monotonic() > deadline:
            graph.stop([proc])
            why = proc.tail(1) or f'exit {proc.popen.returncode}'
            if proc.popen.returncode == 2 and ': error: ' in why:
                raise ConfigError(why.split(': error: ', 1)[1])
            raise ConfigError(f'the live view did not start within {_LIVE_START_S:g} s ({why})')
    if on_live is not None:
        on_live(found['url'])
    return proc, found['url']


def _stop_in_order(graph) -> None:
    """Plant first (it announces the end), then controller and disturbance, the recorder last
    (it closes the bag with what it has)."""
    order = (PLANT_NODE, CONTROLLER_NODE, DISTURBANCE_NODE, RECORDER_NODE)
    for name in order:
        graph.stop([p for p in graph.procs if p.name == name])
    graph.stop()


def run_graph(cfg: RunConfig, out_dir: str, domain_id: int | None = None,
              timeout: float | None = None, progress: Progress | None = None,
              extra_params: dict | None = None, keep_logs: str | None = None,
              realtime_priority: int = 20, allow_unstable: bool = False,
              live: dict | None = None, on_live: Callable[[str], None] | None = None
              ) -> ExperimentResult:
    """Run one experiment through the ROS graph and record it in ``out_dir`` (not analysed).

    ``live``: also start live_node with these options (host, port, max_rate_hz; the plant's
    beam model is added), before the run, and call ``on_live(url)`` once it serves. It
    watches only: a live view that ends during the run is a warning, not a failed run.

    Raises ConfigError for set-up problems; node failures are reported in the
    result (``ok`` False, ``errors`` one line per failing node). The run ends,
    whatever node dies or whatever message is lost: in lockstep within the
    plant's step_timeout + 5 s of the last step, in real time within its
    duration + start_timeout + 5 s (after the processes have started).
    """
    from .graph import Graph, ros_env, scheduling_findings
    from .topics import new_run_id
    if cfg.duration <= 0:
        raise ConfigError(f'duration {cfg.duration!r} is invalid; allowed: > 0 s for a recorded run')
    lockstep = cfg.mode == 'lockstep'
    run_id = new_run_id()
    work = tempfile.mkdtemp(prefix='smartbeam_run_')
    params_file = os.path.join(work, 'params.yaml')
    extra = node_parameters(cfg, out_dir, run_id, allow_unstable, realtime_priority)
    if lockstep and cfg.events:
        extra[PLANT_NODE]['hold_before'] = sorted({c.k for c in cfg.events})
    for node, values in (extra_params or {}).items():
        extra.setdefault(node, {}).update(values)
    if live is not None:
        extra[LIVE_NODE] = live_parameters(cfg, live)
        # its readers may match the writers seconds after the recorder's (a run under load
        # showed the client 3 modal-state frames of a 6 s run): sample 0 waits for them too
        for node in (PLANT_NODE, CONTROLLER_NODE, DISTURBANCE_NODE):
            extra[node]['wait_for_live'] = True
    cfg.write_node_params(params_file, extra)
    log_dir = keep_logs or work
    if keep_logs:
        os.makedirs(keep_logs, exist_ok=True)
    graph = Graph(ros_env(domain_id), log_dir)
    n_steps = cfg.n_steps
    state = {'k': 0, 'progress_at': None, 'statuses': []}
    args = ['--ros-args', '--params-file', params_file]
    started = time.monotonic()
    result = ExperimentResult(config=cfg, execution='graph', bag=out_dir, run_id=run_id)
    plant_p = cfg.plant
    step_limit = plant_p['step_timeout'] + _SLACK_S
    start_limit = _START_ALLOWANCE_S + plant_p['start_timeout'] + plant_p['start_settle'] + _SLACK_S
    if timeout is None:
        timeout = (_START_ALLOWANCE_S + plant_p['start_timeout'] + _SLACK_S
                   + (n_steps * step_limit if lockstep else cfg.duration))
    interrupted = False
    finished = set()   # procs still running when a completed run was wound down
    ended_at = None
    live_proc = None
    client = driver = None
    try:
        if live is not None:
            try:
                live_proc, result.live_url = _start_live(graph, args, on_live)
            except ConfigError:
                shutil.rmtree(work, ignore_errors=True)
                raise
        if cfg.events:
            # Before the nodes: the driver must have discovered the plant's status publisher by
            # the time the plant announces its run (real time: t0 is in that status; a client
            # made after the nodes once learnt it 0.6 s late, and set every event that late).
            from .rosclient import GraphClient
            from .timed import EventDriver
            client = GraphClient('smartbeam_events', domain_id)
            driver = EventDriver(client, cfg.events, run_id, lockstep)
        recorder = graph.start('recorder_node', args, RECORDER_NODE)
        graph.start('controller_node', args, CONTROLLER_NODE)
        graph.start('disturbance_node', args, DISTURBANCE_NODE)
        if driver is not None and not lockstep:
            # Real time cannot wait at an event: the services it sets must be matched before
            # the run starts (a parameter service discovered only after T set its event
            # 0.4 s late). Lockstep holds at each event, so it waits there instead.
            client.wait_prepared(plant_p['start_timeout'])
        plant = graph.start('plant_node', args, PLANT_NODE,
                            on_line=_plant_line_reader(state, n_steps, progress))
        deadline = started + timeout
        while plant.popen.poll() is None:
            now = time.monotonic()
            ended = state.get('stats') is not None   # the plant has announced the end of its run
            if ended and ended_at is None:
                ended_at = now
            if ended and now - ended_at > _EXIT_GRACE_S:
                result.errors.append(f'plant_node did not exit within {_EXIT_GRACE_S:g} s of the '
                                     'end of its run')
                break
            dead = [p for p in graph.procs if p is not plant and p is not live_proc
                    and p.popen.poll() is not None and not (ended and p is recorder)]
            if dead:
                result.errors.append(', '.join(sorted(p.name for p in dead)) + ' ended before the plant '
                                     'finished its run')
                break
            not_started = (state['progress_at'] is None and not ended
                           and now - started > start_limit)
            if not_started:
                result.errors.append(f'the plant did not start its run within {start_limit:.0f} s')
                break
            stalled = (lockstep and not ended and state['progress_at'] is not None
                       and now - state['progress_at'] > step_limit)
            if stalled:
                result.errors.append(f'no step for {now - state["progress_at"]:.0f} s (step '
                                     f'{state["k"]}); the plant neither stepped nor ended its run')
                break
            if now > deadline:
                result.errors.append(f'run did not finish within {timeout:.0f} s')
                break
            if driver is None:
                time.sleep(0.05)
                continue
            client.spin(0.01 if driver.pending else 0.05)
            while state['statuses']:   # what the plant printed, before DDS delivers it
                client.statuses.append(state['statuses'].pop(0))
            driver.poll()
            if driver.error:
                result.errors.append(driver.error)
                break
        # The recorder drains and closes by itself after the plant's final status.
        drain_end = time.monotonic() + _RECORDER_DRAIN_S
        while (recorder.popen.poll() is None and plant.popen.poll() is not None
               and time.monotonic() < drain_end and not result.errors):
            time.sleep(0.05)
        if recorder.popen.poll() is None and plant.popen.poll() is not None and not result.errors:
            result.errors.append(f'recorder_node did not close the bag within {_RECORDER_DRAIN_S:g} s '
                                 'of the end of the run')
        if _work_done(plant.popen.poll()) and _work_done(recorder.popen.poll()):
            finished = {p.name for p in graph.alive()}
    except KeyboardInterrupt:
        interrupted = True
        result.errors.append('interrupted')
    finally:
        _stop_in_order(graph)
        if client is not None:
            client.close()
    result.wall_time_s = time.monotonic() - started
    result.steps = state['k']
    result.plant_stats = state.get('stats')
    from .graph import node_cpu_s
    result.node_cpu_s = node_cpu_s(graph.procs)
    if driver is not None:
        result.events_set = driver.applied
        if (result.plant_stats or {}).get('state') == 'done' and not driver.error:
            result.errors += driver.missing()
    if result.plant_stats:
        result.steps = result.plant_stats.get('steps', result.steps)
        result.realtime = result.plant_stats.get('realtime')
    result.warnings += [f'{node}: {line}' for node, lines in scheduling_findings(graph.procs).items()
                        for line in lines]
    for p in graph.procs:
        code = p.popen.returncode
        if code == 0:
            continue
        if code == -TEARDOWN_SIGNAL:
            result.warnings.append(f'{p.name} finished its work but its middleware teardown hung; '
                                   f'its {TEARDOWN_LIMIT_S:g} s watchdog ended it')
            continue
        if p is live_proc:
            result.warnings.append(f'the live view ({LIVE_NODE}) exited with {code}: {p.tail(2)}; '
                                   'the run itself is not affected')
            continue
        if p.name in finished:
            # The plant completed and the recorder closed a complete bag before
            # this node was asked to stop: a failure to shut down cleanly does
            # not touch the run's data, but it is reported.
            result.warnings.append(f'{p.name} did not shut down cleanly after the run '
                                   f'(exit {code}); the bag is complete')
            continue
        result.errors.append(f'{p.name} exited with {code}: {p.tail(3)}')
    result.ok = not result.errors and not interrupted
    if keep_logs:
        result.logs = keep_logs
        shutil.rmtree(work, ignore_errors=True)
    elif result.ok:
        shutil.rmtree(work, ignore_errors=True)
    else:
        result.logs = work
        result.errors.append(f'node logs kept in {work}')
    return result


def run_through_graph(cfg: RunConfig, out: str, domain_id: int | None = None,
                      progress: Progress | None = None, keep_logs: str | None = None,
                      allow_unstable: bool = False, live: dict | None = None,
                      on_live: Callable[[str], None] | None = None) -> ExperimentResult:
    """:func:`run_graph`, then the bag analysed with the code ``smartbeam analyze`` uses;
    a recording that is not complete makes the run fail, with the reasons."""
    result = run_graph(cfg, out, domain_id=domain_id, progress=progress, keep_logs=keep_logs,
                       allow_unstable=allow_unstable, live=live, on_live=on_live)
    analyse(result, out)
    return result


# The graph and the in-process loop step the same code: in lockstep they agree to rounding.
ORACLE_TOLERANCE = 1e-12


def with_recorded_switches(cfg: RunConfig, switches: list[dict]) -> RunConfig:
    """``cfg`` with the parameter changes a recording holds (analysis.Run.events) as its
    events, in place of the scheduled ones."""
    import dataclasses
    from .events import Change
    grouped: dict[tuple, dict] = {}
    for e in switches:
        grouped.setdefault((e['k'], e['node']), {})[e['name']] = e['value']
    changes = [Change(k=k, at=k / cfg.sample_rate, node=node, changes=vals)
               for (k, node), vals in sorted(grouped.items())]
    return dataclasses.replace(cfg, events=changes)


def oracle_mismatch(cfg: RunConfig, q_recorded) -> str | None:
    """A lockstep run checked against the in-process loop of the same configuration (its
    events included): None when the recorded modal displacements equal it, else one line
    naming the first sample where they differ. A run that says ok is also right."""
    import numpy as np
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)   # a diverging run overflows alike
        sim, _ = simulate_config(cfg)
        q = np.asarray(q_recorded, dtype=float)
        if q.shape != sim.q.shape:
            return (f'the recorded modal state has shape {q.shape}, the in-process loop of this '
                    f'configuration {sim.q.shape}')
        both_bad = ~np.isfinite(q) & ~np.isfinite(sim.q)
        diff = np.where(both_bad, 0.0, np.abs(q - sim.q))
    bad = np.flatnonzero(~(diff <= ORACLE_TOLERANCE).all(axis=1))
    if not len(bad):
        return None
    k = int(bad[0])
    return (f'the recorded run differs from the in-process loop of its configuration from sample '
            f'{k} on (max |q - q_oracle| = {float(np.nanmax(diff)):.3g}, {len(bad)} samples): the graph '
            'did not run the experiment it was given')


def analyse(result: ExperimentResult, out: str) -> None:
    """Metrics, completeness and real-time findings of a recorded run into ``result``."""
    if not os.path.exists(out):
        # a node failed before the recorder opened the bag: its error says why
        result.errors.append(f'no bag was written ({out} was never created)')
        result.ok = False
        return
    try:
        from .recordings import analyze_bags
        analysis = analyze_bags([out])
    except Exception as exc:  # noqa: BLE001 - the bag may be missing when a node failed early
        result.errors.append(f'analysis of {out} failed: {exc}')
        result.ok = False
        return
    result.analysis = analysis
    for problem in analysis.problems:
        if problem.fatal:
            result.errors.append(problem.message)
            result.ok = False
    if not analysis.runs:
        return
    run = analysis.runs[0]
    result.metrics = run.metrics
    result.events = list(run.events)
    result.segments = list(run.segments)
    result.truncated = run.truncated
    result.complete = run.complete
    result.problems = list(run.problems)
    if run.complete is not True:
        result.ok = False
        result.errors += [f'incomplete recording: {p}' for p in run.problems] or \
            ['the recording could not be checked for completeness']
    elif result.config.mode == 'lockstep' and run.time_base.startswith('sample index'):
        # with the switches as recorded: a change made by hand during the run is part of it
        mismatch = oracle_mismatch(with_recorded_switches(result.config, run.events), run.q)
        if mismatch:
            result.ok = False
            result.errors.append(mismatch)
    rt = result.realtime or run.realtime
    if rt:
        result.realtime = rt
        if rt.get('deadline_misses'):
            result.warnings.append(
                f'real time: {rt["deadline_misses"]} deadline misses in {rt["steps"]} samples '
                f'({100 * rt["deadline_miss_fraction"]:.2f} %), latency p99 '
                f'{rt.get("latency_us_p99", float("nan")):.0f} us')
        for key, what in (('commands_late', 'commands refused as older than max_command_age'),
                          ('stale_ticks', 'samples with zero actuation (no fresh command)'),
                          ('watchdog_trips', 'watchdog trips'),
                          ('overruns', 'overruns (ticks more than 10 periods late: every later '
                                       'sample is that much behind its nominal time)')):
            if rt.get(key):
                result.warnings.append(f'real time: {rt[key]} {what}')

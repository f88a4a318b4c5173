"""Every node's parameter table, declared once (no ROS import).

Each parameter is a :class:`params.ParamSpec` (name, default, kind, range,
description, read-only or adjustable at run time). The physics and control
parameters are declared beside their code (``model.MODEL_PARAMS``,
``controllers.CONTROLLER_PARAMS``, ``disturbance.DISTURBANCE_PARAMS``); this
module declares the nodes' own loop parameters and composes each node's
table, with its read-only rules. The nodes declare exactly these tables as
ROS parameters (with descriptors), the command line validates with them,
and the README's parameter reference is generated from them.
"""
from __future__ import annotations

import dataclasses
import signal
from functools import lru_cache

from .params import ParamSpec, spec_table
from .topics import RECORDED_TOPICS

PLANT_NODE = 'plant_node'
CONTROLLER_NODE = 'controller_node'
DISTURBANCE_NODE = 'disturbance_node'
RECORDER_NODE = 'recorder_node'
REPLAY_NODE = 'replay_node'
LIVE_NODE = 'live_node'
NODE_ORDER = (PLANT_NODE, CONTROLLER_NODE, DISTURBANCE_NODE, RECORDER_NODE, REPLAY_NODE, LIVE_NODE)

# How a node that finished its work ends a hung middleware teardown (see
# nodes.common.teardown_watchdog); the launcher reads the signal as "done".
TEARDOWN_LIMIT_S = 5.0
# The recorder's wait, after the plant's end, for the last messages its check says it must hold.
RECORDER_DRAIN_TIMEOUT_S = 10.0
TEARDOWN_SIGNAL = signal.SIGALRM
# How a node's log says it gave up SCHED_FIFO after a runaway thread (nodes.common); the
# launcher reports such a line as a warning of the run.
FIFO_DROPPED_LOG = 'realtime: SCHED_FIFO dropped'
# How a node's log says the real-time setting it was given could not be applied (SCHED_FIFO
# without CAP_SYS_NICE, cpu_dma_latency without write access): a warning of the run too, since
# its timing numbers were then taken without it.
REALTIME_NOT_APPLIED_LOG = 'realtime: not applied'
# The last line of a node's output when its launcher asks for it (PROCESS_CPU_ENV set, as
# graph.Graph does): the CPU time its process used (every thread, start-up included, the
# middleware's teardown after it not), for the launcher's report. Not by default: under
# `ros2 run` it would be one more line after the node's own last words.
PROCESS_CPU_LOG = 'process cpu_s'
PROCESS_CPU_ENV = 'SMARTBEAM_REPORT_CPU'
# A controller or disturbance with wait_for_recorder waits at most this long, before its first
# sample of a run, for its readers to match (less than the plant's default step_timeout, so a
# reader that never matches shows as missing samples in the bag, not as a silent peer).
MATCH_WAIT_S = 3.0
# A live view (live_node) reads the per-sample streams too; its readers can match a run's
# writers seconds after the recorder's on a loaded machine (a client saw 3 frames of a 6 s run).
PEER_WAIT_FOR_LIVE = ParamSpec(
    'wait_for_live', False, 'bool',
    "A live view (live_node) reads this node's per-sample streams: before the run's first "
    'sample, also wait for its subscribers, at most 3 s (it only watches: one not matched by '
    'then is logged and the run goes on)')

MODES = ('lockstep', 'realtime')
ALL_TOPICS = '*'

# Shared by plant and controller: both must agree on the sample period.
SAMPLE_RATE = ParamSpec('sample_rate', 1000.0, 'double', 'Sample rate of the loop', 'Hz',
                        low=0.0, low_open=True, high=100000.0)

# Every node's data-topic QoS: keep-all lets a slow subscriber (the recorder)
# slow the lockstep loop down instead of losing samples; in real time nothing
# may block, so a bounded keep-last queue is used there.
QOS_DEPTH = ParamSpec('qos_depth', 0, 'int',
                      'Data topics: reliable keep-last N for N > 0 (real time: publishing never '
                      'blocks); 0 = keep-all in lockstep (lossless back-pressure), and for the plant '
                      'in real time keep-last 10 s of samples',
                      low=0, high=100000)

# Real time on a loaded machine: the loop's two ends may run under SCHED_FIFO.
REALTIME_PRIORITY = ParamSpec('realtime_priority', 0, 'int',
                              'SCHED_FIFO priority for every thread of the node (0: normal '
                              'scheduling; needs CAP_SYS_NICE, else a warning and normal scheduling; '
                              'a thread that runs 0.5 s without blocking drops the node to normal '
                              'scheduling)',
                              low=0, high=98)

PLANT_LOOP_PARAMS = spec_table([
    ParamSpec('autostart', True, 'bool',
              'true: start the run at once and exit after it (ros2 run with a duration); false: a '
              'graph that stays up: each lifecycle activate (/plant_node/change_state) starts a run '
              'with the parameters set then, and the node returns to inactive after it'),
    ParamSpec('mode', 'lockstep', 'string',
              'lockstep: the plant steps only when the controller and disturbance answered '
              '(simulated time on /clock); realtime: wall-clock timer, zero-order hold',
              choices=MODES),
    ParamSpec('duration', 0.0, 'double', 'Run length; 0 runs until the node is stopped', 's', low=0.0),
    ParamSpec('step_timeout', 5.0, 'double',
              'Lockstep: how long to wait for a node to answer a step before failing the run', 's',
              low=0.0, low_open=True),
    ParamSpec('start_timeout', 30.0, 'double',
              'How long to wait for the controller, disturbance and recorder to connect', 's',
              low=0.0, low_open=True),
    ParamSpec('watchdog_timeout', 0.02, 'double',
              'Real-time: actuation is set to zero when no command arrived for this long', 's',
              low=0.0, low_open=True),
    ParamSpec('wait_for_recorder', False, 'bool',
              'Start only after recorder_node reports that every recorded topic is connected'),
    PEER_WAIT_FOR_LIVE,
    ParamSpec('start_settle', 0.5, 'double',
              'After the graph is connected, wait this long before sample 0 so that the other '
              "nodes' publishers also finish matching the recorder (DDS matches each side "
              'separately)', 's', low=0.0, high=60.0),
    ParamSpec('progress_interval', 0.0, 'double',
              'Print "progress k/K" to stdout this often (0: never)', 's', low=0.0),
    ParamSpec('run_id', '', 'string',
              'Run id carried in every sample tag (letters, digits, _ and -); empty: a new random id',
              ),
    ParamSpec('cpu_dma_latency', -1, 'int',
              'Real time: while a run is in progress, ask the kernel (/dev/cpu_dma_latency, as '
              'cyclictest does) to keep every CPU out of idle states that take longer than this '
              'to wake from; 0 keeps them polling (on this VM a woken CPU ran the loop 5-10x '
              'slower); -1: leave the system as it is. Needs write access to /dev/cpu_dma_latency '
              '(root), else a warning', 'us', low=-1, high=10000),
    ParamSpec('max_command_age', 2, 'int',
              'Real time: a command is applied only while the sample it answers is at most this '
              'many samples old; older ones are refused (counted as late) and a held command that '
              'grows older gives zero actuation', 'samples', low=0, high=1000),
    ParamSpec('hold_before', [-1], 'int_array',
              "Lockstep: before publishing each of these samples the plant announces 'held' (with k) "
              'on /beam/plant_status and waits until release >= k, so that parameter changes made '
              'meanwhile take effect exactly at sample k (timed events); [-1]: no holds (a ROS '
              'array parameter cannot default to empty)', 'samples', low=-1),
    ParamSpec('release', -1, 'int',
              'Lockstep: the plant continues past a hold before sample k once release >= k (set it '
              'after the changes for sample k were acknowledged); back to -1 at the start of every run', 'samples', low=-1),
    ParamSpec('hold_timeout', 60.0, 'double',
              'Lockstep: a hold without release for this long fails the run', 's',
              low=0.0, low_open=True),
    ParamSpec('ack_timeout', 5.0, 'double',
              'At the end of a run, how long to wait for every subscriber to acknowledge the '
              "plant's samples before the run is announced done", 's', low=0.0, low_open=True),
])
# Changing the model or the loop of a running plant has no sensible meaning.
PLANT_ADJUSTABLE = frozenset({'step_timeout', 'watchdog_timeout', 'progress_interval', 'release',
                              'hold_timeout'})
# A run's own settings: a graph that stays up takes each run's values between runs.
PLANT_BETWEEN_RUNS = frozenset({'duration', 'run_id', 'hold_before', 'wait_for_recorder', 'wait_for_live',
                                'start_timeout', 'start_settle', 'ack_timeout', 'max_command_age',
                                'cpu_dma_latency'})
RECORDER_BETWEEN_RUNS = frozenset({'output', 'run_config', 'chunk_size', 'chunk_duration'})


def peer_param(role: str, node: str) -> ParamSpec:
    """The node name whose publishers this node accepts as its ``role`` input."""
    return ParamSpec(f'peers.{role}', node, 'string',
                     f'Node whose publishers are accepted as the {role} (by GID from graph '
                     'discovery; messages of any other publisher are counted and never used)')


PEER_PLANT = peer_param('plant', PLANT_NODE)
PEER_CONTROLLER = peer_param('controller', CONTROLLER_NODE)
PEER_DISTURBANCE = peer_param('disturbance', DISTURBANCE_NODE)

# DDS matches a writer to a reader separately from the reader to the writer: the recorder's
# 'ready' says its readers know every writer, not that the writers know its readers, and a
# sample published before that is never delivered to it (volatile durability).
PEER_WAIT_FOR_RECORDER = ParamSpec(
    'wait_for_recorder', False, 'bool',
    "Before its first sample of a run, wait (at most 3 s) until this node's per-sample "
    'publishers have matched the plant and recorder_node as readers (a sample published before '
    'a writer has matched a reader never reaches it)')

CONTROLLER_LOOP_PARAMS = spec_table([
    PEER_PLANT,
    PEER_WAIT_FOR_RECORDER,
    PEER_WAIT_FOR_LIVE,
    ParamSpec('queued_samples', 'newest', 'string',
              'When several sensor samples are queued: newest computes from the newest and skips the '
              'older ones (real time: never act on stale data); all answers each one in order '
              '(replays and offline processing)', choices=('newest', 'all')),
    ParamSpec('stability.plant_model', '', 'string',
              "JSON object of the plant's model parameters (beam.*, piezo.*, load.*) for the "
              'stability check of a parameter change; empty: the check uses the controller\'s own '
              'model'),
    ParamSpec('stability.allow_unstable', False, 'bool',
              'Accept parameter changes that make the sampled closed loop unstable'),
])

# The disturbance node's own loop (the force itself is disturbance.DISTURBANCE_PARAMS).
DISTURBANCE_LOOP_PARAMS = spec_table([
    PEER_WAIT_FOR_RECORDER,
    PEER_WAIT_FOR_LIVE,
    ParamSpec('trigger', 'clock', 'string',
              'clock: one value per /clock tick (lockstep); timer: own wall-clock timer (real time)',
              choices=('clock', 'timer')),
    ParamSpec('lookahead', 64, 'int',
              'trigger clock: h(t_k) is published up to this many samples ahead of the newest '
              "/clock (the force does not depend on the beam, so the plant never waits for it), "
              "never past a hold of the plant's run; 0 answers each tick with its own sample",
              'samples', low=0, high=10000),
    ParamSpec('realtime_lead', 0.2, 'double',
              "trigger timer: h(t_k) is published this long before sample k is due on the plant's "
              'clock, so a disturbance node scheduled late by less than that still acts on time; a '
              'force parameter change takes effect about this long after it is accepted', 's',
              low=0.0, low_open=True, high=1.0),
])

RECORDER_PARAMS = spec_table([
    ParamSpec('autostart', True, 'bool',
              'true: record from start-up until the plant\'s run ends, then exit; false: a graph '
              'that stays up: each lifecycle activate (/recorder_node/change_state) records one run '
              'into output, and the node returns to inactive after it'),
    ParamSpec('output', '', 'string',
              'Bag directory to create (new or empty); empty: rosbag2_YYYY_MM_DD-HH_MM_SS in the '
              'working directory, as ros2 bag record names it'),
    ParamSpec('topics', list(RECORDED_TOPICS), 'string_array', 'Topics to record'),
    ParamSpec('chunk_size', 262144, 'int',
              'MCAP chunk size: a crash loses at most the last, unfinished chunk', 'bytes',
              low=1024, high=64 * 1024 * 1024),
    ParamSpec('chunk_duration', 1.0, 'double',
              'Close a chunk at least this often, so a crash loses at most this much data', 's',
              low=0.0, low_open=True),
    ParamSpec('run_config', '', 'string',
              'JSON description of the run, stored in the bag (smartbeam run fills it in)'),
])

REPLAY_PARAMS = spec_table([
    ParamSpec('bag', '', 'string', 'Bag directory (or .mcap file) to play'),
    ParamSpec('rate', 1.0, 'double', 'Playback speed factor (2.0 plays twice as fast)', '',
              low=0.0, low_open=True, high=1000.0),
    ParamSpec('loop', False, 'bool', 'Start again from the beginning when the bag ends'),
    ParamSpec('topics', [ALL_TOPICS], 'string_array',
              f'Topics to play ({ALL_TOPICS!r}: every recorded topic)', min_len=1),
    ParamSpec('clock', False, 'bool', 'Publish /clock (rosgraph_msgs/Clock) with the bag time'),
    ParamSpec('start_offset', 0.0, 'double', 'Skip this much of the bag at the start', 's', low=0.0),
    ParamSpec('wait_for_subscribers', 0, 'int',
              'Wait until every played topic has at least this many subscribers before starting',
              low=0, high=100),
    ParamSpec('wait_timeout', 30.0, 'double', 'How long to wait for those subscribers', 's',
              low=0.0, low_open=True),
])


# The live view (live_node): a Foxglove WebSocket server, read-only, rate-bounded.
LIVE_DEFAULT_PORT = 8765
LIVE_PARAMS = spec_table([
    ParamSpec('host', '127.0.0.1', 'string',
              'Address the WebSocket server binds to (127.0.0.1: this machine only; 0.0.0.0 or a '
              "network address serves the live data to the network, at the user's request)"),
    ParamSpec('port', LIVE_DEFAULT_PORT, 'int',
              'TCP port of the WebSocket server (0: any free port, printed at start)', low=0, high=65535),
    ParamSpec('max_rate_hz', 50.0, 'double',
              'Most messages forwarded per topic in any second (the newest sample is kept, the rest '
              'dropped by a best-effort keep-last-1 reader)', 'Hz', low=0.0, low_open=True, high=1000.0),
    ParamSpec('topics', list(RECORDED_TOPICS), 'string_array',
              'Topics to serve (any of the recorded topics)', min_len=1),
    ParamSpec('message_backlog', 256, 'int',
              'Messages buffered per client; the oldest is dropped when a client is slow',
              low=16, high=100000),
    ParamSpec('deflection.points', [0.09, 0.15, 0.21], 'double_array',
              'Positions x of the derived channel /beam/deflection, w(x) = sum_i phi_i(x) q_i in um '
              '(default: the paper beam\'s patch centres and mid-span; smartbeam run --live sets the '
              'plant\'s own)', 'm', low=0.0, min_len=1),
])


def _read_only(table: dict[str, ParamSpec], adjustable=frozenset(),
               between_runs=frozenset()) -> dict[str, ParamSpec]:
    """The table with every parameter outside ``adjustable`` and ``between_runs`` marked
    read-only, and those in ``between_runs`` fixed while a run is in progress."""
    out = {}
    for name, spec in table.items():
        if name in between_runs:
            out[name] = dataclasses.replace(spec, read_only=False, between_runs=True)
        elif name in adjustable:
            out[name] = spec
        else:
            out[name] = dataclasses.replace(spec, read_only=True)
    return out


@lru_cache(maxsize=None)
def _tables() -> dict[str, dict[str, ParamSpec]]:
    # Imported here so that `smartbeam model` does not pay for the controller stack.
    from .controllers import CONTROLLER_PARAMS
    from .disturbance import DISTURBANCE_PARAMS
    from .model import MODEL_PARAMS
    from .simulation import PLANT_IO_PARAMS
    node_common = {'sample_rate': SAMPLE_RATE, 'qos_depth': QOS_DEPTH,
                   'realtime_priority': REALTIME_PRIORITY}
    return {
        PLANT_NODE: _read_only({**MODEL_PARAMS, **PLANT_IO_PARAMS, **node_common, **PLANT_LOOP_PARAMS,
                                'peers.controller': PEER_CONTROLLER,
                                'peers.disturbance': PEER_DISTURBANCE}, PLANT_ADJUSTABLE,
                               PLANT_BETWEEN_RUNS | set(PLANT_IO_PARAMS)),
        # The control law and its gains can be switched on a running controller; its model cannot.
        CONTROLLER_NODE: {**_read_only({**MODEL_PARAMS, **node_common, **CONTROLLER_LOOP_PARAMS}),
                          **CONTROLLER_PARAMS},
        # The force can be changed while running; the node's loop cannot.
        DISTURBANCE_NODE: {**DISTURBANCE_PARAMS,
                           **_read_only({'qos_depth': QOS_DEPTH, 'realtime_priority': REALTIME_PRIORITY,
                                         **DISTURBANCE_LOOP_PARAMS,
                                         'peers.plant': PEER_PLANT})},
        RECORDER_NODE: _read_only({'qos_depth': QOS_DEPTH, **RECORDER_PARAMS, 'peers.plant': PEER_PLANT,
                                   'peers.controller': PEER_CONTROLLER,
                                   'peers.disturbance': PEER_DISTURBANCE}, between_runs=RECORDER_BETWEEN_RUNS),
        REPLAY_NODE: _read_only(REPLAY_PARAMS),
        # The beam model (the plant's, for the deflection channel) and the server: fixed at start.
        LIVE_NODE: _read_only({**MODEL_PARAMS, **LIVE_PARAMS}),
    }


# Parameters rclpy declares on every node itself (not in the tables; a parameter file may set them).
ROS_OWNED = frozenset({'use_sim_time', 'start_type_description_service'})


def node_table(node: str) -> dict[str, ParamSpec]:
    """The parameter table node ``node`` declares."""
    return dict(_tables()[node])


def run_nodes() -> dict[str, dict[str, ParamSpec]]:
    """The tables of the four nodes of a run (plant, controller, disturbance, recorder)."""
    return {n: node_table(n) for n in (PLANT_NODE, CONTROLLER_NODE, DISTURBANCE_NODE, RECORDER_NODE)}


def all_nodes() -> dict[str, dict[str, ParamSpec]]:
    """Every node's table, replay_node and live_node included, in NODE_ORDER."""
    return {n: node_table(n) for n in NODE_ORDER}


def known_names() -> set[str]:
    """Every parameter name some node of a run declares."""
    names: set[str] = set()
    for table in run_nodes().values():
        names |= set(table)
    return names

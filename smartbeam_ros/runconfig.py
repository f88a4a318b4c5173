"""One run's configuration, shared by the in-process simulation and the ROS graph.

A run is defined by ROS 2 parameter files plus the command line's choices
(controller, disturbance preset, rate, duration, mode). Each node reads its
own view of the files (``/**`` then its own section), exactly as rclpy would;
``RunConfig`` resolves those views once, validates them with the owning
modules' ParamSpecs, and can write them back as one parameter file that the
graph's nodes are started with. The in-process simulation is built from the
same views, so both paths see identical numbers.

Precedence, lowest first: spec defaults < disturbance preset named on the
command line < parameter files < explicit command-line options.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, Sequence

import yaml

from . import __version__
from .params import ConfigError, ParamSpec, load_param_files, resolve, spec_table
from .topics import RECORDED_TOPICS

PLANT_NODE = 'plant_node'
CONTROLLER_NODE = 'controller_node'
DISTURBANCE_NODE = 'disturbance_node'
RECORDER_NODE = 'recorder_node'
REPLAY_NODE = 'replay_node'

MODES = ('lockstep', 'realtime')

# Shared by plant and controller: both must agree on the sample period.
SAMPLE_RATE = ParamSpec('sample_rate', 1000.0, 'double', 'Sample rate of the loop', 'Hz',
                        low=0.0, low_open=True, high=100000.0)

# Every node's data-topic QoS: keep-all lets a slow subscriber (the recorder)
# slow the lockstep loop down instead of losing samples; in real time nothing
# may block, so a bounded keep-last queue is used there.
QOS_DEPTH = ParamSpec('qos_depth', 0, 'int',
                      'Data topics: 0 = reliable keep-all (lockstep: lossless back-pressure); '
                      'N > 0 = reliable keep-last N (real time: publishing never blocks)',
                      low=0, high=100000)

# Real time on a loaded machine: the loop's two ends may run under SCHED_FIFO.
REALTIME_PRIORITY = ParamSpec('realtime_priority', 0, 'int',
                              'SCHED_FIFO priority for every thread of the node (0: normal '
                              'scheduling; needs CAP_SYS_NICE, else a warning and normal scheduling)',
                              low=0, high=98)

PLANT_PARAMS = spec_table([
    SAMPLE_RATE,
    QOS_DEPTH,
    REALTIME_PRIORITY,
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
    ParamSpec('start_settle', 0.5, 'double',
              'After the graph is connected, wait this long before sample 0 so that the other '
              "nodes' publishers also finish matching the recorder (DDS matches each side "
              'separately)', 's', low=0.0, high=60.0),
    ParamSpec('progress_interval', 0.0, 'double',
              'Print "progress k/K" to stdout this often (0: never)', 's', low=0.0),
])

# The disturbance node's own loop (the force itself is disturbance.DISTURBANCE_PARAMS).
DISTURBANCE_NODE_PARAMS = spec_table([
    QOS_DEPTH,
    ParamSpec('trigger', 'clock', 'string',
              'clock: one value per /clock tick (lockstep); timer: own wall-clock timer (real time)',
              choices=('clock', 'timer')),
    ParamSpec('publish_rate', 1000.0, 'double', 'Timer rate when trigger is timer', 'Hz',
              low=0.0, low_open=True, high=100000.0),
])


RECORDER_PARAMS = spec_table([
    QOS_DEPTH,
    ParamSpec('output', '', 'string',
              'Bag directory to create (must not exist); empty: rosbag2_YYYY_MM_DD-HH_MM_SS in the '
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


def _lazy_specs():
    # Imported here so that `smartbeam model` does not pay for the controller stack.
    from .controllers import CONTROLLER_PARAMS
    from .disturbance import DISTURBANCE_PARAMS, PRESETS
    from .model import MODEL_PARAMS
    return MODEL_PARAMS, CONTROLLER_PARAMS, DISTURBANCE_PARAMS, PRESETS


def node_specs() -> dict[str, dict[str, ParamSpec]]:
    """Every node's parameter table (the nodes declare exactly these)."""
    model, ctrl, dist, _ = _lazy_specs()
    return {
        PLANT_NODE: {**model, **PLANT_PARAMS},
        CONTROLLER_NODE: {**model, **ctrl, 'sample_rate': SAMPLE_RATE, 'qos_depth': QOS_DEPTH,
                          'realtime_priority': REALTIME_PRIORITY},
        DISTURBANCE_NODE: {**dist, **DISTURBANCE_NODE_PARAMS},
        RECORDER_NODE: dict(RECORDER_PARAMS),
    }


def _known_everywhere(specs: dict[str, dict[str, ParamSpec]]) -> set[str]:
    names: set[str] = set()
    for table in specs.values():
        names |= set(table)
    return names


def unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        parts = key.split('.')
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out


class _NoAliasDumper(yaml.SafeDumper):
    # rcl's YAML parser rejects anchors/aliases, which shared default lists would produce.
    def ignore_aliases(self, data):
        return True


@dataclass
class RunConfig:
    controller: str
    disturbance: str
    mode: str
    sample_rate: float
    duration: float
    views: dict[str, dict[str, Any]]
    param_files: list[str] = field(default_factory=list)

    @property
    def plant(self) -> dict[str, Any]:
        return self.views[PLANT_NODE]

    @property
    def controller_params(self) -> dict[str, Any]:
        return self.views[CONTROLLER_NODE]

    @property
    def disturbance_params(self) -> dict[str, Any]:
        return self.views[DISTURBANCE_NODE]

    @property
    def n_steps(self) -> int:
        return int(round(self.duration * self.sample_rate))

    # -------------------------------------------------------------- objects
    def build_plant(self):
        from .model import BeamModel
        return BeamModel(self.plant, source=PLANT_NODE)

    def build_controller(self):
        from .controllers import ModalController
        from .model import BeamModel
        ctrl_model = BeamModel(self.controller_params, source=CONTROLLER_NODE)
        return ModalController(ctrl_model, self.controller_params, 1.0 / self.sample_rate)

    def build_disturbance(self):
        from .disturbance import Disturbance
        return Disturbance(self.disturbance_params)

    def voltage_limit(self):
        p = self.controller_params
        return p['actuation.voltage_limit'] if p['actuation.voltage_limit_enabled'] else None

    def to_dict(self, source: str) -> dict[str, Any]:
        """The self-description stored in every bag."""
        return {
            'package': 'smartbeam_ros',
            'version': __version__,
            'source': source,
            'controller': self.controller,
            'disturbance': self.disturbance,
            'disturbance_info': self.build_disturbance().describe(),
            'mode': self.mode if source == 'graph' else 'simulation',
            'sample_rate': self.sample_rate,
            'duration': self.duration,
            'n_steps': self.n_steps,
            'voltage_limit': self.voltage_limit(),
            'plant': copy.deepcopy(self.plant),
            'controller_params': copy.deepcopy(self.controller_params),
            'disturbance_params': copy.deepcopy(self.disturbance_params),
            'param_files': list(self.param_files),
        }

    def node_param_document(self, extra: dict[str, dict[str, Any]] | None = None) -> dict:
        """A ROS 2 parameter file body carrying every node's resolved view."""
        doc = {}
        for node, view in self.views.items():
            merged = dict(view)
            merged.update((extra or {}).get(node, {}))
            # Empty arrays carry no type in a ROS parameter file; the node's
            # declared default is the same empty list.
            merged = {k: v for k, v in merged.items() if not (isinstance(v, list) and not v)}
            doc[node] = {'ros__parameters': unflatten(merged)}
        return doc

    def write_node_params(self, path: str, extra: dict[str, dict[str, Any]] | None = None) -> str:
        with open(path, 'w', encoding='utf-8') as f:
            yaml.dump(self.node_param_document(extra), f, Dumper=_NoAliasDumper, sort_keys=True)
        return path


def build_run_config(controller: str | None = None, disturbance: str | None = None,
                     sample_rate: float | None = None, duration: float | None = None,
                     mode: str | None = None, param_files: Sequence[str] = (),
                     overrides: dict[str, Any] | None = None) -> RunConfig:
    """Resolve every node's view; raise ConfigError on anything invalid.

    ``overrides`` apply to every node that knows the name (like ``-p`` on all).
    """
    from .controllers import CONTROLLER_TYPES
    specs = node_specs()
    _, _, _, presets = _lazy_specs()
    known = _known_everywhere(specs)
    files = list(param_files or ())
    if disturbance is not None and disturbance not in presets:
        raise ConfigError(f'disturbance {disturbance!r} is invalid; allowed: one of '
                          + ', '.join(presets))
    if controller is not None and controller not in CONTROLLER_TYPES:
        raise ConfigError(f'controller {controller!r} is invalid; allowed: one of '
                          + ', '.join(CONTROLLER_TYPES))
    cli: dict[str, Any] = dict(overrides or {})
    if controller is not None:
        cli['controller_type'] = controller
    if sample_rate is not None:
        cli['sample_rate'] = sample_rate
    if duration is not None:
        cli['duration'] = duration
    if mode is not None:
        cli['mode'] = mode
    for name in cli:
        if name not in known:
            raise ConfigError(f'unknown parameter {name}')

    views: dict[str, dict[str, Any]] = {}
    for node, table in specs.items():
        raw = load_param_files(files, [node])
        for name in raw:
            if name not in known:
                where = next((f for f in files if name in load_param_files([f], [node])), '')
                raise ConfigError(f'{where}: unknown parameter {name}' if where else
                                  f'unknown parameter {name}')
        base: dict[str, Any] = {}
        if node == DISTURBANCE_NODE and disturbance is not None:
            base.update(presets[disturbance])
        base.update({k: v for k, v in raw.items() if k in table})
        if node == DISTURBANCE_NODE and disturbance is not None:
            base['disturbance.type'] = presets[disturbance]['disturbance.type']
        base.update({k: v for k, v in cli.items() if k in table})
        source = ', '.join(files) if files else ''
        views[node] = resolve(table, base, source=source)

    plant = views[PLANT_NODE]
    ctrl = views[CONTROLLER_NODE]
    if ctrl['sample_rate'] != plant['sample_rate']:
        raise ConfigError(f'parameter sample_rate differs between plant_node ({plant["sample_rate"]:g}) '
                          f'and controller_node ({ctrl["sample_rate"]:g}); allowed: the same rate')
    dist_name = disturbance
    if dist_name is None:
        dist_name = _preset_name(views[DISTURBANCE_NODE], presets)
    return RunConfig(controller=ctrl['controller_type'], disturbance=dist_name, mode=plant['mode'],
                     sample_rate=plant['sample_rate'], duration=plant['duration'], views=views,
                     param_files=files)


def _preset_name(dist_view: dict[str, Any], presets: dict[str, dict[str, Any]]) -> str:
    """The preset a disturbance view equals, else its type with '(custom)'."""
    for name, preset in presets.items():
        if all(dist_view.get(k) == v for k, v in preset.items()):
            return name
    return dist_view['disturbance.type'] + ' (custom)'

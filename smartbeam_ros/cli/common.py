"""Arguments and output shared by the commands that define a run (simulate, run, study)."""
from __future__ import annotations

import sys

from ..formatting import number
from ..params import ConfigError, parse_override
from ..runconfig import RunConfig, build_run_config


def add_run_arguments(p, with_mode: bool = False) -> None:
    from ..controllers import CONTROLLER_PARAMS, CONTROLLER_TYPES
    from ..disturbance import DISTURBANCE_PARAMS
    from ..experiment import DEFAULT_DURATION
    from ..locations import preset_names
    from ..node_params import PLANT_NODE, node_table
    from ..runconfig import DISTURBANCE_PRESET_PREFIX
    # The defaults named here are the specs' own, so the help cannot drift from them.
    plant = node_table(PLANT_NODE)
    p.add_argument('--controller', choices=CONTROLLER_TYPES, default=None,
                   help='control law (default: controller_type from the parameter files, '
                        f"else {CONTROLLER_PARAMS['controller_type'].default})")
    p.add_argument('--disturbance', choices=tuple(preset_names(DISTURBANCE_PRESET_PREFIX)), default=None,
                   help='disturbance preset: impulse = 1 N for 1 s (abstract), impulse_10n = '
                        '10 N for 2 s (section 3.2), sine = 0.5 N at 20 Hz, none (default: the '
                        'disturbance.* parameters of the parameter files, else the preset '
                        f"{DISTURBANCE_PARAMS['disturbance.type'].default})")
    p.add_argument('--duration', type=float, default=None, metavar='S',
                   help=f'simulated time in seconds (default: duration from the parameter files, '
                        f'else {DEFAULT_DURATION:g})')
    p.add_argument('--rate', type=float, default=None, metavar='HZ',
                   help='sample rate in Hz (default: sample_rate from the parameter files, else '
                        f"{plant['sample_rate'].default:g})")
    if with_mode:
        p.add_argument('--mode', choices=('lockstep', 'realtime'), default=None,
                       help='lockstep (simulated time) or realtime (wall clock) (default: mode from '
                            f"the parameter files, else {plant['mode'].default})")
    p.add_argument('--params-file', action='append', default=[], dest='params_files', metavar='F',
                   help='ROS 2 parameter file (repeatable; later files win)')
    p.add_argument('-p', '--param', action='append', default=[], dest='overrides',
                   metavar='NAME:=VALUE',
                   help='override a parameter for every node that has it (NODE:NAME:=VALUE for '
                        'one node, e.g. controller_node:piezo.d31; a single value for a per-mode '
                        'list sets every mode)')
    p.add_argument('--event', action='append', default=[], dest='events', metavar='T:NAME=VALUE',
                   help='change a run-time parameter of the controller or the disturbance at T s '
                        'of experiment time (repeatable; VALUE as -p writes it), e.g. '
                        '1.5:controller_type=psmc_aac or 2.5:pd.kd=50.0')
    p.add_argument('--allow-unstable', action='store_true',
                   help='run even when the sampled PD/PSMC loop is unstable (spectral radius >= 1)')


def config_from_args(args) -> RunConfig:
    from ..experiment import DEFAULT_DURATION
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f'--duration {args.duration!r} is invalid; allowed: > 0 s')
    if args.rate is not None and not args.rate > 0:
        raise ConfigError(f'--rate {args.rate!r} is invalid; allowed: > 0 Hz')
    from ..events import parse_event
    overrides = dict(parse_override(o) for o in args.overrides)
    events = [parse_event(e) for e in getattr(args, 'events', [])]

    def build(duration):
        return build_run_config(controller=args.controller, disturbance=args.disturbance,
                                sample_rate=args.rate, duration=duration,
                                mode=getattr(args, 'mode', None), param_files=args.params_files,
                                overrides=overrides, events=events)
    cfg = build(args.duration) if args.duration is not None else None
    if cfg is None:
        # The plant's own default (0: until stopped) means nothing for a recorded run.
        first = build_run_config(controller=args.controller, disturbance=args.disturbance,
                                 sample_rate=args.rate, mode=getattr(args, 'mode', None),
                                 param_files=args.params_files, overrides=overrides)
        cfg = build(first.duration if first.duration > 0 else DEFAULT_DURATION)
    return cfg


def check_stable(cfg: RunConfig, allow_unstable: bool, command: str) -> None:
    """An unstable sampled loop is refused (exit 2) unless the user insists (then a warning)."""
    from ..experiment import check_stable as check
    warning = check(cfg, allow_unstable)
    if warning:
        print(f'smartbeam {command}: warning: {warning}', file=sys.stderr)


def print_metrics(result: dict, out) -> None:
    """Human-readable metrics (JSON has the same numbers)."""
    m = result['metrics']
    print(f"controller {result['controller']}, disturbance {result['disturbance']}", file=out)
    n = len(m['q_peak'])
    print('mode  q_peak        q_rms         settling_s  steady_amp', file=out)
    for i in range(n):
        ss = m.get('steady_state_amplitude') or [None] * n
        print(f'{i + 1:<5} {number(m["q_peak"][i]):<13} {number(m["q_rms"][i]):<13} '
              f'{number(m["settling_time_s"][i]):<11} {number(ss[i])}', file=out)
    print('act   v_peak_V      v_rms_V       limit_frac', file=out)
    for j in range(len(m['v_peak'])):
        lf = m.get('voltage_limit_fraction') or [0.0] * len(m['v_peak'])
        print(f'{j + 1:<5} {number(m["v_peak"][j]):<13} {number(m["v_rms"][j]):<13} {number(lf[j])}',
              file=out)
    for e in result.get('events') or []:
        print(f"switch at {e['t']:g} s (sample {e['k']}): {e['node']} {e['name']} = {e['value']}", file=out)
    for seg in result.get('segments') or []:
        sm = seg['metrics']
        print(f"segment {seg['t_start']:.3f} .. {seg['t_end']:.3f} s (from {seg['after']}): q_rms "
              + ', '.join(number(v) for v in sm['q_rms']) + '; v_rms '
              + ', '.join(number(v) for v in sm['v_rms']) + ' V', file=out)

"""`smartbeam model`: print the modal beam model a parameter set describes.

    smartbeam model [--params-file F ...] [-p name:=value ...] [--node plant_node] [--json]
    smartbeam model --controller pd|psmc_aac [--rate HZ] [--params-file F ...] [-p name:=value ...]

The parameter files are ROS 2 files, the same ones the nodes read
(``/**: {ros__parameters: {beam: {...}, piezo: {...}, load: {...}}}``); each
file contributes its ``/**`` section, then the section of ``--node`` (default
``plant_node``, the node that owns the model). Later files and then ``-p``
overrides win (``-p node:name:=value`` only when ``node`` is ``--node``; a single value
for an array parameter is its one-element list).

Validation: every key in the model namespaces ``beam.*``, ``piezo.*`` and
``load.*`` is checked strictly against ``model.MODEL_PARAMS``, name and value
(an unknown name there is a typo and an error). Any other key must belong to
another node's parameter table (``runconfig.node_specs()``: plant,
controller, disturbance, recorder); such keys are ignored here (``smartbeam
simulate`` and ``run`` validate their values), and a key no table knows is an
error, as it is for ``smartbeam run``. A ``-p`` override must name a model
parameter. Any error is one line on stderr naming the parameter, its value
and what is allowed, exit code 2.

Tuning help (``--controller``): the run's configuration is resolved as
``smartbeam run`` resolves it (every node's view of the files, ``-p`` applying
to every node that has the name, controller and rate from the options), and
the sampled closed loop of the law's linear part on the plant's model with
the controller's own model copy is printed: every pole z, its continuous
equivalent s = ln(z)/T as natural frequency (Hz) and damping ratio, the mode
it belongs to (participation factors), and the spectral radius. It is the
loop ``controllers.linear_loop`` builds, the one the start-up check and the
controller node's run-time stability guard use, so they agree.
"""
from __future__ import annotations

import difflib
import os
import sys

import numpy as np

from ..formatting import dump_json, number
from ..model import MODEL_PARAMS, BeamModel
from ..params import ConfigError, expand_scalar, load_param_file, parse_override, split_node_name

MODEL_NAMESPACES = tuple(sorted({name.split('.', 1)[0] for name in MODEL_PARAMS}))
DEFAULT_NODE = 'plant_node'
TUNED = ('pd', 'psmc_aac')


def register(subparsers):
    p = subparsers.add_parser(
        'model', help='print the modal beam model (frequencies, damping, mu, alpha)',
        description='Print the Galerkin modal model of the beam and its piezo patches: '
                    'natural frequencies, damping ratios, m/c/k, D, C_p, mu and alpha. '
                    'Keys under beam.*, piezo.* and load.* are validated strictly; any other key '
                    'must be a parameter of another smartbeam_ros node, and is ignored here.')
    p.add_argument('--params-file', action='append', default=[], metavar='F', dest='params_files',
                   help='ROS 2 parameter file (repeatable; later files override earlier ones)')
    p.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                   dest='overrides', help='override one model parameter (value parsed as YAML)')
    p.add_argument('--node', default=DEFAULT_NODE,
                   help=f'node section to read besides /** (default {DEFAULT_NODE})')
    p.add_argument('--controller', choices=TUNED, default=None,
                   help='also print the sampled closed loop of this law (its linear part): poles '
                        'with frequency and damping ratio per mode, spectral radius; -p then takes '
                        'any node parameter (gains, sample_rate, ...)')
    p.add_argument('--rate', type=float, default=None, metavar='HZ',
                   help='sample rate of the loop for --controller (default: sample_rate from the '
                        'files, else 1000)')
    p.add_argument('--json', action='store_true', help='print one JSON object instead of tables')
    p.set_defaults(handler=run, func=run)
    return p


# ------------------------------------------------------------------ loading
def _is_model_key(name: str) -> bool:
    return name.split('.', 1)[0] in MODEL_NAMESPACES


def _check_known(name: str, source: str) -> None:
    if name in MODEL_PARAMS:
        return
    close = difflib.get_close_matches(name, list(MODEL_PARAMS), n=1, cutoff=0.75)
    hint = f' (did you mean {close[0]}?)' if close else ''
    raise ConfigError(f'{source}: unknown parameter {name}{hint}; allowed: '
                      + ', '.join(f'{ns}.*' for ns in MODEL_NAMESPACES) + ' names of the model')


def _other_known_names() -> set[str]:
    from ..node_params import known_names  # pulls in the controller tables: only when a file is given
    return known_names()


def load_model_params(files, overrides, node: str = DEFAULT_NODE) -> dict:
    """Validated model parameters from ROS 2 parameter files and ``name:=value`` overrides."""
    values: dict = {}
    others: set[str] | None = None
    for path in files or ():
        raw = load_param_file(path, [node] if node else None)
        for name, value in raw.items():
            if not _is_model_key(name):
                if others is None:
                    others = _other_known_names()
                if name not in others:
                    close = difflib.get_close_matches(name, sorted(others | set(MODEL_PARAMS)),
                                                      n=1, cutoff=0.75)
                    hint = f' (did you mean {close[0]}?)' if close else ''
                    raise ConfigError(f'{path}: unknown parameter {name} = {value!r}{hint}; allowed: '
                                      'the parameters of the smartbeam_ros nodes')
                continue
            _check_known(name, path)
            values[name] = MODEL_PARAMS[name].validate(value, path)
    for text in overrides or ():
        name, value = parse_override(text)
        target, name = split_node_name(name)
        if target is not None and target != node:
            continue   # -p other_node:name:=value is for another node's model
        _check_known(name, f'-p {text}')
        spec = MODEL_PARAMS[name]
        values[name] = spec.validate(expand_scalar(spec, value), f'-p {name}')
    return values


def build_model(files, overrides, node: str = DEFAULT_NODE) -> BeamModel:
    values = load_model_params(files, overrides, node)
    source = files[0] if len(files or ()) == 1 and not overrides else ''
    with np.errstate(all='ignore'):  # overflow shows up as a non-finite model, reported below
        model = BeamModel(values, source=source)
        _check_finite(model)
    return model


def _check_finite(model: BeamModel) -> None:
    for name in ('omega', 'm', 'c', 'k', 'mu', 'alpha', 'load_vector'):
        arr = np.asarray(getattr(model, name), dtype=float)
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f'the parameters give a non-finite model ({name} = {arr.ravel().tolist()!r}); '
                              'allowed: physical dimensions and materials whose modal quantities '
                              'are finite doubles')


# ------------------------------------------------------------------ output
def model_json(model: BeamModel) -> dict:
    """BeamModel.summary() plus the derived constants a reader needs to check it."""
    out = model.summary()
    out.update({
        'length': model.length,
        'area': model.area,
        'inertia': model.inertia,
        'psi': model.psi,
        'bonding': model.params['piezo.bonding'],
        'num_actuators': model.n_actuators,
        'num_sensors': model.n_sensors,
        'actuator_patches': list(model.actuator_patches),
        'sensor_patches': list(model.sensor_patches),
        'slope_difference': model.slope_difference.tolist(),
        'load_distribution': model.params['load.distribution'],
        'params': dict(model.params),
    })
    return out


def _matrix(title: str, rows, row_label: str, col_label: str, unit: str) -> list[str]:
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    lines = [f'{title} [{unit}] ({rows.shape[0]} x {rows.shape[1]}, rows: {row_label}, columns: {col_label})']
    lines.append(' ' * 10 + ''.join(f'{col_label} {j + 1}'.rjust(14) for j in range(rows.shape[1])))
    for i, r in enumerate(rows):
        lines.append(f'  {row_label} {i + 1}'.ljust(10) + ''.join(f'{v:14.5g}' for v in r))
    return lines


def number6(x: float) -> str:
    return number(float(x), 6)


def format_text(model: BeamModel) -> str:
    p = model.params
    norm = 'mass-normalised (m_i = 1)' if model.mass_normalized else 'un-normalised classical shapes'
    lines = [
        f'beam: {model.bc}, L = {number6(model.length)} m, N = {model.n_modes} modes, {norm}',
        f'  A = {number6(model.area)} m^2, I = {number6(model.inertia)} m^4, '
        f'EI = {number6(model.EI)} N m^2, rho*A = {number6(model.rhoA)} kg/m',
        '',
        f'{"mode":>4} {"f [Hz]":>12} {"omega [rad/s]":>14} {"zeta":>10} '
        f'{"m":>12} {"c":>12} {"k":>12} {"b_f (load)":>12}',
    ]
    for i in range(model.n_modes):
        lines.append(f'{i + 1:>4d} {model.frequencies_hz[i]:12.6g} {model.omega[i]:14.6g} '
                     f'{model.damping_ratios[i]:10.4g} {model.m[i]:12.6g} {model.c[i]:12.6g} '
                     f'{model.k[i]:12.6g} {model.load_vector[i]:12.6g}')
    lines += [
        ('  units: m kg, c N s/m, k N/m (classical shapes)' if not model.mass_normalized else
         '  units: per unit modal mass (m = 1, c 1/s, k 1/s^2)')
        + f'; b_f = modal force per unit h, load {p["load.distribution"]}, y0 = {number6(p["load.y0"])}',
        '',
        f'piezo: bonding {p["piezo.bonding"]}, D = {number6(model.D_patch)} N m/V, psi = {number6(model.psi)}, '
        f'C_p = {number6(model.C_p_patch * 1e9)} nF',
        f'{"patch":>5} {"x1 [m]":>10} {"x2 [m]":>10} {"role":>9}',
    ]
    for j, pt in enumerate(model.patches):
        lines.append(f'{j + 1:>5d} {pt.x1:10.5g} {pt.x2:10.5g} {pt.role:>9}')
    lines.append(f'  actuators: patches {[i + 1 for i in model.actuator_patches]}, '
                 f'sensors: patches {[i + 1 for i in model.sensor_patches]}')
    lines.append('')
    lines += _matrix('mu (modal input, M q\'\' + C q\' + K q = b_f h + mu v_a)', model.mu,
                     'mode', 'act', 'N/V')
    lines.append('')
    lines += _matrix('alpha (sensor gain, v_s = alpha q)', model.alpha, 'sen', 'mode', 'V/m')
    return '\n'.join(lines)


# ------------------------------------------------------------------ tuning help
def closed_loop(args):
    """(plant model, SampledLoop, summary dict) of the run ``--controller`` describes."""
    from ..controllers import LINEARISATION, linear_loop
    from ..runconfig import build_run_config
    if args.rate is not None and not (np.isfinite(args.rate) and args.rate > 0):
        raise ConfigError(f'--rate {args.rate!r} is invalid; allowed: > 0 Hz')
    if args.node != DEFAULT_NODE:
        raise ConfigError(f'--node {args.node} is invalid with --controller; allowed: {DEFAULT_NODE} '
                          '(the loop uses the plant\'s and the controller\'s own views)')
    overrides = dict(parse_override(o) for o in args.overrides)
    cfg = build_run_config(controller=args.controller, sample_rate=args.rate,
                           param_files=args.params_files, overrides=overrides)
    with np.errstate(all='ignore'):
        plant = cfg.build_plant()
        _check_finite(plant)
        ctrl = cfg.build_controller()
    T = 1.0 / cfg.sample_rate
    loop = linear_loop(plant, ctrl.model, cfg.controller_params, T)
    rho = loop.spectral_radius
    names = ('pd.kp', 'pd.kd') if args.controller == 'pd' else ('psmc.kchi', 'psmc.kd')
    poles = [{'z_re': r['z'].real, 'z_im': r['z'].imag, 'abs': r['abs'], 'pair': r['pair'],
              'f_hz': r['f_hz'], 'zeta': r['zeta'], 'mode': r['mode']} for r in loop.poles()]
    summary = {'controller': args.controller, 'sample_rate': cfg.sample_rate, 'sample_period': T,
               'gains': {names[0]: loop.kp.tolist(), names[1]: loop.kd.tolist()},
               'velocity_filter_hz': loop.velocity_filter_hz,
               'controller_modes': ctrl.model.n_modes, 'linearisation': LINEARISATION[args.controller],
               'spectral_radius': rho, 'stable': bool(rho < 1.0), 'poles': poles}
    return plant, loop, summary


def _pole_z(p: dict) -> str:
    if p['pair']:
        return f'{p["z_re"]:.6g} ± {abs(p["z_im"]):.6g}j'
    return f'{p["z_re"]:.6g}'


def format_closed_loop(model: BeamModel, summary: dict) -> str:
    c = summary
    gains = ', '.join(f'{k} = {", ".join(f"{v:g}" for v in vals)}' for k, vals in c['gains'].items())
    filt = (f'velocity filter {c["velocity_filter_hz"]:g} Hz' if c['velocity_filter_hz']
            else 'plain backward difference')
    verdict = 'stable' if c['stable'] else 'UNSTABLE (>= 1): smartbeam run refuses it without --allow-unstable'
    lines = [
        f'sampled closed loop: {c["controller"]} at {c["sample_rate"]:g} Hz (T = {number6(c["sample_period"])} s), '
        f'{gains}, {filt}',
        f'  {c["linearisation"]}',
        f'  plant: {model.n_modes} modes; controller model: {c["controller_modes"]} modes '
        '(q_hat = alpha^+ v_s, v_a = mu^+ u); the loop of the stability check',
        f'  spectral radius {c["spectral_radius"]:.6g}: {verdict}',
        '',
        f'{"mode":>4} {"open-loop f [Hz]":>16} {"zeta":>9}   {"pole z":>24} {"|z|":>9} '
        f'{"f [Hz]":>10} {"zeta":>9}',
    ]
    for i in range(model.n_modes):
        rows = [p for p in c['poles'] if p['mode'] == i + 1]
        head = f'{i + 1:>4d} {model.frequencies_hz[i]:16.6g} {model.damping_ratios[i]:9.4g}'
        if not rows:
            lines.append(head + '   (no pole of its own)')
        for j, p in enumerate(rows):
            f = '-' if p['f_hz'] is None else f'{p["f_hz"]:.6g}'
            z = '-' if p['zeta'] is None else f'{p["zeta"]:.4g}'
            lines.append((head if j == 0 else ' ' * len(head))
                         + f'   {_pole_z(p):>24} {p["abs"]:9.6g} {f:>10} {z:>9}')
    lines += ['  z: pole of the sampled loop; f = |s| / (2 pi), zeta = -Re(s) / |s| with s = ln(z) / T',
              '  (a real z < 0 sits at the Nyquist frequency); each pole is listed under the mode '
              'its participation factors point to']
    return '\n'.join(lines)


def run(args) -> int:
    try:
        if args.controller:
            model, _, loop_summary = closed_loop(args)
        else:
            model, loop_summary = build_model(args.params_files, args.overrides, args.node), None
    except ConfigError as exc:
        msg = ' '.join(str(exc).splitlines())
        print(f'smartbeam model: error: {msg}', file=sys.stderr)
        return 2
    if args.json:
        doc = model_json(model)
        if loop_summary is not None:
            doc['closed_loop'] = loop_summary
        text = dump_json(doc)
    else:
        text = format_text(model)
        if loop_summary is not None:
            text += '\n\n' + format_closed_loop(model, loop_summary)
    try:
        print(text)
        sys.stdout.flush()
    except BrokenPipeError:  # `smartbeam model | head`: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    return 0

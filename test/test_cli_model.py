"""`smartbeam model` end to end (issue 2, items 6 and 8), as a user runs it:
``python -m smartbeam_ros.cli model ...`` in a subprocess, with ROS 2 parameter
files written to tmp_path. Expected numbers are closed forms of the paper's
beam (see test_model.py), not the model's own output.

Every bad input the issue lists runs in its own interpreter (exit code 2, one
line on stderr, no traceback); the further cases, and the option checks, call
``smartbeam_ros.cli.main(argv)`` in-process to keep the suite fast (an
interpreter start costs about 0.9 s, mostly importing scipy).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Paper beam (Table 1/2) closed forms.
L = 0.3
EI = 193e9 * 0.03 * 0.5e-3 ** 3 / 12
RHOA = 8030.0 * 0.03 * 0.5e-3
SQ = math.sqrt(EI / RHOA)
F_SS = [(i * math.pi / L) ** 2 * SQ / (2 * math.pi) for i in (1, 2, 3, 4)]
F_CANT = [(b / L) ** 2 * SQ / (2 * math.pi) for b in (1.87510407, 4.69409113, 7.85475744)]
D = 68e9 * 190e-12 * 0.025 * (0.5e-3 + 0.35e-3) / 2
CP = 1800 * 8.8541878128e-12 * 0.025 * 0.075 / 0.35e-3
NORM = math.sqrt(2 / (RHOA * L))


def smartbeam(*args, timeout=60):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONPATH=REPO)
    return subprocess.run([sys.executable, '-m', 'smartbeam_ros.cli', *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def write_params(path, text: str) -> str:
    path.write_text(text, encoding='utf-8')
    return str(path)


def ros_params(body: str, section: str = '/**') -> str:
    """A ROS 2 parameter file; ``body`` is YAML under ros__parameters (2-space indented)."""
    lines = '\n'.join('    ' + ln for ln in body.strip('\n').splitlines())
    return f'{section}:\n  ros__parameters:\n{lines}\n'


class Result:
    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def smartbeam_inproc(*args):
    """cli.main(argv) in this process, stdout/stderr captured."""
    import contextlib
    import io

    from smartbeam_ros import cli
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(list(args))
        except SystemExit as exc:  # argparse
            rc = exc.code
    return Result(rc, out.getvalue(), err.getvalue())


def model_json(*args, inproc=False):
    r = (smartbeam_inproc if inproc else smartbeam)('model', '--json', *args)
    assert r.returncode == 0, r.stderr
    assert 'Traceback' not in r.stderr
    return json.loads(r.stdout)


# ----------------------------------------------------------------- good input
def test_json_defaults_are_the_paper_beam():
    out = model_json()
    assert {'frequencies_hz', 'damping_ratios', 'mu', 'alpha'} <= set(out)
    f = out['frequencies_hz']
    assert len(f) == 2 and round(f[0], 2) == 12.35 and round(f[1], 2) == 49.40
    assert f == pytest.approx(F_SS[:2], rel=1e-9)
    assert out['damping_ratios'] == pytest.approx([0.0068 / (2 * RHOA * L / 2 * 2 * math.pi * F_SS[0]),
                                                   0.028 / (2 * RHOA * L / 2 * 2 * math.pi * F_SS[1])], rel=1e-9)
    mu, alpha = out['mu'], out['alpha']
    assert len(mu) == 2 and all(len(r) == 2 for r in mu)  # N rows of N_a
    assert len(alpha) == 2 and all(len(r) == 2 for r in alpha)  # N_s rows of N
    # model.md: mu (mass-normalised) -6.62e-3, -6.62e-3; -2.877e-2, +2.877e-2
    assert mu[0] == pytest.approx([-6.62e-3, -6.62e-3], abs=5e-6)
    assert mu[1] == pytest.approx([-2.877e-2, 2.877e-2], abs=5e-6)
    # closed form: D * sqrt(2/(rho A L)) * (i pi/L)(cos(i pi x2/L) - cos(i pi x1/L))
    for i in (1, 2):
        for k, xc in enumerate((0.09, 0.21)):
            x1, x2 = xc - 0.0375, xc + 0.0375
            ref = D * NORM * (i * math.pi / L) * (math.cos(i * math.pi * x2 / L) - math.cos(i * math.pi * x1 / L))
            assert mu[i - 1][k] == pytest.approx(ref, rel=1e-9)
            assert alpha[k][i - 1] == pytest.approx(-ref / CP, rel=1e-9)
    assert out['D'] == pytest.approx([D, D], rel=1e-12)
    assert out['C_p'] == pytest.approx([CP, CP], rel=1e-12)
    assert out['m'] == pytest.approx([1.0, 1.0])
    assert out['k'] == pytest.approx([(2 * math.pi * fi) ** 2 for fi in F_SS[:2]], rel=1e-9)
    assert out['load_vector'] == pytest.approx([NORM * L / math.pi, -NORM * L / (2 * math.pi)], rel=1e-9)


def test_params_file_sections_and_precedence(tmp_path):
    base = write_params(tmp_path / 'base.yaml', ros_params('''
beam:
  boundary_condition: cantilever
  num_modes: 2
piezo:
  centers: [0.09, 0.21]
  roles: [pair, actuator]
controller_type: pd            # another node's parameter: ignored by `model`
disturbance:
  type: impulse
''') + ros_params('beam: {num_modes: 3}', 'plant_node')
        + ros_params('beam: {num_modes: 5}', 'controller_node'))
    out = model_json('--params-file', base)
    assert out['boundary_condition'] == 'cantilever'
    assert out['num_modes'] == 3  # plant_node's section wins over /**, controller_node's is not read
    assert out['frequencies_hz'] == pytest.approx(F_CANT, rel=1e-7)
    assert len(out['mu']) == 3 and len(out['mu'][0]) == 2  # N_a = 2
    assert len(out['alpha']) == 1 and len(out['alpha'][0]) == 3  # N_s = 1
    # --node picks another section
    assert model_json('--params-file', base, '--node', 'controller_node', inproc=True)['num_modes'] == 5


def test_later_file_and_override_win(tmp_path):
    a = write_params(tmp_path / 'a.yaml', ros_params('beam: {num_modes: 3, boundary_condition: cantilever}'))
    b = write_params(tmp_path / 'b.yaml', ros_params('beam: {num_modes: 4}'))
    out = model_json('--params-file', a, '--params-file', b, inproc=True)
    assert out['num_modes'] == 4 and out['boundary_condition'] == 'cantilever'
    out = model_json('--params-file', a, '--params-file', b, '-p', 'beam.num_modes:=6',
                     '-p', 'beam.boundary_condition:=simply_supported', inproc=True)
    assert out['num_modes'] == 6
    assert out['frequencies_hz'][:4] == pytest.approx(F_SS, rel=1e-9)


def test_options_through_the_command_line():
    un = model_json('-p', 'beam.mass_normalized:=false', '-p', 'piezo.bonding:=pin_force', inproc=True)
    assert un['m'] == pytest.approx([RHOA * L / 2] * 2, rel=1e-12)  # 0.0180675 kg
    assert un['c'] == pytest.approx([0.0068, 0.028], rel=1e-9)  # Table 1
    psi = 193e9 * 0.03 * 0.5e-3 / (68e9 * 0.025 * 0.35e-3)
    assert un['psi'] == pytest.approx(psi, rel=1e-12)
    assert un['D'][0] == pytest.approx(D * psi / (psi + 4), rel=1e-12)
    pt = model_json('-p', 'load.distribution:=point', '-p', 'load.point_position:=0.1', '-p', 'beam.num_modes:=3',
                    inproc=True)
    assert pt['load_vector'] == pytest.approx([NORM * math.sin(i * math.pi / 3) for i in (1, 2, 3)], abs=1e-12)


def test_human_table():
    r = smartbeam('model')
    assert r.returncode == 0 and r.stderr == ''
    text = r.stdout
    assert '12.3503' in text and '49.4012' in text
    for word in ('f [Hz]', 'zeta', 'mu', 'alpha', 'C_p', 'D =', '0.002425'):
        assert word in text, word


# ------------------------------------------------------------------ bad input
# name -> (parameter file text or None, extra args, strings stderr must contain).
# SUBPROCESS: the cases issue 2 lists, each run in a fresh interpreter.
SUBPROCESS = {'zero_length', 'negative_length', 'zero_thickness', 'zero_modes', 'no_patches',
              'patch_outside_left', 'unknown_bc', 'nan', 'string_for_double', 'double_for_int',
              'missing_file', 'malformed_yaml'}
BAD = {
    'zero_length': (ros_params('beam: {length: 0.0}'), [], ['beam.length', '0.0', 'allowed', '> 0']),
    'negative_length': (ros_params('beam: {length: -0.3}'), [], ['beam.length', '-0.3', 'allowed', '> 0']),
    'zero_thickness': (ros_params('beam: {thickness: 0.0}'), [], ['beam.thickness', '0.0', 'allowed', '> 0']),
    'negative_patch_thickness': (ros_params('piezo: {thickness: -1.0e-4}'), [],
                                 ['piezo.thickness', '-0.0001', 'allowed', '> 0']),
    'zero_modes': (ros_params('beam: {num_modes: 0}'), [], ['beam.num_modes', '0', 'allowed', '>= 1']),
    'no_patches': (ros_params('piezo: {centers: []}'), [], ['piezo.centers', '[]', 'allowed', 'at least 1']),
    'patch_outside_left': (ros_params('piezo: {centers: [0.02, 0.21]}'), [],
                           ['piezo.centers', '0.02', 'allowed', 'inside the beam']),
    'patch_outside_right': (ros_params('piezo: {centers: [0.09, 0.29]}'), [],
                            ['piezo.centers', '0.29', 'allowed', 'inside the beam']),
    'patch_beyond_short_beam': (ros_params('beam: {length: 0.1}'), [],
                                ['piezo.centers', '0.09', 'allowed', '0..0.1']),
    'unknown_bc': (ros_params('beam: {boundary_condition: free_free}'), [],
                   ['beam.boundary_condition', 'free_free', 'allowed', 'simply_supported', 'cantilever',
                    'clamped_clamped']),
    'nan': (ros_params('beam: {youngs_modulus: .nan}'), [], ['beam.youngs_modulus', 'nan', 'allowed', 'finite']),
    'inf': (ros_params('piezo: {length: .inf}'), [], ['piezo.length', 'inf', 'allowed']),
    'string_for_double': (ros_params('beam: {density: "8030"}'), [], ['beam.density', "'8030'", 'allowed', 'double']),
    'double_for_int': (ros_params('beam: {num_modes: 2.5}'), [], ['beam.num_modes', '2.5', 'allowed', 'int']),
    'string_for_bool': (ros_params('beam: {mass_normalized: "yes"}'), [], ['beam.mass_normalized', "'yes'", 'bool']),
    'scalar_for_array': (ros_params('piezo: {centers: 0.09}'), [], ['piezo.centers', '0.09', 'list']),
    'unknown_role': (ros_params('piezo: {roles: [pair, speaker]}'), [], ['piezo.roles', 'speaker', 'allowed']),
    'typo_in_model_name': (ros_params('beam: {lenght: 0.3}'), [], ['beam.lenght', 'unknown', 'beam.length']),
    'unknown_name': (ros_params('no_such_parameter: 1'), [], ['no_such_parameter', 'unknown']),
    'bad_override': (None, ['-p', 'beam.length:=-1.0'], ['beam.length', '-1.0', 'allowed']),
    'override_syntax': (None, ['-p', 'beam.length=1.0'], ['beam.length=1.0', 'name:=value']),
    'override_unknown': (None, ['-p', 'controller.kp:=1.0'], ['controller.kp', 'unknown']),
    'missing_file': ('MISSING', [], ['does-not-exist.yaml', 'not found']),
    'malformed_yaml': ('/**:\n  ros__parameters:\n    beam: {length: [0.3\n', [], ['bad.yaml', 'not valid YAML']),
    'not_ros_params': ('beam:\n  length: 0.3\n', [], ['bad.yaml', 'ros__parameters']),
    'list_document': ('- 1\n- 2\n', [], ['bad.yaml', 'ros__parameters']),
    'directory': ('DIRECTORY', [], ['directory']),
}


@pytest.fixture(scope='module')
def bad_results(tmp_path_factory):
    """Run every bad case once: the SUBPROCESS ones two at a time in fresh
    interpreters, the others in-process."""
    root = tmp_path_factory.mktemp('bad')
    jobs = {}
    for name, (text, extra, _) in BAD.items():
        d = root / name
        d.mkdir()
        args = ['model', '--json']
        if text == 'MISSING':
            args += ['--params-file', str(d / 'does-not-exist.yaml')]
        elif text == 'DIRECTORY':
            args += ['--params-file', str(d)]
        elif text is not None:
            args += ['--params-file', write_params(d / 'bad.yaml', text)]
        jobs[name] = args + extra
    results = {name: smartbeam_inproc(*args) for name, args in jobs.items() if name not in SUBPROCESS}
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {name: pool.submit(smartbeam, *jobs[name]) for name in SUBPROCESS}
        results.update({name: f.result() for name, f in futures.items()})
    return results


@pytest.mark.parametrize('case', sorted(BAD))
def test_bad_input_exits_2_with_one_line(case, bad_results):
    r = bad_results[case]
    expect = BAD[case][2]
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert 'Traceback' not in r.stderr
    assert r.stdout == ''
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith('smartbeam model: error: '), lines[0]
    for s in expect:
        assert s in lines[0], (s, lines[0])


def test_usage_error_is_one_line():
    r = smartbeam('model', '--no-such-flag')
    assert r.returncode == 2 and 'Traceback' not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr

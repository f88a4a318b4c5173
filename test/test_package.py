"""The ament_python package (issue 2, items 1 and 4).

- package.xml passes catkin_pkg validation (what colcon-ros needs to treat the
  package as ros.ament_python), is format 3, and has an exec_depend for every
  third-party module the package imports;
- colcon builds a clean copy of the package in a temporary workspace (plain
  and --symlink-install), identifies it as ros.ament_python, and installs
  exactly what ``ros2 run`` looks up: the ament index marker on
  AMENT_PREFIX_PATH, share/<pkg>/package.xml and the config files, and every
  console script as an executable under <prefix>/lib/smartbeam_ros/;
- installed executables run from the install space (``plant_node --help``,
  ``smartbeam model --json``), found the way ``ros2 run`` finds them.
"""
from __future__ import annotations

import ast
import glob
import json
import os
import shutil
import subprocess
import sys
import time

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PKG = 'smartbeam_ros'
VENV_BIN = os.path.dirname(sys.executable)
PYVER = f'python{sys.version_info.major}.{sys.version_info.minor}'

# third-party import -> rosdep key of its exec_depend
ROSDEP_KEYS = {
    'rclpy': 'rclpy', 'std_msgs': 'std_msgs', 'rosgraph_msgs': 'rosgraph_msgs',
    'rcl_interfaces': 'rcl_interfaces', 'ament_index_python': 'ament_index_python',
    'builtin_interfaces': 'builtin_interfaces', 'lifecycle_msgs': 'lifecycle_msgs',
    'rosidl_runtime_py': 'rosidl_runtime_py', 'rpyutils': 'rpyutils',
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib', 'mcap': 'python3-mcap', 'distributed': 'python3-distributed',
    'foxglove': 'python3-foxglove-sdk-pip', 'websockets': 'python3-websockets',
}


# ------------------------------------------------------------ package.xml
def test_package_xml_valid_format3_ament_python():
    from catkin_pkg.package import parse_package
    warnings: list[str] = []
    pkg = parse_package(os.path.join(REPO, 'package.xml'), warnings=warnings)
    pkg.validate(warnings=warnings)  # raises InvalidPackage
    assert warnings == []
    assert pkg.name == PKG
    assert pkg.package_format == 3
    assert pkg.get_build_type() == 'ament_python'
    assert pkg.maintainers and all(m.email for m in pkg.maintainers)
    assert pkg.licenses
    # setup.py and package.xml agree on the version
    assert f"version='{pkg.version}'" in open(os.path.join(REPO, 'setup.py'), encoding='utf-8').read()


def _third_party_imports() -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for path in glob.glob(os.path.join(REPO, PKG, '**', '*.py'), recursive=True):
        tree = ast.parse(open(path, encoding='utf-8').read(), filename=path)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods = [node.module]
            else:
                continue
            for mod in mods:
                top = mod.split('.')[0]
                if top != PKG and top not in sys.stdlib_module_names and top != '__future__':
                    found.setdefault(top, set()).add(os.path.relpath(path, REPO))
    return found


def test_exec_depend_for_every_runtime_import():
    from catkin_pkg.package import parse_package
    pkg = parse_package(os.path.join(REPO, 'package.xml'))
    exec_deps = {d.name for d in pkg.exec_depends}
    imports = _third_party_imports()
    assert {'numpy', 'scipy', 'yaml'} <= set(imports)  # the scan sees the model at least
    unmapped = sorted(set(imports) - set(ROSDEP_KEYS))
    assert not unmapped, f'imports without a known rosdep key (add to ROSDEP_KEYS and package.xml): ' \
                         f'{ {m: sorted(imports[m]) for m in unmapped} }'
    missing = sorted({ROSDEP_KEYS[m] for m in imports} - exec_deps)
    assert not missing, f'package.xml lacks <exec_depend> for {missing}'


def test_ament_python_layout():
    marker = os.path.join(REPO, 'resource', PKG)
    assert os.path.isfile(marker) and os.path.getsize(marker) == 0
    cfg = open(os.path.join(REPO, 'setup.cfg'), encoding='utf-8').read()
    assert f'script_dir=$base/lib/{PKG}' in cfg.replace(' ', '')
    assert f'install_scripts=$base/lib/{PKG}' in cfg.replace(' ', '')


# ------------------------------------------------------------ colcon
def _console_scripts() -> dict[str, str]:
    tree = ast.parse(open(os.path.join(REPO, 'setup.py'), encoding='utf-8').read())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'entry_points':
            eps = ast.literal_eval(node.value)
            return dict(tuple(s.strip() for s in e.split('=', 1)) for e in eps['console_scripts'])
    raise AssertionError('no entry_points in setup.py')


def _clean_copy(dst: str) -> None:
    """The package as a fresh clone would have it: no venv, bags, build output or caches."""
    ignore = shutil.ignore_patterns('.venv', '.git', 'bags', 'build', 'install', 'log', '*.egg-info',
                                    '__pycache__', '.pytest_cache', '*.pyc')
    shutil.copytree(REPO, dst, ignore=ignore, symlinks=True)


def _env(**extra) -> dict[str, str]:
    env = dict(os.environ)
    env.pop('PYTHONPATH', None)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.update(extra)
    return env


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """Build the package with colcon twice (copy install and --symlink-install)."""
    ws = tmp_path_factory.mktemp('colcon_ws')
    src = ws / 'src' / PKG
    _clean_copy(str(src))
    colcon = os.path.join(VENV_BIN, 'colcon')
    env = _env()
    listing = subprocess.run([colcon, '--log-base', str(ws / 'log'), 'list', '--base-paths', str(ws / 'src')],
                             cwd=ws, env=env, capture_output=True, text=True, timeout=60)
    builds = {}
    for kind, extra in (('install', []), ('symlink', ['--symlink-install'])):
        t0 = time.monotonic()
        r = subprocess.run([colcon, '--log-base', str(ws / f'log_{kind}'), 'build', *extra,
                            '--base-paths', str(ws / 'src'), '--build-base', str(ws / f'build_{kind}'),
                            '--install-base', str(ws / f'install_{kind}'),
                            '--event-handlers', 'console_direct-'],
                           cwd=ws, env=env, capture_output=True, text=True, timeout=120)
        builds[kind] = (r, time.monotonic() - t0, ws / f'install_{kind}' / PKG)
    return {'ws': ws, 'list': listing, 'builds': builds}


def test_colcon_identifies_ros_ament_python(workspace):
    r = workspace['list']
    assert r.returncode == 0, r.stderr
    rows = [ln.split('\t') for ln in r.stdout.strip().splitlines()]
    assert len(rows) == 1, r.stdout  # colcon found exactly this package (nothing crawled from a venv)
    name, path, kind = rows[0]
    assert name == PKG and kind == '(ros.ament_python)', r.stdout


@pytest.mark.parametrize('kind', ['install', 'symlink'])
def test_colcon_build_installs_what_ros2_run_needs(workspace, kind, monkeypatch):
    r, seconds, prefix = workspace['builds'][kind]
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    print(f'colcon build ({kind}): {seconds:.1f} s')
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG
    assert marker.exists()
    from ament_index_python.packages import get_package_prefix, get_package_share_directory
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    assert os.path.realpath(get_package_prefix(PKG)) == os.path.realpath(prefix)
    share = get_package_share_directory(PKG)
    assert os.path.isfile(os.path.join(share, 'package.xml'))
    for cfg in sorted(glob.glob(os.path.join(REPO, 'config', '*.yaml')) + glob.glob(os.path.join(REPO, 'config', '*.json'))):
        assert os.path.isfile(os.path.join(share, 'config', os.path.basename(cfg))), cfg
    scripts = _console_scripts()
    assert {'smartbeam', 'plant_node', 'controller_node', 'disturbance_node', 'recorder_node',
            'replay_node'} <= set(scripts)
    libdir = os.path.join(get_package_prefix(PKG), 'lib', PKG)
    for exe in scripts:
        path = os.path.join(libdir, exe)
        assert os.path.isfile(path) and os.access(path, os.X_OK), path
    # nothing of the package's own went to bin/ (ros2 run would not find it there)
    assert not (prefix / 'bin').exists() or not set(os.listdir(prefix / 'bin')) & set(scripts)


def _ros2_run(prefix, exe: str, *args):
    """What `ros2 run smartbeam_ros <exe> args` does: find the package prefix on
    AMENT_PREFIX_PATH through the ament index, run <prefix>/lib/<pkg>/<exe>."""
    from ament_index_python.packages import get_package_prefix
    old = os.environ.get('AMENT_PREFIX_PATH')
    os.environ['AMENT_PREFIX_PATH'] = str(prefix)
    try:
        pkg_prefix = get_package_prefix(PKG)
    finally:
        if old is None:
            del os.environ['AMENT_PREFIX_PATH']
        else:
            os.environ['AMENT_PREFIX_PATH'] = old
    site = os.path.join(str(prefix), 'lib', PYVER, 'site-packages')
    env = _env(AMENT_PREFIX_PATH=str(prefix), PYTHONPATH=site)
    cmd = [os.path.join(pkg_prefix, 'lib', PKG, exe), *args]
    return subprocess.run(cmd, cwd=str(prefix), env=env, capture_output=True, text=True, timeout=60)


def test_installed_package_is_imported_from_the_install_space(workspace):
    _, _, prefix = workspace['builds']['install']
    site = os.path.join(str(prefix), 'lib', PYVER, 'site-packages')
    r = subprocess.run([sys.executable, '-c', 'import smartbeam_ros, sys; print(smartbeam_ros.__file__)'],
                       cwd=str(prefix), env=_env(PYTHONPATH=site), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert os.path.realpath(r.stdout.strip()).startswith(os.path.realpath(site)), r.stdout


def test_installed_plant_node_help(workspace):
    _, _, prefix = workspace['builds']['install']
    r = _ros2_run(prefix, 'plant_node', '--help')
    assert r.returncode == 0, r.stderr[-3000:]
    assert 'beam.length' in r.stdout


def test_installed_smartbeam_model_json(workspace):
    _, _, prefix = workspace['builds']['install']
    r = _ros2_run(prefix, 'smartbeam', 'model', '--json')
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert round(out['frequencies_hz'][0], 2) == 12.35

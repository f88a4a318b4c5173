"""The layers of docs/architecture.md, checked statically over every module's imports.

Every import statement counts, at module level and inside functions (the
lazy imports that keep start-up fast are still dependencies), resolved to
absolute module names with the standard library's ast. Nothing is imported
to check it, so a rule also holds for code paths no test runs.
"""
import ast
import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PKG_DIR = os.path.join(REPO, 'smartbeam_ros')
PKG = 'smartbeam_ros'

# The numerical core: plain numpy/scipy, no ROS (the issue and docs/architecture.md name them).
CORE = {'params', 'model', 'controllers', 'disturbance', 'metrics', 'simulation', 'topics',
        'analysis', 'plots', 'signals', 'figures', 'comparison', 'batch'}
# ROS-free support the core and everything above may use.
ROS_FREE_SUPPORT = {'formatting', 'outputs', 'node_params', 'runconfig', 'locations', 'docs_params',
                    'steps', 'completeness', 'axes', 'events', 'claims'}
ROS_PACKAGES = {'rclpy', 'std_msgs', 'rosgraph_msgs', 'rcl_interfaces', 'builtin_interfaces',
                'lifecycle_msgs', 'rosidl_runtime_py', 'rpyutils', 'ament_index_python', 'mcap',
                'mcap_ros2'}


def modules():
    """{dotted module name (without the package): path} of every module of the package."""
    out = {}
    for root, _, files in os.walk(PKG_DIR):
        for f in files:
            if not f.endswith('.py'):
                continue
            rel = os.path.relpath(os.path.join(root, f), PKG_DIR)[:-3].replace(os.sep, '.')
            name = rel[:-len('.__init__')] if rel.endswith('__init__') else rel
            out[name if name != '__init__' else ''] = os.path.join(root, f)
    return out


def imports(name: str, path: str) -> set[str]:
    """Absolute names of everything ``path`` imports, anywhere in the file."""
    tree = ast.parse(open(path, encoding='utf-8').read(), path)
    is_pkg = path.endswith('__init__.py')
    here = [PKG] + ([p for p in name.split('.') if p] if name else [])
    base = here if is_pkg else here[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parent = base[:len(base) - (node.level - 1)]
                mod = '.'.join(parent + ([node.module] if node.module else []))
            else:
                mod = node.module
            found.add(mod)
            # `from . import topics` imports a module too
            found |= {f'{mod}.{a.name}' for a in node.names}
    return found


def project_parts(imported: set[str]) -> set[str]:
    """The project's modules among ``imported``, as names without the package prefix."""
    mods = modules()
    out = set()
    for imp in imported:
        if imp == PKG or not imp.startswith(PKG + '.'):
            continue
        rel = imp[len(PKG) + 1:]
        while rel and rel not in mods:  # `from .x import name` also lists x.name
            rel = rel.rpartition('.')[0]
        if rel:
            out.add(rel)
    return out


def top(name: str) -> str:
    return name.split('.')[0]


ALL = modules()
GRAPH = {name: imports(name, path) for name, path in ALL.items()}


def test_the_core_modules_exist():
    assert CORE <= set(ALL), CORE - set(ALL)


@pytest.mark.parametrize('name', sorted(CORE | ROS_FREE_SUPPORT))
def test_core_and_support_modules_import_no_ros_and_nothing_above_them(name):
    imported = GRAPH[name]
    ros = {m for m in imported if top(m) in ROS_PACKAGES}
    if name == 'locations':
        ros -= {m for m in ros if top(m) == 'ament_index_python'}  # the ament index lookup only
    assert not ros, f'{name} imports {sorted(ros)}'
    above = {m for m in project_parts(imported) if top(m) not in CORE | ROS_FREE_SUPPORT}
    assert not above, f'{name} imports {sorted(above)}'
    if name in CORE:
        support = {m for m in project_parts(imported) if top(m) not in CORE}
        allowed = {'formatting', 'outputs', 'completeness'}
        assert support <= allowed, f'core module {name} imports {sorted(support - allowed)}'


def test_sweeps_sit_beside_studies_and_below_the_command_line():
    # sweep/ runs experiments through the application layer, like study/; bench may use its
    # executors; nothing below them imports either.
    allowed_users = {'sweep', 'bench', 'cli'}
    users = {name for name, imp in GRAPH.items()
             if any(top(m) == 'sweep' for m in project_parts(imp)) and top(name) not in allowed_users}
    assert not users, users
    for name, imp in GRAPH.items():
        if top(name) == 'sweep':
            bad = {top(m) for m in project_parts(imp)} & {'nodes', 'cli', 'study', 'graph'}
            assert not bad, (name, bad)


def test_nothing_outside_cli_imports_cli():
    bad = {name: sorted(m for m in project_parts(imp) if top(m) == 'cli')
           for name, imp in GRAPH.items() if top(name) != 'cli'}
    assert not {k: v for k, v in bad.items() if v}


def test_library_code_does_not_import_the_nodes():
    # bench measures the nodes' own wait-set path (its ping-pong baseline), and only that
    allowed = {'bench': {'nodes.common'}}
    bad = {name: sorted(m for m in project_parts(imp) if top(m) == 'nodes'
                        and m not in allowed.get(name, ()))
           for name, imp in GRAPH.items() if top(name) not in ('nodes', 'cli')}
    assert not {k: v for k, v in bad.items() if v}


def test_bag_package_sits_below_analysis_and_orchestration():
    above = {'analysis', 'plots', 'recordings', 'experiment', 'graph', 'study', 'bench', 'nodes',
             'cli', 'simulation', 'controllers', 'model', 'metrics', 'disturbance'}
    bad = {name: sorted(m for m in project_parts(imp) if top(m) in above)
           for name, imp in GRAPH.items() if top(name) == 'bag'}
    assert not {k: v for k, v in bad.items() if v}


def test_the_conformance_check_meets_the_nodes_only_from_outside():
    # It plays controller and disturbance against a plant executable, as a DAQ driver would meet
    # them: through topics, never through the nodes' code, and it runs no experiment.
    banned = {'nodes', 'experiment', 'graph', 'recordings', 'study', 'bench', 'cli'}
    bad = sorted(m for m in project_parts(GRAPH['conformance']) if top(m) in banned)
    assert not bad, bad
    allowed = CORE | ROS_FREE_SUPPORT | {'msgs', 'qos'}
    assert {top(m) for m in project_parts(GRAPH['conformance'])} <= allowed


def test_bag_info_reads_bags_and_runs_only():
    # `smartbeam info`: the bag package and recordings, nothing that runs or serves a graph.
    banned = {'nodes', 'experiment', 'graph', 'study', 'bench', 'cli', 'rosclient', 'conformance'}
    bad = sorted(m for m in project_parts(GRAPH['baginfo']) if top(m) in banned)
    assert not bad, bad


def test_only_the_application_layer_orchestrates_runs():
    # graph.Graph starts node processes, simulation.simulate and batch.simulate_batch run the
    # loop: only the application layer (experiment, and livegraph for a graph that stays up)
    # decides what a run is and runs it.
    for what in (f'{PKG}.graph.Graph', f'{PKG}.simulation.simulate', f'{PKG}.batch.simulate_batch'):
        users = {name for name, imp in GRAPH.items() if what in imp}
        assert users <= {'experiment', 'livegraph'}, (what, users)


def test_core_imports_load_no_ros_at_run_time():
    code = ('import sys\n'
            + ''.join(f'import {PKG}.{m}\n' for m in sorted(CORE))
            + f'import {PKG}.node_params, {PKG}.runconfig, {PKG}.formatting, {PKG}.outputs\n'
            + f'{PKG}.node_params.all_nodes()\n'
            + 'bad = sorted(m for m in sys.modules if m.split(".")[0] in '
            + repr(sorted(ROS_PACKAGES - {'ament_index_python'})) + ')\n'
            + 'print(bad)\nsys.exit(1 if bad else 0)\n')
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 0, p.stdout + p.stderr


def test_the_checks_see_nested_imports(tmp_path):
    # The rule checker itself: an import inside a function is found.
    f = tmp_path / 'x.py'
    f.write_text('def f():\n    from rclpy.node import Node\n    from . import bag\n')
    found = imports('analysis', str(f))
    assert 'rclpy.node' in found and 'smartbeam_ros.bag' in found

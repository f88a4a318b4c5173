"""The README's parameter reference and Quick start agree with the code, Makefile and CI."""
import os
import re
import subprocess


from smartbeam_ros import docs_params

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README = os.path.join(REPO, 'README.md')


def read(name):
    with open(os.path.join(REPO, name), encoding='utf-8') as f:
        return f.read()


def test_readme_parameter_reference_is_generated_from_the_specs():
    text = read('README.md')
    assert docs_params.current_block(text) == docs_params.generate().strip('\n'), (
        'README parameter reference is out of date: python -m smartbeam_ros.docs_params --write README.md')


def test_reference_covers_every_node_parameter():
    block = docs_params.generate()
    for node, table in docs_params.all_node_specs().items():
        for name in table:
            assert f'| `{name}` |' in block, (node, name)
    assert '`replay_node`' in block and '`plant_node`' in block


def test_check_and_write(tmp_path):
    stale = tmp_path / 'README.md'
    stale.write_text('# x\n\n' + docs_params.BEGIN + '\nold\n' + docs_params.END + '\n\nafter\n')
    assert docs_params.main(['--check', str(stale)]) == 1
    assert docs_params.main(['--write', str(stale)]) == 0
    assert docs_params.main(['--check', str(stale)]) == 0
    text = stale.read_text()
    assert text.startswith('# x\n') and text.endswith('after\n') and 'beam.length' in text
    nomarkers = tmp_path / 'plain.md'
    nomarkers.write_text('# nothing\n')
    assert docs_params.main(['--check', str(nomarkers)]) == 2


def test_defaults_are_written_as_a_parameter_file_would():
    assert docs_params.format_default(1.0) == '1.0'
    assert docs_params.format_default(1e-5) == '1.0e-05'
    assert docs_params.format_default(193e9) == '1.93e+11'
    assert docs_params.format_default([400.0]) == '[400.0]'
    assert docs_params.format_default(True) == 'true'
    assert docs_params.format_default('') == "''"


def quick_start_commands(text):
    """Command lines of the code block(s) in the README's Quick start section."""
    m = re.search(r'^##\s+Quick start\s*$(.*?)(?=^##\s)', text + '\n## end\n', re.M | re.S | re.I)
    assert m, 'README has no "## Quick start" section'
    blocks = re.findall(r'^```[^\n]*\n(.*?)^```', m.group(1), re.M | re.S)
    lines = []
    for b in blocks:
        for line in b.splitlines():
            line = line.strip()
            if line and not line.startswith('#'):
                lines.append(line[2:].strip() if line.startswith('$ ') else line)
    return lines


def test_readme_quick_start_is_exactly_make_study_then_make_test():
    assert quick_start_commands(read('README.md')) == ['make study', 'make test']


def test_ci_runs_make_test():
    lines = [l.strip() for l in read('.ci/run').splitlines()]
    commands = [l for l in lines if l and not l.startswith('#')]
    assert 'make test' in commands
    assert os.access(os.path.join(REPO, '.ci', 'run'), os.X_OK)


def test_makefile_targets_exist():
    text = read('Makefile')
    for target in ('study', 'test', 'venv'):
        assert re.search(rf'^{target}:', text, re.M), target


def test_make_study_runs_the_study_command():
    # -n: print, do not run. The last command of `make study` is the study itself.
    out = subprocess.run(['make', '-n', '-s', 'study'], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout.strip().splitlines()
    # --overwrite: a second `make study` rewrites the study it wrote (and nothing else)
    assert out[-1].startswith('.venv/bin/python -m smartbeam_ros.cli study --study paper --out '
                              'bags/study --overwrite')
    out = subprocess.run(['make', '-n', '-s', 'study', 'STUDY=spillover', 'STUDY_OUT=/tmp/x',
                          'STUDY_ARGS=--in-process'], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout.strip().splitlines()
    assert out[-1].endswith('study --study spillover --out /tmp/x --overwrite --in-process')
    out = subprocess.run(['make', '-n', '-s', 'test'], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout.strip().splitlines()
    assert out[-1].startswith('.venv/bin/python -m pytest')

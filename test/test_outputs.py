"""Output safety: `--overwrite` replaces only what this project wrote, replacing is safe
against failure, and I/O failures are one line (outputs.OutputDir and the commands).

The read-only and full-disk cases mount a small tmpfs inside `unshare -m`, so the
mount lives only as long as the test's shell (a crashed test leaves no mount).
"""
import errno
import hashlib
import os
import shutil
import subprocess
import sys
import textwrap

import pytest

from smartbeam_ros.bag import BagReader
from smartbeam_ros.outputs import (MARKER, OutputDir, OutputError, output_kind, write_marker)
from smartbeam_ros.params import ConfigError

SIM = ['--controller', 'pd', '--disturbance', 'sine']
STUDY = """
study:
  name: mini
  params_files: [beam.yaml, plant.yaml]
  rate: 1000.0
  duration: 0.2
  runs:
    - {controller: 'off', disturbance: sine}
    - {controller: pd, disturbance: sine}
"""


def smartbeam(argv, capsys):
    from smartbeam_ros.cli import main
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err):
    text = err.strip()
    assert text and '\n' not in text and 'Traceback' not in text, err
    return text


def tree(path):
    """{relative path: sha256} of every file under ``path`` (byte-identical check)."""
    out = {}
    for root, _, files in os.walk(path):
        for f in files:
            p = os.path.join(root, f)
            with open(p, 'rb') as fh:
                out[os.path.relpath(p, path)] = hashlib.sha256(fh.read()).hexdigest()
    return out


def staging_dirs(parent):
    return sorted(e for e in os.listdir(parent) if e.startswith('.smartbeam-staging-'))


def foreign(tmp_path, name='mine'):
    d = tmp_path / name
    d.mkdir()
    (d / 'thesis.tex').write_text('precious')
    return d


@pytest.fixture
def study_file(tmp_path):
    path = tmp_path / 'study_mini.yaml'
    path.write_text(STUDY)
    return str(path)


@pytest.fixture
def sim_bag(tmp_path, capsys):
    out = tmp_path / 'bag'
    code, _, err = smartbeam(['simulate', *SIM, '--duration', '0.3', '--out', str(out)], capsys)
    assert code == 0, err
    return out


# ------------------------------------------------------------------ OutputDir
def test_new_path_gets_the_marker_and_needs_no_staging(tmp_path):
    with OutputDir(str(tmp_path / 'a' / 'new'), 'analysis') as out:
        assert out.work == str(tmp_path / 'a' / 'new') and not out.replacing
        (tmp_path / 'a' / 'new' / 'x').write_text('1')
        out.commit()
    assert output_kind(str(tmp_path / 'a' / 'new')) == 'analysis'
    text = (tmp_path / 'a' / 'new' / MARKER).read_text()
    assert 'kind: analysis\n' in text and 'version: ' in text and 'created: ' in text


@pytest.mark.parametrize('case', ['foreign', 'file', 'symlink', 'other_kind', 'no_overwrite'])
def test_refusals_touch_nothing(tmp_path, case):
    target = tmp_path / 'out'
    if case == 'file':
        target.write_text('precious')
    elif case == 'symlink':
        real = tmp_path / 'real'
        real.mkdir()
        write_marker(str(real), 'bag')
        target.symlink_to(real)
    else:
        target.mkdir()
        (target / 'thesis.tex').write_text('precious')
        if case in ('other_kind', 'no_overwrite'):
            write_marker(str(target), 'study' if case == 'other_kind' else 'bag')
    before = sorted(os.listdir(tmp_path))
    before_tree = tree(tmp_path)
    with pytest.raises(ConfigError) as info:
        OutputDir(str(target), 'bag', overwrite=case != 'no_overwrite').open()
    msg = str(info.value)
    assert '\n' not in msg and str(target) in msg and 'allowed:' in msg
    assert sorted(os.listdir(tmp_path)) == before and tree(tmp_path) == before_tree


def test_the_study_marker_of_earlier_versions_counts_as_kind_study(tmp_path):
    old = tmp_path / 'study'
    old.mkdir()
    (old / '.smartbeam-study').write_text('smartbeam study output\n')
    (old / 'report.md').write_text('old')
    assert output_kind(str(old)) == 'study'
    with pytest.raises(ConfigError, match='study output, not a bag output'):
        OutputDir(str(old), 'bag', overwrite=True).open()
    with OutputDir(str(old), 'study', overwrite=True) as out:
        (tmp_path / out.work / 'report.md').write_text('new')
        out.commit()
    assert (old / 'report.md').read_text() == 'new' and output_kind(str(old)) == 'study'
    assert not (old / '.smartbeam-study').exists() and staging_dirs(tmp_path) == []


def test_replacement_is_built_beside_and_swapped_in_on_commit(tmp_path):
    old = tmp_path / 'run7'
    old.mkdir()
    write_marker(str(old), 'bag')
    (old / 'run7_0.mcap').write_text('old')
    with OutputDir(str(old), 'bag', overwrite=True, create=False) as out:
        # Same basename (a bag's file is <name>/<name>_0.mcap), same parent, not created yet.
        assert os.path.basename(out.work) == 'run7'
        assert os.path.dirname(os.path.dirname(out.work)) == str(tmp_path)
        assert not os.path.exists(out.work)
        os.mkdir(out.work)
        write_marker(out.work, 'bag')
        (tmp_path / out.work / 'run7_0.mcap').write_text('new')
        assert (old / 'run7_0.mcap').read_text() == 'old'  # untouched until complete
        out.commit()
    assert (old / 'run7_0.mcap').read_text() == 'new'
    assert staging_dirs(tmp_path) == []


def test_failure_keeps_the_old_output_and_names_the_partial(tmp_path):
    old = tmp_path / 'st'
    old.mkdir()
    write_marker(str(old), 'study')
    (old / 'report.md').write_text('old')
    before = tree(old)
    with pytest.raises(OutputError) as info:
        with OutputDir(str(old), 'study', overwrite=True) as out:
            (tmp_path / out.work / 'half').write_text('x')
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    msg = str(info.value)
    assert '\n' not in msg and 'No space left on device' in msg
    assert f'the partial study is kept in {out.work}' in msg and f'{old} is unchanged' in msg
    assert tree(old) == before and (tmp_path / out.work / 'half').exists()


def test_an_empty_directory_is_used_as_if_new(tmp_path):
    empty = tmp_path / 'empty'
    empty.mkdir()
    with OutputDir(str(empty), 'analysis') as out:   # no --overwrite needed
        assert out.work == str(empty)
        out.commit()
    empty2 = tmp_path / 'empty2'
    empty2.mkdir()
    # A bag's writer wants a path that does not exist: built beside, renamed onto the empty one.
    with OutputDir(str(empty2), 'bag', create=False) as out:
        assert not os.path.exists(out.work)
        os.mkdir(out.work)
        (tmp_path / out.work / 'f').write_text('x')
        out.commit()
    assert (empty2 / 'f').read_text() == 'x' and output_kind(str(empty2)) == 'bag'
    assert staging_dirs(tmp_path) == []


# ------------------------------------------------------------------ the commands
def _foreign_args(cmd, d, bag, study_file):
    return {'simulate': ['simulate', *SIM, '--duration', '0.2'],
            'run': ['run', *SIM, '--duration', '0.2'],
            'study': ['study', '--study', study_file, '--in-process'],
            'analyze': ['analyze', str(bag)]}[cmd] + ['--out', str(d), '--overwrite']


@pytest.mark.parametrize('cmd', ['simulate', 'run', 'study', 'analyze'])
def test_overwrite_of_a_foreign_directory_is_refused(cmd, tmp_path, capsys, monkeypatch, sim_bag,
                                                     study_file):
    from smartbeam_ros import experiment

    def no_graph(*a, **k):
        raise AssertionError('a node was started')
    monkeypatch.setattr(experiment, 'run_through_graph', no_graph)  # refused before any node starts
    d = foreign(tmp_path)
    code, out, err = smartbeam(_foreign_args(cmd, d, sim_bag, study_file), capsys)
    assert code == 2
    line = one_line(err)
    assert str(d) in line and 'not marked as a smartbeam output' in line and 'allowed:' in line
    assert os.listdir(d) == ['thesis.tex'] and (d / 'thesis.tex').read_text() == 'precious'
    assert staging_dirs(tmp_path) == []


def test_analyze_never_writes_into_a_directory_it_did_not_create(tmp_path, capsys, sim_bag):
    d = foreign(tmp_path)
    (d / 'metrics.md').write_text('my own notes')
    code, _, err = smartbeam(['analyze', str(sim_bag), '--out', str(d)], capsys)
    assert code == 2 and 'already exists' in one_line(err)
    assert sorted(os.listdir(d)) == ['metrics.md', 'thesis.tex']
    assert (d / 'metrics.md').read_text() == 'my own notes'


def test_simulate_overwrite_of_its_own_bag_works_and_of_another_kind_is_refused(tmp_path, capsys,
                                                                                 sim_bag):
    assert output_kind(str(sim_bag)) == 'bag'
    code, _, err = smartbeam(['simulate', '--controller', 'off', '--disturbance', 'impulse',
                              '--duration', '0.2', '--out', str(sim_bag), '--overwrite'], capsys)
    assert code == 0, err
    reader = BagReader(str(sim_bag))
    assert reader.metadata['controller'] == 'off' and not reader.truncated
    assert reader.message_counts['/beam/modal_state'] == 200
    assert staging_dirs(tmp_path) == []
    # An analysis output is not a bag, and a bag is not an analysis: both refused.
    an = tmp_path / 'an'
    code, _, err = smartbeam(['analyze', str(sim_bag), '--out', str(an)], capsys)
    assert code == 0, err
    before = tree(an)
    code, _, err = smartbeam(['simulate', *SIM, '--duration', '0.2', '--out', str(an), '--overwrite'],
                             capsys)
    assert code == 2 and 'is a smartbeam analysis output, not a bag output' in one_line(err)
    assert tree(an) == before
    bag_before = tree(sim_bag)
    code, _, err = smartbeam(['analyze', str(sim_bag), '--out', str(sim_bag), '--overwrite'], capsys)
    assert code == 2 and 'is a smartbeam bag output, not an analysis output' in one_line(err)
    assert tree(sim_bag) == bag_before
    # The analysis replaces its own output, and names its files where they end up.
    code, out, err = smartbeam(['analyze', str(sim_bag), '--out', str(an), '--overwrite'], capsys)
    assert code == 0, err
    assert f'wrote {an}/metrics.json' in out and '.smartbeam-staging' not in out
    assert '.smartbeam-staging' not in (an / 'metrics.json').read_text()
    assert staging_dirs(tmp_path) == []


def test_failing_simulate_with_overwrite_keeps_the_old_bag_and_names_the_partial(tmp_path, capsys,
                                                                                  sim_bag, monkeypatch):
    from smartbeam_ros.bag.writer import BagWriter
    before = tree(sim_bag)
    real, calls = BagWriter.write, []

    def failing(self, *a, **k):
        calls.append(1)
        if len(calls) > 7200:   # after 1.2 s of six topics
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return real(self, *a, **k)
    monkeypatch.setattr(BagWriter, 'write', failing)
    code, _, err = smartbeam(['simulate', *SIM, '--out', str(sim_bag), '--overwrite'], capsys)
    assert code == 1
    line = one_line(err)
    [staging] = staging_dirs(tmp_path)
    partial = tmp_path / staging / 'bag'
    assert 'Input/output error' in line
    assert f'the partial bag is kept in {partial}' in line and f'{sim_bag} is unchanged' in line
    assert tree(sim_bag) == before
    reader = BagReader(str(partial))
    # The abort path closed the open chunk: every sample before the failure is there.
    assert reader.truncated and reader.message_counts['/beam/modal_state'] == 1200


def test_failing_study_with_overwrite_keeps_the_old_study(tmp_path, capsys, study_file, monkeypatch):
    from smartbeam_ros.study import runner
    out = tmp_path / 'st'
    code, _, err = smartbeam(['study', '--study', study_file, '--out', str(out), '--in-process'], capsys)
    assert code == 0, err
    assert output_kind(str(out)) == 'study' and (out / 'report.md').exists()
    before = tree(out)
    real = runner._run_in_process

    def flaky(cfg, bag):
        if os.path.basename(bag) == 'pd_sine':
            raise RuntimeError('boom')
        return real(cfg, bag)
    monkeypatch.setattr(runner, '_run_in_process', flaky)
    code, _, err = smartbeam(['study', '--study', study_file, '--out', str(out), '--overwrite',
                              '--in-process'], capsys)
    assert code == 1 and 'boom' in err and 'Traceback' not in err
    [staging] = staging_dirs(tmp_path)
    partial = tmp_path / staging / 'st'
    assert f'the partial study is kept in {partial}; {out} is unchanged' in err.splitlines()[-1]
    assert tree(out) == before
    assert (partial / 'FAILED').exists() and BagReader(str(partial / 'off_sine')).message_counts
    # A complete replacement names its final place in what it wrote.
    monkeypatch.setattr(runner, '_run_in_process', real)
    code, _, err = smartbeam(['study', '--study', study_file, '--out', str(out), '--overwrite',
                              '--in-process'], capsys)
    assert code == 0, err
    for name in ('study.json', 'metrics.json', 'report.md'):
        text = (out / name).read_text()
        assert '.smartbeam-staging' not in text, name
    assert staging_dirs(tmp_path) == [staging]   # the kept partial is never deleted silently


def test_failing_analysis_with_overwrite_keeps_the_old_one(tmp_path, capsys, sim_bag):
    an = tmp_path / 'an'
    code, _, err = smartbeam(['analyze', str(sim_bag), '--out', str(an)], capsys)
    assert code == 0, err
    before = tree(an)
    code, _, err = smartbeam(['analyze', str(sim_bag), str(tmp_path / 'missing'), '--out', str(an),
                              '--overwrite'], capsys)
    assert code == 2
    assert tree(an) == before
    [staging] = staging_dirs(tmp_path)
    assert f'the partial analysis is kept in {tmp_path / staging / "an"}; {an} is unchanged' in err


def test_run_refuses_an_output_under_a_file_before_any_node_starts(tmp_path, capsys, monkeypatch):
    from smartbeam_ros import experiment
    monkeypatch.setattr(experiment, 'run_through_graph', lambda *a, **k: pytest.fail('node started'))
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    code, _, err = smartbeam(['run', *SIM, '--out', str(blocker / 'out')], capsys)
    assert code == 2
    assert f'{blocker}: Not a directory' in one_line(err)
    assert blocker.read_text() == 'x'


def test_main_turns_an_escaped_oserror_into_one_line(capsys, monkeypatch):
    from smartbeam_ros.cli import simulate

    def full(args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), '/some/file')
    monkeypatch.setattr(simulate, 'run', full)   # registered as the handler by main()
    code, _, err = smartbeam(['simulate', *SIM], capsys)
    assert code == 1
    assert one_line(err) == 'smartbeam simulate: error: /some/file: No space left on device'


# ------------------------------------------------------------------ real file systems
def _unshare(script: str, timeout=300) -> subprocess.CompletedProcess:
    probe = subprocess.run(['unshare', '-m', 'true'], capture_output=True, text=True)
    if probe.returncode != 0:
        reason = f'unshare -m is not permitted here: {probe.stderr.strip() or probe.returncode}'
        print(reason)
        pytest.skip(reason)
    return subprocess.run(['unshare', '-m', 'sh', '-c', script], capture_output=True, text=True,
                          timeout=timeout)


SB = f'{sys.executable} -m smartbeam_ros.cli'


def _steps(stdout: str) -> dict:
    """The script's `== name rc` lines and the stderr lines that follow each."""
    steps, name = {}, None
    for line in stdout.splitlines():
        if line.startswith('== '):
            name, rc = line[3:].rsplit(' ', 1)
            steps[name] = {'rc': int(rc), 'err': []}
        elif name and line.startswith('ERR '):
            steps[name]['err'].append(line[4:])
    return steps


def _step(name: str, command: str) -> str:
    return (f'{command} >/dev/null 2>$T/err; rc=$?; echo "== {name} $rc"; '
            f'sed "s/^/ERR /" $T/err')


def test_read_only_file_system_is_one_line_exit_2(tmp_path, study_file):
    mnt = tmp_path / 'mnt'
    mnt.mkdir()
    foreign_sub = 'mkdir $M/mine && echo precious > $M/mine/thesis.tex'
    script = textwrap.dedent(f'''\
        set -u
        M={mnt}; T={tmp_path}
        mount -t tmpfs -o size=4m tmpfs $M || exit 99
        {SB} simulate {' '.join(SIM)} --duration 0.3 --out $M/bag >/dev/null || exit 98
        {SB} analyze $M/bag --out $M/an >/dev/null || exit 97
        {SB} study --study {study_file} --in-process --out $M/st >/dev/null 2>&1 || exit 96
        {foreign_sub}
        md5sum $M/bag/* $M/an/* $M/st/report.md > $T/before
        mount -o remount,ro $M || exit 95
        {_step('simulate', f'{SB} simulate {" ".join(SIM)} --out $M/bag --overwrite')}
        {_step('simulate_new', f'{SB} simulate {" ".join(SIM)} --out $M/new')}
        {_step('run', f'{SB} run {" ".join(SIM)} --out $M/bag --overwrite')}
        {_step('study', f'{SB} study --study {study_file} --in-process --out $M/st --overwrite')}
        {_step('analyze', f'{SB} analyze $M/bag --out $M/an --overwrite')}
        {_step('foreign', f'{SB} simulate {" ".join(SIM)} --out $M/mine --overwrite')}
        md5sum $M/bag/* $M/an/* $M/st/report.md > $T/after
        cat $M/mine/thesis.tex > $T/thesis
        ls -A $M > $T/listing
        ''')
    p = _unshare(script)
    assert p.returncode == 0, (p.returncode, p.stdout, p.stderr)
    steps = _steps(p.stdout)
    assert set(steps) == {'simulate', 'simulate_new', 'run', 'study', 'analyze', 'foreign'}, p.stdout
    for name in ('simulate', 'simulate_new', 'run', 'study', 'analyze'):
        s = steps[name]
        assert s['rc'] == 2, (name, s)
        assert len(s['err']) == 1 and 'Read-only file system' in s['err'][0], (name, s)
        assert str(mnt) in s['err'][0] and 'Traceback' not in s['err'][0]
    assert steps['foreign']['rc'] == 2 and 'not marked as a smartbeam output' in steps['foreign']['err'][0]
    assert (tmp_path / 'before').read_text() == (tmp_path / 'after').read_text()
    assert (tmp_path / 'thesis').read_text() == 'precious\n'
    assert '.smartbeam-staging' not in (tmp_path / 'listing').read_text()


@pytest.mark.parametrize('size,chunks', [('64k', 0), ('1m', 1)])
def test_full_disk_is_one_line_and_the_partial_bag_is_readable(tmp_path, size, chunks):
    mnt = tmp_path / 'mnt'
    mnt.mkdir()
    copy = tmp_path / 'copy'
    script = textwrap.dedent(f'''\
        M={mnt}; T={tmp_path}
        mount -t tmpfs -o size={size} tmpfs $M || exit 99
        {_step('simulate', f'{SB} simulate {" ".join(SIM)} --out $M/out')}
        cp -a $M/out {copy}
        ''')
    p = _unshare(script)
    assert p.returncode == 0, (p.returncode, p.stdout, p.stderr)
    s = _steps(p.stdout)['simulate']
    assert s['rc'] == 1 and len(s['err']) == 1, s
    line = s['err'][0]
    assert os.strerror(errno.ENOSPC) in line and f'the partial bag is kept in {mnt}/out' in line
    reader = BagReader(str(copy))   # the partial bag as it was left on the full disk
    assert reader.truncated
    n = reader.message_counts.get('/beam/modal_state', 0)
    # every complete chunk before the full disk is readable: none fits in 64 KiB, 1 MiB holds
    # at least half a second of samples (chunks close at 768 KiB or 1 s)
    assert n == 0 if chunks == 0 else n >= 500, n
    shutil.rmtree(copy)


def test_full_disk_while_replacing_keeps_the_old_bag(tmp_path):
    mnt = tmp_path / 'mnt'
    mnt.mkdir()
    script = textwrap.dedent(f'''\
        M={mnt}; T={tmp_path}
        mount -t tmpfs -o size=3m tmpfs $M || exit 99
        {SB} simulate {' '.join(SIM)} --out $M/out >/dev/null || exit 98
        md5sum $M/out/* > $T/before
        {_step('simulate', f'{SB} simulate --controller off --disturbance sine --out $M/out --overwrite')}
        md5sum $M/out/* > $T/after
        ls -A $M > $T/listing
        ''')
    p = _unshare(script)
    assert p.returncode == 0, (p.returncode, p.stdout, p.stderr)
    s = _steps(p.stdout)['simulate']
    assert s['rc'] == 1 and len(s['err']) == 1, s
    assert os.strerror(errno.ENOSPC) in s['err'][0] and f'{mnt}/out is unchanged' in s['err'][0]
    assert (tmp_path / 'before').read_text() == (tmp_path / 'after').read_text()
    [staging] = [e for e in (tmp_path / 'listing').read_text().split() if e.startswith('.smartbeam-staging')]
    assert f'the partial bag is kept in {mnt}/{staging}/out' in s['err'][0]

"""rgiwm_common.cli: range-checked argument types, one-line errors with exit 2, and bugs that
still show their traceback."""

import subprocess
import sys
import textwrap

import pytest

from rgiwm_common import ParameterError
from rgiwm_common.cli import (ArgumentParser, check_safe_name, existing_dir, existing_file,
                              finite_float, int_range, one_line, output_file, run_cli)


def parser():
    ap = ArgumentParser(prog='tool')
    ap.add_argument('--period', type=finite_float(0.0, 1.0, lo_open=True, unit='s'), default=0.5)
    ap.add_argument('--start', type=finite_float(0.0), default=0.0)
    ap.add_argument('--count', type=int_range(1, 10), default=1)
    ap.add_argument('--file', type=existing_file)
    ap.add_argument('--dir', type=existing_dir)
    ap.add_argument('--out', type=output_file)
    return ap


@pytest.mark.parametrize('args, fragment', [
    (['--period', 'nan'], "argument --period: must be a finite number in (0, 1] s, got 'nan'"),
    (['--period', 'inf'], 'argument --period: must be a finite number in (0, 1] s'),
    (['--period', '0'], 'argument --period: must be a finite number in (0, 1] s'),
    (['--period', '1.5'], 'argument --period: must be a finite number in (0, 1] s'),
    (['--period', 'fast'], "got 'fast'"),
    (['--start', '-1e-9'], 'argument --start: must be a finite number >= 0'),
    (['--start', '-1'], "argument --start: must be a finite number >= 0, got '-1'"),
    (['--start', '-inf'], 'argument --start: must be a finite number >= 0'),
    (['--count', '0'], 'argument --count: must be an integer in [1, 10]'),
    (['--count', '2.5'], 'argument --count: must be an integer in [1, 10]'),
    (['--count', '11'], 'argument --count: must be an integer in [1, 10]'),
    (['--file', '/nonexistent/f'], 'argument --file: /nonexistent/f: no such file'),
    (['--file', '/'], 'argument --file: /: not a regular file'),
    (['--dir', '/nonexistent'], 'argument --dir: /nonexistent: no such directory'),
    (['--out', '/nonexistent/x.json'], 'argument --out: /nonexistent/x.json: directory'),
    (['--out', '/'], 'argument --out: /: is a directory'),
    (['--bogus'], 'unrecognized arguments: --bogus'),
])
def test_bad_arguments_are_one_line_and_exit_2(capsys, args, fragment):
    with pytest.raises(SystemExit) as end:
        parser().parse_args(args)
    assert end.value.code == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('tool: error: ') and fragment in err, err


def test_good_arguments():
    a = parser().parse_args(['--period', '1e-3', '--count', '10', '--dir', '/', '--out', '-'])
    assert a.period == 1e-3 and a.count == 10 and str(a.out) == '-'


@pytest.mark.parametrize('name', ['../x', 'a/b', '..', '.hidden', '-x', '', 'a..b', 'x' * 65,
                                  'a b', 'a\nb', 5, None])
def test_unsafe_names_are_refused(name):
    with pytest.raises(ParameterError, match='scenario.name: must match'):
        check_safe_name(name, 'scenario.name')


@pytest.mark.parametrize('name', ['paper_start', 'a', 'x' * 64, 'run-1.2', '0abc'])
def test_safe_names(name):
    assert check_safe_name(name, 'n') == name


def test_run_cli_turns_expected_errors_into_one_line(capsys):
    def bad_file(argv):
        raise ParameterError('f.yaml: plant.wheel.gear_ratio: must be > 0,\n got -1')
    assert run_cli(bad_file, [], 'tool') == 2
    assert (capsys.readouterr().err
            == 'tool: error: f.yaml: plant.wheel.gear_ratio: must be > 0, got -1\n')

    def missing(argv):
        open('/nonexistent/file')
    assert run_cli(missing, [], 'tool') == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and '/nonexistent/file' in err

    class BagError(Exception):
        pass

    def bag(argv):
        raise BagError('x: no metadata.yaml')
    assert run_cli(bag, [], 'tool', expected=(BagError,)) == 2
    assert capsys.readouterr().err == 'tool: error: x: no metadata.yaml\n'


def test_run_cli_lets_bugs_through():
    def bug(argv):
        return {}['missing']
    with pytest.raises(KeyError):
        run_cli(bug, [], 'tool')
    # and as a process: a traceback and exit 1, as any Python bug
    code = textwrap.dedent('''
        import sys
        from rgiwm_common.cli import run_cli
        def bug(argv):
            raise ValueError('a plain ValueError is a bug, not bad input')
        sys.exit(run_cli(bug, None, 'tool'))''')
    res = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 1 and 'Traceback' in res.stderr


def test_one_line():
    assert one_line('a\n  b\tc') == 'a b c'
    assert len(one_line('x' * 1000)) == 400


@pytest.mark.parametrize('path', ['/t/a: b/p.yaml', '/t/c #d/p.yaml', "/t/q'u\"o/p.yaml",
                                  '/t/sp ace/p.yaml', '/t/ünï/p.yaml', '/t/--ros-args/p.yaml'])
def test_node_file_arguments_take_any_path_verbatim(path):
    from rgiwm_common.cli import node_file_arguments
    argv = ['node', '--params-file', path, '--scenario-file', path + '.s', '--ros-args', '-r',
            '__ns:=/rear_left', '-p', 'method:=proposed']
    assert node_file_arguments(argv) == {'params_file': path, 'scenario_file': path + '.s'}
    # after the ROS arguments' own end (--) too; the ROS parameter when no argument is given
    assert node_file_arguments(['node', '--ros-args', '-p', 'a:=1', '--', '--params-file',
                                path]) == {'params_file': path}
    assert node_file_arguments(['node'], {'params_file': path}) == {'params_file': path}


def test_node_file_arguments_refuse_what_is_unclear():
    from rgiwm_common.cli import node_file_arguments
    with pytest.raises(ParameterError, match='--params-file: needs a path'):
        node_file_arguments(['node', '--params-file'])
    with pytest.raises(ParameterError, match='--plant: unknown argument'):
        node_file_arguments(['node', '--plant', 'x.yaml'])
    with pytest.raises(ParameterError, match='both given'):
        node_file_arguments(['node', '--params-file', 'a.yaml'], {'params_file': 'b.yaml'})

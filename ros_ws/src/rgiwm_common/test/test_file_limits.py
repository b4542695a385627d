"""Reading a parameter file is bounded: size, YAML aliases, depth, node count (issue 9, sec. 5).

The alias bomb runs through every reader of rgiwm's parameter files (plant, simulator settings,
controller, scenario, CAN bridge, fake car), each in a child process whose address space is
capped a few hundred MB above what it had after its imports: a reader that expanded the bomb
would die of MemoryError (exit 1, a traceback) instead of giving the one-line error, exit 2.
"""

import json
import subprocess
import sys
import textwrap

import pytest

from rgiwm_common import MAX_DEPTH, MAX_FILE_BYTES, MAX_NODES, ParameterError, read_ros_parameters

#: Address space the child may add to what it has after importing the reader [bytes].
HEADROOM_BYTES = 300 * 2**20


def alias_bomb(node: str, namespace: list[str], field: str, mapping: bool) -> str:
    """A "billion laughs" file: 9 levels of 9 aliases each (9^9 = 387 million leaves), placed
    under ``node: ros__parameters: <namespace...>: <field>``. ``mapping``: the levels are
    mappings (expanded by a reader that flattens namespaces) rather than lists (expanded by one
    that converts or prints the value)."""
    lines = [f'{node}:', '  ros__parameters:']
    indent = '    '
    for ns in namespace:
        lines.append(f'{indent}{ns}:')
        indent += '  '
    prev = None
    for level in 'abcdefghi':
        if prev is None:
            items = ['lol'] * 9
        else:
            items = [f'*{prev}'] * 9
        if mapping:
            body = '{' + ', '.join(f'k{i}: {x}' for i, x in enumerate(items)) + '}'
        else:
            body = '[' + ', '.join(items) + ']'
        lines.append(f'{indent}z{level}: &{level} {body}')
        prev = level
    lines.append(f'{indent}{field}: *i')
    return '\n'.join(lines) + '\n'


READERS = {
    # name: (import + call, node, namespace, field)
    'plant': ('from rgiwm_common.plant_params import load_plant_params as read', 'rgiwm_sim',
              ['plant', 'wheel'], 'motor_inertia_kgm2'),
    'sim_settings': ('from rgiwm_sim.node import load_sim_config as read', 'rgiwm_sim',
                     ['sim'], 'duration_s'),
    'controller': ('from rgiwm_control.design import load_controller_params as read',
                   'rgiwm_controller', ['controller'], 'control_period_s'),
    'scenario': ('from rgiwm_control.reference import load_scenario as read', 'rgiwm_reference',
                 ['scenario'], 'duration_s'),
    'can_bridge': ('from rgiwm_can_bridge.params import load_bridge_params as read', 'can_bridge',
                   ['safety'], 'command_timeout_s'),
    'fake_car': ('from rgiwm_can_bridge.params import load_fake_car_params as read', 'fake_car',
                 [], 'period_s'),
}

CHILD = textwrap.dedent('''
    import json, resource, sys, time
    {import_line}
    from rgiwm_common.cli import run_cli
    def vm_bytes():
        with open('/proc/self/status') as f:
            for line in f:
                if line.startswith('VmSize:'):
                    return int(line.split()[1]) * 1024
    limit = vm_bytes() + {headroom}
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.process_time()
    def main(argv):
        read(sys.argv[1])
        return 0
    rc = run_cli(main, None, 'reader')
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({{'cpu_s': time.process_time() - t0, 'maxrss_growth_kib': rss - rss0}}))
    sys.exit(rc)
''')


def run_reader(reader: str, path) -> subprocess.CompletedProcess:
    code = CHILD.format(import_line=READERS[reader][0], headroom=HEADROOM_BYTES)
    return subprocess.run([sys.executable, '-c', code, str(path)], capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize('mapping', [False, True], ids=['lists', 'mappings'])
@pytest.mark.parametrize('reader', list(READERS))
def test_alias_bomb_is_one_line_in_bounded_memory(tmp_path, reader, mapping):
    _imp, node, namespace, field = READERS[reader]
    path = tmp_path / f'{reader}.yaml'
    path.write_text(alias_bomb(node, namespace, field, mapping))
    assert path.stat().st_size < 1200  # the bomb was 839 bytes
    res = run_reader(reader, path)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in res.stderr, res.stderr[-2000:]
    assert str(path) in lines[0] and 'alias' in lines[0], lines[0]
    figures = json.loads(res.stdout)
    assert figures['maxrss_growth_kib'] < HEADROOM_BYTES // 1024


def test_the_bound_catches_an_expanding_reader(tmp_path):
    """The child's cap is what makes the test above able to fail: a reader that expands the same
    bomb (PyYAML's plain SafeLoader, then a walk over the leaves) dies of MemoryError there."""
    path = tmp_path / 'b.yaml'
    path.write_text(alias_bomb('n', ['p'], 'f', mapping=False))
    code = CHILD.format(import_line=textwrap.dedent('''
        import yaml
        def read(p):
            doc = yaml.safe_load(open(p).read())
            return repr(doc)'''), headroom=HEADROOM_BYTES)
    res = subprocess.run([sys.executable, '-c', code, str(path)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 1 and 'MemoryError' in res.stderr


def write(tmp_path, text, name='p.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_anchor_without_alias_is_allowed(tmp_path):
    path = write(tmp_path, 'sim:\n  ros__parameters:\n    a: &x 1\n')
    assert read_ros_parameters(path, 'sim') == {'a': 1}


def test_merge_key_needs_an_alias_and_is_refused(tmp_path):
    path = write(tmp_path, 'sim:\n  ros__parameters:\n    base: &b {x: 1}\n    a:\n      <<: *b\n')
    with pytest.raises(ParameterError, match=r'line 5.*alias \*b'):
        read_ros_parameters(path, 'sim')


def test_file_size_is_bounded(tmp_path):
    text = 'sim:\n  ros__parameters:\n    a: 1\n' + '#' * MAX_FILE_BYTES
    with pytest.raises(ParameterError, match=f'larger than the limit of {MAX_FILE_BYTES} bytes'):
        read_ros_parameters(write(tmp_path, text), 'sim')


def test_depth_is_bounded(tmp_path):
    deep = '[' * (MAX_DEPTH + 5) + ']' * (MAX_DEPTH + 5)
    with pytest.raises(ParameterError, match=f'nested deeper than {MAX_DEPTH} levels'):
        read_ros_parameters(write(tmp_path, f'sim:\n  ros__parameters:\n    a: {deep}\n'), 'sim')
    # the project's files nest 6 levels; a file at the limit is read
    ok = '[' * (MAX_DEPTH - 4) + ']' * (MAX_DEPTH - 4)
    read_ros_parameters(write(tmp_path, f'sim:\n  ros__parameters:\n    a: {ok}\n'), 'sim')


def test_node_count_is_bounded(tmp_path):
    many = '[' + ','.join(['0'] * (MAX_NODES + 1)) + ']'
    with pytest.raises(ParameterError, match=f'more than {MAX_NODES} YAML nodes'):
        read_ros_parameters(write(tmp_path, f'sim:\n  ros__parameters:\n    a: {many}\n'), 'sim')


@pytest.mark.parametrize('text, fragment', [
    ('sim:\n  ros__parameters:\n    a: [1, 2\n', 'line 4, column 1'),
    ('sim:\n  ros__parameters:\n    a: ' + '9' * 5000 + '\n', 'not valid YAML'),
    ('sim:\n  ros__parameters:\n    a: *nowhere\n', 'alias'),
    ('sim:\n\tros__parameters: {}\n', 'not valid YAML'),
])
def test_yaml_errors_are_one_line(tmp_path, text, fragment):
    with pytest.raises(ParameterError) as err:
        read_ros_parameters(write(tmp_path, text), 'sim')
    msg = str(err.value)
    assert '\n' not in msg and fragment in msg and str(tmp_path) in msg and len(msg) < 400


def test_not_utf8(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_bytes(b'sim:\n  ros__parameters:\n    a: "\xff"\n')
    with pytest.raises(ParameterError, match='not UTF-8'):
        read_ros_parameters(path, 'sim')


def test_a_directory_is_not_a_file(tmp_path):
    with pytest.raises(ParameterError, match='cannot read parameter file'):
        read_ros_parameters(tmp_path, 'sim')


def test_long_values_are_shortened_in_messages():
    import dataclasses

    from rgiwm_common import build_dataclass

    @dataclasses.dataclass(frozen=True)
    class One:
        x_s: float = 1.0

    with pytest.raises(ParameterError) as err:
        build_dataclass(One, {'x_s': list(range(100_000))}, where='f.yaml: ')
    assert str(err.value).startswith('f.yaml: x_s: expected a number') and len(str(err.value)) < 200

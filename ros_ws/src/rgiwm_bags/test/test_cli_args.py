"""Every bag tool's bad input (issue 9, sec. 5): exit code 2, one line on stderr that names the
argument (or the file and field), no traceback.

The tools run as processes (``python -m rgiwm_bags.<tool>``). recorder and latency_probe import
rclpy but reject these arguments before rclpy.init, so no node starts (scripts/test.sh confines
the suite anyway).
"""

import shutil
import subprocess
import sys

import pytest

import synthbag

#: '{bag}', '{dir}', '{file}', '{missing}', ... in the argument lists are filled in per test.
CASES = {
    'report': [
        ([], 'give at least one bag'),
        (['--end-time', 'nan', '{bag}'],
         "argument --end-time: must be a finite number in (0, 3600] s, got 'nan'"),
        (['--end-time', '-1', '{bag}'],
         'argument --end-time: must be a finite number in (0, 3600] s'),
        (['--end-time', '1e9', '{bag}'],
         'argument --end-time: must be a finite number in (0, 3600] s'),
        (['--rms-start', '-1', '{bag}'],
         'argument --rms-start: must be a finite number in [0, 3600] s'),
        (['--rms-start', '20', '{bag}'], 'argument --rms-start: must be below --end-time (10 s)'),
        (['--window', '0', '{bag}'], 'argument --window: must be a finite number in (0, 10] s'),
        (['--window', 'wide', '{bag}'], 'argument --window: must be a finite number'),
        (['--plant', '{missing}', '{bag}'], 'argument --plant: {missing}: no such file'),
        (['--plant', '{dir}', '{bag}'], 'argument --plant: {dir}: not a regular file'),
        (['--png', '{missing}/fig.png', '{bag}'], 'argument --png: {missing}/fig.png: directory'),
        (['--json', '{dir}', '{bag}'], 'argument --json: {dir}: is a directory'),
        (['--rrd', '{missing}/x.rrd', '{bag}'], 'argument --rrd:'),
        (['--compare', '{bag}'], 'argument --compare: expected 2 arguments'),
        (['--bogus', '{bag}'], 'unrecognized arguments: --bogus'),
        (['{missing}'], '{missing}: no such bag'),
        (['{dir}'], '{dir}: no metadata.yaml; if the recorder was killed, run "bag_reindex'),
        (['{file}'], '{file}: not a bag directory'),
        (['{garbage_bag}'], '{garbage_bag}: cannot read the bag'),
        (['{bomb_bag}'], 'run.yaml: not valid YAML: line 3: YAML alias *a is not allowed'),
        (['--plant', '{bad_plant}', '{bag}'], 'plant.wheel.gear_ratio: must be > 0.0, got -4.2'),
        (['--plant', '{bomb}', '{bag}'],
         'bomb.yaml: not valid YAML: line 3: YAML alias *a is not allowed'),
    ],
    'rerun_export': [
        (['{bag}'], 'the following arguments are required: -o/--output'),
        (['-o', '{missing}/x.rrd', '{bag}'], 'argument -o/--output: {missing}/x.rrd: directory'),
        (['-o', '{dir}/x.rrd', '{missing}'], '{missing}: no such bag'),
        (['-o', '{dir}/x.rrd', '--plant', '{missing}', '{bag}'],
         'argument --plant: {missing}: no such file'),
    ],
    'bagindex': [
        ([], 'the following arguments are required: bags'),
        (['{missing}'], 'argument bags: {missing}: no such directory'),
        (['{file}'], 'argument bags: {file}: not a directory'),
        (['{dir}'], 'expected one .mcap file, found 0'),
        (['{garbage_bag}', '--force'], 'no complete channel record: nothing can be recovered'),
        (['--bogus', '{dir}'], 'unrecognized arguments: --bogus'),
    ],
    'recorder': [
        (['--depth', '0'], "argument --depth: must be an integer in [1, 100000], got '0'"),
        (['--depth', 'deep'], 'argument --depth: must be an integer in [1, 100000]'),
        (['--flush-period', 'nan'],
         'argument --flush-period: must be a finite number in (0, 60] s'),
        (['--flush-period', '-1'], 'argument --flush-period: must be a finite number in (0, 60] s'),
        (['--drain-idle', '0'], 'argument --drain-idle: must be a finite number in (0, 60] s'),
        (['--drain-timeout', '1e9'],
         'argument --drain-timeout: must be a finite number in (0, 600] s'),
        (['--scenario', '../../etc'],
         'argument --scenario: must match [A-Za-z0-9][A-Za-z0-9_.-]{{0,63}}'),
        (['--method', 'a/b'], 'argument --method: must match'),
        (['--attach', '{missing}'], 'argument --attach: {missing}: no such file'),
        (['--wheels', 'front_left'],
         "argument --wheels: must be one of rear_left, rear_right, got 'front_left'"),
        (['--output', '{dir}'], 'argument --output: {dir} exists already'),
        (['--output', '{missing}/bag'], 'argument --output: directory {missing} does not exist'),
        (['--bags-dir', '{file}'], 'argument --bags-dir: {file} is not a directory'),
        (['--executor', 'multi'], "argument --executor: invalid choice: 'multi'"),
        (['--node-name', '1rec'], 'argument --node-name: must match'),
        (['--latched', '/rear_left/torque_reference'],
         'argument --latched: /rear_left/torque_reference is not one of --topics'),
        (['--topics', '/a=std_msgs/msg/Float64', '--latched', '/b'],
         'argument --latched: /b is not one of --topics'),
        (['--output', '{dir}/new', '--topics', '/no/such/topic'],
         '/no/such/topic: not a topic of docs/topics.md'),
        (['--output', '{dir}/new', '--topics', '/x=nonsense'],
         '/x=nonsense: type must be pkg/msg/Type'),
    ],
    'latency_probe': [
        (['--period-s', '0'], "argument --period-s: must be a finite number in (0, 1] s, got '0'"),
        (['--period-s', 'nan'], 'argument --period-s: must be a finite number in (0, 1] s'),
        (['--warmup-s', '-1'], 'argument --warmup-s: must be a finite number in [0, 3600] s'),
        (['--duration-s', 'inf'], 'argument --duration-s: must be a finite number in [0, 3600] s'),
        (['--idle-stop-s', '-0.5'],
         'argument --idle-stop-s: must be a finite number in [0, 3600] s'),
        (['--cpu', '4096'], 'argument --cpu: must be an integer in [0, '),
        (['--wheels', 'a/b'], 'argument --wheels: must be a ROS namespace name'),
        (['--wheels', 'rear_left', 'rear_left'], 'argument --wheels: a wheel is listed twice'),
        (['--json', '{missing}/x.json'], 'argument --json: {missing}/x.json: directory'),
        (['--raw', '{dir}'], 'argument --raw: {dir}: is a directory'),
        (['--diagnostics', 'not a topic'], 'argument --diagnostics: must be a ROS topic name'),
        (['--executor', 'x'], "argument --executor: invalid choice: 'x'"),
    ],
}

PROG = {'report': 'report', 'rerun_export': 'rerun_export', 'bagindex': 'bag_reindex',
        'recorder': 'recorder', 'latency_probe': 'latency_probe'}

@pytest.fixture(scope='module')
def places(tmp_path_factory):
    d = tmp_path_factory.mktemp('cli')
    bag = synthbag.write_run(d / 'run', 'proposed')
    garbage = d / 'garbage'
    garbage.mkdir()
    (garbage / 'metadata.yaml').write_text('rosbag2_bagfile_information: {version: 9}\n')
    (garbage / 'garbage.mcap').write_bytes(b'\x89MCAP0\r\n' + b'\x00' * 32)
    bomb_bag = d / 'bomb_bag'
    shutil.copytree(bag, bomb_bag)
    (bomb_bag / 'run.yaml').write_text('scenario: x\nq: &a [x, x]\nr: [*a, *a]\n')
    bad_plant = d / 'bad_plant.yaml'
    bad_plant.write_text('rgiwm_sim:\n  ros__parameters:\n    plant:\n      wheel:\n'
                         '        gear_ratio: -4.2\n')
    bomb = d / 'bomb.yaml'
    bomb.write_text('rgiwm_sim:\n  ros__parameters: &a {plant: {wheel: {}}}\nx: [*a, *a]\n')
    empty = d / 'empty'
    empty.mkdir()
    text = d / 'notes.txt'
    text.write_text('not a bag\n')
    return {'bag': bag, 'garbage_bag': garbage, 'bomb_bag': bomb_bag, 'bad_plant': bad_plant,
            'bomb': bomb, 'dir': empty, 'file': text, 'missing': d / 'missing'}


@pytest.mark.parametrize('tool, args, fragment',
                         [(tool, args, frag) for tool, cases in CASES.items()
                          for args, frag in cases],
                         ids=[f'{tool}:{" ".join(args) or "-"}' for tool, cases in CASES.items()
                              for args, _ in cases])
def test_bad_input_is_one_line_and_exit_2(places, tool, args, fragment):
    argv = [a.format(**places) for a in args]
    res = subprocess.run([sys.executable, '-m', f'rgiwm_bags.{tool}', *argv], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2, res.stderr[-3000:]
    assert 'Traceback' not in res.stderr, res.stderr[-3000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr[-3000:]
    assert lines[0].startswith(f'{PROG[tool]}: error: '), lines[0]
    assert fragment.format(**places) in lines[0], lines[0]
    assert not (places['dir'] / 'new').exists()  # nothing was created on the way out


def test_the_good_bag_is_accepted(places):
    """The fixture's bag is a run the report reads: the cases above fail for their argument."""
    res = subprocess.run([sys.executable, '-m', 'rgiwm_bags.report', str(places['bag'])],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr

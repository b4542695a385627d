"""scripts/bench_msgpath.py: bad arguments are one line and exit 2 before anything runs; a
minimal run (inside scripts/test.sh's namespace) produces every table and the prediction."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[4]
SCRIPT = ROOT / 'scripts' / 'bench_msgpath.py'


@pytest.mark.parametrize('args, fragment', [
    (['--count', '3'], "argument --count: must be an integer in [10, 1000000], got '3'"),
    (['--pingpong', 'x'], 'argument --pingpong: must be an integer in [10, 1000000]'),
    (['--period-us', 'nan'], 'argument --period-us: must be a finite number in [50, 100000] us'),
    (['--modes', 'sync,fast'], 'argument --modes: fast: allowed sync, async'),
    (['--modes', ','], 'argument --modes: (empty): allowed sync, async'),
    (['--json', '/nonexistent-dir/x.json'], 'argument --json: /nonexistent-dir/x.json'),
])
def test_bad_arguments_are_one_line_and_exit_2(tmp_path, args, fragment):
    res = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in res.stderr, res.stderr[-2000:]
    assert lines[0].startswith('bench_msgpath.py: error: ') and fragment in lines[0], lines[0]
    assert not res.stdout.strip() and list(tmp_path.iterdir()) == []


def test_minimal_run_measures_every_operation(tmp_path):
    out = tmp_path / 'figures.json'
    res = subprocess.run([sys.executable, str(SCRIPT), '--no-setup', '--modes', 'sync',
                          '--count', '10', '--pingpong', '10', '--json', str(out)],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    for heading in ('## codec', '## publish', '## take', '## lockstep ping-pong', '## ratios',
                    '## prediction'):
        assert heading in res.stdout, res.stdout[-3000:]
    figures = json.loads(out.read_text())
    w = figures['modes']['sync']
    assert [r['subscribers'] for r in w['publish']] == ['0', '1 message', '1 raw',
                                                        '2 message + raw']
    for row in w['publish']:
        for variant in ('message', 'bytes', 'bytearray'):
            assert row['variants'][variant]['publish_us']['n'] == 10
        # Every subscriber got every publish of every variant, in its own bin (by stamp).
        for fig in row['subscriber_figures']:
            assert fig is not None and fig['n'] == 30
            assert sorted(fig['take_us']) == ['1', '2', '3']
            assert all(s['n'] == 10 for s in fig['take_us'].values())
    assert [(p['path'], p['recorder']) for p in w['pingpong']] == [
        ('message', False), ('serialized', False), ('message', True), ('serialized', True)]
    assert all(p['round_trip_us']['n'] == 10 and p['pong_us']['take_us']['n'] == 10
               for p in w['pingpong'])
    assert {r['message'] for r in figures['codec']} == {
        'JointState encoders', 'JointState command', 'WheelGroundTruth', 'WheelControllerState',
        'TwistStamped', 'Clock'}

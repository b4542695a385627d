"""Bad arguments of sweep and of the scripts (stability.py, bench.py, bench_plant.py,
bench_realtime.py): exit code 2, one line on stderr naming the argument, no traceback, and
nothing run (issue 9, sec. 5). The scripts reject these before they set up, compile or start
anything (bench_realtime.py would start nodes, but only after its arguments are accepted)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[4]
SCRIPTS = ROOT / 'scripts'

CASES = {
    'sweep': [
        (['--samples', '0'], "argument --samples: must be an integer in [1, 1000000], got '0'"),
        (['--samples', '1e3'], 'argument --samples: must be an integer in [1, 1000000]'),
        (['--points', '1'], 'argument --points: must be an integer in [2, 1000]'),
        (['--seed', '-1'], 'argument --seed: must be an integer in [0, '),
        (['--duration', 'nan'],
         "argument --duration: must be a finite number in (0, 3600] s, got 'nan'"),
        (['--duration', '-1'], 'argument --duration: must be a finite number in (0, 3600] s'),
        (['--duration', '0'], 'argument --duration: must be a finite number in (0, 3600] s'),
        (['--substeps', '0'], 'argument --substeps: must be an integer in [1, 1000]'),
        (['--chunk', 'big'], 'argument --chunk: must be an integer in [1, 100000]'),
        (['--dask', 'bogus'], "argument --dask: must be 'local' or a scheduler address"),
        (['--mode', 'random'], "argument --mode: invalid choice: 'random'"),
        (['--out', '{file}'], 'argument --out: {file} exists and is not a directory'),
        (['--samples', '1', '--out', '{file}/sub'], '{file}/sub'),
    ],
    'stability.py': [
        (['--points', '0'], "argument --points: must be a finite number in (0, 60] s, got '0'"),
        (['--points', '-1'], 'argument --points: must be a finite number in (0, 60] s'),
        (['--points', 'nan'], 'argument --points: must be a finite number in (0, 60] s'),
        (['--points', '1e6'], 'argument --points: must be a finite number in (0, 60] s'),
        (['--points', *['1'] * 51], 'argument --points: at most 50 points, got 51'),
        (['--bogus'], 'unrecognized arguments: --bogus'),
    ],
    'bench.py': [
        (['--quick', '--fast'], 'unrecognized arguments: --fast'),
    ],
    'bench_plant.py': [
        (['--repeats', '0'], "argument --repeats: must be an integer in [1, 1000], got '0'"),
        (['--duration', 'nan'], 'argument --duration: must be a finite number in (0, 3600] s'),
        (['--duration', '-1'], 'argument --duration: must be a finite number in (0, 3600] s'),
    ],
    'bench_realtime.py': [
        (['--duration', '0'],
         "argument --duration: must be a finite number in (0, 3600] s, got '0'"),
        (['--duration', 'inf'], 'argument --duration: must be a finite number in (0, 3600] s'),
        (['--ref-duration', '-1'],
         'argument --ref-duration: must be a finite number in (0, 3600] s'),
        (['--warmup', '-1'], 'argument --warmup: must be a finite number in [0, 3600] s'),
        (['--warmup', '10', '--duration', '5'], 'argument --warmup: must be below --duration'),
        (['--nice', '20'], 'argument --nice: must be an integer in [-20, 19]'),
        (['--fifo', '99'], 'argument --fifo: must be an integer in [1, 97]'),
        (['--fifo-all'], 'argument --fifo-all: needs --fifo'),
        (['--json', '{missing}/x.json'], 'argument --json: {missing}/x.json: directory'),
        (['--logs', '{file}'], 'argument --logs: {file} exists and is not a directory'),
        (['--period', '0'], 'argument --period: must be a finite number in (0, 1] s'),
        (['--controller-gc', 'maybe'], "argument --controller-gc: invalid choice: 'maybe'"),
    ],
}


def command(tool):
    if tool == 'sweep':
        return [sys.executable, '-m', 'rgiwm_batch.sweep']
    return [sys.executable, str(SCRIPTS / tool)]


@pytest.fixture(scope='module')
def places(tmp_path_factory):
    d = tmp_path_factory.mktemp('cli')
    f = d / 'file.txt'
    f.write_text('x\n')
    return {'file': f, 'missing': d / 'missing'}


@pytest.mark.parametrize('tool, args, fragment',
                         [(t, a, f) for t, cases in CASES.items() for a, f in cases],
                         ids=[f'{t}:{" ".join(a[:4])}' for t, cases in CASES.items()
                              for a, _ in cases])
def test_bad_arguments_are_one_line_and_exit_2(tmp_path, places, tool, args, fragment):
    argv = [a.format(**places) for a in args]
    res = subprocess.run([*command(tool), *argv], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-3000:]
    assert 'Traceback' not in res.stderr, res.stderr[-3000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr[-3000:]
    assert lines[0].startswith(f'{tool}: error: '), lines[0]
    assert fragment.format(**places) in lines[0], lines[0]
    assert not res.stdout.strip(), res.stdout  # nothing ran
    assert list(tmp_path.iterdir()) == []  # nothing written (sweep's default out/ included)

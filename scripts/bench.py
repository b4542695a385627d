#!/usr/bin/env python3
"""The four speed figures (docs/performance.md), each with its reference measured in the same run.

    scripts/bench.sh [--quick] [--skip-graph] [--skip-realtime] [--skip-sweep]

1. In-process core: plant and both controllers in one process, no ROS, the paper's 10 s
   scenario, both wheels, 1 kHz (rgiwm_batch.closed_loop) -> real-time factor (target >= 100x),
   time per control step and its parts (plant kernel, control-law kernel).
2. The node graph in lockstep: simulator, two controllers, reference generator and recorder as
   processes, the same 10 s -> real-time factor (target >= 5x), messages dropped by the
   recorder, and the ratio to figure 1. 2b: the main job (scripts/sim.sh, both methods and the
   report; target under 30 s), the methods at once (the default) and in turn, alternated.
3. Real-time mode at 1 kHz: scripts/bench_realtime.py (latency encoder -> command on the
   topics, deadline misses, jitter), if present.
4. Batch sweeps: 1000 cars x both methods x 10 s (rgiwm_batch.sweep) -> wall time (target
   <= 60 s), scenarios per second, and how the cost grows with the number of cars.

Machines here are shared and noisy: each figure is a median of repeats with min and max, and
the load average is printed with it. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rgiwm_batch.closed_loop import RunSpec, run_closed_loop
from rgiwm_batch.sweep import make_cases, run_cases
from rgiwm_common import read_yaml
from rgiwm_common.cli import ArgumentParser
from rgiwm_common.contract import WHEELS
from rgiwm_control.design import ControllerParams
from rgiwm_control.law import N_OUT, N_STATE, coefficients, law_step
from rgiwm_control.reference import load_scenario
from rgiwm_common.plant_params import PlantParams
from rgiwm_sim.plant import Plant

ROOT = Path(__file__).resolve().parents[1]


def stats(xs):
    return statistics.median(xs), min(xs), max(xs)


def load():
    return os.getloadavg()[0]


def figure1(repeats: int) -> float:
    scenario = load_scenario(ROOT / 'ros_ws/src/rgiwm_control/config/paper_start.yaml')
    wheels = WHEELS
    print('\n== 1. in-process core (plant + both controllers, no ROS, 10 s, both wheels) ==')
    print(f'   load average {load():.2f} (2 cores)')
    rtf = {}
    for method in ('proposed', 'conventional'):
        spec = RunSpec(PlantParams.table3(), ControllerParams(method=method),
                       tuple(scenario.trajectory(method, w) for w in wheels), 10.0)
        run_closed_loop([spec])                       # compile / load the cache
        walls, cpus = [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            tr = run_closed_loop([spec])
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        med, lo, hi = stats(walls)
        cpu = statistics.median(cpus)
        rtf[method] = 10.0 / med
        # Parts: the plant kernel alone on the recorded torques, the law kernel alone.
        torque = np.ascontiguousarray(tr.motor_torque_nm[0, 1:, :])
        plant = Plant(PlantParams.table3())
        plant.run(torque[:2])
        plant_walls = []
        for _ in range(repeats):
            plant.reset()
            t0 = time.perf_counter()
            plant.run(torque)
            plant_walls.append(time.perf_counter() - t0)
        c = coefficients(ControllerParams(method=method))
        x = np.zeros(N_STATE)
        o = np.zeros(N_OUT)
        law_step(c, x, 0.0, 0.0, 0.0, o)
        n = 10000
        t0 = time.perf_counter()
        for k in range(n):
            law_step(c, x, k * 1e-5, k * 2e-6, 0.0064 * k, o)
        law_call_us = (time.perf_counter() - t0) / n * 1e6
        p_med = statistics.median(plant_walls)
        print(f'   {method:<12} 10 s in {med * 1e3:6.1f} ms (min {lo * 1e3:.1f}, max '
              f'{hi * 1e3:.1f}): {10.0 / med:6.1f}x real time (target 100x, ratio '
              f'{10.0 / med / 100:.2f}); {med / 10000 * 1e6:.2f} us per control step = plant '
              f'{p_med / 10000 * 1e6:.2f} us + 2 laws and the rest '
              f'{(med - p_med) / 10000 * 1e6:.2f} us (a law call from Python: '
              f'{law_call_us:.2f} us); CPU time {cpu * 1e3:.1f} ms '
              f'= {10.0 / cpu:.1f}x real time per core')
    return min(rtf.values())


def figure2(core_rtf: float, duration: float) -> None:
    print(f'\n== 2. node graph in lockstep (5 processes + recorder, {duration:g} s) ==')
    print(f'   load average {load():.2f} (2 cores)')
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run(['bash', str(ROOT / 'scripts/sim.sh'), '--duration', str(duration),
                               '--methods', 'proposed', '--bags-dir', tmp],
                              capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            print('   the graph failed:\n' + proc.stderr[-2000:])
            return
        logs = list(Path(tmp).glob('*_comparison/logs/proposed/sim.log'))
        text = logs[0].read_text() if logs else ''
        m = re.search(r'simulated in ([0-9.]+) s wall \(real-time factor ([0-9.]+)x\)', text)
        bag = next(Path(tmp).glob('*_proposed'))
        info = read_yaml(bag / 'run.yaml', 'run.yaml')
        received = sum(t['received'] for t in info['topics'].values())
        written = sum(t['written'] for t in info['topics'].values())
        if not m:
            print('   the simulator log has no "simulated in ... real-time factor" line: '
                  + (str(logs[0]) if logs else 'no sim.log'))
        else:
            rtf = float(m.group(2))
            print(f'   simulator loop: {duration:g} s in {float(m.group(1)):.2f} s wall -> '
                  f'{rtf:.2f}x real time (target 5x, ratio {rtf / 5:.2f}); ratio to the '
                  f'in-process core {rtf / core_rtf:.4f}')
        print(f'   recorder: {received} messages received, {written} written, '
              f'{received - written} dropped; whole job incl. start-up and report '
              f'{wall:.1f} s')
        print(f'   executor: {os.environ.get("RGIWM_EXECUTOR", "single")} (RGIWM_EXECUTOR)')


def _main_job_s(duration: float | None, in_turn: bool) -> tuple[float, int]:
    """Wall time of scripts/sim.sh (both methods and the report), set-up done."""
    env = dict(os.environ, RGIWM_SIM_IN_TURN='1' if in_turn else '0')
    with tempfile.TemporaryDirectory() as tmp:
        argv = ['bash', str(ROOT / 'scripts/sim.sh'), '--bags-dir', tmp]
        if duration is not None:
            argv += ['--duration', str(duration)]
        t0 = time.perf_counter()
        proc = subprocess.run(argv, capture_output=True, text=True, env=env)
        return time.perf_counter() - t0, proc.returncode


def figure2b(duration: float | None, repeats: int) -> None:
    """The main job (target: under 30 s), both methods at once against in turn, alternated."""
    label = 'the scenario\'s 10 s' if duration is None else f'{duration:g} s'
    print(f'\n== 2b. the main job: scripts/sim.sh, both methods and the report ({label}) ==')
    walls: dict[str, list[float]] = {'at once': [], 'in turn': []}
    for i in range(repeats):
        for mode in ('at once', 'in turn') if i % 2 == 0 else ('in turn', 'at once'):
            before = load()
            wall, rc = _main_job_s(duration, in_turn=mode == 'in turn')
            print(f'   {mode:8s} {wall:6.1f} s wall (exit {rc}), load average {before:.2f} -> '
                  f'{load():.2f}')
            if rc == 0:
                walls[mode].append(wall)
    if walls['at once'] and walls['in turn']:
        a, b = statistics.median(walls['at once']), statistics.median(walls['in turn'])
        verdict = ('met' if a < 30 else f'not met, {a / 30:.2f}x the target') \
            if duration is None else 'n/a (a shortened run)'
        print(f'   median: at once {a:.1f} s, in turn {b:.1f} s (in turn / at once '
              f'{b / a:.2f}x); target < 30 s: {verdict}')


def figure3(duration: float) -> None:
    script = ROOT / 'scripts/bench_realtime.py'
    print('\n== 3. real-time mode at 1 kHz ==')
    if not script.exists():
        print('   scripts/bench_realtime.py is not there yet')
        return
    subprocess.run([sys.executable, str(script), '--duration', str(duration)])


def figure4(sizes: list[int]) -> None:
    print('\n== 4. batch sweeps (Monte-Carlo cars x both methods x 10 s) ==')
    print(f'   load average {load():.2f} (2 cores); numba threads '
          f'{os.environ.get("NUMBA_NUM_THREADS", "all")}')
    run_cases(make_cases('monte-carlo', 2), chunk=2, duration_s=1.0, substeps=5)  # compile
    for n in sizes:
        cases = make_cases('monte-carlo', n, seed=11)
        t0 = time.perf_counter()
        run_cases(cases, chunk=100, duration_s=10.0, substeps=5)
        wall = time.perf_counter() - t0
        print(f'   {n:5d} cars: {wall:6.1f} s, {2 * n / wall:6.1f} scenarios/s, '
              f'{wall / n * 1e3:6.1f} ms per car' + (f' (target 1000 cars <= 60 s, ratio '
                                                     f'{60 / wall:.2f})' if n == 1000 else ''))


def parse_args(argv=None) -> argparse.Namespace:
    """The command line (flags only); an unknown argument exits 2 with one line."""
    ap = ArgumentParser(prog='bench.py', description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='shorter runs (a smoke test)')
    ap.add_argument('--skip-graph', action='store_true')
    ap.add_argument('--skip-realtime', action='store_true')
    ap.add_argument('--skip-sweep', action='store_true')
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    print(f'rgiwm benchmarks on {os.uname().nodename}: {os.cpu_count()} cores, '
          f'{shutil.which("python")}')
    core = figure1(2 if args.quick else 5)
    if not args.skip_graph:
        figure2(core, 1.0 if args.quick else 10.0)
        figure2b(0.5 if args.quick else None, 1 if args.quick else 2)
    if not args.skip_realtime:
        figure3(2.0 if args.quick else 60.0)
    if not args.skip_sweep:
        figure4([20] if args.quick else [100, 300, 1000])
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""The tuning command (rgiwm_batch.tune): its choice on a small grid, recomputed independently
from the closed loop and the metrics; its file, loaded by the controllers' loader; the
vibration measure; and its bad-input lines."""

from __future__ import annotations

import csv
import dataclasses
import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from rgiwm_batch.closed_loop import RunSpec, metrics_of, run_closed_loop
from rgiwm_batch.tune import estimate_vibration_nm, main, spread_cars
from rgiwm_control.design import ControllerParams, load_controller_params
from rgiwm_control.reference import load_scenario
from rgiwm_common.plant_params import load_plant_params

SRC = Path(__file__).resolve().parents[2]
SCENARIO = SRC / 'rgiwm_control' / 'config' / 'paper_start.yaml'
PLANT = SRC / 'rgiwm_sim' / 'config' / 'plant_car.yaml'
BASE = SRC / 'rgiwm_control' / 'config' / 'controller.yaml'
GRID = {'sigmoid_gain_rad': (0.025, 0.05), 'velocity_filter_cutoff_hz': (20.0, 50.0)}
DURATION_S = 1.5


def small_tuning(out: Path) -> int:
    argv = ['--out', str(out), '--search', 'grid', '--cars', '2', '--check-cars', '0',
            '--duration-s', str(DURATION_S), '--noise-levels', '', '--quiet',
            '--only', ','.join(GRID)]
    for name, values in GRID.items():
        argv += ['--grid', f'{name}={",".join(map(str, values))}']
    return main(argv)


def score_by_hand(values: dict) -> tuple[float, float, float]:
    """(collisions, largest impact, vibration) means over the same two cars, straight from the
    closed loop and rgiwm_common.metrics."""
    scenario = load_scenario(SCENARIO)
    cars = spread_cars(load_plant_params(PLANT), 2, 1)
    ctrl = dataclasses.replace(ControllerParams(), **values)
    specs = [RunSpec(c, ctrl, (scenario.trajectory('proposed', c.wheel_names[0]),), DURATION_S)
             for c in cars]
    tr = run_closed_loop(specs)
    n, imp, vib = [], [], []
    for i, s in enumerate(specs):
        wm = metrics_of(tr, i, s, end_time_s=DURATION_S).wheels[s.plant.wheel_names[0]]
        n.append(wm.n_collisions)
        imp.append(abs(wm.largest_impact_peak_nm) if wm.largest_impact else 0.0)
        t0 = wm.collisions[0].time_s if wm.collisions else 0.0
        vib.append(estimate_vibration_nm(tr.stamp_ns, tr.joint_torque_estimate_nm[i, :, 0], t0))
    return float(np.mean(n)), float(np.mean(imp)), float(np.mean(vib))


def test_small_grid_choice_is_the_best_score_and_reproducible(tmp_path):
    assert small_tuning(tmp_path / 'a') == 0
    assert small_tuning(tmp_path / 'b') == 0
    text = (tmp_path / 'a' / 'controller_tuned.yaml').read_text()
    assert text == (tmp_path / 'b' / 'controller_tuned.yaml').read_text()     # deterministic
    chosen = load_controller_params(tmp_path / 'a' / 'controller_tuned.yaml')
    # The same layout as the package's controller.yaml, loaded by the nodes' loader.
    ours = yaml.safe_load(text)['rgiwm_controller']['ros__parameters']['controller']
    theirs = yaml.safe_load(BASE.read_text())['rgiwm_controller']['ros__parameters']['controller']
    assert set(ours) == set(theirs)
    base = load_controller_params(BASE)
    for name in set(ours) - set(GRID):
        assert getattr(chosen, name) == getattr(base, name), name
    # The score recomputed independently for every combination; the file holds its argmin.
    paper = score_by_hand({})
    norm = (max(paper[0], 1.0), paper[1], paper[2])
    scores = {}
    for combo in itertools.product(*GRID.values()):
        values = dict(zip(GRID, combo))
        c, i, v = score_by_hand(values)
        scores[combo] = 0.4 * c / norm[0] + 0.4 * i / norm[1] + 0.2 * v / norm[2]
    paper_combo = tuple(getattr(base, n) for n in GRID)
    assert scores[paper_combo] == pytest.approx(0.4 * paper[0] / norm[0] + 0.6)
    best = min(scores, key=scores.get)
    assert tuple(getattr(chosen, n) for n in GRID) == best
    assert scores[best] <= scores[paper_combo]
    # The evaluations file agrees with the hand computation.
    with open(tmp_path / 'a' / 'evaluations.csv') as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    for row in rows:
        combo = tuple(float(row[n]) for n in GRID)
        assert float(row['score']) == pytest.approx(scores[combo], rel=1e-9)
    report = (tmp_path / 'a' / 'tuning.md').read_text()
    assert "paper's values" in report and (tmp_path / 'a' / 'tradeoff.png').stat().st_size > 0


def test_vibration_is_the_rms_of_the_high_frequency_part():
    t = np.arange(0, 4001) * 1e-3
    stamps = np.round(t * 1e9).astype(np.int64)
    slow = 6.4 * t + 2.0 * np.sin(2 * np.pi * 1.0 * t)
    assert estimate_vibration_nm(stamps, slow, 0.5) < 1e-3
    fast = slow + 0.3 * np.sin(2 * np.pi * 100.0 * t)
    assert estimate_vibration_nm(stamps, fast, 0.5) == pytest.approx(0.3 / math.sqrt(2), rel=0.01)
    assert math.isnan(estimate_vibration_nm(stamps, np.full(t.size, np.nan), 0.0))


def test_vibration_grows_with_the_encoder_noise():
    """The paper's Fig. 8(b) effect in the closed loop: more angle noise, more vibration of the
    estimate (paper's controller, the car file's other effects)."""
    scenario = load_scenario(SCENARIO)
    car = spread_cars(load_plant_params(PLANT), 1, 1)[0]
    specs = []
    for level in (0.0, 1.0, 2.0, 4.0):
        w = dataclasses.replace(car.wheels[0], motor_encoder_noise_counts=level,
                                load_encoder_noise_counts=level)
        specs.append(RunSpec(dataclasses.replace(car, wheels=(w,)), ControllerParams(),
                             (scenario.trajectory('proposed', car.wheel_names[0]),), 2.0))
    tr = run_closed_loop(specs)
    vib = [estimate_vibration_nm(tr.stamp_ns, tr.joint_torque_estimate_nm[i, :, 0], 0.5)
           for i in range(len(specs))]
    assert all(a < b for a, b in zip(vib, vib[1:])), vib
    assert vib[-1] > 3 * vib[1]


@pytest.mark.parametrize('args, message', [
    (['--weights', '1,2'], 'argument --weights: three or four finite numbers >= 0'),
    (['--weights', '1,nan,1'], 'argument --weights: three or four finite numbers >= 0'),
    (['--grid', 'bogus=1,2'], "argument --grid: 'bogus' is not a tuned parameter"),
    (['--grid', 'sigmoid_gain_rad=-1'], 'argument --grid: sigmoid_gain_rad: values must be'),
    (['--grid', 'sigmoid_gain_rad=0.0001'], '--grid sigmoid_gain_rad=0.0001: '),
    (['--only', 'nothing'], 'argument --only: tuned parameters are'),
    (['--cars', '0'], 'argument --cars: must be an integer in [1, 64]'),
    (['--duration-s', 'inf'], 'argument --duration-s: must be a finite number in (0, 60] s'),
    (['--noise-levels', 'a'], 'argument --noise-levels: numbers in [0, 1000] counts'),
    (['--scenario', '/nonexistent.yaml'], '/nonexistent.yaml'),
])
def test_bad_input_is_one_line_and_exit_2(args, message, tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'rgiwm_batch.tune', '--out',
                           str(tmp_path / 'o'), '--quiet', *args],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert 'Traceback' not in proc.stderr
    assert not (tmp_path / 'o').exists()

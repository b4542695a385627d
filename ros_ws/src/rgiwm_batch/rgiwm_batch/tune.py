"""Experimental tuning (paper sec. V): the LPF cut-offs, Ksig and a, on the simulator with the car
effects on, with a robustness spread over the car's uncertain parameters.

The paper tunes "the cutoff frequency of LPF, the total gain of sigmoid function Ksig and the
similarity gain a" on the car. This command does it on the simulated car (a plant file with the
car effects: encoder noise and eccentricity, inverter dead time and lag, driving resistance;
default rgiwm_sim's config/plant_car.yaml) through the vectorised closed loop
(rgiwm_batch.closed_loop). The tuned quantities are design inputs of rgiwm_control.design
(cut-offs, Ksig, a); the gains follow from the design rules as for the paper's values.

Search. ``coordinate`` (default): start at the base controller file's values (the paper's),
then, for each pass and each tuned parameter in turn, evaluate every value of its grid with the
others held and keep the best; a value is only replaced by a strictly better one, so the result
never scores worse than the start. ``grid``: every combination of the grids (small grids only).
Every candidate is evaluated on the same cars (common random numbers), so comparisons are fair.

Cars (robustness spread, seeded): car 0 is the plant file's car; cars 1.. draw backlash width
x[0.8, 1.2], motor and load inertia x[0.9, 1.1], joint stiffness x[0.85, 1.15], the road
(the file's tyre, dry_asphalt, wet_asphalt presets) and the encoder-noise seed. Each car is
simulated as the half car (one wheel carrying M and N, the paper's model) with the proposed
method; the conventional method is run on the same cars for the report.

Score of a candidate over the cars (lower is better):

    score = w_c C / C_0 + w_i I / I_0 + w_v V / V_0

C = mean number of collisions, I = mean largest impact |peak Ts| [N m] (0 for a run without a
collision), V = mean estimate vibration [N m] (``estimate_vibration_nm``), each over the cars;
C_0, I_0, V_0 are the same means for the base controller (the paper's values), so the paper's
score is w_c + w_i + w_v = 1 with the default weights 0.4, 0.4, 0.2 (C_0 < 1 counts as 1).

Outputs in ``--out``: controller_tuned.yaml (the rgiwm_control/config/controller.yaml layout,
loaded unchanged by the controller nodes), tuning.md (the chosen values, their scores against
the paper's on the tuning cars and on separate check cars), tradeoff.png, evaluations.csv.

    tune --out out/tune                  # python -m rgiwm_batch.tune --out out/tune
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from rgiwm_batch.closed_loop import RunSpec, metrics_of, run_closed_loop
from rgiwm_common.cli import ArgumentParser, existing_file, finite_float, int_range, run_cli
from rgiwm_common.metrics import estimate_vibration_rms
from rgiwm_control.analysis import analyse, closed_loop_jacobian, run_to
from rgiwm_control.design import ControllerParams, design, load_controller_params
from rgiwm_control.law import JointTorqueController
from rgiwm_control.reference import Scenario, load_scenario
from rgiwm_common.plant_params import PlantParams, load_plant_params
from rgiwm_sim.plant import Plant

__all__ = ['TUNED', 'DEFAULT_GRID', 'Weights', 'Evaluation', 'estimate_vibration_nm',
           'spread_cars', 'Tuner', 'write_controller_file', 'parse_args', 'main']

#: The tuned design inputs (ControllerParams fields) and their names in the paper.
TUNED: dict[str, str] = {
    'joint_torque_reference_filter_hz': 'Q_TsOB [Hz]',
    'reaction_force_observer_cutoff_hz': 'Q_RFOB [Hz]',
    'velocity_filter_cutoff_hz': 'Q_wmOB [Hz]',
    'joint_torque_feedforward_filter_hz': 'Q_TsFF [Hz]',
    'sigmoid_gain_rad': 'Ksig [rad]',
    'sigmoid_similarity_per_rad': 'a [1/rad]',
}

#: Default grid of each tuned value (the paper's value is in every one).
DEFAULT_GRID: dict[str, tuple[float, ...]] = {
    'joint_torque_reference_filter_hz': (10.0, 15.0, 20.0, 30.0, 50.0, 80.0, 120.0),
    'reaction_force_observer_cutoff_hz': (10.0, 15.0, 20.0, 30.0, 50.0, 80.0, 120.0),
    'velocity_filter_cutoff_hz': (10.0, 15.0, 20.0, 30.0, 50.0, 80.0, 120.0),
    'joint_torque_feedforward_filter_hz': (10.0, 15.0, 20.0, 30.0, 50.0, 80.0, 120.0),
    'sigmoid_gain_rad': (0.01, 0.015, 0.025, 0.035, 0.045, 0.05, 0.055, 0.06, 0.07),
    'sigmoid_similarity_per_rad': (2500.0, 5000.0, 10000.0, 20000.0, 40000.0),
}

#: Robustness spread: factor ranges of the car's uncertain parameters, and the roads.
SPREAD_FACTORS: dict[str, tuple[float, float]] = {
    'backlash_width_rad': (0.8, 1.2),
    'motor_inertia_kgm2': (0.9, 1.1),
    'load_inertia_kgm2': (0.9, 1.1),
    'joint_stiffness_nm_per_rad': (0.85, 1.15),
}
SPREAD_ROADS = ('file', 'dry_asphalt', 'wet_asphalt')


def estimate_vibration_nm(stamp_ns: np.ndarray, estimate_nm: np.ndarray, from_s: float) -> float:
    """Vibration of the joint-torque estimate [N m] from ``from_s`` to the end of the run: the
    one definition, rgiwm_common.metrics.estimate_vibration_rms (RMS of the estimate minus its
    zero-phase 20 Hz low-pass; docs/metrics.md). The tuner passes the first collision's time
    (0 without one), so the vibration after the impact counts, not only after 2 s as in the
    report's RMS window. NaN when the estimate is not finite.
    """
    est = np.asarray(estimate_nm, dtype=np.float64)
    if est.size < 16 or not np.all(np.isfinite(est)):
        return math.nan
    end_s = float(stamp_ns[-1]) / 1e9
    return estimate_vibration_rms(stamp_ns, est, from_s, end_s)


@dataclass(frozen=True)
class Weights:
    """Weights of the score's three terms (collisions, largest impact, vibration)."""

    collisions: float = 0.4
    impact: float = 0.4
    vibration: float = 0.2
    #: optional fourth term: the joint torque's tracking RMS against the reference (metrics.md)
    tracking: float = 0.0


@dataclass(frozen=True)
class Evaluation:
    """One candidate over the cars: the means, the score, and the values that made it."""

    values: tuple[tuple[str, float], ...]
    collisions: float          #: mean number of collisions
    largest_impact_nm: float   #: mean largest |impact peak| (0 without a collision)
    vibration_nm: float        #: mean estimate vibration
    tracking_rms_nm: float = math.nan   #: mean tracking RMS of Ts (rgiwm_common.metrics)
    score: float = math.nan

    def value(self, name: str) -> float:
        return dict(self.values)[name]


def spread_cars(base: PlantParams, n_cars: int, seed: int) -> list[PlantParams]:
    """``n_cars`` half cars: car 0 = the file's first wheel as it is; the others drawn (seeded)
    from SPREAD_FACTORS and SPREAD_ROADS, each with its own encoder-noise seed."""
    rng = np.random.default_rng(seed)
    wheel = base.wheels[0]
    cars = []
    for i in range(n_cars):
        w = wheel
        if i > 0:
            changes = {name: getattr(wheel, name) * float(rng.uniform(lo, hi))
                       for name, (lo, hi) in SPREAD_FACTORS.items()}
            road = SPREAD_ROADS[int(rng.integers(len(SPREAD_ROADS)))]
            if road != 'file':
                changes['road_surface'] = road
            w = dataclasses.replace(wheel, **changes)
        cars.append(dataclasses.replace(
            base, wheels=(w,), wheel_names=base.wheel_names[:1],
            encoder_noise_seed=(base.encoder_noise_seed + 1000 * seed + i) % 2**63))
    return cars


class Tuner:
    """Evaluates candidates (dicts of tuned values) on fixed cars; caches every evaluation."""

    def __init__(self, base: ControllerParams, scenario: Scenario, cars: Sequence[PlantParams],
                 duration_s: float, weights: Weights = Weights(),
                 progress: Callable[[str], None] | None = None) -> None:
        self.base = base
        self.scenario = scenario
        self.cars = list(cars)
        self.duration_s = duration_s
        self.weights = weights
        self.progress = progress or (lambda _msg: None)
        self.cache: dict[tuple, Evaluation] = {}
        self.runs = 0
        self.paper = self.evaluate_many([self.base_values()])[0]
        self.norm = (max(self.paper.collisions, 1.0), max(self.paper.largest_impact_nm, 1e-3),
                     max(self.paper.vibration_nm, 1e-9), max(self.paper.tracking_rms_nm, 1e-9))
        self.paper = self._scored(self.paper)
        self.cache[self.paper.values] = self.paper

    def base_values(self) -> dict[str, float]:
        return {name: float(getattr(self.base, name)) for name in TUNED}

    def controller(self, values: Mapping[str, float], method: str = 'proposed'
                   ) -> ControllerParams:
        return dataclasses.replace(self.base, method=method, **values)

    def _scored(self, e: Evaluation) -> Evaluation:
        w, (c0, i0, v0, t0) = self.weights, getattr(self, 'norm', (1.0, 1.0, 1.0, 1.0))
        parts = (w.collisions * e.collisions / c0, w.impact * e.largest_impact_nm / i0,
                 w.vibration * e.vibration_nm / v0)
        if w.tracking:
            parts += (w.tracking * e.tracking_rms_nm / t0,)
        score = math.fsum(parts)
        return dataclasses.replace(e, score=score if math.isfinite(score) else math.inf)

    @staticmethod
    def _key(values: Mapping[str, float]) -> tuple:
        return tuple((name, float(values[name])) for name in TUNED)

    def run_metrics(self, controllers: Sequence[ControllerParams]
                    ) -> list[list[tuple[float, float, float, float]]]:
        """(collisions, largest |impact| [N m], vibration [N m], tracking RMS [N m]) per
        controller and car."""
        specs = []
        for c in controllers:
            design(c)       # a value for which the design rules fail stops here, named
            for car in self.cars:
                refs = tuple(self.scenario.trajectory(c.method, w) for w in car.wheel_names)
                specs.append(RunSpec(car, c, refs, self.duration_s))
        traces = run_closed_loop(specs)
        self.runs += len(specs)
        out = []
        for j in range(len(controllers)):
            rows = []
            for i in range(len(self.cars)):
                k = j * len(self.cars) + i
                m = metrics_of(traces, k, specs[k], end_time_s=self.duration_s)
                wm = m.wheels[specs[k].plant.wheel_names[0]]
                impact = abs(wm.largest_impact_peak_nm) if wm.largest_impact else 0.0
                est = traces.joint_torque_estimate_nm[k, :, 0]
                if not np.all(np.isfinite(traces.joint_torque_nm[k])):
                    rows.append((math.inf, math.inf, math.inf, math.inf))
                    continue
                from_s = wm.collisions[0].time_s if wm.collisions else 0.0
                vib = (estimate_vibration_nm(traces.stamp_ns, est, from_s)
                       if controllers[j].method == 'proposed' else math.nan)
                rows.append((float(wm.n_collisions), impact, vib, wm.tracking_rms_nm))
            out.append(rows)
        return out

    def evaluate_many(self, candidates: Sequence[Mapping[str, float]]) -> list[Evaluation]:
        """Evaluations of ``candidates`` (cached ones are not rerun), in their order."""
        todo = []
        for c in candidates:
            key = self._key(c)
            if key not in self.cache and key not in [self._key(t) for t in todo]:
                todo.append(c)
        if todo:
            results = self.run_metrics([self.controller(c) for c in todo])
            for c, rows in zip(todo, results):
                a = np.array(rows, dtype=np.float64)
                e = Evaluation(self._key(c), float(a[:, 0].mean()), float(a[:, 1].mean()),
                               float(a[:, 2].mean()), float(a[:, 3].mean()))
                self.cache[self._key(c)] = self._scored(e) if hasattr(self, 'norm') else e
        return [self.cache[self._key(c)] for c in candidates]

    def coordinate_search(self, grid: Mapping[str, Sequence[float]], passes: int
                          ) -> Evaluation:
        """Coordinate descent over ``grid`` from the base values; ties keep the present value."""
        best = self.paper
        current = self.base_values()
        for p in range(passes):
            changed = False
            for name, values in grid.items():
                t0 = time.monotonic()
                cands = [{**current, name: float(v)} for v in values]
                evals = self.evaluate_many(cands)
                for e in evals:
                    if e.score < best.score:
                        best, changed = e, True
                current = dict(best.values)
                self.progress(f'pass {p + 1}/{passes} {name}: ' + ', '.join(
                    f'{e.value(name):g}={e.score:.3f}' for e in evals)
                    + f' -> {current[name]:g} (best {best.score:.4f}, {self.runs} runs, '
                    f'{time.monotonic() - t0:.1f} s)')
            if not changed:
                break
        return best

    def grid_search(self, grid: Mapping[str, Sequence[float]]) -> Evaluation:
        """Every combination of ``grid`` (the other tuned values at the base's); ties keep the
        first in grid order, the base values winning over any candidate of equal score."""
        base = self.base_values()
        names = list(grid)
        cands = [{**base, **dict(zip(names, map(float, combo)))}
                 for combo in itertools.product(*(grid[n] for n in names))]
        t0 = time.monotonic()
        evals = self.evaluate_many(cands)
        self.progress(f'grid: {len(cands)} candidates, {self.runs} runs, '
                      f'{time.monotonic() - t0:.1f} s')
        best = self.paper
        for e in evals:
            if e.score < best.score:
                best = e
        return best


def noise_sweep(tuner: Tuner, values: Mapping[str, float], levels: Sequence[float]
                ) -> list[float]:
    """Mean estimate vibration [N m] of ``values`` on the tuner's cars with both encoders'
    white noise set to each of ``levels`` [counts RMS]."""
    out = []
    for level in levels:
        cars = [dataclasses.replace(c, wheels=tuple(dataclasses.replace(
            w, motor_encoder_noise_counts=level, load_encoder_noise_counts=level)
            for w in c.wheels)) for c in tuner.cars]
        sub = Tuner.__new__(Tuner)
        sub.cars, sub.scenario, sub.duration_s, sub.runs = cars, tuner.scenario, tuner.duration_s, 0
        rows = sub.run_metrics([tuner.controller(values)])[0]
        tuner.runs += sub.runs
        out.append(float(np.mean([r[2] for r in rows])))
    return out


def loop_stability(params: ControllerParams, scenario: Scenario, t_s: float = 3.0
                   ) -> tuple[float, float, float]:
    """Linearised closed loop in contact (rgiwm_control.analysis) on the Table III plant
    without car effects, at ``t_s`` of the scenario's proposed reference: (spectral radius,
    least-damped mode [Hz], its damping ratio)."""
    plant = Plant(PlantParams.table3())
    law = JointTorqueController(dataclasses.replace(params, method='proposed'))
    ref = scenario.trajectory('proposed', plant.params.wheel_names[0])
    run_to(plant, law, ref, t_s)
    jac, _ = closed_loop_jacobian(plant, law, ref(t_s))
    a = analyse(jac, params.control_period_s)
    return a.spectral_radius, a.dominant_mode_hz, a.dominant_damping


def _yaml_value(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_controller_file(path: Path, params: ControllerParams, header: str,
                          notes: Mapping[str, str]) -> None:
    """A controller parameter file of rgiwm_control/config/controller.yaml's layout (node
    rgiwm_controller, namespace controller, every field of ControllerParams)."""
    lines = [f'# {line}' if line else '#' for line in header.splitlines()]
    lines += ['rgiwm_controller:', '  ros__parameters:', '    controller:']
    for f in dataclasses.fields(ControllerParams):
        v = getattr(params, f.name)
        note = notes.get(f.name, 'as the base file')
        lines.append(f'      {f.name}: {_yaml_value(v)}  # {note}')
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')


def _package_file(package: str, relative: str) -> Path:
    here = Path(__file__).resolve()
    src = here.parents[2] / package / relative
    if src.is_file():
        return src
    # an installed tree without the sources: only then the ament index (a ROS package)
    from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415
    return Path(get_package_share_directory(package)) / relative


def plot_tradeoff(tuner: Tuner, best: Evaluation, path: Path) -> None:
    """All evaluated candidates: largest impact against vibration, coloured by score."""
    import matplotlib  # noqa: PLC0415 - matplotlib only when a figure is asked for
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - after use('Agg')
    evals = [e for e in tuner.cache.values() if math.isfinite(e.score)]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.8))
    sc = ax.scatter([e.largest_impact_nm for e in evals], [e.vibration_nm for e in evals],
                    c=[e.score for e in evals], cmap='viridis_r', s=18)
    fig.colorbar(sc, ax=ax, label='score (paper = 1)')
    for e, label, marker in ((tuner.paper, "paper's values", 's'), (best, 'tuned', '*')):
        ax.scatter([e.largest_impact_nm], [e.vibration_nm], marker=marker, s=160,
                   facecolors='none', edgecolors='red' if label == 'tuned' else 'black',
                   linewidths=1.8, label=f'{label}: {e.collisions:.2f} collisions')
    ax.set_xlabel('mean largest impact |Ts peak| [N m]')
    ax.set_ylabel('mean estimate vibration [N m]')
    ax.set_title('candidates over the cars (car effects on)')
    ax.legend(loc='best', fontsize=8)
    # One-at-a-time curves around the tuned point (what the search saw).
    bv = dict(best.values)
    for name in TUNED:
        pts = sorted((e.value(name), e.score) for e in evals
                     if all(e.value(n) == bv[n] for n in TUNED if n != name))
        if len(pts) > 1:
            x = np.array([p[0] for p in pts]) / bv[name]
            bx.plot(x, [p[1] for p in pts], marker='o', label=TUNED[name])
    bx.axhline(1.0, color='k', lw=0.8, ls=':')
    bx.set_xscale('log')
    bx.set_xlabel('value / tuned value (others at the tuned values)')
    bx.set_ylabel('score (paper = 1)')
    bx.set_title('score along each tuned parameter')
    bx.legend(loc='best', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The tuner's command line; a bad value exits 2 with one line (rgiwm_common.cli)."""
    ap = ArgumentParser(prog='tune', description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', type=existing_file, default=None,
                    help="scenario file (default rgiwm_control's config/paper_start.yaml)")
    ap.add_argument('--plant', type=existing_file, default=None,
                    help="plant file with the car effects (default rgiwm_sim's "
                         'config/plant_car.yaml)')
    ap.add_argument('--controller', type=existing_file, default=None,
                    help="base controller file, the start of the search (default "
                         "rgiwm_control's config/controller.yaml: the paper's values)")
    ap.add_argument('--out', type=Path, default=Path('out/tune'), help='output directory')
    ap.add_argument('--search', choices=('coordinate', 'grid'), default='coordinate')
    ap.add_argument('--passes', type=int_range(1, 10), default=3,
                    help='coordinate passes, 1..10 (default 3; stops early when a pass changes '
                         'nothing)')
    ap.add_argument('--cars', type=int_range(1, 64), default=8,
                    help='cars of the robustness spread, 1..64 (default 8)')
    ap.add_argument('--check-cars', type=int_range(0, 64), default=8,
                    help='separate cars (other seed) to check the choice on, 0..64 (default 8)')
    ap.add_argument('--seed', type=int_range(0, 2**31 - 1), default=1,
                    help='seed of the spread (default 1; the check cars use seed + 1)')
    ap.add_argument('--duration-s', type=finite_float(0.0, 60.0, lo_open=True, unit='s'),
                    default=None, help="s of each run, in (0, 60] (default: the scenario's)")
    ap.add_argument('--weights', default='0.4,0.4,0.2',
                    help='weights of collisions, largest impact, vibration[, tracking RMS] '
                         '(default 0.4,0.4,0.2)')
    ap.add_argument('--noise-levels', default='0,0.5,1,2,4', metavar='C1,C2,...',
                    help='encoder noise levels [counts] of the report\'s vibration table '
                         '(default 0,0.5,1,2,4; empty = none)')
    ap.add_argument('--grid', action='append', default=[], metavar='NAME=V1,V2,...',
                    help='replace the grid of a tuned parameter (repeatable); with --only, '
                         'the parameters searched')
    ap.add_argument('--only', default=None, metavar='NAME,NAME',
                    help='tune only these parameters (the others keep the base values)')
    ap.add_argument('--quiet', action='store_true', help='no progress lines')
    args = ap.parse_args(argv)
    try:
        w = [float(x) for x in args.weights.split(',')]
        if len(w) not in (3, 4) or not all(math.isfinite(x) and x >= 0 for x in w) \
                or sum(w) <= 0:
            raise ValueError
    except ValueError:
        ap.error(f'argument --weights: three or four finite numbers >= 0, not all 0, got '
                 f'{args.weights!r}')
    args.weights = Weights(*w)
    try:
        args.noise_levels = tuple(float(x) for x in args.noise_levels.split(',') if x.strip())
        if not all(math.isfinite(x) and 0 <= x <= 1000 for x in args.noise_levels):
            raise ValueError
    except ValueError:
        ap.error(f'argument --noise-levels: numbers in [0, 1000] counts, got '
                 f'{args.noise_levels!r}')
    grid = dict(DEFAULT_GRID)
    for item in args.grid:
        name, _, text = item.partition('=')
        if name not in TUNED:
            ap.error(f'argument --grid: {name!r} is not a tuned parameter ({", ".join(TUNED)})')
        try:
            vals = tuple(float(x) for x in text.split(','))
            if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
                raise ValueError
        except ValueError:
            ap.error(f'argument --grid: {name}: values must be finite numbers > 0, got {text!r}')
        grid[name] = vals
    if args.only is not None:
        names = [n for n in args.only.split(',') if n]
        bad = [n for n in names if n not in TUNED]
        if bad or not names:
            ap.error(f'argument --only: tuned parameters are {", ".join(TUNED)}, got '
                     f'{args.only!r}')
        grid = {n: grid[n] for n in names}
    n_combos = math.prod(len(v) for v in grid.values())
    if args.search == 'grid' and n_combos > 2000:
        ap.error(f'argument --search: grid of {n_combos} combinations is more than 2000; '
                 'use coordinate or smaller grids')
    args.grid = grid
    if args.out.exists() and not args.out.is_dir():
        ap.error(f'argument --out: {args.out} exists and is not a directory')
    return args


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when it is below it (reports and headers do
    not carry a checkout's absolute path)."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _fmt(v: float) -> str:
    return f'{v:g}'


def _main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    scenario_file = args.scenario or _package_file('rgiwm_control', 'config/paper_start.yaml')
    plant_file = args.plant or _package_file('rgiwm_sim', 'config/plant_car.yaml')
    controller_file = args.controller or _package_file('rgiwm_control', 'config/controller.yaml')
    scenario_file, plant_file, controller_file = (
        Path(_shown(p)) for p in (scenario_file, plant_file, controller_file))
    scenario = load_scenario(scenario_file)
    plant = load_plant_params(plant_file)
    base = dataclasses.replace(load_controller_params(controller_file), method='proposed')
    for name, values in args.grid.items():   # every grid value must pass the design rules
        for v in values:
            try:
                design(dataclasses.replace(base, **{name: v}))
            except ValueError as err:
                raise type(err)(f'--grid {name}={v:g}: {err}') from None
    duration_s = args.duration_s or scenario.duration_s
    say = (lambda msg: None) if args.quiet else \
        (lambda msg: print(f'[tune] {msg}', file=sys.stderr, flush=True))
    t_start = time.monotonic()
    cars = spread_cars(plant, args.cars, args.seed)
    say(f'{len(cars)} cars, {duration_s:g} s runs, scenario {scenario.name}, plant {plant_file}')
    tuner = Tuner(base, scenario, cars, duration_s, args.weights, say)
    say(f"paper's values: {tuner.paper.collisions:.2f} collisions, "
        f'{tuner.paper.largest_impact_nm:.2f} N m, vibration {tuner.paper.vibration_nm:.4f} N m')
    if args.search == 'grid':
        best = tuner.grid_search(args.grid)
    else:
        best = tuner.coordinate_search(args.grid, args.passes)
    tuned = tuner.controller(dict(best.values))
    t_search = time.monotonic() - t_start
    # Check on other cars, and the conventional method on the tuning cars for context.
    check = None
    if args.check_cars:
        check = Tuner(base, scenario, spread_cars(plant, args.check_cars, args.seed + 1),
                      duration_s, args.weights)
        check_best = check.evaluate_many([dict(best.values)])[0]
        check = (check, check_best)
    conv = tuner.run_metrics([dataclasses.replace(base, method='conventional')])[0]
    conv_c = float(np.mean([r[0] for r in conv]))
    conv_i = float(np.mean([r[1] for r in conv]))
    wall = time.monotonic() - t_start
    args.out.mkdir(parents=True, exist_ok=True)
    notes = {n: f'tuned ({TUNED[n]}; base {_fmt(getattr(base, n))}), rgiwm_batch.tune'
             for n in TUNED}
    header = (f'Controller parameters tuned by rgiwm_batch.tune (docs/tuning.md) on the simulator\n'
              f'with the car effects: plant {plant_file}, scenario {scenario_file},\n'
              f'{len(cars)} cars (seed {args.seed}), {args.search} search, weights '
              f'{args.weights.collisions:g}/{args.weights.impact:g}/{args.weights.vibration:g}.\n'
              f'Score {best.score:.4f} (base values: {tuner.paper.score:.4f}). Same layout as '
              f'rgiwm_control/config/controller.yaml;\nthe gains follow from these design inputs '
              f'(rgiwm_control.design).')
    write_controller_file(args.out / 'controller_tuned.yaml', tuned, header, notes)
    load_controller_params(args.out / 'controller_tuned.yaml')   # the nodes' loader accepts it
    with open(args.out / 'evaluations.csv', 'w', newline='') as fh:
        wr = csv.writer(fh)
        wr.writerow([*TUNED, 'collisions', 'largest_impact_nm', 'vibration_nm', 'score'])
        for e in tuner.cache.values():
            wr.writerow([*(v for _n, v in e.values), e.collisions, e.largest_impact_nm,
                         e.vibration_nm, e.score])
    plot_tradeoff(tuner, best, args.out / 'tradeoff.png')
    rows = ['| parameter | paper (base) | tuned |', '|---|---|---|']
    rows += [f'| {TUNED[n]} | {_fmt(getattr(base, n))} | {_fmt(best.value(n))} |' for n in TUNED]
    res = ['| cars | controller | collisions | largest impact [N m] | vibration [N m] | '
           'tracking RMS [N m] | score |', '|---|---|---|---|---|---|---|']

    def line(label, who, e):
        res.append(f'| {label} | {who} | {e.collisions:.2f} | {e.largest_impact_nm:.2f} | '
                   f'{e.vibration_nm:.4f} | {e.tracking_rms_nm:.3f} | {e.score:.4f} |')
    line(f'tuning ({len(cars)})', "paper's values", tuner.paper)
    line(f'tuning ({len(cars)})', 'tuned', best)
    if check:
        line(f'check ({args.check_cars})', "paper's values", check[0].paper)
        line(f'check ({args.check_cars})', 'tuned', check[1])
    res.append(f'| tuning ({len(cars)}) | conventional (70 N m ramp) | {conv_c:.2f} | '
               f'{conv_i:.2f} | - | - | - |')
    stab = ['Linearised loop in contact (rgiwm_control.analysis; Table III plant without the car '
            'effects, at 3 s of the ramp):', '',
            '| controller | spectral radius | least-damped mode [Hz] | damping ratio |',
            '|---|---|---|---|']
    for who, values in (("paper's values", tuner.base_values()), ('tuned', dict(best.values))):
        r, f_hz, zeta = loop_stability(tuner.controller(values), scenario)
        stab.append(f'| {who} | {r:.5f} | {f_hz:.2f} | {zeta:.3f} |')
    stab.append('')
    noise = []
    if args.noise_levels:
        noise = ['Estimate vibration [N m] against the encoder noise (both encoders, the other '
                 'effects as in the plant file; mean over the tuning cars):', '',
                 '| noise [counts RMS] | ' + ' | '.join(_fmt(x) for x in args.noise_levels)
                 + ' |', '|---|' + '---|' * len(args.noise_levels)]
        for who, values in (("paper's values", tuner.base_values()), ('tuned', dict(best.values))):
            vib = noise_sweep(tuner, values, args.noise_levels)
            noise.append(f'| {who} | ' + ' | '.join(f'{v:.4f}' for v in vib) + ' |')
        noise.append('')
    report = '\n'.join([
        '# Experimental tuning (rgiwm_batch.tune)', '',
        f'Plant `{plant_file}`, scenario `{scenario_file}` ({duration_s:g} s), base '
        f'`{controller_file}`; {args.search} search'
        + (f', {args.passes} passes' if args.search == 'coordinate' else '')
        + f'; {len(cars)} cars (seed {args.seed}); weights collisions '
        f'{args.weights.collisions:g}, impact {args.weights.impact:g}, vibration '
        f'{args.weights.vibration:g} (score 1 = the paper\'s values on the tuning cars).', '',
        *rows, '', *res, '', *stab, *noise,
        f'{len(tuner.cache)} candidates, {tuner.runs} closed-loop runs; search {t_search:.1f} s, '
        f'all {wall:.1f} s wall.', '',
        '![trade-off](tradeoff.png)', ''])
    (args.out / 'tuning.md').write_text(report, encoding='utf-8')
    print(report)
    print(f'{args.out}/controller_tuned.yaml, tuning.md, tradeoff.png, evaluations.csv')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point ``tune``: exit 0; 2 with one line for bad input."""
    return run_cli(_main, argv, 'tune')


if __name__ == '__main__':
    sys.exit(main())

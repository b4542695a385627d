"""Robustness sweeps: both methods over many cars that differ from the nominal model.

The controller keeps the nominal (Table III) values; the simulated car varies:

    backlash_width_rad, joint_stiffness_nm_per_rad, motor_inertia_kgm2, load_inertia_kgm2,
    magic_d (road friction peak: 1.0 dry, ~0.5 wet, ~0.2 snow), initial_gap_position (-1: coast
    flank as in the paper ... +0.5), ramp_time_s (time of both reference ramps; the paper's 10 s)

either one at a time over a grid (``--mode grid``, the others nominal) or all at once at random
(``--mode monte-carlo``, uniform in the ranges, seeded). Each car is simulated as the half-car
(one wheel carrying M and N: exactly the paper's model, and what two identical rear wheels give
bit for bit) with both methods, in chunks, vectorised by rgiwm_batch.closed_loop (one numba
kernel over the chunk's runs, spread over the cores); metrics come from rgiwm_common.metrics. With
``--dask local`` (a LocalCluster on 127.0.0.1) or ``--dask tcp://HOST:PORT`` the chunks run on
Dask workers instead; the results are the same numbers.

    sweep --mode monte-carlo --samples 1000 --out out/sweep
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Callable, Sequence

import numpy as np

from rgiwm_batch.closed_loop import RunSpec, metrics_of, run_closed_loop
from rgiwm_common.cli import ArgumentParser, finite_float, int_range, run_cli
from rgiwm_control.design import ControllerParams
from rgiwm_control.reference import Profile, Trajectory
from rgiwm_common.plant_params import PlantParams, WheelParams

__all__ = ['RANGES', 'Case', 'make_cases', 'run_cases', 'summarise', 'plot', 'parse_args', 'main']

#: Table III's backlash width L [rad] (rgiwm_common.plant_params).
_L_RAD = WheelParams.backlash_width_rad

#: Parameter -> (low, high, nominal). Nominal = Table III and the paper's conditions.
RANGES: dict[str, tuple[float, float, float]] = {
    'backlash_width_rad': (0.5 * _L_RAD, 1.5 * _L_RAD, _L_RAD),
    'joint_stiffness_nm_per_rad': (300.0, 900.0, 600.0),
    'motor_inertia_kgm2': (0.24, 0.36, 0.3),
    'load_inertia_kgm2': (0.9, 1.36, 1.13),
    'magic_d': (0.2, 1.0, 1.0),
    'initial_gap_position': (-1.0, 0.5, -1.0),
    'ramp_time_s': (5.0, 20.0, 10.0),
}
UNITS = {'backlash_width_rad': 'rad', 'joint_stiffness_nm_per_rad': 'N m/rad',
         'motor_inertia_kgm2': 'kg m^2', 'load_inertia_kgm2': 'kg m^2', 'magic_d': '1',
         'initial_gap_position': 'L/2', 'ramp_time_s': 's'}
FINAL_NM = {'proposed': 64.0, 'conventional': 70.0}   # paper IV-B


@dataclass(frozen=True)
class Case:
    """One simulated car (and reference ramp time) of a sweep."""

    index: int
    values: dict[str, float]


def make_cases(mode: str, samples: int, seed: int = 1, points: int = 9) -> list[Case]:
    """The sweep's cars: ``grid`` = each parameter alone over ``points`` values, or
    ``monte-carlo`` = ``samples`` cars with every parameter uniform in its range."""
    nominal = {k: v[2] for k, v in RANGES.items()}
    cases: list[Case] = []
    if mode == 'grid':
        for name, (lo, hi, nom) in RANGES.items():
            for x in np.linspace(lo, hi, points):
                # a grid value that is the nominal one up to rounding is the nominal one
                x = nom if abs(x - nom) <= 1e-9 * max(1.0, abs(nom)) else float(x)
                cases.append(Case(len(cases), {**nominal, name: x}))
    elif mode == 'monte-carlo':
        rng = np.random.default_rng(seed)
        draws = {k: rng.uniform(lo, hi, samples) for k, (lo, hi, _n) in RANGES.items()}
        for i in range(samples):
            cases.append(Case(i, {k: float(v[i]) for k, v in draws.items()}))
    else:
        raise ValueError(f'mode: grid or monte-carlo, got {mode!r}')
    return cases


def _spec(case: Case, method: str, duration_s: float, substeps: int):
    v = case.values
    wheel = WheelParams(backlash_width_rad=v['backlash_width_rad'],
                        joint_stiffness_nm_per_rad=v['joint_stiffness_nm_per_rad'],
                        motor_inertia_kgm2=v['motor_inertia_kgm2'],
                        load_inertia_kgm2=v['load_inertia_kgm2'], magic_d=v['magic_d'],
                        initial_gap_position=v['initial_gap_position'])
    plant = PlantParams(wheels=(wheel,), wheel_names=('rear_left',), substeps=substeps)
    ref = Trajectory.from_profile(Profile(profile='ramp', final_nm=FINAL_NM[method],
                                          ramp_time_s=v['ramp_time_s']))
    return RunSpec(plant, ControllerParams(method=method), (ref,), duration_s)


def run_chunk(cases: Sequence[Case], duration_s: float = 10.0, substeps: int = 10
              ) -> list[dict]:
    """Simulate ``cases`` with both methods and return one result row per case."""
    rows = []
    per_method = {}
    for method in ('conventional', 'proposed'):
        specs = [_spec(c, method, duration_s, substeps) for c in cases]
        traces = run_closed_loop(specs, dtype=np.float32)
        per_method[method] = [metrics_of(traces, i, s, end_time_s=duration_s)
                              for i, s in enumerate(specs)]
    for i, case in enumerate(cases):
        conv = per_method['conventional'][i].wheels['rear_left']
        prop = per_method['proposed'][i].wheels['rear_left']
        def red(a, b):
            return (a - b) / a * 100.0 if a and math.isfinite(a) and math.isfinite(b) else math.nan
        rows.append({
            'index': case.index, **case.values,
            'conventional_collisions': conv.n_collisions,
            'proposed_collisions': prop.n_collisions,
            'conventional_largest_impact_nm': abs(conv.largest_impact_peak_nm),
            'proposed_largest_impact_nm': abs(prop.largest_impact_peak_nm),
            'conventional_first_impact_nm': abs(conv.first_impact_peak_nm),
            'proposed_first_impact_nm': abs(prop.first_impact_peak_nm),
            'largest_impact_reduction_pct': red(abs(conv.largest_impact_peak_nm),
                                                abs(prop.largest_impact_peak_nm)
                                                if prop.n_collisions else 0.0),
            'proposed_tracking_rms_nm': prop.tracking_rms_nm,
            'conventional_speed_end_mps': per_method['conventional'][i].vehicle_speed_at_end_mps,
            'proposed_speed_end_mps': per_method['proposed'][i].vehicle_speed_at_end_mps,
        })
    return rows


def run_cases(cases: Sequence[Case], chunk: int = 100, duration_s: float = 10.0,
              substeps: int = 10, dask: str | None = None,
              progress: Callable[[int, int, float], None] | None = None) -> list[dict]:
    """All cases, in chunks, locally or on Dask; rows sorted by case index."""
    chunks = [list(cases[i:i + chunk]) for i in range(0, len(cases), chunk)]
    t0 = time.monotonic()
    rows: list[dict] = []
    if dask:
        # dask only with --dask: a plain sweep needs neither dask nor its start-up time
        from dask.distributed import Client, LocalCluster, as_completed  # noqa: PLC0415
        cluster = None
        if dask == 'local':
            cluster = LocalCluster(host='127.0.0.1', n_workers=2, threads_per_worker=1,
                                   dashboard_address=None, processes=True,
                                   env={'NUMBA_NUM_THREADS': '1'})
            client = Client(cluster)
        else:
            client = Client(dask)
        try:
            futures = [client.submit(run_chunk, c, duration_s, substeps, pure=False)
                       for c in chunks]
            for fut in as_completed(futures):
                rows.extend(fut.result())
                if progress:
                    progress(len(rows), len(cases), time.monotonic() - t0)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    else:
        for c in chunks:
            rows.extend(run_chunk(c, duration_s, substeps))
            if progress:
                progress(len(rows), len(cases), time.monotonic() - t0)
    return sorted(rows, key=lambda r: r['index'])


def summarise(rows: Sequence[dict], mode: str, bins: int = 5) -> str:
    """A plain-text table: per parameter (grid: each value; monte-carlo: bins) the median
    largest-impact reduction and the mean collision counts of both methods."""
    lines = []
    header = (f'{"parameter":<28} {"value":>16} {"n":>5} {"impact reduction [%]":>21} '
              f'{"collisions conv":>15} {"collisions prop":>15}')
    lines += [header, '-' * len(header)]
    for name, (lo, hi, _nom) in RANGES.items():
        xs = np.array([r[name] for r in rows])
        if mode == 'grid':
            sel_rows = [r for r in rows
                        if all(r[k] == RANGES[k][2] for k in RANGES if k != name)]
            groups = sorted({r[name] for r in sel_rows})
            parts = [(f'{g:.4g}', [r for r in sel_rows if r[name] == g]) for g in groups]
        else:
            edges = np.linspace(lo, hi, bins + 1)
            parts = []
            for a, b in zip(edges[:-1], edges[1:]):
                part = [r for r, x in zip(rows, xs) if a <= x < b or (b == hi and x == hi)]
                parts.append((f'{a:.3g}..{b:.3g}', part))
        for label, part in parts:
            if not part:
                continue
            red = np.array([p['largest_impact_reduction_pct'] for p in part], dtype=float)
            med = np.nanmedian(red) if np.isfinite(red).any() else math.nan
            cc = np.mean([p['conventional_collisions'] for p in part])
            pc = np.mean([p['proposed_collisions'] for p in part])
            lines.append(f'{name:<28} {label:>16} {len(part):>5} {med:>21.1f} {cc:>15.2f} '
                         f'{pc:>15.2f}')
    red = np.array([r['largest_impact_reduction_pct'] for r in rows], dtype=float)
    fewer = np.mean([r['proposed_collisions'] < r['conventional_collisions'] for r in rows])
    lines += ['', f'all {len(rows)} cars: median largest-impact reduction '
              f'{np.nanmedian(red):.1f} % (min {np.nanmin(red):.1f}, max {np.nanmax(red):.1f}); '
              f'proposed has fewer collisions in {fewer * 100:.1f} % of them']
    return '\n'.join(lines)


def plot(rows: Sequence[dict], path: Path, mode: str) -> None:
    """PNG: largest-impact reduction and collision counts against each parameter."""
    import matplotlib  # noqa: PLC0415 - matplotlib only when a figure is asked for
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - after use('Agg')
    names = list(RANGES)
    fig, axes = plt.subplots(2, len(names), figsize=(3.0 * len(names), 6.0), squeeze=False)
    for j, name in enumerate(names):
        if mode == 'grid':
            part = [r for r in rows if all(r[k] == RANGES[k][2] for k in RANGES if k != name)]
        else:
            part = list(rows)
        x = np.array([r[name] for r in part])
        order = np.argsort(x)
        red = np.array([r['largest_impact_reduction_pct'] for r in part])[order]
        cc = np.array([r['conventional_collisions'] for r in part])[order]
        pc = np.array([r['proposed_collisions'] for r in part])[order]
        style = '-o' if mode == 'grid' else '.'
        ax = axes[0, j]
        ax.plot(x[order], red, style, ms=3, color='tab:red')
        ax.axhline(54.7, ls=':', color='k', lw=0.8)
        ax.axvline(RANGES[name][2], ls='--', color='grey', lw=0.8)
        ax.set_title(name, fontsize=8)
        ax.set_ylabel('largest-impact reduction [%]' if j == 0 else '')
        ax.grid(alpha=0.3)
        ax = axes[1, j]
        ax.plot(x[order], cc, style, ms=3, color='tab:blue', label='conventional')
        ax.plot(x[order], pc, style, ms=3, color='tab:red', label='proposed')
        ax.axvline(RANGES[name][2], ls='--', color='grey', lw=0.8)
        ax.set_xlabel(f'{name} [{UNITS[name]}]', fontsize=8)
        ax.set_ylabel('collisions in the run' if j == 0 else '')
        ax.grid(alpha=0.3)
        if j == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f'rgiwm robustness sweep ({mode}, {len(rows)} cars; dotted: paper -54.7 %, '
                 'dashed: nominal)', fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: Bounds of the sweep's arguments (a monte-carlo car costs about 20 ms on one core).
MAX_SAMPLES = 1_000_000
MAX_POINTS = 1000
MAX_DURATION_S = 3600.0
MAX_SUBSTEPS = 1000
MAX_CHUNK = 100_000


def _dask_address(text: str) -> str:
    if text == 'local' or re.fullmatch(r'(tcp|tls|inproc|ucx)://[A-Za-z0-9_.:\[\]-]+', text):
        return text
    raise argparse.ArgumentTypeError(f"must be 'local' or a scheduler address such as "
                                     f"tcp://HOST:PORT, got {text!r}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The sweep's command line; a bad value exits 2 with one line (rgiwm_common.cli)."""
    ap = ArgumentParser(prog='sweep', description=__doc__.split('\n\n')[0])
    ap.add_argument('--mode', choices=('grid', 'monte-carlo'), default='monte-carlo')
    ap.add_argument('--samples', type=int_range(1, MAX_SAMPLES), default=1000,
                    help=f'monte-carlo cars, 1..{MAX_SAMPLES} (default 1000)')
    ap.add_argument('--points', type=int_range(2, MAX_POINTS), default=9,
                    help=f'grid values per parameter, 2..{MAX_POINTS} (default 9)')
    ap.add_argument('--seed', type=int_range(0, 2**63 - 1), default=1,
                    help='random seed, >= 0 (default 1)')
    ap.add_argument('--duration', type=finite_float(0.0, MAX_DURATION_S, lo_open=True, unit='s'),
                    default=10.0, help=f's of each run, in (0, {MAX_DURATION_S:g}] (default 10)')
    ap.add_argument('--substeps', type=int_range(1, MAX_SUBSTEPS), default=5,
                    help='plant substeps per period (default 5: max |Ts| error 0.003 N m vs '
                         'Radau, docs/model.md)')
    ap.add_argument('--chunk', type=int_range(1, MAX_CHUNK), default=100,
                    help=f'runs per kernel call, 1..{MAX_CHUNK} (default 100)')
    ap.add_argument('--dask', type=_dask_address, default=None,
                    help="'local' (LocalCluster on 127.0.0.1) or a scheduler address")
    ap.add_argument('--out', type=Path, default=Path('out/sweep'), help='output directory')
    args = ap.parse_args(argv)
    if args.out.exists() and not args.out.is_dir():
        ap.error(f'argument --out: {args.out} exists and is not a directory')
    return args


def _main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    cases = make_cases(args.mode, args.samples, args.seed, args.points)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f'sweep: {len(cases)} cars x 2 methods, {args.duration:g} s each, '
          f'{"dask " + args.dask if args.dask else "local"}', file=sys.stderr)

    def progress(done, total, wall):
        rate = done / wall if wall > 0 else 0.0
        print(f'[sweep] {done:5d}/{total} cars  {wall:6.1f} s  {rate:6.1f} cars/s',
              file=sys.stderr, flush=True)

    t0 = time.monotonic()
    rows = run_cases(cases, args.chunk, args.duration, args.substeps, args.dask, progress)
    wall = time.monotonic() - t0
    with open(args.out / 'sweep.csv', 'w', newline='') as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    table = summarise(rows, args.mode)
    (args.out / 'summary.txt').write_text(table + '\n')
    plot(rows, args.out / 'sweep.png', args.mode)
    print(table)
    print(f'\n{len(rows)} cars x 2 methods in {wall:.1f} s ({2 * len(rows) / wall:.1f} '
          f'scenarios/s); {args.out}/sweep.csv, summary.txt, sweep.png')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sweep``: exit 0; 2 with one line for a bad argument or an output
    directory that cannot be written."""
    return run_cli(_main, argv, 'sweep')

if __name__ == '__main__':
    sys.exit(main())

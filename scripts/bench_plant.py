#!/usr/bin/env python3
"""Benchmark (and accuracy table) of the plant core, rgiwm_sim.plant. Prints figures; not a test.

The scenario is the paper's conventional case: both rear wheels, Table III, motor torque
7 t N m held over each control period (70 N m at 10 s), 10 s of simulation time.

    scripts/bench_plant.sh                 speed: compile time, batched run vs step(), and the
                                           cost against substeps and control period
    scripts/bench_plant.sh --accuracy      also the error table against scipy's Radau
                                           (docs/model.md), about a minute
    scripts/bench_plant.sh --repeats 9 --duration 10

Real-time factor (RTF) = simulated time / wall time. Wall times are the median (min, max) of
``--repeats`` runs, each on a fresh Plant; the numba compile time is measured separately, in a
child process with an empty numba cache, and the warm first call (cache hit) in this process.
"""

from __future__ import annotations

import dataclasses
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

try:
    import rgiwm_sim  # noqa: F401  (from the colcon-built environment, scripts/env.sh)
except ImportError:  # not built yet: use the sources directly
    for package in ('rgiwm_sim', 'rgiwm_common', 'rgiwm_bags'):
        sys.path.insert(0, str(ROOT / 'ros_ws' / 'src' / package))

import numpy as np  # noqa: E402

# after the sys.path fallback above
from rgiwm_common.cli import ArgumentParser, finite_float, int_range  # noqa: E402
from rgiwm_common.metrics import detect_collisions, impacts  # noqa: E402
from rgiwm_common.plant_params import PlantParams  # noqa: E402
from rgiwm_sim.plant import Plant  # noqa: E402

T_RAMP_NM_PER_S = 7.0
T_MAX_NM = 70.0


def ramp_nm(n_steps: int, control_period_s: float) -> np.ndarray:
    """The conventional reference sampled at the start of each period, shape (n_steps, 2) [N m]."""
    tm = np.minimum(T_RAMP_NM_PER_S * np.arange(n_steps) * control_period_s, T_MAX_NM)
    return np.ascontiguousarray(np.repeat(tm[:, None], 2, axis=1))


def _stats(times_s: list[float]) -> tuple[float, float, float]:
    return statistics.median(times_s), min(times_s), max(times_s)


def _wall(runs: list[tuple[float, float]]) -> list[float]:
    return [w for w, _ in runs]


def _cpu(runs: list[tuple[float, float]]) -> list[float]:
    return [c for _, c in runs]


def _fmt(duration_s: float, runs: list[tuple[float, float]]) -> str:
    med, lo, hi = _stats(_wall(runs))
    cpu = _stats(_cpu(runs))[0]
    return (f'{med * 1e3:8.2f} ms ({lo * 1e3:7.2f} .. {hi * 1e3:7.2f})  '
            f'RTF {duration_s / med:6.0f} ({duration_s / hi:5.0f} .. {duration_s / lo:5.0f})  '
            f'CPU {cpu * 1e3:7.2f} ms, RTF {duration_s / cpu:5.0f}')


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(start: tuple[float, float]) -> tuple[float, float]:
    wall, cpu = _clock()
    return wall - start[0], cpu - start[1]


def time_batched(params, duration_s: float, repeats: int) -> list[tuple[float, float]]:
    """(wall, CPU) seconds of one Plant.run call over the whole scenario, per repeat."""
    n = int(round(duration_s / params.control_period_s))
    torque = ramp_nm(n, params.control_period_s)
    out = []
    for _ in range(repeats):
        plant = Plant(params)
        t0 = _clock()
        plant.run(torque)
        out.append(_since(t0))
    return out


def time_stepped(params, duration_s: float, repeats: int,
                 read: bool) -> list[tuple[float, float]]:
    """Plant.step once per control period from Python; ``read`` also reads what the node
    publishes each period (encoders, joint torque, slip, vehicle speed)."""
    n = int(round(duration_s / params.control_period_s))
    torque = ramp_nm(n, params.control_period_s)
    out = []
    for _ in range(repeats):
        plant = Plant(params)
        t0 = _clock()
        if read:
            for k in range(n):
                plant.step(torque[k])
                plant.encoder_angles_rad()
                plant.joint_torque_nm()
                plant.slip()
                plant.vehicle_speed_mps()
        else:
            for k in range(n):
                plant.step(torque[k])
        out.append(_since(t0))
    return out


_COLD = r'''
import time, numpy as np
t0 = time.perf_counter()
from rgiwm_common.plant_params import PlantParams
from rgiwm_sim.plant import Plant
t1 = time.perf_counter()
p = Plant(PlantParams.table3())
p.step(np.zeros(2))
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
'''


def compile_times_s() -> tuple[float, float]:
    """(import, first step) [s] in a child process whose numba cache is empty: a cold compile."""
    with tempfile.TemporaryDirectory(prefix='rgiwm-numba-') as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=os.pathsep.join(sys.path))
        res = subprocess.run([sys.executable, '-c', _COLD], env=env, check=True,
                             capture_output=True, text=True)
    imp, first = res.stdout.split()
    return float(imp), float(first)


def speed(args) -> None:
    base = PlantParams.table3()
    d = args.duration
    print(f'# plant benchmark: conventional ramp, 2 wheels, {d:g} s simulated, '
          f'{args.repeats} repeats, python {sys.version.split()[0]}, {os.cpu_count()} CPUs')
    imp, cold = compile_times_s()
    t0 = time.perf_counter()
    Plant(base).step(np.zeros(2))
    warm = time.perf_counter() - t0
    print(f'numba: cold compile (empty cache) {cold:.2f} s after an import of {imp:.2f} s; '
          f'first step with a warm cache {warm * 1e3:.0f} ms')
    print()
    print(f'default (T = {base.control_period_s * 1e3:g} ms, {base.substeps} substeps, '
          f'h = {base.step_s * 1e6:g} us): wall time median (min .. max), RTF median (min .. max)')
    batched = time_batched(base, d, args.repeats)
    print(f'  (a) Plant.run, one call       {_fmt(d, batched)}')
    print(f'  (b) Plant.step per period     {_fmt(d, time_stepped(base, d, args.repeats, False))}')
    print(f'  (c) step + node reads         {_fmt(d, time_stepped(base, d, args.repeats, True))}')
    rtf = d / _stats(_wall(batched))[0]
    rtf_cpu = d / _stats(_cpu(batched))[0]
    print(f'  target: the core alone at >= 100 x real time: {rtf:.0f} x wall, '
          f'{rtf_cpu:.0f} x CPU ({"met" if min(rtf, rtf_cpu) >= 100 else "NOT met"}, medians)')
    if args.no_sweep:
        return
    print()
    print('cost against substeps and control period, medians (Plant.run: wall us per simulated '
          'ms, RTF wall and CPU, CPU ns per substep and wheel; Plant.step: wall us per period)')
    print(f'  {"T [ms]":>6} {"substeps":>8} {"h [us]":>7} {"us/sim-ms":>10} {"RTF":>6} '
          f'{"RTF CPU":>7} {"ns/substep/wheel":>17}   step(): {"us/period":>9} {"RTF":>5}')
    for period_s in (0.5e-3, 1e-3, 2e-3):
        for substeps in (1, 2, 5, 10, 20):
            params = dataclasses.replace(base, control_period_s=period_s, substeps=substeps)
            runs = time_batched(params, d, args.repeats)
            med = _stats(_wall(runs))[0]
            cpu = _stats(_cpu(runs))[0]
            med_step = _stats(_wall(time_stepped(params, d, max(1, args.repeats // 2), False)))[0]
            n = d / period_s
            print(f'  {period_s * 1e3:6g} {substeps:8d} {params.step_s * 1e6:7.1f} '
                  f'{med / (d * 1e3) * 1e6:10.2f} {d / med:6.0f} {d / cpu:7.0f} '
                  f'{cpu / (n * substeps * 2) * 1e9:17.1f}   '
                  f'        {med_step / n * 1e6:9.2f} {d / med_step:5.0f}')


# ---------------------------------------------------------------------------------------------
# accuracy against Radau (the same equations as ros_ws/src/rgiwm_sim/test/test_plant_radau.py)

def _radau(duration_s: float, params, rtol: float) -> np.ndarray:
    from scipy.integrate import solve_ivp  # noqa: PLC0415 - scipy only for --accuracy
    w = params.wheels[0]
    jm, jl, k_s, half, g = (w.motor_inertia_kgm2, w.load_inertia_kgm2,
                            w.joint_stiffness_nm_per_rad, w.half_backlash_rad, w.gear_ratio)
    r, n_f, m = w.tire_radius_m, w.normal_force_n, w.vehicle_mass_share_kg
    b, c, dd, e, eps = w.magic_b, w.magic_c, w.magic_d, w.magic_e, params.slip_epsilon_mps
    period = params.control_period_s

    def rhs(_t, x, tm):
        thm, wm, thl, wl, v = x
        dth = thm - g * thl
        ts = k_s * (dth - half if dth > half else (dth + half if dth < -half else 0.0))
        slip = (r * wl - v) / max(abs(r * wl), abs(v), eps)
        fd = n_f * dd * math.sin(c * math.atan(b * (1 - e) * slip + e * math.atan(b * slip)))
        return [wm, (tm - ts) / jm, wl, (g * ts - r * fd) / jl, fd / m]

    n = int(round(duration_s / period))
    torque = ramp_nm(n, period)[:, 0]
    x = np.array([-half, 0.0, 0.0, 0.0, 0.0])
    out = np.empty((5, n))
    for i in range(n):
        sol = solve_ivp(rhs, (i * period, (i + 1) * period), x, method='Radau', rtol=rtol,
                        atol=1e-12, args=(float(torque[i]),))
        x = sol.y[:, -1]
        out[:, i] = x
    return out


def accuracy(args) -> None:
    base = PlantParams.table3()
    w = base.wheels[0]
    half, g, k_s = w.half_backlash_rad, w.gear_ratio, w.joint_stiffness_nm_per_rad
    d = args.duration
    n = int(round(d / base.control_period_s))
    stamps = np.arange(1, n + 1, dtype=np.int64) * int(round(base.control_period_s * 1e9))
    t0 = time.perf_counter()
    ref = _radau(d, base, 1e-8)
    t_ref = time.perf_counter() - t0
    tighter = _radau(min(d, 1.5), base, 1e-10)

    def ts_of(dth: np.ndarray) -> np.ndarray:
        return k_s * np.where(dth > half, dth - half, np.where(dth < -half, dth + half, 0.0))

    ref_dth = ref[0] - g * ref[2]
    ref_ts = ts_of(ref_dth)
    self_err = np.max(np.abs(ts_of(tighter[0] - g * tighter[2]) - ref_ts[:tighter.shape[1]]))
    ref_cols = detect_collisions(stamps, ref_dth, 2 * half)
    ref_imps = impacts(stamps, ref_ts, 0.0, ref_cols)
    print()
    print(f'# accuracy vs Radau (rtol 1e-8, period by period; {t_ref:.1f} s; its own error vs '
          f'rtol 1e-10 over 0-{min(d, 1.5):g} s: {self_err:.1e} N m)')
    print(f'Radau: {len(ref_cols)} collisions in {d:g} s, V({d:g} s) = {ref[4, -1]:.5f} m/s; '
          'collision time [s] flank: peak Ts [N m] (window 0.1 s)')
    print('  ' + ', '.join(f'{c.time_s:.3f}{"+" if c.flank > 0 else "-"}: '
                           f'{i.peak_joint_torque_nm:.3f}' for c, i in zip(ref_cols, ref_imps)))
    print(f'  {"substeps":>8} {"max|Ts err| [N m]":>18} {"0-0.7 s":>9} {"max|V err| [m/s]":>17} '
          f'{"max|wl err| [rad/s]":>20} {"max|peak err|":>14} '
          f'{"same collisions":>16}')
    n07 = int(round(0.7 / base.control_period_s))
    for substeps in (1, 2, 5, 10, 20):
        params = dataclasses.replace(base, substeps=substeps)
        plant = Plant(params)
        torque = ramp_nm(n, params.control_period_s)
        dth = np.empty(n)
        ts = np.empty(n)
        v = np.empty(n)
        wl = np.empty(n)
        for i in range(n):
            plant.step(torque[i])
            dth[i] = plant.torsion_angle_rad()[0]
            ts[i] = plant.joint_torque_nm()[0]
            v[i] = plant.vehicle_speed_mps()
            wl[i] = plant.load_velocity_radps()[0]
        cols = detect_collisions(stamps, dth, 2 * half)
        imps = impacts(stamps, ts, 0.0, cols)
        same = [(c.stamp_ns, c.flank) for c in cols] == [(c.stamp_ns, c.flank) for c in ref_cols]
        peak = (max(abs(a.peak_joint_torque_nm - b.peak_joint_torque_nm)
                    for a, b in zip(imps, ref_imps)) if same and imps else math.nan)
        print(f'  {substeps:8d} {np.max(np.abs(ts - ref_ts)):18.2e} '
              f'{np.max(np.abs(ts[:n07] - ref_ts[:n07])):9.2e} '
              f'{np.max(np.abs(v - ref[4])):17.2e} {np.max(np.abs(wl - ref[3])):20.2e} '
              f'{peak:14.2e} {str(same):>16}')


def parse_args(argv=None):
    """The command line; a bad value exits 2 with one line naming the argument."""
    parser = ArgumentParser(prog='bench_plant.py', description=__doc__.split('\n')[0])
    parser.add_argument('--repeats', type=int_range(1, 1000), default=5,
                        help='timed runs per figure, 1..1000 (5)')
    parser.add_argument('--duration', type=finite_float(0.0, 3600.0, lo_open=True, unit='s'),
                        default=10.0,
                        help='simulated time per run [s], in (0, 3600] (10, the paper scenario)')
    parser.add_argument('--accuracy', action='store_true',
                        help='also print the error table against Radau (about a minute)')
    parser.add_argument('--no-speed', action='store_true', help='skip the timing part')
    parser.add_argument('--no-sweep', action='store_true',
                        help='time the default configuration only (no substeps x period table)')
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if not args.no_speed:
        speed(args)
    if args.accuracy:
        accuracy(args)
    return 0

if __name__ == '__main__':
    sys.exit(main())

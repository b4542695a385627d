#!/usr/bin/env python3
"""Stability analysis and in-process comparison of the rear-wheel controller (docs/control.md).

    source scripts/env.sh && python scripts/stability.py [--points 0.5 1 3 6 9 12] [--markdown]
                                                        [--sensitivity] [--no-closed-loop]

1. Eigen-analysis of the closed loop (plant core + law core, one control period) linearised
   around contact on the paper's joint-torque ramp (64 N m in 10 s), at each operating point
   (time on the ramp), for three readings of the paper's Fig. 5:
     implemented   RFOB estimate added to Tm, minor-loop feedforward on dw*_ff + g w^_l only;
     no-comp       the same without adding the estimate to Tm;
     naive         s Q_TsFF applied to the PI output as well (linearised at the implemented
                   reading's plant state: it has no operating point of its own, it diverges).
   Columns: spectral radius of the Jacobian (< 1: locally stable), the eigenvalue of largest
   modulus and its continuous-time equivalent (frequency, damping ratio; for a negative real
   eigenvalue these only say "alternates every sample"), the torsion angle and the vehicle speed
   there.
2. The paper's comparison in-process (10 s, 20-bit encoders, 1 ms lockstep) for the
   conventional method, the implemented reading and the no-comp reading, measured with
   rgiwm_common.metrics, next to the paper's values; and when the naive reading first hits the
   output limits.
No ROS is started. Runs in about 10 s.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from rgiwm_common.cli import ArgumentParser, finite_float
from rgiwm_common.metrics import (PAPER_FIG7, VehicleSeries, WheelSeries, compare,
                                  compute_run_metrics)
from rgiwm_control.analysis import analyse, closed_loop_jacobian, run_to
from rgiwm_control.design import ControllerParams
from rgiwm_control.law import JointTorqueController, make_controller
from rgiwm_common.plant_params import PlantParams
from rgiwm_sim.plant import Plant

PAPER = ControllerParams()
NO_COMP = dataclasses.replace(PAPER, reaction_torque_compensation=False)
UNLIMITED = dict(motor_torque_limit_nm=1e9, motor_torque_rate_limit_nm_per_s=1e12)
RAMP_END_NM = {'proposed': 64.0, 'conventional': 70.0}   # sec. IV-B, both over 10 s


def progress(msg: str) -> None:
    sys.stdout.flush()
    print(f'[stability] {msg}', file=sys.stderr, flush=True)


def reference_nm(method: str, t_s: float) -> float:
    """Sec. IV-B ramps: joint torque 64 N m (proposed) / motor torque 70 N m (conventional)
    reached in 10 s, then held."""
    end = RAMP_END_NM[method]
    return min(end * t_s / 10.0, end)


def joint_ramp_nm(t_s: float) -> float:
    return reference_nm('proposed', t_s)


# -- 1. linear analysis ------------------------------------------------------------------------

def analyse_reading(reading: str, t_s: float, **changes):
    """(LoopAnalysis, torsion angle [rad], vehicle speed [m/s]) at t_s of the ramp, or None
    when the plant is not in contact there (the gap: no smooth map to linearise). ``changes``
    replace ControllerParams fields."""
    base = NO_COMP if reading == 'no-comp' else PAPER
    params = dataclasses.replace(base, **UNLIMITED, **changes)
    plant = Plant(PlantParams.table3())
    law = JointTorqueController(params)
    run_to(plant, law, joint_ramp_nm, t_s)  # ends in phase: the law has answered the sample at t_s
    dtheta = float(plant.torsion_angle_rad()[0])
    if abs(dtheta) <= plant.params.wheels[0].half_backlash_rad * 1.01:
        return None, dtheta, plant.vehicle_speed_mps()
    if reading == 'naive':
        state = law.state_vector()
        law = JointTorqueController(params, differentiate_feedback=True)
        law.set_state_vector(state)
    jac, _ = closed_loop_jacobian(plant, law, joint_ramp_nm(t_s))
    return analyse(jac, params.control_period_s), dtheta, plant.vehicle_speed_mps()


def dominant_z(a) -> str:
    """The eigenvalue of largest modulus, as 're +- im j' (a pair) or 're' (real)."""
    z = complex(a.eigenvalues[int(np.argmax(np.abs(a.eigenvalues)))])
    if abs(z.imag) < 1e-9:
        return f'{z.real:.4f}'
    return f'{z.real:.4f}±{abs(z.imag):.4f}j'


def stability_table(points, markdown: bool) -> None:
    head = ('reading', 't [s]', 'radius', 'dominant z', 'mode [Hz]', 'zeta', 'dtheta [mrad]',
            'V [m/s]')
    rows = []
    for reading in ('implemented', 'no-comp', 'naive'):
        for t_s in points:
            a, dtheta, speed = analyse_reading(reading, t_s)
            if a is None:
                rows.append((reading, f'{t_s:g}', 'in gap', '', '', '', f'{dtheta * 1e3:.2f}',
                             f'{speed:.3f}'))
                continue
            rows.append((reading, f'{t_s:g}', f'{a.spectral_radius:.4f}', dominant_z(a),
                         f'{a.dominant_mode_hz:.2f}', f'{a.dominant_damping:.3f}',
                         f'{dtheta * 1e3:.2f}', f'{speed:.3f}'))
        progress(f'linear analysis: {reading} done')
    print('Closed-loop eigen-analysis around contact (paper ramp, T = 1 ms, limits off)')
    print_table(head, rows, markdown)


SENSITIVITY = (
    ('Table III', {}),
    ('Cp = 5', {'motor_velocity_p_gain_nm_per_radps': 5.0}),
    ('Cp = 20', {'motor_velocity_p_gain_nm_per_radps': 20.0}),
    ('Cp = 40', {'motor_velocity_p_gain_nm_per_radps': 40.0}),
    ('Cp = 100', {'motor_velocity_p_gain_nm_per_radps': 100.0}),
    ('Q_RFOB 100 Hz', {'reaction_force_observer_cutoff_hz': 100.0}),
    ('Q_wmOB 100 Hz', {'velocity_filter_cutoff_hz': 100.0}),
    ('Q_wmFF 100 Hz', {'motor_velocity_feedforward_filter_hz': 100.0}),
    ('PI pole 2 Hz', {'joint_torque_pi_pole_hz': 2.0}),
    ('PI pole 10 Hz', {'joint_torque_pi_pole_hz': 10.0}),
)


def slow_modes(a, below_hz: float = 30.0) -> str:
    """Continuous-equivalent modes below ``below_hz`` (one entry per pair): 'f Hz/zeta'."""
    out = []
    for z in a.eigenvalues:
        z = complex(z)
        if abs(z) == 0.0 or z.imag < 0.0:
            continue
        s = np.log(z) / PAPER.control_period_s
        f = abs(s) / (2.0 * np.pi)
        if f < below_hz:
            out.append((f, -s.real / abs(s) if abs(s) > 0 else 1.0))
    return ', '.join(f'{f:.2f}/{zeta:.2f}' for f, zeta in sorted(out))


def sensitivity_table(t_s: float, markdown: bool) -> None:
    head = ('implemented reading', 'radius', 'dominant z', 'mode [Hz]', 'zeta',
            'modes < 30 Hz [Hz/zeta]')
    rows = []
    for name, changes in SENSITIVITY:
        a, _, _ = analyse_reading('implemented', t_s, **changes)
        rows.append((name, f'{a.spectral_radius:.4f}', dominant_z(a), f'{a.dominant_mode_hz:.2f}',
                     f'{a.dominant_damping:.3f}', slow_modes(a)))
    progress('sensitivity done')
    print(f'\nSensitivity of the implemented reading at t = {t_s:g} s (one field changed)')
    print_table(head, rows, markdown)


# -- 2. closed-loop comparison -----------------------------------------------------------------

def closed_loop(params: ControllerParams, duration_s: float = 10.0, naive: bool = False):
    """The paper's scenario in-process; returns (RunMetrics, time of the first limited command
    or None). Sample k: plant at k T, controller step on its encoder reading at that stamp."""
    pp = PlantParams.table3()
    plant = Plant(pp)
    if naive:
        laws = [JointTorqueController(params, differentiate_feedback=True) for _ in pp.wheels]
    else:
        laws = [make_controller(params) for _ in pp.wheels]
    n = int(round(duration_s / pp.control_period_s))
    nw = len(pp.wheels)
    keys = ('dtheta', 'dw', 'ts', 'tm', 'wl', 'ref', 'est', 'cmd')
    rec = {k: np.zeros((n + 1, nw)) for k in keys}
    speed = np.zeros(n + 1)
    first_limited = None
    last = n
    for k in range(n + 1):
        rec['dtheta'][k] = plant.torsion_angle_rad()
        rec['dw'][k] = plant.torsional_velocity_radps()
        rec['ts'][k] = plant.joint_torque_nm()
        rec['tm'][k] = plant.motor_torque_nm()
        rec['wl'][k] = plant.load_velocity_radps()
        speed[k] = plant.vehicle_speed_mps()
        thm, thl = plant.encoder_angles_rad()
        ref = reference_nm(params.method, k * pp.control_period_s)
        for i, law in enumerate(laws):
            out = law.step(float(thm[i]), float(thl[i]), ref)
            rec['ref'][k, i], rec['est'][k, i] = out.reference_nm, out.joint_torque_estimate_nm
            rec['cmd'][k, i] = out.motor_torque_command_nm
            if out.limited and first_limited is None:
                first_limited = k * pp.control_period_s
        if naive and first_limited is not None:
            last = k
            break
        if k < n:
            plant.step(rec['cmd'][k])
    period_ns = int(round(pp.control_period_s * 1e9))
    stamps = np.arange(last + 1, dtype=np.int64) * period_ns
    series = [WheelSeries(
        wheel=name, method=params.method, gt_stamp_ns=stamps,
        torsion_angle_rad=rec['dtheta'][:last + 1, i],
        torsional_velocity_radps=rec['dw'][:last + 1, i],
        joint_torque_nm=rec['ts'][:last + 1, i], motor_torque_nm=rec['tm'][:last + 1, i],
        load_velocity_radps=rec['wl'][:last + 1, i],
        backlash_width_rad=np.full(last + 1, pp.wheels[i].backlash_width_rad),
        cs_stamp_ns=stamps, cs_reference_nm=rec['ref'][:last + 1, i],
        cs_estimate_nm=rec['est'][:last + 1, i]) for i, name in enumerate(pp.wheel_names)]
    drivetrain = dict(zip(pp.wheel_names, pp.wheels))
    metrics = compute_run_metrics(series, VehicleSeries(stamps, speed[:last + 1]), drivetrain,
                                  end_time_s=duration_s)
    return metrics, first_limited


def comparison_table(markdown: bool) -> None:
    progress('closed loop: conventional (10 s)')
    conv, conv_lim = closed_loop(dataclasses.replace(PAPER, method='conventional'))
    progress('closed loop: implemented reading (10 s)')
    prop, prop_lim = closed_loop(PAPER)
    progress('closed loop: no-comp reading (10 s)')
    bare, bare_lim = closed_loop(NO_COMP)
    progress('closed loop: naive reading (until the first limited command)')
    _, naive_lim = closed_loop(PAPER, duration_s=0.5, naive=True)

    wheel = 'rear_left'
    print('\nIn-process comparison, paper scenario (sec. IV-B), 10 s, wheel rear_left '
          '(rear_right identical)')
    head = ('run', 'collisions', 'first impact: t [s], peak [N m], overshoot [N m]',
            'largest peak [N m]', 'V(10 s) [m/s]', 'tracking RMS [N m]', 'estimate RMS [N m]',
            'first limited [s]')
    rows = []
    for name, m, lim in (('conventional', conv, conv_lim), ('implemented', prop, prop_lim),
                         ('no-comp', bare, bare_lim)):
        wm = m.wheels[wheel]
        fi = wm.first_impact
        first = (f'{fi.collision.time_s:.3f}, {fi.peak_joint_torque_nm:.2f}, '
                 f'{fi.overshoot_nm:+.2f}') if fi else '-'
        rows.append((name, str(wm.n_collisions), first, f'{wm.largest_impact_peak_nm:.2f}',
                     f'{m.vehicle_speed_at_end_mps:.4f}', f'{wm.tracking_rms_nm:.3f}',
                     f'{wm.estimate_rms_nm:.3f}', 'never' if lim is None else f'{lim:.3f}'))
    rows.append(('naive', '', '', '', '', '', '', 'never' if naive_lim is None
                 else f'{naive_lim:.3f}'))
    print_table(head, rows, markdown)
    print('\nImpacts (conventional, then implemented): time [s], peak [N m], overshoot [N m]')
    for name, m in (('conventional', conv), ('implemented', prop)):
        imps = '; '.join(f'{i.collision.time_s:.3f} {i.peak_joint_torque_nm:.2f} '
                         f'{i.overshoot_nm:+.2f}' for i in m.wheels[wheel].impacts)
        print(f'  {name}: {imps}')
    c = compare(conv, prop).wheels[wheel]
    cb = compare(conv, bare).wheels[wheel]
    print('\nReductions vs conventional (ours; paper: largest impact '
          f'{PAPER_FIG7["largest_impact_conventional_nm"]} -> '
          f'{PAPER_FIG7["largest_impact_proposed_nm"]} N m, '
          f'-{PAPER_FIG7["largest_impact_reduction_pct"]} %)')
    head = ('reading', 'largest impact', 'first impact', 'collisions')
    rows = [(name, f'{x.largest_impact_conventional_nm:.2f} -> {x.largest_impact_proposed_nm:.2f} '
             f'N m ({-x.largest_impact_reduction_pct:+.1f} %)',
             f'{x.first_impact_conventional_nm:.2f} -> {x.first_impact_proposed_nm:.2f} N m '
             f'({-x.first_impact_reduction_pct:+.1f} %)',
             f'{x.collisions_conventional} -> {x.collisions_proposed}')
            for name, x in (('implemented', c), ('no-comp', cb))]
    print_table(head, rows, markdown)
    diff = compare(conv, prop).speed_difference_pct
    print(f'\nVehicle speed at 10 s: implemented vs conventional {diff:+.2f} %')


def print_table(head, rows, markdown: bool) -> None:
    if markdown:
        print('| ' + ' | '.join(head) + ' |')
        print('|' + '|'.join('---' for _ in head) + '|')
        for r in rows:
            print('| ' + ' | '.join(r) + ' |')
        return
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    for r in (head, *rows):
        print('  '.join(str(x).ljust(w) for x, w in zip(r, widths)).rstrip())


#: Latest operating point [s] (each point simulates the ramp up to it) and most points.
MAX_POINT_S = 60.0
MAX_POINTS = 50


def parse_args(argv=None):
    """The command line; a bad value exits 2 with one line (rgiwm_common.cli)."""
    ap = ArgumentParser(prog='stability.py', description=__doc__.split('\n\n')[0])
    ap.add_argument('--points', type=finite_float(0.0, MAX_POINT_S, lo_open=True, unit='s'),
                    nargs='+', default=[0.5, 1.0, 3.0, 6.0, 9.0, 12.0], metavar='T_S',
                    help=f'operating points: times on the paper ramp [s], in (0, {MAX_POINT_S:g}], '
                         f'at most {MAX_POINTS}')
    ap.add_argument('--markdown', action='store_true', help='tables in Markdown')
    ap.add_argument('--no-closed-loop', action='store_true', help='only the linear analysis')
    ap.add_argument('--sensitivity', action='store_true',
                    help='also: the implemented reading with one design value changed, at 3 s')
    args = ap.parse_args(argv)
    if len(args.points) > MAX_POINTS:
        ap.error(f'argument --points: at most {MAX_POINTS} points, got {len(args.points)}')
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    stability_table(args.points, args.markdown)
    if args.sensitivity:
        sensitivity_table(3.0, args.markdown)
    if not args.no_closed_loop:
        comparison_table(args.markdown)
    return 0

if __name__ == '__main__':
    sys.exit(main())

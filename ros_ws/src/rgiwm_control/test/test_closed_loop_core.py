"""The paper's comparison (sec. IV-B/C) in-process: plant core + two control-law cores per run,
20-bit encoders, 1 ms lockstep, 10 s; the acceptance figures of issue 4, measured with the one
definition of collisions and impacts (rgiwm_bags.metrics). No ROS: the node graph runs the same
cores (its own test is elsewhere); this pins what the cores achieve."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rgiwm_bags.metrics import (DrivetrainParameters, VehicleSeries, WheelSeries, compare,
                                compute_run_metrics)
from rgiwm_control.design import ControllerParams
from rgiwm_control.law import make_controller
from rgiwm_sim.plant import Plant, PlantParams

DURATION_S = 10.0
#: Sec. IV-B: joint-torque ramp to 64 N m in 10 s (proposed), motor-torque ramp to 70 N m in
#: 10 s (conventional), both then held.
RAMP_END_NM = {'proposed': 64.0, 'conventional': 70.0}
RAMP_TIME_S = 10.0


def reference_nm(method: str, t_s: float) -> float:
    return min(RAMP_END_NM[method] * t_s / RAMP_TIME_S, RAMP_END_NM[method])


def run(params: ControllerParams, duration_s: float = DURATION_S):
    """One run. Sample k is the plant state at t = k T, the controller step on its encoder
    reading at the same stamp, and the command it gives held over [k T, (k+1) T]."""
    pp = PlantParams.table3()
    plant = Plant(pp)
    wheels = pp.wheel_names
    laws = [make_controller(params) for _ in wheels]
    n = int(round(duration_s / pp.control_period_s))
    rec = {key: np.empty((n + 1, len(wheels))) for key in (
        'dtheta', 'dw', 'ts', 'tm', 'wl', 'ref', 'est', 'cmd')}
    speed = np.empty(n + 1)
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
            rec['ref'][k, i] = out.reference_nm
            rec['est'][k, i] = out.joint_torque_estimate_nm
            rec['cmd'][k, i] = out.motor_torque_command_nm
        if k < n:
            plant.step(rec['cmd'][k])
    period_ns = int(round(pp.control_period_s * 1e9))
    stamps = np.arange(n + 1, dtype=np.int64) * period_ns
    series = [WheelSeries(
        wheel=name, method=params.method, gt_stamp_ns=stamps,
        torsion_angle_rad=rec['dtheta'][:, i], torsional_velocity_radps=rec['dw'][:, i],
        joint_torque_nm=rec['ts'][:, i], motor_torque_nm=rec['tm'][:, i],
        load_velocity_radps=rec['wl'][:, i],
        backlash_width_rad=np.full(n + 1, pp.wheels[i].backlash_width_rad),
        cs_stamp_ns=stamps, cs_reference_nm=rec['ref'][:, i], cs_estimate_nm=rec['est'][:, i])
        for i, name in enumerate(wheels)]
    w = pp.wheels[0]
    drivetrain = DrivetrainParameters(w.motor_inertia_kgm2, w.load_inertia_kgm2, w.gear_ratio,
                                      w.tire_radius_m, w.vehicle_mass_share_kg)
    metrics = compute_run_metrics(series, VehicleSeries(stamps, speed), drivetrain,
                                  end_time_s=duration_s)
    return metrics, rec, speed


@pytest.fixture(scope='module')
def runs():
    return {m: run(dataclasses.replace(ControllerParams(), method=m)) for m in RAMP_END_NM}


@pytest.fixture(scope='module')
def comparison(runs):
    return compare(runs['conventional'][0], runs['proposed'][0])


def test_largest_impact_reduced_by_at_least_45_percent(comparison):
    for wc in comparison.wheels.values():
        assert wc.largest_impact_reduction_pct >= 45.0, wc


def test_first_impact_reduced_by_at_least_30_percent(comparison):
    for wc in comparison.wheels.values():
        assert wc.first_impact_reduction_pct >= 30.0, wc


def test_fewer_collisions(comparison):
    assert set(comparison.wheels) == {'rear_left', 'rear_right'}
    for wc in comparison.wheels.values():
        assert wc.collisions_proposed >= 1          # the gap is crossed once: a real contact
        assert wc.collisions_proposed < wc.collisions_conventional, wc


def test_tracking_and_estimate_after_first_contact(runs):
    prop = runs['proposed'][0]
    for wm in prop.wheels.values():
        assert wm.rms_from_s >= 2.0 and wm.rms_to_s == pytest.approx(DURATION_S)
        assert wm.tracking_rms_nm <= 1.0, wm
        assert wm.estimate_rms_nm <= 1.0, wm
    # the conventional method has no estimate, and does not track the transmitted torque as well
    for name, wm in runs['conventional'][0].wheels.items():
        assert np.isnan(wm.estimate_rms_nm)
        assert wm.tracking_rms_nm > prop.wheels[name].tracking_rms_nm


def test_vehicle_speeds_at_10_s_within_3_percent(comparison):
    assert abs(comparison.speed_difference_pct) <= 3.0
    assert comparison.speed_proposed_mps > 5.0      # the car did accelerate


def test_without_reaction_torque_compensation_more_collisions(runs):
    bare, _, _ = run(dataclasses.replace(ControllerParams(), reaction_torque_compensation=False))
    for name, wm in bare.wheels.items():
        assert wm.n_collisions > runs['proposed'][0].wheels[name].n_collisions


@pytest.mark.parametrize('method', ['proposed', 'conventional'])
def test_runs_are_bit_identical(runs, method):
    _, rec, speed = run(dataclasses.replace(ControllerParams(), method=method))
    _, rec0, speed0 = runs[method]
    assert np.array_equal(speed, speed0)
    for key in rec:
        assert np.array_equal(rec[key], rec0[key], equal_nan=True), key

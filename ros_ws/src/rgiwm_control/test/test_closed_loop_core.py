"""The paper's comparison (sec. IV-B/C) in-process: plant core + two control-law cores per run,
20-bit encoders, 1 ms lockstep, 10 s; the acceptance figures of issue 4, measured with the one
definition of collisions and impacts (rgiwm_common.metrics). No ROS: the node graph runs the same
cores (its own test is elsewhere); this pins what the cores achieve."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rgiwm_common.metrics import compare
from rgiwm_batch.closed_loop import RunSpec, metrics_of, run_closed_loop
from rgiwm_control.design import ControllerParams
from rgiwm_control.reference import Profile, Trajectory
from rgiwm_common.plant_params import PlantParams

DURATION_S = 10.0
#: Sec. IV-B: joint-torque ramp to 64 N m in 10 s (proposed), motor-torque ramp to 70 N m in
#: 10 s (conventional), both then held.
RAMP_END_NM = {'proposed': 64.0, 'conventional': 70.0}
RAMP_TIME_S = 10.0


def run(params: ControllerParams, duration_s: float = DURATION_S):
    """One run through rgiwm_batch.closed_loop (the same plant and law kernels as the nodes;
    its own tests show it equals the step-by-step Plant.step/law.step loop bit for bit).
    Returns (RunMetrics, recorded signals, vehicle speed)."""
    pp = PlantParams.table3()
    ramp = Trajectory.from_profile(Profile(final_nm=RAMP_END_NM[params.method],
                                           ramp_time_s=RAMP_TIME_S))
    spec = RunSpec(pp, params, (ramp,) * len(pp.wheels), duration_s)
    traces = run_closed_loop([spec])
    rec = {'dtheta': traces.torsion_angle_rad[0], 'ts': traces.joint_torque_nm[0],
           'tm': traces.motor_torque_nm[0], 'est': traces.joint_torque_estimate_nm[0]}
    return metrics_of(traces, 0, spec, end_time_s=duration_s), rec, traces.vehicle_speed_mps[0]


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

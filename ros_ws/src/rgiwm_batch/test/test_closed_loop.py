"""The in-process closed loop computes what the step-by-step loop (and the node graph) does."""

import dataclasses

import numpy as np
import pytest

from rgiwm_batch.closed_loop import RunSpec, metrics_of, run_closed_loop
from rgiwm_control.design import ControllerParams
from rgiwm_control.law import make_controller
from rgiwm_control.reference import Profile, Trajectory
from rgiwm_common.plant_params import PlantParams, WheelParams
from rgiwm_sim.plant import Plant

RAMP = {'proposed': Trajectory.from_profile(Profile(final_nm=64.0, ramp_time_s=10.0)),
        'conventional': Trajectory.from_profile(Profile(final_nm=70.0, ramp_time_s=10.0))}


def spec(method, plant=None, duration_s=0.4):
    plant = plant or PlantParams.table3()
    return RunSpec(plant, ControllerParams(method=method),
                   tuple(RAMP[method] for _ in plant.wheels), duration_s)


def step_by_step(s):
    """The reference loop: Plant.step and the Python face of the law, one period at a time."""
    plant = Plant(s.plant)
    laws = [make_controller(s.controller) for _ in s.plant.wheels]
    n = int(round(s.duration_s / s.plant.control_period_s))
    ts, est = [], []
    for k in range(n + 1):
        thm, thl = plant.encoder_angles_rad()
        outs = [law.step(thm[w], thl[w], s.references[w](k * s.plant.control_period_s))
                for w, law in enumerate(laws)]
        ts.append(plant.joint_torque_nm())
        est.append([o.joint_torque_estimate_nm for o in outs])
        if k < n:
            plant.step([o.motor_torque_command_nm for o in outs])
    return np.array(ts), np.array(est), plant.vehicle_speed_mps()


@pytest.mark.parametrize('method', ['proposed', 'conventional'])
def test_equals_step_by_step_loop_bit_for_bit(method):
    s = spec(method)
    ts, est, speed = step_by_step(s)
    tr = run_closed_loop([s])
    np.testing.assert_array_equal(tr.joint_torque_nm[0], ts)
    np.testing.assert_array_equal(tr.joint_torque_estimate_nm[0], est)
    assert tr.vehicle_speed_mps[0, -1] == speed


def test_runs_in_one_batch_are_independent():
    a = spec('proposed')
    b = spec('proposed', PlantParams(wheels=(WheelParams(backlash_width_rad=0.05),) * 2))
    alone = run_closed_loop([a])
    together = run_closed_loop([b, a, b])
    np.testing.assert_array_equal(together.joint_torque_nm[1], alone.joint_torque_nm[0])
    assert not np.array_equal(together.joint_torque_nm[0], alone.joint_torque_nm[0])


def test_half_car_equals_two_identical_wheels():
    two = run_closed_loop([spec('proposed')])
    one = run_closed_loop([spec('proposed', PlantParams(wheels=(WheelParams(),),
                                                        wheel_names=('rear_left',)))])
    np.testing.assert_array_equal(two.joint_torque_nm[0, :, 0], one.joint_torque_nm[0, :, 0])
    np.testing.assert_array_equal(two.joint_torque_nm[0, :, 1], one.joint_torque_nm[0, :, 0])


def test_metrics_of_a_run_see_the_first_collision():
    s = spec('conventional')
    m = metrics_of(run_closed_loop([s]), 0, s, end_time_s=s.duration_s)
    first = m.wheels['rear_left'].collisions[0]
    assert abs(first.time_s - (6 * 0.3 * 0.0366 / 7) ** (1 / 3)) <= 1e-3
    assert m.wheels['rear_left'].first_impact_peak_nm == pytest.approx(8.296, abs=0.01)


def test_mismatched_specs_are_refused():
    with pytest.raises(ValueError, match='references'):
        run_closed_loop([RunSpec(PlantParams.table3(), ControllerParams(), (RAMP['proposed'],))])
    with pytest.raises(ValueError, match='duration'):
        run_closed_loop([spec('proposed'), spec('proposed', duration_s=0.5)])


def test_car_effects_equal_the_step_by_step_loop_bit_for_bit():
    """Encoder noise, eccentricity, inverter dead time and lag, resistance and a road preset per
    wheel: the batch kernel reads the same noise and applies the same inverter as Plant."""
    wheel = WheelParams(motor_encoder_noise_counts=2.0, load_encoder_noise_counts=1.0,
                        motor_encoder_eccentricity_arcsec=15.0,
                        load_encoder_eccentricity_arcsec=15.0,
                        load_encoder_eccentricity_phase_rad=1.0, inverter_dead_time_periods=1,
                        inverter_lag_time_constant_s=1.6e-4, rolling_resistance_coefficient=0.007,
                        aero_drag_n_per_mps2=0.2)
    plant = PlantParams(wheels=(wheel, dataclasses.replace(wheel, road_surface='wet_asphalt',
                                                           magic_d=1.0)),
                        encoder_noise_seed=11)
    for method in ('proposed', 'conventional'):
        s = spec(method, plant)
        ts, est, speed = step_by_step(s)
        tr = run_closed_loop([s])
        np.testing.assert_array_equal(tr.joint_torque_nm[0], ts)
        np.testing.assert_array_equal(tr.joint_torque_estimate_nm[0], est)
        assert tr.vehicle_speed_mps[0, -1] == speed
        if method == 'proposed':   # the effects are really on: not the effect-free run
            clean = run_closed_loop([spec(method)])
            assert not np.array_equal(clean.joint_torque_estimate_nm[0], est)

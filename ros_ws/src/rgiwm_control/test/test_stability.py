"""The stability claim of docs/control.md, on the real plant (rgiwm_sim.plant) and the real law.

Linear analysis (rgiwm_control.analysis) around contact on the paper's ramp: the reading of
Fig. 5 that the law implements is stable with margin at several operating points, the reading
without reaction-torque compensation is stable but less damped, the naive reading (s Q_TsFF
applied to the PI output too) is unstable; the linearisation predicts the nonlinear loop's
response; and in a closed-loop run the naive reading drives the command into the limits within
50 ms while the implemented one never touches them.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from rgiwm_control.analysis import analyse, closed_loop_jacobian, run_to
from rgiwm_control.design import ControllerParams
from rgiwm_control.law import JointTorqueController
from rgiwm_common.plant_params import PlantParams
from rgiwm_sim.plant import Plant

T = 1e-3
PAPER = ControllerParams()
NO_COMPENSATION = dataclasses.replace(PAPER, reaction_torque_compensation=False)
#: The linear analysis is of the law without its limits (they are the nonlinearity).
UNLIMITED = dataclasses.replace(PAPER, motor_torque_limit_nm=1e9,
                                motor_torque_rate_limit_nm_per_s=1e12)
OPERATING_POINTS_S = (0.5, 3.0, 9.0)   # just after the first contact, mid-ramp, near saturation


def paper_ramp_nm(t_s: float) -> float:
    """Joint-torque reference of sec. IV-B: 64 N m in 10 s, then held."""
    return min(6.4 * t_s, 64.0)


def operating_point(t_s: float, params: ControllerParams, naive: bool = False):
    """Plant and law at t_s of the paper ramp, in phase for closed_loop_jacobian: the law has
    processed the sample at t_s and its last command is the one for [t_s, t_s + T].

    The naive reading diverges, so it has no operating point of its own: it is linearised at
    the plant state of the implemented reading (its law is linear in contact, so its Jacobian
    does not depend on its own state)."""
    plant = Plant(PlantParams.table3())
    law = JointTorqueController(params)
    run_to(plant, law, paper_ramp_nm, t_s)  # ends with the law in phase (its last answer)
    assert abs(law.tm_prev) < PAPER.motor_torque_limit_nm
    if naive:
        state = law.state_vector()
        law = JointTorqueController(params, differentiate_feedback=True)
        law.set_state_vector(state)
    half_gap = 0.5 * plant.params.wheels[0].backlash_width_rad
    assert plant.torsion_angle_rad()[0] > half_gap * 1.05, 'not in contact'
    return plant, law


def loop_analysis(t_s: float, params: ControllerParams, naive: bool = False):
    plant, law = operating_point(t_s, params, naive)
    jac, x0 = closed_loop_jacobian(plant, law, paper_ramp_nm(t_s))
    return analyse(jac, T), jac, plant, law


@pytest.mark.parametrize('t_s', OPERATING_POINTS_S)
def test_implemented_reading_is_stable_with_margin(t_s):
    a, _, _, _ = loop_analysis(t_s, PAPER)
    assert a.spectral_radius < 0.996
    # the least-damped mode is a well-damped oscillation, not a creeping pole near z = 1
    assert a.dominant_damping > 0.12
    assert 3.0 < a.dominant_mode_hz < 12.0
    # the limits are inactive there: the analysis of the unlimited law is the same
    b, _, _, _ = loop_analysis(t_s, UNLIMITED)
    assert b.spectral_radius == pytest.approx(a.spectral_radius, abs=1e-6)


@pytest.mark.parametrize('t_s', OPERATING_POINTS_S)
def test_without_reaction_torque_compensation_stable_but_less_damped(t_s):
    paper, _, _, _ = loop_analysis(t_s, PAPER)
    bare, _, _, _ = loop_analysis(t_s, NO_COMPENSATION)
    assert bare.spectral_radius < 1.0
    assert bare.spectral_radius > paper.spectral_radius
    assert bare.dominant_damping < 0.5 * paper.dominant_damping


@pytest.mark.parametrize('t_s', (3.0, 9.0))
def test_naive_reading_is_unstable(t_s):
    a, _, _, _ = loop_analysis(t_s, UNLIMITED, naive=True)
    assert a.spectral_radius > 10.0


def _kick_response(plant, law, t_s, hold_speed, kick_radps=1e-3, n=300):
    """Deviation of (torsion angle, torsional velocity) after a motor-speed kick, nonlinear."""
    speed0 = plant.vehicle_speed_mps()
    runs = []
    for kick in (0.0, kick_radps):
        p, c = copy.deepcopy(plant), copy.deepcopy(law)
        p.set_state(motor_velocity_radps=p.motor_velocity_radps() + kick)
        rows = []
        for _ in range(n):
            p.step(np.full(2, c.tm_prev))
            if hold_speed:
                p.set_state(vehicle_speed_mps=speed0)
            c.step(p.motor_angle_rad()[0], p.load_angle_rad()[0], paper_ramp_nm(t_s))
            rows.append([p.torsion_angle_rad()[0], p.torsional_velocity_radps()[0]])
        runs.append(np.array(rows))
    return runs[1] - runs[0]


@pytest.mark.parametrize('t_s', (0.5, 9.0))
def test_linearisation_predicts_the_nonlinear_loop(t_s):
    """A 1 mrad/s kick of the motor speed: the torsion angle and torsional velocity of the real
    closed loop (plant and law, held reference) over 300 ms against J^k applied to the kick.

    With the vehicle speed held (as the analysis holds it) they agree to 1e-3; with it free
    (the kick's momentum partly goes into the car) within 5 %, and the free loop decays at
    least as fast: holding the speed does not make the analysis optimistic."""
    _, jac, plant, law = loop_analysis(t_s, PAPER)
    g = plant.params.wheels[0].gear_ratio
    x = np.zeros(jac.shape[0])
    x[1] = 1e-3
    predicted = []
    for _ in range(300):
        x = jac @ x
        predicted.append([x[0], x[1] - g * x[2]])
    predicted = np.array(predicted)
    scale = np.max(np.abs(predicted), axis=0)
    held = _kick_response(plant, law, t_s, hold_speed=True)
    assert np.max(np.abs(held - predicted) / scale) < 1e-3
    free = _kick_response(plant, law, t_s, hold_speed=False)
    assert np.max(np.abs(free - predicted) / scale) < 0.05

    def late_over_peak(r):
        return np.max(np.abs(r[-100:, 0])) / np.max(np.abs(r[:, 0]))
    assert late_over_peak(predicted) < 0.3              # it decays
    assert late_over_peak(free) <= 1.05 * late_over_peak(predicted)


def closed_loop_first_limited_s(naive: bool, duration_s: float = 0.5) -> float | None:
    """Paper scenario with 20-bit encoders and the default limits; the time of the first
    limited command, None if the limits never act."""
    plant = Plant(PlantParams.table3())
    laws = [JointTorqueController(PAPER, differentiate_feedback=naive) for _ in range(2)]
    for k in range(int(round(duration_s / T))):
        thm, thl = plant.encoder_angles_rad()
        outs = [law.step(thm[i], thl[i], paper_ramp_nm(k * T)) for i, law in enumerate(laws)]
        if any(o.limited for o in outs):
            return k * T
        plant.step([o.motor_torque_command_nm for o in outs])
    return None


def test_naive_reading_hits_the_limit_within_50_ms():
    first = closed_loop_first_limited_s(naive=True)
    assert first is not None and first < 0.050


def test_implemented_reading_stays_off_the_limits():
    """Over the whole 10 s paper scenario, the limits never act on the implemented reading."""
    assert closed_loop_first_limited_s(naive=False, duration_s=10.0) is None


def test_run_to_then_jacobian_with_default_limits():
    # run_to must leave the law in phase with the plant: with the default limits an
    # out-of-phase first evaluation saturates the command and the radius reads exactly 1.
    plant = Plant(PlantParams.table3())
    law = JointTorqueController(PAPER)
    run_to(plant, law, paper_ramp_nm, 3.0)
    jac, _ = closed_loop_jacobian(plant, law, paper_ramp_nm(3.0))
    assert analyse(jac, T).spectral_radius < 0.995

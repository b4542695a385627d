"""rgiwm_control.law on signals whose answer is known: the Tustin filters against scipy's
bilinear transform of the continuous blocks, the reaction-force observer on an exactly
integrated motor inertia, refusal of non-finite input, limits, anti-windup, start-up."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import bilinear, lfilter

from rgiwm_control.design import ControllerParams, design
from rgiwm_control.law import (ControlInputError, ConventionalController, JointTorqueController,
                               make_controller, zeta_p)

T = 1e-3
P = ControllerParams()
G = design(P)


def _tustin_lpf(w):
    return bilinear([w], [1.0, w], fs=1.0 / T)


def _tustin_dlpf(w):
    return bilinear([w, 0.0], [1.0, w], fs=1.0 / T)


def _run(ctrl, thm, thl, ref):
    return [ctrl.step(float(a), float(b), float(r)) for a, b, r in zip(thm, thl, ref)]


def _same(a, b) -> bool:
    """Two ControlOutputs equal field by field, NaN equal to NaN (a method's absent fields)."""
    return np.array_equal(np.array(dataclasses.astuple(a), dtype=float),
                          np.array(dataclasses.astuple(b), dtype=float), equal_nan=True)


def _col(outs, name):
    return np.array([getattr(o, name) for o in outs])


# -- discrete filters ---------------------------------------------------------------------------

def test_reference_filter_is_tustin_q_tsob_with_dc_gain_one():
    n = 600
    t = np.arange(n) * T
    ref = 20.0 * (t >= 0.05) + 5.0 * np.sin(2 * np.pi * 13.0 * t)
    ctrl = JointTorqueController(P)
    outs = _run(ctrl, np.zeros(n), np.zeros(n), ref)
    got = _col(outs, 'joint_torque_reference_filtered_nm')
    b, a = _tustin_lpf(2 * np.pi * P.joint_torque_reference_filter_hz)
    assert np.allclose(got, lfilter(b, a, ref), rtol=0, atol=1e-10)
    # DC gain 1: a constant reference comes through unchanged once the filter has settled
    ctrl = JointTorqueController(P)
    got = _col(_run(ctrl, np.zeros(300), np.zeros(300), np.full(300, 37.5)),
               'joint_torque_reference_filtered_nm')
    assert got[-1] == pytest.approx(37.5, rel=1e-12)
    assert got[0] < 37.5 * 0.2   # and it is a low-pass: the first sample is far from it


@pytest.mark.parametrize('method', ['proposed', 'conventional'])
def test_pseudo_derivative_of_a_ramp_is_its_slope(method):
    n = 400
    t = np.arange(n) * T
    thm = 12.0 + 3.7 * t                    # rad, 3.7 rad/s
    thl = -4.0 - 0.9 * t + 0.2 * np.sin(2 * np.pi * 7.0 * t)
    ctrl = make_controller(dataclasses.replace(P, method=method))
    outs = _run(ctrl, thm, thl, np.zeros(n))
    wm = _col(outs, 'motor_velocity_estimate_radps')
    wl = _col(outs, 'load_velocity_estimate_radps')
    assert wm[-1] == pytest.approx(3.7, rel=1e-9)
    b, a = _tustin_dlpf(2 * np.pi * P.velocity_filter_cutoff_hz)
    # the first sample starts the filter at rest: the same as filtering the angle minus its
    # first value from zero initial conditions
    assert np.allclose(wm, lfilter(b, a, thm - thm[0]), rtol=0, atol=1e-9)
    assert np.allclose(wl, lfilter(b, a, thl - thl[0]), rtol=0, atol=1e-9)


def test_feedforward_is_s_q_tsff_of_the_inverse_deadzone():
    """(11): dw*_ff = s Q_TsFF zeta_p(Ts*/Kn); for a ramp beyond x1 Kn it is slope / Kn."""
    n = 800
    t = np.arange(n) * T
    ref = 6.4 * t + 0.5 * np.sin(2 * np.pi * 3.0 * t)   # the paper's 6.4 N m/s ramp, wobbling
    ctrl = JointTorqueController(P)
    outs = _run(ctrl, np.zeros(n), np.zeros(n), ref)
    got = _col(outs, 'torsional_velocity_feedforward_radps')
    x = np.array([zeta_p(r / P.nominal_joint_stiffness_nm_per_rad, P.sigmoid_gain_rad,
                         P.sigmoid_similarity_per_rad, G.x1_rad, G.zeta_x1_rad) for r in ref])
    b, a = _tustin_dlpf(2 * np.pi * P.joint_torque_feedforward_filter_hz)
    assert np.allclose(got, lfilter(b, a, x - x[0]), rtol=0, atol=1e-12)
    # a clean ramp well beyond x1: the feedforward settles on slope / Kn
    ctrl = JointTorqueController(P)
    ramp = 10.0 + 6.4 * t
    got = _col(_run(ctrl, np.zeros(n), np.zeros(n), ramp), 'torsional_velocity_feedforward_radps')
    assert got[-1] == pytest.approx(6.4 / P.nominal_joint_stiffness_nm_per_rad, rel=1e-9)


def test_reaction_force_observer_recovers_a_load_torque():
    """A motor inertia Jm = Jmn, integrated exactly under a held motor torque Tm and a load
    torque TL, read by the law: T^s = Q_RFOB(Tm - Jmn s w^_m) must settle on TL. The torque
    held over the last period is fed to the observer (one-sample delay), as in the real loop."""
    n = 1200
    k = np.arange(n)
    tm = np.where(k < 400, 30.0, np.where(k < 800, -12.0, 55.0))        # N m
    tl = np.where(k < 200, 0.0, np.where(k < 600, 18.0, np.where(k < 1000, -7.5, 40.0)))
    jm = P.nominal_motor_inertia_kgm2
    th, w = 1.0, 0.0
    ctrl = JointTorqueController(P)
    est = np.empty(n)
    for i in range(n):
        if i > 0:
            sv = ctrl.state_vector()
            sv[ctrl.STATE.index('tm_prev')] = tm[i - 1]
            ctrl.set_state_vector(sv)
        est[i] = ctrl.step(th, 0.0, 0.0).joint_torque_estimate_nm
        acc = (tm[i] - tl[i]) / jm                      # exact for held torques
        th += w * T + 0.5 * acc * T * T
        w += acc * T
    # settled values, 150 ms after each change of Tm or TL (the slowest block is 3.2 ms)
    for lo, hi, value in ((150, 200, 0.0), (350, 400, 18.0), (550, 600, 18.0), (750, 800, -7.5),
                          (950, 1000, -7.5), (1150, 1200, 40.0)):
        assert np.allclose(est[lo + 1:hi + 1], value, atol=1e-6), (lo, hi)
    # and it needs the observer's time: right after the load step it is still on the way
    assert abs(est[201] - 18.0) > 5.0


# -- non-finite input -------------------------------------------------------------------------

@pytest.mark.parametrize('method', ['proposed', 'conventional'])
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize('position', [0, 1, 2])
def test_non_finite_input_raises_and_leaves_state_untouched(method, bad, position):
    p = dataclasses.replace(P, method=method)
    ctrl, twin = make_controller(p), make_controller(p)
    rng = np.random.default_rng(7)
    for k in range(50):
        args = (0.01 * k + 1e-4 * rng.standard_normal(), 0.002 * k, 0.5 * k)
        ctrl.step(*args)
        twin.step(*args)
    before = ctrl.state_vector()
    args = [0.51, 0.102, 25.0]
    args[position] = bad
    with pytest.raises(ControlInputError):
        ctrl.step(*args)
    assert ctrl.state_vector() == before
    # and the next good sample gives exactly what the law gives without the bad one
    assert _same(ctrl.step(0.51, 0.102, 25.0), twin.step(0.51, 0.102, 25.0))


@pytest.mark.parametrize('method', ['proposed', 'conventional'])
def test_non_finite_first_sample_does_not_start_the_law(method):
    p = dataclasses.replace(P, method=method)
    ctrl = make_controller(p)
    with pytest.raises(ControlInputError):
        ctrl.step(math.nan, 3.0, 0.0)
    out = ctrl.step(50.0, 3.0, 0.0)
    assert out.motor_velocity_estimate_radps == 0.0
    assert out.load_velocity_estimate_radps == 0.0


# -- limits -----------------------------------------------------------------------------------

LIMITED = dataclasses.replace(P, motor_torque_limit_nm=50.0,
                              motor_torque_rate_limit_nm_per_s=8000.0)


def _check_limits(outs, p):
    tm = np.array([0.0] + [o.motor_torque_command_nm for o in outs])
    raw = np.array([o.motor_torque_unlimited_nm for o in outs])
    dmax = p.motor_torque_rate_limit_nm_per_s * p.control_period_s
    assert np.all(np.abs(tm) <= p.motor_torque_limit_nm)
    assert np.all(np.abs(np.diff(tm)) <= dmax * (1 + 1e-12))
    lim = np.array([o.limited for o in outs])
    assert np.array_equal(lim, tm[1:] != raw)
    return tm[1:], raw, lim


@pytest.mark.parametrize('method', ['proposed', 'conventional'])
def test_torque_and_rate_limits_hold(method):
    p = dataclasses.replace(LIMITED, method=method)
    ctrl = make_controller(p)
    n = 600
    rng = np.random.default_rng(3)
    k = np.arange(n)
    ref = np.where(k < 200, 400.0, np.where(k < 400, -400.0, 20.0 * np.sign(np.sin(k / 5.0))))
    # angles jittering by a few encoder counts make the proposed law's command jump about
    thm = 1e-4 * rng.integers(-30, 30, n)
    thl = 1e-4 * rng.integers(-5, 5, n)
    tm, raw, lim = _check_limits(_run(ctrl, thm, thl, ref), p)
    # both limits were really reached (the test could have failed)
    assert tm.max() == pytest.approx(p.motor_torque_limit_nm)
    assert tm.min() == pytest.approx(-p.motor_torque_limit_nm)
    assert np.max(np.abs(np.diff(tm))) == pytest.approx(8.0)
    assert np.max(np.abs(raw)) > 2 * p.motor_torque_limit_nm
    assert lim.any() and not lim.all()


def test_conventional_passes_the_reference_through():
    ctrl = ConventionalController(P)
    t = np.arange(3000) * T
    ref = np.minimum(7.0 * t, 70.0) - 3.0 * np.sin(2 * np.pi * 2.0 * t)
    outs = _run(ctrl, 0.3 * t, 0.07 * t, ref)
    assert np.array_equal(_col(outs, 'motor_torque_command_nm'), ref)
    assert not any(o.limited for o in outs)
    assert np.all(np.isnan(_col(outs, 'joint_torque_estimate_nm')))
    assert np.array_equal(_col(outs, 'reference_nm'), ref)


def test_conventional_rate_limit_ramps_a_step():
    p = dataclasses.replace(P, method='conventional', motor_torque_rate_limit_nm_per_s=5000.0)
    ctrl = make_controller(p)
    tm = _col(_run(ctrl, np.zeros(30), np.zeros(30), np.full(30, 70.0)), 'motor_torque_command_nm')
    assert np.allclose(tm[:14], 5.0 * np.arange(1, 15))
    assert np.all(tm[14:] == 70.0)


def test_anti_windup_holds_the_integral():
    """Locked rotor (angles fixed): the estimate is the commanded torque; a reference above the
    torque limit leaves a positive error for ever. Once the limit acts, the integral stands."""
    p = dataclasses.replace(P, motor_torque_limit_nm=30.0)
    ctrl = JointTorqueController(p)
    i_int = ctrl.STATE.index('integral')
    integ, lim, err = [], [], []
    for k in range(400):
        out = ctrl.step(0.0, 0.0, 80.0 if k < 300 else 0.0)
        integ.append(ctrl.state_vector()[i_int])
        lim.append(out.limited)
        err.append(out.joint_torque_reference_filtered_nm - out.joint_torque_estimate_nm)
    integ, lim, err = np.array(integ), np.array(lim), np.array(err)
    held = lim[:300] & (err[:300] > 0)
    assert held.sum() > 200                       # the limit acted for most of the push
    first = int(np.argmax(held))
    assert np.all(np.diff(integ[first:300])[held[first + 1:300]] == 0.0)
    assert integ[first] > 0.0 and np.all(np.diff(integ[:first]) > 0.0)   # it wound before
    # and without the limit the same error keeps winding it: the hold is the anti-windup's doing
    free = JointTorqueController(dataclasses.replace(P, motor_torque_limit_nm=1e6))
    i_free = []
    for _ in range(20):
        free.step(0.0, 0.0, 80.0)
        i_free.append(free.state_vector()[i_int])
    assert np.all(np.diff(i_free) != 0.0)
    # when the reference drops, the error changes sign and the integral moves again
    assert integ[-1] < integ[299]


# -- start-up ---------------------------------------------------------------------------------

@pytest.mark.parametrize('method', ['proposed', 'conventional'])
def test_first_sample_gives_zero_velocity(method):
    ctrl = make_controller(dataclasses.replace(P, method=method))
    out = ctrl.step(1234.5, -321.0, 0.0)
    assert out.motor_velocity_estimate_radps == 0.0
    assert out.load_velocity_estimate_radps == 0.0
    assert out.motor_torque_command_nm == 0.0
    if method == 'proposed':
        assert out.torsional_velocity_feedforward_radps == 0.0


@pytest.mark.parametrize('method', ['proposed', 'conventional'])
def test_law_does_not_depend_on_where_the_encoders_start(method):
    """Absolute angle offsets (a multi-turn encoder's count at power-up) change nothing: the
    first sample initialises the pseudo-derivatives, so there is no start-up spike."""
    p = dataclasses.replace(P, method=method)
    n = 300
    t = np.arange(n) * T
    thm = 0.05 * t ** 2 + 1e-3 * np.sin(2 * np.pi * 9 * t)
    thl = 0.01 * t ** 2
    ref = np.minimum(6.4 * t, 64.0) + 2.0
    a = _run(make_controller(p), thm, thl, ref)
    b = _run(make_controller(p), thm + 200.0 * np.pi, thl - 57.0, ref)
    for name in ('motor_torque_command_nm', 'motor_velocity_estimate_radps',
                 'load_velocity_estimate_radps'):
        assert np.allclose(_col(a, name), _col(b, name), rtol=0, atol=1e-6), name
    assert np.max(np.abs(_col(a, 'motor_torque_command_nm'))) < 20.0


def test_reset_forgets_everything():
    ctrl = JointTorqueController(P)
    first = [ctrl.step(0.001 * k, 0.0002 * k, 3.0) for k in range(40)]
    ctrl.reset()
    assert all(v == 0.0 for v in ctrl.state_vector())
    again = [ctrl.step(0.001 * k, 0.0002 * k, 3.0) for k in range(40)]
    assert all(_same(a, b) for a, b in zip(first, again))


def test_make_controller_picks_the_method():
    assert type(make_controller(P)) is JointTorqueController
    assert type(make_controller(dataclasses.replace(P, method='conventional'))) \
        is ConventionalController


def test_kernel_layouts_are_declared_once_and_agree():
    """Sizes come from the layouts; the outputs are ControlOutput's fields in order."""
    from rgiwm_control import law
    from rgiwm_control.law import COEF_LAYOUT, OUT_LAYOUT, STATE_LAYOUT, ControlOutput
    assert law.N_COEF == COEF_LAYOUT.size == len(law.coefficients(ControllerParams()))
    assert law.N_STATE == STATE_LAYOUT.size
    assert law.STATE_NAMES == STATE_LAYOUT.names[:-2]     # all but the two start flags
    assert OUT_LAYOUT.names == tuple(f.name for f in dataclasses.fields(ControlOutput))
    assert law.O_TS_HAT == OUT_LAYOUT['joint_torque_estimate_nm']
    assert law.X_INT == STATE_LAYOUT['integral']


def test_step_returns_the_kernel_outputs_by_name():
    ctrl = make_controller(ControllerParams(method='proposed'))
    out = ctrl.step(0.001, 0.0002, 5.0)
    assert isinstance(out.limited, bool)
    assert out.reference_nm == 5.0
    assert out.motor_torque_command_nm == ctrl.tm_prev

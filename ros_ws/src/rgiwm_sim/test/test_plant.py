"""The physics core (rgiwm_sim.plant) against analytic results (issue 3; docs/model.md).

Sample convention in these tests: sample i is the state after i + 1 control periods, at
t = (i + 1) T, the motor torque of sample i having been held over [i T, (i + 1) T).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

from rgiwm_common.plant_params import PlantParams, WheelParams
from rgiwm_sim.plant import Plant, deadzone, encoder_quantise, magic_formula, slip_ratio

T_S = 1e-3  # default control period [s]

# Table III of the paper and the values of its section IV-B, written out here on purpose: the
# analytic expectations below are computed from these, not from the code under test.
JM = 0.3          # kg m^2
JL = 1.13         # kg m^2
K = 600.0         # N m/rad
L = 0.0366        # rad
G = 4.1739        # 1
R = 0.3           # m
N_FORCE = 6370.0  # N
M_HALF = 650.0    # kg
B, C, D, E = 11.43, 1.314, 1.0, -0.225
EPS = 1e-5        # m/s


def record(plant: Plant, torque_nm: np.ndarray) -> dict[str, np.ndarray]:
    """Step ``plant`` through ``torque_nm`` (n_steps, n_wheels) [N m]; every signal per sample."""
    names = ('motor_angle_rad', 'motor_velocity_radps', 'load_angle_rad', 'load_velocity_radps',
             'joint_torque_nm', 'slip', 'friction_coefficient', 'driving_force_n',
             'torsion_angle_rad', 'torsional_velocity_radps')
    n, n_wheels = torque_nm.shape
    out = {name: np.empty((n, n_wheels)) for name in names}
    out['vehicle_speed_mps'] = np.empty(n)
    for k in range(n):
        plant.step(torque_nm[k])
        for name in names:
            out[name][k] = getattr(plant, name)()
        out['vehicle_speed_mps'][k] = plant.vehicle_speed_mps()
    return out


def conventional_ramp(duration_s: float, n_wheels: int = 2) -> np.ndarray:
    """The paper's conventional motor-torque reference, 7 t N m (70 N m at 10 s), sampled at the
    start of each control period: shape (n_steps, n_wheels)."""
    n = int(round(duration_s / T_S))
    tm = np.minimum(7.0 * np.arange(n) * T_S, 70.0)
    return np.repeat(tm[:, None], n_wheels, axis=1)


def sample_times_s(n: int) -> np.ndarray:
    return np.arange(1, n + 1) * T_S


def no_tyre(**changes) -> PlantParams:
    wheel = WheelParams(tire_enabled=False, **changes)
    return PlantParams(wheels=(wheel, wheel))


# --------------------------------------------------------------------------------------------
# parameters and elementary functions


def test_table3_defaults_are_the_papers_values():
    params = PlantParams.table3()
    assert params.wheel_names == ('rear_left', 'rear_right')
    assert params.slip_epsilon_mps == EPS
    assert params.encoder_resolution_bits == 20
    assert params.control_period_s == T_S
    assert params.vehicle_mass_kg == 2 * M_HALF
    for wheel in params.wheels:
        assert (wheel.motor_inertia_kgm2, wheel.load_inertia_kgm2,
                wheel.joint_stiffness_nm_per_rad, wheel.backlash_width_rad, wheel.gear_ratio,
                wheel.tire_radius_m, wheel.normal_force_n, wheel.vehicle_mass_share_kg) == \
            (JM, JL, K, L, G, R, N_FORCE, M_HALF)
        assert (wheel.magic_b, wheel.magic_c, wheel.magic_d, wheel.magic_e) == (B, C, D, E)
        assert wheel.contact_damping_nms_per_rad == 0.0  # eq. (3) has no damping
        assert wheel.tire_enabled
        assert wheel.initial_gap_position == -1.0  # sec. IV-B: torsion angle -L/2


def test_deadzone_is_eq6():
    half = L / 2
    assert deadzone(0.0, half) == 0.0
    assert deadzone(half, half) == 0.0 and deadzone(-half, half) == 0.0  # borders: in the gap
    assert deadzone(half + 0.01, half) == pytest.approx(0.01, abs=1e-15)
    assert deadzone(-half - 0.02, half) == pytest.approx(-0.02, abs=1e-15)
    assert deadzone(0.5, 0.0) == 0.5  # no backlash: the identity


def test_magic_formula_values_and_peak():
    assert round(magic_formula(0.1, B, C, D, E), 4) == 0.9151
    assert magic_formula(0.0, B, C, D, E) == 0.0
    assert magic_formula(-0.1, B, C, D, E) == -magic_formula(0.1, B, C, D, E)  # odd
    # The peak is where C atan(phi) = pi/2, phi = B (1-E) lambda + E atan(B lambda): mu = D.
    phi_peak = math.tan(math.pi / (2 * C))
    slip_peak = brentq(lambda s: B * (1 - E) * s + E * math.atan(B * s) - phi_peak, 0.0, 1.0)
    found = minimize_scalar(lambda s: -magic_formula(s, B, C, D, E), bounds=(0.01, 1.0),
                            method='bounded', options={'xatol': 1e-10})
    assert -found.fun == pytest.approx(1.0, abs=1e-12)
    assert found.x == pytest.approx(slip_peak, abs=1e-6)
    assert abs(slip_peak - 0.20) < 0.005
    # Initial slope B C D (used in docs/model.md for the stiffness estimate).
    h = 1e-7
    assert (magic_formula(h, B, C, D, E) / h) == pytest.approx(B * C * D, rel=1e-6)


def test_slip_ratio_is_eq8_with_abs_for_reversing():
    assert slip_ratio(0.0, 0.0, EPS) == 0.0
    assert slip_ratio(1.1, 1.0, EPS) == pytest.approx(0.1 / 1.1)     # driving
    assert slip_ratio(0.9, 1.0, EPS) == pytest.approx(-0.1)          # braking
    assert slip_ratio(1e-6, 0.0, EPS) == pytest.approx(0.1)          # epsilon at standstill
    assert slip_ratio(-1.1, -1.0, EPS) == pytest.approx(-0.1 / 1.1)  # reversing, driving back
    assert slip_ratio(-0.9, -1.0, EPS) == pytest.approx(0.1)         # reversing, braking


# --------------------------------------------------------------------------------------------
# free flight across the gap


def test_free_flight_contact_time_and_load_at_rest():
    params = PlantParams.table3()
    torque = conventional_ramp(0.3)
    out = record(Plant(params), torque)
    t = sample_times_s(len(torque))
    thm = out['motor_angle_rad'][:, 0]
    in_gap = out['torsion_angle_rad'][:, 0] <= L / 2
    first = int(np.argmin(in_gap))  # first sample in contact
    assert not in_gap[first] and in_gap[:first].all()

    # While in the gap Ts = 0: the load (tyre on, car at rest) does not move at all.
    assert np.all(out['joint_torque_nm'][:first] == 0.0)
    for name in ('load_angle_rad', 'load_velocity_radps', 'driving_force_n', 'slip'):
        assert np.all(out[name][:first] == 0.0), name
    assert np.all(out['vehicle_speed_mps'][:first] == 0.0)

    # The motor is a free inertia under a zero-order-held torque: exact discrete solution.
    thm_exact, t_zoh = held_ramp_free_flight(torque[:, 0], L)
    assert np.max(np.abs(thm[:first] - thm_exact[:first])) < 1e-12

    # Continuous ramp: theta_m = -L/2 + 7 t^3 / (6 Jm) reaches L/2 at (6 Jm L / 7)^(1/3).
    t_contact = (6 * JM * L / 7) ** (1 / 3)
    assert round(t_contact, 4) == 0.2111
    assert abs(t[first] - t_contact) <= T_S
    # The held ramp lags the continuous one by about T/2, and contact shows at the first sample
    # after the crossing.
    assert t_contact < t_zoh < t_contact + T_S
    assert first == math.ceil(t_zoh / T_S) - 1


def held_ramp_free_flight(torque_nm: np.ndarray, width_rad: float) -> tuple[np.ndarray, float]:
    """The motor angle of a free motor inertia under the held torques, from -L/2 at rest, at the
    samples, and the exact time [s] at which it reaches +L/2."""
    thm = np.empty(len(torque_nm))
    th, w = -width_rad / 2, 0.0
    t_cross = math.nan
    for k, tm in enumerate(torque_nm):
        a = tm / JM
        if math.isnan(t_cross) and a > 0 and th + w * T_S + 0.5 * a * T_S ** 2 > width_rad / 2:
            tau = (-w + math.sqrt(w * w + 2 * a * (width_rad / 2 - th))) / a
            t_cross = k * T_S + tau
        th, w = th + w * T_S + 0.5 * a * T_S ** 2, w + a * T_S
        thm[k] = th
    return thm, t_cross


# --------------------------------------------------------------------------------------------
# two-inertia resonance, energy, contact damping (tyre removed)


def _upward_crossing_frequency_hz(t: np.ndarray, x: np.ndarray) -> float:
    """Frequency [Hz] from the upward crossings of x through its median, linearly interpolated."""
    level = float(np.median(x))
    y = x - level
    k = np.flatnonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))
    tc = t[k] - y[k] * (t[k + 1] - t[k]) / (y[k + 1] - y[k])
    assert len(tc) > 20
    return (len(tc) - 1) / (tc[-1] - tc[0])


@pytest.mark.parametrize('case', ['preloaded_with_backlash', 'zero_backlash'])
def test_two_inertia_resonance_frequency(case):
    f_expected = math.sqrt(K * (1 / JM + G ** 2 / JL)) / (2 * math.pi)
    assert round(f_expected, 2) == 16.88
    if case == 'preloaded_with_backlash':
        # A constant torque accelerates both inertias; in contact the joint torque settles about
        # Ts* = Tm / (1 + g^2 Jm / Jl). Starting 1 N m above Ts*, at rest, Ts = Ts* + cos(w t)
        # never leaves [Ts* - 1, Ts* + 1] > 0: the teeth stay in contact.
        params = no_tyre()
        tm = 20.0
        ts_mean = tm / (1 + G ** 2 * JM / JL)
        start = L / 2 + (ts_mean + 1.0) / K
    else:
        params = no_tyre(backlash_width_rad=0.0)
        tm = 0.0
        ts_mean = 0.0
        start = 1.0 / K
    plant = Plant(params)
    plant.set_state(motor_angle_rad=start, load_angle_rad=0.0)
    out = record(plant, np.full((3000, 2), tm))
    ts = out['joint_torque_nm'][:, 0]
    assert ts.min() == pytest.approx(ts_mean - 1.0, abs=2e-3)
    assert ts.max() == pytest.approx(ts_mean + 1.0, abs=2e-3)
    if case == 'preloaded_with_backlash':
        assert ts.min() > 0.0
    f = _upward_crossing_frequency_hz(sample_times_s(len(ts)), ts)
    # Velocity Verlet's frequency error is (w h)^2 / 24 = 5e-6 at h = 0.1 ms; the crossing
    # interpolation adds less than that over 50 periods.
    assert f == pytest.approx(f_expected, rel=5e-5)
    assert abs(f - 16.88) < 0.005


@pytest.mark.parametrize('backlash_width_rad', [L, 0.0])
def test_energy_conserved_without_tyre(backlash_width_rad):
    plant = Plant(no_tyre(backlash_width_rad=backlash_width_rad, initial_gap_position=1.0))
    plant.set_state(motor_angle_rad=backlash_width_rad / 2 + 0.02)  # initial twist: Ts = 12 N m
    e0 = float(plant.energy_j())
    assert e0 == pytest.approx(2 * 0.5 * K * 0.02 ** 2, rel=1e-12)
    n = 10_000
    energy = np.empty(n)
    momentum = np.empty(n)  # g Jm wm + Jl wl: no external torque, conserved
    flank = np.empty(n, dtype=int)
    for k in range(n):
        plant.step([0.0, 0.0])
        energy[k] = plant.energy_j()
        momentum[k] = G * JM * plant.motor_velocity_radps()[0] + JL * plant.load_velocity_radps()[0]
        dth = plant.torsion_angle_rad()[0]
        half = backlash_width_rad / 2
        flank[k] = 1 if dth > half else (-1 if dth < -half else 0)
    assert np.all(np.isfinite(energy))
    assert np.max(np.abs(energy - e0)) / e0 < 1e-3
    assert np.max(np.abs(momentum)) < 1e-12
    if backlash_width_rad > 0:
        # The test covers impacts: the teeth cross the gap and hit both flanks many times.
        changes = np.count_nonzero((flank[1:] != flank[:-1]) & (flank[1:] != 0))
        assert changes > 50 and (flank == 1).any() and (flank == -1).any()


def test_contact_damping_dissipates_and_never_pulls():
    plant = Plant(no_tyre(contact_damping_nms_per_rad=0.5, initial_gap_position=1.0))
    plant.set_state(motor_angle_rad=L / 2 + 0.02)
    e0 = float(plant.energy_j())
    out = record(plant, np.zeros((5000, 2)))
    dth = out['torsion_angle_rad'][:, 0]
    ts = out['joint_torque_nm'][:, 0]
    bl = np.where(dth > L / 2, dth - L / 2, np.where(dth < -L / 2, dth + L / 2, 0.0))
    assert np.all(ts[bl == 0.0] == 0.0)      # no torque in the gap
    assert np.all(ts * bl >= 0.0)             # the contact only pushes
    assert np.any((ts == 0.0) & (bl != 0.0))  # ... which the limit enforces at separation
    assert float(plant.energy_j()) < 0.5 * e0


# --------------------------------------------------------------------------------------------
# standstill and steady acceleration (tyre on)


def test_standstill_zero_torque_stays_exactly_at_rest():
    plant = Plant(PlantParams.table3())
    names = ('motor_angle_rad', 'motor_velocity_radps', 'load_angle_rad', 'load_velocity_radps',
             'joint_torque_nm', 'slip', 'driving_force_n')
    before = {name: getattr(plant, name)() for name in names}
    assert np.array_equal(before['motor_angle_rad'], [-L / 2, -L / 2])
    plant.run(np.zeros((10_000, 2)))
    assert plant.time_s == pytest.approx(10.0)
    for name in names:
        value = getattr(plant, name)()
        assert np.all(np.isfinite(value)), name
        assert np.array_equal(value, before[name]), name
    assert plant.vehicle_speed_mps() == 0.0 and plant.vehicle_distance_m() == 0.0


def test_constant_torque_gives_rigid_body_acceleration_with_small_slip():
    # Start in contact on the driving flank so that only the drivetrain mode is excited (the tyre
    # damps it out within about a second).
    wheel = WheelParams(initial_gap_position=1.0)
    plant = Plant(PlantParams(wheels=(wheel, wheel)))
    tm = 50.0
    n = 10_000
    out = record(plant, np.full((n, 2), tm))
    t = sample_times_s(n)
    v = out['vehicle_speed_mps']
    slip = out['slip'][:, 0]

    # Momentum of one wheel's drivetrain plus its half car: d/dt (g Jm wm + Jl wl + M r V) = g Tm
    # exactly (every internal force cancels; the integrator conserves this to round-off).
    momentum = G * JM * out['motor_velocity_radps'][:, 0] + JL * out['load_velocity_radps'][:, 0] \
        + M_HALF * R * v
    assert np.max(np.abs(momentum - G * tm * t)) < 1e-9 * G * tm * t[-1]

    late = t >= 6.0  # the drivetrain transient has died out (a slow slip mode decays by 8 s)
    steady = t >= 8.0
    accel = np.polyfit(t[late], v[late], 1)[0]
    # Rigid drivetrain (wm = g wl), no slip (V = r wl): from eqs. (1), (2), (7)
    #   g Tm = (g^2 Jm + Jl) wl' + r M V'  ->  a = g Tm / (r (M + (Jl + g^2 Jm) / r^2)).
    a_rigid = G * tm / (R * (M_HALF + (JL + G ** 2 * JM) / R ** 2))
    # The slip lambda = 0.66 % makes the wheel turn faster than V / r by 1/(1 - lambda), which
    # costs a fraction (Jl + g^2 Jm) / (r^2 M + Jl + g^2 Jm) lambda = 6.4e-4 of a.
    assert accel == pytest.approx(a_rigid, rel=1e-3)
    assert accel < a_rigid
    lam = float(np.mean(slip[steady]))
    assert 0.0 < lam < 0.02
    assert np.ptp(slip[steady]) < 1e-5 * lam  # steady
    # With constant slip, V = r wl (1 - lambda):
    #   a = g Tm / (r (M + (Jl + g^2 Jm) / (r^2 (1 - lambda)))).
    a_slip = G * tm / (R * (M_HALF + (JL + G ** 2 * JM) / (R ** 2 * (1 - lam))))
    assert accel == pytest.approx(a_slip, rel=1e-5)
    # The tyre carries the half car: N mu(lambda) = M a.
    lam_tyre = brentq(lambda s: N_FORCE * magic_formula(s, B, C, D, E) - M_HALF * a_slip, 0, 0.2)
    assert lam == pytest.approx(lam_tyre, rel=1e-4)


# --------------------------------------------------------------------------------------------
# determinism, half car, asymmetric wheels


def _as_bytes(out: dict[str, np.ndarray]) -> dict[str, bytes]:
    return {name: value.tobytes() for name, value in out.items()}


def test_same_inputs_give_bit_identical_outputs():
    torque = conventional_ramp(1.5)
    first = record(Plant(PlantParams.table3()), torque)
    again = record(Plant(PlantParams.table3()), torque)
    assert _as_bytes(first) == _as_bytes(again)
    # A reset plant, the batched run and a batch of two cars give the same bits as stepping.
    plant = Plant(PlantParams.table3())
    plant.run(torque[:500])
    plant.reset()
    plant.run(torque)
    batch = Plant([PlantParams.table3(), PlantParams.table3()])
    batch.run(np.repeat(torque[:, None, :], 2, axis=1))
    for name in ('motor_angle_rad', 'load_velocity_radps', 'joint_torque_nm', 'slip'):
        assert getattr(plant, name)().tobytes() == first[name][-1].tobytes()
        assert getattr(batch, name)()[1].tobytes() == first[name][-1].tobytes()
    assert plant.vehicle_speed_mps() == first['vehicle_speed_mps'][-1]


def test_two_identical_wheels_are_the_half_car_bit_for_bit():
    torque = conventional_ramp(1.5)
    both = record(Plant(PlantParams.table3()), torque)
    half = record(Plant(PlantParams(wheels=(WheelParams(),), wheel_names=('rear_left',))),
                  torque[:, :1])
    for name, value in half.items():
        if name == 'vehicle_speed_mps':
            assert value.tobytes() == both[name].tobytes()
        else:
            assert value[:, 0].tobytes() == both[name][:, 0].tobytes(), name
            assert value[:, 0].tobytes() == both[name][:, 1].tobytes(), name
    # ... and the run is not trivial: the teeth collide several times in 1.5 s.
    contact = (half['torsion_angle_rad'][:, 0] > L / 2).astype(int)
    assert np.count_nonzero(np.diff(contact) == 1) >= 5


def test_asymmetric_backlash_gives_different_wheels():
    narrow = 0.02
    params = PlantParams(wheels=(WheelParams(), WheelParams(backlash_width_rad=narrow)))
    torque = conventional_ramp(1.0)
    out = record(Plant(params), torque)
    symmetric = record(Plant(PlantParams.table3()), torque)
    t = sample_times_s(len(torque))
    for w, width in enumerate((L, narrow)):
        first = int(np.argmax(out['torsion_angle_rad'][:, w] > width / 2))
        assert first > 0
        if w == 1:  # the first wheel to touch: nothing has moved the car before
            t_contact = (6 * JM * width / 7) ** (1 / 3)
            assert round(t_contact, 4) == 0.1726
            _, t_zoh = held_ramp_free_flight(torque[:, w], width)
            assert t_contact < t_zoh < t_contact + T_S
            assert first == math.ceil(t_zoh / T_S) - 1
            assert 0.0 < t[first] - t_contact < 2 * T_S
    assert not np.array_equal(out['torsion_angle_rad'][:, 0], out['torsion_angle_rad'][:, 1])
    assert not np.array_equal(out['joint_torque_nm'][:, 0], out['joint_torque_nm'][:, 1])
    # The wheels share the body: the narrow wheel's earlier push changes the other wheel too.
    assert not np.array_equal(out['load_velocity_radps'][:, 0],
                              symmetric['load_velocity_radps'][:, 0])


# --------------------------------------------------------------------------------------------
# encoders and inputs


def test_encoder_quantisation_20_bit_multiturn_truncating():
    q = 2 * math.pi / 2 ** 20
    assert q == pytest.approx(5.992e-6, rel=1e-4)
    rng = np.random.default_rng(3)
    angles = rng.uniform(-60.0, 60.0, 2000)  # up to about 10 turns either way
    reading = encoder_quantise(angles, 20)
    steps = reading / q
    assert np.max(np.abs(steps - np.round(steps))) < 1e-6       # whole steps of 2 pi / 2^20
    assert np.all(reading <= angles) and np.all(angles - reading < q * (1 + 1e-9))  # truncation
    # Multi-turn: five turns and a bit read five turns and the bit, not the bit alone.
    k = 5 * 2 ** 20 + 12345
    assert encoder_quantise(np.array([(k + 0.5) * q]), 20)[0] == pytest.approx(k * q, abs=1e-9 * q)
    # Truncation is towards minus infinity (the count of steps passed), also below zero.
    assert encoder_quantise(np.array([-0.5 * q]), 20)[0] == pytest.approx(-q, rel=1e-12)
    assert encoder_quantise(np.array([0.5 * q]), 20)[0] == 0.0
    assert encoder_quantise(np.array([0.5 * q]), 19)[0] == 0.0
    assert encoder_quantise(np.array([1.5 * q]), 19)[0] == 0.0  # coarser: 2 q per step


@pytest.mark.parametrize('bits', [20, 12])
def test_plant_encoders_read_the_true_angles_quantised(bits):
    plant = Plant(dataclasses.replace(PlantParams.table3(), encoder_resolution_bits=bits))
    plant.set_state(motor_angle_rad=np.array([13.0, -7.3]), load_angle_rad=np.array([3.1, -1.7]))
    plant.run(conventional_ramp(0.05))
    motor, load = plant.encoder_angles_rad()
    assert np.array_equal(motor, encoder_quantise(plant.motor_angle_rad(), bits))
    assert np.array_equal(load, encoder_quantise(plant.load_angle_rad(), bits))
    q = 2 * math.pi / 2 ** bits
    assert np.all((0.0 <= plant.motor_angle_rad() - motor) & (plant.motor_angle_rad() - motor < q))
    assert motor[0] > 2 * math.pi and motor[1] < -math.pi  # multi-turn, not wrapped


def test_non_finite_torque_is_refused_and_changes_nothing():
    plant = Plant(PlantParams.table3())
    plant.run(conventional_ramp(0.3))
    before = (plant.motor_angle_rad(), plant.load_velocity_radps(), plant.step_count)
    for bad in ([math.nan, 0.0], [0.0, math.inf]):
        with pytest.raises(ValueError):
            plant.step(bad)
    assert np.array_equal(plant.motor_angle_rad(), before[0])
    assert np.array_equal(plant.load_velocity_radps(), before[1])
    assert plant.step_count == before[2]


def test_kernel_layouts_and_packing_come_from_one_declaration():
    """Every kernel parameter is a WheelParams field or derived from one; the arrays that
    Plant.kernel_arrays() exposes have the declared sizes."""
    from rgiwm_sim.plant import BODY_LAYOUT, PARAM_LAYOUT, STATE_LAYOUT, _pack
    wheel = WheelParams(backlash_width_rad=0.05, tire_enabled=False, magic_d=0.4)
    packed = PARAM_LAYOUT.unpack(_pack(wheel))
    assert packed['half_gap_rad'] == 0.025
    assert packed['tire_enabled'] == 0.0 and packed['magic_d'] == 0.4
    a = Plant(PlantParams.table3()).kernel_arrays()
    assert a.params.shape == (1, 2, PARAM_LAYOUT.size)
    assert a.wheel.shape == (1, 2, STATE_LAYOUT.size) and a.body.shape == (1, BODY_LAYOUT.size)

"""What the real car adds to the plant (issue 12; docs/model.md "Car effects"): each effect.

Every effect is off by default (the paper's simulation, bit for bit: test_plant.py and the
closed-loop tests still hold); here each one is switched on alone and checked against what it
must do: noise statistics, eccentricity period, the inverter's step response, friction peaks,
coast-down under driving resistance, and the file reader's rules.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import yaml
from scipy.optimize import minimize_scalar

from rgiwm_common import ParameterError
from rgiwm_common.plant_params import PlantParams, WheelParams, load_plant_params
from rgiwm_sim.plant import Plant, encoder_noise_normal, magic_formula

Q_20BIT = 2.0 * math.pi / 2 ** 20          # one count [rad], written out on purpose
ARCSEC = math.pi / 180.0 / 3600.0          # [rad]
T_S = 1e-3


def car(**wheel) -> PlantParams:
    seed = wheel.pop('encoder_noise_seed', 0)
    w = WheelParams(**wheel)
    return PlantParams(wheels=(w, w), encoder_noise_seed=seed)


def readings(plant: Plant, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Encoder readings of samples 0 .. n-1 at zero torque (the plant stays exactly at rest)."""
    m, l_ = [], []
    for k in range(n):
        a, b = plant.encoder_angles_rad()
        m.append(a)
        l_.append(b)
        if k < n - 1:
            plant.step([0.0, 0.0])
    return np.array(m), np.array(l_)


# -- encoder noise ------------------------------------------------------------------------------

@pytest.mark.parametrize('sigma_counts', [1.0, 3.0])
def test_white_noise_statistics_match_sigma(sigma_counts):
    n = 4000
    plant = Plant(car(motor_encoder_noise_counts=sigma_counts,
                      load_encoder_noise_counts=sigma_counts, encoder_noise_seed=7))
    true_m, true_l = plant.motor_angle_rad(), plant.load_angle_rad()
    m, l_ = readings(plant, n)
    assert np.array_equal(plant.motor_angle_rad(), true_m)        # at rest all along
    dev_m = (m - true_m) / Q_20BIT                                # [counts], per wheel
    dev_l = (l_ - true_l) / Q_20BIT
    # Noise, then truncation to a count: variance sigma^2 + 1/12, mean -1/2 count.
    expected = math.sqrt(sigma_counts ** 2 + 1.0 / 12.0)
    for dev in (dev_m, dev_l):
        assert dev.std(axis=0) == pytest.approx([expected, expected], rel=0.05)
        assert np.abs(dev.mean(axis=0) + 0.5) .max() < 4 * expected / math.sqrt(n)
    # Independent streams: motor/load and the two wheels do not correlate.
    for a, b in ((dev_m[:, 0], dev_l[:, 0]), (dev_m[:, 0], dev_m[:, 1]),
                 (dev_m[1:, 0], dev_m[:-1, 0])):
        assert abs(np.corrcoef(a, b)[0, 1]) < 4.0 / math.sqrt(n)


def test_noise_is_a_function_of_seed_and_sample_not_of_who_reads():
    p = car(motor_encoder_noise_counts=1.0, load_encoder_noise_counts=1.0, encoder_noise_seed=3)
    a, b = Plant(p), Plant(p)
    ma, _ = readings(a, 200)                       # reads every sample
    b.run(np.zeros((199, 2)))                      # reads only the last one
    mb, _ = b.encoder_angles_rad()
    assert np.array_equal(ma[-1], mb)
    again, _ = readings(Plant(p), 200)
    assert np.array_equal(again, ma)
    other, _ = readings(Plant(dataclasses.replace(p, encoder_noise_seed=4)), 200)
    assert not np.array_equal(other, ma)
    # The generator itself: standard normal, same bits from Python and for any call order.
    z = np.array([encoder_noise_normal(5, 0, k) for k in range(20000)])
    assert abs(z.mean()) < 4 / math.sqrt(z.size) and z.std() == pytest.approx(1.0, rel=0.03)
    assert encoder_noise_normal(5, 0, 123) == z[123]
    assert encoder_noise_normal(5, 1, 123) != z[123]


def test_noise_off_reads_the_plain_count():
    plant = Plant(car(encoder_noise_seed=9))
    plant.run(np.full((300, 2), 7.0))
    m, l_ = plant.encoder_angles_rad()
    assert np.array_equal(m, np.floor(plant.motor_angle_rad() / Q_20BIT) * Q_20BIT)
    assert np.array_equal(l_, np.floor(plant.load_angle_rad() / Q_20BIT) * Q_20BIT)


def test_eccentricity_error_is_once_per_revolution_with_its_amplitude_and_phase():
    amp, phase = 15.0, 0.7
    plant = Plant(car(motor_encoder_eccentricity_arcsec=amp,
                      motor_encoder_eccentricity_phase_rad=phase,
                      load_encoder_eccentricity_arcsec=2 * amp, tire_enabled=False))
    theta = np.linspace(0.0, 4.0 * math.pi, 801)[:-1]             # two revolutions
    err_m, err_l = [], []
    for th in theta:
        plant.set_state(motor_angle_rad=th, load_angle_rad=th)
        m, l_ = plant.encoder_angles_rad()
        err_m.append(m[0] - th)
        err_l.append(l_[0] - th)
    err_m = np.array(err_m) + 0.5 * Q_20BIT                       # remove the mean truncation
    err_l = np.array(err_l) + 0.5 * Q_20BIT
    expected = amp * ARCSEC * np.sin(theta + phase)
    assert np.abs(err_m - expected).max() <= 0.5 * Q_20BIT + 1e-12
    assert np.abs(err_l - 2 * amp * ARCSEC * np.sin(theta)).max() <= 0.5 * Q_20BIT + 1e-12
    # The period is one revolution: the spectrum of two revolutions peaks at 2 cycles.
    spectrum = np.abs(np.fft.rfft(err_m))
    assert int(np.argmax(spectrum[1:])) + 1 == 2
    assert spectrum[2] / len(theta) * 2 == pytest.approx(amp * ARCSEC, rel=0.01)


# -- inverter -----------------------------------------------------------------------------------

@pytest.mark.parametrize('dead, tau_s', [(0, 0.0), (1, 0.0), (2, 0.5e-3), (0, 1.6e-4)])
def test_inverter_step_response_is_dead_time_then_first_order(dead, tau_s):
    step_nm = 10.0
    p = car(inverter_dead_time_periods=dead, inverter_lag_time_constant_s=tau_s,
            tire_enabled=False, initial_gap_position=-1.0)
    plant = Plant(p)
    tm, cmd, wm = [], [], []
    for _ in range(12):
        plant.step([step_nm, step_nm])
        tm.append(plant.motor_torque_nm()[0])
        cmd.append(plant.motor_torque_command_nm()[0])
        wm.append(plant.motor_velocity_radps()[0])
    tm = np.array(tm)
    assert cmd == [step_nm] * 12
    # Sample i is the end of period i; the command acts from period `dead` on.
    t_on = (np.arange(1, 13) - dead) * T_S                       # time since it acts [s]
    if tau_s > 0:
        expected = np.where(t_on > 0, step_nm * (1.0 - np.exp(-np.clip(t_on, 0, None) / tau_s)), 0)
    else:
        expected = np.where(t_on > 0, step_nm, 0.0)
    np.testing.assert_allclose(tm, expected, rtol=1e-12, atol=1e-12)
    # The motor (free in the gap: L/2 = 0.0183 rad is not crossed in 12 ms) integrates the
    # actual torque: wm = (1/Jm) int Tm dt.
    assert abs(plant.torsion_angle_rad()[0]) < 0.0183
    tc = np.clip(t_on, 0, None)
    impulse = step_nm * (tc - tau_s * (1.0 - np.exp(-tc / tau_s))) if tau_s > 0 else step_nm * tc
    # Exact for a held torque; with the lag the step's two kicks take the torque at its start
    # and end (trapezoid: 0.6 % off the exact impulse 1 ms after the step at tau = 0.16 ms).
    np.testing.assert_allclose(wm, impulse / 0.3, rtol=1e-2 if tau_s > 0 else 1e-12, atol=1e-12)


def test_dead_time_delays_an_arbitrary_command_sequence_exactly():
    rng = np.random.default_rng(1)
    u = rng.uniform(-20, 20, (40, 2))
    plant = Plant(car(inverter_dead_time_periods=3))
    seen = []
    for k in range(40):
        plant.step(u[k])
        seen.append(plant.motor_torque_nm())
    np.testing.assert_array_equal(np.array(seen)[3:], u[:-3])
    np.testing.assert_array_equal(np.array(seen)[:3], 0.0)


# -- road friction and driving resistance --------------------------------------------------------

@pytest.mark.parametrize('surface, peak', [('dry_asphalt', 1.0), ('wet_asphalt', 0.82),
                                           ('snow', 0.3), ('ice', 0.1)])
def test_road_surface_preset_peak_mu(surface, peak):
    w = WheelParams(road_surface=surface)
    b, c, d, e = w.tyre_coefficients()
    best = minimize_scalar(lambda s: -magic_formula(s, b, c, d, e), bounds=(0.0, 1.0),
                           method='bounded', options={'xatol': 1e-10})
    assert -best.fun == pytest.approx(peak, rel=1e-6)
    # In the plant: a torque far above what the road carries spins the wheel; the tyre force
    # stays at most the preset's peak times N.
    plant = Plant(car(road_surface=surface))
    plant.run(np.full((1500, 2), 150.0))
    assert plant.driving_force_n().max() <= peak * 6370.0 * (1 + 1e-9)
    assert plant.friction_coefficient().max() <= peak * (1 + 1e-9)


def test_road_surface_per_wheel_in_the_file(tmp_path):
    doc = yaml.safe_load(open(_config()).read())
    plant = doc['rgiwm_sim']['ros__parameters']['plant']
    plant['rear_left']['road_surface'] = 'ice'
    path = tmp_path / 'plant.yaml'
    path.write_text(yaml.safe_dump(doc))
    p = load_plant_params(path)
    assert p.wheel('rear_left').tyre_coefficients() == (4.0, 2.0, 0.1, 1.0)
    assert p.wheel('rear_right').tyre_coefficients() == (11.43, 1.314, 1.0, -0.225)
    # A preset next to magic_* in the same namespace contradicts itself: refused, named.
    plant['rear_left']['magic_d'] = 0.5
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ParameterError, match=r'plant\.rear_left\.road_surface: .*magic_d'):
        load_plant_params(path)
    del plant['rear_left']['magic_d']
    plant['rear_left']['road_surface'] = 'gravel'
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ParameterError, match=r'rear_left\.road_surface: must be one of'):
        load_plant_params(path)


def _config():
    from pathlib import Path
    return Path(__file__).resolve().parents[1] / 'config' / 'plant.yaml'


def test_effects_file_loads_and_bounds_are_named(tmp_path):
    doc = yaml.safe_load(open(_config()).read())
    wheel = doc['rgiwm_sim']['ros__parameters']['plant']['wheel']
    for key, bad in (('inverter_dead_time_periods', 9), ('inverter_lag_time_constant_s', -1e-3),
                     ('motor_encoder_noise_counts', -1.0),
                     ('load_encoder_eccentricity_arcsec', 1e5)):
        old = wheel[key]
        wheel[key] = bad
        path = tmp_path / 'p.yaml'
        path.write_text(yaml.safe_dump(doc))
        with pytest.raises(ParameterError, match=rf'plant\.wheel\.{key}'):
            load_plant_params(path)
        wheel[key] = old


def test_car_effects_file_switches_the_effects_on():
    p = load_plant_params(_config().parent / 'plant_car.yaml')
    w = p.wheel('rear_left')
    assert w.motor_encoder_noise_counts > 0 and w.inverter_dead_time_periods >= 1
    assert w.inverter_lag_time_constant_s > 0 and w.rolling_resistance_coefficient > 0
    # The mechanics are Table III's.
    t3 = WheelParams()
    for f in ('motor_inertia_kgm2', 'load_inertia_kgm2', 'joint_stiffness_nm_per_rad',
              'backlash_width_rad', 'gear_ratio', 'magic_b', 'magic_c', 'magic_d', 'magic_e'):
        assert getattr(w, f) == getattr(t3, f)


def test_coast_down_under_driving_resistance_is_analytic():
    # Tyre removed: the body alone, M_tot dV/dt = -sum_w (crr N + c V^2) (V > 0).
    crr, c_aero = 0.01, 0.2
    plant = Plant(car(rolling_resistance_coefficient=crr, aero_drag_n_per_mps2=c_aero,
                      tire_enabled=False))
    v0 = 20.0
    plant.set_state(vehicle_speed_mps=v0)
    plant.run(np.zeros((5000, 2)))
    a = crr * 6370.0
    m = 650.0
    t = 5.0
    expected = math.sqrt(a / c_aero) * math.tan(math.atan(v0 * math.sqrt(c_aero / a))
                                                 - math.sqrt(a * c_aero) * t / m)
    assert plant.vehicle_speed_mps() == pytest.approx(expected, rel=1e-6)
    assert plant.vehicle_speed_mps() < v0 - 1.0

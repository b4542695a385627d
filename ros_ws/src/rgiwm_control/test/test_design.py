"""rgiwm_control.design against the paper's design rules (sec. III, IV-B, Table III) and the
parameter file config/controller.yaml."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.optimize import brentq

from rgiwm_common import ParameterError
from rgiwm_control.design import (ControllerNodeSettings, ControllerParams, design,
                                  load_controller_node_settings, load_controller_params,
                                  sigmoid_x1)
from rgiwm_control.law import zeta, zeta_p

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'controller.yaml'

FILTER_FIELDS = ('joint_torque_reference_filter_hz', 'reaction_force_observer_cutoff_hz',
                 'velocity_filter_cutoff_hz', 'joint_torque_feedforward_filter_hz',
                 'motor_velocity_feedforward_filter_hz')


def _zeta_slope(x: float, ksig: float, a: float) -> float:
    """zeta'(x) by a central difference of the implemented sigmoid (no closed form used)."""
    h = 1e-4 / a
    return (zeta(x + h, ksig, a) - zeta(x - h, ksig, a)) / (2.0 * h)


# -- PI by pole placement --------------------------------------------------------------------

@pytest.mark.parametrize('pole_hz, kn', [(5.0, 600.0), (2.0, 600.0), (10.0, 250.0), (5.0, 2000.0)])
def test_pi_gains_place_a_double_pole(pole_hz, kn):
    """Closed loop of C_PI = Kp + Ki/s around Ts = Kn/s dw: s^2 + Kn Kp s + Kn Ki; both roots
    at -2 pi f_pi."""
    p = ControllerParams(joint_torque_pi_pole_hz=pole_hz, nominal_joint_stiffness_nm_per_rad=kn)
    g = design(p)
    w = 2.0 * math.pi * pole_hz
    # characteristic polynomial of 1 + C(s) P(s) = 0 with C P = Kn (Kp s + Ki) / s^2
    num = np.polymul([g.kp_radps_per_nm, g.ki_radps2_per_nm], [kn])
    char = np.polyadd([1.0, 0.0, 0.0], num)
    roots = np.roots(char)
    assert np.allclose(roots.real, -w, rtol=1e-6)
    assert np.allclose(roots.imag, 0.0, atol=1e-3 * w)
    assert g.pi_pole_radps == pytest.approx(w)


def test_table3_gains():
    g = design(ControllerParams())
    w = 2.0 * math.pi * 5.0
    assert g.kp_radps_per_nm == pytest.approx(2.0 * w / 600.0)
    assert g.ki_radps2_per_nm == pytest.approx(w * w / 600.0)
    assert g.cp_nm_per_radps == 10.0
    assert g.motor_velocity_loop_bandwidth_radps == pytest.approx(10.0 / 0.3)
    for name in ('w_ts_ob_radps', 'w_rfob_radps', 'w_velocity_radps', 'w_ts_ff_radps',
                 'w_wm_ff_radps'):
        assert getattr(g, name) == pytest.approx(2.0 * math.pi * 50.0), name


def test_filter_frequencies_follow_their_fields():
    pairs = dict(zip(FILTER_FIELDS, ('w_ts_ob_radps', 'w_rfob_radps', 'w_velocity_radps',
                                     'w_ts_ff_radps', 'w_wm_ff_radps')))
    for i, (name, attr) in enumerate(pairs.items()):
        f = 20.0 + 7.0 * i
        g = design(dataclasses.replace(ControllerParams(), **{name: f}))
        assert getattr(g, attr) == pytest.approx(2.0 * math.pi * f), name


# -- x1 and the approximate inverse deadzone (12), (13) ----------------------------------------

@pytest.mark.parametrize('ksig, a', [(0.025, 1e4), (0.025, 2e3), (0.0366, 1e4), (0.01, 1e5)])
def test_x1_is_where_the_sigmoid_slope_is_one(ksig, a):
    x1 = sigmoid_x1(ksig, a)
    assert x1 > 0.0
    assert _zeta_slope(x1, ksig, a) == pytest.approx(1.0, rel=1e-5)
    # independent root of zeta'(x) = 1 on x > 0 (the slope falls from Ksig a / 4 to 0)
    root = brentq(lambda x: _zeta_slope(x, ksig, a) - 1.0, 0.0, 50.0 / a, xtol=1e-14)
    assert x1 == pytest.approx(root, rel=1e-6)
    g = design(ControllerParams(sigmoid_gain_rad=ksig, sigmoid_similarity_per_rad=a))
    assert g.x1_rad == x1
    assert g.zeta_x1_rad == pytest.approx(zeta(x1, ksig, a), rel=1e-12)


def test_x1_of_table3():
    """About 0.55 mrad for Ksig = 0.025 rad, a = 1e4 /rad: ln(s1/(1-s1))/a,
    s1 = (1+sqrt(1-4/250))/2."""
    x1 = design(ControllerParams()).x1_rad
    s1 = 0.5 * (1.0 + math.sqrt(1.0 - 4.0 / 250.0))
    assert x1 == pytest.approx(math.log(s1 / (1.0 - s1)) / 1e4, rel=1e-12)
    assert 5.4e-4 < x1 < 5.6e-4


def _zp(x, p=ControllerParams()):
    g = design(p)
    return zeta_p(x, p.sigmoid_gain_rad, p.sigmoid_similarity_per_rad, g.x1_rad, g.zeta_x1_rad)


def test_zeta_p_continuous_with_slope_one_at_x1():
    p = ControllerParams()
    x1 = design(p).x1_rad
    eps = 1e-9
    for s in (1.0, -1.0):
        # continuity: the value just inside equals the value just outside
        assert _zp(s * (x1 + eps)) == pytest.approx(_zp(s * (x1 - eps)), abs=1e-8)
        # slope one on both sides of the junction
        # (inside, the slope changes by zeta''(x1) ~ -a per rad: 1.5e-5 over 1.5 h = 1.5 ns rad)
        h = 1e-9
        outside = (_zp(s * x1 + s * 2 * h) - _zp(s * x1 + s * h)) / (s * h)
        inside = (_zp(s * x1 - s * h) - _zp(s * x1 - s * 2 * h)) / (s * h)
        assert outside == pytest.approx(1.0, rel=1e-6)
        assert inside == pytest.approx(1.0, rel=1e-4)


def test_zeta_p_is_odd_and_increasing():
    x = np.linspace(-0.2, 0.2, 4001)
    y = np.array([_zp(v) for v in x])
    y_neg = np.array([_zp(-v) for v in x])
    assert np.allclose(y, -y_neg, atol=1e-15)
    assert np.all(np.diff(y) > 0.0)
    assert _zp(0.0) == 0.0


def test_zeta_p_jump_approximates_the_sigmoid_gain():
    """Outside +-x1, zeta_p(x) = x + sign(x) c: an inverse deadzone with the jump 2c; 2c tends to
    Ksig as a grows (the sigmoid becomes a step of height Ksig)."""
    errors = []
    for a in (1e3, 1e4, 1e5):
        p = ControllerParams(sigmoid_similarity_per_rad=a)
        x1 = design(p).x1_rad
        for x in (2 * x1, 0.01, 0.1):
            c = _zp(x, p) - x
            assert _zp(-x, p) + x == pytest.approx(-c, abs=1e-15)
            assert _zp(3 * x, p) - 3 * x == pytest.approx(c, abs=1e-12)  # constant offset
        jump = 2.0 * (_zp(0.1, p) - 0.1)
        assert 0.0 < jump < p.sigmoid_gain_rad
        errors.append(p.sigmoid_gain_rad - jump)
    assert errors[0] > errors[1] > errors[2]
    assert errors[1] / 0.025 < 0.06   # Table III: the jump is within 6 % of Ksig


@pytest.mark.parametrize('ksig, a', [(0.025, 160.0), (0.0004, 1e4), (0.001, 1000.0)])
def test_sigmoid_without_slope_one_is_refused(ksig, a):
    """Ksig a <= 4: the slope Ksig a s(1-s) <= Ksig a / 4 <= 1 never reaches one: no x1."""
    with pytest.raises(ParameterError, match='sigmoid_gain_rad.*sigmoid_similarity_per_rad'):
        sigmoid_x1(ksig, a)
    with pytest.raises(ParameterError, match='sigmoid_gain_rad.*sigmoid_similarity_per_rad'):
        design(ControllerParams(sigmoid_gain_rad=ksig, sigmoid_similarity_per_rad=a))


def test_sigmoid_just_above_four_is_accepted():
    x1 = sigmoid_x1(0.025, 4.001 / 0.025)
    assert x1 > 0.0 and math.isfinite(x1)


# -- Nyquist ------------------------------------------------------------------------------------

@pytest.mark.parametrize('name', FILTER_FIELDS + ('joint_torque_pi_pole_hz',))
def test_filters_at_or_above_nyquist_are_refused(name):
    base = ControllerParams()
    for f in (500.0, 800.0):
        with pytest.raises(ParameterError, match=name):
            design(dataclasses.replace(base, **{name: f}))
    design(dataclasses.replace(base, **{name: 499.0}))
    # the bound moves with the control period: at T = 10 ms, 50 Hz is the Nyquist frequency
    slow = dataclasses.replace(base, control_period_s=0.01,
                               **{f: 10.0 for f in FILTER_FIELDS + ('joint_torque_pi_pole_hz',)})
    design(dataclasses.replace(slow, **{name: 49.0}))
    with pytest.raises(ParameterError, match=name):
        design(dataclasses.replace(slow, **{name: 50.0}))


# -- parameter file -----------------------------------------------------------------------------

def test_config_file_is_table3():
    assert load_controller_params(CONFIG) == ControllerParams()


def test_config_file_lists_every_field_with_a_comment():
    doc = yaml.safe_load(CONFIG.read_text())
    section = doc['rgiwm_controller']['ros__parameters']['controller']
    assert set(section) == {f.name for f in dataclasses.fields(ControllerParams)}
    lines = CONFIG.read_text().splitlines()
    for name in section:
        line = next(s for s in lines if s.strip().startswith(name + ':'))
        assert '#' in line and len(line.split('#', 1)[1].strip()) > 10, name


def test_node_settings_of_the_file_are_the_defaults_and_bad_values_are_named(tmp_path):
    assert load_controller_node_settings(CONFIG) == ControllerNodeSettings()
    section = yaml.safe_load(CONFIG.read_text())['rgiwm_controller']['ros__parameters']['node']
    assert set(section) == {f.name for f in dataclasses.fields(ControllerNodeSettings)}
    assert load_controller_node_settings(None) == ControllerNodeSettings()   # no file
    got = load_controller_node_settings(CONFIG, overrides={'recorder_batch_steps': 1})
    assert got.recorder_batch_steps == 1
    with pytest.raises(ParameterError, match=r'^parameter recorder_batch_steps: must be <= 100'):
        load_controller_node_settings(CONFIG, overrides={'recorder_batch_steps': 101})
    bad = tmp_path / 'c.yaml'
    bad.write_text('rgiwm_controller:\n  ros__parameters:\n    node:\n'
                   '      recorder_batch_steps: 0\n')
    with pytest.raises(ParameterError,
                       match=f'^{bad}: node.recorder_batch_steps: must be >= 1, got 0$'):
        load_controller_node_settings(bad)


def test_overrides_win_over_the_file():
    p = load_controller_params(CONFIG, overrides={'method': 'conventional'})
    assert p == dataclasses.replace(ControllerParams(), method='conventional')


def _write(tmp_path, body: dict, node='rgiwm_controller') -> Path:
    path = tmp_path / 'c.yaml'
    path.write_text(yaml.safe_dump({node: {'ros__parameters': body}}))
    return path


@pytest.mark.parametrize('controller, field', [
    ({'motor_velocity_p_gain_nm_per_radps': 'ten'}, 'motor_velocity_p_gain_nm_per_radps'),
    ({'motor_velocity_p_gain_nm_per_radps': -1.0}, 'motor_velocity_p_gain_nm_per_radps'),
    ({'control_period_s': 0.0}, 'control_period_s'),
    ({'sigmoid_gain_rad': float('nan')}, 'sigmoid_gain_rad'),
    ({'method': 'pid'}, 'method'),
    ({'reaction_torque_compensation': 'yes'}, 'reaction_torque_compensation'),
    ({'joint_torque_pi_pole_hz_typo': 5.0}, 'joint_torque_pi_pole_hz_typo'),
    ({'velocity_filter_cutoff_hz': 600.0}, 'velocity_filter_cutoff_hz'),
    ({'sigmoid_similarity_per_rad': 100.0}, 'sigmoid_similarity_per_rad'),
])
def test_malformed_files_name_the_field(tmp_path, controller, field):
    path = _write(tmp_path, {'controller': controller})
    with pytest.raises(ParameterError, match=field):
        load_controller_params(path)


def test_missing_namespace_or_node_is_an_error(tmp_path):
    with pytest.raises(ParameterError, match='controller'):
        load_controller_params(_write(tmp_path, {'plant': {}}))
    with pytest.raises(ParameterError, match='rgiwm_controller'):
        load_controller_params(_write(tmp_path, {'controller': {}}, node='other_node'))
    with pytest.raises(ParameterError, match='cannot read'):
        load_controller_params(tmp_path / 'absent.yaml')


def test_partial_file_and_wildcard_section(tmp_path):
    path = tmp_path / 'w.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'controller': {
        'motor_torque_limit_nm': 120.0}}}}))
    assert load_controller_params(path) == dataclasses.replace(ControllerParams(),
                                                               motor_torque_limit_nm=120.0)

"""rgiwm_common.metrics on hand-built signals whose collisions and peaks are known by
construction."""

import math

import numpy as np
import pytest

from rgiwm_common.metrics import (VIBRATION_CUTOFF_HZ, Collision, CollisionDetector, VehicleSeries,
                                  WheelSeries, compare, compute_run_metrics,
                                  compute_wheel_metrics, contact_flank, contact_state,
                                  detect_collisions,
                                  estimate_vibration_rms, high_pass_residual, impacts, rms,
                                  transmitted_joint_torque_nm, value_at)
from rgiwm_common.plant_params import WheelParams

L = 0.0366
H = L / 2
MS = 1_000_000  # ns per ms


def test_contact_state_borders_are_gap():
    dtheta = np.array([-H, H, np.nextafter(H, 1.0), np.nextafter(-H, -1.0), 0.0, 1.0, -1.0])
    assert contact_state(dtheta, L).tolist() == [0, 0, 1, -1, 0, 1, -1]
    # per-sample widths
    assert contact_state([0.01, 0.01], [0.01, 0.03]).tolist() == [1, 0]


def test_one_contact_rule_online_and_offline():
    """contact_flank (the detector's and the ground truth's rule) is contact_state sample by
    sample, borders included, with the half gap of WheelParams."""
    half = WheelParams().half_backlash_rad
    assert half == 0.5 * WheelParams().backlash_width_rad == H
    dtheta = [-H, H, np.nextafter(H, 1.0), np.nextafter(-H, -1.0), 0.0, 1.0, -1.0,
              *np.random.default_rng(3).uniform(-2 * H, 2 * H, 200)]
    assert [contact_flank(float(x), half) for x in dtheta] == contact_state(dtheta, L).tolist()
    assert CollisionDetector(L).half_backlash_rad == half


def test_contact_state_rejects_bad_input():
    with pytest.raises(ValueError, match='torsion_angle_rad'):
        contact_state([0.0, math.nan], L)
    with pytest.raises(ValueError, match='backlash_width_rad'):
        contact_state([0.0], -1.0)


def test_detect_collisions_entering_and_flank_jump():
    # sample:   0     1    2      3      4    5      6      7      8
    dtheta = [2 * H, 0.0, 1.5 * H, 2 * H, H, -1.1 * H, 1.2 * H, 1.3 * H, 0.0]
    stamps = np.arange(len(dtheta)) * MS
    dw = np.arange(len(dtheta), dtype=float) * 10.0
    cols = detect_collisions(stamps, dtheta, L, dw)
    # sample 0 is in contact but never a collision; 2 enters +, 5 enters -, 6 jumps - -> +
    assert cols == [Collision(2 * MS, 1, 1, 20.0), Collision(5 * MS, 2, -1, 50.0),
                    Collision(6 * MS, 3, 1, 60.0)]
    assert math.isnan(detect_collisions(stamps, dtheta, L)[0].torsional_velocity_radps)
    with pytest.raises(ValueError):
        detect_collisions(stamps[:-1], dtheta, L)


def test_streaming_detector_agrees_with_vectorised_on_random_signals():
    rng = np.random.default_rng(12345)
    total = 0
    for _ in range(20):
        n = 5000
        # a random walk that wanders through the gap and both flanks, with occasional jumps
        dtheta = np.cumsum(rng.normal(0.0, 0.2 * H, n)) % (6 * H) - 3 * H
        jumps = rng.random(n) < 0.01
        dtheta[jumps] = rng.choice([-2 * H, 2 * H], jumps.sum())
        dtheta[rng.random(n) < 0.01] = H  # exactly on the border
        dw = rng.normal(size=n)
        stamps = np.arange(n, dtype=np.int64) * MS + 7
        batch = detect_collisions(stamps, dtheta, L, dw)
        det = CollisionDetector(L)
        online = [c for c in (det.update(int(t), float(x), float(v))
                              for t, x, v in zip(stamps, dtheta, dw)) if c is not None]
        assert online == batch
        assert det.count == len(batch)
        total += len(batch)
    assert total > 100  # the signals really collide


def test_detector_reset_and_bad_input():
    det = CollisionDetector(L)
    assert det.update(0, 2 * H) is None          # sample 0
    assert det.update(1, 0.0) is None
    assert det.update(2, 2 * H).index == 1
    det.reset()
    assert det.update(3, 2 * H) is None and det.count == 0
    with pytest.raises(ValueError):
        det.update(4, math.nan)
    with pytest.raises(ValueError):
        CollisionDetector(-0.1)


def test_impacts_window_peak_and_overshoot():
    n = 400
    stamps = np.arange(n, dtype=np.int64) * MS
    ts = np.zeros(n)
    ref = np.linspace(0.0, 4.0, n)  # a ramp: reference known at every sample
    # collision 1 at 10 ms (+): peak 9.5 at 40 ms, a bigger value at 115 ms is outside 100 ms
    ts[10:60] = 3.0
    ts[40] = 9.5
    ts[115] = 20.0
    # collision 2 at 200 ms (-), collision 3 at 230 ms (+): window 2 ends at 230 ms
    ts[200:230] = -2.0
    ts[215] = -7.0
    ts[230:300] = 1.0
    ts[235] = 50.0  # belongs to collision 3's window, not to collision 2's
    cols = [Collision(10 * MS, 1, 1, 0.0), Collision(200 * MS, 2, -1, 0.0),
            Collision(230 * MS, 3, 1, 0.0)]
    out = impacts(stamps, ts, ref, cols, window_s=0.1)
    assert [i.peak_stamp_ns for i in out] == [40 * MS, 215 * MS, 235 * MS]
    assert [i.peak_joint_torque_nm for i in out] == [9.5, -7.0, 50.0]
    assert out[0].reference_nm == ref[40]
    assert out[0].overshoot_nm == pytest.approx(9.5 - ref[40])
    assert out[1].overshoot_nm == pytest.approx(-7.0 - ref[215])
    with pytest.raises(ValueError):
        impacts(stamps, ts, ref, cols, window_s=0.0)


def test_transmitted_joint_torque_satisfies_rigid_no_slip_equations():
    d = WheelParams()
    tm = np.array([0.0, 10.0, 70.0, -5.0])
    ts = transmitted_joint_torque_nm(tm, d.motor_inertia_kgm2, d.load_inertia_kgm2, d.gear_ratio,
                                     d.tire_radius_m, d.vehicle_mass_share_kg)
    # eq. (1): Jm dw_m = Tm - Ts; eq. (2) with Fd = M dV and V = r w_l: (Jl + M r^2) dw_l = g Ts;
    # rigid gear: dw_m = g dw_l
    dw_m = (tm - ts) / d.motor_inertia_kgm2
    dw_l = d.gear_ratio * ts / (d.load_inertia_kgm2
                                + d.vehicle_mass_share_kg * d.tire_radius_m ** 2)
    np.testing.assert_allclose(dw_m, d.gear_ratio * dw_l, rtol=1e-12, atol=1e-12)
    assert 0 < ts[2] < 70.0
    with pytest.raises(ValueError, match='gear_ratio'):
        transmitted_joint_torque_nm(1.0, 0.3, 1.1, 0.0, 0.3, 650.0)


def test_rms_and_value_at():
    stamps = np.arange(11, dtype=np.int64) * 1_000_000_000  # 0..10 s
    a = np.arange(11, dtype=float)
    b = a.copy()
    b[5:] += 2.0
    b[8] -= 4.0  # error -2 -> +2 at 8 s
    assert rms(stamps, a, b, 5.0, 10.0) == pytest.approx(2.0)
    assert rms(stamps, a, b, 0.0, 4.0) == 0.0
    with pytest.raises(ValueError):
        rms(stamps, a, b, 10.5, 11.0)
    assert value_at(stamps, a * 2.0, 2.5) == pytest.approx(5.0)
    with pytest.raises(ValueError):
        value_at(stamps, a, 10.1)


def _series(method, n, dtheta, ts, ref, est, wheel='rear_left'):
    stamps = np.arange(n, dtype=np.int64) * MS
    return WheelSeries(
        wheel=wheel, method=method, gt_stamp_ns=stamps, torsion_angle_rad=dtheta,
        torsional_velocity_radps=np.gradient(dtheta) * 1000.0, joint_torque_nm=ts,
        motor_torque_nm=np.zeros(n), load_velocity_radps=np.linspace(0.0, 30.0, n),
        backlash_width_rad=np.full(n, L), cs_stamp_ns=stamps, cs_reference_nm=ref,
        cs_estimate_nm=est)


def test_wheel_metrics_and_comparison_on_synthetic_runs():
    n = 10_001  # 0..10 s at 1 kHz
    t = np.arange(n) / 1000.0
    # conventional: collisions at 1.0 s (+), 3.0 s (-), 3.5 s (+); peaks 9.5, -2, 6
    dc = np.where(t < 1.0, -H, 2 * H)
    dc[(t >= 3.0) & (t < 3.5)] = -2 * H
    tsc = np.where(dc > H, 5.0, 0.0)
    tsc[1050] = 9.5
    tsc[(t >= 3.0) & (t < 3.5)] = -1.0
    tsc[3010] = -2.0
    tsc[3520] = 6.0
    tm_ref = np.full(n, 10.0)
    conv = _series('conventional', n, dc, tsc, tm_ref, np.full(n, np.nan))
    # proposed: one collision at 1.2 s, peak 4.3, tracking error 0.5 N m everywhere
    dp = np.where(t < 1.2, -H, 2 * H)
    ts_ref = np.full(n, 3.0)
    tsp = ts_ref + 0.5
    tsp[1250] = 4.3
    prop = _series('proposed', n, dp, tsp, ts_ref, tsp - 0.25)

    d = WheelParams()
    mc = compute_wheel_metrics(conv, d)
    mp = compute_wheel_metrics(prop, d)
    assert mc.n_collisions == 3 and mp.n_collisions == 1
    assert [c.flank for c in mc.collisions] == [1, -1, 1]
    assert mc.first_impact_peak_nm == 9.5 and mc.largest_impact_peak_nm == 9.5
    assert mc.impacts[1].peak_joint_torque_nm == -2.0
    # conventional overshoot is above the transmitted torque of Tm* = 10 N m
    tr = float(transmitted_joint_torque_nm(10.0, d.motor_inertia_kgm2, d.load_inertia_kgm2,
                                           d.gear_ratio, d.tire_radius_m, d.vehicle_mass_share_kg))
    assert mc.first_impact.overshoot_nm == pytest.approx(9.5 - tr)
    assert math.isnan(mc.estimate_rms_nm)
    assert mp.first_impact_peak_nm == pytest.approx(4.3)
    # RMS window [max(2 s, 1.2 s), 10 s]: the peak at 1.25 s is outside, error is 0.5 everywhere
    assert mp.rms_from_s == 2.0 and mp.rms_to_s == 10.0
    assert mp.tracking_rms_nm == pytest.approx(0.5)
    assert mp.estimate_rms_nm == pytest.approx(0.25)
    # the estimate is constant in the RMS window (the peak at 1.25 s is 0.75 s before it)
    assert mp.estimate_vibration_rms_nm == pytest.approx(0.0, abs=1e-9)
    assert math.isnan(mc.estimate_vibration_rms_nm)
    assert mp.load_velocity_at_end_radps == pytest.approx(30.0)

    vc = VehicleSeries(conv.gt_stamp_ns, np.linspace(0.0, 10.0, n))
    vp = VehicleSeries(prop.gt_stamp_ns, np.linspace(0.0, 9.8, n))
    rc = compute_run_metrics([conv], vc, d)
    rp = compute_run_metrics([prop], vp, d)
    assert rc.vehicle_speed_at_end_mps == pytest.approx(10.0)
    cmp = compare(rc, rp)
    w = cmp.wheels['rear_left']
    assert w.largest_impact_reduction_pct == pytest.approx((9.5 - 4.3) / 9.5 * 100)
    assert w.first_impact_reduction_pct == pytest.approx((9.5 - 4.3) / 9.5 * 100)
    assert w.collision_reduction_pct == pytest.approx(200.0 / 3.0)
    assert cmp.speed_difference_pct == pytest.approx(-2.0)


def test_short_run_uses_last_stamp():
    n = 3001  # 3 s
    dtheta = np.full(n, -H)
    s = _series('proposed', n, dtheta, np.zeros(n), np.zeros(n), np.zeros(n))
    m = compute_wheel_metrics(s)
    assert m.end_time_s == pytest.approx(3.0) and m.n_collisions == 0
    assert m.first_impact is None and math.isnan(m.largest_impact_peak_nm)


# ---------------------------------------------------------------------------------------------
# the estimate's vibration: RMS of the part above VIBRATION_CUTOFF_HZ (zero-phase low-pass)

T10 = np.arange(10_001, dtype=np.int64) * MS  # 0..10 s at 1 kHz
T10_S = T10 / 1e9


@pytest.mark.parametrize('freq_hz', [100.0, 200.0, 317.0])
def test_vibration_of_a_sine_above_the_cutoff_is_its_rms(freq_hz):
    amp = 0.3
    # on top of a slow ramp (the reference) that the low-pass keeps
    x = 2.0 * T10_S + amp * np.sin(2 * np.pi * freq_hz * T10_S + 0.4)
    v = estimate_vibration_rms(T10, x, 2.0, 10.0)
    # forward-backward Butterworth, order 2: the low-pass passes |H|^2 = 1/(1 + (f/fc)^4)
    passed = 1.0 / (1.0 + (freq_hz / VIBRATION_CUTOFF_HZ) ** 4)
    assert v == pytest.approx(amp / math.sqrt(2) * (1 - passed), rel=2e-3)
    assert v == pytest.approx(amp / math.sqrt(2), rel=2e-3)


def test_vibration_of_slow_signals_is_about_zero():
    ramp = 6.4 * T10_S  # the paper's 64 N m in 10 s
    assert estimate_vibration_rms(T10, ramp, 2.0, 10.0) < 1e-6
    # the window reaches the signal's end: the odd extension keeps the ramp's end clean
    assert np.max(np.abs(high_pass_residual(T10, ramp))) < 1e-6
    # a 2 Hz swing, far below the cut-off, is (nearly) all kept by the low-pass:
    # residual amplitude 1 - 1/(1 + (2/20)^4) = 1e-4 of it
    slow = 5.0 * np.sin(2 * np.pi * 2.0 * T10_S)
    assert estimate_vibration_rms(T10, slow, 2.0, 10.0) < 5.0 * 2e-4


def test_vibration_grows_with_white_noise():
    rng = np.random.default_rng(12)
    base = 6.4 * T10_S
    sigmas = [0.01, 0.03, 0.1]
    v = [estimate_vibration_rms(T10, base + s * rng.standard_normal(T10.size), 2.0, 10.0)
         for s in sigmas]
    assert v[0] < v[1] < v[2]
    for s, x in zip(sigmas, v):
        # white noise: all but the band below ~20 Hz (4 % of the 500 Hz) is above the cut-off
        assert 0.93 * s < x < 1.0 * s


def test_vibration_window_nan_and_bad_input():
    x = np.sin(2 * np.pi * 100.0 * T10_S)
    assert math.isnan(estimate_vibration_rms(T10, np.full(T10.size, np.nan), 2.0, 10.0))
    assert math.isnan(estimate_vibration_rms(T10, x, 11.0, 12.0))  # no sample in the window
    # non-finite samples are dropped: a NaN hole does not poison the value
    y = x.copy()
    y[5000] = np.nan
    assert estimate_vibration_rms(T10, y, 2.0, 10.0) == pytest.approx(1 / math.sqrt(2), rel=3e-3)
    with pytest.raises(ValueError, match='cutoff_hz'):
        high_pass_residual(T10, x, 500.0)
    with pytest.raises(ValueError, match='non-finite'):
        high_pass_residual(T10, y)

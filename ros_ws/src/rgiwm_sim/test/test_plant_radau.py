"""Independent cross-check of the plant integrator against scipy's Radau on eqs. (1)-(9).

The reference writes the continuous equations of the half car again, from the paper (not from
rgiwm_sim.plant), and integrates them with Radau IIA (implicit, order 5, stiffly accurate: the
tyre at standstill has a time constant near 1e-9 s) period by period, so that the held motor
torque never jumps inside a Radau step. The case is the paper's conventional ramp Tm = 7 t N m,
0-0.7 s, which contains the free flight and three gear collisions with their impacts.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rgiwm_common.metrics import detect_collisions, impacts
from rgiwm_common.plant_params import PlantParams
from rgiwm_sim.plant import Plant

T_S = 1e-3
DURATION_S = 0.7
N_STEPS = int(round(DURATION_S / T_S))
JM, JL, K, L, G, R, N_FORCE, M_HALF = 0.3, 1.13, 600.0, 0.0366, 4.1739, 0.3, 6370.0, 650.0
B, C, D, E = 11.43, 1.314, 1.0, -0.225
EPS = 1e-5
SUBSTEPS = (1, 2, 5, 10, 20)


def _torque_nm(k: int) -> float:
    return 7.0 * k * T_S


def _joint_torque_nm(dtheta):
    dtheta = np.asarray(dtheta)
    return K * np.where(dtheta > L / 2, dtheta - L / 2,
                        np.where(dtheta < -L / 2, dtheta + L / 2, 0.0))


def _rhs(_t, x, tm):
    thm, wm, thl, wl, v = x
    ts = float(_joint_torque_nm(thm - G * thl))                          # (3)-(6)
    vw = R * wl
    slip = (vw - v) / max(abs(vw), abs(v), EPS)                          # (8)
    mu = D * math.sin(C * math.atan(B * (1 - E) * slip + E * math.atan(B * slip)))  # (9)
    fd = mu * N_FORCE
    return [wm, (tm - ts) / JM, wl, (G * ts - R * fd) / JL, fd / M_HALF]  # (1), (2), (7)


def radau_reference(rtol: float) -> np.ndarray:
    """States (5, N_STEPS) at t = (k + 1) T: theta_m, omega_m, theta_l, omega_l, V."""
    x = np.array([-L / 2, 0.0, 0.0, 0.0, 0.0])
    out = np.empty((5, N_STEPS))
    for k in range(N_STEPS):
        sol = solve_ivp(_rhs, (k * T_S, (k + 1) * T_S), x, method='Radau', rtol=rtol,
                        atol=1e-12, args=(_torque_nm(k),))
        assert sol.status == 0, sol.message
        x = sol.y[:, -1]
        out[:, k] = x
    return out


@pytest.fixture(scope='module')
def reference() -> dict[str, np.ndarray]:
    y = radau_reference(1e-8)
    dtheta = y[0] - G * y[2]
    return {'torsion_angle_rad': dtheta, 'joint_torque_nm': _joint_torque_nm(dtheta),
            'vehicle_speed_mps': y[4], 'states': y}


@pytest.fixture(scope='module')
def simulated() -> dict[int, dict[str, np.ndarray]]:
    torque = np.array([[_torque_nm(k)] * 2 for k in range(N_STEPS)])
    runs = {}
    for substeps in SUBSTEPS:
        plant = Plant(PlantParams(substeps=substeps))
        dtheta = np.empty((N_STEPS, 2))
        ts = np.empty((N_STEPS, 2))
        v = np.empty(N_STEPS)
        wl = np.empty(N_STEPS)
        for k in range(N_STEPS):
            plant.step(torque[k])
            dtheta[k] = plant.torsion_angle_rad()
            ts[k] = plant.joint_torque_nm()
            v[k] = plant.vehicle_speed_mps()
            wl[k] = plant.load_velocity_radps()[0]
        assert np.array_equal(ts[:, 0], ts[:, 1])  # identical wheels
        runs[substeps] = {'torsion_angle_rad': dtheta[:, 0], 'joint_torque_nm': ts[:, 0],
                          'vehicle_speed_mps': v, 'load_velocity_radps': wl}
    return runs


def _stamps_ns() -> np.ndarray:
    return np.arange(1, N_STEPS + 1, dtype=np.int64) * 1_000_000


def _impacts(run):
    cols = detect_collisions(_stamps_ns(), run['torsion_angle_rad'], L)
    return cols, impacts(_stamps_ns(), run['joint_torque_nm'], 0.0, cols)


def test_reference_is_converged(reference):
    # The reference's own error (vs a 100 times tighter tolerance) is far below the smallest
    # plant errors measured below (at 20 substeps: 4.7e-5 N m, 1.8e-8 m/s, 5.9e-8 rad/s), so it
    # can judge them.
    tighter = radau_reference(1e-10)
    ts_tighter = _joint_torque_nm(tighter[0] - G * tighter[2])
    assert np.max(np.abs(ts_tighter - reference['joint_torque_nm'])) < 3e-6
    assert np.max(np.abs(tighter[4] - reference['states'][4])) < 2e-9
    assert np.max(np.abs(tighter[3] - reference['states'][3])) < 6e-9


def test_collisions_and_peaks_match_radau(reference, simulated):
    ref_cols, ref_imps = _impacts(reference)
    assert len(ref_cols) == 3  # 0-0.7 s: first contact and two re-contacts, driving flank
    assert [c.flank for c in ref_cols] == [1, 1, 1]
    for substeps, run in simulated.items():
        cols, imps = _impacts(run)
        # Same collision samples: the torsion angle error (Ts error / K < 1e-5 rad) is far
        # smaller than what the angle moves in one period at contact (> 1e-4 rad).
        assert [(c.stamp_ns, c.flank) for c in cols] == [(c.stamp_ns, c.flank) for c in ref_cols]
        # Peak errors converge at least at first order like the samples (next test), with a
        # constant of 2e-3 N m (measured 1.7e-3 N m at one substep, 1.4e-5 at the default 10:
        # docs/model.md); peaks are 8-12 N m and the reports print 0.1 N m.
        tol = 2e-3 / substeps
        for imp, ref in zip(imps, ref_imps):
            assert imp.peak_stamp_ns == ref.peak_stamp_ns
            assert imp.peak_joint_torque_nm == pytest.approx(ref.peak_joint_torque_nm, abs=tol)
    # The first contact is the free-flight one of the held ramp (test_plant.py).
    assert ref_cols[0].stamp_ns == 212_000_000


def test_error_decreases_with_substeps_at_least_first_order(reference, simulated):
    errors = np.array([np.max(np.abs(simulated[s]['joint_torque_nm']
                                     - reference['joint_torque_nm'])) for s in SUBSTEPS])
    assert np.all(np.diff(errors) < 0.0)
    order = -np.polyfit(np.log(SUBSTEPS), np.log(errors), 1)[0]
    # Backward Euler for the tyre is first order and the backlash kink limits Verlet's second
    # order; measured about 1.5 (docs/model.md).
    assert order >= 1.0
    assert errors[SUBSTEPS.index(10)] < 5e-4  # the default, N m (measured 2.2e-4)
    # The vehicle speed: order 1.4 measured, 8.8e-8 m/s at the default 10 substeps (V up to
    # 0.03 m/s here, where the slip is largest relative to V).
    speed_errors = np.array([np.max(np.abs(simulated[s]['vehicle_speed_mps']
                                           - reference['vehicle_speed_mps'])) for s in SUBSTEPS])
    assert np.all(np.diff(speed_errors) < 0.0)
    assert -np.polyfit(np.log(SUBSTEPS), np.log(speed_errors), 1)[0] >= 1.0
    assert speed_errors[SUBSTEPS.index(10)] < 3e-7


def test_reported_load_velocity_matches_radau(reference, simulated):
    run = simulated[10]
    err = np.max(np.abs(run['load_velocity_radps'] - reference['states'][3]))
    # rad/s; measured 2.9e-7 (wl up to 0.11 rad/s). Before the tyre half step after the second
    # kick, the reported wl carried an unabsorbed half kick h/2 g Ts/Jl: 2e-3 rad/s, 2 %.
    assert err < 1e-6

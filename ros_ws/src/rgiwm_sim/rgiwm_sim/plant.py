"""Physics core: two-inertia RG-IWMs with deadzone backlash on a vehicle body, magic-formula tyres.

Equations (paper sec. II-C/D, eq. (1)-(9)); per wheel w:

    Jm dwm/dt = Tm - Ts                                   (1)
    Jl dwl/dt = g Ts - r Fd                               (2)
    Ts = K bl(thm - g thl) [+ c dw in contact]            (3)-(6)
    Fd = mu(lambda) N,  lambda = (r wl - V) / max(|r wl|, |V|, eps)     (8)
    mu = D sin(C atan(B((1-E) lambda + E/B atan(B lambda))))            (9)

and one body for all wheels: (sum of M_w) dV/dt = sum of (Fd_w - Fr_w)   (7)

With identical wheels and identical inputs this is the paper's half-car bit for bit.

Integrator (docs/model.md explains it and its error): each control period is split into
``substeps`` steps of h = T/substeps; a step is a velocity-Verlet (Stormer) step for the
conservative drivetrain (motor, spring with backlash, wheel), each of its two half kicks followed
by a backward-Euler half step of the tyres and the body:

    kick h/2       wm += h/2 (Tm - Ts)/Jm,   wl* = wl + h/2 g Ts/Jl
    tyres h/2      solve F_w, V':  wl'_w = wl*_w - h/2 r F_w/Jl,
                                   V' = V + h/2 sum(F_w - Fr_w)/sum(M_w),
                   F_w = N mu(lambda(wl'_w, V'))        (safeguarded Newton, see _solve_tyres)
    drift h        thm += h wm,   thl += h wl'
    kick h/2       wm += h/2 (Tm - Ts')/Jm,  wl* = wl' + h/2 g Ts'/Jl
    tyres h/2      as above, giving wl and V at the end of the step

Putting a tyre solve after each kick keeps the wheel speed that drives the angle (drift) and the
one at the end of every step consistent with the tyre; the near-standstill tyre ties r wl to V
within ~1e-9 s, so a half kick left unabsorbed would show as a spurious wheel speed.

The tyre part is L-stable (backward Euler), so the near-standstill stiffness of eq. (8) (a time
constant of about 1e-9 s at V = 0) needs no tiny step and nothing is clipped; with the tyre removed
the scheme is exactly velocity Verlet (symplectic, energy error O((w h)^2)).

Car effects (docs/model.md "Car effects"; all off by default, and then bit for bit the model
above): encoder white noise and once-per-revolution eccentricity (``encoder_reading``, the noise
a counter-based function of seed, stream and sample), the inverter's dead time and first-order
lag between the command and the actual motor torque (inside ``advance``), driving resistance,
and a road-surface preset of the tyre per wheel.

The kernel is compiled with numba and vectorised over ``n_sets`` independent parameter sets (for
batch sweeps) of ``n_wheels`` wheels each. No ROS import.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from collections.abc import Sequence

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from rgiwm_common.layout import FieldLayout
from rgiwm_common.plant_params import MAX_DEAD_TIME_PERIODS, PlantParams, WheelParams

__all__ = [
    'Plant', 'magic_formula', 'slip_ratio', 'warm_up',
    'deadzone', 'encoder_quantise', 'encoder_quantum_rad', 'quantise', 'advance', 'PlantArrays',
    'encoder_noise_normal', 'encoder_reading', 'encoder_readings', 'ARCSEC_RAD',
    'PARAM_LAYOUT', 'STATE_LAYOUT', 'BODY_LAYOUT',
]

#: One arcsecond [rad].
ARCSEC_RAD = math.pi / (180.0 * 3600.0)

# --------------------------------------------------------------------------------------------
# Elementary functions, usable from numba and from numpy.


@njit(cache=True, inline='always')
def deadzone(dtheta: float, half_gap: float) -> float:
    """bl(dtheta) of eq. (6) [rad]: zero inside [-L/2, L/2], shifted identity outside."""
    if dtheta > half_gap:
        return dtheta - half_gap
    if dtheta < -half_gap:
        return dtheta + half_gap
    return 0.0


@njit(cache=True, inline='always')
def magic_formula(slip: float, b: float, c: float, d: float, e: float) -> float:
    """mu(lambda) of eq. (9) [1]."""
    phi = b * (1.0 - e) * slip + e * math.atan(b * slip)
    return d * math.sin(c * math.atan(phi))


@njit(cache=True, inline='always')
def _magic_formula_slope(slip: float, b: float, c: float, d: float, e: float) -> float:
    """d mu / d lambda of eq. (9)."""
    bs = b * slip
    phi = b * (1.0 - e) * slip + e * math.atan(bs)
    dphi = b * (1.0 - e) + e * b / (1.0 + bs * bs)
    return d * math.cos(c * math.atan(phi)) * c / (1.0 + phi * phi) * dphi


@njit(cache=True, inline='always')
def _magic_formula_and_slope(slip, b, c, d, e):
    """(mu, d mu/d lambda) of eq. (9) with each arctangent evaluated once."""
    bs = b * slip
    phi = b * (1.0 - e) * slip + e * math.atan(bs)
    dphi = b * (1.0 - e) + e * b / (1.0 + bs * bs)
    ca = c * math.atan(phi)
    return d * math.sin(ca), d * math.cos(ca) * c / (1.0 + phi * phi) * dphi


@njit(cache=True, inline='always')
def slip_ratio(wheel_speed_mps: float, vehicle_speed_mps: float, eps_mps: float) -> float:
    """lambda of eq. (8) with |.| in the denominator so that reversing is handled too."""
    den = max(abs(wheel_speed_mps), abs(vehicle_speed_mps), eps_mps)
    return (wheel_speed_mps - vehicle_speed_mps) / den


@njit(cache=True, inline='always')
def _slip_ratio_dwheel(wheel_speed_mps: float, vehicle_speed_mps: float, eps_mps: float) -> float:
    """d lambda / d (r wl) at fixed V."""
    aw = abs(wheel_speed_mps)
    av = abs(vehicle_speed_mps)
    if aw >= av and aw >= eps_mps:
        # lambda = (vw - V)/|vw| = sign(vw) - V/|vw|
        return vehicle_speed_mps * (1.0 if wheel_speed_mps > 0 else -1.0) / (aw * aw)
    return 1.0 / max(av, eps_mps)


# The kernel's arrays, each layout declared once (rgiwm_common.layout).
#: Per-wheel parameters, (n_sets, n_wheels, N_PARAM); packed from WheelParams by _pack.
PARAM_LAYOUT = FieldLayout(
    'motor_inertia_kgm2', 'load_inertia_kgm2', 'joint_stiffness_nm_per_rad', 'half_gap_rad',
    'gear_ratio', 'contact_damping_nms_per_rad', 'tire_radius_m', 'normal_force_n',
    'vehicle_mass_share_kg', 'magic_b', 'magic_c', 'magic_d', 'magic_e', 'tire_enabled',
    'rolling_resistance_coefficient', 'aero_drag_n_per_mps2',
    # car effects (docs/model.md), all 0 = off
    'inverter_dead_time_periods', 'inverter_lag_time_constant_s',
    'motor_encoder_noise_counts', 'load_encoder_noise_counts',
    'motor_encoder_eccentricity_rad', 'motor_encoder_eccentricity_phase_rad',
    'load_encoder_eccentricity_rad', 'load_encoder_eccentricity_phase_rad')
(P_JM, P_JL, P_K, P_HALF_GAP, P_G, P_DAMP, P_R, P_N, P_MASS, P_B, P_C, P_D, P_E, P_TIRE,
 P_CRR, P_AERO, P_DEAD, P_TAU, P_NOISE_M, P_NOISE_L, P_ECC_M, P_PHASE_M, P_ECC_L,
 P_PHASE_L) = PARAM_LAYOUT.indices(PARAM_LAYOUT.names)
N_PARAM = PARAM_LAYOUT.size
#: Per-wheel state, (n_sets, n_wheels, N_STATE).
STATE_LAYOUT = FieldLayout(
    'theta_m_rad', 'omega_m_radps', 'theta_l_rad', 'omega_l_radps', 'joint_torque_nm', 'slip',
    'friction_coefficient', 'driving_force_n',
    # the inverter: the actual motor torque (the held command when the inverter effects are
    # off), the command received for this period, the inverter's input after the dead time, and
    # the dead-time buffer (slot i = the command of i + 1 periods ago)
    'motor_torque_nm', 'motor_torque_command_nm', 'inverter_input_nm',
    *(f'inverter_delay_{i}_nm' for i in range(MAX_DEAD_TIME_PERIODS)))
(S_THM, S_WM, S_THL, S_WL, S_TS, S_SLIP, S_MU, S_FD, S_TM, S_TMC, S_TMI) = \
    STATE_LAYOUT.indices(STATE_LAYOUT.names[:11])
S_DELAY = STATE_LAYOUT['inverter_delay_0_nm']
N_STATE = STATE_LAYOUT.size
#: Body state, (n_sets, N_BODY).
BODY_LAYOUT = FieldLayout('vehicle_speed_mps', 'distance_m')
(B_V, B_X) = BODY_LAYOUT.indices(BODY_LAYOUT.names)
N_BODY = BODY_LAYOUT.size


@njit(cache=True, inline='always')
def _joint_torque(p, thm, wm, thl, wl) -> float:
    """Ts = K bl(dtheta) + c dw in contact, never pulling."""
    dth = thm - p[P_G] * thl
    spring = p[P_K] * deadzone(dth, p[P_HALF_GAP])
    if spring == 0.0 or p[P_DAMP] == 0.0:
        return spring
    ts = spring + p[P_DAMP] * (wm - p[P_G] * wl)
    if ts * spring < 0.0:
        return 0.0
    return ts


@njit(cache=True)
def _solve_wheel_force(p, wl_star, v_new, h, eps, f_guess):
    """Backward-Euler tyre force F [N] of one wheel at a given new vehicle speed V'.

    Solves R(F) = F - N mu(lambda(wl* - h r F/Jl, V')) = 0 by Newton's method kept inside the
    bracket [-|D| N, |D| N] (R is negative at its lower and positive at its upper end, since
    |mu| <= |D|), falling back to bisection when a Newton step leaves the bracket.
    Returns (F, lambda, mu).
    """
    n = p[P_N]
    r = p[P_R]
    k = h * r / p[P_JL]
    fmax = abs(p[P_D]) * n
    lo = -fmax
    hi = fmax
    f = min(max(f_guess, lo), hi)
    tol = 1e-12 * (1.0 + fmax)
    slip = 0.0
    mu = 0.0
    for _ in range(100):
        vw = r * (wl_star - k * f)
        slip = slip_ratio(vw, v_new, eps)
        mu = magic_formula(slip, p[P_B], p[P_C], p[P_D], p[P_E])
        res = f - n * mu
        if res == 0.0:
            break
        if res > 0.0:
            hi = f
        else:
            lo = f
        dres = 1.0 + n * _magic_formula_slope(slip, p[P_B], p[P_C], p[P_D], p[P_E]) \
            * _slip_ratio_dwheel(vw, v_new, eps) * r * k
        f_new = f - res / dres if dres > 0.0 else 0.5 * (lo + hi)
        if not (lo < f_new < hi):
            f_new = 0.5 * (lo + hi)
        if abs(f_new - f) <= tol:
            f = f_new
            vw = r * (wl_star - k * f)
            slip = slip_ratio(vw, v_new, eps)
            mu = magic_formula(slip, p[P_B], p[P_C], p[P_D], p[P_E])
            break
        f = f_new
    return f, slip, mu


@njit(cache=True, inline='always')
def _slip_ratio_dvehicle(wheel_speed_mps: float, vehicle_speed_mps: float, eps_mps: float) -> float:
    """d lambda / d V at fixed r wl."""
    aw = abs(wheel_speed_mps)
    av = abs(vehicle_speed_mps)
    if aw >= av and aw >= eps_mps:
        return -1.0 / aw
    if av >= eps_mps:
        return -wheel_speed_mps * (1.0 if vehicle_speed_mps > 0 else -1.0) / (av * av)
    return -1.0 / eps_mps


@njit(cache=True, inline='always')
def _resistance_and_start(p, v0, st, force):
    """The rolling and aerodynamic resistance [N] at V, and the forces to start from (the
    previous step's; zero for a wheel without tyre)."""
    resist = 0.0
    sgn = 1.0 if v0 > 0 else (-1.0 if v0 < 0 else 0.0)
    for w in range(p.shape[0]):
        resist += p[w, P_CRR] * p[w, P_N] * sgn + p[w, P_AERO] * v0 * abs(v0)
        force[w] = st[w, S_FD] if p[w, P_TIRE] > 0.5 else 0.0
    return resist


@njit(cache=True, inline='always')
def _body_speed(p, v0, h, mass, resist, force):
    """V' [m/s] of the body under the forces ``force`` (one per wheel of ``p``)."""
    total = 0.0
    for w in range(p.shape[0]):
        total += force[w]
    return v0 + h * (total - resist) / mass


@njit(cache=True, inline='always')
def _nested_tyres(p, eps, wl_star, v0, mass, h, resist, st, force):
    """The robust nested scheme: each wheel's force by bracketed Newton for a given V', V' by
    fixed-point iteration; returns V'."""
    v_new = v0
    for _it in range(200):
        v_next = _body_speed(p, v0, h, mass, resist, force)
        for w in range(p.shape[0]):
            if p[w, P_TIRE] > 0.5:
                f, slip, mu = _solve_wheel_force(p[w], wl_star[w], v_next, h, eps, force[w])
                force[w] = f
                st[w, S_SLIP] = slip
                st[w, S_MU] = mu
        v_new = _body_speed(p, v0, h, mass, resist, force)
        if abs(v_new - v_next) <= 1e-14 * (1.0 + abs(v_new)):
            break
    return v_new


@njit(cache=True)
def _solve_tyres(p, eps, wl_star, v0, mass, h, st, force, res, diag, cross):
    """Backward-Euler step of the tyres and the body: the forces F_w [N] and V' [m/s].

    Unknowns F_w; V' = V + h (sum F_w - Fr)/M and wl'_w = wl*_w - h r F_w/Jl follow from them.
    Residuals R_w = F_w - N_w mu_w(lambda(r wl'_w, V')). The Jacobian is diagonal plus a rank-one
    term (every force moves V'), so each Newton step is solved exactly by the Sherman-Morrison
    formula in O(n_wheels). Started from the previous forces it converges in two or three
    iterations. If it has not converged in 20, the robust nested scheme takes over: for a given V'
    each wheel's force by bracketed Newton (_solve_wheel_force), and V' by fixed-point iteration,
    which contracts by about Jl/(M r^2) = 0.02 per iteration.
    Writes F, lambda, mu into ``force`` and st[:, S_FD/S_SLIP/S_MU]; returns V'. ``res``,
    ``diag`` and ``cross`` are scratch arrays of n_wheels (no allocation in the hot loop).
    """
    n_wheels = p.shape[0]
    resist = _resistance_and_start(p, v0, st, force)
    h_over_m = h / mass
    converged = False
    v_new = v0
    for _it in range(20):
        total = 0.0
        for w in range(n_wheels):
            total += force[w]
        v_new = v0 + h * (total - resist) / mass
        worst = 0.0
        for w in range(n_wheels):
            if p[w, P_TIRE] < 0.5:
                res[w] = 0.0
                diag[w] = 1.0
                cross[w] = 0.0
                continue
            k = h * p[w, P_R] / p[w, P_JL]
            vw = p[w, P_R] * (wl_star[w] - k * force[w])
            slip = slip_ratio(vw, v_new, eps)
            mu, slope = _magic_formula_and_slope(slip, p[w, P_B], p[w, P_C], p[w, P_D],
                                                 p[w, P_E])
            st[w, S_SLIP] = slip
            st[w, S_MU] = mu
            res[w] = force[w] - p[w, P_N] * mu
            dmu = p[w, P_N] * slope
            diag[w] = 1.0 + dmu * _slip_ratio_dwheel(vw, v_new, eps) * p[w, P_R] * k
            cross[w] = -dmu * _slip_ratio_dvehicle(vw, v_new, eps) * h_over_m
            worst = max(worst, abs(res[w]) / (1.0 + p[w, P_N]))
        if worst <= 1e-13:
            converged = True
            break
        sum_r = 0.0
        sum_b = 0.0
        ok = True
        for w in range(n_wheels):
            if diag[w] <= 0.0:
                ok = False
            sum_r += res[w] / diag[w]
            sum_b += cross[w] / diag[w]
        if not ok or 1.0 + sum_b <= 0.0:
            break
        for w in range(n_wheels):
            step = (res[w] - cross[w] * sum_r / (1.0 + sum_b)) / diag[w]
            fmax = abs(p[w, P_D]) * p[w, P_N]
            force[w] = min(max(force[w] - step, -fmax), fmax)
    if converged:
        return v_new
    # Fallback: nested robust scheme.
    return _nested_tyres(p, eps, wl_star, v0, mass, h, resist, st, force)


@njit(cache=True, inline='always')
def _inverter_input(p, st, command_nm):
    """Take this period's command: dead time (a shift register of whole periods), then the
    inverter's input; without a lag the motor torque is that input, held over the period."""
    st[S_TMC] = command_nm
    n_dead = int(p[P_DEAD])
    if n_dead == 0:
        u = command_nm
    else:
        u = st[S_DELAY + n_dead - 1]
        for i in range(n_dead - 1, 0, -1):
            st[S_DELAY + i] = st[S_DELAY + i - 1]
        st[S_DELAY] = command_nm
    st[S_TMI] = u
    if p[P_TAU] <= 0.0:
        st[S_TM] = u


@njit(cache=True)
def advance(params, eps, wheel, body, torque, n_steps, substeps, h):
    """Advance every set by ``n_steps`` control periods of ``substeps`` steps of ``h`` seconds.

    params (n_sets, n_wheels, N_PARAM), eps (n_sets,), wheel (n_sets, n_wheels, N_STATE),
    body (n_sets, N_BODY), torque (n_steps, n_sets, n_wheels) [N m]: the commands, one per
    period. The inverter turns them into the motor torque (S_TM): held over the period by
    default; with ``inverter_dead_time_periods`` n the command of period k acts from period
    k + n, and with ``inverter_lag_time_constant_s`` tau the motor torque follows it through
    dTm/dt = (u - Tm)/tau, solved exactly over each substep. Updates wheel and body in place.

    Types (a numba kernel: annotations stay out of the signature): params, eps, wheel, body,
    torque float64 arrays of the shapes above; n_steps, substeps int; h float [s]; returns None.
    """
    n_sets, n_wheels = wheel.shape[0], wheel.shape[1]
    wl_star = np.empty(n_wheels)
    force = np.empty(n_wheels)
    res = np.empty(n_wheels)
    diag = np.empty(n_wheels)
    cross = np.empty(n_wheels)
    decay = np.empty(n_wheels)
    half = 0.5 * h
    for s in range(n_sets):
        mass = 0.0
        lagged = False
        for w in range(n_wheels):
            mass += params[s, w, P_MASS]
            tau = params[s, w, P_TAU]
            decay[w] = math.exp(-h / tau) if tau > 0.0 else 0.0
            lagged = lagged or tau > 0.0
        for k in range(n_steps):
            for w in range(n_wheels):
                _inverter_input(params[s, w], wheel[s, w], torque[k, s, w])
            for _ in range(substeps):
                # Kick h/2 with the joint torque at the start of the step, tyres h/2.
                for w in range(n_wheels):
                    p = params[s, w]
                    st = wheel[s, w]
                    ts = _joint_torque(p, st[S_THM], st[S_WM], st[S_THL], st[S_WL])
                    st[S_WM] += half * (st[S_TM] - ts) / p[P_JM]
                    wl_star[w] = st[S_WL] + half * p[P_G] * ts / p[P_JL]
                    if lagged and p[P_TAU] > 0.0:
                        # First-order lag, exact for the held input over h: the first kick
                        # used the torque at the step's start, the second uses its end.
                        st[S_TM] = st[S_TMI] + (st[S_TM] - st[S_TMI]) * decay[w]
                v_new = _solve_tyres(params[s], eps[s], wl_star, body[s, B_V], mass, half,
                                     wheel[s], force, res, diag, cross)
                body[s, B_X] += half * v_new
                body[s, B_V] = v_new
                # Drift with the tyre-consistent wheel speed.
                for w in range(n_wheels):
                    p = params[s, w]
                    st = wheel[s, w]
                    st[S_FD] = force[w]
                    wl_new = wl_star[w] - half * p[P_R] * force[w] / p[P_JL]
                    st[S_THM] += h * st[S_WM]
                    st[S_THL] += h * wl_new
                    # Kick h/2 with the joint torque at the end of the step.
                    ts = _joint_torque(p, st[S_THM], st[S_WM], st[S_THL], wl_new)
                    st[S_TS] = ts
                    st[S_WM] += half * (st[S_TM] - ts) / p[P_JM]
                    wl_star[w] = wl_new + half * p[P_G] * ts / p[P_JL]
                # Tyres h/2 again, so that the state at the step's end is tyre-consistent.
                v_new = _solve_tyres(params[s], eps[s], wl_star, body[s, B_V], mass, half,
                                     wheel[s], force, res, diag, cross)
                body[s, B_X] += half * v_new
                body[s, B_V] = v_new
                for w in range(n_wheels):
                    p = params[s, w]
                    st = wheel[s, w]
                    st[S_FD] = force[w]
                    st[S_WL] = wl_star[w] - half * p[P_R] * force[w] / p[P_JL]


def _pack(wheel: WheelParams) -> np.ndarray:
    """The kernel's parameter vector (PARAM_LAYOUT) of one wheel."""
    values = {f.name: getattr(wheel, f.name) for f in dataclasses.fields(WheelParams)
              if f.name in PARAM_LAYOUT}
    values['half_gap_rad'] = wheel.half_backlash_rad
    values['tire_enabled'] = 1.0 if wheel.tire_enabled else 0.0
    (values['magic_b'], values['magic_c'], values['magic_d'],
     values['magic_e']) = wheel.tyre_coefficients()
    for side in ('motor', 'load'):
        values[f'{side}_encoder_eccentricity_rad'] = \
            getattr(wheel, f'{side}_encoder_eccentricity_arcsec') * ARCSEC_RAD
    return PARAM_LAYOUT.pack(values)


def encoder_quantum_rad(bits: int) -> float:
    """One count of a ``bits``-bit encoder [rad]: 2 pi / 2^bits."""
    return 2.0 * math.pi / float(1 << bits)


@njit(cache=True)
def quantise(angle_rad, quantum_rad):
    """An absolute multi-turn encoder's reading [rad]: the angle truncated to ``quantum_rad``.

    The one implementation of the encoder model, for a float (inside the kernels) and for
    arrays (from Python).

    Types (numba kernel): angle_rad float or float64 array, quantum_rad float; returns the
    same kind as angle_rad.
    """
    return np.floor(angle_rad / quantum_rad) * quantum_rad


def encoder_quantise(angle_rad: np.ndarray, bits: int) -> np.ndarray:
    """``quantise`` at ``bits`` bits per revolution, for an array of angles [rad]."""
    return quantise(np.asarray(angle_rad, dtype=np.float64), encoder_quantum_rad(bits))


# Encoder noise: counter-based, so that the noise of sample k is a fixed function of (seed,
# stream, k) whoever asks and in whatever order (the node, the fake car, the batch kernel).
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


@njit(cache=True, inline='always')
def _mix64(z):
    """SplitMix64's finaliser (Steele, Lea, Flood 2014): a bijective 64-bit hash."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def encoder_noise_normal(seed, stream, k):
    """A standard normal number, a fixed function of (seed, stream, sample k) [1].

    Two uniforms from SplitMix64 outputs at counters 2k and 2k+1 of the stream's key, then
    Box-Muller. ``stream`` = 2 wheel_index + side (0 motor, 1 load). Called from Python and
    from the kernels alike (the same compiled code, so the same bits).

    Types (numba kernel): seed, stream, k int (seed as uint64 bits); returns float.
    """
    key = _mix64(_mix64(np.uint64(seed) + _GOLDEN) + np.uint64(stream) * _GOLDEN)
    a = _mix64(key + np.uint64(2 * k + 1) * _GOLDEN)
    b = _mix64(key + np.uint64(2 * k + 2) * _GOLDEN)
    u1 = (np.float64(a >> np.uint64(11)) + 1.0) * (1.0 / 9007199254740992.0)   # (0, 1]
    u2 = np.float64(b >> np.uint64(11)) * (1.0 / 9007199254740992.0)           # [0, 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True, inline='always')
def encoder_reading(theta_rad, quantum_rad, noise_counts, eccentricity_rad, phase_rad, seed,
                    stream, k):
    """One encoder's reading [rad] at sample k: the true angle, plus the once-per-revolution
    eccentricity error ``eccentricity_rad sin(theta + phase_rad)``, plus white noise of
    ``noise_counts`` counts RMS, then the count (``quantise``). With both effects at 0 it is
    ``quantise(theta_rad, quantum_rad)`` bit for bit.

    Types (numba kernel): theta_rad, quantum_rad, noise_counts, eccentricity_rad, phase_rad
    float; seed, stream, k int; returns float."""
    x = theta_rad
    if eccentricity_rad != 0.0:
        x += eccentricity_rad * math.sin(theta_rad + phase_rad)
    if noise_counts != 0.0:
        x += noise_counts * quantum_rad * encoder_noise_normal(seed, stream, k)
    return quantise(x, quantum_rad)


@njit(cache=True, inline='always')
def encoder_pair(p, st, quantum_rad, seed, wheel_index, k):
    """(theta_m, theta_l) readings [rad] of one wheel (params ``p``, state ``st``) at sample k.

    Types (numba kernel): p float64[N_PARAM], st float64[N_STATE], quantum_rad float, seed,
    wheel_index, k int; returns tuple[float, float]."""
    thm = encoder_reading(st[S_THM], quantum_rad, p[P_NOISE_M], p[P_ECC_M], p[P_PHASE_M], seed,
                          2 * wheel_index, k)
    thl = encoder_reading(st[S_THL], quantum_rad, p[P_NOISE_L], p[P_ECC_L], p[P_PHASE_L], seed,
                          2 * wheel_index + 1, k)
    return thm, thl


@njit(cache=True)
def encoder_readings(params, seeds, wheel, quantum, k, out):
    """Every set's and wheel's readings at sample k into ``out`` (n_sets, n_wheels, 2) [rad].

    Types (numba kernel): params float64 (n_sets, n_wheels, N_PARAM), seeds int64 (n_sets,),
    wheel float64 (n_sets, n_wheels, N_STATE), quantum float64 (n_sets,) [rad], k int, out
    float64 (n_sets, n_wheels, 2), written; returns None."""
    for s in range(wheel.shape[0]):
        for w in range(wheel.shape[1]):
            thm, thl = encoder_pair(params[s, w], wheel[s, w], quantum[s], seeds[s], w, k)
            out[s, w, 0] = thm
            out[s, w, 1] = thl


@dataclass(frozen=True)
class PlantArrays:
    """The kernel's view of a Plant (shared, not copied: ``advance`` updates them in place)."""

    params: np.ndarray       #: (n_sets, n_wheels, N_PARAM), PARAM_LAYOUT
    slip_epsilon_mps: np.ndarray   #: (n_sets,)
    wheel: np.ndarray        #: (n_sets, n_wheels, N_STATE), STATE_LAYOUT
    body: np.ndarray         #: (n_sets, N_BODY), BODY_LAYOUT
    quantum_rad: np.ndarray  #: (n_sets,) encoder count [rad]
    encoder_noise_seed: np.ndarray  #: (n_sets,) int64, PlantParams.encoder_noise_seed
    substeps: int
    step_s: float            #: integrator step h [s]
    control_period_s: float


class Plant:
    """The simulated car, stepped one control period at a time (or many, for open-loop runs).

    ``Plant(params)`` simulates one car; ``Plant(sets)`` with a sequence of PlantParams simulates
    many independent cars at once (same wheel count, control period and substeps), which is what
    the batch sweeps use. Arrays are indexed [set, wheel]; the single-car accessors drop the set.
    """

    def __init__(self, params: PlantParams | Sequence[PlantParams]):
        sets = [params] if isinstance(params, PlantParams) else list(params)
        if not sets:
            raise ValueError('no parameter set')
        first = sets[0]
        for other in sets[1:]:
            if (len(other.wheels), other.control_period_s, other.substeps) != \
                    (len(first.wheels), first.control_period_s, first.substeps):
                raise ValueError('all parameter sets need the same wheel count, control period '
                                 'and substeps')
        self.params = first
        self.sets = tuple(sets)
        self._single = isinstance(params, PlantParams)
        self._p = np.array([[_pack(w) for w in s.wheels] for s in sets], dtype=np.float64)
        self._eps = np.array([s.slip_epsilon_mps for s in sets], dtype=np.float64)
        self._wheel = np.zeros((len(sets), len(first.wheels), N_STATE))
        self._body = np.zeros((len(sets), N_BODY))
        self._step_count = 0
        self._quantum = np.array([encoder_quantum_rad(s.encoder_resolution_bits) for s in sets])
        self._seed = np.array([s.encoder_noise_seed for s in sets], dtype=np.int64)
        self._readings = np.empty((len(sets), len(first.wheels), 2))
        self.reset()

    def kernel_arrays(self) -> PlantArrays:
        """The arrays that ``advance`` steps (for in-process loops such as rgiwm_batch)."""
        p = self.params
        return PlantArrays(self._p, self._eps, self._wheel, self._body, self._quantum,
                           self._seed, p.substeps, p.step_s, p.control_period_s)

    def count_steps(self, n_steps: int) -> None:
        """Tell the Plant that an outside loop advanced its kernel arrays by ``n_steps``."""
        self._step_count += int(n_steps)

    # -- state -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Everything at rest, the torsion angle at ``initial_gap_position * L/2``, t = 0."""
        self._wheel[:] = 0.0
        self._body[:] = 0.0
        half_gap = self._p[:, :, P_HALF_GAP]
        start = np.array([[w.initial_gap_position for w in s.wheels] for s in self.sets])
        self._wheel[:, :, S_THM] = start * half_gap
        self._step_count = 0

    def set_state(self, *, motor_angle_rad: ArrayLike | None = None,
                  motor_velocity_radps: ArrayLike | None = None,
                  load_angle_rad: ArrayLike | None = None,
                  load_velocity_radps: ArrayLike | None = None,
                  vehicle_speed_mps: ArrayLike | None = None) -> None:
        """Overwrite parts of the state (arrays broadcast to [set, wheel], speed to [set])."""
        for value, index in ((motor_angle_rad, S_THM), (motor_velocity_radps, S_WM),
                             (load_angle_rad, S_THL), (load_velocity_radps, S_WL)):
            if value is not None:
                self._wheel[:, :, index] = value
        if vehicle_speed_mps is not None:
            self._body[:, B_V] = vehicle_speed_mps
        p = self._p
        for s in range(p.shape[0]):
            for w in range(p.shape[1]):
                st = self._wheel[s, w]
                st[S_TS] = _joint_torque(p[s, w], st[S_THM], st[S_WM], st[S_THL], st[S_WL])

    @property
    def time_s(self) -> float:
        """Simulation time [s] (step count times the control period)."""
        return self._step_count * self.params.control_period_s

    @property
    def step_count(self) -> int:
        """Control periods simulated since the last reset."""
        return self._step_count

    def _view(self, index: int) -> np.ndarray:
        out = self._wheel[:, :, index].copy()
        return out[0] if self._single else out

    def motor_angle_rad(self) -> np.ndarray: return self._view(S_THM)
    def motor_velocity_radps(self) -> np.ndarray: return self._view(S_WM)
    def load_angle_rad(self) -> np.ndarray: return self._view(S_THL)
    def load_velocity_radps(self) -> np.ndarray: return self._view(S_WL)
    def joint_torque_nm(self) -> np.ndarray: return self._view(S_TS)
    def slip(self) -> np.ndarray: return self._view(S_SLIP)
    def friction_coefficient(self) -> np.ndarray: return self._view(S_MU)
    def driving_force_n(self) -> np.ndarray: return self._view(S_FD)
    def motor_torque_nm(self) -> np.ndarray: return self._view(S_TM)
    def motor_torque_command_nm(self) -> np.ndarray: return self._view(S_TMC)

    def torsion_angle_rad(self) -> np.ndarray:
        """dtheta = theta_m - g theta_l [rad], origin in the middle of the gap."""
        out = self._wheel[:, :, S_THM] - self._p[:, :, P_G] * self._wheel[:, :, S_THL]
        return out[0] if self._single else out

    def torsional_velocity_radps(self) -> np.ndarray:
        """dw = omega_m - g omega_l [rad/s]."""
        out = self._wheel[:, :, S_WM] - self._p[:, :, P_G] * self._wheel[:, :, S_WL]
        return out[0] if self._single else out

    def vehicle_speed_mps(self) -> float | np.ndarray:
        """Vehicle speed V [m/s] (a float for one car, an array over sets otherwise)."""
        return float(self._body[0, B_V]) if self._single else self._body[:, B_V].copy()

    def vehicle_distance_m(self) -> float | np.ndarray:
        """Distance travelled [m]."""
        return float(self._body[0, B_X]) if self._single else self._body[:, B_X].copy()

    def energy_j(self) -> np.ndarray:
        """Kinetic energy of motors, wheels and body plus the spring energy [J], per set."""
        p, st = self._p, self._wheel
        dth = st[:, :, S_THM] - p[:, :, P_G] * st[:, :, S_THL]
        half = p[:, :, P_HALF_GAP]
        bl = np.where(dth > half, dth - half, np.where(dth < -half, dth + half, 0.0))
        e = (0.5 * p[:, :, P_JM] * st[:, :, S_WM] ** 2 + 0.5 * p[:, :, P_JL] * st[:, :, S_WL] ** 2
             + 0.5 * p[:, :, P_K] * bl ** 2).sum(axis=1)
        e = e + 0.5 * p[:, :, P_MASS].sum(axis=1) * self._body[:, B_V] ** 2
        return e[0] if self._single else e

    def encoder_angles_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """(theta_m, theta_l) as the 20-bit absolute encoders read them at this sample [rad]:
        with the encoder noise and eccentricity of the parameters (``encoder_reading``; the
        noise is that of sample ``step_count``), the plain count when they are off."""
        encoder_readings(self._p, self._seed, self._wheel, self._quantum, self._step_count,
                         self._readings)
        m = self._readings[:, :, 0].copy()
        l_ = self._readings[:, :, 1].copy()
        return (m[0], l_[0]) if self._single else (m, l_)

    # -- stepping ----------------------------------------------------------------------------
    def step(self, motor_torque_nm: ArrayLike) -> None:
        """Advance one control period with the motor torques held [N m], shape [wheel] or
        [set, wheel]. Non-finite torques are refused (ValueError): the node decides what to do."""
        torque = np.asarray(motor_torque_nm, dtype=np.float64)
        torque = np.broadcast_to(torque, self._wheel.shape[:2])[None]
        self.run(torque)

    def run(self, motor_torque_nm: ArrayLike) -> None:
        """Advance len(motor_torque_nm) control periods, torque shape [step, wheel] or
        [step, set, wheel] [N m]."""
        torque = np.asarray(motor_torque_nm, dtype=np.float64)
        if torque.ndim == 2 and self._single:
            torque = torque[:, None, :]
        torque = np.ascontiguousarray(np.broadcast_to(
            torque, (torque.shape[0],) + self._wheel.shape[:2]))
        if not np.isfinite(torque).all():
            raise ValueError('motor torque must be finite')
        advance(self._p, self._eps, self._wheel, self._body, torque, torque.shape[0],
                 self.params.substeps, self.params.step_s)
        self._step_count += torque.shape[0]


def warm_up(params: PlantParams, steps: int = 3) -> Plant:
    """Load (from numba's cache) or compile the kernels of ``Plant.step`` and
    ``Plant.encoder_angles_rad`` and touch every accessor a node calls per step, on a
    throw-away Plant (the run's own is untouched: its results stay bit for bit as without,
    the encoder noise being a function of seed and sample, not a shared generator). A cold
    cache compiles here, seconds of CPU, instead of at the first step. Returns that Plant."""
    plant = Plant(params)
    torque = np.full(len(params.wheels), 1.0)
    for _ in range(steps):
        plant.step(np.array(torque))
        plant.encoder_angles_rad()
    for get in (plant.motor_angle_rad, plant.load_angle_rad, plant.motor_velocity_radps,
                plant.load_velocity_radps, plant.torsion_angle_rad,
                plant.torsional_velocity_radps, plant.joint_torque_nm, plant.motor_torque_nm,
                plant.slip, plant.friction_coefficient, plant.driving_force_n):
        get().tolist()
    float(plant.vehicle_speed_mps())
    return plant

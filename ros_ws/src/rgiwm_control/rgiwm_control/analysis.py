"""Linear stability analysis of the closed loop around contact, computed from the implementation.

The closed loop "plant step of one control period, then one control-law step" is a map
x[k+1] = F(x[k]) of the plant state (theta_m, omega_m, theta_l, omega_l per wheel, V) and the
law's internal state. In contact (|dtheta| > L/2), with the reference in the linear part of
zeta_p (|Ts*/Kn| > x1), no limit acting and no quantisation, F is smooth, and the loop is
locally stable iff the spectral radius of its Jacobian is below one. The Jacobian is taken by
central differences on the very code that runs (the numba plant and the Python law), so the
analysis checks the implementation, its discretisation and its one-sample actuation delay, not a
re-derivation of them. No ROS import; the plant is passed in (anything with rgiwm_sim.plant's
Plant API).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:   # for the annotations only: any object with these APIs will do
    from rgiwm_control.law import ConventionalController, JointTorqueController
    from rgiwm_sim.plant import Plant

    Law = JointTorqueController | ConventionalController

__all__ = ['LoopAnalysis', 'closed_loop_jacobian', 'analyse', 'run_to']


@dataclass(frozen=True)
class LoopAnalysis:
    """Eigenvalues of the linearised closed loop at one operating point."""

    eigenvalues: np.ndarray
    spectral_radius: float
    #: Slowest/least-damped continuous-equivalent mode: (frequency Hz, damping ratio).
    dominant_mode_hz: float
    dominant_damping: float


def _reduced(plant: Plant, law: Law) -> np.ndarray:
    """Reduced coordinates: torsion angle, both velocities, and the law's state with its
    absolute angles replaced by their one-sample differences (see closed_loop_jacobian)."""
    thm, thl = plant.motor_angle_rad()[0], plant.load_angle_rad()[0]
    g = plant.params.wheels[0].gear_ratio
    st = law.state_vector()
    st[0] = thm - st[0]   # theta_m - thm_prev
    st[2] = thl - st[2]   # theta_l - thl_prev
    return np.concatenate([[thm - g * thl, plant.motor_velocity_radps()[0],
                            plant.load_velocity_radps()[0]], st])


def _expand(plant: Plant, law: Law, x: np.ndarray, load_angle_rad: float, speed_mps: float) -> None:
    g = plant.params.wheels[0].gear_ratio
    thm = x[0] + g * load_angle_rad
    plant.set_state(motor_angle_rad=thm, motor_velocity_radps=x[1],
                    load_angle_rad=load_angle_rad, load_velocity_radps=x[2],
                    vehicle_speed_mps=speed_mps)
    st = np.array(x[3:], dtype=float)
    st[0] = thm - st[0]
    st[2] = load_angle_rad - st[2]
    law.set_state_vector(st)


def run_to(plant: Plant, law: Law, reference_nm_at: Callable[[float], float], t_s: float
           ) -> None:
    """Run the closed loop with exact (unquantised) angles up to time ``t_s``: the operating
    point. ``reference_nm_at(t_s)`` gives the reference; every wheel gets the same command.

    Ends in the loop's own phase: the law has just answered the plant's current state, so
    ``law.tm_prev`` is the command for the coming period (what closed_loop_jacobian applies).
    """
    n_wheels = len(plant.params.wheels)
    out = law.step(plant.motor_angle_rad()[0], plant.load_angle_rad()[0],
                   reference_nm_at(plant.time_s))
    while plant.time_s < t_s - 1e-12:
        plant.step(np.full(n_wheels, out.motor_torque_command_nm))
        out = law.step(plant.motor_angle_rad()[0], plant.load_angle_rad()[0],
                       reference_nm_at(plant.time_s))


def closed_loop_jacobian(plant: Plant, law: Law, reference_nm: float, rel_step: float = 1e-6
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian of one control period of the closed loop at the current state.

    ``plant`` simulates one car whose wheels all get the same command (the symmetric subspace).
    Two exact or near-exact invariances are taken out first, or they would show as eigenvalues
    at 1 that hide the loop's own modes: the absolute angles (turning motor and wheel on by
    g:1 changes nothing; the coordinates are the torsion angle and the law's one-sample angle
    differences) and the vehicle speed, an uncontrolled integrator 50 times slower than the
    wheel (held at its operating value, as a parameter). Returns (J, x0) in those coordinates:
    [dtheta, omega_m, omega_l, law state...].
    """
    x0 = _reduced(plant, law)
    load0 = plant.load_angle_rad()[0]
    speed0 = plant.vehicle_speed_mps()
    n_wheels = len(plant.params.wheels)
    tm0 = law.tm_prev

    def f(x: np.ndarray) -> np.ndarray:
        _expand(plant, law, x, load0, speed0)
        # The command in force over the period is the law's last output (one-sample delay).
        plant.step(np.full(n_wheels, law.tm_prev))
        law.step(plant.motor_angle_rad()[0], plant.load_angle_rad()[0], reference_nm)
        return _reduced(plant, law)

    f(x0)  # warm the plant's implicit-solver guess at x0
    n = len(x0)
    jac = np.empty((n, n))
    for i in range(n):
        h = rel_step * max(1.0, abs(x0[i]))
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        jac[:, i] = (f(xp) - f(xm)) / (2.0 * h)
    _expand(plant, law, x0, load0, speed0)
    law.tm_prev = tm0
    return jac, x0


def analyse(jac: np.ndarray, control_period_s: float) -> LoopAnalysis:
    """Eigenvalues, spectral radius and the least-damped mode of a closed-loop Jacobian."""
    eig = np.linalg.eigvals(jac)
    radius = float(np.max(np.abs(eig)))
    dom = eig[int(np.argmax(np.abs(eig)))]
    s = np.log(complex(dom)) / control_period_s
    wn = abs(s)
    return LoopAnalysis(eigenvalues=eig, spectral_radius=radius,
                        dominant_mode_hz=wn / (2.0 * np.pi),
                        dominant_damping=float(-s.real / wn) if wn > 0 else 1.0)

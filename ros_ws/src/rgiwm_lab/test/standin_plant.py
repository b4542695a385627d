"""A kinematic stand-in for the plant, for the fake car's tests only (not a model of the car).

Each wheel is one rigid inertia ``J`` behind an ideal gear ``g``: omega_m += T/J * dt,
theta_m += omega_m * dt (semi-implicit Euler), theta_l = theta_m / g; both read by 20-bit
encoders (truncation to 2 pi / 2^20). After n steps at constant torque T from rest:
theta_m = (T/J) dt^2 n (n + 1) / 2, which the tests check against.
"""

import math

import numpy as np

J_KGM2 = 0.3
GEAR = 4.1739
Q_RAD = 2.0 * math.pi / float(1 << 20)


class KinematicPlant:
    def __init__(self, period_s, wheels):
        self.dt_s = period_s
        self.n = len(wheels)
        self.omega_radps = np.zeros(self.n)
        self.theta_m_rad = np.zeros(self.n)
        self.steps = 0
        self.torques = []

    @property
    def time_s(self):
        return self.steps * self.dt_s

    def step(self, motor_torque_nm):
        torque = np.asarray(motor_torque_nm, dtype=float)
        if not np.isfinite(torque).all():
            raise ValueError('motor torque must be finite')
        self.torques.append(torque.copy())
        self.omega_radps = self.omega_radps + torque / J_KGM2 * self.dt_s
        self.theta_m_rad = self.theta_m_rad + self.omega_radps * self.dt_s
        self.steps += 1

    def encoder_angles_rad(self):
        return (np.floor(self.theta_m_rad / Q_RAD) * Q_RAD,
                np.floor(self.theta_m_rad / GEAR / Q_RAD) * Q_RAD)


def make_plant(period_s, wheels):
    """plant_factory for the fake car: ``standin_plant:make_plant``."""
    return KinematicPlant(period_s, wheels)

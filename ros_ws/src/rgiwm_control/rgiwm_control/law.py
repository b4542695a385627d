"""Discrete control laws of one rear wheel: the proposed joint-torque control and the baseline.

No ROS import. One call of ``step`` per encoder sample: angles in, one motor-torque command
out. The structure of the proposed law (paper Fig. 5 is not in the text; docs/control.md gives
the reading, why, and the stability analysis):

    w^_m = sQ_v theta_m,  w^_l = sQ_v theta_l                  pseudo-derivatives (Q_wmOB)
    T^s  = Q_RFOB(Tm_prev + Jmn w_R w^_m) - Jmn w_R w^_m        reaction-force observer
                                                               (= Q_RFOB(Tm - Jmn s w^_m))
    dw*_ff = sQ_TsFF zeta_p(Ts*/Kn)                             (11)-(13)
    dw*_fb = C_PI (Q_TsOB Ts* - T^s),  C_PI = Kp + Ki/s         pole placement at 5 Hz
    dw*  = dw*_ff + dw*_fb
    w_m* = dw* + g w^_l                                         (15)
    Tm   = Jmn sQ_wmFF (dw*_ff + g w^_l) + Cp (w_m* - w^_m) + T^s
                                                               minor loop: inverse-model FF of
                                                               the feedforward part of w_m*, P
                                                               feedback, reaction torque
                                                               compensated by the RFOB
    Tm   limited in value and rate; the PI integrator is held while the limit acts against it.

Every continuous first-order block is discretised with the bilinear (Tustin) transform at the
control period: Q(s) = w/(s+w) -> (alpha(1+z^-1))/((1+alpha)+(alpha-1)z^-1), alpha = wT/2, and
sQ(s) likewise; the PI integrator is a backward-Euler sum. Only feedforward paths are ever
differentiated: differentiating a feedback path (the PI output through sQ_TsFF, the "naive"
reading, or through the minor loop's sQ_wmFF) makes the loop unstable or marginal. The first sample initialises the
pseudo-derivatives with zero velocity (no start-up spike).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rgiwm_control.design import ControllerParams, Gains, design

__all__ = ['ControlInputError', 'ControlOutput', 'JointTorqueController', 'ConventionalController',
           'make_controller', 'zeta', 'zeta_p']


class ControlInputError(ValueError):
    """An input of the control law is not a finite number: no command may come of it."""


def zeta(x: float, sigmoid_gain_rad: float, similarity_per_rad: float) -> float:
    """The sigmoid (12) [rad]: Ksig (1/(1+exp(-a x)) - 1/2)."""
    ax = similarity_per_rad * x
    if ax < -700.0:
        return -0.5 * sigmoid_gain_rad
    return sigmoid_gain_rad * (1.0 / (1.0 + math.exp(-ax)) - 0.5)


def zeta_p(x: float, sigmoid_gain_rad: float, similarity_per_rad: float, x1_rad: float,
           zeta_x1_rad: float) -> float:
    """The differentiable approximate inverse deadzone (13) [rad] of x = Ts*/Kn [rad]."""
    if x > x1_rad:
        return x - x1_rad + zeta_x1_rad
    if x < -x1_rad:
        return x + x1_rad - zeta_x1_rad
    return zeta(x, sigmoid_gain_rad, similarity_per_rad)


@dataclass(frozen=True)
class ControlOutput:
    """What one control step produced. NaN where a quantity does not exist for the method."""

    motor_torque_command_nm: float
    motor_torque_unlimited_nm: float
    limited: bool
    reference_nm: float
    joint_torque_reference_filtered_nm: float
    joint_torque_estimate_nm: float
    torsional_velocity_feedforward_radps: float
    torsional_velocity_reference_radps: float
    motor_velocity_reference_radps: float
    motor_velocity_estimate_radps: float
    load_velocity_estimate_radps: float


def _lpf_coeffs(w: float, t: float) -> tuple[float, float]:
    """Tustin Q(s) = w/(s+w): y = b (u + u_prev) - a y_prev; returns (b, a)."""
    alpha = 0.5 * w * t
    return alpha / (1.0 + alpha), (alpha - 1.0) / (1.0 + alpha)


def _dlpf_coeffs(w: float, t: float) -> tuple[float, float]:
    """Tustin sQ(s) = w s/(s+w): y = b (u - u_prev) - a y_prev; returns (b, a)."""
    alpha = 0.5 * w * t
    return w / (1.0 + alpha), (alpha - 1.0) / (1.0 + alpha)


_NAN = float('nan')


class _Base:
    """Shared by both methods: velocity estimates, limits, state vector for analysis."""

    #: Names of the internal state, in the order of state_vector().
    STATE = ('thm_prev', 'wm_hat', 'thl_prev', 'wl_hat', 'tm_prev')

    def __init__(self, params: ControllerParams, gains: Gains | None = None):
        self.params = params
        self.gains = gains if gains is not None else design(params)
        t = params.control_period_s
        self._bv, self._av = _dlpf_coeffs(self.gains.w_velocity_radps, t)
        self._tm_max = params.motor_torque_limit_nm
        self._dtm_max = params.motor_torque_rate_limit_nm_per_s * t
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next sample is the first one."""
        self._started = False
        for name in self.STATE:
            setattr(self, name, 0.0)

    def state_vector(self) -> list[float]:
        """The internal state (for linear analysis and tests)."""
        return [getattr(self, name) for name in self.STATE]

    def set_state_vector(self, values) -> None:
        """Overwrite the internal state (inverse of state_vector); marks the law as started."""
        for name, value in zip(self.STATE, values, strict=True):
            setattr(self, name, float(value))
        self._started = True

    def _velocities(self, thm: float, thl: float) -> None:
        if not self._started:
            self.thm_prev, self.thl_prev = thm, thl
            self._started = True
        self.wm_hat = self._bv * (thm - self.thm_prev) - self._av * self.wm_hat
        self.wl_hat = self._bv * (thl - self.thl_prev) - self._av * self.wl_hat
        self.thm_prev, self.thl_prev = thm, thl

    def _limit(self, tm: float) -> float:
        lo = max(-self._tm_max, self.tm_prev - self._dtm_max)
        hi = min(self._tm_max, self.tm_prev + self._dtm_max)
        return min(max(tm, lo), hi)

    @staticmethod
    def _check(theta_m_rad: float, theta_l_rad: float, reference_nm: float) -> None:
        if not (math.isfinite(theta_m_rad) and math.isfinite(theta_l_rad)
                and math.isfinite(reference_nm)):
            raise ControlInputError(
                f'non-finite input: theta_m={theta_m_rad!r} rad, theta_l={theta_l_rad!r} rad, '
                f'reference={reference_nm!r} N m')


class ConventionalController(_Base):
    """Paper IV-A: the motor-torque reference is applied directly (limits still apply)."""

    def step(self, theta_m_rad: float, theta_l_rad: float, reference_nm: float) -> ControlOutput:
        """One control period: encoder angles [rad] and the motor-torque reference Tm* [N m].

        Raises ControlInputError (state untouched) for a non-finite input.
        """
        self._check(theta_m_rad, theta_l_rad, reference_nm)
        self._velocities(theta_m_rad, theta_l_rad)
        tm = self._limit(reference_nm)
        self.tm_prev = tm
        return ControlOutput(tm, reference_nm, tm != reference_nm, reference_nm, _NAN, _NAN,
                             _NAN, _NAN, _NAN, self.wm_hat, self.wl_hat)


class JointTorqueController(_Base):
    """Paper sec. III: joint-torque control with the load-side encoder (see module doc)."""

    STATE = _Base.STATE + ('rfob_u_prev', 'rfob_y', 'ref_u_prev', 'ref_y', 'ff_u_prev', 'ff_y',
                           'integral', 'wmff_u_prev', 'wmff_y')

    def __init__(self, params: ControllerParams, gains: Gains | None = None,
                 differentiate_feedback: bool = False):
        """``differentiate_feedback`` builds the *naive* reading of Fig. 5 that applies
        s Q_TsFF to the PI output as well; it exists only to show that it is unstable."""
        super().__init__(params, gains)
        g, t = self.gains, params.control_period_s
        self._brf, self._arf = _lpf_coeffs(g.w_rfob_radps, t)
        self._bref, self._aref = _lpf_coeffs(g.w_ts_ob_radps, t)
        self._bff, self._aff = _dlpf_coeffs(g.w_ts_ff_radps, t)
        self._bwf, self._awf = _dlpf_coeffs(g.w_wm_ff_radps, t)
        self._jmn = params.nominal_motor_inertia_kgm2
        self._kn = params.nominal_joint_stiffness_nm_per_rad
        self._gn = params.nominal_gear_ratio
        self._jw = self._jmn * g.w_rfob_radps
        self._ki_t = g.ki_radps2_per_nm * t
        self._naive = differentiate_feedback
        self._compensate = params.reaction_torque_compensation

    def reset(self) -> None:  # noqa: D102
        super().reset()
        self._ff_started = False

    def set_state_vector(self, values) -> None:  # noqa: D102
        super().set_state_vector(values)
        self._ff_started = True

    def step(self, theta_m_rad: float, theta_l_rad: float, reference_nm: float) -> ControlOutput:
        """One control period: encoder angles [rad] and the joint-torque reference Ts* [N m].

        Raises ControlInputError (state untouched) for a non-finite input.
        """
        self._check(theta_m_rad, theta_l_rad, reference_nm)
        g = self.gains
        self._velocities(theta_m_rad, theta_l_rad)
        wm, wl = self.wm_hat, self.wl_hat
        # Reaction-force observer: T^s = Q_RFOB(Tm - Jmn s w^_m), with the torque applied over
        # the period that just ended.
        u = self.tm_prev + self._jw * wm
        self.rfob_y = self._brf * (u + self.rfob_u_prev) - self._arf * self.rfob_y
        self.rfob_u_prev = u
        ts_hat = self.rfob_y - self._jw * wm
        # Reference through Q_TsOB, so that it carries the estimator's delay.
        self.ref_y = self._bref * (reference_nm + self.ref_u_prev) - self._aref * self.ref_y
        self.ref_u_prev = reference_nm
        ts_ref_f = self.ref_y
        error = ts_ref_f - ts_hat
        # PI (backward-Euler integral); the integral is committed after the limit check.
        integral = self.integral + self._ki_t * error
        fb = g.kp_radps_per_nm * error + integral
        # Feedforward (11): s Q_TsFF zeta_p(Ts*/Kn); the naive reading differentiates fb too.
        x = zeta_p(reference_nm / self._kn, self.params.sigmoid_gain_rad,
                   self.params.sigmoid_similarity_per_rad, g.x1_rad, g.zeta_x1_rad)
        if self._naive:
            x += fb
        if not self._ff_started:
            self.ff_u_prev = x
            self._ff_started = True
        self.ff_y = self._bff * (x - self.ff_u_prev) - self._aff * self.ff_y
        self.ff_u_prev = x
        dw_ff = self.ff_y
        dw_ref = dw_ff if self._naive else dw_ff + fb
        wm_ref = dw_ref + self._gn * wl                                        # (15)
        # Minor loop. The inverse-model feedforward Jmn s Q_wmFF acts on the part of w_m* that
        # is not torque feedback (dw*_ff + g w^_l): differentiating the PI output here too
        # closes a fast loop T^s -> Kp -> Jmn s -> Tm -> T^s of gain ~Kp Jmn w_wmFF = 10 that
        # leaves a 15.7 Hz mode undamped (docs/control.md, analysis.py).
        ff_in = dw_ff + self._gn * wl
        self.wmff_y = self._bwf * (ff_in - self.wmff_u_prev) - self._awf * self.wmff_y
        self.wmff_u_prev = ff_in
        tm_unlimited = (self._jmn * self.wmff_y
                        + g.cp_nm_per_radps * (wm_ref - wm)
                        + (ts_hat if self._compensate else 0.0))
        tm = self._limit(tm_unlimited)
        limited = tm != tm_unlimited
        # Anti-windup: hold the integral while the limit acts against the error's push.
        if not (limited and (tm_unlimited - tm) * error > 0.0):
            self.integral = integral
        self.tm_prev = tm
        return ControlOutput(tm, tm_unlimited, limited, reference_nm, ts_ref_f, ts_hat, dw_ff,
                             dw_ref, wm_ref, wm, wl)


def make_controller(params: ControllerParams):
    """The controller of ``params.method``."""
    if params.method == 'proposed':
        return JointTorqueController(params)
    return ConventionalController(params)

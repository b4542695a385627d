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

import numpy as np
from numba import njit

from rgiwm_control.design import ControllerParams, Gains, design

__all__ = ['ControlInputError', 'ControlOutput', 'JointTorqueController', 'ConventionalController',
           'law_step', 'coefficients', 'N_STATE', 'N_OUT', 'STATE_NAMES',
           'make_controller', 'zeta', 'zeta_p']


class ControlInputError(ValueError):
    """An input of the control law is not a finite number: no command may come of it."""


@njit(cache=True)
def zeta(x: float, sigmoid_gain_rad: float, similarity_per_rad: float) -> float:
    """The sigmoid (12) [rad]: Ksig (1/(1+exp(-a x)) - 1/2)."""
    ax = similarity_per_rad * x
    if ax < -700.0:
        return -0.5 * sigmoid_gain_rad
    return sigmoid_gain_rad * (1.0 / (1.0 + math.exp(-ax)) - 0.5)


@njit(cache=True)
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




# Packed coefficients (built once by _coefficients), state and output of the kernel.
(C_PROPOSED, C_BV, C_AV, C_TMMAX, C_DTMMAX, C_BRF, C_ARF, C_BREF, C_AREF, C_BFF, C_AFF, C_BWF,
 C_AWF, C_JMN, C_KN, C_GN, C_JW, C_KP, C_KI_T, C_CP, C_KSIG, C_A, C_X1, C_ZX1, C_COMP,
 C_NAIVE) = range(26)
N_COEF = 26
STATE_NAMES = ('thm_prev', 'wm_hat', 'thl_prev', 'wl_hat', 'tm_prev', 'rfob_u_prev', 'rfob_y',
               'ref_u_prev', 'ref_y', 'ff_u_prev', 'ff_y', 'integral', 'wmff_u_prev', 'wmff_y')
(X_THM, X_WM, X_THL, X_WL, X_TM, X_RFU, X_RFY, X_REFU, X_REFY, X_FFU, X_FFY, X_INT, X_WFU,
 X_WFY, X_STARTED, X_FF_STARTED) = range(16)
N_STATE = 16
N_OUT = 11   # the fields of ControlOutput, in order


def coefficients(params: ControllerParams, gains: Gains | None = None,
                 differentiate_feedback: bool = False) -> np.ndarray:
    """The kernel's coefficient vector for ``params`` (gains from the design rules)."""
    g = gains if gains is not None else design(params)
    t = params.control_period_s
    c = np.zeros(N_COEF)
    c[C_PROPOSED] = 1.0 if params.method == 'proposed' else 0.0
    c[C_BV], c[C_AV] = _dlpf_coeffs(g.w_velocity_radps, t)
    c[C_TMMAX] = params.motor_torque_limit_nm
    c[C_DTMMAX] = params.motor_torque_rate_limit_nm_per_s * t
    c[C_BRF], c[C_ARF] = _lpf_coeffs(g.w_rfob_radps, t)
    c[C_BREF], c[C_AREF] = _lpf_coeffs(g.w_ts_ob_radps, t)
    c[C_BFF], c[C_AFF] = _dlpf_coeffs(g.w_ts_ff_radps, t)
    c[C_BWF], c[C_AWF] = _dlpf_coeffs(g.w_wm_ff_radps, t)
    c[C_JMN] = params.nominal_motor_inertia_kgm2
    c[C_KN] = params.nominal_joint_stiffness_nm_per_rad
    c[C_GN] = params.nominal_gear_ratio
    c[C_JW] = params.nominal_motor_inertia_kgm2 * g.w_rfob_radps
    c[C_KP] = g.kp_radps_per_nm
    c[C_KI_T] = g.ki_radps2_per_nm * t
    c[C_CP] = g.cp_nm_per_radps
    c[C_KSIG] = params.sigmoid_gain_rad
    c[C_A] = params.sigmoid_similarity_per_rad
    c[C_X1] = g.x1_rad
    c[C_ZX1] = g.zeta_x1_rad
    c[C_COMP] = 1.0 if params.reaction_torque_compensation else 0.0
    c[C_NAIVE] = 1.0 if differentiate_feedback else 0.0
    return c


@njit(cache=True)
def law_step(c, x, theta_m_rad, theta_l_rad, reference_nm, out):
    """One control period of either method (see the module doc): updates the state ``x`` and
    writes the ControlOutput fields into ``out``. Inputs must be finite (checked by callers).
    """
    # Pseudo-derivatives: motor and load angular velocities.
    if x[X_STARTED] == 0.0:
        x[X_THM] = theta_m_rad
        x[X_THL] = theta_l_rad
        x[X_STARTED] = 1.0
    wm = c[C_BV] * (theta_m_rad - x[X_THM]) - c[C_AV] * x[X_WM]
    wl = c[C_BV] * (theta_l_rad - x[X_THL]) - c[C_AV] * x[X_WL]
    x[X_WM] = wm
    x[X_WL] = wl
    x[X_THM] = theta_m_rad
    x[X_THL] = theta_l_rad
    lo = max(-c[C_TMMAX], x[X_TM] - c[C_DTMMAX])
    hi = min(c[C_TMMAX], x[X_TM] + c[C_DTMMAX])
    nan = math.nan
    if c[C_PROPOSED] == 0.0:
        # Conventional: the motor-torque reference, limited.
        tm = min(max(reference_nm, lo), hi)
        x[X_TM] = tm
        out[0] = tm
        out[1] = reference_nm
        out[2] = 1.0 if tm != reference_nm else 0.0
        out[3] = reference_nm
        out[4] = nan
        out[5] = nan
        out[6] = nan
        out[7] = nan
        out[8] = nan
        out[9] = wm
        out[10] = wl
        return
    # Reaction-force observer: T^s = Q_RFOB(Tm - Jmn s w^_m), with the torque applied over the
    # period that just ended.
    u = x[X_TM] + c[C_JW] * wm
    x[X_RFY] = c[C_BRF] * (u + x[X_RFU]) - c[C_ARF] * x[X_RFY]
    x[X_RFU] = u
    ts_hat = x[X_RFY] - c[C_JW] * wm
    # Reference through Q_TsOB, so that it carries the estimator's delay.
    x[X_REFY] = c[C_BREF] * (reference_nm + x[X_REFU]) - c[C_AREF] * x[X_REFY]
    x[X_REFU] = reference_nm
    ts_ref_f = x[X_REFY]
    error = ts_ref_f - ts_hat
    # PI (backward-Euler integral); the integral is committed after the limit check.
    integral = x[X_INT] + c[C_KI_T] * error
    fb = c[C_KP] * error + integral
    # Feedforward (11): s Q_TsFF zeta_p(Ts*/Kn); the naive reading differentiates fb too.
    xin = zeta_p(reference_nm / c[C_KN], c[C_KSIG], c[C_A], c[C_X1], c[C_ZX1])
    naive = c[C_NAIVE] != 0.0
    if naive:
        xin += fb
    if x[X_FF_STARTED] == 0.0:
        x[X_FFU] = xin
        x[X_FF_STARTED] = 1.0
    x[X_FFY] = c[C_BFF] * (xin - x[X_FFU]) - c[C_AFF] * x[X_FFY]
    x[X_FFU] = xin
    dw_ff = x[X_FFY]
    dw_ref = dw_ff if naive else dw_ff + fb
    wm_ref = dw_ref + c[C_GN] * wl                                             # (15)
    # Minor loop. The inverse-model feedforward Jmn s Q_wmFF acts on the part of w_m* that is
    # not torque feedback (dw*_ff + g w^_l): differentiating the PI output here too closes a
    # fast loop T^s -> Kp -> Jmn s -> Tm -> T^s of gain ~Kp Jmn w_wmFF = 10 that leaves a
    # 15.7 Hz mode undamped (docs/control.md, analysis.py).
    ff_in = dw_ff + c[C_GN] * wl
    x[X_WFY] = c[C_BWF] * (ff_in - x[X_WFU]) - c[C_AWF] * x[X_WFY]
    x[X_WFU] = ff_in
    tm_unlimited = c[C_JMN] * x[X_WFY] + c[C_CP] * (wm_ref - wm)
    if c[C_COMP] != 0.0:
        tm_unlimited += ts_hat
    tm = min(max(tm_unlimited, lo), hi)
    limited = tm != tm_unlimited
    # Anti-windup: hold the integral while the limit acts against the error's push.
    if not (limited and (tm_unlimited - tm) * error > 0.0):
        x[X_INT] = integral
    x[X_TM] = tm
    out[0] = tm
    out[1] = tm_unlimited
    out[2] = 1.0 if limited else 0.0
    out[3] = reference_nm
    out[4] = ts_ref_f
    out[5] = ts_hat
    out[6] = dw_ff
    out[7] = dw_ref
    out[8] = wm_ref
    out[9] = wm
    out[10] = wl


class _Law:
    """Python face of ``law_step`` for one wheel: checks inputs, keeps the state."""

    #: Names of the internal state, in the order of state_vector().
    STATE: tuple[str, ...] = STATE_NAMES

    def __init__(self, params: ControllerParams, gains: Gains | None = None,
                 differentiate_feedback: bool = False):
        self.params = params
        self.gains = gains if gains is not None else design(params)
        self.coefficients = coefficients(params, self.gains, differentiate_feedback)
        self._x = np.zeros(N_STATE)
        self._out = np.zeros(N_OUT)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next sample is the first one."""
        self._x[:] = 0.0

    def state_vector(self) -> list[float]:
        """The internal state (for linear analysis and tests)."""
        return [float(self._x[STATE_NAMES.index(name)]) for name in self.STATE]

    def set_state_vector(self, values) -> None:
        """Overwrite the internal state (inverse of state_vector); marks the law as started."""
        values = list(values)
        if len(values) != len(self.STATE):
            raise ValueError(f'{len(values)} values for {len(self.STATE)} state variables')
        for name, value in zip(self.STATE, values):
            self._x[STATE_NAMES.index(name)] = float(value)
        self._x[X_STARTED] = 1.0
        self._x[X_FF_STARTED] = 1.0

    @property
    def tm_prev(self) -> float:
        """The last motor-torque command [N m] (applied over the current period)."""
        return float(self._x[X_TM])

    @tm_prev.setter
    def tm_prev(self, value: float) -> None:
        self._x[X_TM] = float(value)

    @property
    def integral(self) -> float:
        """The PI integral [rad/s] (proposed method)."""
        return float(self._x[X_INT])

    def step(self, theta_m_rad: float, theta_l_rad: float, reference_nm: float) -> ControlOutput:
        """One control period: encoder angles [rad] and the reference [N m] (joint torque Ts*
        for the proposed method, motor torque Tm* for the conventional one).

        Raises ControlInputError, with the state untouched, for a non-finite input.
        """
        if not (math.isfinite(theta_m_rad) and math.isfinite(theta_l_rad)
                and math.isfinite(reference_nm)):
            raise ControlInputError(
                f'non-finite input: theta_m={theta_m_rad!r} rad, theta_l={theta_l_rad!r} rad, '
                f'reference={reference_nm!r} N m')
        o = self._out
        law_step(self.coefficients, self._x, theta_m_rad, theta_l_rad, reference_nm, o)
        return ControlOutput(float(o[0]), float(o[1]), bool(o[2]), float(o[3]), float(o[4]),
                             float(o[5]), float(o[6]), float(o[7]), float(o[8]), float(o[9]),
                             float(o[10]))


class ConventionalController(_Law):
    """Paper IV-A: the motor-torque reference is applied directly (limits still apply)."""

    STATE = STATE_NAMES[:5]

    def __init__(self, params: ControllerParams, gains: Gains | None = None):
        if params.method != 'conventional':
            params = _replace_method(params, 'conventional')
        super().__init__(params, gains)


class JointTorqueController(_Law):
    """Paper sec. III: joint-torque control with the load-side encoder (see module doc)."""

    def __init__(self, params: ControllerParams, gains: Gains | None = None,
                 differentiate_feedback: bool = False):
        """``differentiate_feedback`` builds the *naive* reading of Fig. 5 that applies
        s Q_TsFF to the PI output as well; it exists only to show that it is unstable."""
        if params.method != 'proposed':
            params = _replace_method(params, 'proposed')
        super().__init__(params, gains, differentiate_feedback)


def _replace_method(params: ControllerParams, method: str) -> ControllerParams:
    import dataclasses
    return dataclasses.replace(params, method=method)


def make_controller(params: ControllerParams):
    """The controller of ``params.method``."""
    if params.method == 'proposed':
        return JointTorqueController(params)
    return ConventionalController(params)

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
reading, or through the minor loop's sQ_wmFF) makes the loop unstable or marginal. The first
sample initialises the pseudo-derivatives with zero velocity (no start-up spike).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from rgiwm_common.layout import FieldLayout

from rgiwm_control.design import ControllerParams, Gains, design

__all__ = ['ControlInputError', 'ControlOutput', 'JointTorqueController', 'ConventionalController',
           'law_step', 'coefficients', 'COEF_LAYOUT', 'STATE_LAYOUT', 'OUT_LAYOUT', 'N_STATE',
           'N_OUT', 'STATE_NAMES', 'O_TM', 'O_TS_HAT',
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


# The kernel's three vectors, each declared once (rgiwm_common.layout): the coefficients
# (built once per controller by ``coefficients``), the state, and the outputs.
COEF_LAYOUT = FieldLayout(
    'proposed',                       # 1.0 = proposed method, 0.0 = conventional
    'b_velocity', 'a_velocity',       # sQ_wmOB: pseudo-derivative of both encoder angles
    'tm_max_nm', 'dtm_max_nm',        # |Tm| limit, |dTm| per period
    'b_rfob', 'a_rfob',               # Q_RFOB
    'b_ref', 'a_ref',                 # Q_TsOB on the reference
    'b_ff', 'a_ff',                   # sQ_TsFF
    'b_wmff', 'a_wmff',               # sQ_wmFF
    'jmn_kgm2', 'kn_nm_per_rad', 'gn',
    'jmn_w_rfob',                     # Jmn w_RFOB [N m s/rad]
    'kp_radps_per_nm', 'ki_t_radps_per_nm',   # PI: Kp and Ki T
    'cp_nm_per_radps',
    'ksig_rad', 'a_per_rad', 'x1_rad', 'zeta_x1_rad',
    'compensate',                     # 1.0 = add the RFOB estimate to Tm
    'naive',                          # 1.0 = the unstable reading (PI output differentiated)
)
(C_PROPOSED, C_BV, C_AV, C_TMMAX, C_DTMMAX, C_BRF, C_ARF, C_BREF, C_AREF, C_BFF, C_AFF, C_BWF,
 C_AWF, C_JMN, C_KN, C_GN, C_JW, C_KP, C_KI_T, C_CP, C_KSIG, C_A, C_X1, C_ZX1, C_COMP,
 C_NAIVE) = COEF_LAYOUT.indices(COEF_LAYOUT.names)
N_COEF = COEF_LAYOUT.size

#: The state; the last two slots are flags (first sample seen), not dynamic state.
STATE_LAYOUT = FieldLayout(
    'thm_prev', 'wm_hat', 'thl_prev', 'wl_hat', 'tm_prev', 'rfob_u_prev', 'rfob_y',
    'ref_u_prev', 'ref_y', 'ff_u_prev', 'ff_y', 'integral', 'wmff_u_prev', 'wmff_y',
    'started', 'ff_started')
(X_THM, X_WM, X_THL, X_WL, X_TM, X_RFU, X_RFY, X_REFU, X_REFY, X_FFU, X_FFY, X_INT, X_WFU,
 X_WFY, X_STARTED, X_FF_STARTED) = STATE_LAYOUT.indices(STATE_LAYOUT.names)
N_STATE = STATE_LAYOUT.size
#: The dynamic state (what linear analysis perturbs): every slot but the two flags.
STATE_NAMES = STATE_LAYOUT.names[:X_STARTED]

#: The outputs: the fields of ControlOutput, in order.
OUT_LAYOUT = FieldLayout(*(f.name for f in dataclasses.fields(ControlOutput)))
(O_TM, O_TM_UNLIMITED, O_LIMITED, O_REF, O_REF_FILTERED, O_TS_HAT, O_DW_FF, O_DW_REF, O_WM_REF,
 O_WM_HAT, O_WL_HAT) = OUT_LAYOUT.indices(OUT_LAYOUT.names)
N_OUT = OUT_LAYOUT.size


def coefficients(params: ControllerParams, gains: Gains | None = None,
                 differentiate_feedback: bool = False) -> np.ndarray:
    """The kernel's coefficient vector for ``params`` (gains from the design rules)."""
    g = gains if gains is not None else design(params)
    t = params.control_period_s
    c: dict[str, float] = {
        'proposed': 1.0 if params.method == 'proposed' else 0.0,
        'tm_max_nm': params.motor_torque_limit_nm,
        'dtm_max_nm': params.motor_torque_rate_limit_nm_per_s * t,
        'jmn_kgm2': params.nominal_motor_inertia_kgm2,
        'kn_nm_per_rad': params.nominal_joint_stiffness_nm_per_rad,
        'gn': params.nominal_gear_ratio,
        'jmn_w_rfob': params.nominal_motor_inertia_kgm2 * g.w_rfob_radps,
        'kp_radps_per_nm': g.kp_radps_per_nm,
        'ki_t_radps_per_nm': g.ki_radps2_per_nm * t,
        'cp_nm_per_radps': g.cp_nm_per_radps,
        'ksig_rad': params.sigmoid_gain_rad,
        'a_per_rad': params.sigmoid_similarity_per_rad,
        'x1_rad': g.x1_rad,
        'zeta_x1_rad': g.zeta_x1_rad,
        'compensate': 1.0 if params.reaction_torque_compensation else 0.0,
        'naive': 1.0 if differentiate_feedback else 0.0,
    }
    c['b_velocity'], c['a_velocity'] = _dlpf_coeffs(g.w_velocity_radps, t)
    c['b_rfob'], c['a_rfob'] = _lpf_coeffs(g.w_rfob_radps, t)
    c['b_ref'], c['a_ref'] = _lpf_coeffs(g.w_ts_ob_radps, t)
    c['b_ff'], c['a_ff'] = _dlpf_coeffs(g.w_ts_ff_radps, t)
    c['b_wmff'], c['a_wmff'] = _dlpf_coeffs(g.w_wm_ff_radps, t)
    return COEF_LAYOUT.pack(c)


@njit(cache=True, inline='always')
def _lpf(x, i_u, i_y, b, a, u):
    """One Tustin step of Q(s) (coefficients from _lpf_coeffs) with its input and output
    memory in x[i_u], x[i_y]; returns the new output."""
    y = b * (u + x[i_u]) - a * x[i_y]
    x[i_y] = y
    x[i_u] = u
    return y


@njit(cache=True, inline='always')
def _dlpf(x, i_u, i_y, b, a, u):
    """One Tustin step of sQ(s) (coefficients from _dlpf_coeffs), memory as in _lpf."""
    y = b * (u - x[i_u]) - a * x[i_y]
    x[i_y] = y
    x[i_u] = u
    return y


@njit(cache=True)
def law_step(c, x, theta_m_rad, theta_l_rad, reference_nm, out):
    """One control period of either method (see the module doc): updates the state ``x``
    (STATE_LAYOUT) and writes the outputs (OUT_LAYOUT) into ``out``, with the coefficients
    ``c`` (COEF_LAYOUT). Inputs must be finite (checked by callers).

    Types (a numba kernel: annotations stay out of the signature): c float64[N_COEF], x
    float64[N_STATE] (updated in place), theta_m_rad, theta_l_rad [rad] and reference_nm [N m]
    float, out float64[N_OUT] (written); returns None.
    """
    # Pseudo-derivatives: motor and load angular velocities.
    if x[X_STARTED] == 0.0:
        x[X_THM] = theta_m_rad
        x[X_THL] = theta_l_rad
        x[X_STARTED] = 1.0
    wm = _dlpf(x, X_THM, X_WM, c[C_BV], c[C_AV], theta_m_rad)
    wl = _dlpf(x, X_THL, X_WL, c[C_BV], c[C_AV], theta_l_rad)
    lo = max(-c[C_TMMAX], x[X_TM] - c[C_DTMMAX])
    hi = min(c[C_TMMAX], x[X_TM] + c[C_DTMMAX])
    out[O_REF] = reference_nm
    out[O_WM_HAT] = wm
    out[O_WL_HAT] = wl
    if c[C_PROPOSED] == 0.0:
        # Conventional: the motor-torque reference, limited.
        tm = min(max(reference_nm, lo), hi)
        x[X_TM] = tm
        out[O_TM] = tm
        out[O_TM_UNLIMITED] = reference_nm
        out[O_LIMITED] = 1.0 if tm != reference_nm else 0.0
        nan = math.nan
        out[O_REF_FILTERED] = nan
        out[O_TS_HAT] = nan
        out[O_DW_FF] = nan
        out[O_DW_REF] = nan
        out[O_WM_REF] = nan
        return
    # Reaction-force observer: T^s = Q_RFOB(Tm - Jmn s w^_m), with the torque applied over the
    # period that just ended.
    ts_hat = _lpf(x, X_RFU, X_RFY, c[C_BRF], c[C_ARF], x[X_TM] + c[C_JW] * wm) - c[C_JW] * wm
    # Reference through Q_TsOB, so that it carries the estimator's delay.
    ts_ref_f = _lpf(x, X_REFU, X_REFY, c[C_BREF], c[C_AREF], reference_nm)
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
    dw_ff = _dlpf(x, X_FFU, X_FFY, c[C_BFF], c[C_AFF], xin)
    dw_ref = dw_ff if naive else dw_ff + fb
    wm_ref = dw_ref + c[C_GN] * wl                                             # (15)
    # Minor loop. The inverse-model feedforward Jmn s Q_wmFF acts on the part of w_m* that is
    # not torque feedback (dw*_ff + g w^_l): differentiating the PI output here too closes a
    # fast loop T^s -> Kp -> Jmn s -> Tm -> T^s of gain ~Kp Jmn w_wmFF = 10 that leaves a
    # 15.7 Hz mode undamped (docs/control.md, analysis.py).
    wm_ff = _dlpf(x, X_WFU, X_WFY, c[C_BWF], c[C_AWF], dw_ff + c[C_GN] * wl)
    tm_unlimited = c[C_JMN] * wm_ff + c[C_CP] * (wm_ref - wm)
    if c[C_COMP] != 0.0:
        tm_unlimited += ts_hat
    tm = min(max(tm_unlimited, lo), hi)
    limited = tm != tm_unlimited
    # Anti-windup: hold the integral while the limit acts against the error's push.
    if not (limited and (tm_unlimited - tm) * error > 0.0):
        x[X_INT] = integral
    x[X_TM] = tm
    out[O_TM] = tm
    out[O_TM_UNLIMITED] = tm_unlimited
    out[O_LIMITED] = 1.0 if limited else 0.0
    out[O_REF_FILTERED] = ts_ref_f
    out[O_TS_HAT] = ts_hat
    out[O_DW_FF] = dw_ff
    out[O_DW_REF] = dw_ref
    out[O_WM_REF] = wm_ref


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
        return [float(self._x[STATE_LAYOUT[name]]) for name in self.STATE]

    def set_state_vector(self, values: Sequence[float] | np.ndarray) -> None:
        """Overwrite the internal state (inverse of state_vector); marks the law as started."""
        values = list(values)
        if len(values) != len(self.STATE):
            raise ValueError(f'{len(values)} values for {len(self.STATE)} state variables')
        for name, value in zip(self.STATE, values):
            self._x[STATE_LAYOUT[name]] = float(value)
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
        values = o.tolist()
        values[O_LIMITED] = bool(values[O_LIMITED])
        return ControlOutput(*values)


class ConventionalController(_Law):
    """Paper IV-A: the motor-torque reference is applied directly (limits still apply)."""

    STATE = STATE_NAMES[:5]

    def __init__(self, params: ControllerParams, gains: Gains | None = None) -> None:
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
    return dataclasses.replace(params, method=method)


def make_controller(params: ControllerParams) -> JointTorqueController | ConventionalController:
    """The controller of ``params.method``."""
    if params.method == 'proposed':
        return JointTorqueController(params)
    return ConventionalController(params)

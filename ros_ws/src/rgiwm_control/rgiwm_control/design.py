"""Controller parameters and the gains that follow from the paper's design rules. No ROS import.

Design rules (paper sec. III and IV-B, Table III):

- joint-torque PI by pole placement on the plant Ts = Kn/s * dw: the closed loop
  s^2 + Kn Kp s + Kn Ki has a double pole at -w_pi, w_pi = 2 pi f_pi (f_pi = 5 Hz), so
  Kp = 2 w_pi / Kn [rad/s per N m] and Ki = w_pi^2 / Kn [rad/s^2 per N m];
- the approximate inverse deadzone (12)-(13): x1 where the sigmoid's slope is one,
  zeta'(x) = Ksig a s(1-s) = 1 with s = 1/(1+exp(-a x)), so s1 = (1 + sqrt(1 - 4/(Ksig a)))/2 and
  x1 = ln(s1/(1-s1))/a (needs Ksig a > 4, otherwise the slope never reaches one);
- first-order filters Q(s) = w_c/(s + w_c) at the cut-off frequencies of Table III;
- the motor-velocity P gain Cp of Table III (its loop bandwidth Cp/Jmn is reported).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from rgiwm_common import ParameterError, build_dataclass, flatten, read_ros_parameters
from rgiwm_common.batch import RECORDER_BATCH_STEPS_BOUNDS
from rgiwm_common.plant_params import WheelParams

__all__ = ['ControllerParams', 'Gains', 'design', 'sigmoid_x1', 'load_controller_params', 'METHODS',
           'ControllerNodeSettings', 'load_controller_node_settings']

METHODS = ('proposed', 'conventional')
#: Bounds of the controller's frequencies [Hz]: below the Nyquist frequency of the shortest
#: control period (0.1 ms: 5 kHz); design() checks them against the file's own period.
_FREQUENCY_BOUNDS = {'gt': 0.0, 'max': 5000.0}
#: Largest |Tm| limit [N m]: the largest torque of a command frame (32767 x 0.01 N m,
#: rgiwm_can_bridge.safety.MAX_FRAME_TORQUE_NM, which its test keeps equal).
MAX_MOTOR_TORQUE_NM = 327.67


@dataclass(frozen=True)
class ControllerParams:
    """Parameters of one wheel's controller. Defaults: paper Table III (nominal values)."""

    #: "proposed" joint-torque control (sec. III) or "conventional" motor-torque control (IV-A).
    method: str = field(default='proposed', metadata={'choices': METHODS})
    # Bounds (every number has both ends, checked when the file is read; docs/control.md
    # "Parameter bounds"): the plant's own bounds for the nominal values
    # (rgiwm_common.plant_params), the Nyquist frequency of the shortest control period for
    # the frequencies (design() then checks them against this file's period).
    #: Control period T [s]; the discrete filters are designed for it. 0.1..100 ms, the
    #: plant's bounds (the launcher checks that both are equal).
    control_period_s: float = field(default=1e-3, metadata={'min': 1e-4, 'max': 0.1})
    #: Jmn [kg m^2], (0, 10] as the plant's Jm.
    nominal_motor_inertia_kgm2: float = field(default=0.3, metadata={'gt': 0.0, 'max': 10.0})
    #: Kn [N m/rad], (0, 10^6] as the plant's K.
    nominal_joint_stiffness_nm_per_rad: float = field(default=600.0,
                                                      metadata={'gt': 0.0, 'max': 1e6})
    #: g_n [1], (0, 100] as the plant's g.
    nominal_gear_ratio: float = field(default=4.1739, metadata={'gt': 0.0, 'max': 100.0})
    #: L_n: nominal backlash width, motor side [rad] (Table III: the plant's default,
    #: rgiwm_common.plant_params.WheelParams); the pre-meshing start detects contact at
    #: dtheta <= -L_n/2 + tolerance (rgiwm_control.premesh). The launcher checks it against
    #: the plant's backlash_width_rad.
    nominal_backlash_width_rad: float = field(default=WheelParams.backlash_width_rad,
                                              metadata={'gt': 0.0, 'max': 1.0})
    #: Calibration of the torsion angle from the two absolute encoders [rad]: the value of
    #: theta_m - g_n theta_l in the middle of the gap (0 in the simulator, where theta_m =
    #: theta_l = 0 is the middle; on a car it is measured once, see docs/control.md).
    torsion_angle_offset_rad: float = field(default=0.0, metadata={'min': -100.0, 'max': 100.0})
    #: Cp: P gain of the motor angular-velocity minor loop [N m per rad/s] (Table III: 10);
    #: (0, 1000]: the loop's bandwidth Cp/Jmn is 33 rad/s with Table III, 3300 rad/s (above the
    #: Nyquist frequency of a 1 ms period) at 1000.
    motor_velocity_p_gain_nm_per_radps: float = field(default=10.0,
                                                      metadata={'gt': 0.0, 'max': 1000.0})
    #: Double pole of the joint-torque PI loop [Hz] (Table III: 5 Hz).
    joint_torque_pi_pole_hz: float = field(default=5.0, metadata=_FREQUENCY_BOUNDS)
    #: Q_TsOB cut-off [Hz], applied to the joint-torque reference (Table III: 50 Hz).
    joint_torque_reference_filter_hz: float = field(default=50.0, metadata=_FREQUENCY_BOUNDS)
    #: Q_RFOB cut-off [Hz] of the reaction-force observer (Table III: 50 Hz).
    reaction_force_observer_cutoff_hz: float = field(default=50.0, metadata=_FREQUENCY_BOUNDS)
    #: Cut-off [Hz] of the pseudo-derivative that turns encoder angles into angular velocities
    #: (Table III: Q_wmOB, 50 Hz); used for the motor and the load side.
    velocity_filter_cutoff_hz: float = field(default=50.0, metadata=_FREQUENCY_BOUNDS)
    #: Q_TsFF cut-off [Hz], makes s*bl^-1 proper in (11) (Table III: 50 Hz).
    joint_torque_feedforward_filter_hz: float = field(default=50.0, metadata=_FREQUENCY_BOUNDS)
    #: Q_wmFF cut-off [Hz] of the minor loop's inverse-model feedforward Jmn s Q_wmFF w_m*
    #: (Table II names it, Table III gives no value: 50 Hz like the other filters).
    motor_velocity_feedforward_filter_hz: float = field(default=50.0, metadata=_FREQUENCY_BOUNDS)
    #: Ksig of the sigmoid (12) [rad] (Table III: 0.025); (0, 1], the bound of the backlash
    #: width (Ksig is of the order of the half gap).
    sigmoid_gain_rad: float = field(default=0.025, metadata={'gt': 0.0, 'max': 1.0})
    #: a of the sigmoid (12) [1/rad] (Table III: 10000); (0, 10^6]: the sigmoid's width 1/a is
    #: then 1 urad, below one count of a 20-bit encoder (6 urad): a step for the encoders.
    sigmoid_similarity_per_rad: float = field(default=10000.0,
                                              metadata={'gt': 0.0, 'max': 1e6})
    #: Add the RFOB estimate to the motor torque so that the minor loop sees the nominal motor
    #: inertia alone (see docs/control.md: without it the PI plant is not Kn/s).
    reaction_torque_compensation: bool = True
    #: |Tm| limit [N m], both methods; (0, 327.67], the largest torque a command frame
    #: carries (rgiwm_can_bridge.safety.MAX_FRAME_TORQUE_NM; the launcher also checks it
    #: against the bridge's safety.max_abs_torque_nm).
    motor_torque_limit_nm: float = field(default=100.0,
                                         metadata={'gt': 0.0, 'max': MAX_MOTOR_TORQUE_NM})
    #: |dTm/dt| limit [N m/s], both methods; (0, 10^7]: at 10^7 the limit lets 1000 N m pass
    #: within one 0.1 ms period, i.e. it no longer limits anything.
    motor_torque_rate_limit_nm_per_s: float = field(default=100000.0,
                                                    metadata={'gt': 0.0, 'max': 1e7})

    @property
    def nominal_half_backlash_rad(self) -> float:
        """L_n/2 [rad]: the nominal half gap (the pre-meshing's contact threshold)."""
        return 0.5 * self.nominal_backlash_width_rad


@dataclass(frozen=True)
class Gains:
    """Everything the discrete law needs, derived once from ControllerParams by ``design``."""

    kp_radps_per_nm: float
    ki_radps2_per_nm: float
    pi_pole_radps: float
    cp_nm_per_radps: float
    motor_velocity_loop_bandwidth_radps: float
    x1_rad: float
    zeta_x1_rad: float
    w_ts_ob_radps: float
    w_rfob_radps: float
    w_velocity_radps: float
    w_ts_ff_radps: float
    w_wm_ff_radps: float


def sigmoid_x1(sigmoid_gain_rad: float, similarity_per_rad: float) -> float:
    """x1 [rad] where zeta'(x) = 1 for the sigmoid (12)."""
    c = sigmoid_gain_rad * similarity_per_rad
    if c <= 4.0:
        raise ParameterError(
            f'sigmoid_gain_rad * sigmoid_similarity_per_rad = {c:g} <= 4: the sigmoid slope never '
            'reaches 1, so x1 of eq. (13) does not exist')
    s1 = 0.5 * (1.0 + math.sqrt(1.0 - 4.0 / c))
    return math.log(s1 / (1.0 - s1)) / similarity_per_rad


def design(p: ControllerParams) -> Gains:
    """Gains of the paper's design rules for the parameters ``p``."""
    w_pi = 2.0 * math.pi * p.joint_torque_pi_pole_hz
    kn = p.nominal_joint_stiffness_nm_per_rad
    x1 = sigmoid_x1(p.sigmoid_gain_rad, p.sigmoid_similarity_per_rad)
    zeta_x1 = p.sigmoid_gain_rad * (1.0 / (1.0 + math.exp(-p.sigmoid_similarity_per_rad * x1))
                                    - 0.5)
    nyquist = 0.5 / p.control_period_s
    for name in ('joint_torque_reference_filter_hz', 'reaction_force_observer_cutoff_hz',
                 'velocity_filter_cutoff_hz', 'joint_torque_feedforward_filter_hz',
                 'motor_velocity_feedforward_filter_hz', 'joint_torque_pi_pole_hz'):
        if getattr(p, name) >= nyquist:
            raise ParameterError(f'{name}: {getattr(p, name)} Hz is not below the Nyquist '
                                 f'frequency {nyquist:g} Hz of the control period')
    two_pi = 2.0 * math.pi
    return Gains(
        kp_radps_per_nm=2.0 * w_pi / kn,
        ki_radps2_per_nm=w_pi * w_pi / kn,
        pi_pole_radps=w_pi,
        cp_nm_per_radps=p.motor_velocity_p_gain_nm_per_radps,
        motor_velocity_loop_bandwidth_radps=p.motor_velocity_p_gain_nm_per_radps
        / p.nominal_motor_inertia_kgm2,
        x1_rad=x1,
        zeta_x1_rad=zeta_x1,
        w_ts_ob_radps=two_pi * p.joint_torque_reference_filter_hz,
        w_rfob_radps=two_pi * p.reaction_force_observer_cutoff_hz,
        w_velocity_radps=two_pi * p.velocity_filter_cutoff_hz,
        w_ts_ff_radps=two_pi * p.joint_torque_feedforward_filter_hz,
        w_wm_ff_radps=two_pi * p.motor_velocity_feedforward_filter_hz,
    )


def load_controller_params(path: str | Path, node_name: str = 'rgiwm_controller',
                           overrides: dict | None = None) -> ControllerParams:
    """Read the ``controller`` namespace of ``node_name`` from a ROS-convention YAML file.

    ``overrides`` (for example ``{'method': 'conventional'}`` from the command line) win over
    the file. Raises ParameterError naming the file and the field.
    """
    params = read_ros_parameters(path, node_name)
    section = params.get('controller')
    if not isinstance(section, dict):
        raise ParameterError(f'{path}: controller: missing the "controller" parameter namespace')
    values = {**flatten(section), **(overrides or {})}
    p = build_dataclass(ControllerParams, values, where=f'{path}: controller.')
    design(p)  # raise now, naming the field, if the design rules cannot be met
    return p


@dataclass(frozen=True)
class ControllerNodeSettings:
    """The controller node's own settings (namespace ``node`` of its parameter file; no design
    input: the control law never sees them)."""

    #: Controller states per <wheel>/controller_state message (a WheelControllerStateArray;
    #: recorder only): 1..100 answered samples; the partial batch goes out before the node exits.
    recorder_batch_steps: int = field(default=10, metadata=RECORDER_BATCH_STEPS_BOUNDS)


def load_controller_node_settings(path: str | Path | None, node_name: str = 'rgiwm_controller',
                                  overrides: dict | None = None) -> ControllerNodeSettings:
    """The ``node`` namespace of ``node_name`` (defaults when the file has none, or without a
    file); ``overrides`` (the command line) win. Raises ParameterError naming the field."""
    section = {}
    if path:
        section = read_ros_parameters(path, node_name).get('node') or {}
        if not isinstance(section, dict):
            raise ParameterError(f'{path}: node: must be a mapping of parameters')
    settings = build_dataclass(ControllerNodeSettings, flatten(section), where=f'{path}: node.')
    if overrides:   # the command line's values, named as such
        values = {f: getattr(settings, f) for f in ControllerNodeSettings.__dataclass_fields__}
        settings = build_dataclass(ControllerNodeSettings, {**values, **overrides},
                                   where='parameter ')
    return settings

"""The pre-meshing start of a run (paper sec. V; docs/control.md, "The pre-meshing start"). No ROS.

"Minute minus motor torque is inputted and the motor side and load side are meshed with each
other" before each run: a small negative motor torque closes the backlash gap on the negative
(coast) flank, so that the method's reference starts from a known contact. One wheel's phases:

``PRE_MESH``
    from the first sample on: the configured torque ``motor_torque_nm`` (< 0) with a motor
    velocity damping, Tm = ``motor_torque_nm`` - D w^_m (w^_m the law's pseudo-derivative of
    theta_m), clamped to +-``max_abs_torque_nm`` (and to the controller's own limit), until
    the torsion angle from the two encoders, dtheta = theta_m - g_n theta_l - offset, has been
    at or below the coast flank plus the tolerance, dtheta <= -L_n/2 + ``tolerance_rad``, for
    ``debounce_samples`` consecutive accepted samples. The detection is the last of them (its
    stamp and dtheta are kept).
``HOLD``
    the same torque law for ``hold_s`` after the detection stamp.
``REFERENCE``
    the method's law with its reference; the reference's t = 0 is the *phase end*, the
    detection stamp + ``hold_s`` (the reference generator's own start stamp is not used): the
    first sample at or after it is the first controlled one. The reference starts *smoothly*
    (:func:`onset_time_s`, :func:`onset_blend`): over ``REFERENCE_ONSET_S`` its time runs
    from standstill up to full speed, tau = t^2/(2 T_on), then tau = t - T_on/2, so a ramp's
    slope grows linearly instead of stepping; the conventional method's motor-torque reference
    is in addition blended from the last hold torque (docs/control.md, "The transition").
``FAULT``
    no detection within ``timeout_s`` of the first sample's stamp: zero torque from then on,
    for good (an error line, the phase in the controller state, and the controller node exits
    with PRE_MESH_FAULT_EXIT_CODE when stopped).

Time is the samples' stamps [ns]; nothing here reads a clock. The torque depends on the
angles only through the damping term, and the clamp is applied last, so no encoder noise can
raise it beyond +-``max_abs_torque_nm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rgiwm_common import ParameterError

__all__ = ['PreMeshConfig', 'PreMesh', 'PHASE_REFERENCE', 'PHASE_PRE_MESH', 'PHASE_HOLD',
           'PHASE_FAULT', 'PHASE_NAMES', 'MAX_PRE_MESH_TORQUE_NM', 'PRE_MESH_FAULT_EXIT_CODE',
           'check_pre_mesh', 'REFERENCE_ONSET_S', 'onset_time_s', 'onset_blend']

# The values of rgiwm_interfaces/WheelControllerState.phase (the .msg repeats them).
PHASE_REFERENCE = 0
PHASE_PRE_MESH = 1
PHASE_HOLD = 2
PHASE_FAULT = 3
PHASE_NAMES = {PHASE_REFERENCE: 'reference', PHASE_PRE_MESH: 'pre_mesh', PHASE_HOLD: 'hold',
               PHASE_FAULT: 'fault'}

#: Largest hard limit a scenario may set [N m]: pre-meshing is a "minute" torque; 20 N m is
#: 10 % of the controller's default limit and ~2 % of a wheel's stall torque through the gear.
MAX_PRE_MESH_TORQUE_NM = 20.0
#: Exit code of a controller node whose pre-meshing timed out (the launcher reports it, 4).
PRE_MESH_FAULT_EXIT_CODE = 8
#: The reference's smooth onset after the hold [s] (docs/control.md, "The transition"): a
#: ramp's slope steps at its t = 0, and the proposed law differentiates it twice through the
#: steep inverse deadzone (zeta_p' = Ksig a/4 = 62.5 at Ts* = 0, then sQ_TsFF and the minor
#: loop's Jmn sQ_wmFF): a +17 N m jump in one sample, a +26 N m pulse. With the slope grown
#: over 0.1 s the command changes by < 1 N m per sample (the encoder noise alone gives ~3).
REFERENCE_ONSET_S = 0.1


def onset_time_s(t_s: float, onset_s: float = REFERENCE_ONSET_S) -> float:
    """The reference's own time [s] at ``t_s`` [s] after the phase end: t^2/(2 T_on) below
    T_on, t - T_on/2 from then on (continuous with its slope; t <= 0 gives t)."""
    if t_s <= 0.0 or onset_s <= 0.0:
        return t_s
    if t_s < onset_s:
        return t_s * t_s / (2.0 * onset_s)
    return t_s - 0.5 * onset_s


def onset_blend(t_s: float, onset_s: float = REFERENCE_ONSET_S) -> float:
    """Weight [1] of the hold torque in the conventional reference at ``t_s`` [s] after the
    phase end: 1 at t <= 0, smoothstep down to 0 at T_on (zero slope at both ends)."""
    if t_s <= 0.0:
        return 1.0
    if t_s >= onset_s:
        return 0.0
    x = t_s / onset_s
    return 1.0 - x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class PreMeshConfig:
    """The ``pre_mesh`` namespace of a scenario file (bounds in the metadata and
    :func:`check_pre_mesh`)."""

    #: false: no pre-meshing, the run is exactly as without the namespace.
    enabled: bool = False
    #: The pre-meshing motor torque [N m], < 0 (the coast flank), |x| <= max_abs_torque_nm.
    motor_torque_nm: float = field(default=-1.5, metadata={'min': -MAX_PRE_MESH_TORQUE_NM,
                                                           'max': 0.0})
    #: D of the approach, Tm = motor_torque_nm - D w^_m [N m per rad/s], [0, 100]: damps the
    #: motor's approach and its rebound from the flank (with D = 0 and the simulator's
    #: undamped contact the motor bounces back into the gap). Default: Cp of Table III.
    velocity_damping_nm_per_radps: float = field(default=10.0, metadata={'min': 0.0,
                                                                         'max': 100.0})
    #: Hard limit on |command| during the phase [N m], (0, 20].
    max_abs_torque_nm: float = field(default=5.0, metadata={'gt': 0.0,
                                                            'max': MAX_PRE_MESH_TORQUE_NM})
    #: Margin for encoder noise [rad], [0, 0.01]: detection when dtheta <= -L_n/2 + tolerance.
    tolerance_rad: float = field(default=1e-3, metadata={'min': 0.0, 'max': 0.01})
    #: Consecutive accepted samples at the flank that make the detection [1], 1..100.
    debounce_samples: int = field(default=5, metadata={'min': 1, 'max': 100})
    #: Hold of the torque after the detection [s], [0, 10].
    hold_s: float = field(default=0.5, metadata={'min': 0.0, 'max': 10.0})
    #: No detection this long after the first sample [s], (0, 60]: fault, zero torque.
    timeout_s: float = field(default=2.0, metadata={'gt': 0.0, 'max': 60.0})


def check_pre_mesh(cfg: PreMeshConfig, where: str = '') -> None:
    """The cross-field rules (one ParameterError line naming the field)."""
    if not cfg.motor_torque_nm < 0.0:
        raise ParameterError(f'{where}motor_torque_nm: must be < 0 N m (the negative, coast '
                             f'flank), got {cfg.motor_torque_nm:g}')
    if -cfg.motor_torque_nm > cfg.max_abs_torque_nm:
        raise ParameterError(f'{where}motor_torque_nm: |{cfg.motor_torque_nm:g}| N m exceeds '
                             f'max_abs_torque_nm = {cfg.max_abs_torque_nm:g} N m')


class PreMesh:
    """One wheel's pre-meshing state machine (see the module doc).

    ``on_sample(stamp_ns, dtheta_rad)`` once per accepted sample, then ``phase`` and
    ``torque_nm()`` say what to answer; ``reference_origin_ns`` is the reference's t = 0 once
    known (None before the detection).
    """

    def __init__(self, cfg: PreMeshConfig, half_gap_rad: float,
                 controller_limit_nm: float = math.inf) -> None:
        check_pre_mesh(cfg)
        if not 0.0 < half_gap_rad:
            raise ParameterError(f'nominal_backlash_width_rad: must be > 0, got '
                                 f'{2 * half_gap_rad:g}')
        if cfg.tolerance_rad >= half_gap_rad:
            raise ParameterError(f'pre_mesh.tolerance_rad: {cfg.tolerance_rad:g} rad must be '
                                 f'below half the nominal backlash width, {half_gap_rad:g} rad')
        self.cfg = cfg
        #: The detection threshold [rad]: -L_n/2 + tolerance.
        self.threshold_rad = -half_gap_rad + cfg.tolerance_rad
        limit = min(cfg.max_abs_torque_nm, controller_limit_nm)
        self.limit_nm = limit
        #: The bare torque of PRE_MESH and HOLD [N m] (at rest), within +-limit.
        self.command_nm = min(max(cfg.motor_torque_nm, -limit), limit)
        self.phase = PHASE_PRE_MESH
        self.start_ns: int | None = None
        self.detected_ns: int | None = None
        self.detected_dtheta_rad = math.nan
        self.reference_origin_ns: int | None = None
        self.fault_ns: int | None = None
        self._run = 0
        self._timeout_ns = int(round(cfg.timeout_s * 1e9))
        self._hold_ns = int(round(cfg.hold_s * 1e9))
        #: The last torque before the clamp [N m] (set by torque_nm).
        self.unlimited_nm = 0.0
        #: One line for the log when the phase changed at the last sample (None otherwise).
        self.event: str | None = None

    def torque_nm(self, motor_velocity_radps: float = 0.0) -> float:
        """The command of the current phase [N m] for the motor velocity estimate w^_m
        [rad/s]: PRE_MESH, HOLD: motor_torque_nm - D w^_m, clamped to +-limit (a non-finite
        estimate gives the bare torque); FAULT: 0 (REFERENCE: the law's, not given here)."""
        if self.phase not in (PHASE_PRE_MESH, PHASE_HOLD):
            self.unlimited_nm = 0.0
            return 0.0
        tm = (self.cfg.motor_torque_nm
              - self.cfg.velocity_damping_nm_per_radps * motor_velocity_radps)
        if not math.isfinite(tm):
            tm = self.cfg.motor_torque_nm
        self.unlimited_nm = tm
        return min(max(tm, -self.limit_nm), self.limit_nm)

    def reject(self) -> None:
        """A rejected sample breaks the run of consecutive samples at the flank."""
        self._run = 0

    def on_sample(self, stamp_ns: int, dtheta_rad: float) -> int:
        """Advance with one accepted sample; returns the phase for this sample."""
        self.event = None
        if self.start_ns is None:
            self.start_ns = stamp_ns
        if self.phase == PHASE_PRE_MESH:
            self._run = self._run + 1 if dtheta_rad <= self.threshold_rad else 0
            if self._run >= self.cfg.debounce_samples:
                self.detected_ns = stamp_ns
                self.detected_dtheta_rad = dtheta_rad
                self.reference_origin_ns = stamp_ns + self._hold_ns
                self.phase = PHASE_HOLD
                self.event = (f'pre-mesh: negative flank detected at {stamp_ns * 1e-9:.6f} s, '
                              f'dtheta = {dtheta_rad:.6f} rad (threshold '
                              f'{self.threshold_rad:.6f} rad), torque {self.command_nm:g} N m; '
                              f'reference starts at {self.reference_origin_ns * 1e-9:.6f} s')
            elif stamp_ns - self.start_ns >= self._timeout_ns:
                self.phase = PHASE_FAULT
                self.fault_ns = stamp_ns
                self.event = (f'pre-mesh FAULT: no contact on the negative flank within '
                              f'timeout_s = {self.cfg.timeout_s:g} s (dtheta = {dtheta_rad:.6f} '
                              f'rad, threshold {self.threshold_rad:.6f} rad); zero torque from '
                              f'now on')
        if self.phase == PHASE_HOLD and stamp_ns >= self.reference_origin_ns:
            self.phase = PHASE_REFERENCE
        return self.phase

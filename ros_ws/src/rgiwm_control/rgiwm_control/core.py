"""Per-sample decisions of one wheel's controller, without ROS (docs/control.md, "Which
encoder samples are used").

``ControllerCore.on_sample(stamp_ns, names, positions)`` is everything the controller node
does with an encoder message: the joint lookup, the checks of the sample against the last
accepted one, the reference sampled at the stamp, one step of the law, and zero torque for a
rejected sample. The node turns a message into this call and the result into its messages;
the answer is always stamped with the stamp of the sample it answers.

A sample is used (accepted) when, against the last accepted sample (the reference point):

- it has both joints and one finite angle per name;
- its stamp advances by 0.5 T .. (1.5 + ``max_missed_samples``) T: one period, or up to
  ``max_missed_samples`` samples missed in between (those are bridged, see below);
- each angle moved no more than the largest plausible speed times the stamp difference
  (``max_motor_speed_radps``, ``max_load_speed_radps``).

The first sample of a run has nothing to be checked against and is accepted when well formed.
A rejected sample is answered with zero torque, never becomes the reference point and never
touches the law's state. After missed or rejected samples the law is *bridged*: it is stepped
over the missing stamps with angles interpolated between the reference point and the new
sample (their commands are not published), and with the torque that was last answered (zero
after a rejected sample) as the one applied over those periods, so that the velocity
estimates and the observer stay continuous and the command goes back to the law's value at
once. A stream that no longer fits the reference point (a longer outage, or angles that moved
for good) is taken up again once ``resume_samples`` consecutive samples fit each other (each
one period after the previous, plausible angles): the first ``resume_samples - 1`` are answered
with zero, the law's velocity estimates are re-seeded from them (its observer and feedforward
histories shifted with them, so no torque jump comes of the new velocity), and the last one
is controlled.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from collections.abc import Sequence

from rgiwm_common.contract import encoder_joints
from rgiwm_control.design import ControllerParams
from rgiwm_control.law import (C_GN, C_JW, X_RFU, X_RFY, X_STARTED, X_THL, X_THM, X_WFU, X_WL,
                               X_INT, X_WM, ControlOutput, make_controller)
from rgiwm_control.premesh import (PHASE_REFERENCE, REFERENCE_ONSET_S, PreMesh, PreMeshConfig,
                                   onset_blend, onset_time_s)
from rgiwm_control.reference import Trajectory

__all__ = ['SampleRules', 'ControllerCore', 'FAULTS', 'warm_up']

#: Why a sample was rejected (the keys of ``ControllerCore.faults_by_reason``).
FAULTS = {
    'malformed': 'joints missing or not one angle per name',
    'nonfinite': 'non-finite angle',
    'no_reference': 'no reference trajectory yet',
    'stamp_not_advancing': 'stamp not after the last accepted sample',
    'stamp_early': 'stamp less than half a period after the last accepted sample',
    'stamp_gap': 'stamp too far after the last accepted sample',
    'angle_jump': 'angle moved faster than plausible since the last accepted sample',
}


@dataclass(frozen=True)
class SampleRules:
    """What an encoder sample must satisfy to be used (docs/control.md gives the reasons)."""

    #: Control period T [ns]: the expected stamp advance from one sample to the next.
    period_ns: int = 1_000_000
    #: Samples that may be missing between two accepted ones and are bridged [1].
    max_missed_samples: int = 3
    #: How far a stamp may be off the period grid [periods]: a sample is the next one when it
    #: comes (1 +- tolerance) T after the last accepted one, (n + 1 +- tolerance) T after n
    #: missed ones. 0.5: exact stamps (the simulator's) split cleanly into "next" and "the one
    #: after"; a hardware side that stamps with the reception time needs its jitter below it.
    stamp_tolerance_periods: float = 0.5
    #: Largest plausible motor speed [rad/s]: 1000 rad/s (9550 rpm) is the motor side of the
    #: 0.3 m wheel at 250 km/h through the 4.17 gear, above anything the car can reach.
    max_motor_speed_radps: float = 1000.0
    #: Largest plausible wheel speed [rad/s]: 300 rad/s is 90 m/s at the 0.3 m tyre, a wheel
    #: spinning far beyond the motor's reach through the gear (1000 / 4.17 = 240 rad/s).
    max_load_speed_radps: float = 300.0
    #: Consecutive consistent samples that take up a stream that no longer fits [1] (>= 3: two
    #: give the velocity that re-seeds the law, the last one is controlled).
    resume_samples: int = 5

    def __post_init__(self) -> None:
        if self.period_ns <= 0 or self.max_missed_samples < 0 or self.resume_samples < 3:
            raise ValueError(f'SampleRules: period_ns > 0, max_missed_samples >= 0 and '
                             f'resume_samples >= 3 needed, got {self}')
        if not 0.0 < self.stamp_tolerance_periods <= 0.5:
            raise ValueError('SampleRules: stamp_tolerance_periods must be in (0, 0.5], got '
                             f'{self.stamp_tolerance_periods}')
        if not (self.max_motor_speed_radps > 0 and self.max_load_speed_radps > 0):
            raise ValueError('SampleRules: the speed bounds must be > 0')


class ControllerCore:
    """One wheel's controller: samples in, (torque [N m], law output or None, fault or None)
    out. Time is the samples' own stamps [ns]; nothing here reads a clock."""

    def __init__(self, params: ControllerParams, wheel: str,
                 rules: SampleRules | None = None,
                 pre_mesh: PreMeshConfig | None = None) -> None:
        self.params = params
        #: The pre-meshing start (None: none, the run is exactly as without it).
        self.premesh: PreMesh | None = None
        if pre_mesh is not None and pre_mesh.enabled:
            self.premesh = PreMesh(pre_mesh, params.nominal_half_backlash_rad,
                                   params.motor_torque_limit_nm)
        #: The torsion angle of the last accepted sample, theta_m - g_n theta_l - offset [rad].
        self.torsion_angle_rad = math.nan
        #: The last command of the pre-meshing phase [N m] (the conventional reference is
        #: blended from it at the transition).
        self.hold_torque_nm = 0.0
        self.wheel = wheel
        self.rules = rules or SampleRules(period_ns=int(round(params.control_period_s * 1e9)))
        self.law = make_controller(params)
        self.motor_joint, self.load_joint = encoder_joints(wheel)
        self._trajectory: Trajectory | None = None
        self._reference_start_ns = 0
        self._names: list[str] | None = None
        self._index = (0, 1)
        # The reference point: the last accepted sample.
        self.last_accepted_stamp_ns: int | None = None
        self._ref_thm = 0.0
        self._ref_thl = 0.0
        #: Torque of the last answer [N m] (the one the hardware holds until the next).
        self.last_answer_nm = 0.0
        # A candidate stream (consecutive rejected, well-formed samples that fit each other).
        self._chain_n = 0
        self._chain_first = (0, 0.0, 0.0)
        self._chain_last = (0, 0.0, 0.0)
        self.accepted = 0
        self.faults = 0
        self.faults_by_reason = dict.fromkeys(FAULTS, 0)
        self.bridged_samples = 0
        self.resumed = 0
        #: Why the last sample was rejected, in words (for the log).
        self.fault_detail = ''
        #: Set once when the reference starts more than 1 s after a sample (a clock mix-up).
        self.clock_warning: str | None = None
        self._warned_clock = False

    # -- reference ---------------------------------------------------------------------------
    def set_reference(self, trajectory: Trajectory, start_ns: int) -> None:
        """The latched reference trajectory, ``time_from_start`` counted from ``start_ns``."""
        self._trajectory = trajectory
        self._reference_start_ns = start_ns

    @property
    def trajectory(self) -> Trajectory | None:
        """The reference trajectory (None until one is in)."""
        return self._trajectory

    @property
    def phase(self) -> int:
        """The phase (rgiwm_control.premesh PHASE_*; PHASE_REFERENCE without pre-meshing)."""
        return PHASE_REFERENCE if self.premesh is None else self.premesh.phase

    def reference_time_s(self, stamp_ns: int) -> float:
        """The reference's own time at ``stamp_ns`` [s]: from the generator's start stamp, or
        with pre-meshing from the phase end (NaN before the detection, < 0 in the hold)."""
        pm = self.premesh
        if pm is None:
            return (stamp_ns - self._reference_start_ns) * 1e-9
        if pm.reference_origin_ns is None:
            return math.nan
        return (stamp_ns - pm.reference_origin_ns) * 1e-9

    def _reference_at(self, stamp_ns: int) -> float:
        if self.premesh is not None:
            # Pre-meshing: t = 0 is the phase end; before it the initial value is held.
            origin = self.premesh.reference_origin_ns
            if origin is None or stamp_ns < origin:
                return self._trajectory.values_nm[0]
            # The smooth onset (premesh.onset_time_s), and for the conventional method, whose
            # reference is the motor torque itself, the blend from the last hold torque.
            t_s = (stamp_ns - origin) * 1e-9
            value = self._trajectory(onset_time_s(t_s))
            if self.params.method != 'proposed':
                w = onset_blend(t_s)
                if w > 0.0:
                    value += w * (self.hold_torque_nm - self._trajectory.values_nm[0])
            return value
        t_ref_s = (stamp_ns - self._reference_start_ns) * 1e-9
        if t_ref_s < -1.0 and not self._warned_clock:
            self._warned_clock = True
            self.clock_warning = (
                f'the reference starts {-t_ref_s:.1f} s after this encoder sample: its initial '
                'value is held until then. Are the reference generator and the hardware on the '
                'same clock (use_sim_time:=true with the simulator)?')
        return self._trajectory(t_ref_s)

    # -- samples -----------------------------------------------------------------------------
    def on_sample(self, stamp_ns: int, names: Sequence[str], positions: Sequence[float]
                  ) -> tuple[float, ControlOutput | None, str | None]:
        """One encoder sample: (motor-torque command [N m], law output, None) when accepted,
        (0.0, None, reason) when rejected (reason: a key of FAULTS; ``fault_detail`` says
        more). Answer either with a command stamped ``stamp_ns``."""
        if names != self._names:
            try:
                index = (names.index(self.motor_joint), names.index(self.load_joint))
            except ValueError:
                return self._reject('malformed', f'encoder message lacks joints '
                                    f'{self.motor_joint}, {self.load_joint} (has {list(names)})')
            self._names = list(names)
            self._index = index
        if len(positions) != len(names):
            return self._reject('malformed', f'encoder message has {len(positions)} positions '
                                f'for {len(names)} names')
        thm = positions[self._index[0]]
        thl = positions[self._index[1]]
        if not (math.isfinite(thm) and math.isfinite(thl)):
            return self._reject('nonfinite', f'non-finite angle: theta_m={thm!r} rad, '
                                f'theta_l={thl!r} rad at {stamp_ns} ns')
        if self._trajectory is None:
            return self._reject('no_reference', 'no reference trajectory yet')
        last = self.last_accepted_stamp_ns
        if last is None:
            return self._accept(stamp_ns, thm, thl, 0)
        reason = self._misfit(stamp_ns - last, thm - self._ref_thm, thl - self._ref_thl,
                              self.rules.max_missed_samples)
        if reason is None:
            missed = (stamp_ns - last + self.rules.period_ns // 2) // self.rules.period_ns - 1
            return self._accept(stamp_ns, thm, thl, missed)
        return self._candidate(stamp_ns, thm, thl, reason, last)

    def _misfit(self, dt_ns: int, dthm: float, dthl: float, max_missed: int) -> str | None:
        """None when a sample ``dt_ns`` and (dthm, dthl) [rad] after another one fits it."""
        period = self.rules.period_ns
        tol = self.rules.stamp_tolerance_periods
        if dt_ns <= 0:
            return 'stamp_not_advancing'
        if dt_ns < (1.0 - tol) * period:
            return 'stamp_early'
        if dt_ns > (1.0 + tol + max_missed) * period:
            return 'stamp_gap'
        dt_s = dt_ns * 1e-9
        if (abs(dthm) > self.rules.max_motor_speed_radps * dt_s
                or abs(dthl) > self.rules.max_load_speed_radps * dt_s):
            return 'angle_jump'
        return None

    def _candidate(self, stamp_ns: int, thm: float, thl: float, reason: str, last: int
                   ) -> tuple[float, ControlOutput | None, str | None]:
        """A well-formed sample that does not fit the reference point: rejected, but it may
        start or continue a stream that is taken up after ``resume_samples`` in a row."""
        if self._chain_n and self._misfit(stamp_ns - self._chain_last[0],
                                          thm - self._chain_last[1],
                                          thl - self._chain_last[2], 0) is None:
            self._chain_n += 1
        else:
            self._chain_n = 1
            self._chain_first = (stamp_ns, thm, thl)
        if self._chain_n >= self.rules.resume_samples:
            self._reseed()
            self.resumed += 1
            return self._accept(stamp_ns, thm, thl, 0)
        self._chain_last = (stamp_ns, thm, thl)
        detail = {'stamp_not_advancing': f'stamp {stamp_ns} ns does not advance past the last '
                                         f'accepted {last} ns',
                  'stamp_early': f'stamp {stamp_ns} ns only {stamp_ns - last} ns after the '
                                 f'last accepted sample (period {self.rules.period_ns} ns)',
                  'stamp_gap': f'stamp {stamp_ns} ns is {(stamp_ns - last) * 1e-9:.6g} s after '
                               'the last accepted sample (more than '
                               f'{self.rules.max_missed_samples} samples missing)',
                  'angle_jump': f'angles moved by {thm - self._ref_thm:.6g} / '
                                f'{thl - self._ref_thl:.6g} rad in {(stamp_ns - last) * 1e-9:.6g}'
                                ' s'}[reason]
        return self._reject(reason, detail + f' ({self._chain_n} of {self.rules.resume_samples}'
                            ' consistent samples to take up the stream)')

    def _reseed(self) -> None:
        """Take up the candidate stream: the law's angle history and velocity estimates from
        it, the observer's and the minor-loop feedforward's histories shifted by the change of
        velocity (so the estimated joint torque and the feedforward do not jump), and zero as
        the torque applied over the last period (that was the answer)."""
        (t0, m0, l0), (t1, m1, l1) = self._chain_first, self._chain_last
        dt_s = (t1 - t0) * 1e-9
        wm, wl = (m1 - m0) / dt_s, (l1 - l0) / dt_s
        x, c = self.law._x, self.law.coefficients
        d_wm, d_wl = wm - x[X_WM], wl - x[X_WL]
        x[X_THM], x[X_THL], x[X_WM], x[X_WL] = m1, l1, wm, wl
        x[X_RFU] += c[C_JW] * d_wm
        x[X_RFY] += c[C_JW] * d_wm
        x[X_WFU] += c[C_GN] * d_wl
        x[X_STARTED] = 1.0
        self.law.tm_prev = 0.0
        self._ref_thm, self._ref_thl = m1, l1
        self.last_accepted_stamp_ns = t1

    def _accept(self, stamp_ns: int, thm: float, thl: float, missed: int
                ) -> tuple[float, ControlOutput | None, str | None]:
        law = self.law
        if missed > 0:
            # Bridge: the missing samples, interpolated; over the period after each of them
            # the hardware applied the last answer (zero after a rejected sample; the held
            # command after a lost one). The first one follows the accepted sample's command.
            last = self.last_accepted_stamp_ns
            held = self.last_answer_nm
            for j in range(1, missed + 1):
                w = j / (missed + 1)
                law.step(self._ref_thm + w * (thm - self._ref_thm),
                         self._ref_thl + w * (thl - self._ref_thl),
                         self._reference_at(last + int(round(w * (stamp_ns - last)))))
                law.tm_prev = held
            self.bridged_samples += missed
        self.torsion_angle_rad = (thm - self.params.nominal_gear_ratio * thl
                                  - self.params.torsion_angle_offset_rad)
        pm = self.premesh
        if pm is not None and pm.phase != PHASE_REFERENCE:
            if pm.on_sample(stamp_ns, self.torsion_angle_rad) == PHASE_REFERENCE:
                # The phase ends at this sample: the law takes over with the PI integral at
                # zero (it was not allowed to wind up against the pre-meshing torque).
                law._x[X_INT] = 0.0
        out = law.step(thm, thl, self._reference_at(stamp_ns))
        if pm is not None and pm.phase != PHASE_REFERENCE:
            out = self._phase_output(out, pm)
        self.last_accepted_stamp_ns = stamp_ns
        self._ref_thm = thm
        self._ref_thl = thl
        self._chain_n = 0
        self.accepted += 1
        torque = out.motor_torque_command_nm
        self.last_answer_nm = torque
        return torque, out, None

    def _phase_output(self, out: ControlOutput, pm: PreMesh) -> ControlOutput:
        """PRE_MESH / HOLD / FAULT: the law was stepped (its velocity estimates and observer
        stay current), but the phase's torque is the command and the one the law is told was
        applied; the PI integral is held at zero."""
        torque = pm.torque_nm(out.motor_velocity_estimate_radps)
        self.hold_torque_nm = torque
        self.law.tm_prev = torque
        self.law._x[X_INT] = 0.0
        unlimited = pm.unlimited_nm
        return dataclasses.replace(out, motor_torque_command_nm=torque,
                                   motor_torque_unlimited_nm=unlimited, limited=torque != unlimited)

    def _reject(self, reason: str, detail: str) -> tuple[float, ControlOutput | None, str | None]:
        if self.premesh is not None:
            self.premesh.reject()
        if reason in ('malformed', 'nonfinite', 'no_reference'):
            self._chain_n = 0
        self.faults += 1
        self.faults_by_reason[reason] += 1
        self.fault_detail = detail
        self.last_answer_nm = 0.0
        return 0.0, None, reason


def warm_up(params: ControllerParams, wheel: str, rules: SampleRules | None = None,
            pre_mesh: PreMeshConfig | None = None) -> int:
    """Exercise every kernel that ``ControllerCore.on_sample`` calls on the 1 kHz path, on
    throw-away cores (never the run's own: its results stay bit for bit as without), so that
    nothing compiles or is loaded for the first time once the controller is armed: the law
    (numba ``law_step``), the reference interpolation (numba ``interpolate``, first called at
    the ramp start after the pre-meshing), the smooth onset and the conventional blend, the
    pre-meshing's phases (pre-mesh, hold, reference; a timeout to fault), a bridged gap, a
    rejected sample and a resumed stream. The numba kernels are ``cache=True``: a fresh cache
    compiles them here (seconds of CPU), a warm one loads them. Returns the samples fed.

    The samples are synthetic: angles at the coast flank of ``params``' nominal backlash (so
    the pre-meshing detects at once), a two-point reference trajectory of the same array
    types as the latched one (the kernels' signatures are their types, not their values)."""
    rules = rules or SampleRules(period_ns=int(round(params.control_period_s * 1e9)))
    period = rules.period_ns
    trajectory = Trajectory([0.0, 1.0], [0.0, 1.0])
    # at the coast flank: dtheta = -L_n/2 - 1 mrad (below any tolerance's threshold)
    thm = params.torsion_angle_offset_rad - params.nominal_half_backlash_rad - 1e-3
    fed = 0

    def feed(core: ControllerCore, k: int, thm_rad: float, thl_rad: float = 0.0) -> None:
        nonlocal fed
        core.on_sample(k * period, names, (thm_rad, thl_rad))
        fed += 1

    names = list(encoder_joints(wheel))
    configs: list[PreMeshConfig | None] = [None]
    if pre_mesh is not None and pre_mesh.enabled:
        # the same phases in a few samples: a hold of one period
        configs.append(dataclasses.replace(pre_mesh, hold_s=period * 1e-9))
    onset_samples = int(REFERENCE_ONSET_S * 1e9 / period) + 2
    for cfg in configs:
        core = ControllerCore(params, wheel, rules, cfg)
        core.set_reference(trajectory, 0)
        k = 0
        for k in range(cfg.debounce_samples + 3 + onset_samples if cfg else 3):
            feed(core, k, thm + 1e-9 * k, 1e-9 * k)
        k += 2                                    # one sample missed: bridged
        feed(core, k, thm + 1e-9 * k, 1e-9 * k)
        feed(core, k, thm)                        # the same stamp again: rejected
        for j in range(1, rules.resume_samples + 1):   # a stream far away: taken up again
            feed(core, k + 10 * (rules.max_missed_samples + 2) + j, thm + 1.0, 1.0)
    if configs[-1] is not None:
        # the pre-meshing timeout: no contact within two periods, then zero torque
        cfg = dataclasses.replace(configs[-1], timeout_s=2 * period * 1e-9)
        core = ControllerCore(params, wheel, rules, cfg)
        core.set_reference(trajectory, 0)
        for k in range(4):
            feed(core, k, 0.0)
    return fed

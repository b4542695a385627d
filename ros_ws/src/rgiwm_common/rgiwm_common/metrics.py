"""The one definition of every run metric of rgiwm (pure numpy, no ROS import).

Everything that counts gear collisions or measures an impact, online (the simulator's
``/gear_collisions`` publisher) or offline (the report, the rerun exporter, the main job's
table), comes from this module; docs/metrics.md states the definitions and derivations.

Conventions: time stamps are integer nanoseconds (``*_stamp_ns``, the messages' header
stamps, simulation time in the simulator) and are turned into seconds only where a time
window is given in seconds. Torques in N m (``_nm``), angles in rad, angular velocities in
rad/s, speeds in m/s.

Definitions (paper eq. 6 and the acceptance checks):

- contact state of a sample: +1 where the torsion angle ``dtheta > L/2`` (driving flank), -1
  where ``dtheta < -L/2`` (coast flank), 0 in the gap ``-L/2 <= dtheta <= L/2`` (the borders
  belong to the gap, as in eq. 6);
- a **gear collision** is a sample k >= 1 whose contact state is not 0 and differs from the
  state of sample k-1: the teeth entered contact from the gap, or jumped from one flank to the
  other within one sample. Sample 0 is never a collision (nothing is known before it);
- the **impact** of collision k is the window ``[t_k, min(t_{k+1}, t_k + window_s))``; its peak
  is the sample of the largest ``flank * Ts`` in it (the signed joint torque is reported), its
  overshoot is ``peak - reference`` at that sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from rgiwm_common.plant_params import WheelParams

__all__ = [
    'Collision', 'CollisionDetector', 'Comparison', 'Impact',
    'PAPER_FIG7', 'RunMetrics', 'VehicleSeries', 'WheelComparison', 'WheelMetrics',
    'WheelSeries', 'compare', 'compute_run_metrics', 'compute_wheel_metrics', 'contact_flank',
    'contact_state',
    'detect_collisions', 'estimate_vibration_rms', 'high_pass_residual', 'impacts',
    'joint_torque_reference_nm', 'rms', 'transmitted_joint_torque_nm', 'value_at',
    'VIBRATION_CUTOFF_HZ', 'VIBRATION_FILTER_ORDER',
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
ArrayLike = npt.ArrayLike

NS_PER_S = 1_000_000_000

#: The paper's simulation results (section IV-C, Fig. 7) that the report prints next to ours.
#: The text says "9.5 Nm in the proposed method, while 4.3 Nm in the conventional method";
#: the reduction it states (54.7 %) and its claim (the proposed method reduces the impact) only
#: fit the other way round, so 9.5 N m is the conventional and 4.3 N m the proposed value. The
#: collision counts are garbled ("one and two smaller"): fewer for the proposed method, by one
#: on one wheel and by two on the other, or by one or two; no absolute count is given.
PAPER_FIG7 = {
    'largest_impact_conventional_nm': 9.5,
    'largest_impact_proposed_nm': 4.3,
    'largest_impact_reduction_pct': 54.7,
    'collisions': 'proposed has fewer ("one and two smaller")',
    'speed_at_10s': 'almost equal (70 N m chosen so that they match)',
}


# ---------------------------------------------------------------------------------------------
# collisions

def contact_flank(torsion_angle_rad: float, half_backlash_rad: float) -> int:
    """Contact state of one sample: +1 (``dtheta > L/2``, driving flank), -1 (``dtheta <
    -L/2``, coast flank), 0 in the gap; the borders ``|dtheta| == L/2`` are in the gap (paper
    eq. 6). The rule of every online use: :class:`CollisionDetector` and the ground truth's
    ``contact`` field (rgiwm_sim.truth); :func:`contact_state` is its array form (tested
    equal). ``half_backlash_rad``: L/2 (``WheelParams.half_backlash_rad``)."""
    if torsion_angle_rad > half_backlash_rad:
        return 1
    if torsion_angle_rad < -half_backlash_rad:
        return -1
    return 0


def contact_state(torsion_angle_rad: ArrayLike, backlash_width_rad: ArrayLike
                  ) -> npt.NDArray[np.int8]:
    """Contact state per sample: +1 (``dtheta > L/2``), -1 (``dtheta < -L/2``), 0 in the gap
    (:func:`contact_flank` on arrays).

    ``backlash_width_rad`` (L, rad) is a scalar or one value per sample. The borders
    ``|dtheta| == L/2`` are in the gap (paper eq. 6). Raises ValueError for a negative or
    non-finite L or a non-finite angle.
    """
    dtheta = np.asarray(torsion_angle_rad, dtype=np.float64)
    half = 0.5 * np.asarray(backlash_width_rad, dtype=np.float64)
    if not np.all(np.isfinite(dtheta)):
        raise ValueError('torsion_angle_rad: non-finite value')
    if not np.all(np.isfinite(half)) or np.any(half < 0.0):
        raise ValueError('backlash_width_rad: must be finite and >= 0')
    state = np.zeros(np.broadcast(dtheta, half).shape, dtype=np.int8)
    state[dtheta > half] = 1
    state[dtheta < -half] = -1
    return state


@dataclass(frozen=True)
class Collision:
    """One gear collision.

    stamp_ns: header stamp of the first sample in contact [ns]; index: 1 for the first
    collision of the signal, then 2, ...; flank: +1 driving (dtheta > L/2), -1 coast
    (dtheta < -L/2); torsional_velocity_radps: dw at that sample, the closing speed of the
    teeth [rad/s] (NaN when not known).
    """

    stamp_ns: int
    index: int
    flank: int
    torsional_velocity_radps: float

    @property
    def time_s(self) -> float:
        """stamp_ns in seconds."""
        return self.stamp_ns / NS_PER_S


def detect_collisions(stamp_ns: ArrayLike, torsion_angle_rad: ArrayLike,
                      backlash_width_rad: ArrayLike,
                      torsional_velocity_radps: ArrayLike | None = None) -> list[Collision]:
    """All gear collisions of a sampled torsion angle (vectorised; see the module docstring).

    ``stamp_ns`` are integer ns, one per sample, increasing; ``backlash_width_rad`` a scalar or
    per sample. Raises ValueError when the arrays disagree in length.
    """
    stamps = np.asarray(stamp_ns, dtype=np.int64)
    state = contact_state(torsion_angle_rad, backlash_width_rad)
    if state.ndim != 1 or state.shape != stamps.shape:
        raise ValueError(f'stamp_ns ({stamps.shape}) and torsion_angle_rad ({state.shape}) '
                         'must be 1-D arrays of equal length')
    if torsional_velocity_radps is None:
        dw = np.full(stamps.shape, np.nan)
    else:
        dw = np.asarray(torsional_velocity_radps, dtype=np.float64)
        if dw.shape != stamps.shape:
            raise ValueError('torsional_velocity_radps must have one value per sample')
    k = np.flatnonzero((state[1:] != 0) & (state[1:] != state[:-1])) + 1
    return [Collision(int(stamps[i]), n + 1, int(state[i]), float(dw[i]))
            for n, i in enumerate(k)]


class CollisionDetector:
    """Streaming form of :func:`detect_collisions`, one sample per :meth:`update` call.

    Used online by the simulator node; gives the same collisions as the vectorised function on
    the same samples (tested).
    """

    def __init__(self, backlash_width_rad: float) -> None:
        """``backlash_width_rad``: L [rad], finite and >= 0 (else ValueError)."""
        if not math.isfinite(backlash_width_rad) or backlash_width_rad < 0.0:
            raise ValueError('backlash_width_rad: must be finite and >= 0, got '
                             f'{backlash_width_rad!r}')
        self._half_rad = 0.5 * float(backlash_width_rad)
        self._previous: int | None = None
        self._count = 0

    @property
    def backlash_width_rad(self) -> float:
        """L [rad]."""
        return 2.0 * self._half_rad

    @property
    def half_backlash_rad(self) -> float:
        """L/2 [rad], the threshold of :func:`contact_flank`."""
        return self._half_rad

    @property
    def count(self) -> int:
        """Number of collisions detected so far."""
        return self._count

    def reset(self) -> None:
        """Forget the history: the next sample is sample 0 again."""
        self._previous = None
        self._count = 0

    def update(self, stamp_ns: int, torsion_angle_rad: float,
               torsional_velocity_radps: float = math.nan) -> Collision | None:
        """Feed one sample; returns the Collision it starts, else None.

        Raises ValueError for a non-finite torsion angle.
        """
        if not math.isfinite(torsion_angle_rad):
            raise ValueError('torsion_angle_rad: non-finite value')
        state = contact_flank(torsion_angle_rad, self._half_rad)
        previous, self._previous = self._previous, state
        if previous is None or state == 0 or state == previous:
            return None
        self._count += 1
        return Collision(int(stamp_ns), self._count, state, float(torsional_velocity_radps))


# ---------------------------------------------------------------------------------------------
# impacts and helpers

@dataclass(frozen=True)
class Impact:
    """Peak joint torque after one collision.

    peak_stamp_ns: stamp of the peak sample [ns]; peak_joint_torque_nm: signed Ts there [N m];
    reference_nm: joint-torque reference at that sample [N m]; overshoot_nm = peak - reference.
    """

    collision: Collision
    peak_stamp_ns: int
    peak_joint_torque_nm: float
    reference_nm: float
    overshoot_nm: float

    @property
    def peak_time_s(self) -> float:
        """peak_stamp_ns in seconds."""
        return self.peak_stamp_ns / NS_PER_S


def impacts(stamp_ns: ArrayLike, joint_torque_nm: ArrayLike, reference_nm: ArrayLike,
            collisions: Sequence[Collision], window_s: float = 0.1) -> list[Impact]:
    """The impact of every collision (module docstring): window, peak, overshoot.

    ``joint_torque_nm`` and ``reference_nm`` are sampled at ``stamp_ns``; the collisions come
    from the same samples (their stamps are looked up exactly, else the next sample is used).
    Raises ValueError for mismatched lengths or a window_s <= 0.
    """
    if not window_s > 0.0:
        raise ValueError(f'window_s must be > 0, got {window_s!r}')
    stamps = np.asarray(stamp_ns, dtype=np.int64)
    ts = np.asarray(joint_torque_nm, dtype=np.float64)
    ref = np.broadcast_to(np.asarray(reference_nm, dtype=np.float64), ts.shape)
    if ts.shape != stamps.shape:
        raise ValueError('joint_torque_nm must have one value per stamp')
    window_ns = int(round(window_s * NS_PER_S))
    out: list[Impact] = []
    for n, col in enumerate(collisions):
        end_ns = col.stamp_ns + window_ns
        if n + 1 < len(collisions):
            end_ns = min(end_ns, collisions[n + 1].stamp_ns)
        i0 = int(np.searchsorted(stamps, col.stamp_ns, 'left'))
        i1 = int(np.searchsorted(stamps, end_ns, 'left'))
        if i0 >= stamps.size:
            raise ValueError(f'collision at {col.stamp_ns} ns is after the last sample')
        i1 = max(i1, i0 + 1)  # at least the collision sample itself
        i = i0 + int(np.argmax(col.flank * ts[i0:i1]))
        peak, r = float(ts[i]), float(ref[i])
        out.append(Impact(col, int(stamps[i]), peak, r, peak - r))
    return out


def transmitted_joint_torque_nm(motor_torque_nm: ArrayLike, motor_inertia_kgm2: float,
                                load_inertia_kgm2: float, gear_ratio: float, tire_radius_m: float,
                                vehicle_mass_kg: float) -> FloatArray:
    """Joint torque Ts [N m] that a rigid drivetrain without slip transmits under Tm [N m].

    With the gear in contact and no backlash motion (``w_m = g w_l``) and no wheel slip
    (``V = r w_l``), eqs. (1), (2), (7) give ``Ts = Tm * J_out / (Jm + J_out)`` with
    ``J_out = (Jl + M r^2) / g^2`` (load and half car seen from the motor side): the motor
    torque accelerates the motor inertia and the rest goes through the gear (docs/metrics.md).
    M is the half-car mass [kg] of the paper (one driven wheel).
    """
    for name, value in (('motor_inertia_kgm2', motor_inertia_kgm2),
                        ('load_inertia_kgm2', load_inertia_kgm2), ('gear_ratio', gear_ratio),
                        ('tire_radius_m', tire_radius_m), ('vehicle_mass_kg', vehicle_mass_kg)):
        if not math.isfinite(value) or value < 0.0 or (name == 'gear_ratio' and value == 0.0):
            raise ValueError(f'{name}: must be finite and > 0, got {value!r}')
    j_out = (load_inertia_kgm2 + vehicle_mass_kg * tire_radius_m ** 2) / gear_ratio ** 2
    return np.asarray(motor_torque_nm, dtype=np.float64) * (j_out / (motor_inertia_kgm2 + j_out))


def _window(stamps: IntArray, t_from_s: float, t_to_s: float) -> npt.NDArray[np.bool_]:
    t0 = int(round(t_from_s * NS_PER_S))
    t1 = int(round(t_to_s * NS_PER_S))
    return (stamps >= t0) & (stamps <= t1)


def rms(stamp_ns: ArrayLike, a: ArrayLike, b: ArrayLike, t_from_s: float, t_to_s: float) -> float:
    """Root mean square of ``a - b`` over the samples with ``t_from_s <= t <= t_to_s``.

    Same unit as a and b. Raises ValueError when no sample is in the window.
    """
    stamps = np.asarray(stamp_ns, dtype=np.int64)
    diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    sel = _window(stamps, t_from_s, t_to_s)
    if not np.any(sel):
        raise ValueError(f'rms: no sample in [{t_from_s}, {t_to_s}] s')
    return float(np.sqrt(np.mean(diff[sel] ** 2)))


#: Cut-off [Hz] of the zero-phase low-pass that separates the estimate's "vibration" (above it)
#: from its intended course (below it); docs/metrics.md. Below 20 Hz: the reference (a ramp
#: over seconds), the joint-torque loop (PI pole 5 Hz) and the drivetrain's torsional
#: resonance (sqrt(Kn (1/Jm + 1/J_out)) = 7.4 Hz with Table III), real joint-torque motion that
#: the estimate is meant to follow. Above: what encoder noise, differentiated in the velocity
#: observer, puts into the estimate through the 50 Hz observer filters (up to 500 Hz at 1 kHz).
VIBRATION_CUTOFF_HZ = 20.0
#: Order of the Butterworth low-pass (applied forward and backward: zero phase, order doubled).
VIBRATION_FILTER_ORDER = 2


def high_pass_residual(stamp_ns: ArrayLike, x: ArrayLike, cutoff_hz: float = VIBRATION_CUTOFF_HZ,
                       order: int = VIBRATION_FILTER_ORDER) -> FloatArray:
    """``x`` minus its zero-phase Butterworth low-pass at ``cutoff_hz`` (same unit as x).

    The samples are taken as equally spaced at the median step of ``stamp_ns`` (integer ns,
    increasing); the low-pass is ``scipy.signal.sosfiltfilt`` (forward and backward, so without
    phase lag; its magnitude response is ``1 / (1 + (f/fc)^(2 order))``), with an odd extension
    of 0.25 s (at least 5 time constants at 20 Hz) at both ends so that a ramp at the ends
    leaves no transient. Raises ValueError for fewer than 2 samples, a non-finite value, or a
    cut-off not in (0, Nyquist).
    """
    # scipy (about 0.3 s to import) only for this one metric, which few callers ask for
    from scipy.signal import butter, sosfiltfilt  # noqa: PLC0415
    stamps = np.asarray(stamp_ns, dtype=np.int64)
    values = np.asarray(x, dtype=np.float64)
    if values.ndim != 1 or values.shape != stamps.shape or values.size < 2:
        raise ValueError('high_pass_residual: stamp_ns and x must be 1-D, of equal length >= 2')
    if not np.all(np.isfinite(values)):
        raise ValueError('high_pass_residual: non-finite value')
    dt_s = float(np.median(np.diff(stamps))) / NS_PER_S
    if not dt_s > 0.0:
        raise ValueError('high_pass_residual: stamps must increase')
    nyquist_hz = 0.5 / dt_s
    if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < nyquist_hz):
        raise ValueError(f'cutoff_hz: must be in (0, {nyquist_hz:g}) Hz, got {cutoff_hz!r}')
    sos = butter(order, cutoff_hz, btype='low', fs=1.0 / dt_s, output='sos')
    pad = min(values.size - 1, max(1, int(math.ceil(0.25 / dt_s))))
    return values - sosfiltfilt(sos, values, padtype='odd', padlen=pad)


def estimate_vibration_rms(stamp_ns: ArrayLike, estimate_nm: ArrayLike, t_from_s: float,
                           t_to_s: float, cutoff_hz: float = VIBRATION_CUTOFF_HZ) -> float:
    """The estimate's vibration [N m]: RMS of :func:`high_pass_residual` of the estimate over
    the samples with ``t_from_s <= t <= t_to_s`` (the filter runs over the whole signal, so the
    window's ends are not filter ends). NaN when the estimate has fewer than 2 finite samples
    (conventional method) or none in the window. Non-finite samples are dropped first.
    """
    stamps = np.asarray(stamp_ns, dtype=np.int64)
    est = np.asarray(estimate_nm, dtype=np.float64)
    ok = np.isfinite(est)
    stamps, est = stamps[ok], est[ok]
    if est.size < 2:
        return math.nan
    sel = _window(stamps, t_from_s, t_to_s)
    if not np.any(sel):
        return math.nan
    resid = high_pass_residual(stamps, est, cutoff_hz)
    return float(np.sqrt(np.mean(resid[sel] ** 2)))


def value_at(stamp_ns: ArrayLike, x: ArrayLike, t_s: float) -> float:
    """``x`` linearly interpolated at time ``t_s`` [s]; ValueError outside the sampled span."""
    stamps = np.asarray(stamp_ns, dtype=np.int64)
    values = np.asarray(x, dtype=np.float64)
    if stamps.size == 0:
        raise ValueError('value_at: empty signal')
    t_ns = t_s * NS_PER_S
    if not stamps[0] <= t_ns <= stamps[-1]:
        raise ValueError(f'value_at: {t_s} s is outside the signal '
                         f'[{stamps[0] / NS_PER_S}, {stamps[-1] / NS_PER_S}] s')
    return float(np.interp(t_ns, stamps.astype(np.float64), values))


# ---------------------------------------------------------------------------------------------
# run metrics

@dataclass(frozen=True)
class WheelSeries:
    """Sampled signals of one wheel of one run (from a bag; see rgiwm_bags.bagdata).

    Ground truth (``gt_*``, one value per ground-truth sample at ``gt_stamp_ns``) and controller
    state (``cs_*`` at ``cs_stamp_ns``). cs_reference_nm is controller_state.reference_nm: Ts*
    for "proposed", Tm* for "conventional"; cs_estimate_nm the RFOB estimate (NaN for
    conventional). ``gt_backlash_width_rad`` is L per sample.
    """

    wheel: str
    method: str
    gt_stamp_ns: IntArray
    torsion_angle_rad: FloatArray
    torsional_velocity_radps: FloatArray
    joint_torque_nm: FloatArray
    motor_torque_nm: FloatArray
    load_velocity_radps: FloatArray
    backlash_width_rad: FloatArray
    cs_stamp_ns: IntArray
    cs_reference_nm: FloatArray
    cs_estimate_nm: FloatArray

    @property
    def half_backlash_rad(self) -> FloatArray:
        """L/2 per ground-truth sample [rad] (the recorded ``backlash_width_rad`` halved)."""
        return 0.5 * self.backlash_width_rad


@dataclass(frozen=True)
class VehicleSeries:
    """Vehicle speed V [m/s] at stamp_ns [ns] (``/vehicle/velocity``)."""

    stamp_ns: IntArray
    speed_mps: FloatArray


def _on(stamps: IntArray, src_stamps: IntArray, src: FloatArray) -> FloatArray:
    """``src`` (sampled at src_stamps) at ``stamps``: exact where stamps coincide, else linear."""
    if src_stamps.size == 0:
        return np.full(stamps.shape, np.nan)
    if src_stamps.shape == stamps.shape and np.array_equal(src_stamps, stamps):
        return src
    return np.interp(stamps.astype(np.float64), src_stamps.astype(np.float64), src,
                     left=np.nan, right=np.nan)


def joint_torque_reference_nm(series: WheelSeries, drivetrain: WheelParams) -> FloatArray:
    """The joint-torque reference at the ground-truth stamps [N m].

    proposed: controller_state.reference_nm (the raw Ts*); conventional: the joint torque that
    its motor-torque reference Tm* transmits through a rigid drivetrain
    (:func:`transmitted_joint_torque_nm`), as the acceptance asks for the conventional overshoot.
    """
    ref = _on(series.gt_stamp_ns, series.cs_stamp_ns, series.cs_reference_nm)
    if series.method == 'conventional':
        d = drivetrain
        return transmitted_joint_torque_nm(ref, d.motor_inertia_kgm2, d.load_inertia_kgm2,
                                           d.gear_ratio, d.tire_radius_m,
                                           d.vehicle_mass_share_kg)
    return ref


@dataclass(frozen=True)
class WheelMetrics:
    """Metrics of one wheel of one run (definitions in docs/metrics.md).

    Times in s, torques in N m. ``largest_impact`` is the impact of largest |peak|; the RMS
    window is ``[rms_from_s, rms_to_s]`` = [max(2 s, first collision), end time]; RMS values are
    NaN where a signal is missing (estimate for the conventional method). A run that ends
    before the window starts (``rms_to_s < rms_from_s``) does not reach it:
    ``rms_window_reached`` is False and the RMS values are NaN: not judged, never an RMS over
    an inverted window.
    """

    wheel: str
    method: str
    n_collisions: int  # collisions up to end_time_s
    collisions: tuple[Collision, ...]  # all collisions of the run (also after end_time_s)
    impacts: tuple[Impact, ...]
    first_impact: Impact | None
    largest_impact: Impact | None
    end_time_s: float
    load_velocity_at_end_radps: float
    rms_from_s: float
    rms_to_s: float
    tracking_rms_nm: float
    estimate_rms_nm: float
    #: RMS of the estimate minus its zero-phase 20 Hz low-pass over the RMS window [N m]
    #: (:func:`estimate_vibration_rms`); NaN without an estimate.
    estimate_vibration_rms_nm: float = math.nan
    #: False when the run ends before the RMS window starts (rms_to_s < rms_from_s): the RMS
    #: values are NaN, not judged (docs/metrics.md, "What is judged when").
    rms_window_reached: bool = True

    @property
    def first_impact_peak_nm(self) -> float:
        """Peak Ts of the first impact [N m] (NaN without collision)."""
        return self.first_impact.peak_joint_torque_nm if self.first_impact else math.nan

    @property
    def largest_impact_peak_nm(self) -> float:
        """Peak Ts of the largest impact [N m] (NaN without collision)."""
        return self.largest_impact.peak_joint_torque_nm if self.largest_impact else math.nan


def _rms_or_nan(stamps: IntArray, a: FloatArray, b: FloatArray, t0: float, t1: float) -> float:
    sel = _window(stamps, t0, t1) & np.isfinite(a) & np.isfinite(b)
    if not np.any(sel):
        return math.nan
    return rms(stamps[sel], a[sel], b[sel], t0, t1)


def compute_wheel_metrics(series: WheelSeries,
                          drivetrain: WheelParams = WheelParams(),
                          end_time_s: float = 10.0, rms_start_s: float = 2.0,
                          window_s: float = 0.1, from_time_s: float = 0.0) -> WheelMetrics:
    """All metrics of one wheel. If the run ends before ``end_time_s``, its last stamp is used.

    ``from_time_s`` [s]: collisions before it are not counted (a pre-meshed run: the contact
    that the pre-meshing phase makes on purpose, before the reference starts, is no collision
    of the method; docs/metrics.md). The RMS window starts no earlier than it either.
    Raises ValueError for an empty ground-truth series.
    """
    stamps = series.gt_stamp_ns
    if stamps.size == 0:
        raise ValueError(f'{series.wheel}: no ground-truth samples')
    end_s = min(end_time_s, float(stamps[-1]) / NS_PER_S)
    cols = [c for c in detect_collisions(stamps, series.torsion_angle_rad,
                                         series.backlash_width_rad,
                                         series.torsional_velocity_radps)
            if c.stamp_ns >= from_time_s * NS_PER_S]
    rms_start_s = max(rms_start_s, from_time_s)
    ref = joint_torque_reference_nm(series, drivetrain)
    imps = impacts(stamps, series.joint_torque_nm, ref, cols, window_s)
    in_time = [i for i in imps if i.collision.stamp_ns <= end_s * NS_PER_S]
    first = in_time[0] if in_time else None
    largest = max(in_time, key=lambda i: abs(i.peak_joint_torque_nm)) if in_time else None
    t0 = max(rms_start_s, cols[0].time_s) if cols else rms_start_s
    est = _on(stamps, series.cs_stamp_ns, series.cs_estimate_nm)
    reached = t0 <= end_s
    nan = math.nan
    return WheelMetrics(
        wheel=series.wheel, method=series.method,
        n_collisions=sum(1 for c in cols if c.stamp_ns <= end_s * NS_PER_S),
        collisions=tuple(cols), impacts=tuple(imps), first_impact=first, largest_impact=largest,
        end_time_s=end_s,
        load_velocity_at_end_radps=value_at(stamps, series.load_velocity_radps, end_s),
        rms_from_s=t0, rms_to_s=end_s,
        tracking_rms_nm=(_rms_or_nan(stamps, series.joint_torque_nm, ref, t0, end_s)
                         if reached else nan),
        estimate_rms_nm=_rms_or_nan(stamps, est, series.joint_torque_nm, t0, end_s)
        if reached else nan,
        estimate_vibration_rms_nm=estimate_vibration_rms(series.cs_stamp_ns,
                                                         series.cs_estimate_nm, t0, end_s)
        if reached else nan,
        rms_window_reached=reached,
    )


@dataclass(frozen=True)
class RunMetrics:
    """Metrics of one run: per wheel (by name) and the vehicle speed at the end time [m/s]."""

    method: str
    wheels: dict[str, WheelMetrics] = field(default_factory=dict)
    end_time_s: float = math.nan
    vehicle_speed_at_end_mps: float = math.nan


def compute_run_metrics(wheels: Sequence[WheelSeries], vehicle: VehicleSeries | None,
                        drivetrain: WheelParams | Mapping[str, WheelParams] = WheelParams(),
                        end_time_s: float = 10.0, rms_start_s: float = 2.0,
                        window_s: float = 0.1,
                        from_time_s: Mapping[str, float] | None = None) -> RunMetrics:
    """Metrics of every wheel and the vehicle speed at ``min(end_time_s, last stamp)``.

    ``drivetrain``: the plant's WheelParams (inertias, gear ratio, tyre radius, mass share: the
    conventional method's joint-torque reference needs them), one for all wheels or one per
    wheel name; a wheel not named gets Table III. ``from_time_s``: per wheel, the time [s]
    from which collisions count (compute_wheel_metrics; 0 for a wheel not named).
    """
    def params(wheel: str) -> WheelParams:
        if isinstance(drivetrain, WheelParams):
            return drivetrain
        return drivetrain.get(wheel, WheelParams())
    starts = from_time_s or {}
    per = {w.wheel: compute_wheel_metrics(w, params(w.wheel), end_time_s, rms_start_s, window_s,
                                          starts.get(w.wheel, 0.0))
           for w in wheels}
    methods = {w.method for w in wheels}
    method = methods.pop() if len(methods) == 1 else '+'.join(sorted(methods)) or 'unknown'
    speed, end_s = math.nan, end_time_s
    if vehicle is not None and vehicle.stamp_ns.size:
        end_s = min(end_time_s, float(vehicle.stamp_ns[-1]) / NS_PER_S)
        speed = value_at(vehicle.stamp_ns, vehicle.speed_mps, end_s)
    elif per:
        end_s = min(m.end_time_s for m in per.values())
    return RunMetrics(method, per, end_s, speed)


def _reduction_pct(conventional: float, proposed: float) -> float:
    if not (math.isfinite(conventional) and math.isfinite(proposed)) or conventional == 0.0:
        return math.nan
    return (conventional - proposed) / conventional * 100.0


@dataclass(frozen=True)
class WheelComparison:
    """Conventional vs proposed on one wheel; reductions in % = (conv - prop) / conv * 100.

    Impact reductions are computed on |peak| [N m].
    """

    wheel: str
    collisions_conventional: int
    collisions_proposed: int
    collision_reduction_pct: float
    largest_impact_conventional_nm: float
    largest_impact_proposed_nm: float
    largest_impact_reduction_pct: float
    first_impact_conventional_nm: float
    first_impact_proposed_nm: float
    first_impact_reduction_pct: float


@dataclass(frozen=True)
class Comparison:
    """Both wheels plus the vehicle speeds at the end time [m/s] and their difference [%]."""

    wheels: dict[str, WheelComparison]
    speed_conventional_mps: float
    speed_proposed_mps: float
    speed_difference_pct: float


def compare(conventional: RunMetrics, proposed: RunMetrics) -> Comparison:
    """Reductions of the proposed run against the conventional run, per wheel in both.

    speed_difference_pct = (V_prop - V_conv) / V_conv * 100 at the end time.
    """
    out: dict[str, WheelComparison] = {}
    for name in sorted(set(conventional.wheels) & set(proposed.wheels)):
        c, p = conventional.wheels[name], proposed.wheels[name]
        lc, lp = abs(c.largest_impact_peak_nm), abs(p.largest_impact_peak_nm)
        fc, fp = abs(c.first_impact_peak_nm), abs(p.first_impact_peak_nm)
        out[name] = WheelComparison(
            name, c.n_collisions, p.n_collisions,
            _reduction_pct(float(c.n_collisions), float(p.n_collisions)),
            lc, lp, _reduction_pct(lc, lp), fc, fp, _reduction_pct(fc, fp))
    vc, vp = conventional.vehicle_speed_at_end_mps, proposed.vehicle_speed_at_end_mps
    diff = ((vp - vc) / vc * 100.0 if math.isfinite(vc) and math.isfinite(vp) and vc != 0
            else math.nan)
    return Comparison(out, vc, vp, diff)

"""Safety rules of the CAN bridge, per wheel; no ROS import, time passed in explicitly.

Two rules, and every fault ends in zero torque:

- ``CommandWatchdog``: the torque sent to an inverter is the controller's command only while
  the watchdog is healthy. A command that is non-finite, beyond ``max_abs_torque_nm``, malformed
  or older than ``command_max_age_s`` (its stamp is the encoder stamp it answers), or no valid
  command for ``command_timeout_s``, latches a fault: zero torque with Enable = 0 until
  ``recovery_good_commands_n`` consecutive valid commands arrived (each at most
  ``command_timeout_s`` after the previous one). The watchdog starts faulted (no command yet), so
  a controller must prove it is alive before the first non-zero torque reaches the motor.
- ``EncoderAssembler``: an encoder message is made only of a motor-side and a load-side frame of
  the same sample (same alive counter), both valid, and no older than ``encoder_timeout_s`` when
  the pair is complete. Everything else is dropped and counted (corrupt frames never get here:
  the codec's ``FrameReceiver`` drops them first).
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import math

from rgiwm_can_bridge.codec import (TORQUE_LSB_NM, EncoderFrame, MultiTurnUnwrapper, Side)

__all__ = ['SafetyParams', 'FaultReason', 'TorqueDecision', 'ZERO_TORQUE', 'CommandWatchdog',
           'EncoderSample', 'EncoderAssembler', 'MAX_FRAME_TORQUE_NM']

#: Largest torque the TorqueCommand signal can carry (int16 * 0.01 N m).
MAX_FRAME_TORQUE_NM: float = 32767 * TORQUE_LSB_NM


@dataclasses.dataclass(frozen=True)
class SafetyParams:
    """Limits and timeouts of one wheel (the same for both)."""

    #: no valid command for this long (s) -> fault, zero torque
    command_timeout_s: float = dataclasses.field(default=0.02, metadata={'gt': 0.0})
    #: a command whose stamp is further than this (s) from the car's clock is late -> fault
    command_max_age_s: float = dataclasses.field(default=0.02, metadata={'gt': 0.0})
    #: |T_m| above this (N m) -> fault, zero torque (not clamped: a wild controller is a fault)
    max_abs_torque_nm: float = dataclasses.field(
        default=100.0, metadata={'gt': 0.0, 'max': MAX_FRAME_TORQUE_NM})
    #: consecutive valid commands that clear a latched fault
    recovery_good_commands_n: int = dataclasses.field(default=10, metadata={'min': 1})
    #: an encoder sample older than this (s) when complete is dropped
    encoder_timeout_s: float = dataclasses.field(default=0.005, metadata={'gt': 0.0})


class FaultReason(str, enum.Enum):
    """Why a wheel's watchdog holds zero torque."""

    NO_COMMAND = 'no valid command yet'
    TIMEOUT = 'command timeout'
    NON_FINITE = 'non-finite command'
    OVER_LIMIT = 'command beyond the torque limit'
    LATE = 'late command (stale stamp)'
    MALFORMED = 'malformed command message'
    SHUTDOWN = 'bridge shutting down'


@dataclasses.dataclass(frozen=True)
class TorqueDecision:
    """What goes into the torque frame: ``torque_nm`` (N m), ``enable``, and why (None = ok)."""

    torque_nm: float
    enable: bool
    fault: FaultReason | None = None


#: The frame every fault ends in.
ZERO_TORQUE = TorqueDecision(0.0, False, None)


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


class CommandWatchdog:
    """Command validation and timeout of one wheel, with a latched fault (see module doc).

    Times are integer nanoseconds of one monotonic clock (``now_ns``); a command's stamp age is
    passed separately (``stamp_age_ns`` = car clock now - header.stamp), since the stamp is in
    the car's wall clock. ``counts`` keys: ``commands``, ``passed``, ``latches``, ``recoveries``,
    and one per FaultReason name (``TIMEOUT`` counts watchdog trips).
    """

    def __init__(self, params: SafetyParams, now_ns: int) -> None:
        self.params = params
        self._timeout_ns = _ns(params.command_timeout_s)
        self._max_age_ns = _ns(params.command_max_age_s)
        self._last_valid_ns: int = now_ns
        self._good_n = 0
        self.fault: FaultReason | None = FaultReason.NO_COMMAND
        self.counts: collections.Counter[str] = collections.Counter()

    @property
    def healthy(self) -> bool:
        return self.fault is None

    def _latch(self, reason: FaultReason) -> None:
        if self.fault is None:
            self.counts['latches'] += 1
        self.fault = reason
        self._good_n = 0

    def _zero(self) -> TorqueDecision:
        return TorqueDecision(0.0, False, self.fault)

    def on_command(self, torque_nm: float, now_ns: int,
                   stamp_age_ns: int | None = None, malformed: bool = False) -> TorqueDecision:
        """Validate one command; return the torque to send for it (zero while faulted)."""
        self.counts['commands'] += 1
        self.check(now_ns)
        reason = None
        if malformed:
            reason = FaultReason.MALFORMED
        elif not math.isfinite(torque_nm):
            reason = FaultReason.NON_FINITE
        elif abs(torque_nm) > self.params.max_abs_torque_nm:
            reason = FaultReason.OVER_LIMIT
        elif stamp_age_ns is not None and abs(stamp_age_ns) > self._max_age_ns:
            reason = FaultReason.LATE
        if reason is not None:
            self.counts[reason.name] += 1
            self._latch(reason)
            return self._zero()
        self._last_valid_ns = now_ns
        if self.fault is not None:
            self._good_n += 1
            if self._good_n < self.params.recovery_good_commands_n:
                return self._zero()
            self.fault = None
            self.counts['recoveries'] += 1
        self.counts['passed'] += 1
        return TorqueDecision(float(torque_nm), True, None)

    def check(self, now_ns: int) -> FaultReason | None:
        """Apply the timeout at ``now_ns``; return the fault in force (None when healthy)."""
        if now_ns - self._last_valid_ns > self._timeout_ns:
            if self.fault is None:
                self.counts[FaultReason.TIMEOUT.name] += 1
                self._latch(FaultReason.TIMEOUT)
            else:
                self._good_n = 0     # a recovery streak must be a stream, not a trickle
        return self.fault

    def force(self, reason: FaultReason) -> TorqueDecision:
        """Latch ``reason`` (for example SHUTDOWN) and return the zero decision."""
        self.counts[reason.name] += 1
        self._latch(reason)
        return self._zero()


@dataclasses.dataclass(frozen=True)
class EncoderSample:
    """One complete encoder sample of a wheel: angles in rad (multi-turn), stamp in ns."""

    wheel: str
    stamp_ns: int            #: sample time: receive time of the earlier frame of the pair
    theta_m_rad: float       #: motor side, before the gear
    theta_l_rad: float       #: load side, after the gear
    alive_counter: int


@dataclasses.dataclass
class _Half:
    side: Side
    counter: int
    stamp_ns: int
    theta_rad: float


class EncoderAssembler:
    """Pairs the motor- and load-side frames of one wheel into samples (see module doc).

    ``counts`` keys: ``samples`` (complete and fresh), ``stale`` (pair completed too late, or a
    half waited longer than the timeout), ``unpaired`` (a half replaced by the next sample before
    its partner came), ``encoder_error`` (the encoder flagged its reading invalid).
    """

    def __init__(self, wheel: str, encoder_timeout_s: float) -> None:
        self.wheel = wheel
        self._timeout_ns = _ns(encoder_timeout_s)
        self._unwrap = {Side.MOTOR: MultiTurnUnwrapper(), Side.LOAD: MultiTurnUnwrapper()}
        self._pending: _Half | None = None
        self.counts: collections.Counter[str] = collections.Counter()

    def add(self, frame: EncoderFrame, rx_stamp_ns: int, now_ns: int) -> EncoderSample | None:
        """Feed one valid encoder frame of this wheel; return a sample when one is complete.

        ``rx_stamp_ns`` (when the frame was received) and ``now_ns`` are on the same clock.
        """
        side = Side(frame.side)
        if frame.encoder_error:
            self.counts['encoder_error'] += 1
            if self._pending is not None and self._pending.counter == frame.alive_counter:
                self._pending = None
            return None
        theta = self._unwrap[side].angle_rad(frame.multi_turn_count, frame.single_turn_count)
        pending = self._pending
        if pending is not None and pending.counter == frame.alive_counter \
                and pending.side is not side:
            self._pending = None
            stamp_ns = min(pending.stamp_ns, rx_stamp_ns)
            if now_ns - stamp_ns > self._timeout_ns:
                self.counts['stale'] += 1
                return None
            self.counts['samples'] += 1
            motor, load = (pending.theta_rad, theta) if side is Side.LOAD \
                else (theta, pending.theta_rad)
            return EncoderSample(self.wheel, stamp_ns, motor, load, frame.alive_counter)
        if pending is not None:
            self.counts['unpaired'] += 1
        self._pending = _Half(side, frame.alive_counter, rx_stamp_ns, theta)
        return None

    def expire(self, now_ns: int) -> None:
        """Drop a half sample that has waited longer than the encoder timeout."""
        if self._pending is not None and now_ns - self._pending.stamp_ns > self._timeout_ns:
            self._pending = None
            self.counts['stale'] += 1

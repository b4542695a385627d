"""Safety rules of the CAN bridge, per wheel; no ROS import, time passed in explicitly.

Every fault ends in zero torque with Enable = 0:

- ``CommandWatchdog``: the torque sent to an inverter is the controller's command only while
  the watchdog is healthy. A command is valid only if it **answers an encoder sample this bridge
  published**: its stamp equals the stamp of one of the last ``answer_window_n`` samples
  published for that wheel (``on_sample_published``), that sample was published less than
  ``command_max_age_s`` ago on the bridge's monotonic clock, and no other command answered it
  before. Anything else latches a fault: a stamp that matches no remembered sample
  (``UNANSWERED``: a command source that does not close the loop through this bridge, a stray
  publisher, a stamp made up from a clock), a sample answered twice (``DUPLICATE``: a replay),
  an answer older than ``command_max_age_s`` (``LATE``), a non-finite, over-limit or malformed
  command; and so do no valid command for ``command_timeout_s`` (``TIMEOUT``) and no encoder
  sample published for ``encoder_timeout_s`` (``NO_ENCODER``). A latched fault holds zero
  torque until ``recovery_good_commands_n`` consecutive valid commands arrived, each at most
  ``command_timeout_s`` after the previous one and while samples keep coming (a valid command
  needs a fresh sample, so recovery needs both). The watchdog starts faulted (no command yet):
  a controller must prove it is alive before the first non-zero torque reaches the motor.
- ``EncoderSampler``: one valid encoder frame (CAN FD, both encoders of the wheel at one sample
  instant) is one sample, published only when neither encoder flags its reading invalid and
  the frame is no older than ``encoder_timeout_s`` when it reaches the bridge. Everything else
  is dropped and counted (corrupt frames never get here: the codec's ``FrameReceiver`` drops
  them first).
- ``BusActivity``: the bus is idle when no encoder frame arrived for ``idle_bus_s``.
- ``command_fields``: what the watchdog gets of one torque command message as read from its
  bytes: ``(torque_nm, stamp_ns, malformed)``; bytes that are no JointState at all are
  malformed (and answer no sample).
- ``EmergencyStop``: the operator's stop, for all wheels at once. The bridge starts held (a
  stop persisted before the start: engaged; else pending, until it sees "no stop pending"):
  ``/emergency_stop`` data=true engages it (latched, persisted); only an explicit reset (the
  bridge's Trigger service) releases an engaged stop, and then every wheel's
  ``CommandWatchdog`` still holds zero torque until ``recovery_good_commands_n`` valid
  answering commands arrived *after* the reset. data=false never releases an engaged stop; it
  only ends the start's pending hold when nothing was persisted (see the class doc).
- ``PublisherGuard``: who may command a wheel. The wheel arms with the one publisher matched on
  its command topic when its first command arrives (GID and node name); from then on a
  command may pass only while that publisher is the only one matched or listed on the topic
  (docs/can.md, "Rules in force"). Anything else holds zero torque before the watchdog
  validates the command (``CommandWatchdog.on_command(refused=...)``): another publisher
  (``FOREIGN_PUBLISHER``, named), the armed one gone (``PUBLISHER_GONE``), a new publisher of
  the armed node after it (a restart: re-armed, ``PUBLISHER_CHANGED``, then the normal
  recovery). ROS DDS matches a writer with the reader before any of its data can be taken, so
  at the moment a command is taken every publisher that could have sent it is counted in the
  subscription's matched publishers; the guard needs no publisher identity on the message
  (rclpy's message info has none).
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import math
from collections.abc import Sequence

from rgiwm_can_bridge.codec import TORQUE_LSB_NM, EncoderFrame, MultiTurnUnwrapper

__all__ = ['SafetyParams', 'FaultReason', 'TorqueDecision', 'ZERO_TORQUE', 'CommandWatchdog',
           'command_fields',
           'EncoderSample', 'EncoderSampler', 'BusActivity', 'EmergencyStop',
           'Endpoint', 'gid_text', 'PublisherGuard', 'MAX_FRAME_TORQUE_NM',
           'TIMEOUT_MIN_S', 'TIMEOUT_MAX_S']

#: Largest torque the TorqueCommand signal can carry (int16 * 0.01 N m).
MAX_FRAME_TORQUE_NM: float = 32767 * TORQUE_LSB_NM
#: Bounds of every safety timeout (s), see docs/can.md "Parameter bounds": below one control
#: period (1 ms) a timeout fires on every sample and only busy-loops the receive thread; above
#: 100 ms the motor runs on a stale torque for more than 100 control periods (at 1 kHz), which
#: is no longer a watchdog (a 1e9 s timeout switched it off).
TIMEOUT_MIN_S: float = 0.001
TIMEOUT_MAX_S: float = 0.1
_TIMEOUT_BOUNDS = {'min': TIMEOUT_MIN_S, 'max': TIMEOUT_MAX_S}


@dataclasses.dataclass(frozen=True)
class SafetyParams:
    """Limits and timeouts of one wheel (the same for both)."""

    #: no valid command for this long (s) -> fault, zero torque
    command_timeout_s: float = dataclasses.field(default=0.02, metadata=_TIMEOUT_BOUNDS)
    #: a command answering a sample published longer ago than this (s, bridge's monotonic
    #: clock) is late -> fault
    command_max_age_s: float = dataclasses.field(default=0.02, metadata=_TIMEOUT_BOUNDS)
    #: |T_m| above this (N m) -> fault, zero torque (not clamped: a wild controller is a fault)
    max_abs_torque_nm: float = dataclasses.field(
        default=100.0, metadata={'gt': 0.0, 'max': MAX_FRAME_TORQUE_NM})
    #: consecutive valid commands that clear a latched fault
    recovery_good_commands_n: int = dataclasses.field(default=10,
                                                      metadata={'min': 1, 'max': 1000})
    #: an encoder sample older than this (s) when it reaches the bridge is dropped; no sample
    #: published
    #: for this long (s) -> fault, zero torque
    encoder_timeout_s: float = dataclasses.field(default=0.005, metadata=_TIMEOUT_BOUNDS)
    #: how many of the last published samples per wheel a command may answer (the stamps
    #: remembered); it only bounds memory and work: keep it well above command_max_age_s /
    #: control period (20 at 1 kHz), so that the age decides and an old answer counts as LATE
    #: (100 = 5x, room for the bursts of a sample stream that caught up after a stall)
    answer_window_n: int = dataclasses.field(default=100, metadata={'min': 1, 'max': 1000})


class FaultReason(str, enum.Enum):
    """Why a wheel's watchdog holds zero torque."""

    NO_COMMAND = 'no valid command yet'
    TIMEOUT = 'command timeout'
    NON_FINITE = 'non-finite command'
    OVER_LIMIT = 'command beyond the torque limit'
    LATE = 'late command (answers a sample older than command_max_age_s)'
    UNANSWERED = 'command answers no encoder sample this bridge published'
    DUPLICATE = 'encoder sample answered twice (replayed command)'
    NO_ENCODER = 'no encoder sample (encoder timeout or idle bus)'
    MALFORMED = 'malformed command message'
    EMERGENCY_STOP = 'emergency stop (reset, then a fresh stream of valid commands)'
    SHUTDOWN = 'bridge shutting down'
    #: a controller's last word (rgiwm_control: zero torque stamped 1 ns after the last sample
    #: it accepted): zero torque, latched, counted apart from UNANSWERED so that the normal
    #: end of a run is not reported as a fault
    STOPPED = 'the controller stopped (its last zero-torque command)'
    #: PublisherGuard: a publisher other than the armed one on the wheel's command topic
    FOREIGN_PUBLISHER = 'foreign publisher on the command topic (only the armed one may command)'
    #: PublisherGuard: the armed publisher left the command topic (a new one must arm)
    PUBLISHER_GONE = 'the armed command publisher left'
    #: PublisherGuard: a new publisher of the armed node (a restart) re-armed: zero torque
    #: until a fresh stream of valid commands (or while it is being identified)
    PUBLISHER_CHANGED = ('the command publisher changed (re-armed: a fresh stream of valid '
                         'commands first)')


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
    """Command validation and timeouts of one wheel, with a latched fault (see module doc).

    Times are integer nanoseconds of one monotonic clock (``now_ns``, the bridge's own); sample
    stamps (``stamp_ns``) are only compared for equality, never with a clock. ``counts`` keys:
    ``commands``, ``passed``, ``samples``, ``latches``, ``recoveries``, and one per FaultReason
    name (``TIMEOUT`` and ``NO_ENCODER`` count trips of a healthy wheel). ``NO_ENCODER_resumed``
    counts the ``NO_ENCODER`` trips after which a sample was published again: the difference
    (0 or 1) is a trip at the end of the sample stream, the car stopping sending, which a
    report of the loop's timing tells apart from a gap within the stream.
    """

    def __init__(self, params: SafetyParams, now_ns: int) -> None:
        self.params = params
        self._timeout_ns = _ns(params.command_timeout_s)
        self._max_age_ns = _ns(params.command_max_age_s)
        self._encoder_timeout_ns = _ns(params.encoder_timeout_s)
        self._last_valid_ns: int = now_ns
        self._last_sample_ns: int = now_ns
        #: stamp (ns) of each remembered published sample -> [published at (now_ns), answered]
        self._samples: dict[int, list] = {}
        self._order: collections.deque[int] = collections.deque()
        self._good_n = 0
        self.fault: FaultReason | None = FaultReason.NO_COMMAND
        self.counts: collections.Counter[str] = collections.Counter()
        # always in the diagnostics (0 too), so that a report can tell a bridge that counts
        # it from an older bag that has no such counter
        self.counts['NO_ENCODER_resumed'] = 0
        #: a NO_ENCODER trip not yet followed by a published sample
        self._no_encoder_open = False
        #: True while the emergency stop is engaged (``emergency_stop``/``release_emergency_stop``)
        self.estop_held = False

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

    def on_sample_published(self, stamp_ns: int, now_ns: int) -> None:
        """Record that the sample stamped ``stamp_ns`` is being published at ``now_ns``.

        Call it before the sample leaves the bridge, so that no answer can overtake it."""
        self.counts['samples'] += 1
        self._last_sample_ns = now_ns
        if self._no_encoder_open:
            self._no_encoder_open = False
            self.counts['NO_ENCODER_resumed'] += 1
        if stamp_ns not in self._samples:
            self._order.append(stamp_ns)
        self._samples[stamp_ns] = [now_ns, False]
        while len(self._order) > self.params.answer_window_n:
            del self._samples[self._order.popleft()]

    def _answer_fault(self, stamp_ns: int | None, now_ns: int) -> FaultReason | None:
        entry = self._samples.get(stamp_ns) if stamp_ns is not None else None
        if entry is None:
            return FaultReason.UNANSWERED
        if entry[1]:
            return FaultReason.DUPLICATE
        entry[1] = True                      # answered, whatever the verdict on the torque
        if now_ns - entry[0] > self._max_age_ns:
            return FaultReason.LATE
        return None

    def on_command(self, torque_nm: float, stamp_ns: int | None, now_ns: int,
                   malformed: bool = False,
                   refused: FaultReason | None = None) -> TorqueDecision:
        """Validate one command (``stamp_ns``: its header stamp, the sample it answers); return
        the torque to send for it (zero while faulted). ``refused``: the command may not pass
        whatever it says (``PublisherGuard``: its publisher is not the armed one alone): that
        reason is counted and latched, zero torque, the command is not validated (it answers
        no sample and counts towards no recovery)."""
        self.counts['commands'] += 1
        self.check(now_ns)
        if refused is not None:
            self.counts[refused.name] += 1
            self._latch(refused)
            return self._zero()
        reason = FaultReason.MALFORMED if malformed else self._answer_fault(stamp_ns, now_ns)
        if (reason is FaultReason.UNANSWERED and torque_nm == 0.0 and stamp_ns is not None
                and stamp_ns - 1 in self._samples):
            reason = FaultReason.STOPPED
        if reason is None:
            if not math.isfinite(torque_nm):
                reason = FaultReason.NON_FINITE
            elif abs(torque_nm) > self.params.max_abs_torque_nm:
                reason = FaultReason.OVER_LIMIT
        if reason is not None:
            self.counts[reason.name] += 1
            self._latch(reason)
            return self._zero()
        self._last_valid_ns = now_ns
        if self.estop_held:                  # emergency stop: nothing counts toward recovery
            self._good_n = 0
            return self._zero()
        if self.fault is not None:
            self._good_n += 1
            if self._good_n < self.params.recovery_good_commands_n:
                return self._zero()
            self.fault = None
            self.counts['recoveries'] += 1
        self.counts['passed'] += 1
        return TorqueDecision(float(torque_nm), True, None)

    def check(self, now_ns: int) -> FaultReason | None:
        """Apply the command and encoder timeouts at ``now_ns``; return the fault in force
        (None when healthy)."""
        for reason, last_ns, timeout_ns in (
                (FaultReason.NO_ENCODER, self._last_sample_ns, self._encoder_timeout_ns),
                (FaultReason.TIMEOUT, self._last_valid_ns, self._timeout_ns)):
            if now_ns - last_ns > timeout_ns:
                if self.fault is None:
                    self.counts[reason.name] += 1
                    self._no_encoder_open |= reason is FaultReason.NO_ENCODER
                    self._latch(reason)
                else:
                    self._good_n = 0     # a recovery streak must be a stream, not a trickle
        return self.fault

    # -- emergency stop (driven by EmergencyStop through the node) ---------------------------
    def emergency_stop(self) -> TorqueDecision:
        """Engage the emergency stop on this wheel: latch ``EMERGENCY_STOP`` and hold zero
        torque, whatever arrives, until ``release_emergency_stop``; return the zero decision."""
        self.estop_held = True
        return self.force(FaultReason.EMERGENCY_STOP)

    def hold_for_emergency_stop_state(self) -> None:
        """The bridge's start: hold zero torque (nothing counts towards recovery) until the
        emergency stop's state is known and released (``release_emergency_stop``); the fault
        in force (``NO_COMMAND`` at start) is left as it is."""
        self.estop_held = True
        self._good_n = 0

    def release_emergency_stop(self) -> None:
        """The stop was reset: the fault stays latched; it clears like any other, after
        ``recovery_good_commands_n`` valid commands from now on (none before the reset count)."""
        if self.estop_held:
            self.estop_held = False
            self._good_n = 0
            if self.fault is None:           # cannot happen (engaging latched it); be sure
                self._latch(FaultReason.EMERGENCY_STOP)

    def force(self, reason: FaultReason) -> TorqueDecision:
        """Latch ``reason`` (for example SHUTDOWN) and return the zero decision."""
        self.counts[reason.name] += 1
        self._latch(reason)
        return self._zero()


def command_fields(sample: tuple[int, Sequence[str], Sequence[float]] | None,
                   joint: str) -> tuple[float, int | None, bool]:
    """``(torque_nm, stamp_ns, malformed)`` of one ``<wheel>/motor_torque_command`` as read
    from its bytes (``sample``: ``(stamp_ns, names, effort)``, or None for bytes that are no
    JointState at all, rgiwm_common.cdr_ros.JointStateReader), for
    :meth:`CommandWatchdog.on_command`. Malformed: unreadable, ``effort`` not exactly one
    value, or names given that are not exactly ``[joint]`` (the wheel's motor joint); the
    torque is ``effort[0]`` (NaN when there is none), the stamp None when unreadable."""
    if sample is None:
        return math.nan, None, True
    stamp_ns, names, effort = sample
    malformed = len(effort) != 1 or (len(names) > 0 and list(names) != [joint])
    torque = float(effort[0]) if len(effort) >= 1 else math.nan
    return torque, stamp_ns, malformed


class BusActivity:
    """Idle-bus detection: no encoder frame (of any wheel) for ``idle_bus_s``.

    The node only reports it; each wheel's ``CommandWatchdog`` has already faulted with
    ``NO_ENCODER`` by then (``encoder_timeout_s <= idle_bus_s`` is enforced by the parameter
    loader), so an idle bus never goes with enabled torque."""

    def __init__(self, idle_bus_s: float, now_ns: int) -> None:
        self._idle_ns = _ns(idle_bus_s)
        self._last_frame_ns = now_ns

    def on_encoder_frame(self, now_ns: int) -> None:
        self._last_frame_ns = now_ns

    def idle(self, now_ns: int) -> bool:
        return now_ns - self._last_frame_ns > self._idle_ns


@dataclasses.dataclass(frozen=True)
class EncoderSample:
    """One encoder sample of a wheel: angles in rad (multi-turn), stamp in ns."""

    wheel: str
    stamp_ns: int            #: sample time: receive time of its frame
    theta_m_rad: float       #: motor side, before the gear
    theta_l_rad: float       #: load side, after the gear
    alive_counter: int


class EncoderSampler:
    """One wheel's encoder frames -> samples (see module doc): one frame is one sample.

    Each encoder's 16-bit multi-turn counter is unwrapped (``MultiTurnUnwrapper``) over the
    frames whose readings are valid. ``counts`` keys: ``samples`` (published), ``stale`` (the
    frame reached the bridge more than ``encoder_timeout_s`` after it was received),
    ``encoder_error`` (an encoder flagged its reading invalid: the sample is dropped, both
    readings).
    """

    def __init__(self, wheel: str, encoder_timeout_s: float) -> None:
        self.wheel = wheel
        self._timeout_ns = _ns(encoder_timeout_s)
        self._unwrap_m = MultiTurnUnwrapper()
        self._unwrap_l = MultiTurnUnwrapper()
        self.counts: collections.Counter[str] = collections.Counter()

    def add(self, frame: EncoderFrame, rx_stamp_ns: int, now_ns: int) -> EncoderSample | None:
        """Feed one valid encoder frame of this wheel; return its sample, or None when dropped.

        ``rx_stamp_ns`` (when the frame was received) and ``now_ns`` are on the same clock.
        """
        if frame.motor_encoder_error or frame.load_encoder_error:
            self.counts['encoder_error'] += 1
            return None
        theta_m = self._unwrap_m.angle_rad(frame.motor_multi_turn_count,
                                           frame.motor_single_turn_count)
        theta_l = self._unwrap_l.angle_rad(frame.load_multi_turn_count,
                                           frame.load_single_turn_count)
        if now_ns - rx_stamp_ns > self._timeout_ns:
            self.counts['stale'] += 1
            return None
        self.counts['samples'] += 1
        return EncoderSample(self.wheel, rx_stamp_ns, theta_m, theta_l, frame.alive_counter)


class EmergencyStop:
    """The operator's emergency stop, one for the whole bridge: it acts on every wheel's
    ``CommandWatchdog`` at once. Three states (``state``):

    - ``PENDING``: the bridge's start with nothing persisted: every wheel holds zero torque
      until the bridge has seen the emergency-stop state and it is "not stopped";
    - ``ENGAGED``: a stop holds every wheel at zero torque (persisted in the state file);
    - ``RELEASED``: no stop; the watchdogs decide alone.

    The rules (docs/can.md, "Emergency stop"):

    - The start: ``persisted`` (what the state file said, rgiwm_can_bridge.estopstate) engaged
      -> ``ENGAGED`` (counted ``engaged_at_start``); else ``PENDING``.
    - ``on_message(True, now_ns, wall_ns)`` engages it from any state (counted
      ``stop_messages``; ``engaged`` counts the transitions), persists it (``store.engage``)
      and returns one zero decision per wheel: the node sends those frames at once, from the
      thread that received the message (the stop does not wait for the next command). Each
      watchdog then holds zero torque whatever arrives (fault ``EMERGENCY_STOP``).
    - ``on_message(False, now_ns)`` never releases an engaged stop (counted
      ``release_messages``; returns no decision). A Bool on a topic is not a deliberate act: it
      can be a late or replayed message, a second publisher, the latched last value of a tool
      that is started again, or a script that publishes false when it starts. Ending a stop
      must be a request that gets an answer (the reset service), as a machine's emergency stop
      is reset by a separate deliberate action, never by releasing the button. Its one use:
      in ``PENDING`` (nothing persisted, no stop seen since the start) it is the state "no stop
      pending" and releases the start hold (counted ``no_stop_pending``).
    - ``reset(now_ns)`` releases it from ``ENGAGED`` or ``PENDING`` and returns (success,
      message for the service's reply). From ``ENGAGED`` it first clears the persisted stop
      (``store.clear``); when that fails the stop stays engaged and the reset fails (the stop
      would come back at the next start). Each wheel then still holds zero torque until
      ``recovery_good_commands_n`` valid answering commands arrived after the reset (the
      watchdog's recovery rule; commands received while held never count). A reset while
      released changes nothing and says so (success: the bridge is in the state asked for).

    ``store``: an object with ``engage(since_wall_ns, by) -> str`` and ``clear() -> str`` ('' =
    done, else why not; rgiwm_can_bridge.estopstate.StopStateFile), or None (nothing
    persisted). Times are integer ns of the bridge's monotonic clock (``now_ns``) and of the
    wall clock (``wall_ns``, what the state file records).
    """

    PENDING = 'PENDING'
    ENGAGED = 'ENGAGED'
    RELEASED = 'RELEASED'

    def __init__(self, watchdogs: Sequence[CommandWatchdog], now_ns: int = 0,
                 persisted_engaged: bool = False, store=None) -> None:
        self._watchdogs = list(watchdogs)
        self._store = store
        self.engaged_at_ns: int | None = None
        self.counts: collections.Counter[str] = collections.Counter()
        #: the last failure to persist or clear the stop ('' = none)
        self.store_error = ''
        if persisted_engaged:
            self.state = self.ENGAGED
            self.engaged_at_ns = now_ns
            self.counts['engaged'] += 1
            self.counts['engaged_at_start'] += 1
            for wd in self._watchdogs:
                wd.emergency_stop()
        else:
            self.state = self.PENDING
            for wd in self._watchdogs:
                wd.hold_for_emergency_stop_state()

    @property
    def engaged(self) -> bool:
        return self.state == self.ENGAGED

    @property
    def known(self) -> bool:
        """The bridge has seen the emergency-stop state (engaged or released)."""
        return self.state != self.PENDING

    def on_message(self, stop: bool, now_ns: int, wall_ns: int = 0,
                   by: str = '') -> list[TorqueDecision]:
        """One ``/emergency_stop`` message; the decisions to send now, one per watchdog in the
        order given (empty for data=false)."""
        if not stop:
            self.counts['release_messages'] += 1
            if self.state == self.PENDING:
                self.state = self.RELEASED
                self.counts['no_stop_pending'] += 1
                for wd in self._watchdogs:
                    wd.release_emergency_stop()
            return []
        self.counts['stop_messages'] += 1
        if self.state != self.ENGAGED:
            self.state = self.ENGAGED
            self.engaged_at_ns = now_ns
            self.counts['engaged'] += 1
            if self._store is not None:
                self.store_error = self._store.engage(wall_ns, by)
                if self.store_error:
                    self.counts['persist_errors'] += 1
        return [wd.emergency_stop() for wd in self._watchdogs]

    def reset(self, now_ns: int) -> tuple[bool, str]:
        """The reset request: (success, message for the reply)."""
        n = self._watchdogs[0].params.recovery_good_commands_n if self._watchdogs else 0
        if self.state == self.RELEASED:
            self.counts['resets_not_engaged'] += 1
            return True, 'emergency stop not engaged: nothing to reset'
        if self.state == self.PENDING:
            self.state = self.RELEASED
            self.counts['resets_at_start'] += 1
            for wd in self._watchdogs:
                wd.release_emergency_stop()
            return True, (f'no stop pending: released by the reset; each wheel stays at zero '
                          f'torque until {n} valid commands in a row')
        if self._store is not None:
            error = self._store.clear()
            if error:
                self.store_error = error
                self.counts['reset_failures'] += 1
                return False, f'emergency stop NOT reset, still engaged: {error}'
        held_s = (now_ns - self.engaged_at_ns) / 1e9 if self.engaged_at_ns is not None else 0.0
        self.state = self.RELEASED
        self.engaged_at_ns = None
        self.counts['resets'] += 1
        for wd in self._watchdogs:
            wd.release_emergency_stop()
        return True, (f'emergency stop reset after {held_s:.3f} s; each wheel stays at zero '
                      f'torque until {n} valid commands in a row')


def gid_text(gid: bytes) -> str:
    """An endpoint GID as ``ros2 topic info -v`` prints it: ``01.0f.7f.01....``."""
    return '.'.join(f'{b:02x}' for b in gid)


@dataclasses.dataclass(frozen=True)
class Endpoint:
    """One publisher on a topic as the ROS graph lists it: its GID (unique to the writer: a
    restarted process has a new one, whatever its node name) and the fully qualified name of its
    node ('' while the graph does not know it yet: Fast DDS lists an endpoint ~0.2 ms after it
    matched, its node's name 20-80 ms later, measured here)."""

    gid: bytes
    node: str = ''

    def __str__(self) -> str:
        return f'{self.node or "?"} (gid {gid_text(self.gid)})'


class PublisherGuard:
    """Who may command one wheel: the publisher it armed with, and nobody else.

    ``check(matched, total, now_ns, lookup)`` is asked before each command of the wheel is
    validated (and by the bridge's receive thread in its periodic checks, every 0.5 ms, so that
    a change is latched even when no command comes). ``matched``: the command subscription's
    matched publisher count now; ``total``: the number of publishers it ever matched (the
    matched event's ``total_count``: a publisher that matched and left between two checks
    still shows; None when the middleware has no such event); ``lookup()``: the graph's
    publishers on the topic (Endpoints), called only when ``(matched, total)`` changed since
    the last call or, while the last answer could not decide (an endpoint not listed or not
    named yet), at most every ``retry_ns`` (the fast path is two integer comparisons).
    ``now_ns``: any monotonic clock.
    Returns None when a command taken now may pass, else the FaultReason the watchdog must
    latch for it (zero torque).

    The rules (docs/can.md, "Rules in force"):

    - **arming**: the first time exactly one publisher is matched and listed, the wheel arms
      with it (its GID; its node name as soon as the graph knows it), counted ``armings``.
      Before that: ``NO_COMMAND``.
    - **one owner**: while armed, a command passes only while the armed publisher is the only
      one matched, no other matched since the last check, and the graph (looked at when the
      match status changes) lists no other on the topic. Another one (two matched, another
      listed, or one that matched and left between two checks): ``FOREIGN_PUBLISHER`` for
      every command while it is there, named in
      ``foreign`` and in an event; counted ``foreign_seen`` (once per appearance). When it is
      gone (the armed one alone again) commands pass the guard and the watchdog's normal
      recovery (a fresh stream of valid commands) gives the torque back. An endpoint once
      foreign never arms.
    - **restart**: the armed publisher gone (no publisher matched): ``PUBLISHER_GONE``,
      counted ``gone``. A new single publisher then re-arms only if its node is the armed
      one's (a restarted controller; ``PUBLISHER_CHANGED`` latched once, so that its torque
      comes only after the watchdog's recovery; counted ``rearmings``); until its node name is
      known, ``PUBLISHER_CHANGED``; a publisher of another node is ``FOREIGN_PUBLISHER``.

    ``events``: (level 'info' | 'warning' | 'error', text) for the log, appended on every
    change; the node takes them out. ``foreign_seen_ever``: any foreign publisher this run
    (the bridge's exit code).
    """

    def __init__(self, wheel: str, topic: str, retry_ns: int = 10_000_000) -> None:
        self.wheel = wheel
        self.topic = topic
        self._retry_ns = retry_ns
        self.armed: Endpoint | None = None
        #: the armed publisher left (it is kept: a new one must be of its node)
        self.gone = False
        self.foreign: tuple[Endpoint, ...] = ()
        self.counts: collections.Counter[str] = collections.Counter()
        for key in ('armings', 'rearmings', 'foreign_seen', 'gone', 'lookups'):
            self.counts[key] = 0
        self.events: collections.deque[tuple[str, str]] = collections.deque()
        self.matched = 0
        self._key: tuple[int, int | None] | None = None
        self._armed_total: int | None = None
        self._retry_at: int | None = None
        self._reason: FaultReason | None = FaultReason.NO_COMMAND
        self._once: FaultReason | None = None
        self._refused_gids: set[bytes] = set()
        self._in_foreign = False
        self._announced: tuple[Endpoint, ...] | None = None

    @property
    def foreign_seen_ever(self) -> bool:
        return self.counts['foreign_seen'] > 0

    def check(self, matched: int, total: int | None, now_ns: int, lookup) -> FaultReason | None:
        """The verdict on a command taken now (see the class doc)."""
        if ((matched, total) != self._key
                or (self._retry_at is not None and now_ns >= self._retry_at)):
            pubs = tuple(lookup())         # first: if it raises, the next check asks again
            self.counts['lookups'] += 1
            self._key = (matched, total)
            self.matched = matched
            self._retry_at = None
            self._decide(matched, total, pubs, now_ns)
        once = self._once
        if once is not None:
            self._once = None
            return once
        return self._reason

    # -- the rules ---------------------------------------------------------------------------
    def _say(self, level: str, text: str) -> None:
        self.events.append((level, f'{self.wheel}: {text}'))

    def _retry(self, now_ns: int) -> None:
        self._retry_at = now_ns + self._retry_ns

    def _set_foreign(self, foreign: tuple[Endpoint, ...], matched: int, now_ns: int,
                     why: str = '') -> None:
        """A foreign publisher is there: zero torque while it is (``_reason``)."""
        if not self._in_foreign:
            self._in_foreign = True
            self.counts['foreign_seen'] += 1
        self._reason = FaultReason.FOREIGN_PUBLISHER
        self.foreign = foreign
        self._refused_gids.update(p.gid for p in foreign)
        owner = 1 if self.armed is not None and not self.gone else 0
        if any(not p.node for p in foreign) or matched - owner > len(foreign):
            self._retry(now_ns)                # not all listed or named yet: name them later
        if foreign != self._announced:
            self._announced = foreign
            self._say_foreign(', '.join(str(p) for p in foreign) or 'a publisher not listed '
                              'yet', why, matched)

    def _say_foreign(self, who: str, why: str, matched: int) -> None:
        armed = f'armed: {self.armed}' if self.armed is not None else 'none armed yet'
        self._say('error', f'FOREIGN PUBLISHER on {self.topic}: {who}{why} ({matched} '
                           f'matched; {armed}): zero torque while it is there')

    def _no_foreign(self) -> None:
        self._in_foreign = False
        self.foreign = ()
        self._announced = None

    def _arm(self, cand: Endpoint, total: int | None) -> None:
        rearm = self.armed is not None
        old = self.armed
        self.armed = cand
        self.gone = False
        self._armed_total = total
        self._reason = None
        self._no_foreign()
        if rearm:
            self.counts['rearmings'] += 1
            self._once = FaultReason.PUBLISHER_CHANGED
            self._say('warning', f're-armed with {cand} on {self.topic} (the node of {old}, '
                                 'restarted): zero torque until a fresh stream of valid '
                                 'commands')
        else:
            self.counts['armings'] += 1
            self._say('info', f'armed with {cand} on {self.topic}: only it may command this '
                              'wheel' + ('' if cand.node else ' (its node: when the graph '
                                         'knows it)'))

    def _decide(self, matched: int, total: int | None, pubs: tuple[Endpoint, ...],
                now_ns: int) -> None:
        if self.armed is not None and not self.gone and self._decide_armed(matched, total,
                                                                          pubs, now_ns):
            return
        self._decide_unarmed(matched, total, pubs, now_ns)

    def _decide_armed(self, matched: int, total: int | None, pubs: tuple[Endpoint, ...],
                      now_ns: int) -> bool:
        """The rules while armed; False when the armed publisher was replaced between two
        checks (it is gone now: the rules of :meth:`_decide_unarmed` decide)."""
        armed = self.armed
        others = tuple(p for p in pubs if p.gid != armed.gid)
        listed = len(others) < len(pubs)
        if listed and not armed.node:          # its name has come: record it, say so
            named = next(p for p in pubs if p.gid == armed.gid)
            if named.node:
                self.armed = armed = named
                self._say('info', f'the armed publisher is {armed}')
        if matched == 0:
            self.gone = True
            self.counts['gone'] += 1
            self._reason = FaultReason.PUBLISHER_GONE
            self._no_foreign()
            self._say('warning', f'the armed publisher {armed} left {self.topic}: zero '
                                 'torque; only a new publisher of its node may arm, through '
                                 'a fresh stream of valid commands')
            return True
        if matched == 1 and not others and listed:
            new_match = (total is not None and self._armed_total is not None
                         and total > self._armed_total)
            if self._reason is FaultReason.FOREIGN_PUBLISHER:
                self._say('info', f'foreign publisher gone from {self.topic}: only '
                                  f'{armed} again; torque after a fresh stream of valid '
                                  'commands')
            elif new_match:
                # matched and left between two checks: it may have sent a command; latched
                # once (this command), then the armed one's fresh stream recovers
                self.counts['foreign_seen'] += 1
                self._once = FaultReason.FOREIGN_PUBLISHER
                self._say_foreign('a publisher that matched and left before it could be '
                                  'identified', '', matched)
            self._armed_total = total
            self._reason = None
            self._no_foreign()
            if not armed.node:
                self._retry(now_ns)
            return True
        if matched == 1 and not listed and len(others) == 1:
            # replaced between two checks (gone and a new one): the restart rules below
            self.gone = True
            self.counts['gone'] += 1
            self._say('warning', f'the armed publisher {armed} left {self.topic}: zero '
                                 'torque')
        elif matched == 1 and not pubs:
            self._retry(now_ns)                # not listed (yet): decide when it is
            return True
        else:
            self._set_foreign(others, matched, now_ns)
            return True
        return False

    def _decide_unarmed(self, matched: int, total: int | None, pubs: tuple[Endpoint, ...],
                        now_ns: int) -> None:
        """The rules while not armed: never yet, or the armed one left."""
        armed = self.armed
        if matched == 0:
            self._reason = (FaultReason.PUBLISHER_GONE if self.gone
                            else FaultReason.NO_COMMAND)
            self._no_foreign()
            return
        if matched == 1 and len(pubs) == 1 and pubs[0].gid not in self._refused_gids:
            cand = pubs[0]
            if armed is None:
                self._arm(cand, total)
                if not cand.node:
                    self._retry(now_ns)
            elif not cand.node:
                self._reason = FaultReason.PUBLISHER_CHANGED     # who is it? ask again soon
                self._retry(now_ns)
            elif cand.node == armed.node:
                self._arm(cand, total)
            else:
                self._set_foreign((cand,), matched, now_ns,
                                  why=f' (not of {armed.node}, the armed node, which left)')
            return
        if matched == 1 and not pubs:
            self._reason = (FaultReason.PUBLISHER_CHANGED if self.gone
                            else FaultReason.NO_COMMAND)
            self._retry(now_ns)
            return
        self._set_foreign(pubs, matched, now_ns)

"""ROS 2 node ``can_bridge``: the hardware side of the topic contract over CAN (docs/topics.md).

Thin wrapper around the pure cores (``codec``, ``safety``, ``params``):

- a receive thread (``bus.recv`` with a short timeout; the kernel socket is the deep queue)
  validates every frame (codec), makes each wheel's encoder frame (CAN FD: motor and load
  encoder of one sample instant) one sample (``EncoderSampler``) and publishes
  ``<wheel>/encoders`` (sensor_msgs/JointState, position = [theta_m, theta_l] rad, stamp =
  the sample's time on the car's sample clock, ``epoch + n T``, ``sampleclock``; in lockstep
  the safety checks run on that virtual time, docs/can.md "Time"); it also applies the command
  timeout and, while a wheel is faulted, sends zero-torque frames every
  ``fault_frame_period_s``;
- each published sample is recorded in the wheel's ``CommandWatchdog`` (stamp, monotonic time)
  before it leaves; each ``<wheel>/motor_torque_command`` (JointState, effort = [T_m] N m,
  stamp = the encoder stamp answered) goes through that watchdog, which passes it only if it
  answers one of those samples, fresh and for the first time, and becomes one torque frame;
- before that, each command goes through the wheel's ``PublisherGuard``: it may pass only while
  the publisher the wheel armed with is the only one matched on the command topic (the
  subscription's matched status, read for every command: ~1 us; the graph's endpoint GIDs and
  node names looked up only when it changes); otherwise zero torque (``FOREIGN_PUBLISHER``,
  named in the diagnostics and the log; ``PUBLISHER_GONE``; a restart re-arms through the
  recovery), docs/can.md "Rules in force";
- ``/can_bridge/diagnostics`` (diagnostic_msgs/DiagnosticArray) every ``diagnostics_period_s``
  with every counter; warnings are logged on state changes and throttled (an idle bus logs once);
- ``/emergency_stop`` (std_msgs/Bool, latched) and the service
  ``/can_bridge/reset_emergency_stop`` (std_srvs/Trigger) feed the ``EmergencyStop`` core:
  the bridge starts held (the persisted stop of the state file, rgiwm_can_bridge.estopstate,
  or pending until a latched data=false says "no stop pending" or a reset); data=true sends
  zero torque with Enable = 0 to every wheel from the callback itself, persists the stop, then
  holds it until a reset and a fresh stream of valid commands (docs/can.md "Emergency stop");
  in lockstep no encoder sample is published before the state is known;
- it runs and stops like every rgiwm node (``rgiwm_common.noderun.run_node``: SIGINT/SIGTERM
  set a flag, the spin loop ends). **At the signal** (whichever thread sees the flag first: the
  receive thread within one turn, the command path before the next command) every wheel
  latches ``SHUTDOWN`` and gets a zero-torque frame with Enable = 0 at once, and from then on
  every torque frame is zero with Enable = 0 (one log line says from which frame of each
  wheel); then, in order: the receive thread joined, ``shutdown_zero_frames_n`` zero frames to
  every inverter as the last frames, the bus closed. Exit 0, or ``EXIT_FOREIGN_PUBLISHER`` (5,
  as the launcher's code for it) when a foreign publisher was seen on a command topic.

The parameter file: ``--params-file PATH`` before ``--ros-args`` (a plain argument, byte for
byte whatever the path holds; or, by hand, the ROS parameter ``params_file``, which rcl parses as
YAML; default: the package's config/can_bridge.yaml), read by rgiwm's validating loader. Run
(after ``source scripts/env.sh``, inside the private network namespace when the bus is
udp_multicast):
``python -m rgiwm_can_bridge.node --params-file my.yaml`` (or the entry point
``can_bridge_node`` in ``install/rgiwm_can_bridge/lib/rgiwm_can_bridge/``).
"""

from __future__ import annotations

import array
import collections
import cProfile
import dataclasses
import gc
import os
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import rclpy
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.event_handler import QoSSubscriptionEventType, UnsupportedEventTypeError
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from rgiwm_can_bridge.codec import (EncoderFrame, FrameCodec, FrameKind, FrameReceiver,
                                    AliveCounters, InverterStatusFrame, TorqueCommandFrame)
from rgiwm_can_bridge.codec import warm_up as warm_up_codec
from rgiwm_can_bridge.errors import CodecError
from rgiwm_can_bridge.estopstate import StopStateFile
from rgiwm_can_bridge.fastrecv import FrameSource
from rgiwm_can_bridge.params import BridgeParams, ParameterError, bus_kwargs, load_bridge_params
from rgiwm_can_bridge.safety import (BusActivity, CommandWatchdog, EmergencyStop,
                                     EncoderSampler, Endpoint, FaultReason, PublisherGuard,
                                     TorqueDecision, command_fields)
from rgiwm_can_bridge.sampleclock import SampleClock
from rgiwm_common.cdr import FixedCodec, command_codec, encoder_codec
from rgiwm_common.cdr_ros import JointStateReader
from rgiwm_common.computetime import ComputeTimer
from rgiwm_common.cli import node_file_arguments
from rgiwm_common.contract import (CAN_BRIDGE_DIAGNOSTICS, EMERGENCY_STOP,
                                   EMERGENCY_STOP_RESET_SERVICE, ENCODERS, MOTOR_TORQUE_COMMAND,
                                   motor_joint)
from rgiwm_common.contract_ros import topic_qos
from rgiwm_common.noderun import StopFlag, SubscriptionWaiter, run_node

__all__ = ['CanBridge', 'main', 'DATA_QOS', 'EXIT_FOREIGN_PUBLISHER']

#: Exit code when a foreign publisher was seen on a wheel's command topic during the run: the
#: launcher's code for a foreign publisher (rgiwm_launch.policy.EXIT_FOREIGN_PUBLISHER; the
#: launcher's tests check that the two agree).
EXIT_FOREIGN_PUBLISHER = 5

#: The 1 kHz topics: reliable, depth 1000 (the contract's, docs/topics.md).
DATA_QOS = topic_qos(ENCODERS)
#: A bus timestamp further than this from the car's clock is not used as the sample time (ns).
_STAMP_PLAUSIBLE_NS = 1_000_000_000


def _default_params_file() -> Path:
    try:
        return Path(get_package_share_directory('rgiwm_can_bridge')) / 'config' / \
            'can_bridge.yaml'
    except PackageNotFoundError:
        return Path(__file__).resolve().parents[1] / 'config' / 'can_bridge.yaml'


@dataclasses.dataclass
class _Wheel:
    name: str
    cmd_id: int
    watchdog: CommandWatchdog
    sampler: EncoderSampler
    #: the encoder message's fixed layout (names = the contract's encoder joints): each
    #: sample is packed into its serialized bytes and published as such
    encoder_codec: FixedCodec
    #: the torque commands, taken raw: the strict fixed-layout decoder, rclpy's
    #: deserialize_message for anything else, None for bytes that are no JointState
    command_reader: JointStateReader
    motor_joint: str
    #: who may command this wheel (the publisher it armed with)
    guard: PublisherGuard
    publisher: object = None
    subscription: object = None
    #: the command subscription's matched event (rmw_matched_status_t: current and total
    #: count), read for every command; None when the middleware has no such event
    matched_event: object = None
    last_tx_ns: int = 0
    #: torque frames handed to the bus for this wheel so far (the alive counter's advances)
    tx_seq: int = 0
    #: lockstep: the encoder publisher has matched every expected reader (no more holding)
    readers_matched: bool = False
    #: lockstep: the sample (stamp ns, serialized) held until the readers are matched
    held: tuple[int, bytes] | None = None
    reported_fault: FaultReason | None = FaultReason.NO_COMMAND
    status: InverterStatusFrame | None = None
    counts: collections.Counter = dataclasses.field(default_factory=collections.Counter)
    #: CPU time of the main thread per torque command of this wheel (rgiwm_common.computetime)
    compute: ComputeTimer = dataclasses.field(default_factory=ComputeTimer)
    #: age of each answer on arrival (ns, bridge's monotonic clock) since the last
    #: diagnostics: the loop's round trip from the encoder frame's reception to its answer
    ages_ns: list = dataclasses.field(default_factory=list)
    #: the same over the whole run (for the final diagnostics and the lab report)
    run_ages_ns: array.array = dataclasses.field(default_factory=lambda: array.array('q'))
    #: stamp -> monotonic receive time of the sample's frame (the last few samples)
    rx_mono: collections.OrderedDict = dataclasses.field(
        default_factory=collections.OrderedDict)


class CanBridge(Node):
    """The bridge node (see the module doc). Raises ParameterError / CodecError / can.CanError
    from ``__init__`` for a bad file, DBC or bus."""

    def __init__(self) -> None:
        super().__init__('can_bridge')
        path = node_file_arguments(
            sys.argv, {'params_file': self.declare_parameter('params_file', '').value}
        ).get('params_file') or str(_default_params_file())
        self.params: BridgeParams = load_bridge_params(path)
        p = self.params
        self.codec = FrameCodec(p.dbc_file or None, p.wheels)
        # The car's sample clock: the encoder stamps, and in lockstep the safety clock.
        self.clock = SampleClock(p.time_source)
        self._lockstep = self.clock.lockstep
        now_mono = self._safety_now()
        self.wheels: list[_Wheel] = [
            _Wheel(name=w, cmd_id=self.codec.arbitration_id(FrameKind.TORQUE_COMMAND, w),
                   watchdog=CommandWatchdog(p.safety, now_mono),
                   sampler=EncoderSampler(w, p.safety.encoder_timeout_s),
                   encoder_codec=encoder_codec(w),
                   command_reader=JointStateReader(command_codec(w), 'effort'),
                   motor_joint=motor_joint(w),
                   guard=PublisherGuard(w, MOTOR_TORQUE_COMMAND.name(w)))
            for w in p.wheels]
        self._by_name = {w.name: w for w in self.wheels}
        rx_ids = [self.codec.arbitration_id(FrameKind.ENCODER, w) for w in p.wheels] + \
            [self.codec.arbitration_id(FrameKind.INVERTER_STATUS, w) for w in p.wheels]
        self.receiver = FrameReceiver(self.codec, rx_ids, p.max_counter_delta)
        self.bus = can.Bus(**bus_kwargs(p.bus),
                           can_filters=[{'can_id': i, 'can_mask': 0x7FF} for i in rx_ids])
        # the same frames with less Python per frame on udp_multicast (the lab's bus)
        self._source = FrameSource(self.bus, rx_ids)
        self._tx = AliveCounters()
        self._tx_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._counts: collections.Counter[str] = collections.Counter()
        # idle = no encoder frame for idle_bus_s; counted from the start, so that a bus without
        # a car is reported once, idle_bus_s after start-up
        self._bus_activity = BusActivity(p.idle_bus_s, time.monotonic_ns())
        self._idle = False
        self._last_errors = 0
        #: log throttle (monotonic ns) per call site: checked before the rclpy logger, whose
        #: every call (throttled or not) costs ~6 ms of frame inspection here (cProfile)
        self._log_next: dict[str, int] = {}
        self._log_throttle_ns = int(p.log_throttle_s * 1e9)
        #: CPU time of the receive thread per received frame (rgiwm_common.computetime)
        self._rx_compute = ComputeTimer()
        self._warm_up()
        for wheel in self.wheels:
            wheel.publisher = self.create_publisher(JointState, ENCODERS.name(wheel.name),
                                                    topic_qos(ENCODERS))
        self._opened_mono = time.monotonic_ns()
        self._commands_timer = None
        if p.encoders_before_commands_s > 0:
            self._commands_timer = self.create_timer(0.01, self._listen_when_encoders_seen)
        else:
            self._listen_to_commands()
        self._diag_pub = self.create_publisher(DiagnosticArray, CAN_BRIDGE_DIAGNOSTICS.name(),
                                               topic_qos(CAN_BRIDGE_DIAGNOSTICS))
        self._diag_timer = self.create_timer(p.diagnostics_period_s, self._publish_diagnostics)
        self._init_emergency_stop()
        self._stop = threading.Event()
        self._closed = False
        #: the process's stop signal (run_node's StopFlag, attach_stop); until then a flag
        #: nobody sets
        self._stop_flag = StopFlag()
        #: zero torque for good: the signal has been seen (``_halt``)
        self._halted = False
        self._rx_thread = threading.Thread(
            target=lambda: profiled('can_bridge_rx', self._rx_loop), name='can_rx', daemon=True)
        self._rx_thread.start()
        self.get_logger().info(
            f'{p.bus.interface}:{p.bus.channel} ({self.codec.dbc_path.name}), wheels '
            f'{", ".join(p.wheels)}; time source {p.time_source.mode} (stamps: epoch '
            f'{p.time_source.stamp_epoch} + n * {p.time_source.sample_period_s * 1e3:g} ms); '
            f'command timeout {p.safety.command_timeout_s * 1e3:g} ms, '
            f'|T_m| <= {p.safety.max_abs_torque_nm:g} N m; zero torque until '
            f'{p.safety.recovery_good_commands_n} valid commands arrive')

    def _warm_up(self) -> None:
        """Before any encoder sample is published or a command listened to (so before a
        controller can arm on this bridge; docs/architecture.md, "Warm-up before arming"):
        every step of both per-sample paths once, on throw-away state: the frame codec
        (encode and decode of every frame kind), the sample clock, the encoder sampler and the
        serialized sample, a command read on both paths, the watchdog's decision, the compute
        timer and a diagnostics message built and serialized."""
        p = self.params
        warm_up_codec(self.codec, p.wheels)
        clock = SampleClock(p.time_source)
        now = time.monotonic_ns()
        for wheel in self.wheels:
            frame = EncoderFrame(wheel.name, 0, 1, 0, 2, 0)
            stamp_ns = clock.sample(wheel.name, 0, time.time_ns())
            sample = EncoderSampler(wheel.name, p.safety.encoder_timeout_s).add(
                frame, stamp_ns, stamp_ns)
            if sample is not None:
                wheel.encoder_codec.pack(stamp_ns, sample.theta_m_rad, sample.theta_l_rad)
            reader = JointStateReader(wheel.command_reader.codec, 'effort')
            data = wheel.command_reader.codec.pack(0, 0.0)
            reader.read(data)
            reader.read(data + b'\0' * 64)     # not the fixed layout: rclpy's deserializer
            watchdog = CommandWatchdog(p.safety, now)
            watchdog.on_sample_published(0, now)
            torque, stamp, malformed = command_fields(reader.read(data), wheel.motor_joint)
            watchdog.on_command(torque, stamp, now, malformed)
            watchdog.check(now)
        timer = ComputeTimer()
        timer.start()
        timer.stop(0)
        st = DiagnosticStatus(name='can_bridge: bus', values=[
            KeyValue(key=k, value=v) for k, v in timer.window_values()])
        serialize_message(DiagnosticArray(status=[st]))

    # -- commands only after the encoders (car) -------------------------------------------
    def _listen_to_commands(self) -> None:
        for wheel in self.wheels:
            # raw: the bytes as they came (docs/can.md, "Message path"); a message that does
            # not deserialize reaches the watchdog as MALFORMED instead of being dropped
            sub = self.create_subscription(
                JointState, MOTOR_TORQUE_COMMAND.name(wheel.name),
                lambda data, w=wheel: self._on_command(w, data), topic_qos(MOTOR_TORQUE_COMMAND),
                raw=True)
            try:
                # not added to the executor: read (take_event) on the command path itself
                with sub.handle:
                    wheel.matched_event = _rclpy.EventHandle(
                        sub.handle, QoSSubscriptionEventType.RCL_SUBSCRIPTION_MATCHED)
            except UnsupportedEventTypeError:
                wheel.matched_event = None     # the count alone (docs/can.md, Rules in force)
            with self._state_lock:
                wheel.subscription = sub

    def _listen_when_encoders_seen(self) -> None:
        """Timer (executor thread): subscribe to the commands once every wheel's encoder
        samples were published; refuse to run when none came in time."""
        p = self.params
        silent = [w.name for w in self.wheels if not w.watchdog.counts['samples']]
        if not silent:
            self.destroy_timer(self._commands_timer)
            self._commands_timer = None
            self._listen_to_commands()
            self.get_logger().info('encoder samples of every wheel seen: listening to the '
                                   'torque commands')
            return
        if time.monotonic_ns() - self._opened_mono > p.encoders_before_commands_s * 1e9:
            raise ParameterError(
                f'can_bridge: refusing to start: no encoder samples from {", ".join(silent)} '
                f'within encoders_before_commands_s = {p.encoders_before_commands_s:g} s on '
                f'{p.bus.interface}:{p.bus.channel} (is the car on and the bus wired?)')

    # -- time (docs/can.md, "Time") -------------------------------------------------------
    def _safety_now(self) -> int:
        """The clock of every safety check (ns): the bridge's monotonic clock, or in lockstep
        the virtual time of the latest encoder sample received (rgiwm_can_bridge.sampleclock)."""
        return self.clock.now_ns() if self._lockstep else time.monotonic_ns()

    def _log_due(self, site: str) -> bool:
        """True when the throttled message of call site ``site`` may be logged now (at most
        once per ``log_throttle_s``, like rclpy's throttle_duration_sec, checked first)."""
        now = time.monotonic_ns()
        if now < self._log_next.get(site, 0):
            return False
        self._log_next[site] = now + self._log_throttle_ns
        return True

    def _loop_age(self, wheel: _Wheel, stamp_ns: int, now_mono: int) -> None:
        """Record the loop age of an answer to the sample stamped ``stamp_ns``."""
        rx = wheel.rx_mono.pop(stamp_ns, None)
        if rx is not None:
            age = now_mono - rx
            wheel.ages_ns.append(age)
            wheel.run_ages_ns.append(age)

    def _sample_received(self, wheel: _Wheel, stamp_ns: int) -> None:
        if stamp_ns not in wheel.rx_mono:
            wheel.rx_mono[stamp_ns] = time.monotonic_ns()
            while len(wheel.rx_mono) > 256:
                wheel.rx_mono.popitem(last=False)

    # -- transmit --------------------------------------------------------------------------
    def _send_torque(self, wheel: _Wheel, decision: TorqueDecision, now_mono_ns: int,
                     closing: bool = False) -> None:
        with self._tx_lock:
            if self._closed and not closing:
                return                 # the shutdown frames are the last ones
            if decision.enable and (self._halted or self._stop_flag.event.is_set()):
                # the stop signal came: never Enable = 1 again, whoever decided this frame
                wheel.counts['zeroed_at_stop'] += 1
                decision = TorqueDecision(0.0, False, FaultReason.SHUTDOWN)
            try:
                wheel.tx_seq += 1
                frame = TorqueCommandFrame(wheel.name, self._tx.next(wheel.cmd_id),
                                           decision.torque_nm, decision.enable)
                self.bus.send(self.codec.encode(frame), timeout=0.001)
            except (can.CanError, CodecError) as err:
                wheel.counts['tx_errors'] += 1
                if self._log_due('tx'):
                    self.get_logger().warning(f'{wheel.name}: torque frame not sent: {err}')
                return
            wheel.last_tx_ns = now_mono_ns
            wheel.counts['zero_frames' if not decision.enable else 'torque_frames'] += 1

    def _report_fault(self, wheel: _Wheel) -> None:
        fault = wheel.watchdog.fault
        if fault == wheel.reported_fault:
            return
        wheel.reported_fault = fault
        if fault is FaultReason.SHUTDOWN:
            return                     # the stop's own line says it (_halt), for every wheel
        # throttled per wheel, faults and recoveries apart: a flapping wheel cannot flood the
        # log (each call ~0.2 ms of a thread on the loop) nor hide the other wheel's fault;
        # the diagnostics count every latch and recovery
        if fault is None:
            if self._log_due(f'recovered:{wheel.name}'):
                self.get_logger().info(f'{wheel.name}: commands valid again, torque enabled')
        elif self._log_due(f'fault:{wheel.name}'):
            self.get_logger().warning(f'{wheel.name}: {fault.value}: zero torque')

    # -- who may command a wheel (PublisherGuard) -----------------------------------------
    def _command_publishers(self, wheel: _Wheel) -> list[Endpoint]:
        """The graph's publishers on the wheel's command topic (GID, node name)."""
        return [Endpoint(bytes(i.endpoint_gid),
                         '' if i.node_name == '_NODE_NAME_UNKNOWN_' else
                         f'{i.node_namespace.rstrip("/")}/{i.node_name}')
                for i in self.get_publishers_info_by_topic(MOTOR_TORQUE_COMMAND.name(wheel.name))]

    def _guard(self, wheel: _Wheel) -> FaultReason | None:
        """The guard's verdict on a command of ``wheel`` taken now (under the state lock):
        the matched status (one rmw call, ~1 us), the graph only when it changed."""
        event = wheel.matched_event
        if event is not None:
            status = event.take_event()
            matched, total = status.current_count, status.total_count
        else:
            matched, total = wheel.subscription.get_publisher_count(), None
        return wheel.guard.check(matched, total, time.monotonic_ns(),
                                 lambda: self._command_publishers(wheel))

    def _log_guard(self, wheel: _Wheel) -> None:
        """The guard's events, in the log (not throttled: they come only on changes)."""
        events = wheel.guard.events
        log = self.get_logger()
        while events:
            level, text = events.popleft()
            # one call site per severity: rclpy's logger refuses a severity change at a site
            if level == 'info':
                log.info(text)
            elif level == 'warning':
                log.warning(text)
            else:
                log.error(text)

    # -- commands (executor thread) ------------------------------------------------------------
    def _on_command(self, wheel: _Wheel, data: bytes) -> None:
        """One serialized ``<wheel>/motor_torque_command`` (taken raw), its CPU time
        measured."""
        if self._halted or self._stop_flag.event.is_set():
            self._halt()               # the signal came: no command is looked at any more
            wheel.counts['commands_after_stop'] += 1
            return
        wheel.compute.start()
        now_mono = self._safety_now()
        torque, stamp_ns, malformed = command_fields(wheel.command_reader.read(data),
                                                     wheel.motor_joint)
        if stamp_ns is not None:
            self._loop_age(wheel, stamp_ns, time.monotonic_ns())
        # decided and sent under one lock: a frame on the bus always reflects the state in
        # force when it left, so no enabled frame can follow a fault's first zero frame; the
        # guard first: a command of a foreign publisher is refused before it is validated
        with self._state_lock:
            refused = self._guard(wheel)
            decision = wheel.watchdog.on_command(torque, stamp_ns, now_mono, malformed,
                                                 refused=refused)
            self._send_torque(wheel, decision, now_mono)
        if wheel.guard.events:
            self._log_guard(wheel)
        self._report_fault(wheel)
        wheel.compute.stop(stamp_ns or 0)

    # -- the stop signal -------------------------------------------------------------------
    def attach_stop(self, stop: StopFlag) -> None:
        """The process's stop flag (run_node's): from the moment it is set, zero torque."""
        self._stop_flag = stop

    def _halt(self) -> None:
        """The stop signal: ``SHUTDOWN`` latched on every wheel and a zero-torque frame with
        Enable = 0 to each at once; from now on every frame is zero (``_send_torque``). One log
        line names, per wheel, the number of its first frame after the signal (frames counted
        from 0 since the start, the alive counter's advances) and the state before it."""
        with self._state_lock:
            if self._halted:
                return
            self._halted = True
            now_mono = self._safety_now()
            marks = []
            for wheel in self.wheels:
                was = wheel.watchdog.fault
                decision = wheel.watchdog.force(FaultReason.SHUTDOWN)
                marks.append(f'{wheel.name} from frame #{wheel.tx_seq} (was: '
                             f'{was.name if was is not None else "torque enabled"})')
                self._send_torque(wheel, decision, now_mono)
        self.get_logger().info(
            f'{self._stop_flag.signal_name or "stop"}: zero torque with Enable = 0 on every '
            f'wheel from here on: {", ".join(marks)}')

    # -- receive (own thread) --------------------------------------------------------------
    def _rx_loop(self) -> None:
        p = self.params
        tick_s = min(0.002, p.fault_frame_period_s / 2, p.safety.encoder_timeout_s / 2)
        fault_period_ns = int(p.fault_frame_period_s * 1e9)
        last_periodic = 0
        while not self._stop.is_set():
            try:
                msg = self._source.recv(tick_s)
            except can.CanError as err:
                self._counts['rx_errors'] += 1
                if self._log_due('rx'):
                    self.get_logger().warning(f'CAN receive failed: {err}')
                time.sleep(tick_s)
                continue
            now_mono = self._safety_now()
            # This thread is also the watchdog's clock: nothing may end it but close().
            try:
                if not self._halted and self._stop_flag.event.is_set():
                    self._halt()       # the signal: zero torque now, not after the drain
                if msg is not None:
                    compute = self._rx_compute
                    compute.start()
                    compute.stop(self._handle(msg, now_mono))
                # On every turn, not in _periodic: in lockstep now_mono is virtual time, which
                # stands still while the fake car waits for the answer to a held sample (a
                # release gated on it never came: sample 0 held, the run dead-locked).
                self._release_held()
                if now_mono - last_periodic >= 500_000:
                    last_periodic = now_mono
                    self._periodic(now_mono, fault_period_ns)
            except Exception as err:   # noqa: BLE001 - counted and logged, the loop goes on
                if not rclpy.ok(context=self.context):
                    continue           # shutting down: publishers are gone, close() follows
                self._counts['rx_thread_errors'] += 1
                if self._log_due('rx_thread'):
                    self.get_logger().error(f'receive thread: {type(err).__name__}: {err}')

    def _handle(self, msg: can.Message, now_mono: int) -> int:
        """One received frame; returns the encoder sample's stamp [ns] (else 0)."""
        frame = self.receiver.receive(msg)
        if frame is None:
            if self.receiver.errors() > self._last_errors:
                self._last_errors = self.receiver.errors()
                if self._log_due('dropped'):
                    self.get_logger().warning(f'dropped frame: {self.receiver.last_error}')
            return 0
        if isinstance(frame, EncoderFrame):
            self._bus_activity.on_encoder_frame(time.monotonic_ns())
            now_wall = time.time_ns()
            rx_ns = int(round(msg.timestamp * 1e9)) if msg.timestamp else 0
            if abs(rx_ns - now_wall) > _STAMP_PLAUSIBLE_NS:
                self._counts['bus_stamp_unusable'] += 1
                rx_ns = now_wall
            wheel = self._by_name[frame.wheel]
            # The sample's stamp on the car's sample clock (epoch + n T, n from the counter).
            stamp_ns = self.clock.sample(frame.wheel, frame.alive_counter, rx_ns)
            self._sample_received(wheel, stamp_ns)
            if self._lockstep:             # staleness in virtual time: the sample is at n T
                sample = wheel.sampler.add(frame, stamp_ns, stamp_ns)
            else:
                sample = wheel.sampler.add(frame, rx_ns, now_wall)
            if sample is not None:
                # the serialized JointState (rgiwm_common.cdr): what rclpy would write for the
                # message object, without building one (docs/can.md, "Message path")
                out = wheel.encoder_codec.pack(stamp_ns, sample.theta_m_rad, sample.theta_l_rad)
                if self._readers_ready(wheel):
                    self._publish_sample(wheel, stamp_ns, out)
                else:
                    if wheel.held is not None:
                        wheel.counts['encoder_held_replaced'] += 1
                    wheel.held = (stamp_ns, out)
                    wheel.counts['encoder_held'] += 1
            return stamp_ns
        if isinstance(frame, InverterStatusFrame):
            self._by_name[frame.wheel].status = frame
        return 0

    def _readers_ready(self, wheel: _Wheel) -> bool:
        """Whether a sample of ``wheel`` may be published now: always, unless lockstep holds
        samples until the encoder publisher has matched time_source.lockstep_encoder_subscribers
        readers and the emergency stop's state is known (checked until both, then never again:
        in virtual time the first answer is applied, so it must come after the state)."""
        if wheel.readers_matched:
            return True
        if self._lockstep and not self.estop.known:
            return False
        need = self.params.time_source.lockstep_encoder_subscribers
        if need == 0 or wheel.publisher.get_subscription_count() >= need:
            wheel.readers_matched = True
        return wheel.readers_matched

    def _publish_sample(self, wheel: _Wheel, stamp_ns: int, data: bytes) -> None:
        with self._state_lock:     # recorded before it leaves: no answer overtakes it
            wheel.watchdog.on_sample_published(stamp_ns, self._safety_now())
            self._last_stamp_ns = max(self._last_stamp_ns or stamp_ns, stamp_ns)
            if self._first_stamp_ns is None:
                self._first_stamp_ns = stamp_ns
        wheel.publisher.publish(data)

    def _release_held(self) -> None:
        """Publish a wheel's held sample (lockstep) once its readers are matched."""
        for wheel in self.wheels:
            if wheel.held is not None and self._readers_ready(wheel):
                (stamp_ns, data), wheel.held = wheel.held, None
                self._publish_sample(wheel, stamp_ns, data)

    def _periodic(self, now_mono: int, fault_period_ns: int) -> None:
        for wheel in self.wheels:
            with self._state_lock:
                if wheel.subscription is not None and not self._halted:
                    # a foreign publisher or the armed one gone is latched when it happens,
                    # not only at the next command
                    refused = self._guard(wheel)
                    if refused is not None and wheel.watchdog.fault is not refused:
                        wheel.watchdog.force(refused)
                fault = wheel.watchdog.check(now_mono)
                if fault is not None and now_mono - wheel.last_tx_ns >= fault_period_ns:
                    self._send_torque(wheel, TorqueDecision(0.0, False, fault), now_mono)
            if wheel.guard.events:
                self._log_guard(wheel)
            self._report_fault(wheel)
        idle = self._bus_activity.idle(time.monotonic_ns())
        if idle != self._idle:
            self._idle = idle
            if idle and self._log_due('idle'):
                self.get_logger().warning(
                    f'no encoder frames for {self.params.idle_bus_s:g} s (idle bus)')
            else:
                self.get_logger().info('encoder frames arriving')

    # -- emergency stop (executor thread) --------------------------------------------------
    def _init_emergency_stop(self) -> None:
        self._estop_store = StopStateFile()
        persisted = self._estop_store.read()
        self.estop = EmergencyStop([w.watchdog for w in self.wheels], time.monotonic_ns(),
                                   persisted.engaged, self._estop_store)
        self._estop_frames_n = 0
        #: the newest sample stamp published (ns, the bag's time axis), and its value when the
        #: stop last engaged and was last reset (the report's "when", rgiwm_bags.estopdata)
        self._first_stamp_ns: int | None = None
        self._last_stamp_ns: int | None = None
        self._estop_engaged_stamp_ns: int | None = None
        self._estop_reset_stamp_ns: int | None = None
        if persisted.engaged:
            self.get_logger().warning(f'EMERGENCY STOP {persisted.detail}: zero torque on every '
                                      f'wheel until {EMERGENCY_STOP_RESET_SERVICE}')
        else:
            self.get_logger().info(f'{persisted.detail}: zero torque until the emergency-stop '
                                   f'state is seen ({EMERGENCY_STOP.name()} data=false: no stop '
                                   f'pending) or {EMERGENCY_STOP_RESET_SERVICE}')
        self._estop_sub = self.create_subscription(Bool, EMERGENCY_STOP.name(),
                                                   self._on_emergency_stop,
                                                   topic_qos(EMERGENCY_STOP))
        self._estop_srv = self.create_service(Trigger, EMERGENCY_STOP_RESET_SERVICE,
                                              self._on_reset_emergency_stop)

    def _on_emergency_stop(self, msg: Bool) -> None:
        now_mono = time.monotonic_ns()
        was_engaged, was_known = self.estop.engaged, self.estop.known
        with self._state_lock:
            decisions = self.estop.on_message(bool(msg.data), now_mono, time.time_ns(),
                                              f'can_bridge pid {os.getpid()}')
            # at once, from this callback: both wheels' zero frames, before anything else
            for wheel, decision in zip(self.wheels, decisions):
                self._send_torque(wheel, decision, now_mono)
                self._estop_frames_n += 1
            if decisions and not was_engaged:
                self._estop_engaged_stamp_ns = self._last_stamp_ns
        if decisions and not was_engaged:
            self.get_logger().warning('EMERGENCY STOP: zero torque on every wheel until '
                                      f'{EMERGENCY_STOP_RESET_SERVICE} and fresh commands')
            if self.estop.store_error:
                self.get_logger().error(f'{self.estop.store_error} (the stop holds in this '
                                        'process; a restarted bridge would not know it)')
            self._publish_diagnostics()
        elif not decisions and not was_known and self.estop.known:
            self.get_logger().info(f'{EMERGENCY_STOP.name()} data=false at start: no stop '
                                   'pending; each wheel waits for a fresh stream of valid '
                                   'commands')
            self._publish_diagnostics()
        elif not decisions and self._log_due('estop_false'):
            self.get_logger().warning(
                f'{EMERGENCY_STOP.name()} data=false ignored: only '
                f'{EMERGENCY_STOP_RESET_SERVICE} resets the stop')
        for wheel in self.wheels:
            self._report_fault(wheel)

    def _on_reset_emergency_stop(self, _request: Trigger.Request,
                                 response: Trigger.Response) -> Trigger.Response:
        with self._state_lock:
            was_engaged = self.estop.engaged
            response.success, response.message = self.estop.reset(time.monotonic_ns())
            if was_engaged and not self.estop.engaged:
                self._estop_reset_stamp_ns = self._last_stamp_ns
        (self.get_logger().info if response.success else self.get_logger().error)(
            response.message)
        self._publish_diagnostics()
        return response

    def _estop_status(self) -> DiagnosticStatus:
        p = self.params
        st = DiagnosticStatus(name='can_bridge: emergency_stop',
                              hardware_id=f'{p.bus.interface}:{p.bus.channel}')
        if self.estop.engaged:
            st.level = DiagnosticStatus.ERROR
            st.message = ('ENGAGED: zero torque on every wheel until '
                          f'{EMERGENCY_STOP_RESET_SERVICE}')
        elif not self.estop.known:
            st.level = DiagnosticStatus.WARN
            st.message = ('pending: zero torque until the emergency-stop state is seen '
                          f'({EMERGENCY_STOP.name()} data=false) or a reset')
        else:
            st.level, st.message = DiagnosticStatus.OK, 'not engaged'
        values = dict(self.estop.counts)
        values['state'] = self.estop.state
        values['engaged_now'] = int(self.estop.engaged)
        values['zero_frames_at_stop'] = self._estop_frames_n
        values['state_file'] = str(self._estop_store.path)
        if self.estop.store_error:
            values['state_file_error'] = self.estop.store_error
        for key, stamp in (('engaged_at_stamp_ns', self._estop_engaged_stamp_ns),
                           ('reset_at_stamp_ns', self._estop_reset_stamp_ns),
                           ('first_stamp_ns', self._first_stamp_ns),
                           ('last_stamp_ns', self._last_stamp_ns)):
            if stamp is not None:
                values[key] = stamp
        if self.estop.engaged_at_ns is not None:
            held_ns = time.monotonic_ns() - self.estop.engaged_at_ns
            values['engaged_for_s'] = f'{held_ns / 1e9:.3f}'
        st.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(values.items())]
        return st

    # -- diagnostics -----------------------------------------------------------------------
    def _publish_diagnostics(self, final: bool = False) -> None:
        """Every counter; ``final`` (on close) adds the whole run's loop age."""
        p = self.params
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        # dict(counter) copies atomically under the GIL; the receive thread keeps counting.
        rx = dict(self.receiver.counts)
        bus = DiagnosticStatus(name='can_bridge: bus', hardware_id=f'{p.bus.interface}:'
                               f'{p.bus.channel}')
        errors = self.receiver.errors()
        bus.level = DiagnosticStatus.WARN if self._idle or errors else DiagnosticStatus.OK
        bus.message = ('idle: no encoder frames' if self._idle else 'receiving') + \
            (f', {errors} frames dropped' if errors else '')
        clock = {f'sample_clock_{k}': v for k, v in dict(self.clock.counts).items()}
        clock['time_source'] = f'{p.time_source.mode}, epoch {p.time_source.stamp_epoch}'
        bus.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(rx.items())] + \
            [KeyValue(key=k, value=str(v)) for k, v in sorted(dict(self._counts).items())] + \
            [KeyValue(key=k, value=str(v)) for k, v in sorted(clock.items())] + \
            [KeyValue(key=k, value=v) for k, v in self._rx_compute.window_values()]
        arr.status.append(bus)
        for wheel in self.wheels:
            st = DiagnosticStatus(name=f'can_bridge: {wheel.name}',
                                  hardware_id=f'{p.bus.interface}:{p.bus.channel}')
            fault = wheel.watchdog.fault
            if fault is None and self._idle and not self.clock.lockstep:
                # cannot happen in real time (encoder timeout <= idle); in lockstep the safety
                # clock is virtual and a stalled loop is only reported on the bus status
                fault = FaultReason.NO_ENCODER
            if fault is None:
                st.level, st.message = DiagnosticStatus.OK, 'commands valid, torque enabled'
            elif fault is FaultReason.NO_COMMAND:
                st.level, st.message = DiagnosticStatus.WARN, f'zero torque: {fault.value}'
            else:
                st.level, st.message = DiagnosticStatus.ERROR, f'zero torque: {fault.value}'
            values = {f'encoder_{k}': v for k, v in dict(wheel.sampler.counts).items()}
            values.update({f'command_{k}': v for k, v in dict(wheel.watchdog.counts).items()})
            reader = wheel.command_reader    # how the raw commands were read (Message path)
            values.update({'command_read_fast': reader.fast, 'command_read_general':
                           reader.general, 'command_read_unreadable': reader.unreadable})
            values.update(dict(wheel.counts))
            values['fault'] = fault.name if fault else 'NONE'
            values['emergency_stop_held'] = int(wheel.watchdog.estop_held)
            guard = wheel.guard
            values.update({f'publisher_{k}': v for k, v in dict(guard.counts).items()})
            values['publishers_matched'] = guard.matched
            values['armed_publisher'] = str(guard.armed) if guard.armed is not None else 'none'
            if guard.gone:
                values['armed_publisher'] += ' (gone)'
            values['foreign_publishers'] = ', '.join(str(e) for e in guard.foreign) or 'none'
            if fault is FaultReason.FOREIGN_PUBLISHER:
                st.message += ': ' + values['foreign_publishers']
            ages, wheel.ages_ns = wheel.ages_ns, []
            if ages:
                a = np.asarray(ages, dtype=np.float64) / 1e6
                values['command_age_p50_ms'] = f'{np.percentile(a, 50):.3f}'
                values['command_age_p99_ms'] = f'{np.percentile(a, 99):.3f}'
                values['command_age_max_ms'] = f'{a.max():.3f}'
            if final:
                values.update(_run_ages(wheel.run_ages_ns))
            if wheel.status is not None:
                values['inverter_state'] = wheel.status.state.name
                values['inverter_fault'] = wheel.status.fault.name
                values['inverter_actual_torque_nm'] = f'{wheel.status.actual_torque_nm:.2f}'
            st.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(values.items())] + \
                [KeyValue(key=k, value=v) for k, v in wheel.compute.window_values()]
            arr.status.append(st)
        arr.status.append(self._estop_status())
        self._diag_pub.publish(arr)

    # -- shutdown --------------------------------------------------------------------------
    def exit_code(self) -> int:
        """0, or EXIT_FOREIGN_PUBLISHER (with an ``error:`` line naming them) when a foreign
        publisher was seen on a command topic this run."""
        seen = [w for w in self.wheels if w.guard.foreign_seen_ever]
        if not seen:
            return 0
        print(f'error: can_bridge: a foreign publisher was seen on the torque commands of '
              f'{", ".join(w.name for w in seen)} (zero torque for every command taken while '
              f'it was there; the log names it); exit code {EXIT_FOREIGN_PUBLISHER}',
              file=sys.stderr, flush=True)
        return EXIT_FOREIGN_PUBLISHER

    def close(self) -> None:
        """Stop the receive thread, send zero torque to every inverter, close the bus; the
        final diagnostics (whole-run figures) go out after the last frame."""
        if self._closed:
            return
        self._halt()                   # zero torque first (done already at a signal)
        self._closed = True
        self._stop.set()
        self._rx_thread.join(timeout=2.0)
        now_mono = self._safety_now()
        decision = TorqueDecision(0.0, False, FaultReason.SHUTDOWN)
        for wheel in self.wheels:
            for _ in range(self.params.shutdown_zero_frames_n):
                self._send_torque(wheel, decision, now_mono, closing=True)
        self._source.close()
        self.bus.shutdown()
        self.get_logger().info('bus closed: ' + ', '.join(
            f'{w.name} {w.tx_seq} torque frames in all' for w in self.wheels))
        for wheel in self.wheels:
            if wheel.matched_event is not None:
                wheel.matched_event.destroy_when_not_in_use()
                wheel.matched_event = None
        try:
            self._publish_diagnostics(final=True)
        except Exception as err:  # noqa: BLE001 - the frames are out; report and go on
            print(f'can_bridge: final diagnostics not published: {err}', file=sys.stderr)


def _run_ages(ages_ns: list) -> dict[str, str]:
    """Loop age over the whole run so far: p50/p99/max (ms) and the number of answers."""
    if not ages_ns:
        return {}
    a = np.asarray(ages_ns, dtype=np.float64) / 1e6
    return {'loop_age_run_p50_ms': f'{np.percentile(a, 50):.3f}',
            'loop_age_run_p99_ms': f'{np.percentile(a, 99):.3f}',
            'loop_age_run_max_ms': f'{a.max():.3f}', 'loop_age_run_n': str(a.size)}


def _make_bridge() -> CanBridge:
    try:
        return CanBridge()
    except (CodecError, can.CanError, OSError, ValueError) as err:
        if isinstance(err, ParameterError):
            raise
        raise ParameterError(f'can_bridge: {err}') from None


def main(args: list[str] | None = None) -> int:
    """Entry point ``can_bridge_node``: runs until SIGINT/SIGTERM, exit 0; a bad parameter file,
    DBC or bus prints one line and exits 2."""
    # Two busy threads (receive, executor) share the GIL; at the default 5 ms switch interval a
    # frame could wait as long as the whole encoder timeout for its thread to run.
    sys.setswitchinterval(0.0005)
    if args is not None:
        sys.argv = list(args)
    return profiled('can_bridge', lambda: run_node(_make_bridge, main=_command_loop,
                                                   on_stop=lambda node: node.close()))


#: The executor (diagnostics timer, the command-listening timer, the reset service) runs every
#: this many s: one turn of it costs ~1 ms of the main thread here (cProfile), at 10 ms that was
#: ~10 % of the thread; the commands and the emergency stop never wait for it.
_EXECUTOR_PERIOD_S = 0.05


def _command_loop(node: CanBridge, executor, stop) -> int:
    """The bridge's main thread: the torque commands through a SubscriptionWaiter (rclpy's
    executor costs ~10x a command's own work; measured: ~30 % of this thread), the executor
    only every ``_EXECUTOR_PERIOD_S`` for the timers. A ParameterError of a timer (the bridge
    refusing a bus without encoders) ends the run with exit 2 (run_node)."""
    node.attach_stop(stop)
    waiter = None
    next_spin = 0.0
    while not stop:
        subs = [w.subscription for w in node.wheels]
        if any(s is None for s in subs):
            executor.spin_once(timeout_sec=0.05)
            continue
        if waiter is None:
            # the emergency stop in the same wait set: served as soon as it arrives, not at
            # the executor's next turn (within one control period, docs/can.md)
            waiter = SubscriptionWaiter(node, [*subs, node._estop_sub])
            # start-up done: what exists now lives until the end; the collector's full passes
            # no longer walk it (rclpy, numpy, cantools: most of the heap)
            gc.collect()
            gc.freeze()
        waiter.wait_and_take(_EXECUTOR_PERIOD_S)
        now = time.monotonic()
        if now >= next_spin:
            next_spin = now + _EXECUTOR_PERIOD_S
            executor.spin_once(timeout_sec=0.0)
    node._halt()
    return node.exit_code()


def profiled(name: str, run):
    """``run()``, under cProfile when ``RGIWM_PROFILE_DIR`` is set (scripts/bench_lab.py
    --profile): the statistics go to ``$RGIWM_PROFILE_DIR/<name>.prof``, every thread's main
    function included only for the thread that calls this."""
    out = os.environ.get('RGIWM_PROFILE_DIR')
    if not out:
        return run()
    prof = cProfile.Profile()
    try:
        return prof.runcall(run)
    finally:
        prof.dump_stats(str(Path(out) / f'{name}.prof'))


if __name__ == '__main__':
    sys.exit(main())

"""ROS 2 nodes of rgiwm_control: the per-wheel controller and the torque-reference generator.

Thin wrappers: each turns messages into calls of the cores (law, reference) and publishes the
results. Topics and QoS: docs/topics.md.

Controller (one process per wheel, namespace = wheel name)::

    ros2 run rgiwm_control controller_node --params-file config/controller.yaml \
        --ros-args -r __ns:=/rear_left -p method:=proposed

It is *armed* once the latched reference trajectory has arrived and its outputs are connected
(the hardware side and ``expected_recorders`` recorders): only then does it subscribe to the
encoders, so a lockstep simulator that waits for the encoder subscription never starts before
every input of step 0 is known (determinism) and a recorder sees even the first command. On
SIGINT/SIGTERM it sends a last zero-torque command, drains its publishers and exits. Every
encoder message then gives exactly one motor-torque command stamped with the encoder message's
stamp, computed and published in the same callback, followed by the controller state. Every
decision about a sample (which samples
are used, the reference at the stamp, zero torque for a rejected one) is
:class:`rgiwm_control.core.ControllerCore`'s; a rejected sample gets a zero-torque command,
stamped with its own stamp, no controller state, and a log line (docs/control.md). With
``--scenario-file FILE`` (the launcher passes the run's scenario) the scenario's ``pre_mesh``
namespace adds the pre-meshing start (rgiwm_control.premesh); a pre-meshing timeout answers
zero torque for the rest of the run and the node exits with code 8 when stopped.

Message path (docs/performance.md): the encoder samples are taken raw and read by
:class:`rgiwm_common.cdr_ros.JointStateReader` (the fixed-layout codec of
:mod:`rgiwm_common.cdr` for the expected layout, rclpy's ``deserialize_message`` for any other),
so the core gets the same ``(stamp, names, positions)`` as from a message object. Bytes that are
no JointState at all carry no stamp to answer: they are counted and logged, nothing else (a
typed take dropped them without a trace). The command and the controller state go out as codec
bytes through the typed publishers (subscribers, bags and ``ros2 topic echo`` see the standard
messages), stamped with the sample's own stamp; a sample whose stamp is not in the canonical
form (``nanosec`` >= 1e9, another encoding) is answered with that stamp as it came, through
message objects, as before. The controller state, read by the recorder only, goes out in
batches (rgiwm_interfaces/WheelControllerStateArray, :class:`rgiwm_common.batch.SampleBatcher`):
``node.recorder_batch_steps`` of the parameter file (1..100, default 10; ``-p
recorder_batch_steps:=N`` overrides) states per message; the partial batch is published on
SIGINT/SIGTERM before the last zero-torque command and the drain, so the bag holds the state
of every answered sample (a state with a non-canonical stamp goes out alone, after the batch
before it).

Reference generator::

    ros2 run rgiwm_control reference_node --params-file config/paper_start.yaml \
        --ros-args -p method:=proposed -p use_sim_time:=true

Files are plain arguments before ``--ros-args`` (``--params-file``, ``--scenario-file``;
:func:`rgiwm_common.cli.node_file_arguments`): any path, whatever characters it holds. The ROS
parameters ``params_file``/``scenario_file`` are still read (by hand only: rcl parses ``-p``
values as YAML, so a path with `` #``, ``: `` or quotes does not survive them).
"""

from __future__ import annotations

import gc
import math
import sys
import time

from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rgiwm_interfaces.msg import WheelControllerState, WheelControllerStateArray
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from rgiwm_common import ParameterError, cdr
from rgiwm_common.batch import SampleBatcher
from rgiwm_common.cli import node_file_arguments
from rgiwm_common.cdr_ros import JointStateReader
from rgiwm_common.computetime import ComputeTimer
from rgiwm_common.contract import (CONTROLLER_DIAGNOSTICS, CONTROLLER_STATE, ENCODERS,
                                   MOTOR_TORQUE_COMMAND, TORQUE_REFERENCE, WHEELS, duration_s,
                                   reference_joint, time_ns, wheel_of_namespace)
from rgiwm_common.contract_ros import qos_profile, to_duration_msg, to_time_msg
from rgiwm_common.logthrottle import LogThrottle
from rgiwm_common.noderun import SubscriptionWaiter, run_node
from rgiwm_control.core import ControllerCore, warm_up
from rgiwm_control.design import (ControllerParams, load_controller_node_settings,
                                  load_controller_params)
from rgiwm_control.premesh import PHASE_FAULT, PRE_MESH_FAULT_EXIT_CODE
from rgiwm_control.reference import Trajectory, load_scenario

__all__ = ['ControllerNode', 'ReferenceNode', 'controller_main', 'reference_main']

#: Samples per <wheel>/controller_diagnostics message (1 s at T = 1 ms).
DIAGNOSTICS_SAMPLES = 1000

#: Where the stamp of a serialized message with a std_msgs/Header first lies (CDR, after the
#: 4-byte encapsulation header): sec (int32) and nanosec (uint32).
_STAMP_BYTES = slice(4, 12)


class ControllerNode(Node):
    """One rear wheel's controller (method from the parameter ``method``)."""

    def __init__(self) -> None:
        super().__init__('rgiwm_controller')
        self.declare_parameter('params_file', '')
        self.declare_parameter('method', '')
        self.declare_parameter('wheel', '')
        # Recorders that must be connected to the command and state topics before the
        # controller arms (so that even the first sample of a run is recorded).
        self.declare_parameter('expected_recorders', 0)
        # The scenario file, for its pre-meshing phase only (the reference comes on the topic).
        self.declare_parameter('scenario_file', '')
        # Controller states per <wheel>/controller_state message; -1: the file's node namespace.
        self.declare_parameter('recorder_batch_steps', -1)
        self._expected_recorders = int(self.get_parameter('expected_recorders').value)
        files = node_file_arguments(sys.argv, {
            'params_file': self.get_parameter('params_file').value,
            'scenario_file': self.get_parameter('scenario_file').value})
        path = files.get('params_file', '')
        method = self.get_parameter('method').value
        try:
            wheel = wheel_of_namespace(self.get_parameter('wheel').value
                                       or self.get_namespace())
        except ValueError as err:
            raise ParameterError(f'wheel: {err}; run in a wheel namespace or set the '
                                 'parameter "wheel"') from None
        overrides = {'method': method} if method else {}
        params = (load_controller_params(path, overrides=overrides) if path
                  else ControllerParams(**overrides))
        batch_steps = self.get_parameter('recorder_batch_steps').value
        self.settings = load_controller_node_settings(
            path, overrides={'recorder_batch_steps': batch_steps} if batch_steps != -1 else {})
        self.wheel = wheel
        self.params = params
        scenario_file = files.get('scenario_file', '')
        pre_mesh = load_scenario(scenario_file).pre_mesh if scenario_file else None
        self.core = ControllerCore(params, wheel, pre_mesh=pre_mesh)
        if self.core.premesh is not None:
            pm = self.core.premesh
            self.get_logger().info(
                f'{wheel}: pre-meshing: {pm.command_nm:g} N m (|Tm| <= {pm.limit_nm:g} N m) until '
                f'dtheta <= {pm.threshold_rad:.6f} rad for {pm.cfg.debounce_samples} samples, '
                f'hold {pm.cfg.hold_s:g} s, timeout {pm.cfg.timeout_s:g} s')
        self.reference_joint = reference_joint(wheel, params.method)
        self._step = 0
        self._cmd_pub = self.create_publisher(JointState, MOTOR_TORQUE_COMMAND.name(wheel),
                                              qos_profile(MOTOR_TORQUE_COMMAND.qos))
        self._state_pub = self.create_publisher(WheelControllerStateArray,
                                                CONTROLLER_STATE.name(wheel),
                                                qos_profile(CONTROLLER_STATE.qos))
        self._diag_pub = self.create_publisher(DiagnosticArray, CONTROLLER_DIAGNOSTICS.name(wheel),
                                               qos_profile(CONTROLLER_DIAGNOSTICS.qos))
        # CPU time of this thread per encoder sample (rgiwm_common.computetime).
        self.compute = ComputeTimer()
        self._ref_sub = self.create_subscription(JointTrajectory, TORQUE_REFERENCE.name(wheel),
                                                 self._on_reference,
                                                 qos_profile(TORQUE_REFERENCE.qos))
        self._enc_sub = None
        self._arm_timer = None
        # The per-step messages as fixed-layout codecs (built once).
        self._reader = JointStateReader(cdr.encoder_codec(wheel), 'position')
        self._log_throttle = LogThrottle(1.0)   # s, per call site of the 1 kHz path
        self._cmd_codec = cdr.command_codec(wheel)
        if self._cmd_codec.joint_names != (self.core.motor_joint,):
            raise RuntimeError(f'command codec for {self._cmd_codec.joint_names}, the core '
                               f'answers for {self.core.motor_joint}')
        # The states go out in batches of recorder_batch_steps samples (they are read by the
        # recorder only; rgiwm_common.batch); the partial one before the node exits.
        self._state_codec = cdr.checked_order(cdr.wheel_controller_state_array(
            wheel, params.method, WheelControllerState.get_fields_and_field_types(),
            WheelControllerStateArray.get_fields_and_field_types()),
            cdr.CONTROLLER_STATE_VALUES, 'rgiwm_control.nodes')
        self._state_batcher = SampleBatcher(self._state_codec,
                                            self.settings.recorder_batch_steps,
                                            self._state_pub.publish)
        self._warm_up(pre_mesh)
        self.get_logger().info(
            f'{wheel}: {params.method} controller, T = {params.control_period_s * 1e3:g} ms; '
            f'waiting for {TORQUE_REFERENCE.name(wheel)} ({self.reference_joint})')

    def _warm_up(self, pre_mesh) -> None:
        """Before the controller can arm: every kernel of the 1 kHz path once, on throw-away
        state, so that no sample after arming compiles, loads or allocates anything for the
        first time (docs/architecture.md, "Warm-up before arming"). The core's kernels
        (rgiwm_control.core.warm_up: law, reference interpolation, pre-meshing), then the
        message path with the node's own codecs (pure; the array codec builds its layout per
        batch size on first use): an encoder sample read, a command packed, a full batch of
        states packed (nothing is published: a throw-away batcher), the rare path's
        deserialization, the diagnostics message built and serialized, and the compute timer."""
        warm_up(self.params, self.wheel, self.core.rules, pre_mesh)
        codec = self._reader.codec
        reader = JointStateReader(codec, 'position')
        data = codec.pack(0, 0.0, 0.0)
        stamp_ns, _, _ = reader.read(data)
        cmd = self._cmd_codec.pack(stamp_ns, 0.0)
        assert cmd[_STAMP_BYTES] == data[_STAMP_BYTES]
        deserialize_message(data, JointState)
        # as _answer builds it: step, ten values, limited, phase, four values
        state = (0, *(0.0,) * 10, 0, 0, *(0.0,) * 4)
        assert len(state) == len(cdr.CONTROLLER_STATE_VALUES)
        for n in {1, self.settings.recorder_batch_steps}:
            batcher = SampleBatcher(self._state_codec, n, lambda data: None)
            for k in range(n):
                batcher.append(k, *state)
        deserialize_message(self._state_codec.pack([(0, *state)]), WheelControllerStateArray)
        timer = ComputeTimer()
        timer.start()
        timer.stop(0)
        serialize_message(self._diagnostics(timer))

    # -- reference ---------------------------------------------------------------------------
    def _on_reference(self, msg: JointTrajectory) -> None:
        if list(msg.joint_names) != [self.reference_joint]:
            self.get_logger().error(
                f'reference for {list(msg.joint_names)} ignored: this {self.params.method} '
                f'controller needs [{self.reference_joint}]')
            return
        try:
            trajectory = Trajectory(
                [duration_s(p.time_from_start) for p in msg.points],
                [p.effort[0] if len(p.effort) == 1 else math.nan for p in msg.points])
        except ValueError as err:
            self.get_logger().error(f'reference ignored: {err}')
            return
        self.core.set_reference(trajectory, time_ns(msg.header.stamp))
        if self._enc_sub is None and self._arm_timer is None:
            self._arm_timer = self.create_timer(0.01, self._try_arm)

    def _try_arm(self) -> None:
        """Subscribe to the encoders once the reference is in and the outputs are connected:
        the hardware side (1) and every expected recorder on the command topic, the recorders on
        the state topic."""
        rec = self._expected_recorders
        if (self._cmd_pub.get_subscription_count() < 1 + rec
                or self._state_pub.get_subscription_count() < rec):
            return
        self.destroy_timer(self._arm_timer)
        self._arm_timer = None
        gc.collect()
        gc.freeze()   # start-up objects out of the collector's way on the 1 kHz path
        self._enc_sub = self.create_subscription(JointState, ENCODERS.name(self.wheel),
                                                 self._on_encoders, qos_profile(ENCODERS.qos),
                                                 raw=True)
        self.get_logger().info(f'armed: {len(self.core.trajectory.times_s)} reference points, '
                               f'subscribed to {ENCODERS.name(self.wheel)}')

    def command_zero(self) -> None:
        """On the way out: the partial batch of controller states (no state is lost), then a
        last zero-torque command stamped 1 ns after the last accepted sample (never after a
        rejected one: its stamp may be anything)."""
        self._state_batcher.flush()
        if self.core.last_accepted_stamp_ns is not None:
            self._cmd_pub.publish(self._cmd_codec.pack(self.core.last_accepted_stamp_ns + 1,
                                                       0.0))
        if self._enc_sub is not None:
            self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        """The compute time per sample of the window since the last message, on
        <wheel>/controller_diagnostics (status ``rgiwm_controller/<wheel>``)."""
        self._diag_pub.publish(self._diagnostics(self.compute))

    def _diagnostics(self, timer: ComputeTimer) -> DiagnosticArray:
        st = DiagnosticStatus(name=f'rgiwm_controller/{self.wheel}', hardware_id=self.wheel,
                              message=self.params.method)
        st.values = [KeyValue(key=k, value=v) for k, v in (
            ('samples', str(timer.samples)), *timer.window_values())]
        arr = DiagnosticArray(status=[st])
        stamp = self.core.last_accepted_stamp_ns
        arr.header.stamp = to_time_msg(stamp if stamp is not None else 0)
        return arr

    def read_counts(self) -> str:
        """How the encoder samples were read (the controller's last log line)."""
        r = self._reader
        return (f'{self.wheel}: encoder samples read: {r.fast} fast, {r.general} general, '
                f'{r.unreadable} unreadable')

    # -- control step ------------------------------------------------------------------------
    def _on_encoders(self, data: bytes) -> None:
        """One serialized encoder sample (a raw take), its CPU time measured; the diagnostics
        every DIAGNOSTICS_SAMPLES samples, after it."""
        compute = self.compute
        compute.start()
        stamp_ns = self._answer(data)
        compute.stop(stamp_ns)
        if compute.samples % DIAGNOSTICS_SAMPLES == 0:
            self.publish_diagnostics()

    def _answer(self, data: bytes) -> int:
        """The work of one sample: read, core, command, state; returns the sample's stamp
        [ns] (0 for bytes without one)."""
        sample = self._reader.read(data)
        if sample is None:
            n = self._reader.unreadable
            if not n & (n - 1):   # the 1st, 2nd, 4th, 8th ...
                self.get_logger().error(
                    f'{self.wheel}: unreadable encoder sample ({len(data)} bytes that are no '
                    f'sensor_msgs/JointState): no stamp to answer, ignored ({n} so far)')
            return 0
        stamp_ns, names, positions = sample
        torque_nm, out, fault = self.core.on_sample(stamp_ns, names, positions)
        # The answer carries the sample's own stamp, accepted or not (the lockstep pairing).
        try:
            cmd = self._cmd_codec.pack(stamp_ns, torque_nm)
        except ValueError:   # a stamp outside int32 seconds (only a foreign sample's)
            cmd = None
        stamp = None    # the sample's stamp as a message, when not canonical (see the module doc)
        if cmd is not None and cmd[_STAMP_BYTES] == data[_STAMP_BYTES]:
            self._cmd_pub.publish(cmd)
        else:
            stamp = deserialize_message(data, JointState).header.stamp
            self._cmd_pub.publish(_restamped(self._cmd_codec.pack(0, torque_nm), JointState,
                                             stamp))
        if self.core.clock_warning is not None:
            self.get_logger().warning(self.core.clock_warning)
            self.core.clock_warning = None
        if fault is not None:
            # throttled before the logger is called (rgiwm_common.logthrottle: rclpy's own
            # throttle costs its caller lookup at every sample)
            if self._log_throttle.due('fault', time.monotonic_ns()):
                more = self._log_throttle.take_suppressed('fault')
                self.get_logger().error(f'zero torque commanded: {fault}: '
                                        f'{self.core.fault_detail}'
                                        + (f' ({more} more since the last line)' if more else ''))
            return stamp_ns
        core = self.core
        pm = core.premesh
        if pm is None:
            detected_s = at_mesh_rad = math.nan
        else:
            detected_s = math.nan if pm.detected_ns is None else pm.detected_ns * 1e-9
            at_mesh_rad = pm.detected_dtheta_rad
            if pm.event is not None:   # its log line, once per phase change
                if pm.phase == PHASE_FAULT:
                    self.get_logger().error(f'{self.wheel}: {pm.event}')
                else:
                    self.get_logger().info(f'{self.wheel}: {pm.event}')
                pm.event = None
        # In cdr.CONTROLLER_STATE_VALUES' order (checked against the .msg at start-up).
        state = (self._step, out.reference_nm,
            out.joint_torque_reference_filtered_nm, out.joint_torque_estimate_nm,
            out.torsional_velocity_feedforward_radps, out.torsional_velocity_reference_radps,
            out.motor_velocity_reference_radps, out.motor_velocity_estimate_radps,
            out.load_velocity_estimate_radps, out.motor_torque_unlimited_nm,
            out.motor_torque_command_nm, 1 if out.limited else 0, core.phase,
            core.reference_time_s(stamp_ns), core.torsion_angle_rad, detected_s, at_mesh_rad)
        if stamp is None:
            self._state_batcher.append(stamp_ns, *state)
        else:
            # the rare path: the batch so far, then this state alone with its stamp as it came
            self._state_batcher.flush()
            msg = deserialize_message(self._state_codec.pack([(0, *state)]),
                                      WheelControllerStateArray)
            msg.samples[0].header.stamp = stamp
            self._state_pub.publish(msg)
        self._step += 1
        return stamp_ns


def _restamped(data: bytes, msg_type, stamp):
    """The message of ``data`` with ``header.stamp`` replaced by ``stamp`` (the rare path)."""
    msg = deserialize_message(data, msg_type)
    msg.header.stamp = stamp
    return msg


class ReferenceNode(Node):
    """Publishes each wheel's reference trajectory of the scenario, latched, once."""

    def __init__(self) -> None:
        super().__init__('rgiwm_reference')
        self.declare_parameter('params_file', '')
        self.declare_parameter('method', 'proposed')
        self.declare_parameter('wheels', list(WHEELS))
        path = node_file_arguments(
            sys.argv, {'params_file': self.get_parameter('params_file').value}
        ).get('params_file', '')
        method = self.get_parameter('method').value
        if not path:
            raise ParameterError('--params-file: the scenario file is required')
        if method not in ('proposed', 'conventional'):
            raise ParameterError(f'method: must be proposed or conventional, got {method!r}')
        scenario = load_scenario(path)
        self.scenario = scenario
        stamp = self.get_clock().now().to_msg()
        self._pubs = []
        for wheel in self.get_parameter('wheels').value:
            trajectory = scenario.trajectory(method, wheel)
            msg = JointTrajectory()
            msg.header.stamp = stamp
            msg.joint_names = [reference_joint(wheel, method)]
            for t_s, value in zip(trajectory.times_s, trajectory.values_nm):
                point = JointTrajectoryPoint()
                point.time_from_start = to_duration_msg(t_s)
                point.effort = [value]
                msg.points.append(point)
            pub = self.create_publisher(JointTrajectory, TORQUE_REFERENCE.name(wheel),
                                        qos_profile(TORQUE_REFERENCE.qos))
            pub.publish(msg)
            self._pubs.append(pub)
            self.get_logger().info(f'{wheel}: {method} reference "{scenario.name}" '
                                   f'({len(msg.points)} points) from t = '
                                   f'{time_ns(stamp) / 1e9:.9f} s')


def _controller_loop(node: ControllerNode, executor, stop) -> int:
    """Spin the executor until armed, then serve the encoders through a SubscriptionWaiter
    (the executor, ~10x the cost of the control step, still runs every 100 samples)."""
    waiter = None
    n = 0
    while not stop:
        if node._enc_sub is None:
            executor.spin_once(timeout_sec=0.05)
            continue
        if waiter is None:
            waiter = SubscriptionWaiter(node, [node._enc_sub])
        n += waiter.wait_and_take(0.05)
        if n >= 100:
            n = 0
            executor.spin_once(timeout_sec=0.0)
    node.get_logger().info(node.read_counts())
    if node.core.phase == PHASE_FAULT:
        # The pre-meshing timed out: zero torque was answered since; say so in the exit code.
        print(f'error: {node.wheel}: pre-meshing timed out; exit code {PRE_MESH_FAULT_EXIT_CODE}',
              file=sys.stderr)
        return PRE_MESH_FAULT_EXIT_CODE
    return 0


def controller_main() -> int:
    """Entry point of controller_node."""
    return run_node(ControllerNode, main=_controller_loop, on_stop=ControllerNode.command_zero)


def reference_main() -> int:
    """Entry point of reference_node."""
    return run_node(ReferenceNode)

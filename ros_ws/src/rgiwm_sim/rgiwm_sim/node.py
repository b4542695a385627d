"""ROS 2 node of the plant simulator: the hardware side of the topic contract (docs/topics.md).

    ros2 run rgiwm_sim sim_node --params-file config/plant.yaml --ros-args -p mode:=lockstep

(``--params-file`` is a plain argument, byte for byte whatever the path holds; the ROS
parameter ``params_file`` is still read, by hand only: rcl parses ``-p`` values as YAML.)

Modes:
- **lockstep**: publish the encoder samples of step k (stamp k*T), wait until every wheel's
  command stamped k*T has arrived, advance one control period, repeat. Deterministic and as fast
  as the graph allows. A missing command past ``lockstep_timeout_s`` (wall time) ends the run
  with an error naming the wheel and the step (exit code 3). Any other command (another stamp,
  a second one for the step, a wrong joint, a non-finite effort) is rejected and counted
  (:class:`rgiwm_sim.lockstep.CommandGate`); a run that rejected any ends, once complete, with
  one line on stderr and exit code 7 (REJECTED_EXIT_CODE). Before step 0 the node waits until
  every wheel's encoder topic has ``1 + expected_recorders`` subscribers and the other per-step
  topics ``expected_recorders``, so that nothing is published before a recorder listens.
- **realtime**: a wall-clock loop at the control period; deadlines are computed from the
  previous deadline (no drift); each tick applies the newest command stamped with the previous
  step, or holds the last one and counts a late command; commands stamped after the current
  step, with a wrong joint or non-finite are rejected as in lockstep.
In both modes a non-finite command is never applied: it is logged and counted, and that wheel
gets zero torque. The run ends after ``duration_s`` of simulation time (0: never).

Message path (docs/performance.md): the per-step messages go out as bytes packed by
the fixed-layout codecs of :mod:`rgiwm_common.cdr` (built once, from the rclpy classes'
fields), through the typed publishers, so every subscriber, bag and ``ros2 topic echo`` sees
the same standard messages. ``<wheel>/ground_truth``, read by the recorder only, carries
``sim.recorder_batch_steps`` (1..100, default 10; ``-p recorder_batch_steps:=N`` overrides)
consecutive samples per message (rgiwm_interfaces/WheelGroundTruthArray,
:class:`rgiwm_common.batch.SampleBatcher`); the partial batch goes out when the run ends or is
stopped, so the bag holds every sample. The commands are taken raw and read by
:class:`rgiwm_common.cdr_ros.JointStateReader`: the codec for the expected layout, rclpy's
``deserialize_message`` for any other, so the gate gets the same ``(stamp, names, effort)`` as
from a message object. Bytes that are no JointState at all are counted
(``unreadable_commands`` on /sim/diagnostics) and logged, never applied.
"""

from __future__ import annotations

import gc
import os
import sys
import time

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from rgiwm_common import ParameterError, build_dataclass
from rgiwm_common import cdr
from rgiwm_common.cdr_ros import JointStateReader
from rgiwm_common.cli import node_file_arguments
from rgiwm_common.computetime import ComputeTimer
from rgiwm_common.contract import (CLOCK, ENCODERS, MOTOR_TORQUE_COMMAND, SIM_DIAGNOSTICS,
                                   motor_joint, seconds_to_ns)
from rgiwm_common.contract_ros import qos_profile, to_time_msg
from rgiwm_common.noderun import SubscriptionWaiter, drain_publishers, run_node
from rgiwm_sim.diagnostics import (COMPUTE_STATUS, REJECTED_TOTAL_KEY, rejected_key,
                                  wheel_status_name)
from rgiwm_sim.lockstep import REASONS, REJECTED_EXIT_CODE, CommandGate
from rgiwm_sim.plant import Plant, warm_up
from rgiwm_sim.settings import SimSettings, load_sim_config
from rgiwm_sim.schedule import TickSchedule, busy_wait_s_for_policy
from rgiwm_sim.truth import GroundTruthPublisher

__all__ = ['SimSettings', 'SimNode', 'load_sim_config', 'main']

class SimNode(Node):
    """The simulated car (see the module doc)."""

    def __init__(self) -> None:
        super().__init__('rgiwm_sim')
        self.declare_parameter('params_file', '')
        self.declare_parameter('mode', '')
        # dynamic typing: `-p duration_s:=10` (an integer on the command line) is fine too.
        self.declare_parameter('duration_s', -1.0, ParameterDescriptor(dynamic_typing=True))
        self.declare_parameter('expected_recorders', -1)
        self.declare_parameter('recorder_batch_steps', -1)
        plant_params, settings = load_sim_config(node_file_arguments(
            sys.argv, {'params_file': self.get_parameter('params_file').value}
        ).get('params_file', ''))
        overrides = {}
        if self.get_parameter('mode').value:
            overrides['mode'] = self.get_parameter('mode').value
        duration = self.get_parameter('duration_s').value
        if isinstance(duration, bool) or not isinstance(duration, (int, float)):
            raise ParameterError(f'parameter duration_s: expected a number, got {duration!r}')
        if duration >= 0.0:
            overrides['duration_s'] = float(duration)
        if self.get_parameter('expected_recorders').value >= 0:
            overrides['expected_recorders'] = self.get_parameter('expected_recorders').value
        if self.get_parameter('recorder_batch_steps').value != -1:
            overrides['recorder_batch_steps'] = self.get_parameter('recorder_batch_steps').value
        if overrides:
            values = {f: getattr(settings, f) for f in SimSettings.__dataclass_fields__}
            settings = build_dataclass(SimSettings, {**values, **overrides}, where='parameter ')
        self.settings = settings
        self.plant = Plant(plant_params)
        self.wheels = plant_params.wheel_names
        self.period_ns = seconds_to_ns(plant_params.control_period_s)
        self.clock_every = max(1, int(round(settings.clock_period_s
                                            / plant_params.control_period_s)))
        def pub(msg_type, topic, wheel=None):
            return self.create_publisher(msg_type, topic.name(wheel), qos_profile(topic.qos))
        self._encoder_pubs = [pub(JointState, ENCODERS, w) for w in self.wheels]
        # The ground truth, the vehicle velocity and the collisions (rgiwm_sim.truth, the lab
        # car's too): in batches of recorder_batch_steps samples (read by the recorder only).
        self.truth = GroundTruthPublisher(self, self.plant, self.wheels, self.period_ns,
                                          settings.recorder_batch_steps, 'rgiwm_sim.node')
        self._clock_pub = pub(Clock, CLOCK)
        self._diag_pub = pub(DiagnosticArray, SIM_DIAGNOSTICS)
        # Raw: the callbacks get the serialized bytes (read by self._readers).
        self._command_subs = [
            self.create_subscription(JointState, MOTOR_TORQUE_COMMAND.name(w),
                                     lambda data, i=i: self._on_command(i, data),
                                     qos_profile(MOTOR_TORQUE_COMMAND.qos), raw=True)
            for i, w in enumerate(self.wheels)]
        self._readers = [JointStateReader(cdr.command_codec(w), 'effort') for w in self.wheels]
        # Which commands are applied: the gate (ROS-free, rgiwm_sim.lockstep).
        self.gate = CommandGate(self.wheels, self.period_ns,
                                lockstep=settings.mode == 'lockstep')
        # CPU time of this thread per step (rgiwm_common.computetime): the plant's step and
        # the publication of the step's samples (the commands' reading is not in it).
        self.compute = ComputeTimer()
        # The per-step messages as fixed-layout codecs (built once): the encoders'
        # names and the frame ids are the constants of the layout. The layouts follow the .msg
        # files through the rclpy classes' fields.
        self._encoder_codecs = [cdr.encoder_codec(w) for w in self.wheels]
        self._clock_codec = cdr.checked_order(
            cdr.clock(fields=Clock.get_fields_and_field_types()), (), 'rgiwm_sim.node')
        self._warm_up()
        self.get_logger().info(
            f'{settings.mode} simulation of {", ".join(self.wheels)}, T = '
            f'{plant_params.control_period_s * 1e3:g} ms, {plant_params.substeps} substeps, '
            f'duration {settings.duration_s:g} s')

    def _warm_up(self) -> None:
        """Before the controllers can see this node: every kernel of the per-step path once,
        on throw-away state (docs/architecture.md, "Warm-up before arming"): the plant's step
        and encoder readings (rgiwm_sim.plant.warm_up: numba, compiled here when the cache is
        cold), the codecs of every per-step message (the ground-truth array codec builds its
        layout per batch size on first use: a full batch through a throw-away batcher; nothing
        is published; rgiwm_sim.truth), a command read on both paths, the gate, a collision
        event's message and the diagnostics built and serialized, and the compute timer."""
        warm_up(self.plant.params)
        for i, codec in enumerate(self._encoder_codecs):
            codec.pack(0, 0.0, 0.0)
            data = self._readers[i].codec.pack(0, 0.0)
            JointStateReader(self._readers[i].codec, 'effort').read(data)
            deserialize_message(data, JointState)
        self.truth.warm_up()
        gate = CommandGate(self.wheels, self.period_ns, lockstep=True)
        gate.open_step(0)
        for i, w in enumerate(self.wheels):
            gate.on_command(i, 0, [motor_joint(w)], [0.0])
        gate.open_step(1)
        self._clock_codec.pack(0)
        timer = ComputeTimer()
        timer.start()
        timer.stop(0)
        serialize_message(self._diagnostics(0, 0.0, timer, CommandGate(
            self.wheels, self.period_ns, lockstep=True)))

    # -- inputs ------------------------------------------------------------------------------
    def _on_command(self, i: int, data: bytes) -> None:
        """One serialized command of wheel ``i`` (a raw take)."""
        sample = self._readers[i].read(data)
        if sample is None:
            if self.gate.on_unreadable(i):
                n = self.gate.unreadable[i]
                if not n & (n - 1):   # the 1st, 2nd, 4th, 8th ...
                    self.get_logger().error(
                        f'{self.wheels[i]}: unreadable motor-torque command ({len(data)} bytes '
                        f'that are no sensor_msgs/JointState; step {self.gate.step}), not '
                        f'applied ({n} so far)')
            return
        stamp, names, efforts = sample
        reason = self.gate.on_command(i, stamp, names, efforts)
        if reason is None or reason in ('stale', 'closed'):
            return
        n = self.gate.rejected[i][reason]
        if n & (n - 1):
            return   # logged for the 1st, 2nd, 4th, 8th ... of each wheel and reason
        what = (f'non-finite motor-torque command {list(efforts)!r}: zero torque applied'
                if reason == 'nonfinite' else f'motor-torque command rejected ({REASONS[reason]}'
                f'; step {self.gate.step}), not applied')
        self.get_logger().error(f'{self.wheels[i]}: {what}, stamp {stamp * 1e-9:.9f} s '
                                f'({n} so far)')

    # -- outputs -----------------------------------------------------------------------------
    def _publish_step(self, k: int) -> None:
        """Encoders of the current state (stamp k T), then ground truth of the same instant."""
        stamp_ns = k * self.period_ns
        thm_q, thl_q = self.plant.encoder_angles_rad()
        thm_q, thl_q = thm_q.tolist(), thl_q.tolist()   # Python floats, the same doubles
        for i, pub in enumerate(self._encoder_pubs):
            pub.publish(self._encoder_codecs[i].pack(stamp_ns, thm_q[i], thl_q[i]))
        self.truth.publish(k)
        if k % self.clock_every == 0:
            self._clock_pub.publish(self._clock_codec.pack(stamp_ns))

    def flush_batches(self) -> None:
        """The partial ground-truth batches (the end of a run, a stop): no sample is lost."""
        self.truth.flush()

    def publish_diagnostics(self, k: int, wall_s: float) -> None:
        """Counters on /sim/diagnostics."""
        self._diag_pub.publish(self._diagnostics(k, wall_s, self.compute, self.gate))

    def _diagnostics(self, k: int, wall_s: float, compute: ComputeTimer, gate: CommandGate
                     ) -> DiagnosticArray:
        arr = DiagnosticArray()
        arr.header.stamp = to_time_msg(k * self.period_ns)
        for i, w in enumerate(self.wheels):
            st = DiagnosticStatus()
            st.name = wheel_status_name(w)
            st.hardware_id = w
            reader = self._readers[i]
            rejected = gate.rejected_total(i)
            faults = rejected + gate.late[i] + gate.unreadable[i]
            st.level = DiagnosticStatus.WARN if faults else DiagnosticStatus.OK
            st.message = 'ok' if not faults else 'commands rejected, late or unreadable'
            st.values = [KeyValue(key=key, value=str(value)) for key, value in (
                ('steps', k), ('nonfinite_commands', gate.rejected[i]['nonfinite']),
                ('late_commands', gate.late[i]), ('stale_commands', gate.stale[i]),
                (REJECTED_TOTAL_KEY, rejected),
                *((rejected_key(r), n) for r, n in gate.rejected[i].items()),
                ('unreadable_commands', gate.unreadable[i]),
                ('commands_read_fast', reader.fast), ('commands_read_general', reader.general),
                ('gear_collisions', self.truth.collisions[i]), ('wall_time_s', f'{wall_s:.3f}'))]
            arr.status.append(st)
        arr.status.append(DiagnosticStatus(
            name=COMPUTE_STATUS, hardware_id='rgiwm_sim', message='per step',
            values=[KeyValue(key=key, value=value)
                    for key, value in (('steps', str(k)), *compute.window_values())]))
        return arr

    # -- loops -------------------------------------------------------------------------------
    def _n_steps(self) -> int:
        d = self.settings.duration_s
        return int(round(seconds_to_ns(d) / self.period_ns)) if d > 0 else sys.maxsize

    def _progress(self, k: int, t0: float) -> None:
        per = self.settings.progress_period_s
        if per > 0 and k % max(1, int(round(seconds_to_ns(per) / self.period_ns))) == 0 and k > 0:
            wall = time.monotonic() - t0
            t_sim = k * self.period_ns * 1e-9
            total = self.settings.duration_s
            print(f'[sim] t = {t_sim:6.2f} s' + (f' / {total:g} s' if total else '')
                  + f'  real-time factor {t_sim / wall:5.2f}x', file=sys.stderr, flush=True)

    def wait_for_graph(self, executor, stop) -> None:
        """Lockstep start: block until controllers (and recorders) are listening."""
        need_enc = 1 + self.settings.expected_recorders
        need_rec = self.settings.expected_recorders
        deadline = time.monotonic() + self.settings.startup_timeout_s
        while True:
            missing = [pub.topic_name for pub in self._encoder_pubs
                       if pub.get_subscription_count() < need_enc]
            # Matched on our side (not just discovered): the first command cannot be lost.
            missing += [sub.topic_name for sub in self._command_subs
                        if sub.get_publisher_count() < 1]
            if need_rec:
                missing += [pub.topic_name for pub in (*self.truth.truth_pubs,
                                                       self.truth.vehicle_pub)
                            if pub.get_subscription_count() < need_rec]
            if not missing or stop:
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f'startup: after {self.settings.startup_timeout_s:g} s still '
                                   f'waiting for {", ".join(missing)}')
            executor.spin_once(timeout_sec=0.05)
        # Let the writers' side of each match settle before the first sample.
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)

    def run_lockstep(self, executor, stop) -> None:
        """Lockstep loop (see the module doc); returns early when ``stop`` is set."""
        self.wait_for_graph(executor, stop)
        # The commands come through a wait set of their own (SubscriptionWaiter): the executor
        # would cost more than the rest of the step; it still runs every 100 steps.
        waiter = SubscriptionWaiter(self, self._command_subs)
        n_steps = self._n_steps()
        t0 = time.monotonic()
        k = 0
        gate = self.gate
        compute = self.compute
        compute.start()
        gate.open_step(0)
        self._publish_step(0)
        compute.stop(0)
        while k < n_steps and not stop:
            stamp_ns = k * self.period_ns
            # Step 0 may wait for a controller's first answer longer (its process is warming up).
            timeout_s = (self.settings.lockstep_timeout_s if k else
                         max(self.settings.lockstep_timeout_s, self.settings.startup_timeout_s))
            deadline = time.monotonic() + timeout_s
            while True:
                waiting = gate.waiting()
                if not waiting or stop:
                    break
                if time.monotonic() > deadline:
                    names = ', '.join(self.wheels[i] for i in waiting)
                    raise RuntimeError(
                        f'lockstep: no motor-torque command from {names} for step {k} '
                        f'(t = {stamp_ns * 1e-9:.3f} s) within {timeout_s:g} s')
                waiter.wait_and_take(0.01)
            if stop:
                break
            compute.start()
            self.plant.step(np.array(gate.torque_nm))
            k += 1
            gate.open_step(k)   # before the samples go out: their answers may come at once
            self._publish_step(k)
            compute.stop(k * self.period_ns)
            self._progress(k, t0)
            if k % 100 == 0:
                executor.spin_once(timeout_sec=0.0)
            if k % 1000 == 0:
                self.publish_diagnostics(k, time.monotonic() - t0)
        gate.close()   # the counts are final: what the last diagnostics say
        self.publish_diagnostics(k, time.monotonic() - t0)
        wall = time.monotonic() - t0
        self.get_logger().info(
            f'done: {k} steps, {k * self.period_ns * 1e-9:g} s simulated in {wall:.2f} s wall '
            f'(real-time factor {k * self.period_ns * 1e-9 / wall:.2f}x); collisions '
            + ', '.join(f'{w} {c}' for w, c in zip(self.wheels, self.truth.collisions))
            + '; ' + self._read_counts())

    def run_realtime(self, executor, stop) -> None:
        """Wall-clock loop at the control period (see the module doc).

        The schedule is :class:`rgiwm_sim.schedule.TickSchedule` (ROS-free): deadlines from
        the previous deadline (no drift), a sleep then a busy-wait of 0.3 ms before each (0.1
        ms at a real-time priority, checked every second), the tick lateness and period jitter
        statistics. At the deadline the loop takes every command waiting on the command
        subscriptions directly (a take costs ~10 us, an executor round ~150 us of Python),
        applies the newest one stamped with the previous step or holds the last one and counts
        a late command, steps the plant and publishes the encoders first. The executor still
        runs every 100 ticks for everything else (services). Before t0 (the kernels were
        loaded at start-up, ``_warm_up``) the garbage collector's old objects are frozen and
        step 0 is published (the first publish takes tens of ms), so none of these stalls the first
        ticks (the no-drift deadlines would replay a stall back to back). Timing: the tick
        lateness (wake-up after the deadline) and the period jitter |dt - T| between ticks
        [us], p50/p99/max over each second on /sim/diagnostics (status ``rgiwm_sim/loop``) and
        over the run (the last 10 minutes at most) in the log.
        """
        n_steps = self._n_steps()
        take_commands = SubscriptionWaiter(self, self._command_subs).take_all

        def publish_loop_stats(k: int) -> None:
            """Timing of the last window of ticks on /sim/diagnostics (status rgiwm_sim/loop),
            published before the per-wheel counters."""
            stats = sched.window_stats(k)
            st = DiagnosticStatus(name='rgiwm_sim/loop', hardware_id='rgiwm_sim')
            st.level = DiagnosticStatus.OK if stats.on_time else DiagnosticStatus.WARN
            st.message = stats.message
            st.values = [KeyValue(key=key, value=value) for key, value in stats.values]
            arr = DiagnosticArray(status=[st])
            arr.header.stamp = to_time_msg(k * self.period_ns)
            self._diag_pub.publish(arr)

        gc.collect()
        gc.freeze()
        clock = time.monotonic
        executor.spin_once(timeout_sec=0.0)
        gate = self.gate
        compute = self.compute
        gate.open_step(0)
        self._publish_step(0)   # the first publish is slow (tens of ms): before t0
        sched = TickSchedule(self.period_ns * 1e-9, n_steps, clock(),
                             busy_wait_s_for_policy(os.sched_getscheduler(0)))
        t0 = sched.t0_s
        k = 0
        try:
            while k < n_steps and not stop:
                sched.advance()
                if sched.service_due(k, clock()):
                    executor.spin_once(timeout_sec=0.0)
                sched.record(k, sched.wait(clock, time.sleep))
                take_commands()
                gate.count_late()   # a wheel without its answer of step k: last command held
                compute.start()
                self.plant.step(np.array(gate.torque_nm))
                k += 1
                gate.open_step(k)
                self._publish_step(k)
                compute.stop(k * self.period_ns)
                self._progress(k, t0)
                if sched.window_due(k):
                    publish_loop_stats(k)
                    self.publish_diagnostics(k, clock() - t0)
                    # priorities may change while running
                    sched.busy_wait_s = busy_wait_s_for_policy(os.sched_getscheduler(0))
        finally:
            gc.unfreeze()
        if not sched.window_due(k):
            publish_loop_stats(k)
        gate.close()
        self.publish_diagnostics(k, clock() - t0)
        if k:
            r = sched.run_summary(k)
            self.get_logger().info(
                f'done: {k} steps; tick lateness p50 {r["tick_lateness_p50_us"]:.0f} us, p99 '
                f'{r["tick_lateness_p99_us"]:.0f} us, max {r["tick_lateness_max_us"]:.0f} us; '
                'late commands '
                + ', '.join(f'{w} {c}' for w, c in zip(self.wheels, self.gate.late))
                + f'; period jitter |dt - T| p50 {r["period_jitter_p50_us"]:.0f} us, p99 '
                f'{r["period_jitter_p99_us"]:.0f} us, max {r["period_jitter_max_us"]:.0f} us; '
                + self._read_counts())

    def _read_counts(self) -> str:
        """How the commands were read (the end of the 'done' log line)."""
        return 'commands read fast/general/unreadable ' + ', '.join(
            f'{w} {r.fast}/{r.general}/{u}'
            for w, r, u in zip(self.wheels, self._readers, self.gate.unreadable))


def _drive(node: SimNode, executor, stop) -> int:
    try:
        try:
            if node.settings.mode == 'lockstep':
                node.run_lockstep(executor, stop)
            else:
                node.run_realtime(executor, stop)
        finally:
            node.flush_batches()   # every sample published so far reaches the recorder
    except RuntimeError as err:
        print(f'error: {err}', file=sys.stderr)
        return 3
    summary = node.gate.summary()
    if summary:
        # The run completed: let every subscriber (the recorder) have all of it first.
        drain_publishers(node)
        print(summary, file=sys.stderr, flush=True)
        return REJECTED_EXIT_CODE
    return 0


def main() -> int:
    """Entry point of sim_node."""
    return run_node(SimNode, main=_drive)

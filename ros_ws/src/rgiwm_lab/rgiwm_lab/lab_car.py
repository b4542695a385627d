"""The lab's car: the fake car (rgiwm_lab.fake_car) with its plant's ground truth on ROS.

A hardware-in-the-loop rig has two sides: the car side on the bus (inverters, plant, encoder
frames: exactly ``fake_car.FakeCar``, nothing of it on ROS) and the rig's own instrumentation,
which knows the plant's true state. This process is both, so that a lab run is recorded and
reported like a simulator run: besides the CAN frames it publishes, as node ``/fake_car``,

- ``/<wheel>/ground_truth`` (rgiwm_interfaces/WheelGroundTruthArray: ``recorder_batch_steps``
  of the parameter file, 1..100, default 10, consecutive samples per message; the partial batch
  at the end of the run or on SIGINT), ``/vehicle/velocity`` (one per sample) and
  ``/gear_collisions`` exactly as rgiwm_sim does, stamped with the sample's virtual time
  ``k * T`` (the same stamps as the bridge's encoder messages: docs/can.md, "Time");
- ``/fake_car/diagnostics`` (diagnostic_msgs/DiagnosticArray): steps, frames, the inverters'
  states, faults and counters, and the loop timing (1 Hz wall and once at the end).

It never subscribes to a controller topic: the torque reaches the plant only through CAN.
Start-up (like the lockstep simulator): it waits until every wheel's encoder topic has its
subscribers (controller + ``--expected-recorders``, i.e. the controllers are armed) and the
recorders listen to its ground truth, then opens the run with sample 0.

    lab_car --params-file fake_car.yaml --plant plant.yaml --mode lockstep --duration-s 10

``--mode lockstep`` (fake_car.run_lockstep: virtual time, deterministic) or ``realtime``
(fake_car.run_realtime: the absolute 1 kHz schedule). Exit codes: 0 done, 2 bad input (one
line), 3 the lockstep loop broke (no answer within ``lockstep_timeout_s``) or start-up timed
out. Prints the statistics as one JSON line on stdout at the end.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import gc
import json
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any
from collections.abc import Sequence

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from rclpy.serialization import serialize_message

from rgiwm_can_bridge.codec import FrameCodec
from rgiwm_can_bridge.codec import warm_up as warm_up_codec
from rgiwm_lab.fake_car import (FakeCar, LockstepError, SimPlantAdapter, run_lockstep,
                                       run_realtime)
from rgiwm_can_bridge.node import profiled
from rgiwm_can_bridge.params import FakeCarParams, bus_kwargs, load_fake_car_params
from rgiwm_common import ParameterError
from rgiwm_common.batch import SampleBatcher
from rgiwm_common.cdr import (GROUND_TRUTH_VALUES, TWIST_VALUES, checked_order, twist_stamped,
                              wheel_ground_truth_array)
from rgiwm_common.contract import (ENCODERS, FAKE_CAR_DIAGNOSTICS, GEAR_COLLISIONS, GROUND_TRUTH,
                                   VEHICLE_VELOCITY, encoder_subscribers_expected)
from rgiwm_common.contract_ros import qos_profile, to_time_msg
from rgiwm_common.metrics import CollisionDetector
from rgiwm_common.noderun import run_node
from rgiwm_interfaces.msg import GearCollision, WheelGroundTruth, WheelGroundTruthArray
from rgiwm_common.plant_params import load_plant_params
from rgiwm_sim.plant import Plant, warm_up

__all__ = ['main', 'FAKE_CAR_NODE']

FAKE_CAR_NODE = '/fake_car'
EXIT_LOOP_BROKEN = 3
_DIAG_PERIOD_NS = 1_000_000_000
def truth_codecs(wheels: Sequence[str]) -> tuple[list, Any]:
    """The fixed-layout codecs (rgiwm_common.cdr) of each wheel's ground-truth batches (frame
    id: the wheel) and of the vehicle velocity (frame id ``base_link``), built from the rclpy
    classes' fields; raises CdrLayoutError when their values are not the ones this module
    packs."""
    truth = [wheel_ground_truth_array(w, WheelGroundTruth.get_fields_and_field_types(),
                                      WheelGroundTruthArray.get_fields_and_field_types())
             for w in wheels]
    velocity = twist_stamped('base_link', TwistStamped.get_fields_and_field_types())
    for codec in truth:
        checked_order(codec, GROUND_TRUTH_VALUES, 'rgiwm_lab.lab_car')
    return truth, checked_order(velocity, TWIST_VALUES, 'rgiwm_lab.lab_car')


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog='lab_car', description=__doc__.split('\n')[0])
    ap.add_argument('--params-file', type=Path, required=True, help='fake car parameters')
    ap.add_argument('--plant', type=Path, required=True, help="the simulator's plant file")
    ap.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep')
    ap.add_argument('--duration-s', type=float, required=True)
    ap.add_argument('--expected-recorders', type=int, default=1)
    ap.add_argument('--startup-timeout-s', type=float, default=60.0)
    args, _ros = ap.parse_known_args(argv)
    return args


class _Truth:
    """Publishes the plant's ground truth of each sample (the rig's instrumentation)."""

    def __init__(self, node: Any, plant: Any, wheels: Sequence[str], period_ns: int,
                 batch_steps: int) -> None:
        self._GearCollision, self._WheelGroundTruth = GearCollision, WheelGroundTruth
        self.plant = plant
        self.wheels = list(wheels)
        self.period_ns = period_ns
        names = list(plant.params.wheel_names)
        self._index = [names.index(w) for w in self.wheels]
        self.truth_pubs = [node.create_publisher(WheelGroundTruthArray, GROUND_TRUTH.name(w),
                                                 qos_profile(GROUND_TRUTH.qos))
                           for w in self.wheels]
        self.vehicle_pub = node.create_publisher(TwistStamped, VEHICLE_VELOCITY.name(),
                                                 qos_profile(VEHICLE_VELOCITY.qos))
        self.collision_pub = node.create_publisher(GearCollision, GEAR_COLLISIONS.name(),
                                                   qos_profile(GEAR_COLLISIONS.qos))
        wp = [plant.params.wheel(w) for w in self.wheels]
        self._backlash = [p.backlash_width_rad for p in wp]
        self.detectors = [CollisionDetector(b) for b in self._backlash]
        self.collisions = [0] * len(self.wheels)
        # published as their serialized bytes (docs/can.md, "Message path"): the same
        # messages as the objects rclpy would serialize, without building them
        truth, self._velocity_codec = truth_codecs(self.wheels)
        # batch_steps samples per ground-truth message (issue 13; read by the recorder only)
        self._batchers = [SampleBatcher(c, batch_steps, p.publish)
                          for c, p in zip(truth, self.truth_pubs)]
        self._half_backlash = [0.5 * b for b in self._backlash]
        self._backlash_f = [float(b) for b in self._backlash]

    def warm_up(self) -> None:
        """The per-sample path once on throw-away state: the plant's accessors of a
        snapshot, a full batch (and a single sample) packed by each ground-truth codec through
        a throw-away batcher (the array codec builds its layout per batch size on first use),
        the velocity codec, a collision event's message serialized; nothing is published."""
        snap = self.snapshot(0)
        gap = self._WheelGroundTruth.CONTACT_GAP
        for batcher in self._batchers:
            for n in {1, batcher.steps}:
                scratch = SampleBatcher(batcher.codec, n, lambda data: None)
                for k in range(n):
                    scratch.append(k, *(0.0,) * 12, gap)
        self._velocity_codec.pack(0, float(snap[-1]), 0.0, 0.0, 0.0, 0.0, 0.0)
        detector = CollisionDetector(self._backlash[0])
        for k, dth in enumerate((0.0, self._backlash[0])):
            if detector.update(k * self.period_ns, dth, 1.0) is not None:
                event = self._GearCollision()
                event.header.stamp = to_time_msg(0)
                serialize_message(event)

    def snapshot(self, k: int) -> tuple:
        """The plant's present state (sample ``k``), copied: cheap, on the loop's path."""
        p = self.plant
        return (k, p.motor_angle_rad().copy(), p.load_angle_rad().copy(),
                p.motor_velocity_radps().copy(), p.load_velocity_radps().copy(),
                p.torsion_angle_rad().copy(), p.torsional_velocity_radps().copy(),
                p.joint_torque_nm().copy(), p.motor_torque_nm().copy(), p.slip().copy(),
                p.friction_coefficient().copy(), p.driving_force_n().copy(),
                float(p.vehicle_speed_mps()))

    def flush(self) -> None:
        """The partial ground-truth batches (the end of the run, a stop): no sample lost."""
        for batcher in self._batchers:
            batcher.flush()

    def publish(self, k: int) -> None:
        """Ground truth of sample ``k`` (the plant's present state), stamped ``k * T``."""
        self.publish_snapshot(self.snapshot(k))

    def publish_snapshot(self, snap: tuple) -> None:
        """Publish one :meth:`snapshot` (any thread; snapshots in sample order)."""
        k, thm, thl, wm, wl, dth, dw, ts, tm, slip, mu, fd, speed = snap
        stamp_ns = k * self.period_ns
        WGT = self._WheelGroundTruth
        for j, i in enumerate(self._index):
            half = self._half_backlash[j]
            theta_s, dtheta_s = float(dth[i]), float(dw[i])
            contact = (WGT.CONTACT_POSITIVE if theta_s > half else
                       WGT.CONTACT_NEGATIVE if theta_s < -half else WGT.CONTACT_GAP)
            # GROUND_TRUTH_VALUES' order
            self._batchers[j].append(
                stamp_ns, float(thm[i]), float(thl[i]), float(wm[i]), float(wl[i]), theta_s,
                dtheta_s, float(ts[i]), float(tm[i]), float(slip[i]), float(mu[i]),
                float(fd[i]), self._backlash_f[j], contact)
            hit = self.detectors[j].update(stamp_ns, theta_s, dtheta_s)
            if hit is not None:
                self.collisions[j] += 1
                event = self._GearCollision()
                event.header.stamp = to_time_msg(stamp_ns)
                event.header.frame_id = self.wheels[j]
                event.wheel = self.wheels[j]
                event.index = hit.index
                event.flank = hit.flank
                event.torsional_velocity_radps = hit.torsional_velocity_radps
                self.collision_pub.publish(event)
        self.vehicle_pub.publish(self._velocity_codec.pack(stamp_ns, speed, 0.0, 0.0, 0.0, 0.0,
                                                           0.0))


class _TruthThread:
    """Real time: the ground truth is published by a thread of its own, off the loop's path
    (an rclpy publish costs more than the rest of a step on a loaded machine: measured ~0.2 ms
    each, 3 per step); the loop only queues snapshots. ``close()`` publishes what is left."""

    def __init__(self, truth: _Truth) -> None:
        self.truth = truth
        self._queue: collections.deque = collections.deque()
        self._cv = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=lambda: profiled('fake_car_truth', self._run),
                                        name='ground_truth', daemon=True)
        self._thread.start()

    def publish(self, k: int) -> None:
        snap = self.truth.snapshot(k)
        with self._cv:
            self._queue.append(snap)
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._closed:
                    self._cv.wait(0.1)
                if not self._queue and self._closed:
                    return
                snap = self._queue.popleft()
            self.truth.publish_snapshot(snap)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join()


class _LabCar(FakeCar):
    """The fake car whose every sample also goes out as ground truth (and diagnostics)."""

    truth: _Truth
    diagnostics: Any

    def send_encoders(self) -> None:
        super().send_encoders()
        self.truth.publish(self.step_count)      # after the frames: they go out first
        self.diagnostics.maybe_publish(self)


class _Diagnostics:
    def __init__(self, node: Any, mode: str) -> None:
        self.pub = node.create_publisher(DiagnosticArray, FAKE_CAR_DIAGNOSTICS.name(),
                                         qos_profile(FAKE_CAR_DIAGNOSTICS.qos))
        self.mode = mode
        self._next_ns = time.monotonic_ns() + _DIAG_PERIOD_NS

    def maybe_publish(self, car: FakeCar) -> None:
        now = time.monotonic_ns()
        if now >= self._next_ns:
            self._next_ns = now + _DIAG_PERIOD_NS
            self.publish(car.stats(), car)

    def publish(self, stats: dict, car: FakeCar) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = to_time_msg(car.step_count * int(round(car.params.period_s * 1e9)))
        st = DiagnosticStatus(name='fake_car: loop', hardware_id=f'{car.params.bus.interface}:'
                              f'{car.params.bus.channel}')
        values = {'mode': self.mode, 'steps': stats['steps'],
                  'plant_time_s': f'{stats["plant_time_s"]:.6f}',
                  'tx_frames': stats['tx_frames'], 'tx_errors': stats['tx_errors'],
                  **{f'rx_{k}': v for k, v in stats['rx'].items()}}
        for k, v in (stats.get('timing') or {}).items():
            values[f'timing_{k}'] = f'{v:.3f}' if isinstance(v, float) else v
        misses = (stats.get('timing') or {}).get('misses') or 0
        st.level = DiagnosticStatus.WARN if misses else DiagnosticStatus.OK
        st.message = f'{self.mode}' + (f', {misses} deadlines missed' if misses else '')
        st.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(values.items())] + \
            [KeyValue(key=k, value=v) for k, v in car.compute.window_values()]
        arr.status.append(st)
        for wheel, inv in stats['inverters'].items():
            s = DiagnosticStatus(name=f'fake_car: {wheel} inverter', hardware_id=wheel)
            s.level = DiagnosticStatus.ERROR if inv['state'] == 'FAULT' else DiagnosticStatus.OK
            s.message = f'{inv["state"]} {inv["fault"]}'
            s.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(inv.items())]
            arr.status.append(s)
        self.pub.publish(arr)


def _wait_for_graph(node: Any, executor: Any, stop: Any, wheels: Sequence[str],
                    truth: _Truth, recorders: int, timeout_s: float) -> None:
    """Until the controllers are armed (encoder subscribers) and the recorders listen."""
    need = encoder_subscribers_expected(recorders)
    deadline = time.monotonic() + timeout_s
    while not stop:
        missing = [ENCODERS.name(w) for w in wheels
                   if node.count_subscribers(ENCODERS.name(w)) < need]
        missing += [p.topic_name for p in truth.truth_pubs + [truth.vehicle_pub]
                    if p.get_subscription_count() < recorders]
        if not missing:
            break
        if time.monotonic() > deadline:
            raise LockstepError(f'start-up: after {timeout_s:g} s still waiting for '
                                f'{", ".join(missing)}')
        executor.spin_once(timeout_sec=0.05)
    end = time.monotonic() + 0.5            # let every match settle before sample 0
    while time.monotonic() < end and not stop:
        executor.spin_once(timeout_sec=0.05)


def _build(args: argparse.Namespace) -> tuple[FakeCarParams, Any]:
    if not (math.isfinite(args.duration_s) and args.duration_s > 0):
        raise ParameterError(f'--duration-s: must be > 0 s, got {args.duration_s!r}')
    if not 0 <= args.expected_recorders <= 10:
        raise ParameterError(f'--expected-recorders: must be 0..10, got '
                             f'{args.expected_recorders}')
    params = load_fake_car_params(args.params_file)
    plant_params = load_plant_params(args.plant)
    if not math.isclose(plant_params.control_period_s, params.period_s, rel_tol=1e-9):
        raise ParameterError(f'{args.plant}: plant.control_period_s = '
                             f'{plant_params.control_period_s:g} s differs from '
                             f'{args.params_file}: period_s = {params.period_s:g} s')
    missing = [w for w in params.wheels if w not in plant_params.wheel_names]
    if missing:
        raise ParameterError(f'{args.params_file}: wheels: {", ".join(missing)} not in '
                             f'{args.plant}: plant.wheel_names')
    params = dataclasses.replace(params, duration_s=args.duration_s)
    warm_up(plant_params)     # the plant's kernels, on a throw-away plant, before the loop
    return params, Plant(plant_params)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point ``lab_car``."""
    args = _parse(sys.argv[1:] if argv is None else argv)
    holder: dict[str, Any] = {}

    class LabCarNode(Node):
        def __init__(self) -> None:
            super().__init__(FAKE_CAR_NODE.lstrip('/'))
            params, plant = _build(args)
            holder['params'], holder['plant'] = params, plant
            self.truth = _Truth(self, plant, params.wheels,
                                int(round(params.period_s * 1e9)), params.recorder_batch_steps)
            self.diag = _Diagnostics(self, args.mode)
            # before the controllers can arm (docs/architecture.md, "Warm-up before arming")
            holder['codec'] = codec = FrameCodec(params.dbc_file or None, params.wheels)
            warm_up_codec(codec, params.wheels)
            self.truth.warm_up()

    def drive(node: LabCarNode, executor: Any, stop: Any) -> int:
        params, plant = holder['params'], holder['plant']
        try:
            _wait_for_graph(node, executor, stop, params.wheels, node.truth,
                            args.expected_recorders, args.startup_timeout_s)
            if stop:
                return 0
            codec = holder['codec']
            with can.Bus(**bus_kwargs(params.bus)) as bus:
                car = _LabCar(params, bus, SimPlantAdapter(plant, plant.params.wheel_names,
                                                           params.wheels), codec,
                              now_ns=0 if args.mode == 'lockstep' else None)
                truth_thread = _TruthThread(node.truth) if args.mode == 'realtime' else None
                car.truth = truth_thread or node.truth
                car.diagnostics = node.diag
                print(f'fake_car: {args.mode}, {params.bus.interface}:{params.bus.channel}, '
                      f'{len(params.wheels)} wheels, period {params.period_s * 1e3:g} ms, '
                      f'{params.duration_s:g} s', file=sys.stderr, flush=True)
                run = run_lockstep if args.mode == 'lockstep' else run_realtime
                # start-up done: the collector's full passes no longer walk what exists now
                gc.collect()
                gc.freeze()
                try:
                    stats = run(car, stop.event)
                finally:
                    if truth_thread is not None:
                        truth_thread.close()
                    node.truth.flush()   # after the thread: every sample, in order
        except LockstepError as err:
            print(f'fake_car: {err}', file=sys.stderr, flush=True)
            return EXIT_LOOP_BROKEN
        stats['collisions'] = dict(zip(params.wheels, node.truth.collisions))
        node.diag.publish(stats, car)
        print(json.dumps(stats), flush=True)
        t = stats['timing']
        print(f'fake_car: done, {stats["steps"]} steps'
              + (f', {t.get("misses")} deadlines missed' if t.get('mode') == 'realtime' else '')
              + ', collisions ' + ', '.join(f'{w} {c}' for w, c in stats['collisions'].items()),
              file=sys.stderr, flush=True)
        return 0

    return profiled('fake_car', lambda: run_node(LabCarNode, main=drive))


if __name__ == '__main__':
    sys.exit(main())

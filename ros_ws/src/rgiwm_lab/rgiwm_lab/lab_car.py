"""The lab's car: the fake car (rgiwm_lab.fake_car) with its plant's ground truth on ROS.

A hardware-in-the-loop rig has two sides: the car side on the bus (inverters, plant, encoder
frames: exactly ``fake_car.FakeCar``, nothing of it on ROS) and the rig's own instrumentation,
which knows the plant's true state. This process is both, so that a lab run is recorded and
reported like a simulator run: besides the CAN frames it publishes, as node ``/fake_car``,

- ``/<wheel>/ground_truth`` (rgiwm_interfaces/WheelGroundTruthArray: ``recorder_batch_steps``
  of the parameter file, 1..100, default 10, consecutive samples per message; the partial batch
  at the end of the run or on SIGINT), ``/vehicle/velocity`` (one per sample) and
  ``/gear_collisions`` through the simulator's own publisher (rgiwm_sim.truth), stamped with
  the sample's virtual time ``k * T`` (the same stamps as the bridge's encoder messages:
  docs/can.md, "Time");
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
from rclpy.node import Node

from rgiwm_can_bridge.codec import FrameCodec
from rgiwm_can_bridge.codec import warm_up as warm_up_codec
from rgiwm_can_bridge.node import profiled
from rgiwm_can_bridge.params import FakeCarParams, bus_kwargs, load_fake_car_params
from rgiwm_common import ParameterError
from rgiwm_common.contract import ENCODERS, FAKE_CAR_DIAGNOSTICS, encoder_subscribers_expected
from rgiwm_common.contract_ros import qos_profile, to_time_msg
from rgiwm_common.noderun import run_node
from rgiwm_common.plant_params import load_plant_params
from rgiwm_lab.fake_car import (FakeCar, LockstepError, SimPlantAdapter, run_lockstep,
                                run_realtime)
from rgiwm_sim.plant import Plant, warm_up
from rgiwm_sim.truth import GroundTruthPublisher

__all__ = ['main', 'FAKE_CAR_NODE']

FAKE_CAR_NODE = '/fake_car'
EXIT_LOOP_BROKEN = 3
_DIAG_PERIOD_NS = 1_000_000_000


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


class _TruthThread:
    """Real time: the ground truth is published by a thread of its own, off the loop's path
    (an rclpy publish costs more than the rest of a step on a loaded machine: measured ~0.2 ms
    each, 3 per step); the loop only queues snapshots. ``close()`` publishes what is left."""

    def __init__(self, truth: GroundTruthPublisher) -> None:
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

    truth: GroundTruthPublisher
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
                    truth: GroundTruthPublisher, recorders: int, timeout_s: float) -> None:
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
            self.truth = GroundTruthPublisher(self, plant, params.wheels,
                                              int(round(params.period_s * 1e9)),
                                              params.recorder_batch_steps, 'rgiwm_lab.lab_car')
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

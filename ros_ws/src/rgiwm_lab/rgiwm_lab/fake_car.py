"""The car side over CAN, for tests and the lab: inverters, the plant, the encoders.

Not a ROS node (no rclpy): a real-time loop at ``period_s`` (1 kHz) that, every period,

1. takes the torque frames received since the last period (each validated by the codec: format,
   DLC, CRC, alive counter) and updates each wheel's ``Inverter``: its own watchdog (no valid
   command for ``inverter_timeout_s`` -> zero torque, FAULT COMMAND_TIMEOUT), its torque limit
   (FAULT TORQUE_LIMIT), Enable = 0 -> zero torque (and the reset of a latched fault);
2. steps the plant one control period with the inverters' torques (zero-order hold: a command
   answering sample k is applied over [k, k+1], as in the simulator's lockstep);
3. sends the encoder frames of the new sample, one CAN FD frame per wheel with both its
   encoders (then, every ``status_every_n`` periods, the inverter status frames).

The schedule is absolute: each deadline is the previous deadline plus the period (never "now
plus the period", which drifts); a period that ends after its deadline is a miss; a lag of more
than ``max_lag_periods_n`` periods resynchronises the schedule (counted) instead of bursting.

The plant is Table III by default; ``plant_file`` (a plant parameter file of rgiwm_sim's layout,
such as config/plant_car.yaml) makes the lab car simulate the same car as the simulator, car
effects included (the encoder frames carry the noisy readings, the inverter's dead time and lag
act inside the plant).

Lockstep (``run_lockstep``, the lab's default through ``lab_car``): no clock, virtual time
``k * T``; sample ``k + 1`` is sent only after both wheels' torque frames answering sample ``k``
arrived, the inverters' watchdogs run on virtual time (docs/can.md, "Time").

Run: ``python -m rgiwm_lab.fake_car --params-file config/fake_car.yaml [--duration-s 10]``
(entry point ``fake_car``); SIGINT ends it and it prints one JSON line of statistics on stdout.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import importlib
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Protocol
from collections.abc import Callable, Sequence

import can
import numpy as np

from rgiwm_can_bridge.codec import (AliveCounters, EncoderFrame, FrameCodec, FrameKind,
                                    FrameReceiver, InverterFault, InverterState,
                                    InverterStatusFrame, TorqueCommandFrame,
                                    angle_to_counts, split_counts)
from rgiwm_can_bridge.fastrecv import FrameSource
from rgiwm_can_bridge.params import FakeCarParams, bus_kwargs, load_fake_car_params
from rgiwm_common.computetime import ComputeTimer
from rgiwm_common.plant_params import PlantParams, load_plant_params
from rgiwm_lab.faults import FAULT_MODES, TxFaultInjector, install_signal
from rgiwm_sim.plant import Plant   # the plant core of rgiwm_sim

__all__ = ['PlantLike', 'SimPlantAdapter', 'table3_plant', 'file_plant', 'make_plant',
           'load_plant_factory', 'Inverter', 'FakeCar', 'run_realtime', 'run_lockstep',
           'LockstepError', 'main']


class PlantLike(Protocol):
    """What the fake car needs of a plant (rgiwm_sim.plant.Plant through SimPlantAdapter)."""

    @property
    def time_s(self) -> float: ...

    def step(self, motor_torque_nm: np.ndarray) -> None:
        """Advance one control period with these motor torques [N m], one per wheel."""

    def encoder_angles_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """(theta_m, theta_l) per wheel as the encoders read them [rad]."""


class SimPlantAdapter:
    """The one seam to ``rgiwm_sim.plant``: wheel order and period checked once, here."""

    def __init__(self, plant: Any, plant_wheels: Sequence[str], wheels: Sequence[str]) -> None:
        self._plant = plant
        self._index = [list(plant_wheels).index(w) for w in wheels]
        self._n = len(plant_wheels)

    @property
    def time_s(self) -> float:
        return float(self._plant.time_s)

    def step(self, motor_torque_nm: np.ndarray) -> None:
        torque = np.zeros(self._n)
        torque[self._index] = motor_torque_nm
        self._plant.step(torque)

    def encoder_angles_rad(self) -> tuple[np.ndarray, np.ndarray]:
        theta_m, theta_l = self._plant.encoder_angles_rad()
        return np.asarray(theta_m)[self._index], np.asarray(theta_l)[self._index]


def table3_plant(period_s: float, wheels: Sequence[str]) -> PlantLike:
    """The simulator's plant with the paper's Table III, stepped at ``period_s``.

    Steps it once and resets it, so that a just-in-time compilation happens before the
    real-time loop starts.
    """
    params = PlantParams.table3()
    if not math.isclose(params.control_period_s, period_s, rel_tol=1e-12):
        params = dataclasses.replace(params, control_period_s=period_s)
    plant = Plant(params)
    plant.step(np.zeros(len(params.wheels)))
    plant.reset()
    return SimPlantAdapter(plant, params.wheel_names, wheels)


def file_plant(period_s: float, wheels: Sequence[str], plant_file: str | Path) -> PlantLike:
    """The simulator's plant with the parameters of ``plant_file`` (the one plant reader,
    rgiwm_common.plant_params; car effects included), stepped at ``period_s``.

    Raises ValueError when the file's control period is not ``period_s`` or it lacks a wheel.
    """
    params = load_plant_params(plant_file)
    if not math.isclose(params.control_period_s, period_s, rel_tol=1e-12):
        raise ValueError(f'plant_file {plant_file}: control_period_s {params.control_period_s:g} '
                         f's differs from period_s {period_s:g} s')
    missing = [w for w in wheels if w not in params.wheel_names]
    if missing:
        raise ValueError(f'plant_file {plant_file}: no wheel {missing[0]!r} '
                         f'(wheel_names: {list(params.wheel_names)})')
    plant = Plant(params)
    plant.step(np.zeros(len(params.wheels)))
    plant.reset()
    return SimPlantAdapter(plant, params.wheel_names, wheels)


def make_plant(params: FakeCarParams) -> PlantLike:
    """The plant of ``params``: ``plant_file`` if set (only with the default plant_factory),
    otherwise ``plant_factory(period_s, wheels)``. Raises ValueError naming the field."""
    if params.plant_file:
        default = FakeCarParams.__dataclass_fields__['plant_factory'].default
        if params.plant_factory != default:
            raise ValueError(f'plant_file: set either plant_file or plant_factory, not both '
                             f'(plant_factory {params.plant_factory!r})')
        return file_plant(params.period_s, params.wheels, params.plant_file)
    return load_plant_factory(params.plant_factory)(params.period_s, params.wheels)


def load_plant_factory(spec: str) -> Callable[[float, Sequence[str]], PlantLike]:
    """Import ``"module:callable"``; raises ValueError naming the spec when it fails."""
    module_name, _, attr = spec.partition(':')
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as err:
        raise ValueError(f'plant_factory {spec!r}: {err}') from err
    if not callable(factory):
        raise ValueError(f'plant_factory {spec!r} is not callable')
    return factory


class Inverter:
    """One wheel's inverter as the bridge sees it over CAN (times in ns, one monotonic clock).

    A latched fault (timeout, torque limit) holds zero torque until a valid frame with
    Enable = 0 arrives, the usual reset-by-disable of a drive.
    """

    def __init__(self, wheel: str, timeout_s: float, max_abs_torque_nm: float,
                 now_ns: int) -> None:
        self.wheel = wheel
        self._timeout_ns = int(round(timeout_s * 1e9))
        self._max_nm = max_abs_torque_nm
        self._last_valid_ns = now_ns
        self._corrupt_since_valid = False
        self.state = InverterState.STANDBY
        self.fault = InverterFault.NONE
        self.torque_nm = 0.0
        self.counts: collections.Counter[str] = collections.Counter()

    def command(self, frame: TorqueCommandFrame, now_ns: int) -> None:
        """A valid torque frame."""
        self.counts['commands'] += 1
        self._last_valid_ns = now_ns
        self._corrupt_since_valid = False
        if not frame.enable:
            self.state, self.fault, self.torque_nm = (InverterState.STANDBY, InverterFault.NONE,
                                                      0.0)
            self.counts['disabled'] += 1
            return
        if self.state is InverterState.FAULT:
            return
        if abs(frame.torque_nm) > self._max_nm:
            self._trip(InverterFault.TORQUE_LIMIT)
            return
        self.state, self.torque_nm = InverterState.RUNNING, frame.torque_nm

    def corrupt(self) -> None:
        """A torque frame of this wheel was dropped by the codec (CRC, DLC, counter)."""
        self.counts['corrupt'] += 1
        self._corrupt_since_valid = True

    def tick(self, now_ns: int) -> float:
        """Apply the watchdog; return the torque to apply over the next period [N m]."""
        if now_ns - self._last_valid_ns > self._timeout_ns and \
                self.state is not InverterState.FAULT:
            self._trip(InverterFault.COMMAND_CORRUPT if self._corrupt_since_valid
                       else InverterFault.COMMAND_TIMEOUT)
        return self.torque_nm

    def _trip(self, fault: InverterFault) -> None:
        self.counts[f'fault_{fault.name}'] += 1
        self.state, self.fault, self.torque_nm = InverterState.FAULT, fault, 0.0


class FakeCar:
    """The loop's body without the clock: ``step(now_ns)`` does one period (testable as is)."""

    def __init__(self, params: FakeCarParams, bus: can.BusABC, plant: PlantLike,
                 codec: FrameCodec | None = None, now_ns: int | None = None) -> None:
        self.params = params
        self.bus = bus
        self.plant = plant
        self.codec = codec or FrameCodec(params.dbc_file or None, params.wheels)
        self.wheels = params.wheels
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        self.inverters = [Inverter(w, params.inverter_timeout_s,
                                   params.inverter_max_abs_torque_nm, now_ns)
                          for w in self.wheels]
        self._cmd_ids = {self.codec.arbitration_id(FrameKind.TORQUE_COMMAND, w): i
                         for i, w in enumerate(self.wheels)}
        self.receiver = FrameReceiver(self.codec, self._cmd_ids, params.max_counter_delta)
        #: every frame of the bus, with less Python per frame on udp_multicast
        #: (rgiwm_can_bridge.fastrecv): its own frames (looped back) are dropped there and
        #: counted exactly as the receiver counts them (``rx``, ``ignored``)
        own = [self.codec.arbitration_id(FrameKind.ENCODER, w) for w in self.wheels] + \
            [self.codec.arbitration_id(FrameKind.INVERTER_STATUS, w) for w in self.wheels]
        self.source = FrameSource(bus, ignore_ids=own, on_ignored=self._own_frame)
        self._tx = AliveCounters()
        self.step_count = 0
        self.counts: collections.Counter[str] = collections.Counter()
        #: CPU time of the loop's thread per period (``advance``; rgiwm_common.computetime)
        self.compute = ComputeTimer()
        self._period_ns = int(round(params.period_s * 1e9))
        #: fault injection (rgiwm_lab.faults, tests only): message -> message or None
        self.tx_hook: Callable[[can.Message], can.Message | None] | None = None

    def _own_frame(self) -> None:
        """One of the car's own frames, looped back (FrameReceiver's ``ignored`` path)."""
        counts = self.receiver.counts
        counts['rx'] += 1
        counts['ignored'] += 1

    def _drain(self, now_ns: int) -> None:
        """Every frame queued now (FrameSource.queued: not ``while recv(0.0)``, which stops at
        two own frames in a row and let a backlog grow until the socket dropped frames)."""
        for msg in self.source.queued(on_error=self._unreadable):
            self.feed(msg, now_ns)

    def _unreadable(self, _err: can.CanOperationError) -> None:
        """A datagram on the bus that is no frame (a foreign sender): counted, dropped."""
        counts = self.receiver.counts
        counts['rx'] += 1
        counts['unreadable'] += 1

    def feed(self, msg: can.Message, now_ns: int) -> int | None:
        """One received frame; returns the wheel index when it was a valid torque frame."""
        errors_before = self.receiver.errors()
        frame = self.receiver.receive(msg)
        index = self._cmd_ids.get(msg.arbitration_id)
        if index is None:
            return None
        if isinstance(frame, TorqueCommandFrame):
            self.inverters[index].command(frame, now_ns)
            return index
        if self.receiver.errors() > errors_before:
            self.inverters[index].corrupt()
        return None

    def _send(self, frame: Any) -> None:
        try:
            msg = self.codec.encode(frame)
            if self.tx_hook is not None and (msg := self.tx_hook(msg)) is None:
                return
            self.bus.send(msg)
            self.counts['tx'] += 1
        except can.CanError:
            self.counts['tx_errors'] += 1

    def send_encoders(self) -> None:
        """The encoder frames of the plant's present sample: one per wheel, both encoders."""
        theta_m, theta_l = self.plant.encoder_angles_rad()
        for i, wheel in enumerate(self.wheels):
            m_turns, m_single = split_counts(angle_to_counts(float(theta_m[i])))
            l_turns, l_single = split_counts(angle_to_counts(float(theta_l[i])))
            aid = self.codec.arbitration_id(FrameKind.ENCODER, wheel)
            self._send(EncoderFrame(wheel, self._tx.next(aid), m_single, m_turns, l_single,
                                    l_turns))

    def send_status(self) -> None:
        for inv in self.inverters:
            aid = self.codec.arbitration_id(FrameKind.INVERTER_STATUS, inv.wheel)
            self._send(InverterStatusFrame(inv.wheel, self._tx.next(aid), inv.state, inv.fault,
                                           inv.torque_nm))

    def step(self, now_ns: int) -> np.ndarray:
        """One period: commands in, plant step, encoder frames out. Returns the torques [N m]."""
        self._drain(now_ns)
        return self.advance(now_ns)

    def advance(self, now_ns: int) -> np.ndarray:
        """The period's inverter torques (watchdogs at ``now_ns``), plant step, the encoder
        frames of the new sample (and the status frames when due). Returns the torques. Its
        CPU time is measured (``compute``, stamped with the new sample's k T)."""
        self.compute.start()
        torque = np.array([inv.tick(now_ns) for inv in self.inverters])
        self.plant.step(torque)
        self.step_count += 1
        self.send_encoders()
        if self.step_count % self.params.status_every_n == 0:
            self.send_status()
        self.compute.stop(self.step_count * self._period_ns)
        return torque

    def stats(self) -> dict[str, Any]:
        return {
            'steps': self.step_count,
            'plant_time_s': self.plant.time_s,
            'tx_frames': self.counts['tx'], 'tx_errors': self.counts['tx_errors'],
            'rx': dict(self.receiver.counts),
            'inverters': {inv.wheel: {'state': inv.state.name, 'fault': inv.fault.name,
                                      'torque_nm': inv.torque_nm, **inv.counts}
                          for inv in self.inverters},
        }


def run_realtime(car: FakeCar, stop: threading.Event,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 sleep_s: Callable[[float], None] = time.sleep) -> dict[str, Any]:
    """Run ``car`` at its period until ``stop`` is set or ``duration_s`` elapsed.

    Returns the statistics, with the loop timing: misses (a period whose work ended after its
    deadline), resyncs, and the period between the starts of consecutive steps (us).
    ``clock_ns``/``sleep_s`` are the monotonic clock and the sleep (injectable for tests).
    """
    params = car.params
    period_ns = int(round(params.period_s * 1e9))
    max_lag_ns = params.max_lag_periods_n * period_ns
    n_steps = int(round(params.duration_s / params.period_s)) if params.duration_s > 0 else None
    misses = resyncs = 0
    periods_ns: list[int] = []
    car.send_encoders()                      # sample 0: the plant at rest
    deadline = clock_ns() + period_ns
    last_start = None
    while not stop.is_set() and (n_steps is None or car.step_count < n_steps):
        now = clock_ns()
        if now < deadline:
            sleep_s((deadline - now) / 1e9)
            now = clock_ns()
        if last_start is not None:
            periods_ns.append(now - last_start)
        last_start = now
        car.step(now)
        done = clock_ns()
        deadline += period_ns
        if done > deadline:
            misses += 1
            if done - deadline > max_lag_ns:
                resyncs += 1
                deadline = done + period_ns
    stats = car.stats()
    p = np.asarray(periods_ns, dtype=np.float64) / 1e3
    stats['timing'] = {
        'mode': 'realtime', 'period_us': params.period_s * 1e6, 'misses': misses,
        'resyncs': resyncs,
        'period_p50_us': float(np.percentile(p, 50)) if p.size else None,
        'period_p99_us': float(np.percentile(p, 99)) if p.size else None,
        'period_max_us': float(p.max()) if p.size else None,
    }
    return stats


class LockstepError(RuntimeError):
    """No answer to a sample within ``lockstep_timeout_s`` (wall): the loop is broken."""


def run_lockstep(car: FakeCar, stop: threading.Event,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 recv_timeout_s: float = 0.05) -> dict[str, Any]:
    """Run ``car`` in virtual time: sample ``k + 1`` only after both wheels' answers to ``k``.

    Virtual time is ``k * period_s``: the inverters' watchdogs run on it (a frame answering
    sample ``k`` arrives at ``k * T`` however long the machine took), so a run is deterministic
    and independent of the machine's speed. The answer to sample ``k`` is the first valid
    torque frame of the wheel received after sample ``k`` was sent (in lockstep the bridge
    sends exactly one frame per command and, its safety clock being virtual too, no periodic
    fault frames; a further frame before the other wheel answered is applied and counted as
    ``extra_frames``). Frames already on the bus before sample 0 are taken at virtual time 0.
    Raises LockstepError when a wheel has not answered within ``lockstep_timeout_s``
    wall-clock seconds; ``stop`` ends it early. ``clock_ns`` (wall, monotonic) only measures.
    """
    params = car.params
    period_ns = int(round(params.period_s * 1e9))
    timeout_ns = int(round(params.lockstep_timeout_s * 1e9))
    n_steps = int(round(params.duration_s / params.period_s)) if params.duration_s > 0 else None
    car._drain(0)
    car.send_encoders()                      # sample 0: the plant at rest, virtual time 0
    waits_ns: list[int] = []
    extra = 0
    start = clock_ns()
    n_wheels = len(car.wheels)
    while not stop.is_set() and (n_steps is None or car.step_count < n_steps):
        k = car.step_count
        now_virtual = k * period_ns
        answered: set[int] = set()
        t0 = clock_ns()
        while len(answered) < n_wheels and not stop.is_set():
            msg = car.source.recv(recv_timeout_s)
            if msg is not None:
                index = car.feed(msg, now_virtual)
                if index is not None:
                    extra += index in answered
                    answered.add(index)
            elif clock_ns() - t0 > timeout_ns:
                missing = [w for i, w in enumerate(car.wheels) if i not in answered]
                raise LockstepError(
                    f'lockstep: no torque frame from {", ".join(missing)} answering sample {k} '
                    f'(t = {now_virtual * 1e-9:.3f} s) within {params.lockstep_timeout_s:g} s')
        if len(answered) < n_wheels:
            break                            # stopped
        waits_ns.append(clock_ns() - t0)
        car.advance(now_virtual)
    wall_ns = clock_ns() - start
    stats = car.stats()
    w = np.asarray(waits_ns, dtype=np.float64) / 1e3
    stats['timing'] = {
        'mode': 'lockstep', 'period_us': params.period_s * 1e6, 'wall_s': wall_ns / 1e9,
        'real_time_factor': (car.step_count * params.period_s) / (wall_ns / 1e9)
        if wall_ns > 0 else None,
        'extra_frames': extra,
        'answer_wait_p50_us': float(np.percentile(w, 50)) if w.size else None,
        'answer_wait_p99_us': float(np.percentile(w, 99)) if w.size else None,
        'answer_wait_max_us': float(w.max()) if w.size else None,
    }
    return stats


def _default_params_file() -> Path:
    here = Path(__file__).resolve()
    for path in (here.parents[1] / 'config' / 'fake_car.yaml',
                 here.parents[4] / 'share' / 'rgiwm_lab' / 'config' / 'fake_car.yaml'):
        if path.is_file():
            return path
    raise FileNotFoundError('fake_car.yaml not found; pass --params-file')


def _fault_injection(car: FakeCar, mode: str):
    """Tests only: a TxFaultInjector in the car's transmit path, toggled by SIGUSR2."""
    ids = [car.codec.arbitration_id(FrameKind.ENCODER, w) for w in car.wheels]
    injector = TxFaultInjector(mode, ids)
    car.tx_hook = injector
    install_signal(injector)
    return injector


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point ``fake_car``."""
    parser = argparse.ArgumentParser(prog='fake_car', description=__doc__.split('\n')[0])
    parser.add_argument('--params-file', type=Path, default=None,
                        help='ROS-convention YAML (section fake_car); '
                             'default: config/fake_car.yaml')
    parser.add_argument('--duration-s', type=float, default=None,
                        help='override duration_s (0 = until SIGINT)')
    parser.add_argument('--inject', default=None, metavar='FAULT',
                        help='tests only: SIGUSR2 toggles this transmit fault '
                             '(silence, corrupt, replay; rgiwm_lab.faults)')
    args = parser.parse_args(argv)
    try:
        params = load_fake_car_params(args.params_file or _default_params_file())
        if args.duration_s is not None:
            if not (math.isfinite(args.duration_s) and args.duration_s >= 0):
                raise ValueError(f'--duration-s must be >= 0, got {args.duration_s}')
            params = dataclasses.replace(params, duration_s=args.duration_s)
        if args.inject is not None:
            if args.inject not in FAULT_MODES:
                raise ValueError(f'--inject must be one of {", ".join(FAULT_MODES)}, '
                                 f'got {args.inject!r}')
        plant = make_plant(params)
        codec = FrameCodec(params.dbc_file or None, params.wheels)
    except (ValueError, FileNotFoundError) as err:
        print(f'fake_car: {err}', file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    # No bus filters: python-can's software filtering makes recv(timeout=0) return None at the
    # first filtered frame; FakeCar reads each period with FrameSource.queued (everything
    # queued, its own looped-back frames dropped cheaply), never with while recv(0).
    try:
        kwargs = bus_kwargs(params.bus)   # udp_multicast: only lo here, before the socket
    except ValueError as err:
        print(f'fake_car: {err}', file=sys.stderr)
        return 2
    with can.Bus(**kwargs) as bus:
        car = FakeCar(params, bus, plant, codec)
        injector = _fault_injection(car, args.inject) if args.inject else None
        print(f'fake_car: {params.bus.interface}:{params.bus.channel}, '
              f'{len(params.wheels)} wheels, period {params.period_s * 1e3:g} ms', file=sys.stderr,
              flush=True)
        stats = run_realtime(car, stop)
    if injector is not None:
        stats['injected'] = injector.stats()
    print(json.dumps(stats), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

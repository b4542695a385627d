"""Fake car: torque frames in, plant stepped, encoder frames out; its own inverter watchdog."""

import dataclasses
import importlib.util
import math
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from rgiwm_can_bridge.codec import (RAD_PER_COUNT, AliveCounters, EncoderFrame, FrameCodec,
                                    FrameKind, InverterFault, InverterState, InverterStatusFrame,
                                    MultiTurnUnwrapper, TorqueCommandFrame)
from rgiwm_lab.fake_car import FakeCar, run_realtime, table3_plant
from rgiwm_can_bridge.params import FakeCarParams

sys.path.insert(0, str(Path(__file__).resolve().parent))   # the stand-in lives next to us
import standin_plant

MS = 1_000_000
WHEELS = ('rear_left', 'rear_right')


class Side_:
    """The bridge side of a virtual bus: sends commands, collects the car's frames."""

    def __init__(self, channel, codec):
        self.bus = can.Bus(interface='virtual', channel=channel)
        self.codec = codec
        self.tx = AliveCounters()
        self.unwrap = {(w, s): MultiTurnUnwrapper() for w in WHEELS for s in ('motor', 'load')}

    def command(self, wheel, torque_nm, enable=True):
        aid = self.codec.arbitration_id(FrameKind.TORQUE_COMMAND, wheel)
        self.bus.send(self.codec.encode(
            TorqueCommandFrame(wheel, self.tx.next(aid), torque_nm, enable)))

    def frames(self):
        out = []
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            out.append(self.codec.decode(msg))
        return out

    def angles(self, frames):
        got = {}
        for f in frames:
            if isinstance(f, EncoderFrame):
                got[(f.wheel, 'motor')] = self.unwrap[(f.wheel, 'motor')].angle_rad(
                    f.motor_multi_turn_count, f.motor_single_turn_count)
                got[(f.wheel, 'load')] = self.unwrap[(f.wheel, 'load')].angle_rad(
                    f.load_multi_turn_count, f.load_single_turn_count)
        return got


@pytest.fixture
def rig(request):
    channel = f'fake_car_{request.node.name}'
    codec = FrameCodec()
    params = FakeCarParams(bus=FakeCarParams().bus, inverter_timeout_s=0.02,
                           inverter_max_abs_torque_nm=80.0, status_every_n=1)
    car_bus = can.Bus(interface='virtual', channel=channel)
    plant = standin_plant.KinematicPlant(params.period_s, WHEELS)
    car = FakeCar(params, car_bus, plant, codec, now_ns=0)
    bridge = Side_(channel, codec)
    yield car, bridge, plant
    car_bus.shutdown()
    bridge.bus.shutdown()


def status(frames, wheel):
    return [f for f in frames if isinstance(f, InverterStatusFrame) and f.wheel == wheel][-1]


def test_commanded_torque_drives_the_plant_and_encoders_report_it(rig):
    car, bridge, plant = rig
    torque = (3.0, -1.5)
    n = 200
    for k in range(n):
        for wheel, t in zip(WHEELS, torque):
            bridge.command(wheel, t)
        car.step(k * MS)
    frames = bridge.frames()
    got = bridge.angles(frames)
    dt = car.params.period_s
    for wheel, t in zip(WHEELS, torque):
        theta_m = t / standin_plant.J_KGM2 * dt ** 2 * n * (n + 1) / 2
        assert got[(wheel, 'motor')] == pytest.approx(theta_m, abs=RAD_PER_COUNT + 1e-9)
        assert got[(wheel, 'load')] == pytest.approx(theta_m / standin_plant.GEAR,
                                                        abs=RAD_PER_COUNT + 1e-9)
        st = status(frames, wheel)
        assert st.state is InverterState.RUNNING and st.actual_torque_nm == pytest.approx(t)
    # one CAN FD encoder frame per wheel and period (both encoders), counters +1 per period
    enc = [f for f in frames if isinstance(f, EncoderFrame)]
    assert len(enc) == 2 * n
    for k, (a, b) in enumerate(zip(enc[0::2], enc[1::2])):
        assert (a.wheel, b.wheel) == WHEELS
        assert a.alive_counter == b.alive_counter == k % 16
    # frames sent per step: 2 encoder + 2 status (status_every_n = 1 here)
    assert car.stats()['tx_frames'] == 4 * n
    assert car.receiver.errors() == 0 and car.receiver.counts['accepted'] == 2 * n


def test_inverter_watchdog_zeroes_torque_when_commands_stop(rig):
    car, bridge, plant = rig
    for k in range(10):
        bridge.command('rear_left', 5.0)
        bridge.command('rear_right', 5.0)
        car.step(k * MS)
    # commands stop; the inverter timeout is 20 ms
    torques = [car.step((10 + k) * MS)[0] for k in range(40)]
    assert torques[0] == 5.0
    first_zero = torques.index(0.0)
    # last command at 9 ms; the first period more than 20 ms later is the one at 30 ms
    assert 10 + first_zero == 30
    assert all(t == 0.0 for t in torques[first_zero:])
    st = status(bridge.frames(), 'rear_left')
    assert (st.state, st.fault) == (InverterState.FAULT, InverterFault.COMMAND_TIMEOUT)
    # latched: an enabled command does not restart it ...
    bridge.command('rear_left', 5.0)
    assert car.step(60 * MS)[0] == 0.0
    # ... a disable resets it, then enabled commands drive again
    bridge.command('rear_left', 0.0, enable=False)
    car.step(61 * MS)
    bridge.command('rear_left', 2.0)
    assert car.step(62 * MS)[0] == 2.0


def test_torque_beyond_inverter_limit_faults(rig):
    car, bridge, plant = rig
    bridge.command('rear_left', 81.0)
    bridge.command('rear_right', 79.0)
    assert list(car.step(0)) == [0.0, 79.0]
    st = status(bridge.frames(), 'rear_left')
    assert st.fault is InverterFault.TORQUE_LIMIT


def test_corrupt_command_frames_are_dropped_and_reported(rig):
    car, bridge, plant = rig
    bridge.command('rear_left', 5.0)
    car.step(0)
    aid = car.codec.arbitration_id(FrameKind.TORQUE_COMMAND, 'rear_left')
    good = car.codec.encode(TorqueCommandFrame('rear_left', 1, 50.0, True))
    data = bytearray(good.data)
    data[2] ^= 0x01
    for k in range(30):
        bridge.bus.send(can.Message(arbitration_id=aid, is_extended_id=False, data=data))
        car.step((1 + k) * MS)
    assert car.receiver.counts['ChecksumError'] == 30
    assert car.inverters[0].torque_nm == 0.0
    st = status(bridge.frames(), 'rear_left')
    assert st.fault is InverterFault.COMMAND_CORRUPT
    assert 50.0 not in [t[0] for t in plant.torques]


class FakeClock:
    """Monotonic clock and sleep for run_realtime; a step's work costs what the plant says."""

    def __init__(self):
        self.t_ns = 10**12

    def now(self):
        return self.t_ns

    def sleep(self, seconds):
        assert seconds > 0
        self.t_ns += int(round(seconds * 1e9))


class TimedPlant(standin_plant.KinematicPlant):
    """Records when each step starts and advances the fake clock by the step's cost."""

    def __init__(self, clock, costs_ns, default_ns=100_000):
        super().__init__(0.001, WHEELS)
        self.clock, self.costs_ns, self.default_ns = clock, costs_ns, default_ns
        self.starts_ns = []

    def step(self, torque):
        self.starts_ns.append(self.clock.t_ns)
        super().step(torque)
        self.clock.t_ns += self.costs_ns.get(len(self.starts_ns) - 1, self.default_ns)


def run_scheduled(rig, costs_ns, n_steps):
    car, _, _ = rig
    clock = FakeClock()
    car.plant = TimedPlant(clock, costs_ns)
    car.params = dataclasses.replace(car.params, duration_s=n_steps * car.params.period_s)
    t0 = clock.now()
    stats = run_realtime(car, threading.Event(), clock_ns=clock.now, sleep_s=clock.sleep)
    return t0, car.plant.starts_ns, stats


def test_schedule_is_absolute(rig):
    t0, starts, stats = run_scheduled(rig, {}, 50)
    assert starts == [t0 + (k + 1) * MS for k in range(50)]
    assert stats['timing']['misses'] == 0 and stats['steps'] == 50


def test_schedule_catches_up_after_an_overrun_without_drift(rig):
    # step 10 takes 3.5 periods: steps 10, 11, 12 end late (misses), step 13 is on time again,
    # and every later step starts exactly on its original deadline (no drift)
    t0, starts, stats = run_scheduled(rig, {10: 3_500_000}, 40)
    assert stats['timing']['misses'] == 3 and stats['timing']['resyncs'] == 0
    assert starts[11] == starts[10] + 3_500_000            # no sleep while behind
    assert all(starts[k] == t0 + (k + 1) * MS for k in range(14, 40))


def test_schedule_resynchronises_after_a_long_stall(rig):
    # 30 periods late (> max_lag_periods_n = 20): no burst of 30 steps, a new schedule
    t0, starts, stats = run_scheduled(rig, {5: 30 * MS}, 20)
    assert stats['timing']['resyncs'] == 1 and stats['timing']['misses'] == 1
    done = starts[5] + 30 * MS
    assert all(starts[k] == done + (k - 5) * MS for k in range(6, 20))


@pytest.mark.skipif(importlib.util.find_spec('rgiwm_sim') is None, reason='rgiwm_sim missing')
def test_adapter_drives_the_simulator_plant():
    """The real plant behind the adapter: at rest, zero torque keeps it there; a torque moves
    the motor in its direction."""
    plant = table3_plant(0.001, WHEELS)
    m0, l0 = plant.encoder_angles_rad()
    for _ in range(5):
        plant.step(np.array([0.0, 0.0]))
    m1, l1 = plant.encoder_angles_rad()
    assert np.array_equal(m0, m1) and np.array_equal(l0, l1)
    for _ in range(20):
        plant.step(np.array([10.0, -10.0]))
    m2, _ = plant.encoder_angles_rad()
    assert m2[0] > m1[0] and m2[1] < m1[1]
    assert plant.time_s == pytest.approx(0.025)
    for theta in np.concatenate(plant.encoder_angles_rad()):
        assert math.isclose(theta / RAD_PER_COUNT, round(theta / RAD_PER_COUNT), abs_tol=1e-6)


CAR_FILE = Path(__file__).resolve().parents[2] / 'rgiwm_sim' / 'config' / 'plant_car.yaml'


@pytest.mark.skipif(importlib.util.find_spec('rgiwm_sim') is None, reason='rgiwm_sim missing')
def test_plant_file_gives_the_lab_car_the_simulators_car_effects():
    """plant_file = the simulator's plant_car.yaml: the encoder frames carry the same noisy
    readings as the simulator's Plant of that file, sample by sample (same seed, same step),
    and the inverter's dead time acts inside the plant."""
    from rgiwm_lab.fake_car import make_plant
    from rgiwm_common.plant_params import load_plant_params
    from rgiwm_sim.plant import Plant

    params = FakeCarParams(plant_file=str(CAR_FILE))
    car_plant = make_plant(params)
    sim = Plant(load_plant_params(CAR_FILE))
    torque = np.array([5.0, -5.0])
    for k in range(30):
        m_car, l_car = car_plant.encoder_angles_rad()
        m_sim, l_sim = sim.encoder_angles_rad()
        assert np.array_equal(m_car, m_sim) and np.array_equal(l_car, l_sim), k
        car_plant.step(torque)
        sim.step(torque)
    # The noise is on: the readings are not the plain count of the true angle.
    q = RAD_PER_COUNT
    assert not np.array_equal(m_sim, np.floor(sim.motor_angle_rad() / q) * q)
    # Dead time of one period: after one step the motor torque is still zero.
    one = make_plant(params)
    one.step(torque)
    assert np.array_equal(one._plant.motor_torque_nm(), [0.0, 0.0])


@pytest.mark.skipif(importlib.util.find_spec('rgiwm_sim') is None, reason='rgiwm_sim missing')
def test_plant_file_errors_name_the_field(tmp_path):
    from rgiwm_lab.fake_car import make_plant
    with pytest.raises(ValueError, match='plant_file: set either plant_file or plant_factory'):
        make_plant(FakeCarParams(plant_file=str(CAR_FILE), plant_factory='standin_plant:make'))
    with pytest.raises(ValueError, match='control_period_s 0.001 s differs from period_s 0.002'):
        make_plant(FakeCarParams(plant_file=str(CAR_FILE), period_s=0.002))
    with pytest.raises(ValueError, match='nope.yaml'):
        make_plant(FakeCarParams(plant_file=str(tmp_path / 'nope.yaml')))


def test_one_period_takes_every_command_queued_behind_its_own_frames():
    """On udp_multicast the car receives its own frames (looped back): two encoder frames in a
    row per period. Commands queued behind several periods of them are all taken in one period
    (the old drain stopped at two own frames in a row: after a stall the backlog never shrank,
    the commands applied were periods old, and the socket's buffer overflowed, seen as alive
    counter jumps). Needs the private loopback-only namespace of scripts/test.sh."""
    import socket
    if [name for _, name in socket.if_nameindex()] != ['lo']:
        pytest.skip('needs a private network namespace with only loopback (scripts/test.sh)')
    from rgiwm_can_bridge.params import BusParams, bus_kwargs
    bus_params = BusParams(interface='udp_multicast', channel='239.74.163.11', bitrate=0)
    codec = FrameCodec()
    params = FakeCarParams(bus=bus_params, status_every_n=1000)
    with can.Bus(**bus_kwargs(bus_params)) as car_bus, \
            can.Bus(**bus_kwargs(bus_params)) as bridge_bus:
        car = FakeCar(params, car_bus, standin_plant.KinematicPlant(params.period_s, WHEELS),
                      codec, now_ns=0)
        tx = AliveCounters()
        for k in range(5):               # five periods' worth: own frames, then the answers
            car.send_encoders()
            for wheel in WHEELS:
                aid = codec.arbitration_id(FrameKind.TORQUE_COMMAND, wheel)
                bridge_bus.send(codec.encode(
                    TorqueCommandFrame(wheel, tx.next(aid), float(k + 1), True)))
        time.sleep(0.2)                  # all delivered to the car's socket (loopback)
        car.step(1 * MS)
        counts = car.receiver.counts
        assert counts['accepted'] == 10, dict(counts)
        assert counts['ignored'] == 10 and counts.get('CounterJumpError', 0) == 0
        assert [inv.torque_nm for inv in car.inverters] == [5.0, 5.0]   # the newest answer
        car.source.close()


"""The lockstep fake car (rgiwm_lab.fake_car.run_lockstep) in-process over python-can's virtual
bus, against a stand-in bridge: virtual time advances only with both wheels' answers, and a
missing answer ends the run after its timeout (an injected clock)."""

import dataclasses
import sys
import threading
from pathlib import Path

import can
import pytest

from rgiwm_can_bridge.codec import (AliveCounters, EncoderFrame, FrameCodec, FrameKind,
                                    TorqueCommandFrame)
from rgiwm_can_bridge.params import FakeCarParams
from rgiwm_lab.fake_car import FakeCar, LockstepError, run_lockstep

sys.path.insert(0, str(Path(__file__).resolve().parent))
import standin_plant

MS = 1_000_000
WHEELS = ('rear_left', 'rear_right')


# -- the lockstep fake car ---------------------------------------------------------------------
class _Bridge:
    def __init__(self, channel, codec):
        self.bus = can.Bus(interface='virtual', channel=channel)
        self.codec = codec
        self.tx = AliveCounters()

    def encoders(self, timeout=5.0):
        """The next sample's encoder frames, one per wheel (blocks)."""
        out = []
        while len(out) < len(WHEELS):
            msg = self.bus.recv(timeout=timeout)
            assert msg is not None, 'no encoder frames'
            f = self.codec.decode(msg)
            if isinstance(f, EncoderFrame):
                out.append(f)
        return out

    def answer(self, wheel, torque_nm):
        aid = self.codec.arbitration_id(FrameKind.TORQUE_COMMAND, wheel)
        self.bus.send(self.codec.encode(TorqueCommandFrame(wheel, self.tx.next(aid), torque_nm,
                                                           True)))


@pytest.fixture
def lockstep(request):
    channel = f'lockstep_{request.node.name}'
    codec = FrameCodec()
    params = FakeCarParams(duration_s=0.01, lockstep_timeout_s=2.0, status_every_n=1000)
    car_bus = can.Bus(interface='virtual', channel=channel)
    plant = standin_plant.KinematicPlant(params.period_s, WHEELS)
    car = FakeCar(params, car_bus, plant, codec, now_ns=0)
    bridge = _Bridge(channel, codec)
    yield car, bridge, plant
    car_bus.shutdown()
    bridge.bus.shutdown()


def test_lockstep_advances_only_when_both_wheels_answered(lockstep):
    car, bridge, plant = lockstep
    result = {}
    stop = threading.Event()
    t = threading.Thread(target=lambda: result.update(run_lockstep(car, stop)))
    t.start()
    try:
        for k in range(10):
            frames = bridge.encoders()
            assert {f.alive_counter for f in frames} == {k % 16}
            assert plant.steps == k
            bridge.answer('rear_left', 1.0 + k)
            # one wheel answered: the car waits (virtual time does not advance)
            assert bridge.bus.recv(timeout=0.05) is None and plant.steps == k
            bridge.answer('rear_right', -2.0)
        t.join(timeout=10)
    finally:
        stop.set()
        t.join(timeout=10)
    assert not t.is_alive()
    assert plant.steps == 10 and result['steps'] == 10
    # sample k's answers were applied over [k, k + 1]
    assert [list(x) for x in plant.torques] == [[1.0 + k, -2.0] for k in range(10)]
    assert result['timing']['mode'] == 'lockstep' and result['timing']['extra_frames'] == 0
    # the inverters' watchdogs ran on virtual time: no fault however long the test took
    assert all(i['fault'] == 'NONE' for i in result['inverters'].values())


def test_lockstep_without_an_answer_fails_after_its_timeout(lockstep):
    car, bridge, plant = lockstep
    car.params = dataclasses.replace(car.params, lockstep_timeout_s=0.2)
    ticks = iter(range(0, 10**12, 50 * MS))
    err = []

    def clock():
        # injected monotonic clock: it stands still until rear_left's answer was taken, then
        # every reading is 50 ms later (the timeout is a matter of the clock, not of the test)
        return next(ticks) if car.inverters[0].counts['commands'] else 0

    def run():
        try:
            run_lockstep(car, threading.Event(), clock_ns=clock, recv_timeout_s=0.001)
        except LockstepError as e:
            err.append(str(e))

    t = threading.Thread(target=run)
    t.start()
    bridge.encoders()
    bridge.answer('rear_left', 1.0)
    t.join(timeout=10)
    assert err and 'no torque frame from rear_right answering sample 0' in err[0]
    assert plant.steps == 0

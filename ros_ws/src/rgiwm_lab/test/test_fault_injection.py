"""The fake car's transmit fault injection (rgiwm_lab.faults), in-process over python-can's
virtual bus: what the bridge's receiver makes of each injected fault."""

import sys
from pathlib import Path

import can
import pytest

from rgiwm_can_bridge.codec import FrameCodec, FrameKind, FrameReceiver
from rgiwm_lab.fake_car import FakeCar
from rgiwm_lab.faults import TxFaultInjector
from rgiwm_can_bridge.params import FakeCarParams

sys.path.insert(0, str(Path(__file__).resolve().parent))
import standin_plant

WHEELS = ('rear_left', 'rear_right')
MS = 1_000_000


@pytest.fixture
def rig(request):
    channel = f'faults_{request.node.name}'
    codec = FrameCodec()
    params = FakeCarParams(bus=FakeCarParams().bus, status_every_n=1)
    car_bus = can.Bus(interface='virtual', channel=channel)
    ear = can.Bus(interface='virtual', channel=channel)
    car = FakeCar(params, car_bus, standin_plant.KinematicPlant(params.period_s, WHEELS), codec,
                  now_ns=0)
    enc_ids = [codec.arbitration_id(FrameKind.ENCODER, w) for w in WHEELS]
    status_ids = [codec.arbitration_id(FrameKind.INVERTER_STATUS, w) for w in WHEELS]
    receiver = FrameReceiver(codec, enc_ids + status_ids, 1)
    yield car, ear, receiver, enc_ids
    car_bus.shutdown()
    ear.shutdown()


def run(car, ear, receiver, steps, t0=0):
    accepted = []
    for k in range(steps):
        car.step(t0 + k * MS)
        while (msg := ear.recv(timeout=0.0)) is not None:
            frame = receiver.receive(msg)
            if frame is not None:
                accepted.append(frame)
    return accepted


@pytest.mark.parametrize('mode, error', [('corrupt', 'ChecksumError'),
                                         ('replay', 'RepeatedCounterError'),
                                         ('silence', None)])
def test_each_fault_stops_the_good_encoder_frames_and_ends_cleanly(rig, mode, error):
    car, ear, receiver, enc_ids = rig
    injector = TxFaultInjector(mode, enc_ids)
    car.tx_hook = injector
    assert len(run(car, ear, receiver, 5)) == 5 * 4       # 2 encoder + 2 status frames per step
    injector.request_toggle()                             # as SIGUSR2 does
    during = run(car, ear, receiver, 20, 5 * MS)
    assert injector.active and len(injector.on_ns) == 1
    enc_during = [f for f in during if not hasattr(f, 'state')]
    assert enc_during == []                               # not one good encoder frame
    if mode == 'silence':
        assert during == [] and injector.counts['dropped'] == 20 * 4
    else:
        assert len(during) == 20 * 2                      # status frames still pass
        assert receiver.counts[error] >= 20 * 2 - 2       # each bad frame counted
        # ... by the rule the fault breaks, never by the frame format: the bad frames are
        # CAN FD frames like the good ones
        assert receiver.counts['FrameFormatError'] == 0
    injector.request_toggle()
    after = run(car, ear, receiver, 5, 25 * MS)
    assert not injector.active and len(injector.off_ns) == 1
    # the counter jumps on once (resynchronisation), then everything is accepted again
    assert len([f for f in after if not hasattr(f, 'state')]) >= 4 * 2


def test_unknown_mode_is_refused_naming_the_modes():
    with pytest.raises(ValueError, match='silence, corrupt, replay'):
        TxFaultInjector('bogus', [])

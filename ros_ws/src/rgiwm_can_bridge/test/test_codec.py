"""Codec: every frame round-trips; corrupt frames are rejected and counted."""

import math

import can
import pytest
from crccheck.crc import Crc8SaeJ1850

from rgiwm_can_bridge.codec import (TORQUE_LSB_NM, WHEELS, AliveCounters, EncoderFrame,
                                    FrameCodec, FrameKind, FrameReceiver, InverterFault,
                                    InverterState, InverterStatusFrame, SequenceChecker, Side,
                                    TorqueCommandFrame, checksum)
from rgiwm_can_bridge.errors import (ChecksumError, CodecError, CounterJumpError, DlcError,
                                     EncodeError, FrameFormatError, RepeatedCounterError,
                                     SignalValueError, UnknownFrameError)


@pytest.fixture(scope='module')
def codec():
    return FrameCodec()


def _frames():
    out = []
    for wheel in WHEELS:
        for side in Side:
            out += [EncoderFrame(wheel, side, 0, 0, 0),
                    EncoderFrame(wheel, side, 15, (1 << 20) - 1, 32767),
                    EncoderFrame(wheel, side, 7, 123456, -32768, encoder_error=True),
                    EncoderFrame(wheel, side, 3, 1, -1)]
        out += [TorqueCommandFrame(wheel, 0, 0.0, False),
                TorqueCommandFrame(wheel, 9, 64.0, True),
                TorqueCommandFrame(wheel, 15, -327.68, True),
                TorqueCommandFrame(wheel, 1, 327.67, True),
                TorqueCommandFrame(wheel, 2, -0.01, True)]
        out += [InverterStatusFrame(wheel, 4, state, fault, torque)
                for state, fault, torque in ((InverterState.STANDBY, InverterFault.NONE, 0.0),
                                             (InverterState.RUNNING, InverterFault.NONE, 70.0),
                                             (InverterState.FAULT,
                                              InverterFault.COMMAND_TIMEOUT, -12.34))]
    return out


@pytest.mark.parametrize('frame', _frames(), ids=repr)
def test_round_trip_every_frame(codec, frame):
    msg = codec.encode(frame)
    assert not msg.is_extended_id and not msg.is_fd
    assert msg.dlc == len(msg.data) == codec.dlc(msg.arbitration_id)
    assert msg.data[0] == checksum(msg.arbitration_id, msg.data[1:])
    assert codec.decode(msg) == frame


@pytest.mark.parametrize('torque_nm', [12.345, -0.004, 99.999, -64.005, 1e-9])
def test_torque_quantised_to_half_lsb(codec, torque_nm):
    msg = codec.encode(TorqueCommandFrame('rear_left', 0, torque_nm, True))
    back = codec.decode(msg).torque_nm
    assert abs(back - torque_nm) <= TORQUE_LSB_NM / 2 + 1e-12
    assert abs(back / TORQUE_LSB_NM - round(back / TORQUE_LSB_NM)) < 1e-9


def test_every_dbc_frame_is_used(codec):
    names = {m.name for m in codec._db.messages}
    ids = {m.frame_id for m in codec._db.messages}
    assert len(names) == 8 and all(codec.knows(i) for i in ids)
    assert set(codec.ids(FrameKind.ENCODER)) == {0x110, 0x111, 0x112, 0x113}
    assert set(codec.ids(FrameKind.TORQUE_COMMAND)) == {0x100, 0x101}
    assert codec.cycle_time_s(0x110) == pytest.approx(0.001)
    assert codec.cycle_time_s(0x120) == pytest.approx(0.010)


def test_crc_is_sae_j1850_with_data_id():
    # the library's CRC-8 SAE J1850 has the standard's check value for "123456789"
    assert Crc8SaeJ1850.calc(b'123456789') == 0x4B
    payload = bytes([1, 2, 3, 4, 5, 6])
    assert checksum(0x110, payload) == Crc8SaeJ1850.calc(bytes([0x10, 0x01]) + payload)
    # the data ID is part of the CRC: the same bytes under another identifier do not pass
    assert checksum(0x110, payload) != checksum(0x111, payload)


@pytest.mark.parametrize('bad', [
    TorqueCommandFrame('rear_left', 0, math.nan, True),
    TorqueCommandFrame('rear_left', 0, math.inf, True),
    TorqueCommandFrame('rear_left', 0, 400.0, True),
    TorqueCommandFrame('rear_left', 16, 1.0, True),
    EncoderFrame('rear_left', Side.MOTOR, 0, 1 << 20, 0),
    EncoderFrame('rear_left', Side.MOTOR, 0, 0, 40000),
    EncoderFrame('front_left', Side.MOTOR, 0, 0, 0),
], ids=repr)
def test_encode_rejects_bad_values(codec, bad):
    with pytest.raises(EncodeError):
        codec.encode(bad)


def _good(codec, counter=5):
    return codec.encode(EncoderFrame('rear_right', Side.LOAD, counter, 654321, -3))


@pytest.mark.parametrize('byte', range(7))
@pytest.mark.parametrize('bit', [0, 3, 7])
def test_any_single_bit_flip_fails_the_crc(codec, byte, bit):
    msg = _good(codec)
    data = bytearray(msg.data)
    data[byte] ^= 1 << bit
    with pytest.raises(ChecksumError):
        codec.decode(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                 data=data))


@pytest.mark.parametrize('length', [0, 1, 6, 8])
def test_wrong_dlc_rejected(codec, length):
    msg = _good(codec)
    data = (bytes(msg.data) + bytes(8))[:length]
    with pytest.raises(DlcError):
        codec.decode(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                 data=data))


def test_wrong_format_and_unknown_id_rejected(codec):
    msg = _good(codec)
    for kwargs in ({'is_extended_id': True}, {'is_remote_frame': True, 'data': None},
                   {'is_fd': True}, {'is_error_frame': True}):
        args = {'arbitration_id': msg.arbitration_id, 'is_extended_id': False,
                'data': msg.data, **kwargs}
        with pytest.raises(FrameFormatError):
            codec.decode(can.Message(**args))
    with pytest.raises(UnknownFrameError):
        codec.decode(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=msg.data))


def test_unknown_enum_value_rejected(codec):
    msg = codec.encode(InverterStatusFrame('rear_left', 0, InverterState.RUNNING,
                                           InverterFault.NONE, 1.0))
    data = bytearray(msg.data)
    data[1] = (data[1] & 0x0F) | (9 << 4)          # State = 9: not in the value table
    data[0] = checksum(msg.arbitration_id, data[1:])
    with pytest.raises(SignalValueError):
        codec.decode(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                 data=data))


def test_sequence_checker():
    seq = SequenceChecker(max_delta=1)
    assert seq.check(0x110, 14) == 0           # first frame: accepted
    assert seq.check(0x110, 15) == 0
    assert seq.check(0x110, 0) == 0            # wraps 15 -> 0
    with pytest.raises(RepeatedCounterError):
        seq.check(0x110, 0)
    with pytest.raises(CounterJumpError):
        seq.check(0x110, 2)                     # one frame lost: strict receiver rejects
    assert seq.check(0x110, 3) == 0             # resynchronised on the jump
    assert seq.check(0x111, 9) == 0             # identifiers are independent
    lenient = SequenceChecker(max_delta=3)
    lenient.check(1, 0)
    assert lenient.check(1, 3) == 2             # two lost, within the delta
    with pytest.raises(CounterJumpError):
        lenient.check(1, 8)
    with pytest.raises(ValueError):
        SequenceChecker(max_delta=16)


def test_receiver_counts_each_kind_and_keeps_going(codec):
    enc_id = codec.arbitration_id(FrameKind.ENCODER, 'rear_left', Side.MOTOR)
    rx = FrameReceiver(codec, accept_ids=[enc_id])
    tx = AliveCounters()

    def enc(counter=None):
        c = tx.next(enc_id) if counter is None else counter
        return codec.encode(EncoderFrame('rear_left', Side.MOTOR, c, 1000, 2))

    assert isinstance(rx.receive(enc()), EncoderFrame)       # counter 0
    bad_crc = enc()                                           # counter 1, corrupted
    data = bytearray(bad_crc.data)
    data[3] ^= 0x10
    assert rx.receive(can.Message(arbitration_id=enc_id, is_extended_id=False,
                                  data=data)) is None
    assert rx.receive(enc()) is None                          # counter 2 after 0: jump
    assert isinstance(rx.receive(enc()), EncoderFrame)        # counter 3: in sequence again
    assert rx.receive(enc(counter=3)) is None                 # repeated
    assert rx.receive(can.Message(arbitration_id=enc_id, is_extended_id=False,
                                  data=bytes(3))) is None     # DLC
    other = codec.encode(TorqueCommandFrame('rear_left', 0, 1.0, True))
    assert rx.receive(other) is None                          # a DBC frame not listened to
    assert rx.counts['ChecksumError'] == 1
    assert rx.counts['CounterJumpError'] == 1
    assert rx.counts['RepeatedCounterError'] == 1
    assert rx.counts['DlcError'] == 1
    assert rx.counts['ignored'] == 1
    assert rx.counts['accepted'] == 2 and rx.counts['rx'] == 7
    assert rx.errors() == 4
    assert isinstance(rx.last_error, CodecError)


def test_round_trip_through_a_bus(codec):
    """Back to back over python-can's virtual bus, as python-can's own tests do."""
    channel = 'rgiwm_codec_test'
    with can.Bus(interface='virtual', channel=channel) as a, \
            can.Bus(interface='virtual', channel=channel) as b:
        frames = _frames()
        for frame in frames:
            a.send(codec.encode(frame))
        got = []
        while (msg := b.recv(timeout=0.5)) is not None and len(got) < len(frames):
            got.append(codec.decode(msg))
    assert got == frames

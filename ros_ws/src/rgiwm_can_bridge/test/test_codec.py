"""Codec: every frame round-trips in its DBC frame format (the encoder frames CAN FD, the others
classic); corrupt frames and frames in the wrong format are rejected and counted."""

import math

import can
import pytest
from crccheck.crc import Crc8SaeJ1850

from rgiwm_can_bridge.codec import (TORQUE_LSB_NM, WHEELS, AliveCounters, EncoderFrame,
                                    FrameCodec, FrameKind, FrameReceiver, InverterFault,
                                    InverterState, InverterStatusFrame, SequenceChecker,
                                    TorqueCommandFrame, checksum)
from rgiwm_can_bridge.errors import (ChecksumError, CodecError, CounterJumpError, DlcError,
                                     EncodeError, FrameFormatError, RepeatedCounterError,
                                     SignalValueError, UnknownFrameError)
from rgiwm_can_bridge.params import BusParams, bus_kwargs


@pytest.fixture(scope='module')
def codec():
    return FrameCodec()


def _frames():
    out = []
    for wheel in WHEELS:
        out += [EncoderFrame(wheel, 0, 0, 0, 0, 0),
                EncoderFrame(wheel, 15, (1 << 20) - 1, 32767, (1 << 20) - 1, 32767),
                EncoderFrame(wheel, 7, 123456, -32768, 654321, 32767, motor_encoder_error=True),
                EncoderFrame(wheel, 8, 1, -1, (1 << 20) - 1, -32768, load_encoder_error=True),
                EncoderFrame(wheel, 9, 99, 5, 98, -5, True, True),
                EncoderFrame(wheel, 3, 1, -1, 2, -2)]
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
    fd = isinstance(frame, EncoderFrame)          # the encoder frames are CAN FD, with BRS
    assert not msg.is_extended_id and msg.is_fd is fd and msg.bitrate_switch is fd
    assert msg.dlc == len(msg.data) == codec.dlc(msg.arbitration_id) == (12 if fd else msg.dlc)
    assert msg.data[0] == checksum(msg.arbitration_id, msg.data[1:])
    assert codec.decode(msg) == frame
    # the bytes are cantools' for the same signals (the fast layout equals the DBC's)
    dbc = codec._db.get_message_by_frame_id(msg.arbitration_id)
    assert dbc.is_fd is fd
    values = dbc.decode(bytes(msg.data), decode_choices=False)
    assert bytes(dbc.encode(values, strict=True))[1:] == bytes(msg.data)[1:]
    if fd:
        assert (values['MotorSingleTurnCount'], values['MotorMultiTurnCount'],
                values['LoadSingleTurnCount'], values['LoadMultiTurnCount'],
                values['MotorEncoderError'], values['LoadEncoderError']) == \
            (frame.motor_single_turn_count, frame.motor_multi_turn_count,
             frame.load_single_turn_count, frame.load_multi_turn_count,
             int(frame.motor_encoder_error), int(frame.load_encoder_error))
        assert msg.data[11] == 0                       # padding: bits 88..95


def test_fd_frame_layout_of_the_dbc(codec):
    """ENC_RL/ENC_RR: both encoders in one 12-byte CAN FD frame, bit for bit as the DBC says."""
    msg = codec.encode(EncoderFrame('rear_right', 0xA, 0xABCDE, -2, 0x12345, 0x7FFF,
                                    motor_encoder_error=False, load_encoder_error=True))
    word = int.from_bytes(msg.data, 'little')
    assert msg.arbitration_id == 0x112 and len(msg.data) == 12
    assert (word >> 8) & 0xF == 0xA and (word >> 12) & 1 == 0 and (word >> 13) & 1 == 1
    assert (word >> 16) & 0xFFFFF == 0xABCDE and (word >> 36) & 0xFFFF == 0xFFFE
    assert (word >> 52) & 0xFFFFF == 0x12345 and (word >> 72) & 0xFFFF == 0x7FFF
    assert word >> 88 == 0 and (word >> 14) & 0x3 == 0
    assert codec.is_fd(0x110) and codec.bitrate_switch(0x112)
    assert not codec.is_fd(0x100) and not codec.bitrate_switch(0x120)


@pytest.mark.parametrize('torque_nm', [12.345, -0.004, 99.999, -64.005, 1e-9])
def test_torque_quantised_to_half_lsb(codec, torque_nm):
    msg = codec.encode(TorqueCommandFrame('rear_left', 0, torque_nm, True))
    back = codec.decode(msg).torque_nm
    assert abs(back - torque_nm) <= TORQUE_LSB_NM / 2 + 1e-12
    assert abs(back / TORQUE_LSB_NM - round(back / TORQUE_LSB_NM)) < 1e-9


def test_every_dbc_frame_is_used(codec):
    names = {m.name for m in codec._db.messages}
    ids = {m.frame_id for m in codec._db.messages}
    assert len(names) == 6 and all(codec.knows(i) for i in ids)
    assert set(codec.ids(FrameKind.ENCODER)) == {0x110, 0x112}
    assert not codec.knows(0x111) and not codec.knows(0x113)     # the retired classic frames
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
    EncoderFrame('rear_left', 0, 1 << 20, 0, 0, 0),
    EncoderFrame('rear_left', 0, 0, 40000, 0, 0),
    EncoderFrame('rear_left', 0, 0, 0, -1, 0),
    EncoderFrame('rear_left', 0, 0, 0, 0, -32769),
    EncoderFrame('front_left', 0, 0, 0, 0, 0),
], ids=repr)
def test_encode_rejects_bad_values(codec, bad):
    with pytest.raises(EncodeError):
        codec.encode(bad)


def _good(codec, counter=5):
    return codec.encode(EncoderFrame('rear_right', counter, 654321, -3, 123, 4))


def _fd(aid, data):
    return can.Message(arbitration_id=aid, is_extended_id=False, is_fd=True,
                       bitrate_switch=True, data=data)


@pytest.mark.parametrize('byte', range(12))
@pytest.mark.parametrize('bit', [0, 3, 7])
def test_any_single_bit_flip_fails_the_crc(codec, byte, bit):
    """Every byte of the FD frame is covered (bytes 1..11; 11 is the padding)."""
    msg = _good(codec)
    data = bytearray(msg.data)
    data[byte] ^= 1 << bit
    with pytest.raises(ChecksumError):
        codec.decode(_fd(msg.arbitration_id, data))


@pytest.mark.parametrize('length', [0, 1, 7, 8, 16, 64])
def test_wrong_dlc_rejected(codec, length):
    """An FD encoder frame of any valid FD length but 12 (7: the old classic length)."""
    msg = _good(codec)
    data = (bytes(msg.data) + bytes(64))[:length]
    if length > 1:
        data = bytes([checksum(msg.arbitration_id, data[1:])]) + data[1:]   # CRC of its bytes
    with pytest.raises(DlcError):
        codec.decode(_fd(msg.arbitration_id, data))


@pytest.mark.parametrize('length', [0, 3, 5, 8])
def test_wrong_dlc_of_a_classic_frame_rejected(codec, length):
    msg = codec.encode(TorqueCommandFrame('rear_left', 2, 1.5, True))
    data = (bytes(msg.data) + bytes(8))[:length]
    with pytest.raises(DlcError):
        codec.decode(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                 data=data))


def test_classic_frame_on_an_fd_identifier_and_vice_versa_rejected(codec):
    """The same bytes (right DLC, right CRC) in the other frame format: only the format rule
    rejects them, and the receiver counts them as FrameFormatError."""
    enc = _good(codec)
    as_classic = can.Message(arbitration_id=enc.arbitration_id, is_extended_id=False,
                             is_fd=False, data=enc.data)
    cmd = codec.encode(TorqueCommandFrame('rear_left', 2, 1.5, True))
    status = codec.encode(InverterStatusFrame('rear_right', 1, InverterState.RUNNING,
                                              InverterFault.NONE, 3.0))
    for msg in (as_classic, _fd(cmd.arbitration_id, cmd.data),
                _fd(status.arbitration_id, status.data)):
        with pytest.raises(FrameFormatError, match='expected'):
            codec.decode(msg)
    rx = FrameReceiver(codec, accept_ids=[enc.arbitration_id, status.arbitration_id])
    assert rx.receive(as_classic) is None
    assert rx.receive(_fd(status.arbitration_id, status.data)) is None
    assert rx.counts['FrameFormatError'] == 2 and rx.errors() == 2
    assert isinstance(rx.receive(enc), EncoderFrame) and isinstance(rx.receive(status),
                                                                    InverterStatusFrame)
    # the bit rate switch is the sender's bit timing, not the frame's content: not checked
    no_brs = can.Message(arbitration_id=enc.arbitration_id, is_extended_id=False, is_fd=True,
                         bitrate_switch=False, data=enc.data)
    assert codec.decode(no_brs) == codec.decode(enc)


def test_wrong_format_and_unknown_id_rejected(codec):
    msg = _good(codec)
    for kwargs in ({'is_extended_id': True}, {'is_remote_frame': True, 'data': None},
                   {'is_fd': False}, {'is_error_frame': True}):
        args = {'arbitration_id': msg.arbitration_id, 'is_extended_id': False, 'is_fd': True,
                'data': msg.data, **kwargs}
        with pytest.raises(FrameFormatError):
            codec.decode(can.Message(**args))
    with pytest.raises(UnknownFrameError):
        codec.decode(_fd(0x7FF, msg.data))
    with pytest.raises(UnknownFrameError):                  # a retired classic encoder frame
        codec.decode(can.Message(arbitration_id=0x111, is_extended_id=False, data=bytes(7)))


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
    enc_id = codec.arbitration_id(FrameKind.ENCODER, 'rear_left')
    rx = FrameReceiver(codec, accept_ids=[enc_id])
    tx = AliveCounters()

    def enc(counter=None):
        c = tx.next(enc_id) if counter is None else counter
        return codec.encode(EncoderFrame('rear_left', c, 1000, 2, 50, 0))

    assert isinstance(rx.receive(enc()), EncoderFrame)       # counter 0
    bad_crc = enc()                                           # counter 1, corrupted
    data = bytearray(bad_crc.data)
    data[3] ^= 0x10
    assert rx.receive(_fd(enc_id, data)) is None
    assert rx.receive(enc()) is None                          # counter 2 after 0: jump
    assert isinstance(rx.receive(enc()), EncoderFrame)        # counter 3: in sequence again
    assert rx.receive(enc(counter=3)) is None                 # repeated
    assert rx.receive(_fd(enc_id, bytes(3))) is None                 # DLC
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
    """Back to back over python-can's virtual bus opened as every rgiwm bus is (CAN FD)."""
    kwargs = bus_kwargs(BusParams('virtual', 'rgiwm_codec_test', 0))
    with can.Bus(**kwargs) as a, can.Bus(**kwargs) as b:
        assert a.protocol is can.CanProtocol.CAN_FD
        frames = _frames()
        for frame in frames:
            a.send(codec.encode(frame))
        got = []
        while (msg := b.recv(timeout=0.5)) is not None and len(got) < len(frames):
            got.append(codec.decode(msg))
    assert got == frames


def test_every_bus_is_opened_can_fd_capable():
    assert bus_kwargs(BusParams('socketcan', 'can0', 1_000_000)) == {
        'interface': 'socketcan', 'channel': 'can0', 'fd': True, 'bitrate': 1_000_000}
    assert bus_kwargs(BusParams('udp_multicast', '239.74.163.2', 0))['fd'] is True
    assert bus_kwargs(BusParams('virtual', 'x', 0))['protocol'] is can.CanProtocol.CAN_FD

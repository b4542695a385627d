"""CAN codec of the RG-IWM frames: DBC in (cantools), ``can.Message`` out, and back.

No ROS import. The frame layout lives in ``config/rgiwm.dbc`` (see docs/can.md); this module adds
what a DBC cannot say:

- the end-to-end protection: byte 0 of every frame is a CRC-8 SAE J1850 (``crccheck``'s
  ``Crc8SaeJ1850``: polynomial 0x1D, init 0xFF, xor-out 0xFF) over the 16-bit data ID (the frame
  identifier, low byte first) followed by the payload bytes 1..DLC-1, in the manner of AUTOSAR
  E2E profile 1; bits 8..11 are an alive counter that advances by one (mod 16) per frame of an
  identifier;
- the frame format of each identifier, from the DBC: the encoder frames are CAN FD frames
  (``VFrameFormat`` ``StandardCAN_FD``, sent with the bit rate switch when ``CANFD_BRS`` is 1),
  the torque commands and the status frames classic CAN frames;
- validation on receive: frame format (an FD frame exactly on the FD identifiers, a classic
  frame exactly on the classic ones), DLC, CRC, alive-counter sequence, signal values
  (``FrameCodec.decode`` + ``SequenceChecker``, combined and counted by ``FrameReceiver``);
- encoder angles: counts <-> rad (2^20 counts per revolution) and the unwrapping of the 16-bit
  multi-turn counter (``MultiTurnUnwrapper``).

Frames are named ``ENC_<WHEEL>``, ``INV_<WHEEL>_TorqueCommand`` and ``INV_<WHEEL>_Status`` in the
DBC, with ``WHEEL_CODES`` mapping the ROS wheel names to the two-letter codes
(``rear_left`` -> ``RL``). One ``ENC_<WHEEL>`` frame carries both encoders of the wheel (motor
side and load side) of one sample.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import math
from pathlib import Path
from collections.abc import Iterable

import can
import cantools
from crccheck.crc import Crc8SaeJ1850

from rgiwm_common.contract import WHEELS as CONTRACT_WHEELS

from rgiwm_can_bridge.errors import (ChecksumError, CodecError, CounterJumpError, DlcError,
                                     EncodeError, FrameFormatError, RepeatedCounterError,
                                     SignalValueError, UnknownFrameError)

__all__ = [
    'WHEEL_CODES', 'WHEELS', 'COUNTS_PER_REV', 'RAD_PER_COUNT', 'ALIVE_COUNTER_MODULUS',
    'MULTI_TURN_MODULUS', 'TORQUE_LSB_NM', 'FrameKind', 'InverterState', 'InverterFault',
    'EncoderFrame', 'TorqueCommandFrame', 'InverterStatusFrame', 'Frame', 'default_dbc_path',
    'checksum', 'FrameCodec', 'SequenceChecker', 'AliveCounters', 'FrameReceiver',
    'angle_to_counts', 'split_counts', 'join_counts', 'counts_to_angle_rad',
    'MultiTurnUnwrapper', 'warm_up',
]

#: ROS wheel name -> the code used in the DBC frame names.
WHEEL_CODES: dict[str, str] = {'rear_left': 'RL', 'rear_right': 'RR'}
#: The wheels of the car, in the order of every two-element array of the project (the
#: contract's, re-exported).
WHEELS: tuple[str, ...] = CONTRACT_WHEELS
#: Encoder resolution: 20 bit per revolution.
COUNTS_PER_REV: int = 1 << 20
#: One encoder count in rad (2 pi / 2^20 = 5.99 urad).
RAD_PER_COUNT: float = 2.0 * math.pi / COUNTS_PER_REV
#: The alive counter is 4 bit wide: 0..15.
ALIVE_COUNTER_MODULUS: int = 16
#: The multi-turn counter is a signed 16-bit number of revolutions.
MULTI_TURN_MODULUS: int = 1 << 16
#: Resolution of TorqueCommand and ActualTorque, N m per bit.
TORQUE_LSB_NM: float = 0.01


class FrameKind(str, enum.Enum):
    """The three kinds of frame, named by their DBC prefix."""

    ENCODER = 'ENC'
    TORQUE_COMMAND = 'INV_TorqueCommand'
    INVERTER_STATUS = 'INV_Status'


class InverterState(enum.IntEnum):
    """``State`` of ``INV_<W>_Status`` (DBC value table)."""

    STANDBY = 0   #: not enabled, zero torque
    RUNNING = 1   #: applies the commanded torque
    FAULT = 2     #: zero torque until the fault clears (see ``FaultCode``)


class InverterFault(enum.IntEnum):
    """``FaultCode`` of ``INV_<W>_Status`` (DBC value table)."""

    NONE = 0
    COMMAND_TIMEOUT = 1   #: no valid torque command within the inverter's own timeout
    COMMAND_CORRUPT = 2   #: torque command with a bad CRC, DLC or alive counter
    TORQUE_LIMIT = 3      #: torque command beyond the inverter's limit


@dataclasses.dataclass(frozen=True)
class EncoderFrame:
    """``ENC_<W>`` (CAN FD): both encoder readings of one wheel at one sample instant.

    The motor side is before the gear, the load side after it. Each angle is
    ``(multi_turn_count * 2^20 + single_turn_count) * RAD_PER_COUNT`` rad.
    """

    wheel: str
    alive_counter: int
    motor_single_turn_count: int   #: 0 .. 2^20 - 1, counts within the revolution
    motor_multi_turn_count: int    #: -32768 .. 32767, revolutions (wraps)
    load_single_turn_count: int    #: 0 .. 2^20 - 1, counts within the revolution
    load_multi_turn_count: int     #: -32768 .. 32767, revolutions (wraps)
    motor_encoder_error: bool = False   #: the motor-side encoder flags its reading invalid
    load_encoder_error: bool = False    #: the load-side encoder flags its reading invalid


@dataclasses.dataclass(frozen=True)
class TorqueCommandFrame:
    """``INV_<W>_TorqueCommand``: motor torque to the inverter, N m (0.01 N m per bit)."""

    wheel: str
    alive_counter: int
    torque_nm: float
    enable: bool


@dataclasses.dataclass(frozen=True)
class InverterStatusFrame:
    """``INV_<W>_Status``: the inverter's state, fault code and applied torque (N m)."""

    wheel: str
    alive_counter: int
    state: InverterState
    fault: InverterFault
    actual_torque_nm: float


Frame = EncoderFrame | TorqueCommandFrame | InverterStatusFrame

_Key = tuple[FrameKind, str]


def default_dbc_path() -> Path:
    """Return the path of ``rgiwm.dbc``: the source tree's ``config/`` or the install's share.

    Raises FileNotFoundError when neither exists.
    """
    here = Path(__file__).resolve()
    candidates = [
        here.parents[1] / 'config' / 'rgiwm.dbc',                      # source / symlink install
        here.parents[4] / 'share' / 'rgiwm_can_bridge' / 'config' / 'rgiwm.dbc',  # plain install
    ]
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError('rgiwm.dbc not found in ' + ', '.join(str(p) for p in candidates))


def _crc8_table(poly: int = 0x1D) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: CRC-8 SAE J1850 (poly 0x1D) one byte at a time: the same CRC as crccheck's Crc8SaeJ1850
#: (tested on every byte and random data), ~30x faster; it runs for every frame at 1 kHz.
_CRC8_TABLE = _crc8_table()


def checksum(arbitration_id: int, payload: bytes) -> int:
    """CRC-8 SAE J1850 over the 16-bit data ID (= ``arbitration_id``, low byte first) + payload.

    ``payload`` is the frame's data without byte 0 (which holds the CRC). Init 0xFF, xor-out
    0xFF; equal to ``crccheck.crc.Crc8SaeJ1850.calc(data_id + payload)``.
    """
    table = _CRC8_TABLE
    crc = table[0xFF ^ (arbitration_id & 0xFF)]
    crc = table[crc ^ ((arbitration_id >> 8) & 0xFF)]
    for b in payload:
        crc = table[crc ^ b]
    return crc ^ 0xFF


def checksum_reference(arbitration_id: int, payload: bytes) -> int:
    """:func:`checksum` computed by crccheck (the reference the tests compare with)."""
    data_id = bytes((arbitration_id & 0xFF, (arbitration_id >> 8) & 0xFF))
    return int(Crc8SaeJ1850.calc(data_id + bytes(payload)))


def _bit_rate_switch(db: cantools.database.Database, msg: cantools.database.Message) -> bool:
    """The DBC's ``CANFD_BRS`` of an FD frame (Vector's convention; cantools reads it as a plain
    attribute, not into the Message): 1 = the data phase at the data bit rate. The frame's own
    value, else the attribute definition's default; False for a classic frame or a DBC
    without the attribute."""
    if not msg.is_fd:
        return False
    attr = msg.dbc.attributes.get('CANFD_BRS') if msg.dbc is not None else None
    if attr is not None:
        return str(attr.value) == '1'
    definition = db.dbc.attribute_definitions.get('CANFD_BRS') if db.dbc is not None else None
    return definition is not None and str(definition.default_value) == '1'


def _message_name(kind: FrameKind, wheel: str) -> str:
    code = WHEEL_CODES[wheel]
    if kind is FrameKind.ENCODER:
        return f'ENC_{code}'
    if kind is FrameKind.TORQUE_COMMAND:
        return f'INV_{code}_TorqueCommand'
    return f'INV_{code}_Status'


class _LittleEndianLayout:
    """The signals of one DBC message, packed and unpacked without cantools' generic codec.

    Built from the DBC (start bit, length, sign, scale, offset, range of every signal), so the
    layout still lives in the DBC only; used when every signal is a little-endian integer
    signal (else ValueError, and FrameCodec keeps cantools for that message). Scaling uses
    cantools' own conversion objects and the same range check as cantools' strict encode, so
    the bytes and values are identical (tested against cantools for every frame); it is ~4x
    faster, and it runs for every frame at 1 kHz.
    """

    def __init__(self, msg: cantools.database.Message) -> None:
        self.name = msg.name
        self.length = int(msg.length)
        self.signals = []
        for sig in msg.signals:
            if sig.byte_order != 'little_endian' or sig.is_float or sig.multiplexer_ids \
                    or sig.is_multiplexer:
                raise ValueError(f'{msg.name}.{sig.name}: not a little-endian integer signal')
            self.signals.append((sig.name, int(sig.start), int(sig.length), bool(sig.is_signed),
                                 sig.conversion, sig.minimum, sig.maximum,
                                 sig.scale == 1 and sig.offset == 0))

    def encode(self, values: dict) -> bytearray:
        """Bytes of the message; raises cantools' EncodeError like a strict cantools encode."""
        word = 0
        for name, start, length, signed, conv, lo, hi, unit in self.signals:
            value = values[name]
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                raise cantools.database.EncodeError(
                    f'Expected signal "{name}" value greater than or equal to {lo} and less '
                    f'than or equal to {hi} in message "{self.name}", but got {value}.')
            raw = int(value) if unit and isinstance(value, int) else \
                int(conv.numeric_scaled_to_raw(value))
            mask = (1 << length) - 1
            if not (-(1 << (length - 1)) <= raw < (1 << (length - 1)) if signed
                    else 0 <= raw <= mask):
                raise cantools.database.EncodeError(f'{self.name}.{name}: raw {raw} out of range')
            word |= (raw & mask) << start
        return bytearray(word.to_bytes(self.length, 'little'))

    def decode(self, data: bytes) -> dict:
        """Physical values of every signal (cantools' decode, scaling on, no choices)."""
        word = int.from_bytes(data, 'little')
        out = {}
        for name, start, length, signed, conv, _, _, unit in self.signals:
            raw = (word >> start) & ((1 << length) - 1)
            if signed and raw >> (length - 1):
                raw -= 1 << length
            out[name] = raw if unit else conv.raw_to_scaled(raw, decode_choices=False)
        return out


class FrameCodec:
    """Stateless encode/decode of every frame of the DBC, with CRC and DLC checks.

    Raises CodecError (from ``__init__``) when the DBC cannot be read or lacks a frame of one of
    ``wheels``.
    """

    def __init__(self, dbc_path: str | Path | None = None,
                 wheels: Iterable[str] = WHEELS) -> None:
        path = Path(dbc_path) if dbc_path else default_dbc_path()
        try:
            self._db = cantools.database.load_file(str(path), strict=True)
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as err:
            raise CodecError(f'{path}: cannot load the DBC: {err}') from err
        self.dbc_path = path
        self.wheels: tuple[str, ...] = tuple(wheels)
        self._by_key: dict[_Key, cantools.database.Message] = {}
        self._by_id: dict[int, tuple[_Key, cantools.database.Message]] = {}
        self._fast: dict[int, _LittleEndianLayout] = {}
        #: identifier -> (is_fd, bitrate_switch): the frame format every frame is sent in and
        #: the only one accepted on receive
        self._format: dict[int, tuple[bool, bool]] = {}
        for wheel in self.wheels:
            if wheel not in WHEEL_CODES:
                raise CodecError(f'unknown wheel {wheel!r} (known: {", ".join(WHEEL_CODES)})')
            for key in ((FrameKind.ENCODER, wheel),
                        (FrameKind.TORQUE_COMMAND, wheel),
                        (FrameKind.INVERTER_STATUS, wheel)):
                name = _message_name(*key)
                try:
                    msg = self._db.get_message_by_name(name)
                except KeyError as err:
                    raise CodecError(f'{path}: frame {name} is missing') from err
                if msg.is_extended_frame or msg.length < 2:
                    raise CodecError(f'{path}: frame {name} must be a standard frame of >= 2 B')
                if msg.length > 8 and not msg.is_fd:
                    raise CodecError(f'{path}: frame {name} has {msg.length} B: more than a '
                                     f'classic frame carries (VFrameFormat StandardCAN_FD?)')
                self._by_key[key] = msg
                self._by_id[msg.frame_id] = (key, msg)
                self._format[msg.frame_id] = (bool(msg.is_fd), _bit_rate_switch(self._db, msg))
                try:
                    self._fast[msg.frame_id] = _LittleEndianLayout(msg)
                except ValueError:
                    pass                       # cantools' own codec for this one

    # -- identifiers -----------------------------------------------------------------------
    def arbitration_id(self, kind: FrameKind, wheel: str) -> int:
        """The 11-bit identifier of a frame."""
        return int(self._by_key[(kind, wheel)].frame_id)

    def ids(self, kind: FrameKind) -> tuple[int, ...]:
        """The identifiers of every frame of ``kind``, all wheels."""
        return tuple(m.frame_id for k, m in self._by_key.items() if k[0] is kind)

    def knows(self, arbitration_id: int) -> bool:
        """True when ``arbitration_id`` is one of the codec's frames."""
        return arbitration_id in self._by_id

    def dlc(self, arbitration_id: int) -> int:
        """The DBC's data length of a frame, bytes."""
        return int(self._by_id[arbitration_id][1].length)

    def is_fd(self, arbitration_id: int) -> bool:
        """True for a CAN FD frame (DBC ``VFrameFormat`` ``StandardCAN_FD``)."""
        return self._format[arbitration_id][0]

    def bitrate_switch(self, arbitration_id: int) -> bool:
        """True for an FD frame sent with the bit rate switch (DBC ``CANFD_BRS`` 1)."""
        return self._format[arbitration_id][1]

    def cycle_time_s(self, arbitration_id: int) -> float | None:
        """The DBC's ``GenMsgCycleTime`` of a frame, s (None if not given)."""
        ms = self._by_id[arbitration_id][1].cycle_time
        return None if not ms else ms / 1000.0

    # -- encode ----------------------------------------------------------------------------
    def encode(self, frame: Frame) -> can.Message:
        """Encode ``frame`` into a CAN data frame with its CRC in byte 0: a CAN FD frame
        (with the bit rate switch the DBC gives) for an FD identifier, else a classic frame.

        Raises EncodeError for an alive counter outside 0..15, a non-finite torque, a value
        outside its signal's range or an unknown wheel.
        """
        if not 0 <= frame.alive_counter < ALIVE_COUNTER_MODULUS:
            raise EncodeError(f'alive counter {frame.alive_counter} outside 0..15')
        if isinstance(frame, EncoderFrame):
            key: _Key = (FrameKind.ENCODER, frame.wheel)
            signals = {'CRC': 0, 'AliveCounter': frame.alive_counter,
                       'MotorEncoderError': int(frame.motor_encoder_error),
                       'LoadEncoderError': int(frame.load_encoder_error),
                       'MotorSingleTurnCount': frame.motor_single_turn_count,
                       'MotorMultiTurnCount': frame.motor_multi_turn_count,
                       'LoadSingleTurnCount': frame.load_single_turn_count,
                       'LoadMultiTurnCount': frame.load_multi_turn_count}
        elif isinstance(frame, TorqueCommandFrame):
            key = (FrameKind.TORQUE_COMMAND, frame.wheel)
            if not math.isfinite(frame.torque_nm):
                raise EncodeError(f'{frame.wheel}: non-finite torque {frame.torque_nm!r}')
            signals = {'CRC': 0, 'AliveCounter': frame.alive_counter,
                       'Enable': int(frame.enable), 'TorqueCommand': frame.torque_nm}
        elif isinstance(frame, InverterStatusFrame):
            key = (FrameKind.INVERTER_STATUS, frame.wheel)
            if not math.isfinite(frame.actual_torque_nm):
                raise EncodeError(f'{frame.wheel}: non-finite torque {frame.actual_torque_nm!r}')
            signals = {'CRC': 0, 'AliveCounter': frame.alive_counter,
                       'State': int(frame.state), 'FaultCode': int(frame.fault),
                       'ActualTorque': frame.actual_torque_nm}
        else:
            raise EncodeError(f'not a frame: {frame!r}')
        try:
            msg = self._by_key[key]
        except KeyError as err:
            raise EncodeError(f'no frame for wheel {frame.wheel!r}') from err
        try:
            fast = self._fast.get(msg.frame_id)
            data = fast.encode(signals) if fast is not None else \
                bytearray(msg.encode(signals, scaling=True, padding=False, strict=True))
        except (cantools.database.EncodeError, ValueError, OverflowError) as err:
            raise EncodeError(f'{msg.name}: {err}', msg.frame_id) from err
        data[0] = checksum(msg.frame_id, data[1:])
        is_fd, brs = self._format[msg.frame_id]
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=data,
                           is_fd=is_fd, bitrate_switch=brs)

    # -- decode ----------------------------------------------------------------------------
    def decode(self, message: can.Message) -> Frame:
        """Decode a received frame after checking format, DLC and CRC (not the sequence).

        The format: a standard-ID data frame, CAN FD exactly when the DBC's frame is (a classic
        frame on an FD identifier, or an FD frame on a classic one, is a FrameFormatError; the
        bit rate switch is the sender's bit timing, not checked). Raises FrameFormatError,
        UnknownFrameError, DlcError, ChecksumError or SignalValueError (all CodecError).
        """
        aid = message.arbitration_id
        if message.is_error_frame or message.is_remote_frame or message.is_extended_id:
            raise FrameFormatError('not a standard-ID data frame', aid)
        try:
            key, msg = self._by_id[aid]
        except KeyError as err:
            raise UnknownFrameError('identifier not in the DBC', aid) from err
        if bool(message.is_fd) != self._format[aid][0]:
            raise FrameFormatError(f'{msg.name}: a {"CAN FD" if message.is_fd else "classic"} '
                                   f'frame (expected {"CAN FD" if msg.is_fd else "classic"})',
                                   aid)
        data = bytes(message.data)
        if message.dlc != msg.length or len(data) != msg.length:
            raise DlcError(f'{msg.name}: DLC {message.dlc} (expected {msg.length})', aid)
        want = checksum(aid, data[1:])
        if data[0] != want:
            raise ChecksumError(f'{msg.name}: CRC 0x{data[0]:02X} (expected 0x{want:02X})', aid)
        try:
            fast = self._fast.get(aid)
            sig = fast.decode(data) if fast is not None else \
                msg.decode(data, decode_choices=False, scaling=True)
        except (cantools.database.DecodeError, ValueError) as err:
            raise SignalValueError(f'{msg.name}: {err}', aid) from err
        kind, wheel = key
        counter = int(sig['AliveCounter'])
        if kind is FrameKind.ENCODER:
            return EncoderFrame(wheel=wheel, alive_counter=counter,
                                motor_single_turn_count=int(sig['MotorSingleTurnCount']),
                                motor_multi_turn_count=int(sig['MotorMultiTurnCount']),
                                load_single_turn_count=int(sig['LoadSingleTurnCount']),
                                load_multi_turn_count=int(sig['LoadMultiTurnCount']),
                                motor_encoder_error=bool(sig['MotorEncoderError']),
                                load_encoder_error=bool(sig['LoadEncoderError']))
        if kind is FrameKind.TORQUE_COMMAND:
            return TorqueCommandFrame(wheel=wheel, alive_counter=counter,
                                      torque_nm=float(sig['TorqueCommand']),
                                      enable=bool(sig['Enable']))
        try:
            state = InverterState(int(sig['State']))
            fault = InverterFault(int(sig['FaultCode']))
        except ValueError as err:
            raise SignalValueError(f'{msg.name}: {err}', aid) from err
        return InverterStatusFrame(wheel=wheel, alive_counter=counter, state=state,
                                   fault=fault, actual_torque_nm=float(sig['ActualTorque']))


class SequenceChecker:
    """Alive-counter sequence per identifier, as an E2E receiver checks it.

    ``check`` returns the number of frames lost before this one (0 normally); it raises
    RepeatedCounterError when the counter did not advance (state kept) and CounterJumpError when
    it advanced by more than ``max_delta`` (state resynchronised to this frame, so the next frame
    in sequence is accepted again). The first frame of an identifier is always accepted.
    """

    def __init__(self, max_delta: int = 1) -> None:
        if not 1 <= max_delta < ALIVE_COUNTER_MODULUS:
            raise ValueError(f'max_delta must be 1..{ALIVE_COUNTER_MODULUS - 1}, got {max_delta}')
        self.max_delta = max_delta
        self._last: dict[int, int] = {}

    def check(self, arbitration_id: int, counter: int) -> int:
        last = self._last.get(arbitration_id)
        if last is None:
            self._last[arbitration_id] = counter
            return 0
        delta = (counter - last) % ALIVE_COUNTER_MODULUS
        if delta == 0:
            raise RepeatedCounterError(f'alive counter repeated ({counter})', arbitration_id)
        self._last[arbitration_id] = counter
        if delta > self.max_delta:
            raise CounterJumpError(f'alive counter jumped {last} -> {counter}', arbitration_id)
        return delta - 1

    def reset(self, arbitration_id: int | None = None) -> None:
        """Forget the sequence of one identifier (or of all)."""
        if arbitration_id is None:
            self._last.clear()
        else:
            self._last.pop(arbitration_id, None)


class AliveCounters:
    """Sender side: the next alive counter of each identifier, 0, 1, ..., 15, 0, ..."""

    def __init__(self) -> None:
        self._next: dict[int, int] = {}

    def next(self, arbitration_id: int) -> int:
        value = self._next.get(arbitration_id, 0)
        self._next[arbitration_id] = (value + 1) % ALIVE_COUNTER_MODULUS
        return value


class FrameReceiver:
    """Decode + sequence check of received frames, counting every outcome; never raises.

    ``accept_ids``: identifiers this receiver uses; other DBC frames (for example its own
    transmissions seen on a loopback bus) are counted as ``ignored`` and dropped silently.
    ``counts`` keys: ``rx`` (every frame seen), ``accepted``, ``ignored``, ``lost_frames`` (sum of
    gaps that were within ``max_counter_delta``) and one key per CodecError class name
    (``ChecksumError``, ``DlcError``, ``CounterJumpError``, ...). ``last_error`` keeps the latest.
    """

    def __init__(self, codec: FrameCodec, accept_ids: Iterable[int] | None = None,
                 max_counter_delta: int = 1) -> None:
        self.codec = codec
        self.accept_ids = frozenset(accept_ids) if accept_ids is not None else None
        self.sequence = SequenceChecker(max_counter_delta)
        self.counts: collections.Counter[str] = collections.Counter()
        self.last_error: CodecError | None = None

    def receive(self, message: can.Message) -> Frame | None:
        """Return the decoded frame, or None when it was dropped (and counted)."""
        self.counts['rx'] += 1
        aid = message.arbitration_id
        if self.accept_ids is not None and aid not in self.accept_ids \
                and self.codec.knows(aid) and not message.is_error_frame:
            self.counts['ignored'] += 1          # a DBC frame for someone else: not decoded
            return None
        try:
            frame = self.codec.decode(message)
            if self.accept_ids is not None and aid not in self.accept_ids:
                raise UnknownFrameError('identifier not received here', aid)
            self.counts['lost_frames'] += self.sequence.check(aid, frame.alive_counter)
        except CodecError as err:
            self.counts[type(err).__name__] += 1
            self.last_error = err
            return None
        self.counts['accepted'] += 1
        return frame

    def errors(self) -> int:
        """Frames dropped for any CodecError so far."""
        return self.counts['rx'] - self.counts['accepted'] - self.counts['ignored']


# -- angles ----------------------------------------------------------------------------------
def angle_to_counts(theta_rad: float) -> int:
    """Angle in rad -> total encoder counts (nearest count; exact for quantised angles).

    Raises EncodeError for a non-finite angle.
    """
    if not math.isfinite(theta_rad):
        raise EncodeError(f'non-finite angle {theta_rad!r}')
    return int(round(theta_rad / RAD_PER_COUNT))


def split_counts(total_counts: int) -> tuple[int, int]:
    """Total counts -> (multi_turn_count wrapped to -32768..32767, single_turn_count 0..2^20-1)."""
    turns, single = divmod(total_counts, COUNTS_PER_REV)
    half = MULTI_TURN_MODULUS // 2
    return (turns + half) % MULTI_TURN_MODULUS - half, single


def join_counts(multi_turn_count: int, single_turn_count: int) -> int:
    """(revolutions, counts within the revolution) -> total counts (no unwrapping)."""
    return multi_turn_count * COUNTS_PER_REV + single_turn_count


def counts_to_angle_rad(total_counts: int) -> float:
    """Total encoder counts -> angle in rad (``total_counts * RAD_PER_COUNT``)."""
    return total_counts * RAD_PER_COUNT


class MultiTurnUnwrapper:
    """Unwraps the 16-bit multi-turn counter of one encoder into unbounded total counts.

    The first reading is taken as it is (signed revolutions); afterwards each change of the
    counter is taken as the shortest way round mod 2^16, so the angle is continuous through the
    wrap 32767 -> -32768 in either direction (as long as the shaft turns less than 32768
    revolutions between two readings, which at 1 kHz is never).
    """

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._turns = 0

    def update(self, multi_turn_count: int, single_turn_count: int) -> int:
        """Feed one reading; return its total counts (revolutions * 2^20 + counts)."""
        if self._last_raw is None:
            self._turns = multi_turn_count
        else:
            half = MULTI_TURN_MODULUS // 2
            delta = (multi_turn_count - self._last_raw + half) % MULTI_TURN_MODULUS - half
            self._turns += delta
        self._last_raw = multi_turn_count
        return self._turns * COUNTS_PER_REV + single_turn_count

    def angle_rad(self, multi_turn_count: int, single_turn_count: int) -> float:
        """``update`` in rad."""
        return counts_to_angle_rad(self.update(multi_turn_count, single_turn_count))


def warm_up(codec: FrameCodec, wheels: Iterable[str]) -> int:
    """Encode and decode every frame kind of ``wheels`` once (encoder, torque command,
    inverter status), through a throw-away FrameReceiver and counters (the caller's counts
    and sequences are untouched), so that no first-time cost (cantools' and the CRC's first
    calls, the frame classes) lands on a node's first frames. Returns the frames decoded."""
    receiver = FrameReceiver(codec)
    frames = []
    for w in wheels:
        frames += [EncoderFrame(w, 0, 1, 0, 2, 0),
                   TorqueCommandFrame(w, 0, 1.0, True), TorqueCommandFrame(w, 1, 0.0, False),
                   InverterStatusFrame(w, 0, InverterState.RUNNING, InverterFault.NONE, 0.0)]
    decoded = 0
    for frame in frames:
        if receiver.receive(codec.encode(frame)) is not None:
            decoded += 1
    return decoded

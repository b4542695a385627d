"""Fixed-layout CDR codec for the per-step messages (no ROS import).

The 1 kHz messages of the contract (docs/topics.md) have a layout that never changes within a
run: the joint names, the frame id, the sequence lengths and the ``method`` string are fixed by
the wheel and the node. Only the stamp and a few numbers change from step to step. So the whole
serialized message (XCDR1, little endian, with its 4-byte encapsulation header, exactly what
Fast DDS writes for a ROS 2 message and what a ``raw=True`` subscription or a bag holds) can be
compiled once into one :class:`struct.Struct`: the constant parts (encapsulation, string lengths
and characters, sequence counts) as byte-string items, the alignment padding as pad bytes, the
stamp and the values as numbers. Encoding is then one ``Struct.pack`` (or ``pack_into`` a reused
buffer); decoding one ``unpack_from`` and three comparisons of the constant parts.

The decoder is strict: anything that is not exactly the compiled layout (other encapsulation,
other names, frame id or string, other sequence lengths, a bool byte other than 0/1, a length
outside ``[size, size + trailing_slack]``) gives ``None`` and is never read. The caller then
falls back to the general deserializer (rclpy's ``deserialize_message``), which reads a foreign
message the way every other ROS node would, or rejects it. Padding bytes are never compared
(rclpy's own ``serialize_message`` leaves them uninitialised); the encoder writes them as zeros.
Trailing bytes beyond the message are ignored like Fast CDR ignores them, up to
``trailing_slack`` (default 12: ``serialize_message`` sizes its buffer by an estimate that also
aligns empty double sequences to 8 bytes, up to 4 bytes each, and a JointState has three; a
message it serialized and a node then published as bytes carries them; a message published as
an object arrives with its exact length).

Which messages (factories below; every one round-trip-tested against rclpy's serializer in
rgiwm_common/test/test_cdr.py):

- ``sensor_msgs/JointState`` encoders: values ``position[0..n)``; :func:`joint_state`
  (``position=n``), :func:`encoder_codec`;
- ``sensor_msgs/JointState`` command: ``effort[0..n)``; :func:`joint_state` (``effort=n``),
  :func:`command_codec`;
- ``rgiwm_interfaces/WheelGroundTruth``: every field after the header (.msg order);
  :func:`wheel_ground_truth`;
- ``rgiwm_interfaces/WheelControllerState``: every numeric field after ``method``;
  :func:`wheel_controller_state`;
- ``geometry_msgs/TwistStamped``: ``twist.linear.x .. twist.angular.z``; :func:`twist_stamped`;
- ``rosgraph_msgs/Clock``: none (the stamp is the clock); :func:`clock`;
- ``rgiwm_interfaces/WheelGroundTruthArray`` and ``WheelControllerStateArray`` (``samples``, a
  sequence of the element above: the recorder-only topics, ``recorder_batch_steps`` samples per
  message): :class:`ArrayCodec`, :func:`wheel_ground_truth_array`,
  :func:`wheel_controller_state_array`. The layout of N samples differs from N+1's only by
  more of the same element, but the element's alignment padding depends on where it starts (an
  8-byte double after a 4-byte string tail), so one ``struct.Struct`` is compiled per sample
  count, when first used, and cached.

Stamps are integer nanoseconds (``sec * 1e9 + nanosec``, like
:func:`rgiwm_common.contract.stamp_ns`); ``sec`` is an int32 on the wire, so the encoder takes
stamps in ``[-2**31 s, 2**31 s)`` and raises ValueError outside.

A message definition that changes (a field added to a .msg) changes the layout: the factories
take the field list as ``fields`` (``Msg.get_fields_and_field_types()`` of the rclpy class in a
node, so the codec follows the .msg), and the declared defaults here are checked against the
.msg files by the tests.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping, Sequence

from rgiwm_common.contract import NS_PER_S, encoder_joints, motor_joint

__all__ = [
    'ENCAPSULATION_CDR_LE', 'DEFAULT_TRAILING_SLACK', 'CdrLayoutError', 'FixedCodec',
    'joint_state', 'encoder_codec', 'command_codec', 'wheel_ground_truth',
    'wheel_controller_state', 'twist_stamped', 'clock', 'struct_codec',
    'WHEEL_GROUND_TRUTH_FIELDS', 'WHEEL_CONTROLLER_STATE_FIELDS', 'TWIST_STAMPED_FIELDS',
    'CLOCK_FIELDS', 'GROUND_TRUTH_VALUES', 'CONTROLLER_STATE_VALUES', 'TWIST_VALUES',
    'checked_order', 'ArrayCodec', 'wheel_ground_truth_array', 'wheel_controller_state_array',
    'MAX_ARRAY_SAMPLES',
]

#: The 4-byte encapsulation header of XCDR1 little endian (CDR_LE), options 0.
ENCAPSULATION_CDR_LE = b'\x00\x01\x00\x00'
#: Trailing bytes beyond the message the decoder accepts (see the module doc).
DEFAULT_TRAILING_SLACK = 12

_SEC_MIN, _SEC_MAX = -2 ** 31, 2 ** 31 - 1

#: Primitive ROS field types -> (struct code, size = alignment in bytes).
_PRIMITIVES: dict[str, tuple[str, int]] = {
    'double': ('d', 8), 'float': ('f', 4),
    'int64': ('q', 8), 'uint64': ('Q', 8), 'int32': ('i', 4), 'uint32': ('I', 4),
    'int16': ('h', 2), 'uint16': ('H', 2), 'int8': ('b', 1), 'uint8': ('B', 1),
    'octet': ('B', 1), 'char': ('B', 1), 'boolean': ('B', 1),
}
#: Nested types the codec expands (field name, type), in definition order.
_NESTED: dict[str, tuple[tuple[str, str], ...]] = {
    'geometry_msgs/Vector3': (('x', 'double'), ('y', 'double'), ('z', 'double')),
    'geometry_msgs/Twist': (('linear', 'geometry_msgs/Vector3'),
                            ('angular', 'geometry_msgs/Vector3')),
}

# The per-step messages as their .msg files define them (rclpy's
# ``Msg.get_fields_and_field_types()``; test_cdr.py checks these against the built interfaces).
#: A message's field list: an ordered mapping or pairs (name, ROS type), e.g.
#: ``Msg.get_fields_and_field_types()``.
Fields = Mapping[str, str] | Iterable[tuple[str, str]]

WHEEL_GROUND_TRUTH_FIELDS: tuple[tuple[str, str], ...] = (
    ('header', 'std_msgs/Header'),
    ('motor_angle_rad', 'double'), ('load_angle_rad', 'double'),
    ('motor_velocity_radps', 'double'), ('load_velocity_radps', 'double'),
    ('torsion_angle_rad', 'double'), ('torsional_velocity_radps', 'double'),
    ('joint_torque_nm', 'double'), ('motor_torque_nm', 'double'), ('slip_ratio', 'double'),
    ('friction_coefficient', 'double'), ('driving_force_n', 'double'),
    ('backlash_width_rad', 'double'), ('contact', 'uint8'),
)
WHEEL_CONTROLLER_STATE_FIELDS: tuple[tuple[str, str], ...] = (
    ('header', 'std_msgs/Header'), ('method', 'string'), ('step', 'uint64'),
    ('reference_nm', 'double'), ('joint_torque_reference_filtered_nm', 'double'),
    ('joint_torque_estimate_nm', 'double'), ('torsional_velocity_feedforward_radps', 'double'),
    ('torsional_velocity_reference_radps', 'double'), ('motor_velocity_reference_radps', 'double'),
    ('motor_velocity_estimate_radps', 'double'), ('load_velocity_estimate_radps', 'double'),
    ('motor_torque_unlimited_nm', 'double'), ('motor_torque_command_nm', 'double'),
    ('limited', 'boolean'),
    # the pre-meshing start: its phase (WheelControllerState.PHASE_*) and its figures
    ('phase', 'uint8'), ('reference_time_s', 'double'), ('torsion_angle_measured_rad', 'double'),
    ('mesh_detected_time_s', 'double'), ('torsion_angle_at_mesh_rad', 'double'),
)
TWIST_STAMPED_FIELDS: tuple[tuple[str, str], ...] = (
    ('header', 'std_msgs/Header'), ('twist', 'geometry_msgs/Twist'))
CLOCK_FIELDS: tuple[tuple[str, str], ...] = (('clock', 'builtin_interfaces/Time'),)

# The order in which the nodes pack each message's values (the positional arguments of
# ``pack`` after the stamp): the declared fields' order. A node checks its codec, built from
# the rclpy class's fields, against these at start-up (:func:`checked_order`), so a .msg that
# changed stops it there instead of misordering values mid-run.
#: WheelGroundTruth after its header (simulator, lab car)
GROUND_TRUTH_VALUES: tuple[str, ...] = tuple(n for n, _ in WHEEL_GROUND_TRUTH_FIELDS[1:])
#: WheelControllerState after ``method`` (controller)
CONTROLLER_STATE_VALUES: tuple[str, ...] = tuple(n for n, _ in WHEEL_CONTROLLER_STATE_FIELDS[2:])
#: TwistStamped after its header (simulator, lab car: the vehicle speed is twist.linear.x)
TWIST_VALUES: tuple[str, ...] = ('twist.linear.x', 'twist.linear.y', 'twist.linear.z',
                                 'twist.angular.x', 'twist.angular.y', 'twist.angular.z')


class CdrLayoutError(ValueError):
    """A layout the fixed codec cannot compile (unsupported type, stamp not first, ...)."""


class _Builder:
    """Lays out one message as segments (constant bytes, padding, variable numbers) with XCDR1
    alignment, relative to the end of the 4-byte encapsulation header."""

    def __init__(self) -> None:
        self.segments: list[tuple] = [('const', ENCAPSULATION_CDR_LE)]
        self.offset = 0               # payload offset (after the encapsulation header)
        self.bools: set[str] = set()  # boolean fields: decoded strictly as 0 or 1

    def align(self, n: int) -> None:
        pad = (-self.offset) % n
        if pad:
            self.segments.append(('pad', pad))
            self.offset += pad

    def const(self, data: bytes) -> None:
        self.segments.append(('const', bytes(data)))
        self.offset += len(data)

    def const_u32(self, value: int) -> None:
        self.align(4)
        self.const(struct.pack('<I', value))

    def const_string(self, value: str) -> None:
        data = value.encode('utf-8')
        if b'\x00' in data:
            raise CdrLayoutError(f'string {value!r}: contains NUL')
        self.const_u32(len(data) + 1)
        self.const(data + b'\x00')

    def var(self, name: str, code: str, size: int) -> None:
        self.align(size)
        self.segments.append(('var', name, code))
        self.offset += size

    def stamp(self) -> None:
        self.var('stamp.sec', 'i', 4)
        self.var('stamp.nanosec', 'I', 4)


def _merge(segments: list[tuple], pads_as_zeros: bool) -> list[tuple]:
    """Adjacent constants merged (padding folded in as zeros when encoding)."""
    out: list[tuple] = []
    for seg in segments:
        if seg[0] == 'pad' and pads_as_zeros:
            seg = ('const', b'\x00' * seg[1])
        if seg[0] == 'const' and out and out[-1][0] == 'const':
            out[-1] = ('const', out[-1][1] + seg[1])
        else:
            out.append(seg)
    return out


def _pads(segments: list[tuple]):
    offset = 0
    for seg in segments:
        size = (len(seg[1]) if seg[0] == 'const' else seg[1] if seg[0] == 'pad'
                else struct.calcsize('<' + seg[2]))
        if seg[0] == 'pad':
            yield offset, size
        offset += size


def _fmt(segments: list[tuple]) -> str:
    codes = []
    for seg in segments:
        codes.append(f'{len(seg[1])}s' if seg[0] == 'const' else
                     f'{seg[1]}x' if seg[0] == 'pad' else seg[2])
    return '<' + ''.join(codes)


class FixedCodec:
    """One compiled message layout: :meth:`pack` / :meth:`pack_into` encode, :meth:`unpack`
    decodes. ``value_names`` name the values after the stamp, in wire order; ``size`` is the
    exact serialized length (header included). Built by the factories of this module."""

    def __init__(self, msgtype: str, builder: _Builder, *,
                 trailing_slack: int = DEFAULT_TRAILING_SLACK) -> None:
        self.msgtype = msgtype
        #: JointState codecs: the fixed joint names (None for the other types).
        self.joint_names: tuple[str, ...] | None = None
        segs = builder.segments
        variables = [s for s in segs if s[0] == 'var']
        if [s[1] for s in variables[:2]] != ['stamp.sec', 'stamp.nanosec']:
            raise CdrLayoutError(f'{msgtype}: the stamp must be the first field')
        self.value_names: tuple[str, ...] = tuple(s[1] for s in variables[2:])
        self._codes = tuple(s[2] for s in variables[2:])
        self.size = 4 + builder.offset
        if isinstance(trailing_slack, bool) or not isinstance(trailing_slack, int) \
                or trailing_slack < 0:
            raise CdrLayoutError(f'trailing_slack: an int >= 0, got {trailing_slack!r}')
        self.trailing_slack = trailing_slack

        # Encoding: pads are zero constants; the arguments are the constants and the values.
        enc = _merge(segs, pads_as_zeros=True)
        self._enc = struct.Struct(_fmt(enc))
        assert self._enc.size == self.size, (self._enc.size, self.size)
        kinds = [s[0] for s in enc]
        # The fast pattern: head, sec, nsec, [mid], values..., [tail].
        body = kinds[3:]
        mid = bool(body) and body[0] == 'const'
        tail = bool(body[mid:]) and body[-1] == 'const'
        inner = body[int(mid):len(body) - int(tail)]
        self._simple = kinds[:3] == ['const', 'var', 'var'] and all(k == 'var' for k in inner)
        self._head = enc[0][1]
        self._mid = enc[3][1] if mid else None
        self._tail = (enc[-1][1],) if tail else ()
        # General plan: for each struct argument, a constant or the index of a value.
        self._plan = tuple(('c', s[1]) if s[0] == 'const' else ('v', None) for s in enc)

        # Decoding: pads skipped; every constant compared, the values sliced out.
        dec = _merge(segs, pads_as_zeros=False)
        self._dec = struct.Struct(_fmt(dec))
        assert self._dec.size == self.size
        args = [s for s in dec if s[0] != 'pad']
        self._const_idx = tuple(i for i, s in enumerate(args) if s[0] == 'const')
        self._consts = tuple(s[1] for s in args if s[0] == 'const')
        var_idx = [i for i, s in enumerate(args) if s[0] == 'var']
        self._var_idx = tuple(var_idx[2:])
        self._contiguous = (self._var_idx == tuple(range(var_idx[2], var_idx[2] + len(var_idx) - 2))
                            if len(var_idx) > 2 else True)
        self._v0 = var_idx[2] if len(var_idx) > 2 else 0
        self._v1 = self._v0 + len(self._var_idx)
        self._sec_i, self._nsec_i = var_idx[0], var_idx[1]
        #: (offset, length) of every alignment pad: never compared when decoding.
        self.padding: tuple[tuple[int, int], ...] = tuple(_pads(segs))
        names = self.value_names
        self._bool_pos = tuple(i for i, n in enumerate(names) if n in builder.bools)
        self._template = self.pack(0, *self._zero_values())

    # -- encoding ----------------------------------------------------------------------------
    def _zero_values(self) -> tuple:
        return tuple(0.0 if c in 'df' else 0 for c in self._codes)

    def template(self) -> bytes:
        """The message with stamp 0 and every value 0."""
        return self._template

    def new_buffer(self) -> bytearray:
        """A writable copy of :meth:`template`, for :meth:`pack_into`."""
        return bytearray(self._template)

    def _split(self, stamp_ns: int) -> tuple[int, int]:
        sec, nsec = divmod(stamp_ns, NS_PER_S)
        if not _SEC_MIN <= sec <= _SEC_MAX:
            raise ValueError(f'{self.msgtype}: stamp {stamp_ns} ns outside the int32 seconds '
                             'of builtin_interfaces/Time ([-2^31, 2^31) s)')
        return sec, nsec

    def _args(self, sec: int, nsec: int, values: Sequence) -> tuple:
        if len(values) != len(self.value_names):
            raise ValueError(f'{self.msgtype}: {len(values)} values given, the layout has '
                             f'{len(self.value_names)} ({", ".join(self.value_names)})')
        if self._simple:
            mid = (self._mid,) if self._mid is not None else ()
            return (self._head, sec, nsec, *mid, *values, *self._tail)
        it = iter((sec, nsec, *values))
        return tuple(x if k == 'c' else next(it) for k, x in self._plan)

    def _error(self, values: Sequence, err: Exception) -> ValueError:
        for name, code, v in zip(self.value_names, self._codes, values):
            try:
                struct.pack('<' + code, v)
            except (struct.error, TypeError):
                return ValueError(f'{self.msgtype}: {name} = {v!r} does not fit its type '
                                  f'(struct code {code!r})')
        return ValueError(f'{self.msgtype}: {err}')

    def pack(self, stamp_ns: int, *values: float) -> bytes:
        """The serialized message (header included) with this stamp [ns] and values."""
        sec, nsec = self._split(stamp_ns)
        try:
            if self._simple and len(values) == len(self._codes):
                if self._mid is not None:
                    return self._enc.pack(self._head, sec, nsec, self._mid, *values, *self._tail)
                return self._enc.pack(self._head, sec, nsec, *values, *self._tail)
            return self._enc.pack(*self._args(sec, nsec, values))
        except (struct.error, TypeError) as err:
            raise self._error(values, err) from None

    def pack_into(self, buffer: bytearray | memoryview, stamp_ns: int, *values: float) -> None:
        """Write the whole message into ``buffer`` (writable, at least ``size`` bytes, e.g.
        :meth:`new_buffer`) from offset 0, padding as zeros."""
        sec, nsec = self._split(stamp_ns)
        try:
            self._enc.pack_into(buffer, 0, *self._args(sec, nsec, values))
        except (struct.error, TypeError) as err:
            raise self._error(values, err) from None

    # -- decoding ----------------------------------------------------------------------------
    def unpack(self, data: bytes | bytearray | memoryview) -> tuple[int, tuple] | None:
        """``(stamp_ns, values)`` of a serialized message (bytes, bytearray, memoryview) of
        exactly this layout, else None (never a partial or misread result)."""
        n = len(data)
        if n < self.size or n > self.size + self.trailing_slack:
            return None
        t = self._dec.unpack_from(data)
        for i, c in zip(self._const_idx, self._consts):
            if t[i] != c:
                return None
        if self._contiguous:
            values = t[self._v0:self._v1]
        else:
            values = tuple(t[i] for i in self._var_idx)
        for i in self._bool_pos:
            if values[i] > 1:
                return None
        return t[self._sec_i] * NS_PER_S + t[self._nsec_i], values


def checked_order(codec: FixedCodec, values: Sequence[str], packer: str) -> FixedCodec:
    """``codec`` when it carries exactly ``values``, in that order (the order ``packer``, a
    module, packs them in); raises CdrLayoutError naming both otherwise."""
    if codec.value_names != tuple(values):
        raise CdrLayoutError(f'{codec.msgtype}: the message carries '
                             f'{", ".join(codec.value_names)}; {packer} packs '
                             f'{", ".join(values)}: update {packer} with the .msg')
    return codec


def _header(b: _Builder, frame_id: str) -> None:
    b.stamp()
    b.const_string(frame_id)


def _new_builder() -> _Builder:
    return _Builder()


def _fields(fields: Iterable[tuple[str, str]] | Mapping[str, str]) -> list[tuple[str, str]]:
    if isinstance(fields, Mapping):
        return list(fields.items())
    return [tuple(f) for f in fields]


def _lay_out(b: _Builder, fields: list[tuple[str, str]], strings: Mapping[str, str],
             prefix: str, msgtype: str) -> None:
    for name, typ in fields:
        full = prefix + name
        typ = typ.replace('/msg/', '/')
        if typ in _PRIMITIVES:
            code, size = _PRIMITIVES[typ]
            b.var(full, code, size)
            if typ == 'boolean':
                b.bools.add(full)   # type: ignore[attr-defined]
        elif typ == 'string':
            if full not in strings:
                raise CdrLayoutError(f'{msgtype}: string field {full!r} needs its fixed value')
            b.const_string(strings[full])
        elif typ in _NESTED:
            _lay_out(b, list(_NESTED[typ]), strings, full + '.', msgtype)
        else:
            raise CdrLayoutError(f'{msgtype}: field {full!r} of type {typ!r} is not supported by '
                                 'the fixed-layout codec')


def struct_codec(msgtype: str, fields: Fields, *, frame_id: str = '',
                 strings: Mapping[str, str] = {},
                 trailing_slack: int = DEFAULT_TRAILING_SLACK) -> FixedCodec:
    """A codec for a message of fixed-size fields: the first field a ``std_msgs/Header``
    (``frame_id`` fixed) or a ``builtin_interfaces/Time``, then primitives, fixed strings
    (values in ``strings`` by field name) and the nested types the module knows. ``fields``: an
    ordered mapping or pairs (name, ROS type), e.g. ``Msg.get_fields_and_field_types()``."""
    fields = _fields(fields)
    if not fields or fields[0][1].replace('/msg/', '/') not in (
            'std_msgs/Header', 'builtin_interfaces/Time'):
        raise CdrLayoutError(f'{msgtype}: the first field must be a std_msgs/Header or a '
                             'builtin_interfaces/Time')
    b = _new_builder()
    if fields[0][1].replace('/msg/', '/') == 'std_msgs/Header':
        _header(b, frame_id)
    else:
        if frame_id:
            raise CdrLayoutError(f'{msgtype}: no header, so no frame_id')
        b.stamp()
    unknown = set(strings) - {n for n, t in fields if t == 'string'}
    if unknown:
        raise CdrLayoutError(f'{msgtype}: no string field {", ".join(sorted(unknown))}')
    _lay_out(b, fields[1:], strings, '', msgtype)
    return FixedCodec(msgtype, b, trailing_slack=trailing_slack)


def joint_state(names: Sequence[str], *, position: int = 0, velocity: int = 0, effort: int = 0,
                frame_id: str = '',
                trailing_slack: int = DEFAULT_TRAILING_SLACK) -> FixedCodec:
    """``sensor_msgs/JointState`` with these ``names`` and at most one non-empty array
    (``position``, ``velocity`` or ``effort``: its length; the values are that array)."""
    lengths = {'position': position, 'velocity': velocity, 'effort': effort}
    for key, n in lengths.items():
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise CdrLayoutError(f'sensor_msgs/JointState: {key} length must be an int >= 0, '
                                 f'got {n!r}')
    filled = [k for k, n in lengths.items() if n]
    if len(filled) > 1:
        raise CdrLayoutError('sensor_msgs/JointState: at most one of position, velocity, effort '
                             'may be non-empty in the fixed layout')
    b = _new_builder()
    _header(b, frame_id)
    b.const_u32(len(names))
    for name in names:
        b.const_string(name)
    for key in ('position', 'velocity', 'effort'):
        n = lengths[key]
        b.const_u32(n)
        for j in range(n):
            b.var(f'{key}[{j}]', 'd', 8)
    codec = FixedCodec('sensor_msgs/msg/JointState', b, trailing_slack=trailing_slack)
    #: The fixed ``name`` of every message this codec reads or writes.
    codec.joint_names = tuple(names)
    return codec


def encoder_codec(wheel: str, frame_id: str = '') -> FixedCodec:
    """``<wheel>/encoders``: JointState, names (motor, load), two positions [rad]."""
    return joint_state(encoder_joints(wheel), position=2, frame_id=frame_id)


def command_codec(wheel: str, frame_id: str = '') -> FixedCodec:
    """``<wheel>/motor_torque_command``: JointState, name (motor,), one effort [N m]."""
    return joint_state((motor_joint(wheel),), effort=1, frame_id=frame_id)


def wheel_ground_truth(frame_id: str, fields: Fields = WHEEL_GROUND_TRUTH_FIELDS) -> FixedCodec:
    """``rgiwm_interfaces/WheelGroundTruth`` (frame id: the wheel)."""
    return struct_codec('rgiwm_interfaces/msg/WheelGroundTruth', fields, frame_id=frame_id)


def wheel_controller_state(frame_id: str, method: str,
                           fields: Fields = WHEEL_CONTROLLER_STATE_FIELDS) -> FixedCodec:
    """``rgiwm_interfaces/WheelControllerState`` (frame id: the wheel; ``method`` fixed)."""
    return struct_codec('rgiwm_interfaces/msg/WheelControllerState', fields, frame_id=frame_id,
                        strings={'method': method})


def twist_stamped(frame_id: str = 'base_link', fields: Fields = TWIST_STAMPED_FIELDS
                  ) -> FixedCodec:
    """``geometry_msgs/TwistStamped``: values linear x, y, z then angular x, y, z."""
    return struct_codec('geometry_msgs/msg/TwistStamped', fields, frame_id=frame_id)


def clock(fields: Fields = CLOCK_FIELDS) -> FixedCodec:
    """``rosgraph_msgs/Clock``: the stamp is the clock; no values."""
    return struct_codec('rosgraph_msgs/msg/Clock', fields)


# -- arrays of a fixed-layout element (``Msg[] samples``) ------------------------------------

#: Most samples an :class:`ArrayCodec` packs or reads (a longer array goes to the general
#: deserializer): the publishers batch at most 100 (``recorder_batch_steps``).
MAX_ARRAY_SAMPLES = 1000


class ArrayCodec:
    """``samples``, an unbounded sequence of one fixed-layout element (the ROS "...Array"
    convention), as one CDR buffer: a uint32 count, then the elements back to back, each
    aligned as XCDR1 aligns it from the start of the payload.

    :meth:`pack` takes the samples as tuples ``(stamp_ns, *values)`` in the element's
    ``value_names`` order (the same values as :meth:`FixedCodec.pack` after the stamp);
    :meth:`unpack` gives them back as ``[(stamp_ns, values), ...]``, or None for anything that
    is not exactly this layout (other encapsulation, frame id, string, a count above
    ``max_samples``, a bool byte other than 0/1, a length outside ``[size, size + slack]``),
    never a partial result. Built by :func:`wheel_ground_truth_array` and
    :func:`wheel_controller_state_array`."""

    def __init__(self, msgtype: str, element: FixedCodec, lay_element, *,
                 max_samples: int = MAX_ARRAY_SAMPLES,
                 trailing_slack: int = DEFAULT_TRAILING_SLACK) -> None:
        self.msgtype = msgtype
        #: The element's codec (one sample as a message of its own).
        self.element = element
        self.element_msgtype = element.msgtype
        self.value_names = element.value_names
        self.max_samples = max_samples
        self.trailing_slack = trailing_slack
        self._lay = lay_element            # lay_element(builder, prefix): one element's layout
        self._per = 2 + len(self.value_names)   # stamp sec, nanosec, values
        self._bool_pos = element._bool_pos
        self._compiled: dict[int, tuple] = {}
        self._layout(1)   # a layout the codec cannot compile fails here, not mid-run

    def _layout(self, n: int) -> tuple:
        c = self._compiled.get(n)
        if c is not None:
            return c
        b = _new_builder()
        b.const_u32(n)
        for i in range(n):
            self._lay(b, f'samples[{i}].')
        segs = b.segments
        enc = _merge(segs, pads_as_zeros=True)
        enc_struct = struct.Struct(_fmt(enc))
        template = [s[1] if s[0] == 'const' else None for s in enc]
        var_pos = tuple(i for i, s in enumerate(enc) if s[0] == 'var')
        dec = _merge(segs, pads_as_zeros=False)
        dec_struct = struct.Struct(_fmt(dec))
        args = [s for s in dec if s[0] != 'pad']
        const_idx = tuple(i for i, s in enumerate(args) if s[0] == 'const')
        consts = tuple(s[1] for s in args if s[0] == 'const')
        var_idx = tuple(i for i, s in enumerate(args) if s[0] == 'var')
        assert len(var_pos) == len(var_idx) == n * self._per, (len(var_pos), n)
        c = (enc_struct, template, var_pos, dec_struct, const_idx, consts, var_idx,
             tuple(_pads(segs)))
        self._compiled[n] = c
        return c

    def size(self, n: int) -> int:
        """The exact serialized length of ``n`` samples (header included)."""
        return self._layout(self._check_n(n))[0].size

    def padding(self, n: int) -> tuple[tuple[int, int], ...]:
        """(offset, length) of every alignment pad of ``n`` samples (never compared)."""
        return self._layout(self._check_n(n))[7]

    def _check_n(self, n: int) -> int:
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= self.max_samples:
            raise ValueError(f'{self.msgtype}: {n!r} samples, the codec packs 0..'
                             f'{self.max_samples}')
        return n

    def pack(self, samples: Sequence[Sequence]) -> bytes:
        """The serialized array of ``samples``, each ``(stamp_ns, *values)``."""
        n = self._check_n(len(samples))
        enc, template, var_pos, *_ = self._layout(n)
        per = self._per - 2
        flat: list = []
        for sample in samples:
            if len(sample) != per + 1:
                raise ValueError(f'{self.msgtype}: a sample of {len(sample)} items, the element '
                                 f'has the stamp and {per} values '
                                 f'({", ".join(self.value_names)})')
            flat.extend(self.element._split(sample[0]))
            flat.extend(sample[1:])
        args = list(template)
        for i, v in zip(var_pos, flat):
            args[i] = v
        try:
            return enc.pack(*args)
        except (struct.error, TypeError) as err:
            for sample in samples:
                try:
                    self.element.pack(*sample)
                except ValueError as bad:
                    raise bad from None
            raise ValueError(f'{self.msgtype}: {err}') from None

    def unpack(self, data: bytes | bytearray | memoryview) -> list[tuple[int, tuple]] | None:
        """``[(stamp_ns, values), ...]`` of a serialized array of exactly this layout, else
        None (never a partial or misread result)."""
        if len(data) < 8 or bytes(data[:4]) != ENCAPSULATION_CDR_LE:
            return None
        (n,) = struct.unpack_from('<I', data, 4)
        if n > self.max_samples:
            return None
        _, _, _, dec, const_idx, consts, var_idx, _ = self._layout(n)
        if not dec.size <= len(data) <= dec.size + self.trailing_slack:
            return None
        t = dec.unpack_from(data)
        for i, c in zip(const_idx, consts):
            if t[i] != c:
                return None
        per = self._per
        flat = [t[i] for i in var_idx]
        out = []
        for j in range(0, len(flat), per):
            values = tuple(flat[j + 2:j + per])
            for i in self._bool_pos:
                if values[i] > 1:
                    return None
            out.append((flat[j] * NS_PER_S + flat[j + 1], values))
        return out


def _array_of(msgtype: str, element_msgtype: str, array_fields: Fields | None) -> None:
    """``array_fields`` (the array class's fields, when given) must be exactly ``samples``, an
    unbounded sequence of the element."""
    if array_fields is None:
        return
    got = _fields(array_fields)
    want = [('samples', f'sequence<{element_msgtype.replace("/msg/", "/")}>')]
    if [(n, t.replace('/msg/', '/')) for n, t in got] != want:
        raise CdrLayoutError(f'{msgtype}: fields {got}, the array codec needs {want}')


def _element_layout(fields: Fields, frame_id: str, strings: Mapping[str, str], msgtype: str):
    fields = _fields(fields)
    if not fields or fields[0][1].replace('/msg/', '/') != 'std_msgs/Header':
        raise CdrLayoutError(f'{msgtype}: the first field must be a std_msgs/Header')

    def lay(b: _Builder, prefix: str) -> None:
        b.var(prefix + 'stamp.sec', 'i', 4)
        b.var(prefix + 'stamp.nanosec', 'I', 4)
        b.const_string(frame_id)
        _lay_out(b, fields[1:], {prefix + k: v for k, v in strings.items()}, prefix, msgtype)
    return lay


def wheel_ground_truth_array(frame_id: str, fields: Fields = WHEEL_GROUND_TRUTH_FIELDS,
                             array_fields: Fields | None = None) -> ArrayCodec:
    """``rgiwm_interfaces/WheelGroundTruthArray`` (every sample's frame id: the wheel).
    ``fields``: the element's (``WheelGroundTruth.get_fields_and_field_types()``);
    ``array_fields``, when given, the array's, checked to be ``samples`` of the element."""
    msgtype = 'rgiwm_interfaces/msg/WheelGroundTruthArray'
    element = wheel_ground_truth(frame_id, fields)
    _array_of(msgtype, element.msgtype, array_fields)
    return ArrayCodec(msgtype, element,
                      _element_layout(fields, frame_id, {}, element.msgtype))


def wheel_controller_state_array(frame_id: str, method: str,
                                 fields: Fields = WHEEL_CONTROLLER_STATE_FIELDS,
                                 array_fields: Fields | None = None) -> ArrayCodec:
    """``rgiwm_interfaces/WheelControllerStateArray`` (every sample's frame id: the wheel,
    ``method`` fixed); ``fields`` and ``array_fields`` as :func:`wheel_ground_truth_array`."""
    msgtype = 'rgiwm_interfaces/msg/WheelControllerStateArray'
    element = wheel_controller_state(frame_id, method, fields)
    _array_of(msgtype, element.msgtype, array_fields)
    return ArrayCodec(msgtype, element,
                      _element_layout(fields, frame_id, {'method': method}, element.msgtype))

"""The fixed-layout CDR codec (rgiwm_common.cdr) against rclpy's own serializer.

Every message type and shape of the per-step path, both ways: what the codec packs is what
rclpy deserializes (field for field, NaN bits included) and byte for byte what rclpy
serializes (padding aside); what rclpy serializes is what the codec unpacks. Anything else (other
names, frame id, method, sequence lengths, lengths, encapsulation, a bool byte other than 0/1)
is rejected, never misread. The last test publishes real messages through Fast DDS and takes
them raw, as the recorder and a serialized subscriber would.
"""

from __future__ import annotations

import math
import random
import struct
import time

import pytest
from geometry_msgs.msg import TwistStamped
from rclpy.serialization import deserialize_message, serialize_message
from rgiwm_interfaces.msg import WheelControllerState, WheelGroundTruth
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from rgiwm_common import cdr
from rgiwm_common.contract import WHEELS, split_stamp_ns

NS = 1_000_000_000
RNG_SEED = 20261216
SPECIAL = [0.0, -0.0, 1.0, -1.5e-300, 5e-324, 1.7976931348623157e308, math.inf, -math.inf,
           math.nan, struct.unpack('<d', b'\x01\x00\x00\x00\x00\x00\xf8\x7f')[0]]  # payload NaN
STAMPS = [0, 1, 999_999_999, NS, 3 * NS + 5, -1, -NS, -NS - 1, 10_000 * NS + 123,
          (2 ** 31 - 1) * NS + NS - 1, -(2 ** 31) * NS]


def bits(x: float) -> bytes:
    return struct.pack('<d', x)


def same(a, b) -> bool:
    """Equal, floats bit for bit (NaN payloads and -0.0 included)."""
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, float) and isinstance(b, float) and bits(a) == bits(b)
    return a == b


def same_seq(a, b) -> bool:
    return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))


def same_decoded(a, b) -> bool:
    """Two unpack results equal (None, or the stamp and the values bit for bit)."""
    if a is None or b is None:
        return a is None and b is None
    return a[0] == b[0] and same_seq(a[1], b[1])


def rand_float(rng: random.Random) -> float:
    r = rng.random()
    if r < 0.3:
        return rng.choice(SPECIAL)
    if r < 0.6:
        return rng.uniform(-1e3, 1e3)
    return struct.unpack('<d', rng.getrandbits(64).to_bytes(8, 'little'))[0]


def set_stamp(header_or_time, stamp_ns: int) -> None:
    sec, nsec = split_stamp_ns(stamp_ns)
    header_or_time.sec, header_or_time.nanosec = sec, nsec


def masked(data: bytes, codec: cdr.FixedCodec) -> bytes:
    """``data`` cut to the message and with its padding bytes zeroed."""
    out = bytearray(data[:codec.size])
    for offset, n in codec.padding:
        out[offset:offset + n] = bytes(n)
    return bytes(out)


# -- the shapes of the per-step path, each: codec, message builder, values of a message ---------

def encoder_case(wheel):
    codec = cdr.encoder_codec(wheel)

    def build(stamp, values):
        m = JointState()
        set_stamp(m.header.stamp, stamp)
        m.name = [f'{wheel}_motor', f'{wheel}_wheel']
        m.position = list(values)
        return m
    return codec, build, lambda m: tuple(m.position)


def command_case(wheel):
    codec = cdr.command_codec(wheel)

    def build(stamp, values):
        m = JointState()
        set_stamp(m.header.stamp, stamp)
        m.name = [f'{wheel}_motor']
        m.effort = list(values)
        return m
    return codec, build, lambda m: tuple(m.effort)


GT_FIELDS = [n for n, _ in cdr.WHEEL_GROUND_TRUTH_FIELDS[1:]]
CS_FIELDS = [n for n, _ in cdr.WHEEL_CONTROLLER_STATE_FIELDS[2:]]


def truth_case(wheel):
    codec = cdr.wheel_ground_truth(wheel)

    def build(stamp, values):
        m = WheelGroundTruth()
        set_stamp(m.header.stamp, stamp)
        m.header.frame_id = wheel
        for name, v in zip(GT_FIELDS, values):
            setattr(m, name, v)
        return m
    return codec, build, lambda m: tuple(getattr(m, n) for n in GT_FIELDS)


def state_case(wheel, method):
    codec = cdr.wheel_controller_state(wheel, method)

    def build(stamp, values):
        m = WheelControllerState()
        set_stamp(m.header.stamp, stamp)
        m.header.frame_id = wheel
        m.method = method
        for name, v in zip(CS_FIELDS, values):
            setattr(m, name, bool(v) if name == 'limited' else v)
        return m
    return codec, build, lambda m: tuple(int(m.limited) if n == 'limited' else getattr(m, n)
                                         for n in CS_FIELDS)


def twist_case():
    codec = cdr.twist_stamped()

    def build(stamp, values):
        m = TwistStamped()
        set_stamp(m.header.stamp, stamp)
        m.header.frame_id = 'base_link'
        (m.twist.linear.x, m.twist.linear.y, m.twist.linear.z,
         m.twist.angular.x, m.twist.angular.y, m.twist.angular.z) = values
        return m
    return codec, build, lambda m: (m.twist.linear.x, m.twist.linear.y, m.twist.linear.z,
                                    m.twist.angular.x, m.twist.angular.y, m.twist.angular.z)


def clock_case():
    codec = cdr.clock()

    def build(stamp, values):
        m = Clock()
        set_stamp(m.clock, stamp)
        return m
    return codec, build, lambda m: ()


CASES = {
    **{f'encoders-{w}': (encoder_case, (w,)) for w in WHEELS},
    **{f'command-{w}': (command_case, (w,)) for w in WHEELS},
    **{f'ground_truth-{w}': (truth_case, (w,)) for w in WHEELS},
    **{f'controller_state-{w}-{m}': (state_case, (w, m)) for w in WHEELS
       for m in ('proposed', 'conventional')},
    'twist_stamped': (twist_case, ()),
    'clock': (clock_case, ()),
}
MSG_CLASS = {'sensor_msgs/msg/JointState': JointState,
             'rgiwm_interfaces/msg/WheelGroundTruth': WheelGroundTruth,
             'rgiwm_interfaces/msg/WheelControllerState': WheelControllerState,
             'geometry_msgs/msg/TwistStamped': TwistStamped, 'rosgraph_msgs/msg/Clock': Clock}


def stamp_of(msg) -> int:
    t = msg.clock if isinstance(msg, Clock) else msg.header.stamp
    return t.sec * NS + t.nanosec


def rand_values(codec: cdr.FixedCodec, rng: random.Random) -> tuple:
    out = []
    for name, code in zip(codec.value_names, codec._codes):
        if name == 'limited':
            out.append(rng.randint(0, 1))
        elif code == 'B':
            out.append(rng.randint(0, 255))
        elif code == 'Q':
            out.append(rng.choice([0, 1, 2 ** 64 - 1, rng.getrandbits(64)]))
        else:
            out.append(rand_float(rng))
    return tuple(out)


@pytest.fixture(params=sorted(CASES))
def case(request):
    make, args = CASES[request.param]
    return make(*args)


# -- the declared layouts are the built interfaces ------------------------------------------

@pytest.mark.parametrize('declared, cls', [
    (cdr.WHEEL_GROUND_TRUTH_FIELDS, WheelGroundTruth),
    (cdr.WHEEL_CONTROLLER_STATE_FIELDS, WheelControllerState),
    (cdr.TWIST_STAMPED_FIELDS, TwistStamped), (cdr.CLOCK_FIELDS, Clock)])
def test_declared_fields_are_the_msg_definitions(declared, cls):
    assert list(declared) == list(cls.get_fields_and_field_types().items()), (
        f'{cls.__name__} changed: update rgiwm_common.cdr (or build the codec from '
        f'{cls.__name__}.get_fields_and_field_types())')


def test_codec_from_rclpy_fields_is_the_declared_one():
    for wheel in WHEELS:
        a = cdr.wheel_ground_truth(wheel, fields=WheelGroundTruth.get_fields_and_field_types())
        assert a.template() == cdr.wheel_ground_truth(wheel).template()
        b = cdr.wheel_controller_state(wheel, 'proposed',
                                       fields=WheelControllerState.get_fields_and_field_types())
        assert b.template() == cdr.wheel_controller_state(wheel, 'proposed').template()


# -- round trips against rclpy ---------------------------------------------------------------

def test_pack_is_what_rclpy_reads_and_writes(case):
    codec, build, values_of = case
    rng = random.Random(RNG_SEED)
    for k in range(300):
        stamp = STAMPS[k] if k < len(STAMPS) else rng.randint(-(2 ** 31) * NS, 2 ** 31 * NS - 1)
        values = rand_values(codec, rng)
        data = codec.pack(stamp, *values)
        assert len(data) == codec.size
        assert data[:4] == cdr.ENCAPSULATION_CDR_LE
        # rclpy reads exactly these fields from it ...
        msg = deserialize_message(data, MSG_CLASS[codec.msgtype])
        assert stamp_of(msg) == stamp
        assert same_seq(values_of(msg), values), (values_of(msg), values)
        # ... and writes the same bytes for the same message (its padding is uninitialised).
        ref = serialize_message(build(stamp, values))
        assert codec.size <= len(ref) <= codec.size + cdr.DEFAULT_TRAILING_SLACK
        assert masked(ref, codec) == data
        # The codec reads rclpy's bytes and its own.
        for blob in (ref, data, bytearray(data), memoryview(data)):
            got = codec.unpack(blob)
            assert got is not None
            assert got[0] == stamp and same_seq(got[1], values)
        buf = codec.new_buffer()
        codec.pack_into(buf, stamp, *values)
        assert bytes(buf) == data


def test_padding_is_not_meaningful(case):
    """Every byte the codec calls padding can be anything: rclpy and the codec read the same."""
    codec, _build, values_of = case
    rng = random.Random(RNG_SEED + 1)
    values = rand_values(codec, rng)
    data = bytearray(codec.pack(123 * NS + 4, *values))
    for offset, n in codec.padding:
        data[offset:offset + n] = b'\xa5' * n
    msg = deserialize_message(bytes(data), MSG_CLASS[codec.msgtype])
    assert same_seq(values_of(msg), values)
    assert same_decoded(codec.unpack(data), (123 * NS + 4, values))


def test_every_meaningful_byte_is_checked_or_read(case):
    """Flipping any non-padding byte either changes what is decoded (the same way rclpy
    decodes it) or makes the message rejected: nothing is silently misread."""
    codec, _build, values_of = case
    rng = random.Random(RNG_SEED + 2)
    values = rand_values(codec, rng)
    data = codec.pack(5 * NS + 7, *values)
    pads = {o + i for o, n in codec.padding for i in range(n)}
    cls = MSG_CLASS[codec.msgtype]
    for pos in range(codec.size):
        if pos in pads:
            continue
        bad = bytearray(data)
        bad[pos] ^= 0x40
        got = codec.unpack(bytes(bad))
        if got is None:
            continue
        # Accepted: then it is a stamp or a value byte, and it reads as rclpy reads it.
        msg = deserialize_message(bytes(bad), cls)
        assert got[0] == stamp_of(msg)
        assert same_seq(got[1], values_of(msg))
        assert not same_decoded(got, codec.unpack(data))


def test_lengths_outside_the_layout_are_rejected(case):
    codec, _build, _values_of = case
    data = codec.pack(NS, *rand_values(codec, random.Random(3)))
    for cut in range(1, codec.size + 1):
        assert codec.unpack(data[:-cut]) is None
    for extra in range(1, cdr.DEFAULT_TRAILING_SLACK + 1):
        assert same_decoded(codec.unpack(data + b'\xff' * extra), codec.unpack(data))
    assert codec.unpack(data + bytes(cdr.DEFAULT_TRAILING_SLACK + 1)) is None
    assert codec.unpack(b'') is None


def test_other_encapsulations_are_rejected(case):
    codec, _build, _values_of = case
    data = codec.pack(NS, *rand_values(codec, random.Random(4)))
    for header in (b'\x00\x00\x00\x00', b'\x00\x07\x00\x00', b'\x00\x01\x00\x03',
                   b'\x00\x03\x00\x00'):
        assert codec.unpack(header + data[4:]) is None


def test_bool_other_than_0_1_is_rejected():
    codec = cdr.wheel_controller_state('rear_left', 'proposed')
    tail = (0,) + (1.0,) * 4            # phase, then the pre-meshing figures (issue 12)
    values = (7,) + (1.0,) * 10 + (1,) + tail
    data = bytearray(codec.pack(NS, *values))
    assert codec.unpack(data)[1][11] == 1
    # the byte of `limited`: where the message with limited = 0 differs
    other = codec.pack(NS, *((7,) + (1.0,) * 10 + (0,) + tail))
    (at,) = [i for i, (a, b) in enumerate(zip(data, other)) if a != b]
    data[at] = 2
    assert codec.unpack(data) is None


# -- foreign messages of the same type are never read as ours --------------------------------

NAMES = ['rear_left_motor', 'rear_left_wheel', 'rear_right_motor', 'rear_right_wheel', '', 'a',
         'rear_left_moto', 'rear_left_motorr', 'x' * 31, 'rear_leftXmotor']


def test_fuzz_joint_states_are_read_only_when_they_are_exactly_the_layout():
    rng = random.Random(RNG_SEED + 5)
    codecs = {}
    for w in WHEELS:
        codecs[('enc', w)] = cdr.encoder_codec(w)
        codecs[('cmd', w)] = cdr.command_codec(w)
    accepted = {k: 0 for k in codecs}
    for _ in range(4000):
        m = JointState()
        stamp = rng.choice(STAMPS + [rng.randint(-(2 ** 31) * NS, 2 ** 31 * NS - 1)])
        set_stamp(m.header.stamp, stamp)
        if rng.random() < 0.1:
            m.header.frame_id = rng.choice(['base_link', 'a', 'rear_left'])
        wheel = rng.choice(WHEELS)
        shape = rng.random()
        if shape < 0.3:   # an encoder sample of a wheel, maybe perturbed below
            m.name = [f'{wheel}_motor', f'{wheel}_wheel']
            m.position = [rand_float(rng), rand_float(rng)]
        elif shape < 0.6:
            m.name = [f'{wheel}_motor']
            m.effort = [rand_float(rng)]
        else:
            m.name = [rng.choice(NAMES) + rng.choice(['', '', 'y' * rng.randint(1, 9)])
                      for _ in range(rng.randint(0, 3))]
        for field in ('position', 'velocity', 'effort'):
            if rng.random() < 0.25:
                setattr(m, field, [rand_float(rng) for _ in range(rng.randint(0, 3))])
        data = serialize_message(m)
        for (kind, w), codec in codecs.items():
            expect = (m.header.frame_id == '' and list(m.name) == (
                [f'{w}_motor', f'{w}_wheel'] if kind == 'enc' else [f'{w}_motor'])
                and [len(m.position), len(m.velocity), len(m.effort)] == (
                    [2, 0, 0] if kind == 'enc' else [0, 0, 1]))
            got = codec.unpack(data)
            if not expect:
                assert got is None, (kind, w, m)
                continue
            accepted[(kind, w)] += 1
            assert got is not None, (kind, w, m)
            assert got[0] == stamp
            assert same_seq(got[1], tuple(m.position if kind == 'enc' else m.effort))
    # The fuzz did exercise the accepting side of every codec.
    assert all(n > 50 for n in accepted.values()), accepted


def test_fuzz_joint_state_layouts_of_random_names_round_trip():
    """Any names (lengths 0..40, so every alignment), any one array length, any frame id."""
    rng = random.Random(RNG_SEED + 6)
    for _ in range(300):
        names = [''.join(rng.choice('abc_xyz0') for _ in range(rng.randint(0, 40)))
                 for _ in range(rng.randint(0, 4))]
        field = rng.choice(['position', 'velocity', 'effort'])
        n = rng.randint(0, 4)
        frame = ''.join(rng.choice('fr_') for _ in range(rng.randint(0, 12)))
        codec = cdr.joint_state(names, frame_id=frame, **{field: n})
        values = tuple(rand_float(rng) for _ in range(n))
        stamp = rng.randint(-(2 ** 31) * NS, 2 ** 31 * NS - 1)
        data = codec.pack(stamp, *values)
        msg = deserialize_message(data, JointState)
        assert list(msg.name) == names and msg.header.frame_id == frame
        assert codec.joint_names == tuple(names)
        assert stamp_of(msg) == stamp
        assert same_seq(tuple(getattr(msg, field)), values)
        assert all(len(getattr(msg, f)) == 0 for f in ('position', 'velocity', 'effort')
                   if f != field)
        ref = serialize_message(msg)
        assert masked(ref, codec) == data
        assert codec.unpack(ref)[0] == stamp
        # One name more, one value more, another frame: not this layout.
        other = JointState()
        other.header = msg.header
        other.name = names + ['q']
        setattr(other, field, list(values))
        assert codec.unpack(serialize_message(other)) is None
        other.name = names
        setattr(other, field, list(values) + [1.0])
        assert codec.unpack(serialize_message(other)) is None
        other.header.frame_id = frame + 'z'
        setattr(other, field, list(values))
        assert codec.unpack(serialize_message(other)) is None


def test_other_frame_or_method_is_rejected():
    rng = random.Random(7)
    gt = cdr.wheel_ground_truth('rear_left')
    other = cdr.wheel_ground_truth('rear_right')
    assert gt.unpack(other.pack(NS, *rand_values(other, rng))) is None
    prop = cdr.wheel_controller_state('rear_left', 'proposed')
    conv = cdr.wheel_controller_state('rear_left', 'conventional')
    assert prop.unpack(conv.pack(NS, *rand_values(conv, rng))) is None
    assert cdr.twist_stamped().unpack(cdr.twist_stamped('odom').pack(NS, *[0.0] * 6)) is None
    # Same size, different type: a clock is not a message with a header.
    assert cdr.clock().unpack(cdr.encoder_codec('rear_left').template()) is None


# -- bad arguments ---------------------------------------------------------------------------

def test_pack_rejects_what_does_not_fit():
    enc = cdr.encoder_codec('rear_left')
    with pytest.raises(ValueError, match='stamp'):
        enc.pack(2 ** 31 * NS, 0.0, 0.0)
    with pytest.raises(ValueError, match='stamp'):
        enc.pack(-(2 ** 31) * NS - 1, 0.0, 0.0)
    with pytest.raises(ValueError, match='has 2'):
        enc.pack(0, 1.0)
    with pytest.raises(ValueError, match='position'):
        enc.pack(0, 1.0, 'x')
    with pytest.raises(ValueError, match='contact'):
        cdr.wheel_ground_truth('rear_left').pack(0, *[0.0] * 12, 256)
    with pytest.raises(ValueError, match='has 2'):
        enc.pack_into(enc.new_buffer(), 0, 1.0)


def test_layouts_it_cannot_compile_are_refused():
    with pytest.raises(cdr.CdrLayoutError, match='at most one'):
        cdr.joint_state(['a'], position=1, effort=1)
    with pytest.raises(cdr.CdrLayoutError, match='method'):
        cdr.struct_codec('x/msg/Y', cdr.WHEEL_CONTROLLER_STATE_FIELDS)
    with pytest.raises(cdr.CdrLayoutError, match='not supported'):
        cdr.struct_codec('x/msg/Y', [('header', 'std_msgs/Header'), ('v', 'sequence<double>')])
    with pytest.raises(cdr.CdrLayoutError, match='first field'):
        cdr.struct_codec('x/msg/Y', [('v', 'double')])
    with pytest.raises(cdr.CdrLayoutError, match='NUL'):
        cdr.joint_state(['a\x00b'], position=1)


# -- through Fast DDS: what a raw subscription really receives --------------------------------

def test_raw_takes_of_published_messages_are_accepted():
    """Messages published as objects (today's nodes), as rclpy-serialized bytes and as the
    codec's bytes all arrive in a form the codec reads; a message-taking subscriber reads the
    codec's bytes as the same message."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node('test_cdr', context=ctx)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        rng = random.Random(11)
        for name in sorted(CASES):
            make, args = CASES[name]
            codec, build, values_of = make(*args)
            cls = MSG_CLASS[codec.msgtype]
            topic = '/test_cdr/' + name.replace('-', '_')
            pub = node.create_publisher(cls, topic, qos)
            raw = node.create_subscription(cls, topic, lambda _m: None, qos, raw=True)
            typed = node.create_subscription(cls, topic, lambda _m: None, qos)
            deadline = time.monotonic() + 10.0
            while pub.get_subscription_count() < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert pub.get_subscription_count() == 2
            sent = []
            for k in range(3):
                values = rand_values(codec, rng)
                stamp = (k + 1) * NS + k
                msg = build(stamp, values)
                pub.publish(msg)                                   # as a message
                pub.publish(serialize_message(msg))                # rclpy's bytes
                pub.publish(codec.pack(stamp, *values))            # the codec's bytes
                sent += [(stamp, values)] * 3
            got_raw, got_typed = [], []
            deadline = time.monotonic() + 10.0
            while (len(got_raw) < len(sent) or len(got_typed) < len(sent)) \
                    and time.monotonic() < deadline:
                t = raw.handle.take_message(cls, True)
                if t is not None:
                    got_raw.append(codec.unpack(t[0]))
                t = typed.handle.take_message(cls, False)
                if t is not None:
                    got_typed.append((stamp_of(t[0]), values_of(t[0])))
                if t is None:
                    time.sleep(0.001)
            assert len(got_raw) == len(sent) and len(got_typed) == len(sent), name
            for (stamp, values), r, t in zip(sent, got_raw, got_typed):
                assert r is not None, name
                assert r[0] == stamp and same_seq(r[1], values), name
                assert t[0] == stamp and same_seq(t[1], values), name
            node.destroy_publisher(pub)
            node.destroy_subscription(raw)
            node.destroy_subscription(typed)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


# -- the rclpy-side reader: fast path, general path, unreadable ---------------------------------

def test_joint_state_reader_gives_the_same_sample_either_way():
    from rgiwm_common.cdr_ros import JointStateReader

    rng = random.Random(RNG_SEED + 8)
    reader = JointStateReader(cdr.command_codec('rear_left'), 'effort')
    ours = JointState()
    set_stamp(ours.header.stamp, 7 * NS + 3)
    ours.name = ['rear_left_motor']
    ours.effort = [2.5]
    got = reader.read(serialize_message(ours))
    assert got == (7 * NS + 3, ['rear_left_motor'], (2.5,)) and reader.fast == 1
    # Foreign shapes go through rclpy and come out as rclpy reads them (the gate then rejects).
    for names, effort, position in ((['rear_left_motor', 'x'], [1.0], []),
                                    (['rear_left_motor'], [1.0, 2.0], []),
                                    (['rear_left_motor'], [1.0], [3.0]),
                                    (['rear_right_motor'], [1.0], []), ([], [], [])):
        m = JointState()
        set_stamp(m.header.stamp, 9 * NS)
        m.name, m.effort, m.position = names, effort, position
        got = reader.read(serialize_message(m))
        assert got == (9 * NS, names, effort)
    assert reader.general == 5
    # Bytes that are no JointState: None, never an exception.
    base = cdr.command_codec('rear_left').pack(NS, 1.0)
    n_none = 0
    for _ in range(300):
        bad = bytearray(base[:rng.randint(0, len(base))])
        for _ in range(rng.randint(0, 3)):
            if bad:
                bad[rng.randrange(len(bad))] = rng.getrandbits(8)
        got = reader.read(bytes(bad))
        if got is None:
            n_none += 1
        else:   # still a JointState: then exactly what rclpy reads
            m = deserialize_message(bytes(bad), JointState)
            assert got[0] == stamp_of(m) and list(got[1]) == list(m.name)
            assert same_seq(tuple(got[2]), tuple(m.effort))
    assert n_none == reader.unreadable and n_none > 100


def test_joint_state_reader_refuses_a_mismatched_codec():
    from rgiwm_common.cdr_ros import JointStateReader

    with pytest.raises(ValueError, match='not effort'):
        JointStateReader(cdr.encoder_codec('rear_left'), 'effort')
    with pytest.raises(ValueError, match='not a JointState'):
        JointStateReader(cdr.clock(), 'effort')
    with pytest.raises(ValueError, match='field'):
        JointStateReader(cdr.encoder_codec('rear_left'), 'positions')


def test_the_packing_orders_are_the_messages_and_a_changed_msg_is_refused():
    """The nodes' packing orders (cdr.*_VALUES) against the codecs built from the rclpy
    classes, and checked_order's refusal of a codec whose values differ."""
    from geometry_msgs.msg import TwistStamped
    from rgiwm_interfaces.msg import WheelControllerState, WheelGroundTruth
    gt = cdr.wheel_ground_truth('rear_left', WheelGroundTruth.get_fields_and_field_types())
    st = cdr.wheel_controller_state('rear_left', 'proposed',
                                    WheelControllerState.get_fields_and_field_types())
    tw = cdr.twist_stamped('base_link', TwistStamped.get_fields_and_field_types())
    for codec, order in ((gt, cdr.GROUND_TRUTH_VALUES), (st, cdr.CONTROLLER_STATE_VALUES),
                         (tw, cdr.TWIST_VALUES)):
        assert cdr.checked_order(codec, order, 'x') is codec
    fewer = cdr.wheel_ground_truth('rear_left', cdr.WHEEL_GROUND_TRUTH_FIELDS[:-1])
    with pytest.raises(cdr.CdrLayoutError, match=r'carries .*driving_force_n, '
                       r'backlash_width_rad; rgiwm_sim.node packs .*contact: update '
                       r'rgiwm_sim.node with the .msg'):
        cdr.checked_order(fewer, cdr.GROUND_TRUTH_VALUES, 'rgiwm_sim.node')

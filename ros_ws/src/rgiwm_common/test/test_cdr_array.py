"""The array codecs (rgiwm_common.cdr.ArrayCodec: WheelGroundTruthArray,
WheelControllerStateArray) against rclpy's own serializer, and the batcher core
(rgiwm_common.batch.SampleBatcher).

Like test_cdr.py: what the codec packs is what rclpy deserializes (every sample, field for
field, NaN bits and -0.0 included) and byte for byte what rclpy serializes (padding aside);
what rclpy serializes is what the codec unpacks; anything else is rejected. For N = 0, 1, 10,
100 samples and the odd counts between (the element's padding depends on where it starts).
"""

from __future__ import annotations

import math
import random
import struct
import sys
from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rgiwm_interfaces.msg import (WheelControllerState, WheelControllerStateArray,
                                  WheelGroundTruth, WheelGroundTruthArray)

from rgiwm_common import cdr
from rgiwm_common.batch import SampleBatcher
from rgiwm_common.contract import WHEELS, split_stamp_ns

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_cdr import STAMPS, rand_float, same_seq

NS = 1_000_000_000
GT_FIELDS = [n for n, _ in cdr.WHEEL_GROUND_TRUTH_FIELDS[1:]]
CS_FIELDS = [n for n, _ in cdr.WHEEL_CONTROLLER_STATE_FIELDS[2:]]
COUNTS = [0, 1, 2, 3, 7, 10, 11, 100]


def truth_array(wheel):
    codec = cdr.wheel_ground_truth_array(wheel, WheelGroundTruth.get_fields_and_field_types(),
                                         WheelGroundTruthArray.get_fields_and_field_types())

    def sample(stamp, values):
        m = WheelGroundTruth()
        m.header.stamp.sec, m.header.stamp.nanosec = split_stamp_ns(stamp)
        m.header.frame_id = wheel
        for name, v in zip(GT_FIELDS, values):
            setattr(m, name, v)
        return m
    return (codec, WheelGroundTruthArray, sample,
            lambda m: tuple(getattr(m, n) for n in GT_FIELDS))


def state_array(wheel, method):
    codec = cdr.wheel_controller_state_array(
        wheel, method, WheelControllerState.get_fields_and_field_types(),
        WheelControllerStateArray.get_fields_and_field_types())

    def sample(stamp, values):
        m = WheelControllerState()
        m.header.stamp.sec, m.header.stamp.nanosec = split_stamp_ns(stamp)
        m.header.frame_id = wheel
        m.method = method
        for name, v in zip(CS_FIELDS, values):
            setattr(m, name, bool(v) if name == 'limited' else v)
        return m
    return (codec, WheelControllerStateArray, sample,
            lambda m: tuple(int(m.limited) if n == 'limited' else getattr(m, n)
                            for n in CS_FIELDS))


CASES = {
    **{f'ground_truth-{w}': (truth_array, (w,)) for w in WHEELS},
    **{f'controller_state-{w}-{m}': (state_array, (w, m)) for w in WHEELS
       for m in ('proposed', 'conventional')},
}


@pytest.fixture(params=sorted(CASES))
def case(request):
    make, args = CASES[request.param]
    return make(*args)


def rand_values(codec, rng, nan=False):
    out = []
    for name, code in zip(codec.value_names, codec.element._codes):
        if name == 'limited':
            out.append(rng.randint(0, 1))
        elif code == 'B':
            out.append(rng.randint(0, 255))
        elif code == 'Q':
            out.append(rng.choice([0, 1, 2 ** 64 - 1, rng.getrandbits(64)]))
        else:
            out.append(math.nan if nan else rand_float(rng))
    return tuple(out)


def rand_samples(codec, rng, n, nan=False):
    stamp = rng.choice(STAMPS[:-1]) - n * 1_000_000 if rng.random() < 0.5 else 0
    stamp = max(stamp, -(2 ** 31) * NS)
    return [(stamp + k * 1_000_000, *rand_values(codec, rng, nan)) for k in range(n)]


def masked(data: bytes, codec, n: int) -> bytes:
    out = bytearray(data[:codec.size(n)])
    for offset, k in codec.padding(n):
        out[offset:offset + k] = bytes(k)
    return bytes(out)


def stamp_of(m) -> int:
    return m.header.stamp.sec * NS + m.header.stamp.nanosec


@pytest.mark.parametrize('n', COUNTS)
@pytest.mark.parametrize('nan', [False, True], ids=['values', 'nan'])
def test_pack_is_what_rclpy_reads_and_writes(case, n, nan):
    codec, cls, sample, values_of = case
    rng = random.Random(1000 * n + nan)
    for _ in range(3 if n < 100 else 1):
        samples = rand_samples(codec, rng, n, nan)
        data = codec.pack(samples)
        assert len(data) == codec.size(n) and data[:4] == cdr.ENCAPSULATION_CDR_LE
        msg = deserialize_message(data, cls)
        assert len(msg.samples) == n
        for got, want in zip(msg.samples, samples):
            assert stamp_of(got) == want[0]
            assert same_seq(values_of(got), want[1:]), (values_of(got), want[1:])
        ref = serialize_message(cls(samples=[sample(s[0], s[1:]) for s in samples]))
        assert masked(ref, codec, n) == masked(data, codec, n)
        # rclpy's bytes read back by the codec: the same samples, NaN bits included
        back = codec.unpack(ref)
        assert back is not None and len(back) == n
        for (stamp, values), want in zip(back, samples):
            assert stamp == want[0] and same_seq(values, want[1:])


def test_each_sample_keeps_its_own_frame_and_method(case):
    codec, cls, _, _ = case
    msg = deserialize_message(codec.pack(rand_samples(codec, random.Random(3), 10)), cls)
    frame = {s.header.frame_id for s in msg.samples}
    assert len(frame) == 1 and frame <= set(WHEELS)
    if cls is WheelControllerStateArray:
        assert len({s.method for s in msg.samples}) == 1
        assert msg.samples[0].method in ('proposed', 'conventional')


def test_foreign_layouts_are_rejected_never_misread():
    gt = cdr.wheel_ground_truth_array('rear_left')
    other = cdr.wheel_ground_truth_array('rear_right')
    st = cdr.wheel_controller_state_array('rear_left', 'proposed')
    conv = cdr.wheel_controller_state_array('rear_left', 'conventional')
    rng = random.Random(5)
    data = gt.pack(rand_samples(gt, rng, 10))
    assert gt.unpack(data) is not None
    assert other.unpack(data) is None              # another frame id
    assert st.unpack(data) is None                 # another type
    assert conv.unpack(st.pack(rand_samples(st, rng, 3))) is None   # another method
    assert gt.unpack(data[:-1]) is None            # cut
    assert gt.unpack(data + bytes(cdr.DEFAULT_TRAILING_SLACK)) is not None
    assert gt.unpack(data + bytes(cdr.DEFAULT_TRAILING_SLACK + 1)) is None
    assert gt.unpack(b'\x00\x00\x00\x00' + data[4:]) is None        # big endian
    bad_count = data[:4] + struct.pack('<I', 11) + data[8:]
    assert gt.unpack(bad_count) is None            # a count the bytes do not hold
    huge = data[:4] + struct.pack('<I', cdr.MAX_ARRAY_SAMPLES + 1) + data[8:]
    assert gt.unpack(huge) is None
    assert gt.unpack(b'') is None and gt.unpack(data[:7]) is None
    # a bool byte other than 0/1 in the third sample: rejected
    samples = rand_samples(st, rng, 3)
    limited = st.value_names.index('limited')
    on, off = ([(*x[:1 + limited], v, *x[2 + limited:]) if k == 2 else x
                for k, x in enumerate(samples)] for v in (1, 0))
    a, b = st.pack(on), st.pack(off)
    (offset,) = [i for i in range(len(a)) if a[i] != b[i]]
    assert offset > st.size(2)                     # in the third sample
    bad = bytearray(a)
    bad[offset] = 2
    assert st.unpack(a) is not None and st.unpack(bytes(bad)) is None


def test_pack_checks_its_input():
    gt = cdr.wheel_ground_truth_array('rear_left')
    good = rand_samples(gt, random.Random(1), 2)
    with pytest.raises(ValueError, match='a sample of'):
        gt.pack([good[0][:-1]])
    with pytest.raises(ValueError, match='contact'):
        gt.pack([(*good[0][:-1], 256)])
    with pytest.raises(ValueError, match='int32 seconds'):
        gt.pack([(2 ** 31 * NS, *good[0][1:])])
    with pytest.raises(ValueError, match='samples, the codec packs'):
        gt.pack([good[0]] * (cdr.MAX_ARRAY_SAMPLES + 1))


def test_array_fields_must_be_samples_of_the_element():
    with pytest.raises(cdr.CdrLayoutError, match='samples'):
        cdr.wheel_ground_truth_array(
            'rear_left', array_fields={'items': 'sequence<rgiwm_interfaces/WheelGroundTruth>'})
    with pytest.raises(cdr.CdrLayoutError):
        cdr.wheel_ground_truth_array(
            'rear_left', array_fields=WheelControllerStateArray.get_fields_and_field_types())
    fewer = cdr.WHEEL_GROUND_TRUTH_FIELDS[:-1]
    assert cdr.wheel_ground_truth_array('rear_left', fewer).value_names != cdr.GROUND_TRUTH_VALUES
    with pytest.raises(cdr.CdrLayoutError):
        cdr.checked_order(cdr.wheel_ground_truth_array('rear_left', fewer),
                          cdr.GROUND_TRUTH_VALUES, 'test')


# -- the batcher core ----------------------------------------------------------------------

class Sink:
    """A stand-in publisher: every message it got, decoded by the codec."""

    def __init__(self, codec):
        self.codec = codec
        self.messages: list[list] = []

    def __call__(self, data: bytes) -> None:
        got = self.codec.unpack(data)
        assert got is not None
        self.messages.append(got)


def samples_for(codec, n, first=0):
    rng = random.Random(n)
    return [((first + k) * 1_000_000, *rand_values(codec, rng)) for k in range(n)]


@pytest.mark.parametrize('steps', [1, 3, 10, 100])
def test_batcher_publishes_full_batches_and_flushes_the_rest(steps):
    codec = cdr.wheel_ground_truth_array('rear_left')
    sink = Sink(codec)
    b = SampleBatcher(codec, steps, sink)
    samples = samples_for(codec, 257)
    published = [b.append(*s) for s in samples]
    # a message exactly when a batch is full
    assert [k for k, p in enumerate(published) if p] == \
        [k for k in range(len(samples)) if (k + 1) % steps == 0]
    assert b.pending == 257 % steps
    assert all(len(m) == steps for m in sink.messages)
    assert b.flush() == 257 % steps
    assert b.pending == 0 and b.flush() == 0            # nothing left: no empty message
    assert [len(m) for m in sink.messages[:-1]] == [steps] * (len(sink.messages) - 1)
    # every sample exactly once, in order, bit for bit
    flat = [s for m in sink.messages for s in m]
    assert [s[0] for s in flat] == [s[0] for s in samples]
    assert all(same_seq(got[1], want[1:]) for got, want in zip(flat, samples))
    assert b.messages == len(sink.messages) == -(-257 // steps)
    assert b.samples == 257


def test_batcher_of_one_publishes_every_sample_as_an_array_of_one():
    codec = cdr.wheel_controller_state_array('rear_left', 'proposed')
    sink = Sink(codec)
    b = SampleBatcher(codec, 1, sink)
    for s in samples_for(codec, 5):
        assert b.append(*s) is True
        assert b.pending == 0
    assert [len(m) for m in sink.messages] == [1] * 5
    msg = deserialize_message(codec.pack([samples_for(codec, 1)[0]]), WheelControllerStateArray)
    assert len(msg.samples) == 1


def test_a_stamp_that_does_not_increase_starts_a_new_message_and_loses_nothing():
    # The car's sample clock may re-anchor backwards (wall epoch); a controller must not die
    # of it (it did: ValueError in the state batcher, a car run failed while stopping).
    codec = cdr.wheel_ground_truth_array('rear_left')
    sink = Sink(codec)
    b = SampleBatcher(codec, 10, sink)
    s = samples_for(codec, 3)
    b.append(*s[0])
    b.append(*s[1])
    assert b.append(*s[1]) is False          # repeated: the batch [0, 1] goes out first
    assert b.append(*s[0]) is False          # backwards: [1] goes out, [0] starts the next
    b.append(*s[2])
    assert b.flush() == 2
    assert [[x[0] for x in m] for m in sink.messages] == [
        [s[0][0], s[1][0]], [s[1][0]], [s[0][0], s[2][0]]]
    assert b.restarts == 2 and b.samples == 5 and b.messages == 3


@pytest.mark.parametrize('steps', [0, 101, -1, 2.0, True, '10'])
def test_batcher_steps_out_of_range_are_refused(steps):
    with pytest.raises(ValueError, match=r'recorder_batch_steps: an int in \[1, 100\]'):
        SampleBatcher(cdr.wheel_ground_truth_array('rear_left'), steps, lambda data: None)

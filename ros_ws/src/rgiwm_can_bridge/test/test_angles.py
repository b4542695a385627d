"""Encoder angles: counts <-> rad, 20 bit per revolution, multi-turn unwrapping."""

import math

import numpy as np
import pytest

from rgiwm_can_bridge.codec import (COUNTS_PER_REV, RAD_PER_COUNT, EncoderFrame, FrameCodec,
                                    MultiTurnUnwrapper, angle_to_counts,
                                    counts_to_angle_rad, join_counts, split_counts)
from rgiwm_can_bridge.errors import EncodeError


def quantise(theta_rad):
    """A 20-bit multi-turn encoder's reading: the angle truncated to 2 pi / 2^20."""
    q = 2.0 * math.pi / float(1 << 20)
    return math.floor(theta_rad / q) * q


def test_resolution():
    assert COUNTS_PER_REV == 2 ** 20
    assert RAD_PER_COUNT == pytest.approx(5.992e-6, rel=1e-3)


@pytest.mark.parametrize('theta', [0.0, 1e-7, -1e-7, 0.5, -0.0183, math.pi, -math.pi,
                                   2 * math.pi, 123.456, -987.654, 2 * math.pi * 40000.3])
def test_quantised_angle_survives_exactly(theta):
    reading = quantise(theta)
    total = angle_to_counts(reading)
    turns, single = split_counts(total)
    assert 0 <= single < COUNTS_PER_REV and -32768 <= turns <= 32767
    if abs(total) < 32768 * COUNTS_PER_REV:
        assert join_counts(turns, single) == total
        assert counts_to_angle_rad(join_counts(turns, single)) == reading


def test_negative_angle_is_minus_one_turn_plus_counts():
    turns, single = split_counts(angle_to_counts(-RAD_PER_COUNT))
    assert (turns, single) == (-1, COUNTS_PER_REV - 1)


def test_non_finite_angle_refused():
    with pytest.raises(EncodeError):
        angle_to_counts(math.nan)


@pytest.mark.parametrize('start_turns', [0.0, -3.2, 32765.5, -32766.25])
@pytest.mark.parametrize('speed_rev_per_sample', [0.37, -0.37, 3.1, -250.0])
def test_unwrapping_across_turns_and_counter_wrap(start_turns, speed_rev_per_sample):
    """Sweep through many revolutions (and through the 16-bit wrap): the unwrapped angle
    equals the true quantised angle, relative to the first reading."""
    codec = FrameCodec()
    unwrap = MultiTurnUnwrapper()
    theta0 = 2 * math.pi * start_turns
    first = None
    for k in range(400):
        theta = theta0 + 2 * math.pi * speed_rev_per_sample * k
        total = angle_to_counts(quantise(theta))
        turns, single = split_counts(total)
        frame = codec.decode(codec.encode(
            EncoderFrame('rear_left', k % 16, single, turns, single, turns)))
        assert (frame.load_multi_turn_count, frame.load_single_turn_count) == (turns, single)
        got = unwrap.update(frame.motor_multi_turn_count, frame.motor_single_turn_count)
        if first is None:
            first = got
            offset = total - got        # 0 unless the start is outside the signed 16-bit range
            assert offset % (1 << 36) == 0
        assert got + offset == total


def test_unwrapped_angle_in_rad_matches_plant_quantisation():
    unwrap = MultiTurnUnwrapper()
    thetas = np.linspace(-20.0, 20.0, 1001)
    for theta in thetas:
        reading = quantise(float(theta))
        turns, single = split_counts(angle_to_counts(reading))
        assert unwrap.angle_rad(turns, single) == reading

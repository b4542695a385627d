"""Safety: a command passes only as the fresh, first answer to a sample this bridge published;
watchdog and encoder timeout -> zero torque, bad commands -> zero torque, stale samples never
published. All in-process, time injected (integer ns of the bridge's monotonic clock)."""

import math

import pytest

from rgiwm_can_bridge.codec import COUNTS_PER_REV, RAD_PER_COUNT, EncoderFrame
from rgiwm_can_bridge.safety import (BusActivity, CommandWatchdog, EncoderSampler,
                                     FaultReason, SafetyParams)

MS = 1_000_000
P = SafetyParams(command_timeout_s=0.02, command_max_age_s=0.01, max_abs_torque_nm=100.0,
                 recovery_good_commands_n=5, encoder_timeout_s=0.005, answer_window_n=16)
#: the car's wall clock, far from the monotonic one: stamps are only ever compared for equality
WALL0 = 1_765_000_000 * 10**9


class Loop:
    """A wheel's closed loop at 1 kHz: the bridge publishes sample k at t = k ms (stamp
    WALL0 + k ms); the controller answers it ``delay_ms`` later."""

    def __init__(self, wd, t0_ns=0):
        self.wd = wd
        self.t = t0_ns

    def step(self, torque_nm, delay_ms=0):
        stamp = WALL0 + self.t
        self.wd.on_sample_published(stamp, self.t)
        d = self.wd.on_command(torque_nm, stamp, self.t + delay_ms * MS)
        self.t += MS
        return d


def healthy(t0=0):
    wd = CommandWatchdog(P, t0)
    loop = Loop(wd, t0)
    for _ in range(P.recovery_good_commands_n):
        loop.step(1.0)
    assert wd.healthy
    return wd, loop


def test_starts_at_zero_until_n_valid_commands():
    wd = CommandWatchdog(P, 0)
    assert wd.fault is FaultReason.NO_COMMAND
    loop = Loop(wd)
    out = [loop.step(5.0) for _ in range(P.recovery_good_commands_n)]
    assert all(d.torque_nm == 0.0 and not d.enable for d in out[:-1])
    assert out[-1].torque_nm == 5.0 and out[-1].enable and out[-1].fault is None


def test_issue9_current_stamp_without_encoder_sample_never_enables():
    """The dangerous case of issue 9: no encoder frames at all, 50 N m commands stamped with
    the current time at 1 kHz for 5 s. Not one may give Enable = 1."""
    wd = CommandWatchdog(P, 0)
    out = [wd.on_command(50.0, WALL0 + k * MS, k * MS) for k in range(5000)]
    assert not any(d.enable or d.torque_nm != 0.0 for d in out)
    assert wd.counts['UNANSWERED'] == 5000 and wd.counts['passed'] == 0
    assert wd.fault is FaultReason.UNANSWERED


def test_command_answering_a_stamp_that_was_never_published_is_a_fault():
    wd, loop = healthy()
    d = wd.on_command(2.0, WALL0 + loop.t + 123, loop.t)     # next to a sample, not one
    assert (d.torque_nm, d.enable, d.fault) == (0.0, False, FaultReason.UNANSWERED)
    assert wd.on_command(2.0, None, loop.t).fault is FaultReason.UNANSWERED   # no stamp
    assert loop.step(2.0).torque_nm == 0.0                   # latched


def answer_after(wd, loop, torque_nm, delay_ms):
    """Publish a sample, then one per ms (nobody answers them), then answer the first."""
    stamp = WALL0 + loop.t
    t_pub = loop.t
    for _ in range(delay_ms):
        wd.on_sample_published(WALL0 + loop.t, loop.t)
        loop.t += MS
        wd.check(loop.t)
    return wd.on_command(torque_nm, stamp, t_pub + delay_ms * MS + MS // 2)


def test_answer_older_than_max_age_is_late():
    wd, loop = healthy()
    assert answer_after(wd, loop, 3.0, 9).torque_nm == 3.0  # 9.5 ms < 10 ms
    d = answer_after(wd, loop, 3.0, 10)                      # 10.5 ms after publication
    assert d.fault is FaultReason.LATE and not d.enable
    assert wd.counts['LATE'] == 1


def test_sample_fallen_out_of_the_window_is_unanswered():
    wd, loop = healthy()
    first = WALL0 + loop.t
    for _ in range(P.answer_window_n + 1):
        wd.on_sample_published(WALL0 + loop.t, loop.t)
        loop.t += MS // 10                                   # all of them young
    d = wd.on_command(1.0, first, loop.t)
    assert d.fault is FaultReason.UNANSWERED


def test_duplicate_answer_is_a_fault():
    wd, loop = healthy()
    stamp = WALL0 + loop.t
    wd.on_sample_published(stamp, loop.t)
    assert wd.on_command(4.0, stamp, loop.t).torque_nm == 4.0
    d = wd.on_command(4.0, stamp, loop.t + MS // 2)          # the same answer again (replay)
    assert d.fault is FaultReason.DUPLICATE and not d.enable
    assert wd.counts['DUPLICATE'] == 1


def test_encoder_timeout_latches_and_recovery_needs_samples_and_commands():
    wd, loop = healthy()
    assert wd.check(loop.t + 4 * MS) is None                 # 5 ms since the last sample
    assert wd.check(loop.t + 6 * MS) is FaultReason.NO_ENCODER
    assert wd.counts['NO_ENCODER'] == 1 and wd.counts['TIMEOUT'] == 0
    loop.t += 6 * MS
    # commands with fresh-looking stamps but no sample: still zero, still faulted
    for k in range(3 * P.recovery_good_commands_n):
        assert not wd.on_command(1.0, WALL0 + loop.t + k * MS, loop.t + k * MS).enable
    loop.t += 3 * P.recovery_good_commands_n * MS
    # samples come back and are answered: torque after N valid answers
    out = [loop.step(2.0) for _ in range(P.recovery_good_commands_n)]
    assert [d.torque_nm for d in out] == [0.0] * (P.recovery_good_commands_n - 1) + [2.0]
    assert wd.healthy and wd.counts['recoveries'] == 2


def test_a_no_encoder_trip_is_resumed_only_by_a_published_sample():
    # NO_ENCODER_resumed tells a gap within the stream (a sample followed) from the stream's
    # end (none did): the report counts only the first kind against the loop.
    wd, loop = healthy()
    assert wd.counts['NO_ENCODER_resumed'] == 0              # there from the start
    loop.t += 6 * MS
    assert wd.check(loop.t) is FaultReason.NO_ENCODER        # a gap: trip 1
    loop.t += 20 * MS
    wd.check(loop.t)                                         # still the same trip
    assert (wd.counts['NO_ENCODER'], wd.counts['NO_ENCODER_resumed']) == (1, 0)
    for _ in range(P.recovery_good_commands_n + 2):
        loop.step(1.0)                                       # samples again, recovered
    assert wd.healthy and wd.counts['NO_ENCODER_resumed'] == 1
    loop.t += 6 * MS
    assert wd.check(loop.t) is FaultReason.NO_ENCODER        # the stream ends: trip 2
    wd.check(loop.t + 500 * MS)
    assert (wd.counts['NO_ENCODER'], wd.counts['NO_ENCODER_resumed']) == (2, 1)


def test_samples_without_commands_do_not_recover():
    wd, loop = healthy()
    wd.check(loop.t + 30 * MS)
    loop.t += 30 * MS
    for _ in range(50):
        wd.on_sample_published(WALL0 + loop.t, loop.t)
        loop.t += MS
        assert wd.check(loop.t) is not None


def test_encoder_gap_during_recovery_restarts_the_streak():
    wd, loop = healthy()
    wd.check(loop.t + 10 * MS)                               # NO_ENCODER
    loop.t += 10 * MS
    for _ in range(P.recovery_good_commands_n - 1):
        loop.step(1.0)
    loop.t += 6 * MS                                         # samples stop again
    assert wd.check(loop.t) is FaultReason.NO_ENCODER        # the receive thread's check
    assert not loop.step(1.0).enable                         # the streak started over
    out = [loop.step(1.0) for _ in range(P.recovery_good_commands_n - 1)]
    assert out[-1].enable


def test_timeout_gives_zero_torque_and_latches():
    wd, loop = healthy()
    t = loop.t
    assert wd.check(t + 4 * MS) is None                      # within both timeouts
    for _ in range(25):                                      # samples go on, nobody answers
        wd.on_sample_published(WALL0 + loop.t, loop.t)
        loop.t += MS
    assert wd.check(loop.t) is FaultReason.TIMEOUT
    assert wd.fault is FaultReason.TIMEOUT and wd.counts['TIMEOUT'] == 1
    out = [loop.step(3.0) for _ in range(P.recovery_good_commands_n)]
    assert [d.torque_nm for d in out] == [0.0] * (P.recovery_good_commands_n - 1) + [3.0]
    assert wd.counts['recoveries'] == 2 and wd.counts['latches'] == 1


def test_recovery_needs_a_stream_not_a_trickle():
    wd, loop = healthy()
    for _answer in range(3 * P.recovery_good_commands_n):    # one answer per 30 ms > timeout
        for _ in range(30):
            wd.on_sample_published(WALL0 + loop.t, loop.t)
            loop.t += MS
        d = loop.step(2.0)
        assert d.torque_nm == 0.0 and not d.enable


@pytest.mark.parametrize('torque', [math.nan, math.inf, -math.inf, 100.01, -250.0])
def test_non_finite_or_beyond_limit_gives_zero_and_is_counted(torque):
    wd, loop = healthy()
    d = loop.step(torque)
    assert d.torque_nm == 0.0 and not d.enable
    reason = FaultReason.NON_FINITE if not math.isfinite(torque) else FaultReason.OVER_LIMIT
    assert d.fault is reason and wd.counts[reason.name] == 1
    # latched: the next valid commands still give zero torque
    assert loop.step(1.0).torque_nm == 0.0


def test_limit_itself_is_allowed():
    wd, loop = healthy()
    assert loop.step(-100.0).torque_nm == -100.0


def test_malformed_command_rejected():
    wd, loop = healthy()
    stamp = WALL0 + loop.t
    wd.on_sample_published(stamp, loop.t)
    assert wd.on_command(4.0, stamp, loop.t, malformed=True).fault is FaultReason.MALFORMED


def test_force_shutdown():
    wd, loop = healthy()
    d = wd.force(FaultReason.SHUTDOWN)
    assert (d.torque_nm, d.enable) == (0.0, False)
    assert not loop.step(1.0).enable


def test_bus_activity():
    bus = BusActivity(1.0, 0)
    assert not bus.idle(1000 * MS)
    assert bus.idle(1001 * MS)
    bus.on_encoder_frame(1001 * MS)
    assert not bus.idle(1500 * MS)


def enc(counter, motor, load, motor_turns=0, load_turns=0, motor_error=False,
        load_error=False):
    return EncoderFrame('rear_left', counter, motor, motor_turns, load, load_turns,
                        motor_encoder_error=motor_error, load_encoder_error=load_error)


def test_one_frame_is_one_sample_both_encoders_at_its_receive_time():
    sampler = EncoderSampler('rear_left', 0.005)
    s = sampler.add(enc(1, 100, 200, load_turns=-1), 1000, 1300)
    assert s is not None and s.stamp_ns == 1000 and s.alive_counter == 1
    assert s.theta_m_rad == 100 * RAD_PER_COUNT
    assert s.theta_l_rad == (200 - COUNTS_PER_REV) * RAD_PER_COUNT
    # the next frame is the next sample at once: nothing waits for a partner
    s = sampler.add(enc(2, 101, 201, load_turns=-1), 2000, 2000)
    assert (s.theta_m_rad, s.theta_l_rad) == (101 * RAD_PER_COUNT,
                                              (201 - COUNTS_PER_REV) * RAD_PER_COUNT)
    assert sampler.counts['samples'] == 2 and set(sampler.counts) == {'samples'}


def test_each_encoders_multi_turn_counter_is_unwrapped_on_its_own():
    sampler = EncoderSampler('rear_left', 0.005)
    sampler.add(enc(0, 5, 7, motor_turns=32767, load_turns=-32768), 0, 0)
    s = sampler.add(enc(1, 5, 7, motor_turns=-32768, load_turns=32767), MS, MS)
    # motor: +1 revolution through the wrap; load: -1 revolution through it the other way
    assert s.theta_m_rad == (32768 * COUNTS_PER_REV + 5) * RAD_PER_COUNT
    assert s.theta_l_rad == (-32769 * COUNTS_PER_REV + 7) * RAD_PER_COUNT


def test_stale_sample_never_published():
    sampler = EncoderSampler('rear_left', 0.005)
    assert sampler.add(enc(1, 100, 100), 0, 5 * MS) is not None     # exactly the timeout: ok
    assert sampler.add(enc(2, 100, 100), 1 * MS, 6 * MS + 1) is None  # reached it 1 ns late
    assert sampler.counts['stale'] == 1 and sampler.counts['samples'] == 1
    assert sampler.add(enc(3, 100, 100), 7 * MS, 7 * MS) is not None


def test_a_flagged_reading_drops_the_sample_of_both_encoders():
    sampler = EncoderSampler('rear_left', 0.005)
    assert sampler.add(enc(1, 100, 5, motor_error=True), 0, 0) is None
    assert sampler.add(enc(2, 100, 5, load_error=True), MS, MS) is None
    assert sampler.add(enc(3, 100, 5, motor_error=True, load_error=True), 2 * MS, 2 * MS) is None
    assert sampler.counts['encoder_error'] == 3 and sampler.counts['samples'] == 0
    s = sampler.add(enc(4, 101, 6), 3 * MS, 3 * MS)
    assert (s.theta_m_rad, s.theta_l_rad) == (101 * RAD_PER_COUNT, 6 * RAD_PER_COUNT)

"""Safety: watchdog -> zero torque, bad commands -> zero torque, stale samples never published."""

import math

import pytest

from rgiwm_can_bridge.codec import RAD_PER_COUNT, EncoderFrame, Side
from rgiwm_can_bridge.safety import (CommandWatchdog, EncoderAssembler, FaultReason,
                                     SafetyParams)

MS = 1_000_000
P = SafetyParams(command_timeout_s=0.02, command_max_age_s=0.01, max_abs_torque_nm=100.0,
                 recovery_good_commands_n=5, encoder_timeout_s=0.005)


def healthy(t0=0):
    wd = CommandWatchdog(P, t0)
    for k in range(P.recovery_good_commands_n):
        wd.on_command(1.0, t0 + k * MS, 0)
    assert wd.healthy
    return wd, t0 + P.recovery_good_commands_n * MS


def test_starts_at_zero_until_n_valid_commands():
    wd = CommandWatchdog(P, 0)
    assert wd.fault is FaultReason.NO_COMMAND
    out = [wd.on_command(5.0, k * MS, 0) for k in range(P.recovery_good_commands_n)]
    assert all(d.torque_nm == 0.0 and not d.enable for d in out[:-1])
    assert out[-1].torque_nm == 5.0 and out[-1].enable and out[-1].fault is None


def test_timeout_gives_zero_torque_and_latches():
    wd, t = healthy()
    assert wd.check(t + 19 * MS) is None                  # within the timeout
    assert wd.check(t + 30 * MS) is FaultReason.TIMEOUT   # 25 ms after the last command
    assert wd.counts['TIMEOUT'] == 1
    # commands again: zero until N consecutive valid ones
    out = [wd.on_command(3.0, t + 30 * MS + k * MS, 0) for k in range(P.recovery_good_commands_n)]
    assert [d.torque_nm for d in out] == [0.0] * (P.recovery_good_commands_n - 1) + [3.0]
    assert wd.counts['recoveries'] == 2 and wd.counts['latches'] == 1


def test_recovery_needs_a_stream_not_a_trickle():
    wd, t = healthy()
    wd.check(t + 50 * MS)
    for k in range(3 * P.recovery_good_commands_n):        # one command per 30 ms > timeout
        d = wd.on_command(2.0, t + 50 * MS + k * 30 * MS, 0)
        assert d.torque_nm == 0.0 and not d.enable


@pytest.mark.parametrize('torque', [math.nan, math.inf, -math.inf, 100.01, -250.0])
def test_non_finite_or_beyond_limit_gives_zero_and_is_counted(torque):
    wd, t = healthy()
    d = wd.on_command(torque, t, 0)
    assert d.torque_nm == 0.0 and not d.enable
    reason = FaultReason.NON_FINITE if not math.isfinite(torque) else FaultReason.OVER_LIMIT
    assert d.fault is reason and wd.counts[reason.name] == 1
    # latched: the next valid commands still give zero torque
    assert wd.on_command(1.0, t + MS, 0).torque_nm == 0.0


def test_limit_itself_is_allowed():
    wd, t = healthy()
    assert wd.on_command(-100.0, t, 0).torque_nm == -100.0


@pytest.mark.parametrize('age_ms, ok', [(0, True), (9, True), (11, False), (-11, False)])
def test_late_command_rejected(age_ms, ok):
    wd, t = healthy()
    d = wd.on_command(4.0, t, age_ms * MS)
    assert (d.torque_nm == 4.0) is ok
    assert wd.counts['LATE'] == (0 if ok else 1)


def test_malformed_command_rejected():
    wd, t = healthy()
    assert wd.on_command(4.0, t, 0, malformed=True).fault is FaultReason.MALFORMED


def test_force_shutdown():
    wd, t = healthy()
    d = wd.force(FaultReason.SHUTDOWN)
    assert (d.torque_nm, d.enable) == (0.0, False)


def enc(side, counter, count, turns=0, error=False):
    return EncoderFrame('rear_left', side, counter, count, turns, encoder_error=error)


def test_assembler_pairs_motor_and_load_in_either_order():
    asm = EncoderAssembler('rear_left', 0.005)
    assert asm.add(enc(Side.MOTOR, 1, 100), 1000, 1000) is None
    s = asm.add(enc(Side.LOAD, 1, 200, turns=-1), 1200, 1300)
    assert s is not None and s.stamp_ns == 1000 and s.alive_counter == 1
    assert s.theta_m_rad == 100 * RAD_PER_COUNT
    assert s.theta_l_rad == (200 - (1 << 20)) * RAD_PER_COUNT
    assert asm.add(enc(Side.LOAD, 2, 201), 2000, 2000) is None
    s = asm.add(enc(Side.MOTOR, 2, 101), 2100, 2100)
    assert (s.theta_m_rad, s.theta_l_rad) == (101 * RAD_PER_COUNT, 201 * RAD_PER_COUNT)
    assert asm.counts['samples'] == 2


def test_stale_sample_never_published():
    asm = EncoderAssembler('rear_left', 0.005)
    asm.add(enc(Side.MOTOR, 1, 100), 0, 0)
    assert asm.add(enc(Side.LOAD, 1, 100), 1 * MS, 6 * MS) is None   # completed 6 ms later
    assert asm.counts['stale'] == 1
    asm.add(enc(Side.MOTOR, 2, 100), 10 * MS, 10 * MS)
    asm.expire(16 * MS)                                               # half waited too long
    assert asm.counts['stale'] == 2
    assert asm.add(enc(Side.LOAD, 2, 100), 16 * MS, 16 * MS) is None  # its partner is gone


def test_unpaired_and_flagged_halves_dropped():
    asm = EncoderAssembler('rear_left', 0.005)
    asm.add(enc(Side.MOTOR, 1, 100), 0, 0)
    asm.add(enc(Side.MOTOR, 2, 100), MS, MS)                # the load frame of 1 never came
    assert asm.counts['unpaired'] == 1
    assert asm.add(enc(Side.LOAD, 2, 5, error=True), MS, MS) is None
    assert asm.counts['encoder_error'] == 1
    assert asm.add(enc(Side.LOAD, 3, 5), 2 * MS, 2 * MS) is None   # motor 2 was dropped too
    assert asm.counts['samples'] == 0

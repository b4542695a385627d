"""The simulator's real-time schedule (rgiwm_sim.schedule) in-process, on an injected clock."""

import os

import numpy as np
import pytest

from rgiwm_sim.schedule import (BUSY_WAIT_RT_S, BUSY_WAIT_S, LoopStats, TickSchedule,
                                busy_wait_s_for_policy)

T = 0.001


class FakeClock:
    """A monotonic clock that moves only when read (``step_s`` per reading: a busy-wait makes
    progress) or slept on (``oversleep_s`` late, as a real sleep wakes); ``stall_s`` is added
    once at the next reading (a pre-emption)."""

    def __init__(self, t0_s=100.0, step_s=1e-6, oversleep_s=0.0):
        self.t_s = t0_s
        self.step_s = step_s
        self.oversleep_s = oversleep_s
        self.stall_s = 0.0
        self.sleeps = []
        self.readings = 0

    def __call__(self):
        self.t_s += self.step_s + self.stall_s
        self.stall_s = 0.0
        self.readings += 1
        return self.t_s

    def sleep(self, seconds):
        assert seconds > 0
        self.sleeps.append(seconds)
        self.t_s += seconds + self.oversleep_s


def run(sched, clock, n, stall_at=None, stall_s=0.0):
    """The node's loop without the node: deadline, wait, record; returns the tick times."""
    ticks = []
    for k in range(n):
        sched.advance()
        if k == stall_at:
            clock.stall_s = stall_s
        tick = sched.wait(clock, clock.sleep)
        sched.record(k, tick)
        ticks.append(tick)
    return ticks


def test_deadlines_follow_the_previous_deadline_not_the_wake_up():
    clock = FakeClock(oversleep_s=50e-6)
    sched = TickSchedule(T, 100, clock())
    t0 = sched.t0_s
    deadlines = []
    for k in range(20):
        deadlines.append(sched.advance())
        sched.record(k, sched.wait(clock, clock.sleep))
    # every deadline is one period after the previous one, whatever the lateness was
    assert np.allclose(np.diff([t0] + deadlines), T, rtol=0, atol=1e-12)
    # each tick at or after its deadline; the sleep went to busy_wait_s before it
    assert (sched.lateness_s[:20] >= 0).all()
    assert len(clock.sleeps) == 20


def test_sleep_then_busy_wait_up_to_the_deadline():
    clock = FakeClock(step_s=1e-6)
    sched = TickSchedule(T, 10, clock(), busy_wait_s=BUSY_WAIT_S)
    deadline = sched.advance()
    before = clock.t_s
    tick = sched.wait(clock, clock.sleep)
    # one sleep that ends busy_wait_s before the deadline (less the one clock reading) ...
    assert len(clock.sleeps) == 1
    assert clock.sleeps[0] == pytest.approx(deadline - BUSY_WAIT_S - before - 1e-6, abs=1e-12)
    # ... then readings of the clock until it passes the deadline: the first one at or after it
    assert deadline <= tick < deadline + 1e-6 + 1e-12
    assert clock.readings > BUSY_WAIT_S / 1e-6 - 10


def test_a_stall_is_not_replayed_as_drift_but_caught_up_back_to_back():
    clock = FakeClock(oversleep_s=20e-6)
    sched = TickSchedule(T, 100, clock())
    t0 = sched.t0_s
    run(sched, clock, 30, stall_at=10, stall_s=3.5 * T)
    late = sched.lateness_s[:30]
    # the stalled tick: 3.5 T after tick 9, i.e. 2.5 T after its own deadline
    assert late[10] > 2.4 * T
    # ticks 11..13 came without a sleep and less and less late (caught up) ...
    assert late[11] < late[10] and late[12] < late[11] and late[13] < late[12]
    # ... and from then on the ticks are on time again, on the original grid
    assert (late[15:] < 0.5 * T).all()
    assert sched.deadline_s == pytest.approx(t0 + 30 * T, abs=1e-9)
    assert len(clock.sleeps) < 30


def test_service_only_every_100_ticks_and_when_there_is_time():
    clock = FakeClock()
    sched = TickSchedule(T, 1000, clock(), busy_wait_s=BUSY_WAIT_S)
    sched.advance()
    now = sched.deadline_s - T
    assert sched.service_due(0, now)
    assert not sched.service_due(1, now) and not sched.service_due(99, now)
    assert sched.service_due(200, now)
    # less than twice the busy-wait left before the deadline: no executor round
    assert not sched.service_due(100, sched.deadline_s - 2 * BUSY_WAIT_S + 1e-6)


def test_window_stats_keys_and_figures():
    sched = TickSchedule(T, 5000, 0.0, window_ticks=1000)
    # lateness 0..999 us over ticks 0..999, then 1000 ticks of 10 us
    for k in range(2000):
        sched.advance()
        sched.record(k, sched.deadline_s + (k * 1e-6 if k < 1000 else 10e-6))
    assert not sched.window_due(999) and sched.window_due(1000)
    first = sched.window_stats(1000)
    assert isinstance(first, LoopStats) and first.on_time
    keys = [key for key, _ in first.values]
    assert keys == ['steps', 'window_ticks', 'tick_lateness_p50_us', 'tick_lateness_p99_us',
                    'tick_lateness_max_us', 'period_jitter_p50_us', 'period_jitter_p99_us',
                    'period_jitter_max_us']
    values = dict(first.values)
    assert values['steps'] == '1000' and values['window_ticks'] == '1000'
    assert values['tick_lateness_max_us'] == '999'
    assert values['tick_lateness_p50_us'] in ('499', '500')
    assert values['period_jitter_p50_us'] == '1'
    second = dict(sched.window_stats(2000).values)
    assert second['tick_lateness_max_us'] == '10' and second['period_jitter_max_us'] == '0'


def test_a_tick_more_than_a_period_late_warns():
    sched = TickSchedule(T, 100, 0.0, window_ticks=10)
    for k in range(10):
        sched.advance()
        sched.record(k, sched.deadline_s + (1.5 * T if k == 7 else 0.0))
    stats = sched.window_stats(10)
    assert not stats.on_time and 'more than a period late' in stats.message


def test_partial_window_at_the_end_and_one_tick():
    sched = TickSchedule(T, 100, 0.0, window_ticks=1000)
    sched.advance()
    sched.record(0, sched.deadline_s + 5e-6)
    one = dict(sched.window_stats(1).values)
    assert one['window_ticks'] == '1' and 'period_jitter_p50_us' not in one
    summary = sched.run_summary(1)
    assert summary['tick_lateness_max_us'] == pytest.approx(5.0)
    assert summary['period_jitter_max_us'] == 0.0


def test_the_run_summary_covers_the_last_history_ticks():
    sched = TickSchedule(T, 100, 0.0, history_ticks=10)
    assert sched.lateness_s.size == 10
    for k in range(25):
        sched.advance()
        sched.record(k, sched.deadline_s + k * 1e-6)     # tick k is k us late
    summary = sched.run_summary(25)
    assert summary['tick_lateness_max_us'] == pytest.approx(24.0)
    assert summary['tick_lateness_p50_us'] == pytest.approx(19.5)   # ticks 15..24
    assert summary['period_jitter_max_us'] == pytest.approx(1.0)


def test_ring_no_larger_than_the_run():
    assert TickSchedule(T, 300, 0.0).lateness_s.size == 300


def test_busy_wait_by_scheduling_policy():
    assert busy_wait_s_for_policy(os.SCHED_OTHER) == BUSY_WAIT_S
    assert busy_wait_s_for_policy(os.SCHED_FIFO) == BUSY_WAIT_RT_S
    assert busy_wait_s_for_policy(os.SCHED_RR) == BUSY_WAIT_RT_S


def test_bad_arguments():
    with pytest.raises(ValueError, match='period_s'):
        TickSchedule(0.0, 10, 0.0)
    with pytest.raises(ValueError, match='no tick yet'):
        TickSchedule(T, 10, 0.0).window_stats(0)

"""When the recorder closes its bag after a stop request (rgiwm_bags.recorder.Drain), in-process
with injected time."""

import pytest

from rgiwm_bags.recorder import Drain


def test_no_stop_no_close_however_idle():
    d = Drain(idle_s=0.3, timeout_s=5.0, now_s=0.0)
    assert not d.done(100.0, signals=0, stop_at_s=0.0)


def test_closes_once_nothing_came_for_idle_s():
    d = Drain(idle_s=0.3, timeout_s=5.0, now_s=0.0)
    d.poll(10, 1.0)                              # messages still arriving at 1.0 s
    assert not d.done(1.0, signals=1, stop_at_s=1.0)
    d.poll(12, 1.2)                              # the queue drains: 2 more at 1.2 s
    assert not d.done(1.4, signals=1, stop_at_s=1.0)
    d.poll(12, 1.5)                              # nothing new: the idle time runs from 1.2 s
    assert d.last_message_s == 1.2
    assert d.done(1.5, signals=1, stop_at_s=1.0)


def test_closes_after_the_timeout_even_while_messages_keep_coming():
    d = Drain(idle_s=0.3, timeout_s=2.0, now_s=0.0)
    n = 0
    for i in range(1, 40):
        now = 10.0 + 0.1 * i
        n += 1
        d.poll(n, now)
        if d.done(now, signals=1, stop_at_s=10.0):
            break
    assert now >= 12.0 - 1e-9 and now < 12.2


def test_a_second_signal_closes_at_once():
    d = Drain(idle_s=0.3, timeout_s=5.0, now_s=0.0)
    d.poll(5, 1.0)
    assert not d.done(1.0, signals=1, stop_at_s=1.0)
    assert d.done(1.0, signals=2, stop_at_s=1.0)


def test_batch_pace_takes_at_most_once_per_period():
    from rgiwm_bags.recorder import BatchPace
    pace = BatchPace(0.005)
    assert pace.sleep_s(100.0) == 0.0          # the first take: at once
    pace.taken(100.0)
    assert pace.sleep_s(100.001) == pytest.approx(0.004)
    assert pace.sleep_s(100.005) == 0.0
    assert pace.sleep_s(100.2) == 0.0          # after an idle wait: at once, no catch-up
    pace.taken(100.2)
    assert pace.sleep_s(100.2) == pytest.approx(0.005)
    assert pace.takes == 2

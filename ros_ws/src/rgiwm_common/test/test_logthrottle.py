"""rgiwm_common.logthrottle: one line per period and site, decided before formatting."""

import pytest

from rgiwm_common.logthrottle import LogThrottle


def test_one_line_per_period_and_site_with_the_suppressed_count():
    t = LogThrottle(1.0)
    s = 1_000_000_000
    assert t.due('a', 0)
    assert not t.due('a', s // 2) and not t.due('a', s - 1)
    assert t.due('b', s // 2)                  # another site has its own period
    assert t.take_suppressed('a') == 2 and t.take_suppressed('a') == 0
    assert t.due('a', s)                       # exactly one period later
    assert not t.due('a', s + 1)
    assert t.due('a', 5 * s)


def test_period_zero_logs_everything_and_a_bad_period_is_refused():
    t = LogThrottle(0.0)
    assert all(t.due('a', 7) for _ in range(3))
    for bad in (-1.0, float('nan')):
        with pytest.raises(ValueError, match='period_s'):
            LogThrottle(bad)

"""The per-sample compute timer (rgiwm_common.computetime) with a scripted clock."""

import pytest

from rgiwm_common.computetime import COMPUTE_KEYS, ComputeTimer


def _timer(durations_ns, capacity=4096):
    ticks = []
    t = 0
    for d in durations_ns:
        ticks += [t, t + d]
        t += d + 1_000
    clock = iter(ticks)
    return ComputeTimer(capacity, clock=lambda: next(clock))


def test_window_max_p99_and_the_runs_worst_with_its_stamp():
    durations = [100_000] * 99 + [5_000_000] + [200_000] * 100
    timer = _timer(durations)
    for k, d in enumerate(durations[:100]):
        timer.start()
        assert timer.stop(k * 1_000_000) == d
    first = dict(timer.window_values())
    assert tuple(dict.fromkeys(first)) == COMPUTE_KEYS
    assert first['compute_samples'] == '100'
    assert first['compute_max_us'] == '5000.0'
    assert float(first['compute_p99_us']) == pytest.approx(100.0 + 0.01 * 4900.0)
    assert first['compute_worst_us'] == '5000.0'
    assert first['compute_worst_stamp_s'] == '0.099000'
    for k in range(100, 200):
        timer.start()
        timer.stop(k * 1_000_000)
    second = dict(timer.window_values())
    # a new window: its own max and p99; the run's worst stays with its stamp
    assert second['compute_samples'] == '100'
    assert second['compute_max_us'] == second['compute_p99_us'] == '200.0'
    assert second['compute_worst_us'] == '5000.0'
    assert second['compute_worst_stamp_s'] == '0.099000'
    assert timer.samples == 200
    empty = dict(timer.window_values())
    assert empty['compute_samples'] == '0' and empty['compute_max_us'] == '0.0'


def test_beyond_the_capacity_max_and_worst_stay_exact():
    durations = [1_000] * 4 + [9_000]
    timer = _timer(durations, capacity=4)
    for k in range(5):
        timer.start()
        timer.stop(k)
    values = dict(timer.window_values())
    assert values['compute_samples'] == '5'
    assert values['compute_max_us'] == '9.0' and values['compute_p99_us'] == '1.0'
    with pytest.raises(ValueError):
        ComputeTimer(0)


def test_the_default_clock_is_the_threads_cpu_time():
    timer = ComputeTimer()
    timer.start()
    sum(range(200_000))          # CPU work
    assert timer.stop(0) > 0

"""The simulator's real-time schedule (ROS-free; the clock is an argument): deadlines, the
sleep-then-busy-wait up to each deadline, and the tick lateness statistics of /sim/diagnostics.

The node (rgiwm_sim.node, ``mode: realtime``) calls, per tick k::

    sched.advance()                           # deadline of tick k: the previous one + T
    if sched.service_due(k, clock()):         # every 100 ticks, when there is time
        executor.spin_once(timeout_sec=0.0)
    tick_s = sched.wait(clock, time.sleep)    # sleep, then busy-wait up to the deadline
    sched.record(k, tick_s)                   # lateness = tick - deadline

- Deadlines come from the previous deadline, never from the wake-up time, so a late tick does
  not shift the ones after it (no drift; after a stall the ticks come back to back until the
  schedule is caught up).
- Before each deadline the loop sleeps until ``busy_wait_s`` before it and busy-waits the rest
  on the monotonic clock (a sleep alone wakes 0.1-1 ms late here): ``BUSY_WAIT_S`` (0.3 ms), or
  ``BUSY_WAIT_RT_S`` (0.1 ms) when the process runs at a real-time priority
  (:func:`busy_wait_s_for_policy`; at a real-time priority the sleep wakes within ~0.15 ms
  (p99) here, and a shorter busy-wait leaves the CPU to the answering side and keeps real-time
  tasks under the kernel's RT throttling limit).
- Lateness [s] is kept in a ring of the last ``history_ticks`` ticks (10 minutes at 1 kHz);
  :meth:`window_stats` gives the status ``rgiwm_sim/loop`` of /sim/diagnostics over the last
  ``window_ticks`` (1000) ticks: ``steps``, ``window_ticks``, ``tick_lateness_{p50,p99,max}_us``
  and ``period_jitter_{p50,p99,max}_us`` (|dt - T| between consecutive ticks, i.e. the
  difference of their lateness); :meth:`run_summary` the same figures over the whole ring.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from collections.abc import Callable

import numpy as np

__all__ = ['BUSY_WAIT_S', 'BUSY_WAIT_RT_S', 'SERVICE_EVERY_TICKS', 'WINDOW_TICKS',
           'HISTORY_TICKS', 'busy_wait_s_for_policy', 'LoopStats', 'TickSchedule']

#: Busy-wait before each deadline [s] at a normal priority, and at a real-time one.
BUSY_WAIT_S = 0.0003
BUSY_WAIT_RT_S = 0.0001
#: The executor (services, everything but the commands) runs every this many ticks.
SERVICE_EVERY_TICKS = 100
#: Ticks per /sim/diagnostics loop status (1 s at 1 kHz).
WINDOW_TICKS = 1000
#: Ticks of lateness kept for the run summary (10 minutes at 1 kHz).
HISTORY_TICKS = 600_000


def busy_wait_s_for_policy(policy: int) -> float:
    """The busy-wait [s] for a scheduling policy (``os.sched_getscheduler(0)``): BUSY_WAIT_RT_S
    under SCHED_FIFO or SCHED_RR, else BUSY_WAIT_S."""
    return BUSY_WAIT_RT_S if policy in (os.SCHED_FIFO, os.SCHED_RR) else BUSY_WAIT_S


@dataclass(frozen=True)
class LoopStats:
    """The loop status over a window of ticks: ``on_time`` False when a tick came more than one
    period late; ``values`` the (key, value) strings of /sim/diagnostics, in order."""

    on_time: bool
    message: str
    values: tuple[tuple[str, str], ...]


def _spread(values_us: np.ndarray, name: str) -> list[tuple[str, str]]:
    p50, p99 = np.percentile(values_us, [50, 99])
    return [(f'{name}_p50_us', f'{p50:.0f}'), (f'{name}_p99_us', f'{p99:.0f}'),
            (f'{name}_max_us', f'{values_us.max():.0f}')]


class TickSchedule:
    """Deadlines and lateness of the real-time loop (see the module doc). Times in s of one
    monotonic clock; ``t0_s`` is the start (the deadline of tick 0 is ``t0_s + period_s``)."""

    def __init__(self, period_s: float, n_steps: int, t0_s: float,
                 busy_wait_s: float = BUSY_WAIT_S, history_ticks: int = HISTORY_TICKS,
                 window_ticks: int = WINDOW_TICKS,
                 service_every: int = SERVICE_EVERY_TICKS) -> None:
        if not period_s > 0.0:
            raise ValueError(f'period_s: {period_s} must be > 0')
        if window_ticks < 1 or history_ticks < 1 or service_every < 1:
            raise ValueError('window_ticks, history_ticks and service_every must be >= 1')
        self.period_s = period_s
        self.t0_s = t0_s
        #: The current tick's deadline [s] (t0_s before the first advance).
        self.deadline_s = t0_s
        self.busy_wait_s = busy_wait_s
        self.window_ticks = window_ticks
        self.service_every = service_every
        #: Tick lateness [s], a ring: tick k at k % size.
        self.lateness_s = np.zeros(min(n_steps, history_ticks))

    # -- per tick -------------------------------------------------------------------------------
    def advance(self) -> float:
        """The next tick's deadline: the previous deadline + one period (no drift)."""
        self.deadline_s += self.period_s
        return self.deadline_s

    def service_due(self, k: int, now_s: float) -> bool:
        """Whether the executor may run before tick ``k``: every ``service_every`` ticks, and
        only while more than twice the busy-wait is left before the deadline."""
        return k % self.service_every == 0 and self.deadline_s - now_s > 2 * self.busy_wait_s

    def sleep_s(self, now_s: float) -> float:
        """How long to sleep at ``now_s`` before busy-waiting (<= 0: no sleep)."""
        return self.deadline_s - self.busy_wait_s - now_s

    def wait(self, clock: Callable[[], float], sleep: Callable[[float], None]) -> float:
        """Sleep until ``busy_wait_s`` before the deadline, busy-wait the rest on ``clock``;
        returns the tick time (the first clock reading at or after the deadline)."""
        pause = self.sleep_s(clock())
        if pause > 0:
            sleep(pause)
        tick = clock()
        while tick < self.deadline_s:
            tick = clock()
        return tick

    def record(self, k: int, tick_s: float) -> None:
        """Tick ``k`` happened at ``tick_s``: its lateness is tick_s - the deadline."""
        self.lateness_s[k % self.lateness_s.size] = tick_s - self.deadline_s

    # -- statistics -----------------------------------------------------------------------------
    def window_due(self, k: int) -> bool:
        """Whether a window ends after ``k`` ticks (every ``window_ticks``)."""
        return k % self.window_ticks == 0

    def _last_us(self, k: int, n: int) -> np.ndarray:
        size = self.lateness_s.size
        return self.lateness_s[np.arange(max(0, k - n), k) % size] * 1e6

    def window_stats(self, k: int) -> LoopStats:
        """The loop status over the last ``window_ticks`` of ``k`` (>= 1) ticks."""
        if k < 1:
            raise ValueError('window_stats: no tick yet')
        late_us = self._last_us(k, self.window_ticks)
        on_time = bool(late_us.max() < self.period_s * 1e6)
        values = [('steps', str(k)), ('window_ticks', str(late_us.size))]
        values += _spread(late_us, 'tick_lateness')
        if late_us.size > 1:
            values += _spread(np.abs(np.diff(late_us)), 'period_jitter')
        return LoopStats(on_time, 'on time' if on_time else 'a tick came more than a period late',
                         tuple(values))

    def run_summary(self, k: int) -> dict[str, float]:
        """Tick lateness and period jitter p50/p99/max [us] over the ring (the last
        ``history_ticks`` of ``k`` >= 1 ticks): keys ``tick_lateness_p50_us`` ... and
        ``period_jitter_max_us``."""
        if k < 1:
            raise ValueError('run_summary: no tick yet')
        j = self._last_us(k, self.lateness_s.size)
        dj = np.abs(np.diff(j)) if k > 1 else np.zeros(1)
        out: dict[str, float] = {}
        for name, v in (('tick_lateness', j), ('period_jitter', dj)):
            out[f'{name}_p50_us'] = float(np.percentile(v, 50))
            out[f'{name}_p99_us'] = float(np.percentile(v, 99))
            out[f'{name}_max_us'] = float(v.max())
        return out

"""A log throttle checked before the logger is called (no ROS import).

rclpy's ``throttle_duration_sec`` decides only after the logger has looked up its caller (an
``inspect`` walk with ``realpath`` and ``stat`` calls, about 0.1-6 ms here) and the message has
been formatted: on the 1 kHz path a throttled line still costs that at every sample. This
decides first, per call site, on a clock the caller passes (ns), so the line is built only when
it will be logged.
"""

from __future__ import annotations

__all__ = ['LogThrottle']


class LogThrottle:
    """At most one line per ``period_s`` and call site (any hashable key)."""

    def __init__(self, period_s: float) -> None:
        if not period_s >= 0.0:
            raise ValueError(f'period_s: must be >= 0 s, got {period_s!r}')
        self._period_ns = int(round(period_s * 1e9))
        self._next_ns: dict[object, int] = {}
        #: lines held back per site since the last one logged (for "... (N more)")
        self.suppressed: dict[object, int] = {}

    def due(self, site: object, now_ns: int) -> bool:
        """True when site's line may be logged at ``now_ns``; then the next one is due a
        period later. False counts the line as suppressed."""
        if now_ns < self._next_ns.get(site, now_ns):
            self.suppressed[site] = self.suppressed.get(site, 0) + 1
            return False
        self._next_ns[site] = now_ns + self._period_ns
        return True

    def take_suppressed(self, site: object) -> int:
        """Lines of ``site`` held back since its last logged one (and reset the count)."""
        return self.suppressed.pop(site, 0)

"""Per-sample compute time of a node's 1 kHz path, for its diagnostics. No ROS import.

Every node of the loop (controllers, simulator, CAN bridge, fake car) measures the CPU time its
own thread spends on each sample (``time.thread_time_ns``, CLOCK_THREAD_CPUTIME_ID: time the
thread ran, not wall time, so a loaded machine does not inflate it, and a first-time cost
such as a numba compile, a lazy import or a first allocation shows in full). The figures go
out in the node's diagnostics (docs/topics.md "Compute time per sample"):

- ``compute_samples``: samples measured in the window (since the last diagnostics);
- ``compute_max_us``, ``compute_p99_us``: their largest and 99th-percentile CPU time [µs];
- ``compute_worst_us``, ``compute_worst_stamp_s``: the largest of the run so far [µs] and the
  stamp [s] of that sample (a node's own time base: the sample's stamp, or its step k T).

A window holds at most ``capacity`` samples (pre-allocated: recording a sample allocates
nothing); beyond it the maximum and the worst stay exact and the p99 is that of the first
``capacity`` samples.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

__all__ = ['ComputeTimer', 'COMPUTE_KEYS', 'DEFAULT_CAPACITY']

#: The diagnostics keys, in the order of ``ComputeTimer.window_values``.
COMPUTE_KEYS = ('compute_samples', 'compute_max_us', 'compute_p99_us', 'compute_worst_us',
                'compute_worst_stamp_s')
#: Samples per window that enter the p99 (a second at 1 kHz, with room for 4x).
DEFAULT_CAPACITY = 4096


class ComputeTimer:
    """CPU time per sample of the calling thread: ``start()`` before a sample's work,
    ``stop(stamp_ns)`` after it; ``window_values()`` once per diagnostics message."""

    def __init__(self, capacity: int = DEFAULT_CAPACITY,
                 clock: Callable[[], int] = time.thread_time_ns) -> None:
        if capacity < 1:
            raise ValueError(f'ComputeTimer: capacity must be >= 1, got {capacity}')
        self._clock = clock
        self._buf = np.zeros(capacity, dtype=np.int64)
        self._n = 0              # samples in the window (also beyond capacity)
        self._max_ns = 0         # of the window
        self._t0 = 0
        #: The largest CPU time of a sample in the run so far [ns], and that sample's stamp.
        self.worst_ns = 0
        self.worst_stamp_ns = 0
        #: Samples measured in the run.
        self.samples = 0

    def start(self) -> None:
        """The sample's work begins."""
        self._t0 = self._clock()

    def stop(self, stamp_ns: int) -> int:
        """The sample (stamped ``stamp_ns``) is done; returns its CPU time [ns]."""
        dt = self._clock() - self._t0
        n = self._n
        if n < self._buf.size:
            self._buf[n] = dt
        self._n = n + 1
        self.samples += 1
        if dt > self._max_ns:
            self._max_ns = dt
        if dt > self.worst_ns:
            self.worst_ns = dt
            self.worst_stamp_ns = stamp_ns
        return dt

    def window_values(self) -> list[tuple[str, str]]:
        """The (key, value) strings of COMPUTE_KEYS for the window since the last call, which
        starts a new window. Without a sample in the window, max and p99 are 0."""
        n = min(self._n, self._buf.size)
        p99_ns = int(np.percentile(self._buf[:n], 99.0)) if n else 0
        values = [('compute_samples', str(self._n)),
                  ('compute_max_us', f'{self._max_ns / 1e3:.1f}'),
                  ('compute_p99_us', f'{p99_ns / 1e3:.1f}'),
                  ('compute_worst_us', f'{self.worst_ns / 1e3:.1f}'),
                  ('compute_worst_stamp_s', f'{self.worst_stamp_ns / 1e9:.6f}')]
        self._n = 0
        self._max_ns = 0
        return values

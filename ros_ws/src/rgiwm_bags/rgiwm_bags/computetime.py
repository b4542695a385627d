"""The compute time per sample of every node of a recorded run, from its diagnostics. No ROS.

Each node of the loop reports the CPU time its thread spent per sample in its diagnostics
(rgiwm_common.computetime; docs/topics.md "Compute time per sample"): the controllers on
``<wheel>/controller_diagnostics``, the simulator on ``/sim/diagnostics``, the CAN bridge on
``/can_bridge/diagnostics`` and the fake car on ``/fake_car/diagnostics``. This module reads
every such status of a bag and keeps, per node, the worst sample of the run and the largest
per-window p99; :func:`compute_time_lines` is the report's line (docs/bags.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from collections.abc import Iterable
from typing import Any

from rosbags.highlevel import AnyReader

__all__ = ['NodeComputeTime', 'read_compute_times', 'compute_times_of', 'compute_times_from',
           'compute_time_lines']


@dataclass(frozen=True)
class NodeComputeTime:
    """One node's compute time per sample over a run (thread CPU time)."""

    #: The diagnostics status that carried it (``rgiwm_controller/rear_left``, ...).
    status: str
    #: Samples measured (the sum of the windows' ``compute_samples``).
    samples: int
    #: The worst sample of the run [µs] and its stamp [s].
    worst_us: float
    worst_stamp_s: float
    #: The largest p99 of a window [µs] (per-second figure, the worst second).
    p99_max_us: float


def read_compute_times(bag: str | Path) -> dict[str, NodeComputeTime]:
    """{status name: NodeComputeTime} of every diagnostics status in ``bag`` that carries
    ``compute_worst_us`` (the newest worst wins: it only grows)."""
    with AnyReader([Path(bag)]) as reader:
        conns = [c for c in reader.connections
                 if c.msgtype == 'diagnostic_msgs/msg/DiagnosticArray']
        return compute_times_from(
            (st.name, {kv.key: kv.value for kv in st.values})
            for conn, _, raw in reader.messages(connections=conns)
            for st in reader.deserialize(raw, conn.msgtype).status)


def compute_times_of(run: Any) -> dict[str, NodeComputeTime]:
    """:func:`read_compute_times` of a RunData: from the diagnostics read with the run
    (rgiwm_bags.bagdata), else (a RunData built in memory) from its bag."""
    if getattr(run, 'diagnostics', None) is None:
        return read_compute_times(run.path)
    return compute_times_from((st.name, st.values) for messages in run.diagnostics.values()
                              for statuses in messages for st in statuses)


def compute_times_from(statuses: Iterable[tuple[str, dict[str, str]]]
                       ) -> dict[str, NodeComputeTime]:
    """{status name: NodeComputeTime} of (status name, values) in the order recorded."""
    out: dict[str, NodeComputeTime] = {}
    for name, values in statuses:
        if 'compute_worst_us' not in values:
            continue
        try:
            worst = float(values['compute_worst_us'])
            stamp = float(values['compute_worst_stamp_s'])
            n = int(values['compute_samples'])
            p99 = float(values['compute_p99_us'])
        except (KeyError, ValueError):
            continue
        old = out.get(name)
        if old is not None:
            n += old.samples
            p99 = max(p99, old.p99_max_us)
            if old.worst_us > worst:
                worst, stamp = old.worst_us, old.worst_stamp_s
        out[name] = NodeComputeTime(name, n, worst, stamp, p99)
    return out


def compute_time_lines(run: Any) -> list[str]:
    """The report's line for one run: the worst sample per node, worst node first (none when
    the bag has no compute-time diagnostics)."""
    times = (read_compute_times(run) if isinstance(run, (str, Path))
             else compute_times_of(run))
    if not times:
        return []
    parts = [f'{t.status} {t.worst_us / 1e3:.2f} ms at {t.worst_stamp_s:.3f} s '
             f'(p99 {t.p99_max_us / 1e3:.2f} ms)'
             for t in sorted(times.values(), key=lambda t: -t.worst_us)]
    return ['  compute time per sample (thread CPU; worst sample, worst second\'s p99): '
            + ', '.join(parts)]

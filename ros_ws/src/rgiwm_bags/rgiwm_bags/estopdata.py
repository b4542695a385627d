"""Whether, when and how long the emergency stop was engaged in a recorded run. No ROS import.

From the CAN bridge's diagnostics in the bag (``/can_bridge/diagnostics``, status
``can_bridge: emergency_stop``): the bridge publishes one report at once on every engagement
and every reset, besides its 1 Hz reports and a final one after its last frame, each with its
counters (``engaged``: engagements so far, ``engaged_at_start``: 1 when a persisted stop held
it from its start, ``resets``) and sample stamps on the bag's time axis (the encoder stamps:
``engaged_at_stamp_ns`` of the last engagement, ``reset_at_stamp_ns`` of the last reset,
``first_stamp_ns`` and ``last_stamp_ns`` of the run's samples). Reading the reports in order
gives every engagement: where the count grows, one starts; where the resets grow, it ends.

A run during which the stop was engaged is no valid run of the controller (every wheel was at
zero torque for part of it): the launcher exits with its own code for it
(rgiwm_launch.policy.EXIT_EMERGENCY_STOP) and the report says so on its first line and on its
figures (:func:`estop_verdict`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Iterable, Sequence
from typing import Any

from rosbags.highlevel import AnyReader

from rgiwm_common.contract import CAN_BRIDGE_DIAGNOSTICS

__all__ = ['Engagement', 'EstopRecord', 'engagements_from_reports', 'load_estop', 'estop_of',
           'estop_verdict', 'ESTOP_STATUS']

ESTOP_STATUS = 'can_bridge: emergency_stop'


@dataclass(frozen=True)
class Engagement:
    """One engagement: start and end (s from the run's first sample; None: the start of the
    bridge, a persisted stop, or an unknown time / the end of the run, never reset)."""

    start_s: float | None
    end_s: float | None
    at_start: bool = False


@dataclass(frozen=True)
class EstopRecord:
    """The emergency stop of one run: its engagements and the run's span (s)."""

    engagements: tuple[Engagement, ...] = ()
    #: s from the first to the last sample the bridge published (None: unknown)
    span_s: float | None = None
    #: the bag has the bridge's emergency-stop status at all
    seen: bool = False
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def engaged(self) -> bool:
        return bool(self.engagements)

    def held_s(self) -> float | None:
        """Total time held (s), when every start is known (an open one ends at the span)."""
        total = 0.0
        for e in self.engagements:
            start = 0.0 if e.at_start else e.start_s
            end = e.end_s if e.end_s is not None else self.span_s
            if start is None or end is None:
                return None
            total += max(0.0, end - start)
        return total

    def describe(self) -> str:
        """'engaged 1 time: at 0.612 s, held to the end of the run (0.888 s); 59 % of ...'."""
        parts = []
        for e in self.engagements:
            start = ('from the bridge\'s start (a persisted stop)' if e.at_start else
                     f'at {e.start_s:.3f} s' if e.start_s is not None else 'at an unknown time')
            if e.end_s is None:
                end = 'held to the end of the run'
            else:
                end = f'reset at {e.end_s:.3f} s'
            parts.append(f'{start}, {end}')
        n = len(self.engagements)
        text = f'engaged {n} time{"s" if n != 1 else ""}: ' + '; '.join(parts)
        held = self.held_s()
        if held is not None and self.span_s:
            text += (f'; zero torque on every wheel for {held:.3f} s of the '
                     f'{self.span_s:.3f} s run ({100.0 * held / self.span_s:.0f} %)')
        return text


def _int(values: dict[str, str], key: str) -> int | None:
    try:
        return int(values[key])
    except (KeyError, ValueError):
        return None


def _rel(values: dict[str, str], key: str, first_ns: int | None) -> float | None:
    """The stamp ``key`` of one report in s from the run's first sample (None: unknown)."""
    stamp = _int(values, key)
    return None if stamp is None or first_ns is None else (stamp - first_ns) / 1e9


def engagements_from_reports(reports: Iterable[dict[str, str]]) -> EstopRecord:
    """The record from the emergency-stop status values of the bridge's reports, in the order
    they were published (see the module doc)."""
    out: list[list] = []        # [start_s, end_s, at_start]
    n_eng = n_res = 0
    first = last = None
    seen = False
    for v in reports:
        seen = True
        first = _int(v, 'first_stamp_ns') if first is None else first
        last = _int(v, 'last_stamp_ns') if _int(v, 'last_stamp_ns') is not None else last

        engaged, resets = _int(v, 'engaged') or 0, _int(v, 'resets') or 0
        while n_eng < engaged:
            n_eng += 1
            at_start = n_eng == 1 and (_int(v, 'engaged_at_start') or 0) >= 1
            out.append([None if at_start else _rel(v, 'engaged_at_stamp_ns', first), None,
                        at_start])
        while n_res < resets and n_res < len(out):
            out[n_res][1] = _rel(v, 'reset_at_stamp_ns', first)
            n_res += 1
    span = (last - first) / 1e9 if first is not None and last is not None else None
    return EstopRecord(tuple(Engagement(s, e, a) for s, e, a in out), span, seen)


def load_estop(bag: str | Path) -> EstopRecord:
    """The emergency stop of the run recorded in ``bag`` (no bridge diagnostics: not seen,
    never engaged)."""
    reports = []
    with AnyReader([Path(bag)]) as reader:
        conns = [c for c in reader.connections if c.topic == CAN_BRIDGE_DIAGNOSTICS.name()]
        if not conns:   # rosbags reads every connection for an empty list
            return engagements_from_reports(reports)
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            for st in m.status:
                if st.name == ESTOP_STATUS:
                    reports.append({kv.key: kv.value for kv in st.values})
    return engagements_from_reports(reports)


def estop_of(run: Any) -> EstopRecord:
    """:func:`load_estop` of a RunData: from the diagnostics read with the run
    (rgiwm_bags.bagdata), else (a RunData built in memory) from its bag."""
    if getattr(run, 'diagnostics', None) is None:
        return load_estop(run.path)
    return engagements_from_reports(
        st.values for statuses in run.diagnostics.get(CAN_BRIDGE_DIAGNOSTICS.name(), [])
        for st in statuses if st.name == ESTOP_STATUS)


def estop_verdict(bags: Sequence[str | Path], labels: Sequence[str] | None = None
                  ) -> list[str]:
    """One ``RUN FAILED: ...`` line per bag whose run had the emergency stop engaged (none for
    the others), for the first lines of a report and the banner of its figures."""
    lines = []
    for i, bag in enumerate(bags):
        try:
            record = load_estop(bag)
        except Exception:  # noqa: BLE001 - an unreadable bag: the report's reader says why
            continue
        if record.engaged:
            label = labels[i] if labels else Path(bag).name
            lines.append(f'RUN FAILED: EMERGENCY STOP in {label}: {record.describe()}')
    return lines

"""The verdict on the runs of a report: they held, or they failed, and why. No ROS import.

Computed once by the report (rgiwm_bags.report) from the runs it read, and shown wherever a
result of the runs is shown, so that a failed run cannot be taken for a good one: the first
lines of the report (:meth:`Verdict.lines`), ``verdict`` in its JSON, a red band with the
reasons on top of every figure (rgiwm_bags.report.make_figure) and a text document at the top
of the rerun blueprint (rgiwm_bags.rerun_export). Runs that held add nothing anywhere: their
report, JSON, figures and recording are what they were without a verdict.

Each reason comes from one function of :data:`REASONS`: it takes one run (RunData) and returns
its reasons, one short line each (empty: nothing wrong). A new reason is one more such
function in that tuple, marked with :func:`reason` and the short name of what failed, which the
headline lists (``RUN FAILED (EMERGENCY STOP; commands rejected): ...``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from rgiwm_bags.bagdata import RunData
from rgiwm_bags.cansummary import can_diagnostics_of, check_can_path, written_counts
from rgiwm_bags.estopdata import estop_of

__all__ = ['REASONS', 'Verdict', 'can_path_failed', 'can_reasons', 'commands_rejected',
           'emergency_stop_engaged', 'reason', 'verdict_of']

Check = Callable[[RunData], Sequence[str]]


def reason(kind: str) -> Callable[[Check], Check]:
    """Mark a reason function with ``kind``, the short name the headline gives it."""
    def mark(check: Check) -> Check:
        check.kind = kind
        return check
    return mark


def _kind(check: Check) -> str:
    return getattr(check, 'kind', check.__name__.replace('_', ' '))


@dataclass(frozen=True)
class Verdict:
    """The runs held (no reasons) or failed with ``reasons`` (one short line each)."""

    reasons: tuple[str, ...] = ()
    #: the short names of the checks that failed, in order, each once (the headline's)
    kinds: tuple[str, ...] = ()

    @property
    def held(self) -> bool:
        """No reason to doubt the runs."""
        return not self.reasons

    @property
    def headline(self) -> str:
        """One line that says it ('' for runs that held)."""
        if self.held:
            return ''
        what = f' ({"; ".join(self.kinds)})' if self.kinds else ''
        return (f'RUN FAILED{what}: these results are not valid (not the paper\'s comparison); '
                f'{len(self.reasons)} reason{"s" if len(self.reasons) != 1 else ""}:')

    def lines(self) -> list[str]:
        """The headline and one indented line per reason (nothing for runs that held)."""
        if self.held:
            return []
        return [self.headline, *(f'  - {r}' for r in self.reasons)]

    def to_json(self) -> dict[str, Any]:
        """``{'held': ..., 'reasons': [...]}``."""
        return {'held': self.held, 'reasons': list(self.reasons)}


@reason('EMERGENCY STOP')
def emergency_stop_engaged(run: RunData) -> list[str]:
    """The operator's emergency stop was engaged during the run (the bridge's emergency-stop
    status in the bag, rgiwm_bags.estopdata): zero torque from then on, whatever the results
    show. Bags without the bridge (the simulator's) never had one."""
    record = estop_of(run)
    return [f'{run.label}: EMERGENCY STOP {record.describe()}'] if record.engaged else []


@reason('commands rejected')
def commands_rejected(run: RunData) -> list[str]:
    """The simulator rejected foreign or broken motor-torque commands (its last
    /sim/diagnostics; the run completed but its physics may be wrong)."""
    if not run.sim_rejections:
        return []
    total = sum(sum(r.values()) for r in run.sim_rejections.values())
    return [f'{run.label}: the simulator rejected {total} motor-torque '
            f'command{"s" if total != 1 else ""}']


@reason('CAN path')
def can_path_failed(run: RunData) -> list[str]:
    """A run through the CAN path (lab, car) that failed its verdict (rgiwm_bags.cansummary):
    a real-time loop that did not hold its rate, a safety check tripped in lockstep, samples
    lost. Bags without the bridge's diagnostics (the simulator's) have no CAN path."""
    return can_reasons(run.label, can_diagnostics_of(run), written_counts(run.run_info))


def can_reasons(label: str, diags: dict[str, dict[str, dict[str, str]]],
                written: dict[str, int] | None) -> list[str]:
    """:func:`can_path_failed` on a bag's CAN diagnostics (rgiwm_bags.cansummary's
    read_can_diagnostics; none: no CAN path) and its written counts: a reason per problem."""
    if not diags:
        return []
    _, ok, problems, mode = check_can_path(label, diags, written)
    if ok:
        return []
    what = ('the loop did not hold its rate' if mode == 'realtime'
            else 'the CAN path failed its checks')
    return [f'{label}: {what}: {p}' for p in problems]


#: Every reason a run can fail for, each from one function (see the module doc).
REASONS: tuple[Check, ...] = (emergency_stop_engaged, commands_rejected, can_path_failed)


def verdict_of(runs: Sequence[RunData], reasons: Sequence[Check] = REASONS) -> Verdict:
    """The verdict on ``runs``: every reason of every run, runs in their order; the kinds of
    the checks that gave one, in the order of ``reasons``."""
    found = [(check, list(check(run))) for run in runs for check in reasons]
    texts = tuple(text for _, lines in found for text in lines)
    kinds = tuple(_kind(check) for check in reasons
                  if any(lines for c, lines in found if c is check))
    return Verdict(texts, kinds)

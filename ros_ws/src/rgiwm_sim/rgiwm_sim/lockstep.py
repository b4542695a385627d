"""Which motor-torque commands the simulator applies (ROS-free; docs/topics.md, "Rejected
commands").

Lockstep: exactly one command per wheel answers step k: ``name = [<wheel>_motor]``, one
effort, stamped k T. Anything else is a foreign or broken message: it is rejected (never held,
never applied), counted per wheel and per reason, and the simulator goes on waiting for the
real answer of step k. A non-finite effort stamped k T is the wheel's (broken) answer: that
wheel gets zero torque for step k, and it is counted as a rejection too. A run that rejected
anything has wrong or suspect physics; the node ends it with exit code
``REJECTED_EXIT_CODE`` after it has completed normally.

Real time: at tick k the newest command stamped at most k T is applied (a late answer of an
earlier step is held, counted as late); a stamp after k T, a wrong joint or a non-finite
effort is rejected as in lockstep; a stamp not newer than the one applied is stale (counted,
not a rejection).

Unreadable commands (bytes on the command topic that are no JointState at all, which the node
takes raw, as bytes) carry no stamp, names or effort to judge: the gate only counts them
per wheel (:meth:`CommandGate.on_unreadable`), like the typed take before them they are never
applied and never a rejection (the exit code does not change), but they are no longer lost
without a trace.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from rgiwm_common.contract import motor_joint

__all__ = ['CommandGate', 'REASONS', 'REJECTED_EXIT_CODE']

#: Why a command was rejected, and how the summary line says it.
REASONS = {
    'stamp_behind': 'stamp before the current step',
    'stamp_ahead': 'stamp after the current step',
    'duplicate': 'second command for the step',
    'bad_joint': 'wrong joint name or effort length',
    'nonfinite': 'non-finite effort',
}
#: Exit code of sim_node for a run that completed but rejected commands (3: a run that could
#: not complete, e.g. a lockstep timeout; 2: bad parameters).
REJECTED_EXIT_CODE = 7


class CommandGate:
    """The commands of every wheel against the current step (see the module doc)."""

    def __init__(self, wheels: Sequence[str], period_ns: int, lockstep: bool = True) -> None:
        self.wheels = tuple(wheels)
        self.period_ns = int(period_ns)
        self.lockstep = lockstep
        n = len(self.wheels)
        self._joint = [[motor_joint(w)] for w in self.wheels]
        self.step = 0
        self._expected_ns = 0
        #: The torque [N m] each wheel gets over the current step.
        self.torque_nm = [0.0] * n
        self._answered = [False] * n
        #: Real time: stamp of the command applied (or held) per wheel [ns].
        self.applied_stamp_ns = [-1] * n
        self.rejected = [dict.fromkeys(REASONS, 0) for _ in self.wheels]
        self.late = [0] * n
        self.stale = [0] * n
        #: Bytes per wheel that were no JointState at all (see the module doc).
        self.unreadable = [0] * n
        self.closed = False

    def open_step(self, k: int) -> None:
        """Step k begins: its samples are about to go out; from now its answers are due."""
        self.step = k
        self._expected_ns = k * self.period_ns
        answered = self._answered
        for i in range(len(answered)):
            answered[i] = False

    def close(self) -> None:
        """The run is over: later commands are ignored (not examined, not counted)."""
        self.closed = True

    def on_command(self, i: int, stamp_ns: int, names: Sequence[str],
                   efforts: Sequence[float]) -> str | None:
        """One command of wheel ``i``: None when it answers the current step, else why not (a
        key of REASONS, or 'stale' in real time, or 'closed')."""
        if self.closed:
            return 'closed'
        if len(efforts) != 1 or names != self._joint[i]:
            reason = 'bad_joint'
        elif stamp_ns > self._expected_ns:
            reason = 'stamp_ahead'
        elif self.lockstep:
            if stamp_ns < self._expected_ns:
                reason = 'stamp_behind'
            elif self._answered[i]:
                reason = 'duplicate'
            else:
                self._answered[i] = True
                value = efforts[0]
                if math.isfinite(value):
                    self.torque_nm[i] = value
                    return None
                self.torque_nm[i] = 0.0
                reason = 'nonfinite'
        else:
            if stamp_ns <= self.applied_stamp_ns[i]:
                self.stale[i] += 1
                return 'stale'
            self.applied_stamp_ns[i] = stamp_ns
            value = efforts[0]
            if math.isfinite(value):
                self.torque_nm[i] = value
                return None
            self.torque_nm[i] = 0.0
            reason = 'nonfinite'
        self.rejected[i][reason] += 1
        return reason

    def on_unreadable(self, i: int) -> bool:
        """Bytes on wheel ``i``'s command topic that are no command at all: counted (not a
        rejection, nothing applied). False once the run is closed (then not counted)."""
        if self.closed:
            return False
        self.unreadable[i] += 1
        return True

    def waiting(self) -> list[int]:
        """Lockstep: the wheels whose answer to the current step has not come."""
        return [i for i, done in enumerate(self._answered) if not done]

    def count_late(self) -> None:
        """Real time, at the tick: count the wheels whose newest command is older than the
        current step (their last command is held)."""
        for i, stamp in enumerate(self.applied_stamp_ns):
            if stamp < self._expected_ns:
                self.late[i] += 1

    def rejected_total(self, i: int | None = None) -> int:
        """Rejected commands of wheel ``i`` (all wheels: None)."""
        rows = self.rejected if i is None else [self.rejected[i]]
        return sum(sum(r.values()) for r in rows)

    def summary(self) -> str:
        """The end-of-run line; empty when nothing was rejected."""
        total = self.rejected_total()
        if not total:
            return ''
        parts = []
        for w, counts in zip(self.wheels, self.rejected):
            items = [f'{n} {REASONS[r]}' for r, n in counts.items() if n]
            if items:
                parts.append(f'{w}: ' + ', '.join(items))
        return (f'sim: rejected {total} command{"s" if total != 1 else ""} '
                f'({"; ".join(parts)}); the run\'s physics may be wrong')

"""The keys of the simulator's /sim/diagnostics (docs/topics.md), declared once: the node builds
its statuses with them (rgiwm_sim.node) and the bag reader parses them (rgiwm_bags.bagdata).
No ROS import.

One status per wheel, named ``rgiwm_sim/<wheel>``, carries the command counters: the total of
rejected motor-torque commands under ``rejected_commands`` and one ``rejected_<reason>`` per
reason of the command gate (rgiwm_sim.lockstep.REASONS); the status ``rgiwm_sim/compute``
carries the compute time per step.
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = ['STATUS_PREFIX', 'COMPUTE_STATUS', 'REJECTED_TOTAL_KEY', 'REJECTED_KEY_PREFIX',
           'wheel_status_name', 'rejected_key', 'wheel_of_status', 'rejections_of']

#: every status of the simulator is named ``rgiwm_sim/<part>``
STATUS_PREFIX = 'rgiwm_sim/'
#: the status with the compute time per step (not a wheel)
COMPUTE_STATUS = f'{STATUS_PREFIX}compute'
#: a wheel's total of rejected motor-torque commands
REJECTED_TOTAL_KEY = 'rejected_commands'
#: a wheel's rejected commands of one reason: ``rejected_<reason>``
REJECTED_KEY_PREFIX = 'rejected_'


def wheel_status_name(wheel: str) -> str:
    """The name of a wheel's status."""
    return f'{STATUS_PREFIX}{wheel}'


def rejected_key(reason: str) -> str:
    """The key of a wheel's count of commands rejected for ``reason``."""
    return f'{REJECTED_KEY_PREFIX}{reason}'


def wheel_of_status(name: str, values: Mapping[str, str]) -> str | None:
    """The wheel of a wheel's status (its name and values), None for any other status."""
    if not name.startswith(STATUS_PREFIX) or REJECTED_TOTAL_KEY not in values:
        return None
    return name[len(STATUS_PREFIX):]


def rejections_of(values: Mapping[str, str]) -> dict[str, int]:
    """{reason: count} of a wheel's status values, only the reasons that occurred (a value
    that is not a count is no reason)."""
    return {k[len(REJECTED_KEY_PREFIX):]: int(v) for k, v in values.items()
            if k.startswith(REJECTED_KEY_PREFIX) and k != REJECTED_TOTAL_KEY
            and v.isdigit() and int(v)}

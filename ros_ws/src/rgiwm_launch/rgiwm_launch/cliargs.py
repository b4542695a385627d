"""Command-line values of the launcher and of scripts/sim.sh: one definition, stdlib only.

scripts/sim.sh runs this file with the system's python3 *before* its set-up (no venv, no build
needed), so a bad ``--duration`` or ``--methods`` fails at once, in one line, exit code 2::

    python3 cliargs.py --duration 10 --methods "conventional proposed"

The launcher (rgiwm_launch.cli) calls the same functions. Nothing here imports the workspace:
METHODS repeats rgiwm_control.design.METHODS (a test keeps them equal).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence

__all__ = ['METHODS', 'MAX_DURATION_S', 'ArgumentError', 'parse_duration', 'parse_methods',
           'parse_domain_id', 'DOMAIN_ID_MAX']

#: The control methods of the paper (rgiwm_control.design.METHODS).
METHODS = ('proposed', 'conventional')

#: Longest run [s of simulation time] the launcher accepts. A lockstep run of the whole graph
#: takes about 1.3 s of wall time per simulated second on this (loaded) 2-core machine, and a
#: bag holds about 1.4 MB per simulated second (measured: 14 MB for the 10 s of paper_start;
#: docs/architecture.md): 600 s is ~13 min and ~0.85 GB per method, which the report still
#: reads into memory at once. Longer studies belong in the in-process batch runs
#: (rgiwm_batch), not in the node graph.
MAX_DURATION_S = 600.0

#: Highest ROS domain ID that is safe on Linux (the ports of higher IDs overlap the ephemeral
#: range); scripts/env.sh enforces the same.
DOMAIN_ID_MAX = 101


class ArgumentError(ValueError):
    """A bad command-line value; the message names the argument and the allowed range."""


def parse_duration(text: str, name: str = '--duration') -> float:
    """Run length [s]: a finite number with 0 < duration <= MAX_DURATION_S."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and 0.0 < value <= MAX_DURATION_S):
        raise ArgumentError(f'{name}: must be a number of seconds with 0 < {name[2:]} <= '
                            f'{MAX_DURATION_S:g}, got {text!r}')
    return value


def parse_methods(text: str, name: str = '--methods') -> tuple[str, ...]:
    """A space- or comma-separated list of known methods, each at most once, at least one."""
    methods = tuple(m for m in text.replace(',', ' ').split() if m)
    known = ', '.join(METHODS)
    if not methods:
        raise ArgumentError(f'{name}: give at least one method (known: {known})')
    for m in methods:
        if m not in METHODS:
            raise ArgumentError(f'{name}: unknown method {m!r} (known: {known})')
    if len(set(methods)) != len(methods):
        raise ArgumentError(f'{name}: a method is listed twice in {text!r} (known: {known})')
    return methods


def parse_domain_id(text: str, name: str = '--domain-id') -> int:
    """A ROS domain ID, an integer 0..DOMAIN_ID_MAX."""
    try:
        value = int(text, 10)
    except (TypeError, ValueError):
        value = -1
    if not 0 <= value <= DOMAIN_ID_MAX:
        raise ArgumentError(f'{name}: must be an integer 0..{DOMAIN_ID_MAX}, got {text!r}')
    return value


def main(argv: Sequence[str] | None = None) -> int:
    """Validate ``--duration S``, ``--methods LIST``, ``--domain-id N`` (each optional;
    ``--env-domain-id N`` checks N as the value of RGIWM_SIM_DOMAIN_ID)."""
    args = list(sys.argv[1:] if argv is None else argv)
    checks = {'--duration': parse_duration, '--methods': parse_methods,
              '--domain-id': parse_domain_id,
              '--env-domain-id': lambda v, _: parse_domain_id(v, 'RGIWM_SIM_DOMAIN_ID')}
    prog = 'sim.sh'
    try:
        while args:
            flag = args.pop(0)
            if flag == '--prog' and args:
                prog = args.pop(0)
                continue
            if flag not in checks:
                raise ArgumentError(f'{flag}: not an argument this check knows')
            if not args:
                raise ArgumentError(f'{flag}: needs a value')
            checks[flag](args.pop(0), flag)
    except ArgumentError as err:
        print(f'{prog}: {err}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""Fixtures of the repository-level system tests.

They run inside the private network namespace of scripts/test.sh; a session that finds any
interface besides lo, or DDS not limited to localhost, stops before starting a single node.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / 'helpers'))

from rgiwm_testproc import Finished, interface_names, start, stop  # noqa: E402


@pytest.fixture(scope='session', autouse=True)
def _confined() -> None:
    """Refuse to run outside a loopback-only namespace with the project's environment."""
    names = interface_names()
    if names != ['lo']:
        pytest.exit(f'tests/ must run inside the private network namespace of scripts/test.sh '
                    f'(this one has {names}): run scripts/test.sh', returncode=3)
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        pytest.exit('ROS_AUTOMATIC_DISCOVERY_RANGE is not LOCALHOST: run scripts/test.sh',
                    returncode=3)


class Processes:
    """Processes started with scripts/env.sh; whatever is still running at teardown gets SIGINT."""

    def __init__(self) -> None:
        self._running: list[subprocess.Popen[str]] = []

    def start(self, argv: Sequence[str], unset: Sequence[str] = ()) -> subprocess.Popen[str]:
        """Start ``argv`` in the project's environment (stdout/stderr captured)."""
        proc = start(argv, unset)
        self._running.append(proc)
        return proc

    def stop(self, proc: subprocess.Popen[str], timeout_s: float = 10.0) -> Finished:
        """SIGINT, wait up to ``timeout_s`` [s], SIGKILL if needed."""
        end = stop(proc, timeout_s)
        if proc in self._running:
            self._running.remove(proc)
        return end

    def stop_all(self) -> None:
        for proc in list(self._running):
            self.stop(proc)


@pytest.fixture
def processes() -> Iterator[Processes]:
    """Start helper processes through scripts/env.sh; all are ended at teardown."""
    procs = Processes()
    try:
        yield procs
    finally:
        procs.stop_all()

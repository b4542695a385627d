"""Fixtures of the repository-level system tests.

They run inside the private network namespace of scripts/test.sh; a session that finds any
interface besides lo, or DDS not limited to localhost, stops before starting a single node.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / 'helpers'))

from rgiwm_testproc import Processes, interface_names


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


@pytest.fixture
def processes() -> Iterator[Processes]:
    """Start helper processes through scripts/env.sh; all are ended at teardown."""
    procs = Processes()
    try:
        yield procs
    finally:
        procs.stop_all()

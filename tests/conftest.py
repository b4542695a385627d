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

from rgiwm_common.loopback import NotLoopbackOnlyError, require_loopback_only
from rgiwm_testproc import Processes


@pytest.fixture(scope='session', autouse=True)
def _confined() -> None:
    """Refuse to run outside a loopback-only namespace with the project's environment."""
    try:
        require_loopback_only('tests/')   # the kernel's list of this namespace's interfaces
    except NotLoopbackOnlyError as err:
        pytest.exit(f'{err}: run scripts/test.sh', returncode=3)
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

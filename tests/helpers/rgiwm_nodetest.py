"""Shared pieces of the node-level process tests (sim node, controller nodes, closed loop).

Imported by ros_ws/src/rgiwm_sim/test/test_sim_node.py, ros_ws/src/rgiwm_control/test/
test_nodes.py and tests/test_graph_closed_loop.py (they put this directory on sys.path). No ROS
import: every process that initialises rclpy is started through scripts/env.sh by
rgiwm_testproc.start, inside the private network namespace of scripts/test.sh.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest
import yaml

from rgiwm_common.loopback import NotLoopbackOnlyError, require_loopback_only
from rgiwm_testproc import HELPERS, ROOT, Finished, Processes

__all__ = ['ROOT', 'HELPERS', 'PLANT_FILE', 'CONTROLLER_FILE', 'SCENARIO_FILE', 'executable',
           'require_confined', 'Processes', 'edited_params', 'wait_for_file', 'wait_exit',
           'read_json', 'descendants', 'end_pids']

PLANT_FILE: Path = ROOT / 'ros_ws/src/rgiwm_sim/config/plant.yaml'
CONTROLLER_FILE: Path = ROOT / 'ros_ws/src/rgiwm_control/config/controller.yaml'
SCENARIO_FILE: Path = ROOT / 'ros_ws/src/rgiwm_control/config/paper_start.yaml'


def executable(package: str, name: str) -> str:
    """Path of an ament_python executable in the workspace's install space (as scripts/sim.sh)."""
    path = ROOT / 'ros_ws' / 'install' / package / 'lib' / package / name
    if not path.exists():
        pytest.fail(f'{path} is missing: build the workspace (scripts/setup.sh)')
    return str(path)


def require_confined() -> None:
    """pytest.fail unless this process is in a loopback-only namespace with DDS on localhost."""
    try:
        require_loopback_only('node tests')   # the kernel's list of this namespace's interfaces
    except NotLoopbackOnlyError as err:
        pytest.fail(f'{err}: run scripts/test.sh')
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        pytest.fail('ROS_AUTOMATIC_DISCOVERY_RANGE is not LOCALHOST: run scripts/test.sh')


def wait_exit(procs: Processes, proc: subprocess.Popen[str], timeout_s: float,
              what: str) -> Finished:
    """Wait for ``proc`` to end by itself within ``timeout_s`` [s]; pytest.fail otherwise
    (after stopping it, with its stderr in the message)."""
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        end = procs.stop(proc)
        pytest.fail(f'{what} did not end within {timeout_s} s; stderr:\n{end.stderr[-3000:]}')
    return procs.stop(proc)


def wait_for_file(path: Path, procs: Sequence[subprocess.Popen[str]], timeout_s: float,
                  what: str) -> None:
    """Wait until ``path`` exists; pytest.fail after ``timeout_s`` [s] or if a process died."""
    end = time.monotonic() + timeout_s
    while not path.exists():
        dead = [p for p in procs if p.poll() is not None]
        if dead:
            pytest.fail(f'{what}: a process ended early (rc {dead[0].returncode}): '
                        f'{dead[0].stderr.read()[-3000:] if dead[0].stderr else ""}')
        if time.monotonic() > end:
            pytest.fail(f'{what}: {path.name} not there within {timeout_s} s')
        time.sleep(0.02)


def edited_params(source: Path, target: Path, node_name: str,
                  edit: Callable[[dict[str, Any]], None]) -> Path:
    """Copy the ROS parameter file ``source`` to ``target`` with ``edit`` applied in place to
    the ``ros__parameters`` mapping of ``node_name``; returns ``target``."""
    doc = yaml.safe_load(source.read_text(encoding='utf-8'))
    edit(doc[node_name]['ros__parameters'])
    target.write_text(yaml.safe_dump(doc, sort_keys=False), encoding='utf-8')
    return target


def read_json(path: Path, what: str) -> dict[str, Any]:
    """The JSON a probe wrote; pytest.fail if it is missing."""
    if not path.exists():
        pytest.fail(f'{what} wrote no {path.name}')
    return json.loads(path.read_text(encoding='utf-8'))


def _cmdline(pid: int) -> bytes | None:
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes()
    except OSError:
        return None


def descendants(pid: int) -> dict[int, bytes]:
    """Every process below ``pid`` (children, grandchildren, ...) with its command line."""
    out = subprocess.run(['ps', '-eo', 'pid=,ppid='], capture_output=True, text=True).stdout
    children: dict[int, list[int]] = {}
    for line in out.splitlines():
        child, parent = (int(x) for x in line.split())
        children.setdefault(parent, []).append(child)
    found: dict[int, bytes] = {}
    todo = [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            cmd = _cmdline(child)
            if cmd is not None:
                found[child] = cmd
            todo.append(child)
    return found


def end_pids(pids: dict[int, bytes], timeout_s: float = 10.0) -> list[int]:
    """SIGINT each process of ``pids`` (from :func:`descendants`) that still runs the same
    command line, wait up to ``timeout_s`` [s], SIGKILL the rest; returns the pids that needed
    SIGKILL. For the children a stopped script may have left behind (ours: started below a
    process of this test); the command-line check keeps a reused pid safe."""
    def ours(pid: int) -> bool:
        return _cmdline(pid) == pids[pid]

    live = [p for p in pids if ours(p)]
    for pid in live:
        os.kill(pid, signal.SIGINT)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and any(ours(p) for p in live):
        time.sleep(0.1)
    killed = [p for p in live if ours(p)]
    for pid in killed:
        os.kill(pid, signal.SIGKILL)
    return killed

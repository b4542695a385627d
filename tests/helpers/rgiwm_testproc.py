"""Start and end processes with the project's environment (scripts/env.sh), for system tests.

Used by tests/conftest.py and by the helper scripts next to this file. No ROS import: the
processes started here are the ones that initialise rclpy, always through scripts/env.sh.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    'ROOT',
    'HELPERS',
    'Finished',
    'env_command',
    'start',
    'stop',
    'interface_names',
    'last_json_line',
    'Processes',
]

ROOT: Path = Path(__file__).resolve().parents[2]
"""The checkout whose scripts/env.sh is sourced."""
HELPERS: Path = Path(__file__).resolve().parent
"""This directory (the helper node scripts)."""


@dataclass(frozen=True)
class Finished:
    """How a process ended: exit code, its stdout and stderr, and whether it had to be killed."""

    returncode: int
    stdout: str
    stderr: str
    killed: bool


def env_command(argv: Sequence[str], unset: Sequence[str] = ()) -> list[str]:
    """Return a command line that runs ``argv`` in the environment of scripts/env.sh.

    ``unset`` names variables removed after env.sh (the confinement test uses it to show what
    happens without ROS_AUTOMATIC_DISCOVERY_RANGE). Exit code 97 means env.sh failed.
    """
    script = 'source "$0/scripts/env.sh" || exit 97; '
    script += ''.join(f'unset {name}; ' for name in unset)
    script += 'exec "$@"'
    return ['bash', '-c', script, str(ROOT), *argv]


def start(argv: Sequence[str], unset: Sequence[str] = ()) -> subprocess.Popen[str]:
    """Start ``argv`` through :func:`env_command`, stdout and stderr captured as text."""
    return subprocess.Popen(
        env_command(argv, unset), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        cwd=ROOT, env=os.environ.copy())


def stop(proc: subprocess.Popen[str], timeout_s: float = 10.0) -> Finished:
    """End ``proc`` the way a user would: SIGINT, wait up to ``timeout_s`` [s], then SIGKILL.

    A process that already exited is only collected. ``killed`` tells whether SIGKILL was needed.
    """
    killed = False
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        killed = True
    return Finished(proc.returncode, out, err, killed)


def interface_names() -> list[str]:
    """Network interfaces of this process's network namespace (from ``ip -j link show``).

    (/sys/class/net is not remounted by ``unshare -n``, so it would show the host's.)
    """
    out = subprocess.run(['ip', '-j', 'link', 'show'], check=True, capture_output=True,
                         text=True).stdout
    return [link['ifname'] for link in json.loads(out)]


def last_json_line(text: str) -> dict:
    """The last line of ``text`` that parses as a JSON object (helpers report that way)."""
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith('{'):
            try:
                value = json.loads(line)
            except ValueError:
                continue
            if isinstance(value, dict):
                return value
    raise ValueError(f'no JSON object line in output:\n{text}')


class Processes:
    """Processes started with scripts/env.sh; whatever is still running at teardown gets SIGINT."""

    def __init__(self) -> None:
        self._running: list[subprocess.Popen[str]] = []

    def start(self, argv: Sequence[str | Path], unset: Sequence[str] = ()) -> subprocess.Popen[str]:
        """Start ``argv`` in the project's environment (stdout/stderr captured)."""
        proc = start([str(a) for a in argv], unset)
        self._running.append(proc)
        return proc

    def stop(self, proc: subprocess.Popen[str], timeout_s: float = 10.0) -> Finished:
        """SIGINT (if still running), wait up to ``timeout_s`` [s], SIGKILL if needed."""
        end = stop(proc, timeout_s)
        if proc in self._running:
            self._running.remove(proc)
        return end

    def stop_all(self) -> None:
        """Stop every process still running."""
        for proc in list(self._running):
            self.stop(proc)

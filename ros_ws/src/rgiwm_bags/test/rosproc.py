"""Starting and ending ROS node processes in rgiwm_bags' tests (not collected by pytest).

Every process started here initialises rclpy, so :func:`require_confined` refuses to run unless
DDS is confined to loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST from scripts/env.sh, inside
a private network namespace with nothing but ``lo``, as scripts/test.sh sets up).
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def require_confined():
    """pytest.fail unless DDS stays on loopback (see the module docstring)."""
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        pytest.fail('ROS_AUTOMATIC_DISCOVERY_RANGE is not LOCALHOST: run through scripts/test.sh')
    out = subprocess.run(['ip', '-j', 'link', 'show'], capture_output=True, text=True, check=True)
    others = [link['ifname'] for link in json.loads(out.stdout) if link['ifname'] != 'lo']
    if others:
        pytest.fail(f'not in a private network namespace (interfaces {others}): run through '
                    'scripts/test.sh')


class Proc:
    """A child process whose stdout lines are collected by a thread."""

    def __init__(self, args, name):
        self.name = name
        self.p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, bufsize=1)
        self.lines = []
        self.err_lines = []
        self._t = threading.Thread(target=self._read, args=(self.p.stdout, self.lines), daemon=True)
        self._e = threading.Thread(target=self._read, args=(self.p.stderr, self.err_lines),
                                   daemon=True)
        self._t.start()
        self._e.start()

    @staticmethod
    def _read(stream, into):
        for line in stream:
            into.append(line.rstrip('\n'))

    def wait_line(self, prefix, timeout_s=20.0):
        """The first stdout line starting with ``prefix``; pytest.fail after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if line.startswith(prefix):
                    return line
            if self.p.poll() is not None and not self._t.is_alive():
                break
            time.sleep(0.02)
        pytest.fail(f'{self.name}: no line "{prefix}" within {timeout_s} s '
                    f'(rc={self.p.poll()}):\n' + '\n'.join(self.lines + self.err_lines))

    def stop(self, sig=signal.SIGINT, timeout_s=20.0):
        """Send ``sig`` (if still running) and wait; returns the exit code."""
        if self.p.poll() is None:
            self.p.send_signal(sig)
        try:
            rc = self.p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait(5)
            pytest.fail(f'{self.name}: did not end within {timeout_s} s after {sig!r}')
        self._t.join(5)
        self._e.join(5)
        return rc

    def ensure_dead(self):
        """Cleanup: SIGINT, then SIGKILL if needed (no-op if already ended)."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)


def start_recorder(*args):
    """The recorder node as a process (python -m rgiwm_bags.recorder ARGS)."""
    return Proc([sys.executable, '-m', 'rgiwm_bags.recorder', *map(str, args)], 'recorder')


def start_publisher(*args):
    """publisher_helper.py ARGS as a process."""
    return Proc([sys.executable, str(HERE / 'publisher_helper.py'), *map(str, args)], 'publisher')

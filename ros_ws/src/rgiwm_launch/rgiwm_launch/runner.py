"""Start, watch and stop the processes of one Graph. No ROS import: the ROS graph is seen
through a :class:`GraphView` (rgiwm_launch.watcher.RclpyGraphView in the launcher, a fake in
the tests).

Sequence of a run:

1. foreign-publisher check of every graph topic (nothing may publish there yet);
2. the recorder; wait until its node has a subscription on every topic it records
   (``GraphView.subscriptions``: no log text is read), watching it and the foreign publishers;
3. the other processes in the Graph's order (the lockstep simulator last: it waits for the
   controllers and the recorder, the controllers arm once it and the recorder listen; the
   runner reports each controller's arming when its encoder subscription appears, and fails
   the start-up when one has not armed within ``ready_timeout_s``);
4. watch: every ``poll_s`` each process's status, every ``check_period_s`` the publishers of
   every topic. The driver's exit 0 is the normal end. Anything else (another process ending,
   the driver failing, a foreign publisher, SIGINT/SIGTERM to the launcher) ends the run;
5. stop in the Graph's stop order (SIGINT to each process of a rank, wait, SIGKILL after its
   ``stop_timeout_s``), whatever happened before; then the exit status of every process (5:
   the process saw a foreign publisher, the CAN bridge on its torque commands; that outranks
   an interruption).

Every process writes stdout and stderr to ``<log_dir>/<name>.log``; lines of processes with an
``echo`` filter also go to the launcher's stderr (progress), prefixed.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Protocol
from collections.abc import Callable, Sequence

from rgiwm_launch import priority as prio
from rgiwm_launch.graph import Graph, ProcessSpec
from rgiwm_launch.policy import (EXIT_BAD_INPUT, EXIT_FOREIGN_PUBLISHER, EXIT_INTERRUPTED,
                                 Failure, driver_failure, foreign_exit_failure, foreign_failure,
                                 foreign_publishers, process_failure, refusal_failure,
                                 startup_failure, stop_failure, unidentified_failure,
                                 unidentified_topics)

__all__ = ['GraphView', 'Runner', 'Running']


class GraphView(Protocol):
    """What the runner needs to know about the ROS graph of its domain."""

    def publishers(self, topic: str) -> list[str]:
        """Fully qualified node name of each publisher endpoint on ``topic``."""

    def subscriptions(self, topic: str) -> list[str]:
        """Fully qualified node name of each subscription endpoint on ``topic``."""


def _child_setup() -> None:  # runs in the child between fork and exec
    # Own process group: a Ctrl-C on the terminal reaches the launcher only, which then stops
    # the graph in order. And die with the launcher (SIGTERM if it is killed).
    os.setpgid(0, 0)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


@dataclass
class Running:
    """A started process."""

    spec: ProcessSpec
    proc: subprocess.Popen
    log: Path
    echo: threading.Thread | None = None
    stop_requested: bool = False
    killed: bool = False
    #: CPU seconds (user + system, every thread) the process had used when it was asked to
    #: stop (or when it was last seen running): /proc/<pid>/stat; None if never read.
    cpu_s: float | None = None
    #: The same when the run was on (every controller armed): cpu_s - cpu_on_s is the run's.
    cpu_on_s: float | None = None


@dataclass
class Runner:
    """Runs one Graph (see the module doc). ``run()`` returns None or the first Failure."""

    graph: Graph
    log_dir: Path
    env: dict[str, str]
    view: GraphView
    domain_id: int
    stop_event: threading.Event = field(default_factory=threading.Event)
    err: IO[str] = sys.stderr
    prefix: str = ''
    ready_timeout_s: float = 60.0
    check_period_s: float = 0.5
    poll_s: float = 0.05
    #: Failures found after the first (reported, they do not change the exit code).
    later: list[Failure] = field(default_factory=list)
    running: list[Running] = field(default_factory=list)
    #: Seconds a publisher may stay unidentified (node not yet known) before it counts as
    #: foreign (rgiwm_launch.policy.UNKNOWN_NODE).
    unknown_grace_s: float = 10.0
    #: rgiwm_launch.priority: 'none' or 'fifo' (set on the processes with an rt_rank or a
    #: nice value once every controller armed); ``permission``: priority.Permission (default:
    #: this process's, probed when needed).
    priority: str = 'none'
    permission: object | None = None
    #: called with (name, PID) of every process started so far, after each start (the
    #: launcher's run record, rgiwm_common.liveruns)
    on_started: Callable[[list[tuple[str, int]]], None] | None = None
    _unknown_since: dict[str, float] = field(default_factory=dict)

    # --- messages -----------------------------------------------------------------------------
    def say(self, text: str) -> None:
        """A line on the launcher's stderr."""
        print(f'{self.prefix}[launch] {text}', file=self.err, flush=True)

    def log_of(self, name: str) -> Path:
        """Where the log of process ``name`` goes."""
        return self.log_dir / f'{name}.log'

    # --- processes ----------------------------------------------------------------------------
    def _echo(self, pipe: IO[bytes], log: IO[bytes], spec: ProcessSpec) -> None:
        with log:
            for raw in iter(pipe.readline, b''):
                log.write(raw)
                log.flush()
                line = raw.decode('utf-8', 'replace').rstrip('\n')
                if any(s in line for s in spec.echo):
                    print(f'{self.prefix}{line}', file=self.err, flush=True)
        pipe.close()

    def start(self, spec: ProcessSpec) -> Running:
        """Start ``spec`` with its log file."""
        log_path = self.log_of(spec.name)
        log = open(log_path, 'wb')
        if spec.echo:
            proc = subprocess.Popen(spec.argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, env=self.env,
                                    preexec_fn=_child_setup)
            thread = threading.Thread(target=self._echo, args=(proc.stdout, log, spec),
                                      name=f'echo-{spec.name}', daemon=True)
            thread.start()
        else:
            with log:
                proc = subprocess.Popen(spec.argv, stdin=subprocess.DEVNULL, stdout=log,
                                        stderr=subprocess.STDOUT, env=self.env,
                                        preexec_fn=_child_setup)
            thread = None
        r = Running(spec, proc, log_path, thread)
        self.running.append(r)
        if self.on_started is not None:
            self.on_started([(x.spec.name, x.proc.pid) for x in self.running])
        return r

    def _ended(self) -> Running | None:
        """A process that ended without being asked to (driver last, so that a process that
        died just before the driver's normal end is not missed)."""
        ended = [r for r in self.running if not r.stop_requested and r.proc.poll() is not None]
        ended.sort(key=lambda r: r.spec.driver)
        return ended[0] if ended else None

    def _failure_of_ended(self, r: Running, phase: str) -> Failure | None:
        rc = r.proc.returncode
        if rc == EXIT_BAD_INPUT and not r.spec.driver:
            return refusal_failure(r.spec.name, str(r.log))
        if rc == EXIT_FOREIGN_PUBLISHER and not r.spec.driver:
            return foreign_exit_failure(r.spec.name, str(r.log))
        if r.spec.driver and phase == 'during the run':
            return None if rc == 0 else driver_failure(r.spec.name, rc, str(r.log))
        if r.spec.driver and rc != 0:
            return driver_failure(r.spec.name, rc, str(r.log))
        return process_failure(r.spec.name, rc, str(r.log), phase)

    # --- graph checks -------------------------------------------------------------------------
    def _foreign(self) -> Failure | None:
        observed = {t: self.view.publishers(t) for t in self.graph.publishers}
        started = {r.spec.node for r in self.running}
        found = foreign_publishers(self.graph.publishers, observed, started)
        if found:
            return foreign_failure(found, self.domain_id)
        now = time.monotonic()
        unknown = unidentified_topics(observed)
        self._unknown_since = {t: self._unknown_since.get(t, now) for t in unknown}
        for topic, since in sorted(self._unknown_since.items()):
            if now - since > self.unknown_grace_s:
                return unidentified_failure(topic, self.unknown_grace_s, self.domain_id)
        return None

    def _recorder_ready(self) -> bool:
        node = self.graph.recorder_node
        return all(node in self.view.subscriptions(t) for t in self.graph.recorder_topics)

    def _interrupted(self) -> Failure:
        return Failure(EXIT_INTERRUPTED, 'interrupted: the graph was stopped in order')

    # --- the run ------------------------------------------------------------------------------
    def run(self) -> Failure | None:
        """Start, watch, stop (see the module doc)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        failure = None
        try:
            failure = self._startup()
            if failure is None:
                failure = self._watch()
        finally:
            later = self._stop_all()
        if failure is not None:
            later = [f for f in later if not (f.process and f.process == failure.process)]
            foreign = [f for f in later if f.code == EXIT_FOREIGN_PUBLISHER]
            if failure.code == EXIT_INTERRUPTED and foreign:
                # a foreign publisher seen by a process (the CAN bridge) decides the code even
                # when the run was ended by Ctrl-C: the run was not clean
                later = [failure] + [f for f in later if f is not foreign[0]]
                failure = foreign[0]
        elif later:
            failure, later = later[0], later[1:]
        self.later.extend(later)
        return failure

    def _startup(self) -> Failure | None:
        failure = self._foreign()
        if failure is not None:
            return failure
        recorder = [p for p in self.graph.processes if p.node == self.graph.recorder_node]
        others = [p for p in self.graph.processes if p.node != self.graph.recorder_node]
        for spec in recorder:
            r = self.start(spec)
            deadline = time.monotonic() + self.ready_timeout_s
            next_check = time.monotonic() + self.check_period_s
            while not self._recorder_ready():
                if self.stop_event.is_set():
                    return self._interrupted()
                if r.proc.poll() is not None:
                    return self._failure_of_ended(r, 'during start-up')
                now = time.monotonic()
                if now > deadline:
                    return startup_failure(
                        f'the recorder ({spec.node}) did not subscribe to all '
                        f'{len(self.graph.recorder_topics)} topics', self.ready_timeout_s,
                        str(r.log), spec.name)
                if now >= next_check:
                    next_check = now + self.check_period_s
                    failure = self._foreign()
                    if failure is not None:
                        return failure
                time.sleep(self.poll_s)
            self.say(f'recorder ready: subscribed to {len(self.graph.recorder_topics)} topics')
        for spec in others:
            ended = self._ended()
            if ended is not None:
                return self._failure_of_ended(ended, 'during start-up')
            if self.stop_event.is_set():
                return self._interrupted()
            self.start(spec)
        return None

    def _watch(self) -> Failure | None:
        armed: set[str] = set()
        next_check = 0.0
        arm_deadline = time.monotonic() + self.ready_timeout_s
        armed_at: float | None = None
        while True:
            if self.stop_event.is_set():
                return self._interrupted()
            if (self.graph.run_for_s is not None and armed_at is not None
                    and time.monotonic() - armed_at >= self.graph.run_for_s):
                self.say(f'{self.graph.run_for_s:g} s since every controller armed: the run '
                         'ends')
                return None
            ended = self._ended()
            if ended is not None:
                return self._failure_of_ended(ended, 'during the run')
            now = time.monotonic()
            if now >= next_check:
                next_check = now + self.check_period_s
                self._sample_cpu()
                failure = self._foreign()
                if failure is not None:
                    return failure
                if len(armed) < len(self.graph.armed_on):
                    for node, topic in self.graph.armed_on.items():
                        if node not in armed and node in self.view.subscriptions(topic):
                            armed.add(node)
                            self.say(f'armed: {node} subscribed to {topic}')
                    if len(armed) == len(self.graph.armed_on):
                        armed_at = time.monotonic()
                        self.say('all controllers armed: the run is on')
                        self._sample_cpu()
                        for r in self.running:
                            r.cpu_on_s = r.cpu_s
                        self._set_priorities()
                    elif now > arm_deadline:
                        node, topic = next((n, t) for n, t in self.graph.armed_on.items()
                                           if n not in armed)
                        name = next((r.spec.name for r in self.running if r.spec.node == node),
                                    node)
                        return startup_failure(
                            f'{node} did not arm (no subscription on {topic})',
                            self.ready_timeout_s, str(self.log_of(name)), name)
            time.sleep(self.poll_s)

    def _set_priorities(self) -> None:
        """The real-time priorities, once the run is on (rgiwm_launch.priority)."""
        if self.priority == 'none':
            return
        permission = self.permission or prio.probe_permission()
        settings, warning = prio.plan([r.spec for r in self.running], self.priority, permission)
        if warning:
            self.say(warning)
        by_name = {r.spec.name: r for r in self.running}
        for s in settings:
            r = by_name[s.process]
            if r.proc.poll() is None:
                self.say(f'priority: {prio.apply(s, r.proc.pid)}')

    def _sample_cpu(self) -> None:
        for r in self.running:
            if r.proc.returncode is None:
                cpu = process_cpu_s(r.proc.pid)
                if cpu is not None:
                    r.cpu_s = cpu

    def _stop_all(self) -> list[Failure]:
        failures: list[Failure] = []
        # The CPU of the run itself (before any shutdown work): every process still running
        # now, the ones that ended (the driver) as last seen by the watch loop (<= 0.5 s before).
        self._sample_cpu()
        if any(r.cpu_s is not None for r in self.running):
            self.say('CPU s at stop: ' + ', '.join(
                f'{r.spec.name} {r.cpu_s:.2f}' for r in self.running if r.cpu_s is not None))
        if any(r.cpu_on_s is not None and r.cpu_s is not None for r in self.running):
            self.say('CPU s since the run was on: ' + ', '.join(
                f'{r.spec.name} {r.cpu_s - r.cpu_on_s:.2f}' for r in self.running
                if r.cpu_s is not None and r.cpu_on_s is not None))
        for rank in sorted({r.spec.stop_rank for r in self.running}):
            group = [r for r in self.running if r.spec.stop_rank == rank]
            for r in group:
                if r.proc.poll() is None:
                    r.stop_requested = True
                    try:
                        r.proc.send_signal(signal.SIGINT)
                    except ProcessLookupError:
                        pass
            for r in group:
                if r.stop_requested:
                    try:
                        r.proc.wait(timeout=r.spec.stop_timeout_s)
                    except subprocess.TimeoutExpired:
                        r.proc.kill()
                        r.proc.wait()
                        r.killed = True
                if r.echo is not None:
                    r.echo.join(timeout=5.0)
        for r in self.running:
            rc = r.proc.returncode
            if r.stop_requested:
                if r.killed or rc != 0:
                    failures.append(stop_failure(r.spec.name, rc, str(r.log), r.killed))
            else:
                failure = self._failure_of_ended(r, 'during the run')
                if failure is not None:
                    failures.append(failure)
        return failures


def parse_proc_stat_cpu_s(stat: str, ticks_per_s: float) -> float:
    """utime + stime of a /proc/<pid>/stat line, in s (fields 14 and 15; the command name in
    parentheses may itself contain spaces and parentheses)."""
    fields = stat[stat.rindex(')') + 2:].split()
    return (int(fields[11]) + int(fields[12])) / ticks_per_s


def process_cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) of a running process; None if unreadable."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
        return parse_proc_stat_cpu_s(stat, os.sysconf('SC_CLK_TCK'))
    except (OSError, ValueError, IndexError):
        return None


def tail(path: Path, n: int = 5) -> Sequence[str]:
    """The last ``n`` lines of a log file (for the failure message)."""
    try:
        lines = path.read_text(encoding='utf-8', errors='replace').splitlines()
    except OSError:
        return []
    return lines[-n:]

"""``rgiwm_launch compare``: the main job (scripts/sim.sh), the paper's comparison of the
methods, one graph launcher (``rgiwm_launch sim``) per method, then the report. No ROS import.

The launchers run at the same time, each on a ROS domain of its own (lockstep: each result is
what it is alone, bit for bit; docs/performance.md "The main job"), or one after the other
(``in_turn``: a forced domain, RGIWM_SIM_IN_TURN=1). Each launcher and the report run in a
process group of their own (as the runner's processes: rgiwm_launch.runner), so that a Ctrl-C
on the terminal (SIGINT to the whole process group) reaches this process only, which then stops
them in order: SIGINT to every launcher still running (each stops its graph in order and closes
its bag), and waits for every one of them before it returns. The first run that fails on its
own stops the others the same way and is named; its exit code is passed on
(rgiwm_launch.policy.comparison_outcome). A run whose simulator rejected commands
(EXIT_REJECTED) left a whole bag: the report still runs, then the comparison fails with that
code.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from rgiwm_launch.policy import (EXIT_INTERRUPTED, EXIT_REJECTED, ComparisonOutcome,
                                 comparison_outcome, ends_the_comparison)
from rgiwm_launch.runner import _child_setup

__all__ = ['Child', 'Supervisor', 'session_paths']


@dataclass
class Child:
    """A started launcher (or the report) and how it ended."""

    name: str
    proc: subprocess.Popen
    stop_requested: bool = False
    code: int | None = None


@dataclass
class Supervisor:
    """Starts children in their own process groups, watches them, stops them in order.

    ``stop_event``: set by the SIGINT/SIGTERM handler (or a test); every child still running is
    then asked to stop (SIGINT) and waited for.
    """

    stop_event: threading.Event = field(default_factory=threading.Event)
    poll_s: float = 0.05
    #: How the children ended, in that order: (name, exit code, asked to stop).
    ended: list[tuple[str, int, bool]] = field(default_factory=list)
    children: list[Child] = field(default_factory=list)

    def start(self, name: str, argv: Sequence[str], **popen) -> Child:
        """Start ``argv`` (stdin closed) in a process group of its own."""
        proc = subprocess.Popen(list(argv), stdin=subprocess.DEVNULL, preexec_fn=_child_setup,
                                **popen)
        child = Child(name, proc)
        self.children.append(child)
        return child

    def stop_all(self) -> None:
        """SIGINT to every child still running that was not asked yet."""
        for c in self.children:
            if c.code is None and not c.stop_requested and c.proc.poll() is None:
                c.stop_requested = True
                try:
                    c.proc.send_signal(signal.SIGINT)
                except ProcessLookupError:
                    pass

    def wait(self, stop_on_failure: Callable[[int], bool] = ends_the_comparison) -> None:
        """Until every child has ended. A child that ends on its own with a code for which
        ``stop_on_failure`` is true, or the stop event, stops all the others."""
        while True:
            running = 0
            for c in self.children:
                if c.code is not None:
                    continue
                rc = c.proc.poll()
                if rc is None:
                    running += 1
                    continue
                c.code = rc
                self.ended.append((c.name, rc, c.stop_requested))
                if not c.stop_requested and stop_on_failure(rc):
                    self.stop_all()
            if self.stop_event.is_set():
                self.stop_all()
            if not running:
                return
            time.sleep(self.poll_s)


def session_paths(bags_dir: Path, stamp: str, scenario: str, methods: Sequence[str]
                  ) -> tuple[Path, dict[str, Path]]:
    """The session directory (report, figures, logs) and each method's bag."""
    return (bags_dir / f'{stamp}_{scenario}_comparison',
            {m: bags_dir / f'{stamp}_{scenario}_{m}' for m in methods})


def _tee(pipe: IO[str], out: IO[str], path: Path) -> None:
    with open(path, 'w', encoding='utf-8') as f:
        for line in pipe:
            f.write(line)
            out.write(line)
            out.flush()


def run_comparison(methods: Sequence[str], launcher_argv: Callable[[str, Path, Path], list[str]],
                   session: Path, bags: dict[str, Path], in_turn: bool,
                   header: Callable[[str], str], prog: str, stop_event: threading.Event,
                   err: IO[str] = sys.stderr,
                   out: IO[str] = sys.stdout) -> int:
    """The launchers (``launcher_argv(method, bag, log_dir)``), then the report; the exit code.
    ``header(method)``: the line said before a method's launcher starts."""
    sup = Supervisor(stop_event)
    (session / 'logs').mkdir(parents=True, exist_ok=True)

    def launch(method: str) -> None:
        print(header(method), file=err, flush=True)
        sup.start(method, launcher_argv(method, bags[method], session / 'logs' / method))

    if in_turn:
        for method in methods:
            if stop_event.is_set():
                break
            launch(method)
            sup.wait()
            if any(not asked and ends_the_comparison(code) for _, code, asked in sup.ended):
                break
    else:
        for method in methods:
            launch(method)
        sup.wait()
    outcome: ComparisonOutcome = comparison_outcome(sup.ended, stop_event.is_set())
    if outcome.failed:
        print(f'{prog}: the {outcome.failed} run failed (exit code {outcome.code}); logs in '
              f'{session / "logs" / outcome.failed}', file=err, flush=True)
        return outcome.code
    if not outcome.report:
        print(f'{prog}: interrupted: every run was stopped in order, their bags closed; logs in '
              f'{session / "logs"}', file=err, flush=True)
        return outcome.code

    print('== report ==', file=err, flush=True)
    paths = [str(bags[m]) for m in methods]
    report = sup.start('report', ['report', *paths, '--png', str(session / 'fig7.png'),
                                  '--rrd', str(session / 'comparison.rrd'),
                                  '--json', str(session / 'metrics.json')],
                       stdout=subprocess.PIPE, text=True)
    tee = threading.Thread(target=_tee, args=(report.proc.stdout, out, session / 'report.txt'),
                           daemon=True)
    tee.start()
    sup.wait(stop_on_failure=lambda _: False)
    tee.join()
    if stop_event.is_set():
        print(f'{prog}: interrupted during the report; the bags are whole: {" ".join(paths)}',
              file=err, flush=True)
        return EXIT_INTERRUPTED
    if report.code:
        return report.code
    print(file=out)
    print(f'bags:    {" ".join(paths)}', file=out)
    print(f'table:   {session / "report.txt"} (metrics: {session / "metrics.json"})', file=out)
    print(f'figure:  {session / "fig7.png"}', file=out)
    print(f'rerun:   {session / "comparison.rrd"}  (scripts/view.sh {" ".join(paths)})', file=out)
    print(f'logs:    {session / "logs"}', file=out, flush=True)
    rejected = [m for m in methods if m in outcome.rejected]
    if rejected:
        first = rejected[0]
        print(f'{prog}: FAILED: the simulator rejected foreign or broken motor-torque commands '
              f'in the {", ".join(rejected)} run (see RUN FAILED in the report; logs in '
              f'{session / "logs" / first})', file=err, flush=True)
        return EXIT_REJECTED
    return outcome.code

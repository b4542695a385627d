"""Decisions of the launcher: foreign publishers, the exit code, the one line. No ROS, no I/O.

Exit codes of ``rgiwm_launch`` (and so of scripts/sim.sh):

==== =====================================================================================
0    the run ended normally: the driver (lockstep simulator) exited 0, every other process
     stopped cleanly when asked, the recorder closed a complete bag
2    bad input: an argument, a parameter file, or files that disagree (nothing was started)
N    the driver exited with code N (1..125): the simulator's own verdict, passed through
     (3: lockstep start-up failed or a command was missing; 7: the run completed but the
     simulator rejected foreign or broken commands, rgiwm_sim.lockstep.REJECTED_EXIT_CODE:
     the bag is complete, its physics may be wrong)
4    another process of the graph ended unexpectedly or failed (recorder killed, ENOSPC, a
     controller crashed, a process that did not stop when asked, an incomplete bag)
5    a foreign publisher on one of the graph's topics: seen by the launcher, or by the CAN
     bridge on a wheel's torque commands (its own exit code 5, rgiwm_can_bridge.node.
     EXIT_FOREIGN_PUBLISHER); a foreign publisher outranks an interruption (130): a car run
     stopped with Ctrl-C after one was seen exits 5
6    start-up failed: the recorder (or a controller) did not become ready in time
10   the run completed, but the emergency stop was engaged during it (lab, car: every wheel
     held at zero torque for part of it, rgiwm_bags.estopdata); the bag is complete, the
     run is no valid run of the controller
130  interrupted (SIGINT / SIGTERM to the launcher): the graph was stopped in order
==== =====================================================================================

The first failure decides the code; later ones (processes that fail while being stopped
because of it) are reported but do not change it, except that a foreign publisher (5) reported
by a process when it stops replaces an interruption (130).

``rgiwm_launch compare`` (scripts/sim.sh: one launcher per method) passes on the code of the
run that failed first (:func:`comparison_outcome`): a run whose code :func:`ends_the_comparison`
stops the others; 7 (EXIT_REJECTED) does not (the bag is whole: the report still runs, then the
comparison exits 7); 130 when it was interrupted before any run failed.
"""

from __future__ import annotations

from pathlib import Path

import signal
from dataclasses import dataclass
from collections.abc import Iterable, Mapping

__all__ = ['EXIT_OK', 'EXIT_BAD_INPUT', 'EXIT_PROCESS_FAILED', 'EXIT_FOREIGN_PUBLISHER',
           'EXIT_STARTUP', 'EXIT_EMERGENCY_STOP', 'EXIT_INTERRUPTED', 'Failure', 'describe_status',
           'foreign_publishers', 'ForeignPublisher', 'driver_failure', 'process_failure',
           'stop_failure', 'foreign_failure', 'startup_failure', 'SEPARATE_RUNS_HINT',
           'bag_problem', 'UNKNOWN_NODE', 'unidentified_topics', 'unidentified_failure',
           'EXIT_REJECTED', 'ends_the_comparison', 'ComparisonOutcome', 'comparison_outcome',
           'foreign_exit_failure', 'refusal_failure']

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_PROCESS_FAILED = 4
EXIT_FOREIGN_PUBLISHER = 5
EXIT_STARTUP = 6
#: The simulator completed the run but rejected foreign or broken commands
#: (rgiwm_sim.lockstep.REJECTED_EXIT_CODE; a test keeps them equal): the bag is whole.
EXIT_REJECTED = 7
#: A complete lab or car run during which the emergency stop was engaged (the bag shows it).
EXIT_EMERGENCY_STOP = 10
EXIT_INTERRUPTED = 130

SEPARATE_RUNS_HINT = (
    'separate the runs: give each its own ROS domain (leave --domain-id and '
    'RGIWM_SIM_DOMAIN_ID unset and the launcher takes a free one) or its own network namespace')


@dataclass(frozen=True)
class Failure:
    """Why a run failed: the exit code and the one line that says so."""

    code: int
    line: str
    #: The process concerned (its log is worth showing), if any.
    process: str = ''


def describe_status(returncode: int) -> str:
    """'exit code 3' or 'killed by SIGKILL' for a Popen returncode."""
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f'signal {-returncode}'
        return f'killed by {name}'
    return f'exit code {returncode}'


def driver_failure(name: str, returncode: int, log: str) -> Failure:
    """The driver (lockstep simulator) ended with a non-zero status: pass its code through."""
    code = returncode if 1 <= returncode <= 125 else EXIT_PROCESS_FAILED
    return Failure(code, f'{name} failed ({describe_status(returncode)}); log: {log}', name)


def process_failure(name: str, returncode: int, log: str, phase: str) -> Failure:
    """A process other than the driver ended on its own (``phase``: 'during start-up', ...)."""
    return Failure(EXIT_PROCESS_FAILED,
                   f'{name} ended unexpectedly {phase} ({describe_status(returncode)}); '
                   f'the run was stopped; log: {log}', name)


def refusal_failure(name: str, log: str) -> Failure:
    """A process that refused to run (exit 2: bad input, or the CAN bridge finding no encoder
    samples on the bus): exit 2 with its own one-line reason (its last ``error:`` line)."""
    reason = _last_error_line(log)
    return Failure(EXIT_BAD_INPUT, f'{name} refused to run: {reason or "exit code 2"}', name)


def _last_error_line(log: str) -> str:
    """The process's own reason: the last line of its log that starts with ``error: ``."""
    reason = ''
    try:
        for line in Path(log).read_text(encoding='utf-8', errors='replace').splitlines():
            if line.startswith('error: '):
                reason = line[len('error: '):]
    except OSError:
        pass
    return reason


def foreign_exit_failure(name: str, log: str) -> Failure:
    """A process that exited 5 (EXIT_FOREIGN_PUBLISHER): it saw a foreign publisher (the CAN
    bridge on a wheel's torque commands); its own ``error:`` line says where."""
    reason = _last_error_line(log) or 'a foreign publisher (exit code 5)'
    return Failure(EXIT_FOREIGN_PUBLISHER,
                   f'{name} saw a foreign publisher: {reason}; log: {log}', name)


def stop_failure(name: str, returncode: int | None, log: str, killed: bool) -> Failure:
    """A process asked to stop (SIGINT) that failed or had to be killed (exit 5: it saw a
    foreign publisher, :func:`foreign_exit_failure`)."""
    if not killed and returncode == EXIT_FOREIGN_PUBLISHER:
        return foreign_exit_failure(name, log)
    if killed:
        what = 'did not stop after SIGINT and was killed'
    else:
        what = f'failed while stopping ({describe_status(returncode or 0)})'
    return Failure(EXIT_PROCESS_FAILED, f'{name} {what}; log: {log}', name)


def startup_failure(what: str, timeout_s: float, log: str, name: str = '') -> Failure:
    """Something did not become ready within ``timeout_s``."""
    return Failure(EXIT_STARTUP, f'start-up: {what} within {timeout_s:g} s; log: {log}', name)


#: What a GraphView reports for an endpoint whose node is not known yet. Fast DDS discovers an
#: endpoint before the node information of its participant (rmw's ros_discovery_info), and for
#: that moment the graph says "_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_". Such endpoints are
#: not judged until they have stayed unknown for a grace period (rgiwm_launch.runner).
UNKNOWN_NODE = '?'


@dataclass(frozen=True)
class ForeignPublisher:
    """A publisher on a graph topic that the graph does not account for."""

    topic: str
    node: str
    #: Endpoints of that node on the topic, and how many the graph expects of it (0: foreign).
    count: int
    expected: int
    #: The nodes expected to publish on the topic.
    expected_nodes: tuple[str, ...]


def foreign_publishers(expected: Mapping[str, Mapping[str, int]],
                       observed: Mapping[str, Iterable[str]],
                       running: Iterable[str] | None = None) -> list[ForeignPublisher]:
    """Publishers in ``observed`` (topic -> node of each publisher endpoint) that the graph does
    not expect: a node not in ``expected[topic]``, or more endpoints of an expected node than it
    has (a second run with the same node names on this domain). Endpoints of a node not
    identified yet (UNKNOWN_NODE) are left out: see :func:`unidentified_topics`.

    ``running``: the graph's nodes started so far; a publisher of an expected node that has not
    been started yet is foreign too (before the run, every publisher is). None = all started.
    """
    started = None if running is None else set(running)
    out: list[ForeignPublisher] = []
    for topic in sorted(observed):
        want = dict(expected.get(topic, {}))
        if started is not None:
            want = {n: c for n, c in want.items() if n in started}
        counts: dict[str, int] = {}
        for node in observed[topic]:
            if node != UNKNOWN_NODE:
                counts[node] = counts.get(node, 0) + 1
        for node in sorted(counts):
            if counts[node] > want.get(node, 0):
                out.append(ForeignPublisher(topic, node, counts[node], want.get(node, 0),
                                            tuple(sorted(expected.get(topic, {})))))
    return out


def unidentified_topics(observed: Mapping[str, Iterable[str]]) -> list[str]:
    """Topics that have a publisher whose node is not identified (yet)."""
    return sorted(t for t, nodes in observed.items() if UNKNOWN_NODE in list(nodes))


def unidentified_failure(topic: str, grace_s: float, domain_id: int) -> Failure:
    """A publisher that stayed unidentified for ``grace_s``: a foreign one (not an rclpy/rclcpp
    node, e.g. a plain DDS writer)."""
    return Failure(EXIT_FOREIGN_PUBLISHER,
                   f'foreign publisher on {topic}: a DDS writer whose ROS node stayed unknown for '
                   f'{grace_s:g} s, ROS domain {domain_id}; the run was stopped; '
                   f'{SEPARATE_RUNS_HINT}')


def foreign_failure(found: list[ForeignPublisher], domain_id: int) -> Failure:
    """The one line for the first foreign publisher found."""
    f = found[0]
    if f.expected:
        who = (f'{f.count} publishers from node {f.node} (expected {f.expected}): another run '
               f'with the same node names is on this domain')
    else:
        who = f'node {f.node}'
        if f.expected_nodes:
            who += f' (expected only {", ".join(f.expected_nodes)})'
    more = f' (and {len(found) - 1} more)' if len(found) > 1 else ''
    return Failure(EXIT_FOREIGN_PUBLISHER,
                   f'foreign publisher on {f.topic}: {who}, ROS domain {domain_id}{more}; '
                   f'the run was stopped; {SEPARATE_RUNS_HINT}')


def bag_problem(run_info: Mapping | None, required_topics: Iterable[str],
                expected_counts: Mapping[str, int] | None = None) -> str:
    """What is wrong with a bag as its run.yaml describes it ('' if nothing).

    The recorder writes run.yaml when it closes the bag: ``closed_cleanly``, and per topic
    ``received`` and ``written``. A bag is complete when it was closed cleanly, every received
    message was written, each of ``required_topics`` has at least one message, and each topic
    of ``expected_counts`` exactly that many samples (a lockstep run's per-step topics: one
    sample per step; fewer means the recorder fell more than the publishers' history behind).
    A topic of batches (ground truth: ``recorder_batch_steps`` samples per message) counts its
    ``samples``, any other its ``written`` messages (one sample each).
    """
    if not run_info:
        return 'no run.yaml (the recorder did not close the bag)'
    if not run_info.get('closed_cleanly'):
        return 'run.yaml: closed_cleanly is not true'
    topics = run_info.get('topics') or {}
    for name, counts in sorted(topics.items()):
        received, written = counts.get('received', 0), counts.get('written', 0)
        if written != received:
            return f'run.yaml: {name}: received {received} but wrote {written}'
    for name in required_topics:
        if not (topics.get(name) or {}).get('written'):
            return f'run.yaml: {name}: no message written'
    for name, n in sorted((expected_counts or {}).items()):
        counts = topics.get(name) or {}
        what = 'samples' if 'samples' in counts else 'messages'
        written = counts.get('samples', counts.get('written', 0))
        if written != n:
            lost = f' ({n - written} lost samples)' if written < n else ''
            return f'run.yaml: {name}: {written} {what} written, the run had {n} steps{lost}'
    return ''


def ends_the_comparison(code: int) -> bool:
    """Whether a run's exit code stops the other runs of a comparison: anything but a normal
    end and EXIT_REJECTED (whose bag is whole, so the report still runs)."""
    return code not in (EXIT_OK, EXIT_REJECTED)


@dataclass(frozen=True)
class ComparisonOutcome:
    """What a comparison of runs (one launcher per method) ends with."""

    #: The exit code, before the report: the failed run's, EXIT_INTERRUPTED, or EXIT_OK
    #: (the report runs; then EXIT_REJECTED when ``rejected`` is not empty).
    code: int
    #: The method whose run failed first ('' if none).
    failed: str = ''
    #: Methods whose simulator rejected commands (EXIT_REJECTED), in the order they ended.
    rejected: tuple[str, ...] = ()

    @property
    def report(self) -> bool:
        """Whether the report runs (every bag whole)."""
        return self.code == EXIT_OK


def comparison_outcome(ended: Iterable[tuple[str, int, bool]], interrupted: bool
                       ) -> ComparisonOutcome:
    """The outcome of a comparison from its runs, in the order they ended: (method, exit code,
    whether the run had been asked to stop). The first run that failed on its own decides (a
    run asked to stop because of it, or of an interrupt, ends with 130 and decides nothing);
    without one, an interrupt is EXIT_INTERRUPTED."""
    ended = list(ended)
    for method, code, asked in ended:
        if not asked and ends_the_comparison(code):
            return ComparisonOutcome(code, method)
    if interrupted:
        return ComparisonOutcome(EXIT_INTERRUPTED)
    for method, code, _ in ended:
        if ends_the_comparison(code):   # asked to stop, but not by a failure: still no bag
            return ComparisonOutcome(code, method)
    return ComparisonOutcome(EXIT_OK, rejected=tuple(m for m, c, _ in ended
                                                     if c == EXIT_REJECTED))

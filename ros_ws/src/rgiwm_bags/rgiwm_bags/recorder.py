"""The recorder node: rgiwm's topics into a rosbag2 MCAP bag (rosbags' writer, no rosbag2).

Thin wrapper around :class:`rgiwm_bags.bagwriter.BagWriter`:

- subscribes at start-up to every topic of docs/topics.md for both wheels (or the topics given
  with ``--topics``), with the types known up front, so no discovery wait; ``raw=True``: the
  serialized CDR bytes go to the bag unchanged;
- QoS: reliable, keep-last with a deep history (``--depth``, 10000 by default, 10 s at 1 kHz)
  so that it may fall behind for a while without losing a message; transient-local depth 1
  on the latched ``<wheel>/torque_reference``;
- takes its messages in batches (``--executor batch``, the default): one rcl wait set over
  all its raw subscriptions (``rgiwm_common.noderun.SubscriptionWaiter``), woken at most every
  ``--batch-period`` s (5 ms), then every queued message of every subscription in one go, in
  arrival order per topic (:class:`BatchPace`). A 1 kHz topic queues 5 messages per 5 ms batch
  against a history of ``--depth`` (10000): the batch uses 0.05 % of it. The rclpy executor
  is never spun (no parameter services: nothing else of the node needs it). ``events`` and
  ``single`` take each message through rclpy's executors instead (the earlier loop);
  ``RGIWM_RECORDER_EXECUTOR`` sets the default (benchmarks);
- time stamps: the MCAP log time is the take time (``time.time_ns()`` when the message is
  taken, wall clock): in batch mode up to one batch period (+ the take) after the DDS
  reception; monotonic in file order like a receive time; the analysis uses ``header.stamp``;
- prints ``recorder: ready`` (stdout, flushed) once every subscription exists;
- runs and stops like every rgiwm node (``rgiwm_common.noderun.run_node``: SIGINT/SIGTERM set
  a flag that the loop checks); on the first signal it drains what is already queued (until
  nothing came for ``--drain-idle`` s, at most ``--drain-timeout`` s: :class:`Drain`), closes
  the bag (MCAP summary, metadata.yaml, run.yaml with the counts) and prints per-topic counts;
  a second signal skips the drain (the bag is still closed). Exit code 0 after a clean close,
  1 when the loop failed (the bag is closed all the same), 2 for bad arguments or a bag that
  cannot be created;
- flushes the bag every ``--flush-period`` s (0.5): a SIGKILL loses at most that, and
  ``bag_reindex BAG`` makes the bag readable again.

Usage (after ``source scripts/env.sh``, inside the network namespace of the project)::

    recorder --scenario paper_ramp --method proposed --attach config/plant.yaml ...
    recorder --output /tmp/mybag --topics /rear_left/encoders /my/topic=std_msgs/msg/Float64
"""

from __future__ import annotations

import argparse
import functools
import importlib
import math
import os
import re
import sys
import time
from pathlib import Path
from typing import Any
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.utilities import remove_ros_args

from rgiwm_common import ParameterError
from rgiwm_common.cli import (SAFE_NAME_PATTERN, ArgumentParser, existing_file, finite_float,
                              int_range, one_line, safe_name)
from rgiwm_common.contract import LATCHED_QOS, RECORDER_DEPTH, QosSpec, topic_by_name
from rgiwm_common.contract_ros import qos_profile, topic_qos
from rgiwm_common.noderun import StopFlag, SubscriptionWaiter, run_node

from rgiwm_bags.bagwriter import (WHEELS, BagWriter, BagWriterError, TopicSpec, default_output_dir,
                                  default_topics, git_info, make_typestore, parse_topic_args)

__all__ = ['BatchPace', 'Drain', 'main', 'parse_args']


#: ROS node names: a letter or '_', then letters, digits and '_'.
_NODE_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_]{0,63}')
#: Bounds of the recorder's numeric arguments.
MAX_DEPTH = 100_000
MAX_PERIOD_S = 60.0
MAX_DRAIN_TIMEOUT_S = 600.0
MAX_BATCH_PERIOD_S = 1.0
#: The recorder's loops (--executor).
EXECUTORS = ('batch', 'events', 'single')


def _node_name(text: str) -> str:
    if not _NODE_NAME.fullmatch(text):
        raise argparse.ArgumentTypeError(f'must match {_NODE_NAME.pattern} (a ROS node name), '
                                         f'got {text!r}')
    return text


def _wheel(text: str) -> str:
    if text not in WHEELS:
        raise argparse.ArgumentTypeError(f'must be one of {", ".join(WHEELS)}, got {text!r}')
    return text


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """Parse the recorder's command line (ROS arguments already removed).

    A bad value exits 2 with one line naming the argument and its range (rgiwm_common.cli).
    """
    ap = ArgumentParser(prog='recorder', description='Record rgiwm topics into a '
                        'rosbag2 MCAP bag (see docs/bags.md).')
    ap.add_argument('--output', '-o', type=Path,
                    help='bag directory to create, must not exist; its parent must (default: '
                         '<bags-dir>/<date-time>_<scenario>_<method>)')
    ap.add_argument('--bags-dir', type=Path, default=None,
                    help='parent of the default output (default: $RGIWM_ROOT/bags or ./bags)')
    ap.add_argument('--scenario', type=safe_name, default='unnamed',
                    help=f'scenario name (run.yaml, bag name): {SAFE_NAME_PATTERN}')
    ap.add_argument('--method', type=safe_name, default='unknown',
                    help='proposed | conventional (run.yaml, bag name)')
    ap.add_argument('--attach', nargs='*', type=existing_file, default=[], metavar='FILE',
                    help='parameter files used by the run: copied into the bag\'s params/')
    ap.add_argument('--topics', nargs='*', default=None, metavar='TOPIC[=TYPE]',
                    help='record only these (default: every topic of docs/topics.md)')
    ap.add_argument('--latched', nargs='*', default=[], metavar='TOPIC',
                    help='of --topics, those to record transient-local')
    ap.add_argument('--wheels', nargs='*', type=_wheel, default=list(WHEELS),
                    help=f'wheel namespaces, of {", ".join(WHEELS)}')
    ap.add_argument('--depth', type=int_range(1, MAX_DEPTH), default=RECORDER_DEPTH,
                    help=f'history depth of the volatile subscriptions, 1..{MAX_DEPTH} '
                         f'(default {RECORDER_DEPTH})')
    ap.add_argument('--flush-period', type=finite_float(0.0, MAX_PERIOD_S, lo_open=True, unit='s'),
                    default=0.5, help=f'seconds between flushes, in (0, {MAX_PERIOD_S:g}]')
    ap.add_argument('--drain-idle', type=finite_float(0.0, MAX_PERIOD_S, lo_open=True, unit='s'),
                    default=0.3, help='on stop: close once nothing arrived for this many seconds')
    ap.add_argument('--drain-timeout',
                    type=finite_float(0.0, MAX_DRAIN_TIMEOUT_S, lo_open=True, unit='s'),
                    default=5.0, help='on stop: close after this many seconds at the latest')
    default_executor = os.environ.get('RGIWM_RECORDER_EXECUTOR', 'batch')
    if default_executor not in EXECUTORS:
        ap.error(f'environment RGIWM_RECORDER_EXECUTOR: must be one of {", ".join(EXECUTORS)}, '
                 f'got {default_executor!r}')
    ap.add_argument('--executor', choices=EXECUTORS, default=default_executor,
                    help="'batch' (default: one wait set, every queued message taken every "
                         "--batch-period s), or rclpy's executors per message: 'events' "
                         "(rclpy.experimental.EventsExecutor) or 'single' "
                         "(SingleThreadedExecutor)")
    ap.add_argument('--batch-period',
                    type=finite_float(0.0, MAX_BATCH_PERIOD_S, lo_open=True, unit='s'),
                    default=0.005, help=f'batch: at most one take per this many s, in (0, '
                                        f'{MAX_BATCH_PERIOD_S:g}] (default 0.005)')
    ap.add_argument('--node-name', type=_node_name, default='recorder')
    args = ap.parse_args(argv)
    if args.output is not None:
        if args.output.exists():
            ap.error(f'argument --output: {args.output} exists already (a new bag directory)')
        if not args.output.parent.is_dir():
            ap.error(f'argument --output: directory {args.output.parent} does not exist')
    if args.latched:
        listed = {'/' + t.partition('=')[0].strip().lstrip('/') for t in args.topics or []}
        for name in args.latched:
            if '/' + name.lstrip('/') not in listed:
                ap.error(f'argument --latched: {name} is not one of --topics')
    if args.bags_dir is not None and args.bags_dir.exists() and not args.bags_dir.is_dir():
        ap.error(f'argument --bags-dir: {args.bags_dir} is not a directory')
    return args


def _message_class(msgtype: str) -> Any:
    pkg, kind, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ImportError, AttributeError) as err:
        raise BagWriterError(f'cannot import the Python class of {msgtype}: {err} '
                             '(is the workspace built and scripts/env.sh sourced?)') from err


def _qos(spec: TopicSpec, depth: int) -> Any:
    """The subscription QoS of ``spec``: the contract's (contract_ros.topic_qos), ``depth``
    deep if volatile; a topic outside the contract, or one recorded latched against the
    contract (``--latched``), gets the contract's latched QoS or a volatile one ``depth`` deep."""
    try:
        topic, _ = topic_by_name(spec.name)
    except KeyError:
        topic = None
    if topic is not None and topic.qos.transient_local == spec.latched:
        return topic_qos(topic, depth)
    return qos_profile(LATCHED_QOS if spec.latched else QosSpec(depth=depth))


class BatchPace:
    """When the batch recorder takes its next batch (ROS-free; s of one monotonic clock).

    The loop waits until some message is queued (any subscription), then
    ``sleep_s(now_s)`` says how long to let more queue up so that two takes are at least
    ``period_s`` apart; after the take, ``taken(now_s)``. An idle recorder thus sleeps in
    the wait; a busy one wakes once per period and takes everything queued.
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.last_take_s = -math.inf
        self.takes = 0

    def sleep_s(self, now_s: float) -> float:
        """Seconds to sleep before the next take (0: take now)."""
        return max(0.0, self.last_take_s + self.period_s - now_s)

    def taken(self, now_s: float) -> None:
        """A take ended at ``now_s``."""
        self.last_take_s = now_s
        self.takes += 1


class Drain:
    """When the recorder closes its bag after a stop request (ROS-free; times in s of one
    monotonic clock, given by the caller).

    ``poll(received_total, now_s)`` after every spin notes when the last message came;
    ``done(now_s, signals, stop_at_s)`` is True once ``signals`` (stop requests so far) is 2 or
    more, or since the first one (at ``stop_at_s``) nothing came for ``idle_s``, or
    ``timeout_s`` have passed.
    """

    def __init__(self, idle_s: float, timeout_s: float, now_s: float) -> None:
        self.idle_s = idle_s
        self.timeout_s = timeout_s
        self.last_message_s = now_s
        self._seen = 0

    def poll(self, received_total: int, now_s: float) -> None:
        """The count of messages received so far, at ``now_s``."""
        if received_total != self._seen:
            self._seen = received_total
            self.last_message_s = now_s

    def done(self, now_s: float, signals: int, stop_at_s: float) -> bool:
        """Whether to close now (see the class doc); False while no stop was requested."""
        if signals < 1:
            return False
        return (signals > 1 or now_s - self.last_message_s >= self.idle_s
                or now_s - stop_at_s >= self.timeout_s)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the recorder until SIGINT or SIGTERM; returns the exit code."""
    argv = list(sys.argv if argv is None else ['recorder', *argv])
    args = parse_args(remove_ros_args(argv)[1:])
    try:
        topics, classes, writer = _open_bag(args, argv)
    except (BagWriterError, ParameterError, OSError) as err:
        print(f'recorder: error: {one_line(err)}', file=sys.stderr)
        return 2

    batch = args.executor == 'batch'
    subscriptions: list[Any] = []

    def make_node() -> Any:
        # batch: the executor is never spun, so no parameter services that nobody would serve
        node = rclpy.create_node(args.node_name, start_parameter_services=not batch)
        write = writer.write
        for i, (spec, cls) in enumerate(zip(topics, classes)):
            def callback(data: bytes, i: int = i) -> None:
                write(i, time.time_ns(), data)
            subscriptions.append(node.create_subscription(
                cls, spec.name, callback, _qos(spec, args.depth), raw=True))
        return node

    def make_executor() -> Any:
        if args.executor == 'events':
            return EventsExecutor()
        return SingleThreadedExecutor()

    def record(node: Any, executor: Any, stop: StopFlag) -> int:
        if batch:
            pace = BatchPace(args.batch_period)
            spin = _batch_spin(SubscriptionWaiter(node, subscriptions), pace, writer, stop)
        else:
            pace = None
            spin = functools.partial(executor.spin_once, timeout_sec=0.05)
        return _record(spin, writer, args, stop, len(topics), pace)

    # A second signal skips the drain (Drain.done) but the bag is still closed: no exit on it.
    return run_node(make_node, main=record, args=argv, executor_factory=make_executor,
                    stop=StopFlag(exit_on_second=False))


def _open_bag(args: argparse.Namespace, argv: list[str]
              ) -> tuple[list[Any], list[Any], BagWriter]:
    """The topics to record, their message classes and the open bag (with its run.yaml)."""
    topics = (parse_topic_args(args.topics, args.latched, default_topics(args.wheels))
              if args.topics is not None else default_topics(args.wheels))
    classes = [_message_class(t.msgtype) for t in topics]
    typestore = make_typestore()
    root = Path(os.environ.get('RGIWM_ROOT', Path.cwd()))
    out = args.output or default_output_dir(args.bags_dir or root / 'bags', args.scenario,
                                            args.method)
    info = {'scenario': args.scenario, 'method': args.method,
            'git': git_info(root), 'recorder': {
                'argv': argv[1:], 'depth': args.depth, 'flush_period_s': args.flush_period,
                'executor': args.executor,
                **({'batch_period_s': args.batch_period} if args.executor == 'batch'
                   else {}),
                'log_time': ('take time, wall clock (ns): up to batch_period_s after the '
                             'DDS reception' if args.executor == 'batch'
                             else 'receive time, wall clock (ns)')}}
    return topics, classes, BagWriter(out, topics, typestore, info, args.attach,
                                      args.flush_period)


def _batch_spin(waiter: Any, pace: BatchPace, writer: BagWriter, stop: StopFlag
                ) -> Callable[[], None]:
    """One turn of the batch executor: wait for data, keep the pace, take every ready sample."""
    def sink(i: int, data: Any) -> None:
        writer.write(i, time.time_ns(), data)

    def spin() -> None:
        if waiter.wait(0.05):
            pause = pace.sleep_s(time.monotonic())
            if pause > 0.0 and not stop:
                time.sleep(pause)
            waiter.take_batch(sink)
            pace.taken(time.monotonic())
    return spin


def _record(spin: Callable[[], None], writer: BagWriter, args: argparse.Namespace,
            stop: StopFlag, n_topics: int, pace: BatchPace | None) -> int:
    """Record until the drain after a stop is done, then close the bag; the exit code."""
    print(f'recorder: recording {n_topics} topics into {writer.path}', file=sys.stderr)
    print('recorder: ready', flush=True)
    cpu0 = time.process_time()
    t_start = time.monotonic()
    rc = 0
    try:
        _spin_until_drained(spin, writer, Drain(args.drain_idle, args.drain_timeout, t_start),
                            stop)
    except Exception as err:  # noqa: BLE001 - close the bag whatever happened
        print(f'recorder: error: {one_line(err)}', file=sys.stderr, flush=True)
        rc = 1
    finally:
        wall = time.monotonic() - t_start
        cpu = time.process_time() - cpu0
        rc, closed = _close_bag(writer, rc)
    if not closed:
        return rc
    _print_closed(writer, args.executor, wall, cpu, pace)
    return rc


def _spin_until_drained(spin: Callable[[], None], writer: BagWriter, drain: Drain,
                        stop: StopFlag) -> None:
    announced = False
    while True:
        spin()
        now = time.monotonic()
        drain.poll(sum(writer.received), now)
        writer.maybe_flush()
        if stop and not announced:
            announced = True
            print(f'recorder: {stop.signal_name}: draining and closing the bag',
                  file=sys.stderr, flush=True)
        if drain.done(now, stop.signals, stop.at_monotonic_s):
            break


def _close_bag(writer: BagWriter, rc: int) -> tuple[int, bool]:
    """Close the bag: (exit code, whether it closed)."""
    try:
        writer.close()
    except OSError as err:
        # disk full: the writer's last flush fails as its writes did; one line, no
        # traceback (the launcher echoes the recorder's error lines)
        if rc == 0:
            print(f'recorder: error: cannot close the bag {writer.path}: '
                  f'{one_line(err)}', file=sys.stderr, flush=True)
        return 1, False
    return rc, True


def _print_closed(writer: BagWriter, executor: str, wall: float, cpu: float,
                  pace: BatchPace | None) -> None:
    """The closing lines: messages, time and CPU, then per topic what was received."""
    n = sum(writer.written)
    print(f'recorder: closed {writer.path}: {n} messages in {wall:.1f} s '
          f'({cpu:.1f} s CPU, {1e6 * cpu / n if n else 0:.0f} us/message, '
          f'{executor}{f" {pace.takes} takes" if pace is not None else ""})', file=sys.stderr)
    for name, c in writer.counts().items():
        if c['received']:
            print(f'recorder:   {name}: received {c["received"]}, written {c["written"]}'
                  + (f' ({c["samples"]} samples)' if 'samples' in c else ''),
                  file=sys.stderr)
    print(f'recorder: closed {writer.path}', flush=True)


if __name__ == '__main__':
    sys.exit(main())

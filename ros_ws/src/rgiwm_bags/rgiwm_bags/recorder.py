"""The recorder node: rgiwm's topics into a rosbag2 MCAP bag (rosbags' writer, no rosbag2).

Thin wrapper around :class:`rgiwm_bags.bagwriter.BagWriter`:

- subscribes at start-up to every topic of docs/topics.md for both wheels (or the topics given
  with ``--topics``), with the types known up front, so no discovery wait; ``raw=True``: the
  serialized CDR bytes go to the bag unchanged;
- QoS: reliable, keep-last with a deep history (``--depth``, 10000 by default, 10 s at 1 kHz)
  so that it may fall behind for a while without losing a message; transient-local depth 1
  on the latched ``<wheel>/torque_reference``;
- prints ``recorder: ready`` (stdout, flushed) once every subscription exists;
- SIGINT / SIGTERM: stops taking new work, drains what is already queued (until nothing came
  for ``--drain-idle`` s, at most ``--drain-timeout`` s), closes the bag (MCAP summary,
  metadata.yaml, run.yaml with the counts) and prints per-topic counts; a second signal skips
  the drain;
- flushes the bag every ``--flush-period`` s (0.5): a SIGKILL loses at most that, and
  ``bag_reindex BAG`` makes the bag readable again.

Usage (after ``source scripts/env.sh``, inside the network namespace of the project)::

    recorder --scenario paper_ramp --method proposed --attach config/plant.yaml ...
    recorder --output /tmp/mybag --topics /rear_left/encoders /my/topic=std_msgs/msg/Float64
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any, Sequence

from rgiwm_common import ParameterError
from rgiwm_common.cli import (SAFE_NAME_PATTERN, ArgumentParser, existing_file, finite_float,
                              int_range, one_line, safe_name)

from rgiwm_bags.bagwriter import (WHEELS, BagWriter, BagWriterError, TopicSpec, default_output_dir,
                                  default_topics, git_info, make_typestore, parse_topic_args)

__all__ = ['main', 'parse_args']


#: ROS node names: a letter or '_', then letters, digits and '_'.
_NODE_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_]{0,63}')
#: Bounds of the recorder's numeric arguments.
MAX_DEPTH = 100_000
MAX_PERIOD_S = 60.0
MAX_DRAIN_TIMEOUT_S = 600.0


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
    ap.add_argument('--depth', type=int_range(1, MAX_DEPTH), default=10000,
                    help=f'history depth of the volatile subscriptions, 1..{MAX_DEPTH} '
                         '(default 10000)')
    ap.add_argument('--flush-period', type=finite_float(0.0, MAX_PERIOD_S, lo_open=True, unit='s'),
                    default=0.5, help=f'seconds between flushes, in (0, {MAX_PERIOD_S:g}]')
    ap.add_argument('--drain-idle', type=finite_float(0.0, MAX_PERIOD_S, lo_open=True, unit='s'),
                    default=0.3, help='on stop: close once nothing arrived for this many seconds')
    ap.add_argument('--drain-timeout',
                    type=finite_float(0.0, MAX_DRAIN_TIMEOUT_S, lo_open=True, unit='s'),
                    default=5.0, help='on stop: close after this many seconds at the latest')
    ap.add_argument('--executor', choices=('events', 'single'), default='events',
                    help="rclpy executor: 'events' (rclpy.experimental.EventsExecutor, about a "
                         "third of the CPU per message) or 'single' (SingleThreadedExecutor)")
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
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    if spec.latched:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the recorder until SIGINT or SIGTERM; returns the exit code."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else ['recorder', *argv])
    args = parse_args(remove_ros_args(argv)[1:])
    try:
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
                    'executor': args.executor, 'log_time': 'receive time, wall clock (ns)'}}
        writer = BagWriter(out, topics, typestore, info, args.attach, args.flush_period)
    except (BagWriterError, ParameterError, OSError) as err:
        print(f'recorder: error: {one_line(err)}', file=sys.stderr)
        return 2

    # Our own signal handling: the first signal starts the drain, the second stops at once.
    stop = {'signals': 0, 'at': 0.0}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        del frame
        stop['signals'] += 1
        if stop['signals'] == 1:
            stop['at'] = time.monotonic()
            print(f'recorder: {signal.Signals(signum).name}: draining and closing the bag',
                  file=sys.stderr, flush=True)

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = rclpy.create_node(args.node_name)
    last_msg = [time.monotonic()]
    write = writer.write
    subs = []
    for i, (spec, cls) in enumerate(zip(topics, classes)):
        def callback(data: bytes, i: int = i) -> None:
            write(i, time.time_ns(), data)
        subs.append(node.create_subscription(cls, spec.name, callback, _qos(spec, args.depth),
                                             raw=True))
    if args.executor == 'events':
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    print(f'recorder: recording {len(topics)} topics into {writer.path}', file=sys.stderr)
    print('recorder: ready', flush=True)
    cpu0 = time.process_time()
    t_start = time.monotonic()
    rc = 0
    try:
        total_seen = 0
        while True:
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            total = sum(writer.received)
            if total != total_seen:
                total_seen = total
                last_msg[0] = now
            writer.maybe_flush()
            if stop['signals']:
                if stop['signals'] > 1 or now - last_msg[0] >= args.drain_idle \
                        or now - stop['at'] >= args.drain_timeout:
                    break
    except Exception as err:  # noqa: BLE001 - close the bag whatever happened
        print(f'recorder: error: {err!r}', file=sys.stderr)
        rc = 1
    finally:
        wall = time.monotonic() - t_start
        cpu = time.process_time() - cpu0
        writer.close()
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    n = sum(writer.written)
    print(f'recorder: closed {writer.path}: {n} messages in {wall:.1f} s '
          f'({cpu:.1f} s CPU, {1e6 * cpu / n if n else 0:.0f} us/message)', file=sys.stderr)
    for name, c in writer.counts().items():
        if c['received']:
            print(f'recorder:   {name}: received {c["received"]}, written {c["written"]}',
                  file=sys.stderr)
    print(f'recorder: closed {writer.path}', flush=True)
    return rc


if __name__ == '__main__':
    sys.exit(main())

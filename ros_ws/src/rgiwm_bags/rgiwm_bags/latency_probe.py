"""Control-loop latency on the topics: encoder message in, motor-torque command out (figure 3).

The latency probe node::

    latency_probe --wheels rear_left rear_right --period-s 0.001 --json latency.json

A thin node around the statistics core :mod:`rgiwm_bags.latency` (its module doc defines the
figures and the three clocks): it subscribes to ``<wheel>/encoders`` and
``<wheel>/motor_torque_command`` of every wheel (raw, so a callback only reads the stamp), notes
each message in a :class:`~rgiwm_bags.latency.LatencyRecorder` and prints its figures at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState

from rgiwm_bags.latency import LatencyRecorder, format_report, stamp_from_cdr
from rgiwm_common.cli import ArgumentParser, finite_float, int_range, output_file
from rgiwm_common.contract import ENCODERS, MOTOR_TORQUE_COMMAND, WHEELS, header_stamp_ns
from rgiwm_common.contract_ros import topic_qos

__all__ = ['MAX_PERIOD_S', 'MAX_TIME_S', 'parse_args', 'main']

#: Bounds of the probe's arguments.
MAX_PERIOD_S = 1.0
MAX_TIME_S = 3600.0


def _wheel_namespace(text: str) -> str:
    if not re.fullmatch(r'[A-Za-z][A-Za-z0-9_]{0,63}', text):
        raise argparse.ArgumentTypeError(f'must be a ROS namespace name ([A-Za-z][A-Za-z0-9_]*), '
                                         f'got {text!r}')
    return text


def _topic(text: str) -> str:
    if not re.fullmatch(r'/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*', text):
        raise argparse.ArgumentTypeError(f'must be a ROS topic name (e.g. /sim/diagnostics), '
                                         f'got {text!r}')
    return text


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """The probe's command line (ROS arguments already removed); a bad value exits 2 with one
    line naming the argument and its range (rgiwm_common.cli)."""
    ap = ArgumentParser(prog='latency_probe', description=__doc__.splitlines()[0])
    ap.add_argument('--wheels', nargs='+', type=_wheel_namespace,
                    default=list(WHEELS),
                    help=f'wheel namespaces (default: {" ".join(WHEELS)})')
    ap.add_argument('--period-s', type=finite_float(0.0, MAX_PERIOD_S, lo_open=True, unit='s'),
                    default=0.001, help=f'control period T and deadline [s], in (0, '
                    f'{MAX_PERIOD_S:g}] (default 0.001)')
    ap.add_argument('--warmup-s', type=finite_float(0.0, MAX_TIME_S, unit='s'), default=0.0,
                    help='leave out this much time [s] of stamps after the first answered encoder '
                         'message (start-up); default 0')
    ap.add_argument('--duration-s', type=finite_float(0.0, MAX_TIME_S, unit='s'), default=0.0,
                    help='stop after this long [s] from the first encoder message; 0: on SIGINT')
    ap.add_argument('--idle-stop-s', type=finite_float(0.0, MAX_TIME_S, unit='s'), default=0.0,
                    help='stop when no encoder message came for this long [s] after the first '
                         'one; 0: never')
    ap.add_argument('--json', type=output_file, default=None, metavar='FILE',
                    help='write the figures here')
    ap.add_argument('--diagnostics', type=_topic, default=None, metavar='TOPIC',
                    help='also keep every diagnostic_msgs/DiagnosticArray of TOPIC (e.g. '
                         '/sim/diagnostics) in the JSON output, as received')
    ap.add_argument('--raw', type=output_file, default=None, metavar='FILE.npz',
                    help='also save the raw stamps and receive times (numpy .npz)')
    ap.add_argument('--executor', choices=('waitset', 'single'), default='waitset',
                    help='waitset: one wait set, subscriptions drained with take (default); '
                         "single: rclpy's SingleThreadedExecutor")
    ncpu = os.cpu_count() or 1
    ap.add_argument('--cpu', type=int_range(0, ncpu - 1), nargs='*', default=None,
                    help=f'pin the probe to these CPUs, 0..{ncpu - 1} (os.sched_setaffinity)')
    args = ap.parse_args(list(argv))
    if len(set(args.wheels)) != len(args.wheels):
        ap.error('argument --wheels: a wheel is listed twice')
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the probe until SIGINT/SIGTERM (or --duration-s / --idle-stop-s); print the figures
    (table on stderr, one JSON line on stdout) and write --json. A bad argument exits 2 with
    one line, before rclpy is initialised."""
    argv = list(sys.argv if argv is None else ['latency_probe', *argv])
    args = parse_args(remove_ros_args(argv)[1:])
    if args.cpu:
        os.sched_setaffinity(0, args.cpu)
    period_ns = int(round(args.period_s * 1e9))
    notes = LatencyRecorder(args.wheels, period_ns, int(round(args.warmup_s * 1e9)))
    stop = {'flag': False}

    def on_signal(signum, frame) -> None:
        del signum, frame
        stop['flag'] = True

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = rclpy.create_node('latency_probe')
    last_enc = [0]
    subs = [sub for wheel in args.wheels
            for sub in _subscribe_wheel(node, notes, wheel, last_enc)]
    diagnostics: list[dict] = []
    if args.diagnostics:
        subs.append(_subscribe_diagnostics(node, args.diagnostics, diagnostics))
    if args.executor == 'single':
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin = executor.spin_once
    else:
        executor = None
        spin = _take_all_spin(node, subs)
    print(f'latency_probe: ready ({", ".join(args.wheels)}, T = {args.period_s * 1e3:g} ms)',
          flush=True)
    try:
        _spin_until_done(spin, args, stop, last_enc)
    finally:
        if executor is not None:
            executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return _report(args, notes, diagnostics)


_clock = time.monotonic_ns


def _stamp_of(data: bytes) -> int:
    """The header stamp [ns] of a serialised JointState (read from its bytes, else decoded)."""
    try:
        return stamp_from_cdr(data)
    except ValueError:
        msg = deserialize_message(data, JointState)
        return header_stamp_ns(msg)


def _subscribe_wheel(node: Any, notes: LatencyRecorder, wheel: str, last_enc: list[int]
                     ) -> tuple:
    """A wheel's encoder and motor-torque-command subscriptions (raw), each sample noted with
    its stamp and arrival times; ``last_enc[0]``: the last encoder sample's arrival [ns]."""
    add_enc, add_cmd = notes.add_encoder, notes.add_command

    def on_encoder(data: bytes, info: dict) -> None:
        now = _clock()
        last_enc[0] = now
        add_enc(wheel, _stamp_of(data), now, info['received_timestamp'],
                info['source_timestamp'])

    def on_command(data: bytes, info: dict) -> None:
        now = _clock()
        add_cmd(wheel, _stamp_of(data), now, info['received_timestamp'])

    return (node.create_subscription(JointState, ENCODERS.name_in(wheel), on_encoder,
                                     topic_qos(ENCODERS), raw=True),
            node.create_subscription(JointState, MOTOR_TORQUE_COMMAND.name_in(wheel),
                                     on_command, topic_qos(MOTOR_TORQUE_COMMAND), raw=True))


def _subscribe_diagnostics(node: Any, topic: str, out: list[dict]) -> Any:
    """A subscription that keeps every diagnostics message of ``topic`` in ``out``."""
    def on_diagnostics(msg: DiagnosticArray, info: dict) -> None:
        del info
        out.append({
            'stamp_ns': header_stamp_ns(msg),
            'probe_ns': _clock(),
            'status': {st.name: {kv.key: kv.value for kv in st.values} for st in msg.status}})
    return node.create_subscription(DiagnosticArray, topic, on_diagnostics, 100)


def _take_all_spin(node: Any, subs: list[Any]) -> Callable[..., None]:
    """One wait set over the probe's subscriptions, built once; after each wake-up every
    subscription is drained with take (as rclpy's own wait_for_message does). An executor
    round costs ~150 us of Python per wake-up here, this ~20 us."""
    wait_set = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, node.context.handle)
    takers = [(sub.handle, sub.msg_type, sub.raw, sub.callback) for sub in subs]

    def spin(timeout_sec: float) -> None:
        wait_set.clear_entities()
        for handle, *_ in takers:
            wait_set.add_subscription(handle)
        wait_set.wait(int(timeout_sec * 1e9))
        for handle, msg_type, raw, callback in takers:
            while True:
                taken = handle.take_message(msg_type, raw)
                if taken is None:
                    break
                callback(*taken)
    return spin


def _spin_until_done(spin: Callable[..., None], args: argparse.Namespace, stop: dict,
                     last_enc: list[int]) -> None:
    """Spin until a signal, --duration-s after the first encoder sample or --idle-stop-s
    without one."""
    first = None
    while not stop['flag']:
        spin(timeout_sec=0.05)
        if first is None and last_enc[0]:
            first = last_enc[0]
        if first is not None:
            now = _clock()
            if args.duration_s > 0 and now - first >= args.duration_s * 1e9:
                break
            if args.idle_stop_s > 0 and now - last_enc[0] >= args.idle_stop_s * 1e9:
                break


def _report(args: argparse.Namespace, notes: LatencyRecorder, diagnostics: list[dict]) -> int:
    """The figures: table on stderr, one JSON line on stdout, --json and --raw written; 0 when
    every wheel's encoders were measured, else 1."""
    data = notes.to_dict()
    if args.diagnostics:
        data['diagnostics'] = diagnostics
    if args.raw:
        notes.save_npz(args.raw)
    print(format_report(data), file=sys.stderr, flush=True)
    text = json.dumps(data)
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            f.write(text + '\n')
    print(text, flush=True)
    measured = all(notes.encoder_count(w) for w in args.wheels)
    return 0 if measured else 1


if __name__ == '__main__':
    sys.exit(main())

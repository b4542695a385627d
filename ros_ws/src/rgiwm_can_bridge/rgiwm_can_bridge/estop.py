"""``estop``: send the emergency stop to every running rgiwm graph, or reset it.

    estop                  # every running run of this user on this machine: /emergency_stop
                           # data=true, zero torque, Enable = 0, every wheel, latched, persisted
    estop --reset          # every running run: /can_bridge/reset_emergency_stop (Trigger);
                           # then each wheel needs a fresh stream of valid commands
    estop --run NAME ...   # only the run NAME (its name as listed, its ROS domain or its PID)
    estop --hold           # send the stop and keep it published (latched) until Ctrl-C
    estop --here ...       # only this shell's network namespace and ROS domain (a bridge
                           # started by hand; what the per-run processes below do)

Every run: the launcher records each lab and car run while it runs (rgiwm_common.liveruns:
its name, ROS domain, a PID inside its network namespace, its namespaces); ``estop`` reads the
records, ignores the stale ones (checked: the process, its start time, its namespace), and for
each live run starts one process of itself with ``--here`` inside that run's network namespace
(``nsenter --net``, and ``--user`` when the run is in an unprivileged user namespace) on that
run's ROS domain, with the project's environment (scripts/env.sh: DDS on loopback). It prints
one line per run, naming it. Exit 0: every run stopped (reset); 1: no live run, or one failed;
2: bad arguments. No rclpy in this process.

``--here``: waits (``--wait-s``, default 5 s) until the bridge (node ``can_bridge``) subscribes
to the topic (and ``--subscribers`` subscribers in all: 2 with one recorder, the default for a
recorded run) or offers the service, sends, keeps the latched message published ``--linger-s``
(1 s) for subscribers discovered late, waits until every subscriber acknowledged it (reliable
QoS) or the bridge answered, and prints one line. Exit 0: delivered (stop) or reset
succeeded; 1: no bridge within ``--wait-s`` or the reset failed; 2: bad arguments. ``--json``
prints the line as JSON (``t_ns``: wall-clock time just before the message left, the clock the
CAN bus timestamps use; the fault tests measure from it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from rgiwm_common.contract import EMERGENCY_STOP, EMERGENCY_STOP_RESET_SERVICE
from rgiwm_common.liveruns import RunDirError, RunRecord, live_runs, ns_id, run_dir

__all__ = ['main']

BRIDGE_NODE = 'can_bridge'


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='estop', description=__doc__.split('\n')[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--reset', action='store_true',
                       help=f'reset the stop ({EMERGENCY_STOP_RESET_SERVICE})')
    group.add_argument('--hold', action='store_true',
                       help='send the stop and keep it published until Ctrl-C')
    group.add_argument('--send-false', action='store_true',
                       help='publish data=false ("no stop pending": ends the start hold of a '
                            'bridge with nothing persisted; never releases an engaged stop)')
    parser.add_argument('--here', action='store_true',
                        help="only this shell's network namespace and ROS domain")
    parser.add_argument('--run', action='append', default=[], metavar='NAME',
                        help='only this run (name, ROS domain or PID; repeatable)')
    parser.add_argument('--wait-s', type=float, default=5.0,
                        help='how long to wait for the bridge (s, 0.1..600; default 5)')
    parser.add_argument('--subscribers', type=int, default=None,
                        help='wait until this many subscribers (the bridge and, say, the '
                             'recorders) are matched before sending (1..100; default 1 with '
                             '--here, 2 for a recorded run: the bridge and its recorder)')
    parser.add_argument('--linger-s', type=float, default=1.0,
                        help='after sending, keep the latched message published this long '
                             'for subscribers discovered late (s, 0..60; default 1)')
    parser.add_argument('--json', action='store_true', help='print the result as JSON')
    args, ros_args = parser.parse_known_args(argv)
    if not (math.isfinite(args.wait_s) and 0.1 <= args.wait_s <= 600):
        parser.exit(2, f'estop: error: argument --wait-s: must be in 0.1..600 s, '
                       f'got {args.wait_s}\n')
    if args.here and args.run:
        parser.exit(2, 'estop: error: --here and --run exclude each other\n')
    if args.subscribers is not None and not 1 <= args.subscribers <= 100:
        parser.exit(2, f'estop: error: argument --subscribers: must be in 1..100, '
                       f'got {args.subscribers}\n')
    if not (math.isfinite(args.linger_s) and 0 <= args.linger_s <= 60):
        parser.exit(2, f'estop: error: argument --linger-s: must be in 0..60 s, '
                       f'got {args.linger_s}\n')
    args.ros_args = ros_args
    return args


def _say(args: argparse.Namespace, ok: bool, text: str, **fields) -> int:
    if args.json:
        print(json.dumps({'ok': ok, 'message': text, **fields}), flush=True)
    else:
        print(f'estop: {text}', file=sys.stdout if ok else sys.stderr, flush=True)
    return 0 if ok else 1


def _bridge_subscribes(node) -> bool:
    return any(info.node_name == BRIDGE_NODE
               for info in node.get_subscriptions_info_by_topic(EMERGENCY_STOP.name()))


def _send(node, args, data: bool) -> int:
    pub = node.create_publisher(Bool, EMERGENCY_STOP.name(), topic_qos(EMERGENCY_STOP))
    end = time.monotonic() + args.wait_s
    while not _bridge_subscribes(node):
        if time.monotonic() > end:
            return _say(args, False, f'no CAN bridge subscribes to {EMERGENCY_STOP.name()} '
                        f'after {args.wait_s:g} s: nothing sent (is the bridge running, in '
                        'this network namespace and ROS domain?)')
        rclpy.spin_once(node, timeout_sec=0.02)
    # the others asked for (recorders); the stop goes out anyway when they do not come
    while pub.get_subscription_count() < args.subscribers and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.02)
    matched = pub.get_subscription_count()
    t_ns = time.time_ns()
    pub.publish(Bool(data=data))
    acked = pub.wait_for_all_acked(Duration(seconds=max(0.1, end - time.monotonic())))
    linger_end = time.monotonic() + args.linger_s      # latched: late joiners get it too
    while time.monotonic() < linger_end:
        rclpy.spin_once(node, timeout_sec=0.05)
    acked = pub.wait_for_all_acked(Duration(seconds=max(0.1, end - time.monotonic()))) and acked
    what = 'emergency stop sent (data=true)' if data else 'data=false sent (does not reset)'
    if matched < args.subscribers:
        what += f' to {matched} of the {args.subscribers} subscribers asked for'
    code = _say(args, bool(acked), what + ('' if acked else ': NOT acknowledged in time'),
                event='estop' if data else 'false', t_ns=t_ns, subscribers=matched)
    if args.hold and acked:
        print('estop: holding the stop (latched) until Ctrl-C', file=sys.stderr, flush=True)
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.2)
    return code


def _reset(node, args) -> int:
    client = node.create_client(Trigger, EMERGENCY_STOP_RESET_SERVICE)
    if not client.wait_for_service(timeout_sec=args.wait_s):
        return _say(args, False, f'no service {EMERGENCY_STOP_RESET_SERVICE} after '
                    f'{args.wait_s:g} s: nothing reset (is the bridge running?)')
    t_ns = time.time_ns()
    future = client.call_async(Trigger.Request())
    rclpy.spin_until_future_complete(node, future, timeout_sec=args.wait_s)
    if not future.done() or future.result() is None:
        return _say(args, False, f'{EMERGENCY_STOP_RESET_SERVICE}: no answer in '
                    f'{args.wait_s:g} s', event='reset', t_ns=t_ns)
    result = future.result()
    return _say(args, bool(result.success), result.message, event='reset', t_ns=t_ns)


def _here(args: argparse.Namespace) -> int:
    """This network namespace and ROS domain (``--here``): the rclpy part."""
    global rclpy, Duration, ExternalShutdownException, Bool, Trigger, topic_qos
    import rclpy  # noqa: PLC0415 - rclpy only in the per-run process
    from rclpy.duration import Duration  # noqa: PLC0415
    from rclpy.executors import ExternalShutdownException  # noqa: PLC0415
    from std_msgs.msg import Bool  # noqa: PLC0415
    from std_srvs.srv import Trigger  # noqa: PLC0415

    from rgiwm_common.contract_ros import topic_qos  # noqa: PLC0415
    if args.subscribers is None:
        args.subscribers = 1
    rclpy.init(args=['estop'] + args.ros_args)
    node = rclpy.create_node('estop')
    try:
        if args.reset:
            return _reset(node, args)
        return _send(node, args, data=not args.send_false)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130 if not args.hold else 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _root() -> Path:
    """The checkout whose scripts/env.sh the per-run processes source."""
    env = os.environ.get('RGIWM_ROOT')
    return Path(env) if env else Path(__file__).resolve().parents[4]


def _select(runs: list[RunRecord], names: list[str]) -> tuple[list[RunRecord], list[str]]:
    """The runs named (by name, ROS domain or PID), and the names that match none."""
    if not names:
        return runs, []
    keys = {n: [r for r in runs if n in (r.name, str(r.domain_id), str(r.pid))] for n in names}
    chosen = [r for r in runs if any(r in v for v in keys.values())]
    return chosen, [n for n, v in keys.items() if not v]


def _child_argv(args: argparse.Namespace, run: RunRecord) -> list[str]:
    """One process of this tool with --here, inside ``run``'s namespaces."""
    mode = ['--reset'] if args.reset else ['--hold'] if args.hold else \
        ['--send-false'] if args.send_false else []
    here = [sys.executable, '-m', 'rgiwm_can_bridge.estop', '--here', '--json', *mode,
            '--wait-s', repr(args.wait_s), '--linger-s', repr(args.linger_s),
            '--subscribers', str(args.subscribers or 2), *args.ros_args]
    inner = ['bash', '-c', 'source "$0/scripts/env.sh" >&2 && exec "$@"', str(_root()), *here]
    enter = []
    if run.netns != ns_id('self', 'net'):
        enter = ['nsenter', f'--target={run.pid}', '--net']
        if run.userns != ns_id('self', 'user'):
            enter.append('--user')
        enter.append('--')
    return enter + inner


def _every_run(args: argparse.Namespace) -> int:
    """Every live run (or those of ``--run``): one ``--here`` process in each, one line each."""
    try:
        runs, stale = live_runs()
    except (RunDirError, OSError) as err:
        return _say(args, False, f'cannot read the runs: {err}')
    chosen, unknown = _select(runs, args.run)
    if unknown:
        listed = ', '.join(r.name for r in runs) or 'none'
        return _say(args, False, f'no running run {", ".join(unknown)} (running: {listed})')
    if not chosen:
        return _say(args, False, f'no running rgiwm run found in {run_dir()}'
                    + (f' ({stale} stale records ignored)' if stale else '')
                    + '; a bridge started by hand: estop --here, in its network namespace '
                      'and ROS domain')
    lock = threading.Lock()
    codes: dict[str, int] = {}

    def one(run: RunRecord) -> None:
        env = dict(os.environ, ROS_DOMAIN_ID=str(run.domain_id))
        env.pop('RGIWM_IN_NETNS', None)
        proc = subprocess.Popen(_child_argv(args, run), stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env)
        said = False
        for line in proc.stdout:
            try:
                doc = json.loads(line)
            except ValueError:
                continue
            if not isinstance(doc, dict) or said:
                continue
            said = True
            with lock:
                _say(args, bool(doc.get('ok')), f'{run.name} (ROS domain {run.domain_id}, '
                     f'pid {run.pid}): {doc.get("message", "")}',
                     **{k: v for k, v in doc.items() if k not in ('ok', 'message')},
                     run=run.name, domain_id=run.domain_id, pid=run.pid)
        err = proc.stderr.read()
        code = proc.wait()
        if not said:
            tail = ' | '.join(err.strip().splitlines()[-3:])
            with lock:
                _say(args, False, f'{run.name} (ROS domain {run.domain_id}, pid {run.pid}): '
                     f'not reached (exit code {code}){": " + tail if tail else ""}',
                     run=run.name, domain_id=run.domain_id, pid=run.pid)
            code = code or 1
        codes[run.name] = code

    threads = [threading.Thread(target=one, args=(r,), daemon=True) for r in chosen]
    for t in threads:
        t.start()
    try:
        for t in threads:
            t.join()
    except KeyboardInterrupt:         # --hold: Ctrl-C reached the per-run processes too
        for t in threads:
            t.join(timeout=30)
        return 0 if args.hold else 130
    return 0 if codes and all(c == 0 for c in codes.values()) else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point ``estop``."""
    args = _parse(sys.argv[1:] if argv is None else argv)
    if args.here:
        return _here(args)
    return _every_run(args)


if __name__ == '__main__':
    sys.exit(main())

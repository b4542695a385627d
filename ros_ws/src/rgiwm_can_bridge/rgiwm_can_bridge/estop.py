"""``estop``: send the emergency stop to the CAN bridge, or reset it (a tiny rclpy tool).

    estop            # /emergency_stop data=true: zero torque, Enable = 0, every wheel, latched
    estop --reset    # /can_bridge/reset_emergency_stop (std_srvs/Trigger); then each wheel
                     # needs a fresh stream of valid commands before torque comes back
    estop --hold     # send the stop and keep it published (latched) until Ctrl-C, so that a
                     # bridge started meanwhile gets it too

It waits (``--wait-s``, default 5 s) until the bridge (node ``can_bridge``) subscribes to the
topic (and ``--subscribers`` subscribers in all, e.g. 2 with one recorder) or offers the
service, sends, keeps the latched message published ``--linger-s`` (1 s) for subscribers
discovered late, waits until every subscriber acknowledged it (reliable QoS) or the bridge
answered, and prints one line. Exit 0: delivered (stop) or reset succeeded; 1: no
bridge within ``--wait-s`` or the reset failed; 2: bad arguments. Run with the project's
environment (``source scripts/env.sh``), in the bridge's network namespace and ROS domain.
``--json`` prints the line as JSON (``t_ns``: wall-clock time just before the message left,
the clock the CAN bus timestamps use; the fault tests measure from it).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from rgiwm_common.contract import EMERGENCY_STOP, EMERGENCY_STOP_RESET_SERVICE
from rgiwm_common.contract_ros import topic_qos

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
                       help='publish data=false (the bridge counts it and does NOT reset: '
                            'for tests and demonstrations)')
    parser.add_argument('--wait-s', type=float, default=5.0,
                        help='how long to wait for the bridge (s, 0.1..600; default 5)')
    parser.add_argument('--subscribers', type=int, default=1,
                        help='wait until this many subscribers (the bridge and, say, the '
                             'recorders) are matched before sending (1..100; default 1)')
    parser.add_argument('--linger-s', type=float, default=1.0,
                        help='after sending, keep the latched message published this long '
                             'for subscribers discovered late (s, 0..60; default 1)')
    parser.add_argument('--json', action='store_true', help='print the result as JSON')
    args, ros_args = parser.parse_known_args(argv)
    if not (math.isfinite(args.wait_s) and 0.1 <= args.wait_s <= 600):
        parser.exit(2, f'estop: error: argument --wait-s: must be in 0.1..600 s, '
                       f'got {args.wait_s}\n')
    if not 1 <= args.subscribers <= 100:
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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point ``estop``."""
    args = _parse(sys.argv[1:] if argv is None else argv)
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


if __name__ == '__main__':
    sys.exit(main())

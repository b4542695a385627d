"""Wait for one message on a topic and print all its fields as one JSON line.

Usage: python msg_listener.py TYPE TOPIC [--timeout-s 30]
Exit 0 with {"received": {...fields...}} on stdout; exit 3 if nothing arrived in time.
Start it through scripts/env.sh (tests/helpers/rgiwm_testproc.py does).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException

from msgdict import message_class, to_dict


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('type')
    parser.add_argument('topic')
    parser.add_argument('--timeout-s', type=float, default=30.0, help='give up after [s]')
    args = parser.parse_args()
    cls = message_class(args.type)

    rclpy.init()
    node = rclpy.create_node('msg_listener')
    received: list[object] = []
    node.create_subscription(cls, args.topic, received.append, 10)
    deadline = time.monotonic() + args.timeout_s
    try:
        while not received and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if not received:
        print(f'msg_listener: nothing on {args.topic} within {args.timeout_s} s', file=sys.stderr)
        return 3
    print(json.dumps({'received': to_dict(received[0])}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

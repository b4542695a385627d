"""One side of a ping-pong between two processes (std_msgs/UInt64 counters).

Usage: python pingpong_node.py ping|pong [--rate-hz 100]
  ping  publishes a counter on /confinement/ping at rate-hz and counts the echoes on
        /confinement/pong;
  pong  echoes every /confinement/ping message on /confinement/pong.
Runs until SIGINT, then prints {"role": ..., "sent": n, "received": m} on stdout and exits 0.
Start it through scripts/env.sh (tests/helpers/rgiwm_testproc.py does).
"""

from __future__ import annotations

import argparse
import json

import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import UInt64


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('role', choices=['ping', 'pong'])
    parser.add_argument('--rate-hz', type=float, default=100.0, help='ping rate [Hz]')
    args = parser.parse_args()

    rclpy.init()
    node = rclpy.create_node(f'confinement_{args.role}')
    counts = {'sent': 0, 'received': 0}
    if args.role == 'ping':
        pub = node.create_publisher(UInt64, '/confinement/ping', 10)

        def on_pong(msg: UInt64) -> None:
            counts['received'] += 1

        def tick() -> None:
            pub.publish(UInt64(data=counts['sent']))
            counts['sent'] += 1

        node.create_subscription(UInt64, '/confinement/pong', on_pong, 10)
        node.create_timer(1.0 / args.rate_hz, tick)
    else:
        pub = node.create_publisher(UInt64, '/confinement/pong', 10)

        def on_ping(msg: UInt64) -> None:
            counts['received'] += 1
            pub.publish(msg)
            counts['sent'] += 1

        node.create_subscription(UInt64, '/confinement/ping', on_ping, 10)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # SIGINT's handler shut the context down while spin built its wait set: rclpy then
        # raises RCLError ("the given context is not valid") instead of
        # ExternalShutdownException (seen once under load); a stop all the same
        if rclpy.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps({'role': args.role, **counts}), flush=True)


if __name__ == '__main__':
    main()

"""Publish one message, built from JSON field values, again and again until SIGINT.

Usage: python msg_talker.py TYPE TOPIC JSON [--period-s 0.05]
  TYPE  e.g. rgiwm_interfaces/msg/WheelGroundTruth;  JSON  {"field": value, ...}
Prints {"published": n} on stdout when it ends. Exit 0 after SIGINT.
Start it through scripts/env.sh (tests/helpers/rgiwm_testproc.py does).
"""

from __future__ import annotations

import argparse
import json

import rclpy
from rclpy.executors import ExternalShutdownException

from msgdict import from_dict, message_class


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('type')
    parser.add_argument('topic')
    parser.add_argument('values', help='JSON object of field values')
    parser.add_argument('--period-s', type=float, default=0.05, help='publishing period [s]')
    args = parser.parse_args()
    cls = message_class(args.type)
    msg = from_dict(cls, json.loads(args.values))

    rclpy.init()
    node = rclpy.create_node('msg_talker')
    pub = node.create_publisher(cls, args.topic, 10)
    count = 0

    def tick() -> None:
        nonlocal count
        pub.publish(msg)
        count += 1

    node.create_timer(args.period_s, tick)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps({'published': count}), flush=True)


if __name__ == '__main__':
    main()

"""Test helper (a process): a rogue torque source that races the real controller.

Subscribes ``<wheel>/encoders`` (raw, through a SubscriptionWaiter: no executor, so it answers
faster than the controller stand-in) and answers every ``--every``-th sample with
``--torque-nm`` on ``<wheel>/motor_torque_command``, stamped with the sample's own stamp (a
copied stamp: to the answer rule it looks like a control answer). The first answer in a row
wins the sample at the bridge; the real controller's later one is then a DUPLICATE. Node name
``rogue_publisher`` unless ``--ros-args -r __node:=NAME`` gives another (for example the real
controller's). Prints JSON lines on stdout: ``event: ready`` once its publisher is matched by a
subscriber, then counts every 0.5 s (``samples``, ``answered``). SIGINT/SIGTERM end it.
Run with the project's environment, inside the private network namespace.
"""

import argparse
import json
import signal
import sys
import time

import rclpy
from sensor_msgs.msg import JointState

from rgiwm_common.cdr import command_codec, encoder_codec
from rgiwm_common.cdr_ros import JointStateReader
from rgiwm_common.contract import ENCODERS, MOTOR_TORQUE_COMMAND
from rgiwm_common.contract_ros import topic_qos
from rgiwm_common.noderun import SubscriptionWaiter


def emit(**kwargs):
    print(json.dumps(kwargs), flush=True)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('--wheel', default='rear_left')
    parser.add_argument('--every', type=int, default=20)
    parser.add_argument('--torque-nm', type=float, default=50.0)
    args, ros_args = parser.parse_known_args()
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    rclpy.init(args=[sys.argv[0]] + ros_args,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('rogue_publisher')
    reader = JointStateReader(encoder_codec(args.wheel), 'position')
    codec = command_codec(args.wheel)
    pub = node.create_publisher(JointState, MOTOR_TORQUE_COMMAND.name(args.wheel),
                                topic_qos(MOTOR_TORQUE_COMMAND))
    counts = {'samples': 0, 'answered': 0}

    def on_sample(data):
        counts['samples'] += 1
        sample = reader.read(data)
        if sample is not None and counts['samples'] % args.every == 0:
            pub.publish(codec.pack(sample[0], args.torque_nm))
            counts['answered'] += 1

    sub = node.create_subscription(JointState, ENCODERS.name(args.wheel), on_sample,
                                   topic_qos(ENCODERS), raw=True)
    waiter = SubscriptionWaiter(node, [sub])
    ready = False
    next_report = time.monotonic() + 0.5
    try:
        while not stop:
            waiter.wait_and_take(0.05)
            if not ready and pub.get_subscription_count() >= 1:
                ready = True
                emit(event='ready', node=node.get_fully_qualified_name(), t_ns=time.time_ns())
            if time.monotonic() >= next_report:
                next_report = time.monotonic() + 0.5
                emit(event='counts', **counts)
    finally:
        emit(event='counts', **counts)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()

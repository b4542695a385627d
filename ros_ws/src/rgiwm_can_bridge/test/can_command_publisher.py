"""Test helper (a process): a tiny controller stand-in for the bridge's process test.

Subscribes ``<wheel>/encoders`` and answers every message with a constant motor torque on
``<wheel>/motor_torque_command`` (stamp = the encoder stamp answered, as the contract says).
SIGUSR1 toggles a broken controller that answers NaN instead. Prints JSON lines on stdout: the
first encoder message of each wheel (``event: encoder``), every diagnostics array of the bridge
(``event: diagnostics``), and counts every 0.5 s.
Run with the project's environment, inside the private network namespace.
"""

import argparse
import json
import math
import signal
import sys

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                 depth=1000)


def emit(**kwargs):
    print(json.dumps(kwargs), flush=True)


class CommandPublisher(Node):
    def __init__(self, wheels, torque_nm):
        super().__init__('can_command_publisher')
        self.torque_nm = torque_nm
        self.nan = False
        signal.signal(signal.SIGUSR1, self.toggle_nan)
        self.counts = {w: 0 for w in wheels}
        self.pubs = {w: self.create_publisher(JointState, f'{w}/motor_torque_command', QOS)
                     for w in wheels}
        self.subs = [self.create_subscription(JointState, f'{w}/encoders',
                                              lambda m, w=w: self.on_encoder(w, m), QOS)
                     for w in wheels]
        self.diag = self.create_subscription(DiagnosticArray, '/can_bridge/diagnostics',
                                             self.on_diagnostics, 10)
        self.timer = self.create_timer(0.5, lambda: emit(event='counts', counts=self.counts))

    def toggle_nan(self, *_):
        self.nan = not self.nan
        emit(event='nan', on=self.nan)

    def on_encoder(self, wheel, msg):
        if self.counts[wheel] == 0:
            emit(event='encoder', wheel=wheel, name=list(msg.name),
                 position=list(msg.position), velocity=list(msg.velocity),
                 effort=list(msg.effort),
                 stamp_ns=msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        self.counts[wheel] += 1
        out = JointState()
        out.header.stamp = msg.header.stamp
        out.name = [f'{wheel}_motor']
        out.effort = [math.nan if self.nan else self.torque_nm]
        self.pubs[wheel].publish(out)

    def on_diagnostics(self, msg):
        emit(event='diagnostics', status=[
            {'name': s.name, 'level': int.from_bytes(s.level, 'little')
             if isinstance(s.level, bytes) else int(s.level),
             'message': s.message, 'values': {kv.key: kv.value for kv in s.values}}
            for s in msg.status])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('--torque-nm', type=float, default=5.0)
    parser.add_argument('--wheels', nargs='+', default=['rear_left', 'rear_right'])
    args, ros_args = parser.parse_known_args()
    rclpy.init(args=[sys.argv[0]] + ros_args)
    node = CommandPublisher(args.wheels, args.torque_nm)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()

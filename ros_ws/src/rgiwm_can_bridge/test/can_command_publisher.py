"""Test helper (a process): a tiny controller stand-in for the bridge's process test.

Subscribes ``<wheel>/encoders`` and answers every message with a constant motor torque on
``<wheel>/motor_torque_command`` (stamp = the encoder stamp answered, as the contract says).
SIGUSR1 toggles a broken controller that answers NaN instead (``event: nan`` with the wall time
``t_ns`` from which every command it publishes is NaN). ``--free-running-hz F``: the dangerous
source of issue 9 instead, a publisher that answers nothing and sends the torque F times a
second stamped with the current wall-clock time. ``--garbage``: answers every encoder message
with bytes that are no JointState at all (published raw on the typed topic). At start it also
publishes the latched "no stop pending" state (``/emergency_stop`` data=false, as the launcher
does for a run; a bridge starts held until it sees it, docs/can.md "Emergency stop"), unless
``--no-stop-state``. Prints JSON lines
on stdout: the first encoder message of each wheel (``event: encoder``), every diagnostics
array of the bridge (``event: diagnostics``), and counts every 0.5 s.
Run with the project's environment, inside the private network namespace.
"""

import argparse
import json
import math
import signal
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Bool
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import JointState

from rgiwm_common.contract import (CAN_BRIDGE_DIAGNOSTICS, EMERGENCY_STOP, ENCODERS,
                                   MOTOR_TORQUE_COMMAND, WHEELS, header_stamp_ns, motor_joint)
from rgiwm_common.contract_ros import topic_qos

QOS = topic_qos(MOTOR_TORQUE_COMMAND)
#: No JointState: the CDR header, then a name count of 2^32 - 1 (the sequence would exceed
#: the buffer; rclpy's deserialize_message raises on it), then noise.
GARBAGE = b'\x00\x01\x00\x00' + b'\x00' * 8 + b'\x01\x00\x00\x00\x00\x00\x00\x00' + \
    b'\xff\xff\xff\xff' + bytes(range(40))


def emit(**kwargs):
    print(json.dumps(kwargs), flush=True)


class CommandPublisher(Node):
    def __init__(self, wheels, torque_nm, free_running_hz=0.0, garbage=False, stop_state=True):
        super().__init__('can_command_publisher')
        if stop_state:          # latched: a bridge started later (a restart) gets it too
            self.no_stop = self.create_publisher(Bool, EMERGENCY_STOP.name(),
                                                 topic_qos(EMERGENCY_STOP))
            self.no_stop.publish(Bool(data=False))
        self.torque_nm = torque_nm
        self.garbage = garbage
        self.nan = False
        self.nan_pending = False
        signal.signal(signal.SIGUSR1, self.toggle_nan)
        self.counts = {w: 0 for w in wheels}
        self.pubs = {w: self.create_publisher(JointState, MOTOR_TORQUE_COMMAND.name(w), QOS)
                     for w in wheels}
        self.subs = [self.create_subscription(JointState, ENCODERS.name(w),
                                              lambda m, w=w: self.on_encoder(w, m), QOS)
                     for w in wheels]
        self.diag = self.create_subscription(DiagnosticArray, CAN_BRIDGE_DIAGNOSTICS.name(),
                                             self.on_diagnostics,
                                             topic_qos(CAN_BRIDGE_DIAGNOSTICS))
        self.timer = self.create_timer(0.5, lambda: emit(event='counts', counts=self.counts))
        if free_running_hz > 0:
            self.free = self.create_timer(1.0 / free_running_hz, self.publish_free)

    def toggle_nan(self, *_):
        self.nan_pending = True          # applied in the callbacks (not in the signal handler)

    def _apply_toggle(self):
        if self.nan_pending:
            self.nan_pending = False
            self.nan = not self.nan
            emit(event='nan', on=self.nan, t_ns=time.time_ns())

    def publish_free(self):
        for wheel, pub in self.pubs.items():
            out = JointState()
            out.header.stamp = self.get_clock().now().to_msg()     # "the current time"
            out.name = [motor_joint(wheel)]
            out.effort = [self.torque_nm]
            pub.publish(out)
            self.counts[wheel] += 1

    def on_encoder(self, wheel, msg):
        self._apply_toggle()
        if self.counts[wheel] == 0:
            emit(event='encoder', wheel=wheel, name=list(msg.name),
                 position=list(msg.position), velocity=list(msg.velocity),
                 effort=list(msg.effort),
                 stamp_ns=header_stamp_ns(msg))
        self.counts[wheel] += 1
        if self.garbage:
            self.pubs[wheel].publish(GARBAGE)
            return
        out = JointState()
        out.header.stamp = msg.header.stamp
        out.name = [motor_joint(wheel)]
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
    parser.add_argument('--wheels', nargs='+', default=list(WHEELS))
    parser.add_argument('--free-running-hz', type=float, default=0.0)
    parser.add_argument('--garbage', action='store_true')
    parser.add_argument('--no-stop-state', action='store_true')
    args, ros_args = parser.parse_known_args()
    rclpy.init(args=[sys.argv[0]] + ros_args)
    node = CommandPublisher(args.wheels, args.torque_nm, args.free_running_hz, args.garbage,
                            not args.no_stop_state)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()

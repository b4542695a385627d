"""Test helper process: publish known messages on rgiwm topics (started by test_recorder.py).

Usage: publisher_helper.py --spec TOPIC:KIND[:latched] ... --count N [--rate HZ] [--hold S]

KIND is ``joint_state`` (sensor_msgs/JointState), ``ground_truth``
(rgiwm_interfaces/WheelGroundTruthArray), ``controller_state``
(rgiwm_interfaces/WheelControllerStateArray; both arrays of one sample per message: message k
holds sample k),
``twist`` (geometry_msgs/TwistStamped), ``clock`` (rosgraph_msgs/Clock) or ``trajectory``
(trajectory_msgs/JointTrajectory, published once). Message k of every topic carries k in its
stamp (k ms) and in a field (position[0] = k, motor_angle_rad = k, ...), and frame_id holds
the wall time of its publication in ns, so a test can tell exactly which messages a bag lost.
Waits until every publisher has a subscriber (at most 10 s), prints ``publisher: start``,
publishes ``--count`` messages per topic (``--rate`` 0: as fast as possible), prints
``publisher: done <n>`` and waits until every sample is acknowledged (at most ``--ack-timeout`` s),
then stays ``--hold`` s. ``--depth`` is the publishers' history depth (docs/topics.md: 1000).
"""

import argparse
import sys
import time

import rclpy
from rclpy.duration import Duration
from geometry_msgs.msg import TwistStamped
from rgiwm_interfaces.msg import (WheelControllerState, WheelControllerStateArray,
                                  WheelGroundTruth, WheelGroundTruthArray)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from rgiwm_common.contract import LATCHED_QOS, QosSpec
from rgiwm_common.contract_ros import qos_profile, to_time_msg


def fill(kind, msg, k, wall_ns):
    if kind in ('ground_truth', 'controller_state'):   # an array of one sample
        fill_sample(kind, msg.samples[0], k, wall_ns)
        return msg
    return fill_sample(kind, msg, k, wall_ns)


def fill_sample(kind, msg, k, wall_ns):
    if kind == 'clock':
        to_time_msg(k * 1_000_000, out=msg.clock)
        return msg
    to_time_msg(k * 1_000_000, out=msg.header.stamp)
    msg.header.frame_id = str(wall_ns)
    if kind == 'joint_state':
        msg.position = [float(k), -0.5 * k]
    elif kind == 'ground_truth':
        msg.motor_angle_rad = float(k)
        msg.joint_torque_nm = 0.25 * k
        msg.backlash_width_rad = 0.0366
        msg.contact = k % 3
    elif kind == 'controller_state':
        msg.method = 'proposed'
        msg.step = k
        msg.reference_nm = 0.0064 * k
    elif kind == 'twist':
        msg.twist.linear.x = 0.001 * k
    return msg


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--spec', nargs='+', required=True)
    ap.add_argument('--count', type=int, required=True)
    ap.add_argument('--rate', type=float, default=0.0)
    ap.add_argument('--hold', type=float, default=0.5)
    ap.add_argument('--depth', type=int, default=1000, help='history depth of the publishers')
    ap.add_argument('--ack-timeout', type=float, default=10.0,
                    help='s to wait for acknowledgements')
    ap.add_argument('--ack-every', type=int, default=0,
                    help='flow control as the lockstep simulator does it: every N messages, wait '
                         'until every subscriber acknowledged (0: never)')
    args = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node('publisher_helper')
    types = {'joint_state': JointState, 'ground_truth': WheelGroundTruthArray, 'clock': Clock,
             'trajectory': JointTrajectory, 'controller_state': WheelControllerStateArray,
             'twist': TwistStamped}
    samples = {'ground_truth': WheelGroundTruth, 'controller_state': WheelControllerState}
    pubs = []
    for spec in args.spec:
        parts = spec.split(':')
        topic, kind, latched = parts[0], parts[1], 'latched' in parts[2:]
        qos = qos_profile(LATCHED_QOS if latched else QosSpec(depth=args.depth))
        msg = types[kind]()
        if kind in samples:
            msg.samples = [samples[kind]()]
        pubs.append((kind, node.create_publisher(types[kind], topic, qos), msg))
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not all(
            p.get_subscription_count() > 0 or k == 'trajectory' for k, p, _ in pubs):
        time.sleep(0.02)
    for kind, pub, msg in pubs:
        if kind == 'trajectory':
            msg.joint_names = ['rear_left_joint_torque']
            msg.points = [JointTrajectoryPoint(effort=[0.0]),
                          JointTrajectoryPoint(effort=[64.0])]
            msg.points[1].time_from_start.sec = 10
            pub.publish(msg)
    print('publisher: start', flush=True)
    streams = [(k, p, m) for k, p, m in pubs if k != 'trajectory']
    period = 1.0 / args.rate if args.rate > 0 else 0.0
    t0 = time.monotonic()
    n = 0
    for k in range(args.count):
        wall = time.time_ns()
        for kind, pub, msg in streams:
            pub.publish(fill(kind, msg, k, wall))
        n += 1
        if args.ack_every and n % args.ack_every == 0:
            for _, pub, _ in streams:
                pub.wait_for_all_acked(Duration(seconds=args.ack_timeout))
        if period:
            delay = t0 + (k + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    elapsed = time.monotonic() - t0
    # reliable delivery: wait until every subscriber acknowledged every sample still held
    acked = all(p.wait_for_all_acked(Duration(seconds=args.ack_timeout)) for _, p, _ in pubs)
    print(f'publisher: done {n} in {elapsed:.3f} s, acked {acked}', flush=True)
    try:
        time.sleep(args.hold)
    except KeyboardInterrupt:  # the test ends us with SIGINT once it has what it needs
        pass
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)

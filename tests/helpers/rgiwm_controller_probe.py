"""Stand-in simulator and reference generator for node tests of one controller_node process.

Usage: python rgiwm_controller_probe.py --out FILE [--wheel rear_left]
           [--joint NAME [--joint NAME ...]] [--points T:V [T:V ...]] [--steps 200]
           [--nan-at STEP] [--bogus-at STEP] [--foreign-at STEP] [--odd-stamp-at STEP]
           [--garbage-at STEP] [--arm-timeout-s 5] [--answer-timeout-s 5]
           [--discovery-timeout-s 20] [--pause-at STEP --pause-file FILE]

1. Waits up to --discovery-timeout-s for the controller's subscription on
   /<wheel>/torque_reference, then publishes, latched (transient local, depth 1), the
   reference trajectory on
   /<wheel>/torque_reference: ``joint_names`` = [first --joint], header.stamp 0, one point per
   --points entry (``time_from_start`` T [s], ``effort`` [V] N m; default 0:0 10:70, the
   conventional ramp 7 t).
2. Waits up to --arm-timeout-s for a subscriber on /<wheel>/encoders (the controller subscribes
   only once armed). If none comes and another --joint is given, publishes the reference again
   with that joint name and waits again; and so on.
3. Once armed: sends --steps encoder messages (JointState, names [<wheel>_motor,
   <wheel>_wheel], stamp k * 1 ms, positions of a motor that turns at 2 rad/s and a wheel at
   0.4 rad/s, quantised to 20 bit), each only after the command for the previous one has arrived
   (lockstep, --answer-timeout-s each); step --nan-at carries NaN as the motor angle. After
   the answer of step --bogus-at, one extra message stamped BOGUS_STAMP_NS (~30 years) with
   the same angles, and its answer awaited likewise (issue 9 sec. 3). The controller's raw
   path (issue 13; these count the samples sent, = the step without --bogus-at): sample
   --foreign-at goes out in a layout the fixed codec refuses (names
   reversed, [<wheel>_wheel, <wheel>_motor], with the positions to match, and frame id
   ``foreign_probe``: the same sample all the same); sample --odd-stamp-at carries its stamp
   in a non-canonical form (sec - 1, nanosec + 1e9: the same instant); just before sample
   --garbage-at, bytes that are no JointState at all (GARBAGE, no answer awaited). After the
   answer of sample --pause-at, creates --pause-file and sends nothing more, spinning until
   SIGINT (a run stopped in the middle: the test stops the controller meanwhile). Then
   listens 0.5 s more for late or duplicate messages.
4. Writes JSON to FILE: ``reference_matched`` (bool) and ``reference_matched_after_s``,
   ``attempts`` (per joint name: armed or not, seconds waited), ``sent`` (stamps [ns],
   positions and seconds until the answer came), ``commands`` (stamp, its (sec, nanosec), name,
   effort of every motor_torque_command), ``states`` (stamp, its (sec, nanosec), step, method,
   reference_nm, motor_torque_command_nm of every controller_state), ``missing_answer`` (first
   stamp that got no command in time, or null), ``garbage_sent``. Prints ``probe: wrote
   FILE``. SIGINT ends it early (JSON still written).
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException

from rgiwm_interfaces.msg import WheelControllerStateArray
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from rgiwm_common.contract import (CONTROLLER_STATE, ENCODERS, MOTOR_TORQUE_COMMAND,
                                   TORQUE_REFERENCE, WHEELS, encoder_joints, header_stamp_ns,
                                   reference_joint)
from rgiwm_common.contract_ros import (stamp_fields, time_msg_as_written, to_duration_msg,
                                       to_time_msg, topic_qos)

PERIOD_NS = 1_000_000
BOGUS_STAMP_NS = 30 * 365 * 86400 * 1_000_000_000
QUANTUM_RAD = 2.0 * math.pi / 2 ** 20
#: No JointState: the CDR_LE header, a stamp, then a frame_id length far beyond the bytes.
GARBAGE = b'\x00\x01\x00\x00' + struct.pack('<iII', 0, 0, 0x7FFFFFF0) + b'\xa5' * 12


def _point(item: str) -> tuple[float, float]:
    t, _, v = item.partition(':')
    return float(t), float(v)


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', required=True)
    parser.add_argument('--wheel', default=WHEELS[0], choices=WHEELS)
    parser.add_argument('--joint', action='append', default=[])
    parser.add_argument('--points', nargs='+', type=_point, default=[(0.0, 0.0), (10.0, 70.0)])
    parser.add_argument('--steps', type=int, default=200)
    parser.add_argument('--nan-at', type=int, default=-1)
    parser.add_argument('--bogus-at', type=int, default=-1)
    parser.add_argument('--foreign-at', type=int, default=-1)
    parser.add_argument('--odd-stamp-at', type=int, default=-1)
    parser.add_argument('--garbage-at', type=int, default=-1)
    parser.add_argument('--arm-timeout-s', type=float, default=5.0)
    parser.add_argument('--answer-timeout-s', type=float, default=5.0)
    parser.add_argument('--discovery-timeout-s', type=float, default=20.0)
    parser.add_argument('--pause-at', type=int, default=-1)
    parser.add_argument('--pause-file', default='')
    return parser.parse_args()


class Probe:
    """The stand-in's node, its publishers and what it records (steps 1-4 of the module doc)."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        wheel = self.wheel = args.wheel
        self.node = node = rclpy.create_node('rgiwm_controller_probe')
        self.rec: dict = {'attempts': [], 'sent': {'stamp_ns': [], 'position': [],
                                                   'answer_s': []},
                          'commands': [], 'states': [], 'missing_answer': None,
                          'garbage_sent': 0}
        node.create_subscription(JointState, MOTOR_TORQUE_COMMAND.name(wheel), self.on_command,
                                 topic_qos(MOTOR_TORQUE_COMMAND))
        node.create_subscription(WheelControllerStateArray, CONTROLLER_STATE.name(wheel),
                                 self.on_state, topic_qos(CONTROLLER_STATE))
        self.ref_pub = node.create_publisher(JointTrajectory, TORQUE_REFERENCE.name(wheel),
                                             topic_qos(TORQUE_REFERENCE))
        self.enc_pub = node.create_publisher(JointState, ENCODERS.name(wheel),
                                             topic_qos(ENCODERS))

    def on_command(self, msg: JointState) -> None:
        self.rec['commands'].append({'stamp_ns': header_stamp_ns(msg),
                                     'sec_nanosec': list(stamp_fields(msg)),
                                     'name': list(msg.name), 'effort': list(msg.effort)})

    def on_state(self, batch: WheelControllerStateArray) -> None:
        for msg in batch.samples:   # batches of recorder_batch_steps samples
            self.rec['states'].append({'stamp_ns': header_stamp_ns(msg),
                                       'sec_nanosec': list(stamp_fields(msg)),
                                       'step': msg.step,
                                       'method': msg.method, 'frame_id': msg.header.frame_id,
                                       'reference_nm': msg.reference_nm,
                                       'motor_torque_command_nm': msg.motor_torque_command_nm})

    def spin_until(self, condition, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > end:
                return False
            rclpy.spin_once(self.node, timeout_sec=0.01)
        return True

    def match_reference(self) -> bool:
        """Step 1: the controller's reference subscription first: otherwise a reference
        replaced before the controller matched would never be seen by it (latched depth 1
        keeps the last)."""
        t0 = time.monotonic()
        self.rec['reference_matched'] = self.spin_until(
            lambda: self.ref_pub.get_subscription_count() > 0, self.args.discovery_timeout_s)
        self.rec['reference_matched_after_s'] = time.monotonic() - t0
        return self.rec['reference_matched']

    def arm(self, joints: list[str]) -> bool:
        """Step 2: the reference under each joint name in turn until the controller arms."""
        for joint in joints:
            ref = JointTrajectory()
            ref.header.stamp = to_time_msg(0)
            ref.joint_names = [joint]
            for t_s, value in self.args.points:
                ref.points.append(JointTrajectoryPoint(
                    time_from_start=to_duration_msg(t_s), effort=[value]))
            self.ref_pub.publish(ref)
            t0 = time.monotonic()
            armed = self.spin_until(lambda: self.enc_pub.get_subscription_count() > 0,
                                    self.args.arm_timeout_s)
            self.rec['attempts'].append({'joint': joint, 'armed': armed,
                                         'waited_s': time.monotonic() - t0})
            if armed:
                return True
        return False

    def samples(self) -> list[tuple[int, float, float]]:
        """(stamp_ns, motor angle, wheel angle) of every encoder sample to send (step 3)."""
        args = self.args
        out = []
        for k in range(args.steps):
            t_s = k * PERIOD_NS * 1e-9
            thm = QUANTUM_RAD * math.floor(2.0 * t_s / QUANTUM_RAD)
            thl = QUANTUM_RAD * math.floor(0.4 * t_s / QUANTUM_RAD)
            if k == args.nan_at:
                thm = math.nan
            out.append((k * PERIOD_NS, thm, thl))
            if k == args.bogus_at:
                out.append((BOGUS_STAMP_NS, thm, thl))
        return out

    def encoder_message(self, k: int, stamp_ns: int, thm: float, thl: float) -> JointState:
        """Sample k as sent: the fixed layout, or the foreign one, or an odd stamp."""
        msg = JointState()
        msg.header.stamp = to_time_msg(stamp_ns)
        msg.name = list(encoder_joints(self.wheel))
        msg.position = [thm, thl]
        if k == self.args.foreign_at:
            msg.header.frame_id = 'foreign_probe'
            msg.name = msg.name[::-1]
            msg.position = [thl, thm]
        if k == self.args.odd_stamp_at:
            sec, nanosec = stamp_fields(msg)
            msg.header.stamp = time_msg_as_written(sec - 1, nanosec + 1_000_000_000)
        return msg

    def send_encoders(self) -> None:
        """Step 3: each sample after the answer to the previous one (lockstep)."""
        args, rec = self.args, self.rec
        for k, (stamp_ns, thm, thl) in enumerate(self.samples()):
            if k == args.garbage_at:
                self.enc_pub.publish(GARBAGE)    # a typed publisher sends bytes as they are
                rec['garbage_sent'] += 1
            self.enc_pub.publish(self.encoder_message(k, stamp_ns, thm, thl))
            rec['sent']['stamp_ns'].append(stamp_ns)
            rec['sent']['position'].append([thm, thl])
            t_sent = time.monotonic()
            if not self.spin_until(lambda stamp_ns=stamp_ns: any(
                    c['stamp_ns'] == stamp_ns for c in rec['commands'][-3:]),
                    args.answer_timeout_s):
                rec['missing_answer'] = stamp_ns
                return
            rec['sent']['answer_s'].append(time.monotonic() - t_sent)
            if k == args.pause_at:
                with open(args.pause_file, 'w', encoding='utf-8') as f:
                    f.write(f'{stamp_ns}\n')
                self.spin_until(lambda: False, 1e9)   # until SIGINT


def main() -> int:
    args = parse_args()
    joints = args.joint or [reference_joint(args.wheel, 'conventional')]

    rclpy.init()
    probe = Probe(args)
    try:
        if probe.match_reference() and probe.arm(joints):
            # Our writer has matched the controller's reader; give the reader side a moment
            # (a sample that reaches a reader before it matched us waits for the writer's next
            # heartbeat, up to 3 s in Fast DDS's defaults).
            probe.spin_until(lambda: False, 0.5)
            probe.send_encoders()
            probe.spin_until(lambda: False, 0.5)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        probe.node.destroy_node()
        rclpy.try_shutdown()
        with open(args.out, 'w', encoding='utf-8') as f:
            json.dump(probe.rec, f)
        print(f'probe: wrote {args.out}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

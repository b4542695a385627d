"""Stand-in controller and recorder for node tests of the simulator (rgiwm_sim sim_node).

Usage: python rgiwm_sim_probe.py --out FILE [--respond ramp|none] [--slope-nm-per-s 7]
                                 [--stop-at WHEEL:STEP] [--nan-at WHEEL:STEP]
                                 [--extra WHEEL:STEP:STAMP_S:EFFORT_NM]
                                 [--foreign-at WHEEL:STEP] [--bad-joint-at WHEEL:STEP]
                                 [--garbage-at WHEEL:STEP]
                                 [--until-steps N] [--max-wall-s 60] [--ready-file F]
                                 [--record truth,commands,states,vehicle,encoders,clock,...]

Recorder: subscribes, before anything else, to /sim/diagnostics and (``--record``, default
all) /gear_collisions, /clock, /vehicle/velocity and per wheel <wheel>/ground_truth,
<wheel>/motor_torque_command, <wheel>/controller_state and <wheel>/encoders (one subscription
each, so a simulator and controllers started with ``expected_recorders:=1`` wait for it).

Responder (``--respond ramp``): a second subscription per wheel on <wheel>/encoders answers
every encoder message with a <wheel>/motor_torque_command JointState, ``name`` =
[<wheel>_motor], ``effort`` = [slope * t] with t the encoder stamp [s] (the conventional ramp,
7 t N m), stamped with the encoder stamp. ``--stop-at rear_right:40`` stops answering that
wheel from step 40 on (step = stamp / 1 ms); ``--nan-at rear_left:100`` sends NaN once, at
that step. ``--extra rear_left:100:1000:150`` sends, at step 100 and just before the real
answer (through the same writer, so it arrives first), one more command stamped 1000 s with
150 N m: a stray or broken command the simulator must reject. The simulator's raw path (issue
13): ``--foreign-at rear_left:300`` sends the real answer of that step in a layout the fixed
codec refuses (frame id ``foreign_probe`` and one velocity value; a valid command all the
same); ``--bad-joint-at rear_right:300`` sends, just before the real answer, a command of the
right stamp with two names and two efforts (99 N m); ``--garbage-at rear_left:400`` sends, just
before the real answer, bytes that are no JointState at all (GARBAGE: a string length beyond
the message; rclpy's deserializer refuses it). All may be repeated.

Prints ``probe: ready`` on stdout (and creates ``--ready-file``) once every endpoint exists.
Ends on SIGINT, after ``--max-wall-s``, or (``--until-steps N``, needs ``truth`` recorded) once a
/sim/diagnostics message reports N steps and every wheel's ground truth of step N has arrived,
then 0.3 s more to drain. On the way out it writes everything it saw as JSON to FILE (stamps in
ns, arrival times in monotonic s) and prints ``probe: wrote FILE``.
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

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from rgiwm_interfaces.msg import GearCollision, WheelControllerStateArray, WheelGroundTruthArray
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from rgiwm_common.contract import (CLOCK, CONTROLLER_STATE, ENCODERS, GEAR_COLLISIONS,
                                   GROUND_TRUTH, MOTOR_TORQUE_COMMAND, SIM_DIAGNOSTICS,
                                   VEHICLE_VELOCITY, WHEELS, motor_joint, seconds_to_ns, time_ns)
from rgiwm_common.contract_ros import to_time_msg, topic_qos

PERIOD_NS = 1_000_000
#: No JointState: the CDR_LE header, a stamp, then a frame_id length far beyond the bytes.
GARBAGE = b'\x00\x01\x00\x00' + struct.pack('<iII', 0, 0, 0x7FFFFFF0) + b'\xa5' * 12


def _wheel_steps(items: list[str], what: str) -> dict[str, set[int]]:
    out: dict[str, set[int]] = {w: set() for w in WHEELS}
    for item in items:
        wheel, _, step = item.partition(':')
        if wheel not in out or not step.isdigit():
            raise SystemExit(f'{what}: expected WHEEL:STEP with WHEEL in {WHEELS}, got {item!r}')
        out[wheel].add(int(step))
    return out


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', required=True, help='JSON file written on exit')
    parser.add_argument('--respond', choices=['ramp', 'none'], default='ramp')
    parser.add_argument('--slope-nm-per-s', type=float, default=7.0)
    parser.add_argument('--stop-at', action='append', default=[], metavar='WHEEL:STEP')
    parser.add_argument('--nan-at', action='append', default=[], metavar='WHEEL:STEP')
    parser.add_argument('--extra', action='append', default=[],
                        metavar='WHEEL:STEP:STAMP_S:EFFORT_NM')
    parser.add_argument('--foreign-at', action='append', default=[], metavar='WHEEL:STEP')
    parser.add_argument('--bad-joint-at', action='append', default=[], metavar='WHEEL:STEP')
    parser.add_argument('--garbage-at', action='append', default=[], metavar='WHEEL:STEP')
    parser.add_argument('--until-steps', type=int, default=0)
    parser.add_argument('--max-wall-s', type=float, default=60.0)
    parser.add_argument('--record', default='all',
                        help='comma-separated subset of truth,commands,states,vehicle,encoders,'
                             'clock,collisions (diagnostics always): fewer callbacks on a busy '
                             'machine')
    parser.add_argument('--ready-file', help='created (empty) once every endpoint exists')
    return parser.parse_args()


def _extra_commands(items: list[str]) -> dict[tuple[str, int], list[tuple[int, float]]]:
    """--extra: per (wheel, step), the stray commands (stamp ns, effort N m) sent before."""
    extra: dict[tuple[str, int], list[tuple[int, float]]] = {}
    for item in items:
        wheel, step, stamp_s, effort = item.split(':')
        if wheel not in WHEELS:
            raise SystemExit(f'--extra: WHEEL must be one of {WHEELS}, got {item!r}')
        extra.setdefault((wheel, int(step)), []).append((seconds_to_ns(float(stamp_s)),
                                                          float(effort)))
    return extra


def _recorded_groups(text: str) -> set[str]:
    groups = {'truth', 'commands', 'states', 'vehicle', 'encoders', 'clock', 'collisions'}
    record = groups if text == 'all' else set(text.split(','))
    if not record <= groups:
        raise SystemExit(f'--record: unknown group(s) {sorted(record - groups)}')
    return record


def _new_record() -> dict:
    return {
        'collisions': [], 'clock_ns': [], 'diagnostics': [],
        'vehicle': {'stamp_ns': [], 'speed_mps': []},
        'truth': {w: {k: [] for k in ('stamp_ns', 'contact', 'motor_torque_nm', 'joint_torque_nm',
                                      'torsion_angle_rad', 'backlash_width_rad',
                                      'motor_angle_rad', 'load_angle_rad')} for w in WHEELS},
        'encoders': {w: {'stamp_ns': [], 'name': None, 'position': [], 'arrival_s': [],
                         'velocity_len': 0, 'effort_len': 0} for w in WHEELS},
        'commands': {w: {'stamp_ns': [], 'effort': []} for w in WHEELS},
        'states': {w: {'stamp_ns': [], 'step': [], 'method': [], 'motor_torque_command_nm': [],
                       'joint_torque_estimate_nm': []} for w in WHEELS},
        'sent': {w: 0 for w in WHEELS}, 'extra_sent': 0, 'foreign_sent': 0,
        'bad_joint_sent': 0, 'garbage_sent': 0,
    }


def _subscribe_global(node, rec: dict, record: set[str], until_steps: int, done: dict) -> None:
    """The global topics: collisions, clock, vehicle (as --record says), diagnostics always
    (``done['diag']`` once every status reached --until-steps)."""
    def on_collision(msg: GearCollision) -> None:
        rec['collisions'].append({'wheel': msg.wheel, 'frame_id': msg.header.frame_id,
                                  'stamp_ns': time_ns(msg.header.stamp), 'index': msg.index,
                                  'flank': msg.flank,
                                  'torsional_velocity_radps': msg.torsional_velocity_radps})

    def on_diag(msg: DiagnosticArray) -> None:
        entry = {st.name: {kv.key: kv.value for kv in st.values} for st in msg.status}
        rec['diagnostics'].append(entry)
        if until_steps and all(int(v.get('steps', -1)) >= until_steps
                               for v in entry.values()):
            done['diag'] = True

    def on_vehicle(msg: TwistStamped) -> None:
        rec['vehicle']['stamp_ns'].append(time_ns(msg.header.stamp))
        rec['vehicle']['speed_mps'].append(msg.twist.linear.x)

    if 'collisions' in record:
        node.create_subscription(GearCollision, GEAR_COLLISIONS.name(), on_collision,
                                 topic_qos(GEAR_COLLISIONS))
    if 'clock' in record:
        node.create_subscription(Clock, CLOCK.name(),
                                 lambda m: rec['clock_ns'].append(time_ns(m.clock)),
                                 topic_qos(CLOCK))
    node.create_subscription(DiagnosticArray, SIM_DIAGNOSTICS.name(), on_diag,
                             topic_qos(SIM_DIAGNOSTICS))
    if 'vehicle' in record:
        node.create_subscription(TwistStamped, VEHICLE_VELOCITY.name(), on_vehicle,
                                 topic_qos(VEHICLE_VELOCITY))


def _subscribe_wheel(node, rec: dict, record: set[str], wheel: str) -> None:
    """A wheel's ground truth, commands, controller states and encoders (as --record says)."""
    truth, enc, cmds = rec['truth'][wheel], rec['encoders'][wheel], rec['commands'][wheel]
    states = rec['states'][wheel]

    def on_truth(batch: WheelGroundTruthArray) -> None:
        truth.setdefault('messages', 0)
        truth['messages'] += 1
        for msg in batch.samples:
            truth['stamp_ns'].append(time_ns(msg.header.stamp))
            truth['contact'].append(msg.contact)
            truth['motor_torque_nm'].append(msg.motor_torque_nm)
            truth['joint_torque_nm'].append(msg.joint_torque_nm)
            truth['torsion_angle_rad'].append(msg.torsion_angle_rad)
            truth['backlash_width_rad'].append(msg.backlash_width_rad)
            truth['motor_angle_rad'].append(msg.motor_angle_rad)
            truth['load_angle_rad'].append(msg.load_angle_rad)

    def on_command(msg: JointState) -> None:
        cmds['stamp_ns'].append(time_ns(msg.header.stamp))
        cmds['effort'].append(list(msg.effort))

    def on_state(batch: WheelControllerStateArray) -> None:
        for msg in batch.samples:
            states['stamp_ns'].append(time_ns(msg.header.stamp))
            states['step'].append(msg.step)
            states['method'].append(msg.method)
            states['motor_torque_command_nm'].append(msg.motor_torque_command_nm)
            states['joint_torque_estimate_nm'].append(msg.joint_torque_estimate_nm)

    def on_encoders(msg: JointState) -> None:
        enc['arrival_s'].append(time.monotonic())
        enc['stamp_ns'].append(time_ns(msg.header.stamp))
        enc['name'] = list(msg.name)
        enc['position'].append(list(msg.position))
        enc['velocity_len'] = max(enc['velocity_len'], len(msg.velocity))
        enc['effort_len'] = max(enc['effort_len'], len(msg.effort))

    if 'truth' in record:
        node.create_subscription(WheelGroundTruthArray, GROUND_TRUTH.name(wheel), on_truth,
                                 topic_qos(GROUND_TRUTH))
    if 'commands' in record:
        node.create_subscription(JointState, MOTOR_TORQUE_COMMAND.name(wheel), on_command,
                                 topic_qos(MOTOR_TORQUE_COMMAND))
    if 'states' in record:
        node.create_subscription(WheelControllerStateArray, CONTROLLER_STATE.name(wheel),
                                 on_state, topic_qos(CONTROLLER_STATE))
    if 'encoders' in record:
        node.create_subscription(JointState, ENCODERS.name(wheel), on_encoders,
                                 topic_qos(ENCODERS))


class Responder:
    """The stand-in controller of one wheel (--respond ramp): a command per encoder sample,
    slope * t N m, with the faults the arguments ask for at their steps."""

    def __init__(self, node, rec: dict, args: argparse.Namespace, wheel: str,
                 extra: dict[tuple[str, int], list[tuple[int, float]]]):
        self.rec, self.args, self.wheel, self.extra = rec, args, wheel, extra
        stop_at = _wheel_steps(args.stop_at, '--stop-at')[wheel]
        self.stop_at = min(stop_at) if stop_at else None
        self.nan_at = _wheel_steps(args.nan_at, '--nan-at')[wheel]
        self.foreign_at = _wheel_steps(args.foreign_at, '--foreign-at')[wheel]
        self.bad_joint_at = _wheel_steps(args.bad_joint_at, '--bad-joint-at')[wheel]
        self.garbage_at = _wheel_steps(args.garbage_at, '--garbage-at')[wheel]
        self.pub = node.create_publisher(JointState, MOTOR_TORQUE_COMMAND.name(wheel),
                                         topic_qos(MOTOR_TORQUE_COMMAND))

    def __call__(self, msg: JointState) -> None:
        stamp_ns = time_ns(msg.header.stamp)
        step = stamp_ns // PERIOD_NS
        if self.stop_at is not None and step >= self.stop_at:
            return
        self.send_faults(msg, step)
        wheel, rec = self.wheel, self.rec
        cmd = JointState()
        cmd.header.stamp = msg.header.stamp
        cmd.name = [motor_joint(wheel)]
        cmd.effort = [math.nan if step in self.nan_at
                      else self.args.slope_nm_per_s * stamp_ns * 1e-9]
        if step in self.foreign_at:
            cmd.header.frame_id = 'foreign_probe'
            cmd.velocity = [0.0]
            rec['foreign_sent'] += 1
        self.pub.publish(cmd)
        rec['sent'][wheel] += 1

    def send_faults(self, msg: JointState, step: int) -> None:
        """Before step's command: the stray commands, a bad-joint command, garbage bytes."""
        wheel, rec, pub = self.wheel, self.rec, self.pub
        for stray_ns, effort in self.extra.get((wheel, step), []):
            stray = JointState()
            to_time_msg(stray_ns, out=stray.header.stamp)
            stray.name = [motor_joint(wheel)]
            stray.effort = [effort]
            pub.publish(stray)
            rec['extra_sent'] += 1
        if step in self.bad_joint_at:
            bad = JointState()
            bad.header.stamp = msg.header.stamp
            bad.name = [motor_joint(wheel), f'{wheel}_wheel']
            bad.effort = [99.0, 99.0]
            pub.publish(bad)
            rec['bad_joint_sent'] += 1
        if step in self.garbage_at:
            pub.publish(GARBAGE)      # a typed publisher sends bytes as they are
            rec['garbage_sent'] += 1


def _spin(node, rec: dict, args: argparse.Namespace, done: dict) -> None:
    """Until --until-steps were reached everywhere (then 0.3 s more) or --max-wall-s."""
    deadline = time.monotonic() + args.max_wall_s
    want_ns = args.until_steps * PERIOD_NS
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if done['diag'] and all(rec['truth'][w]['stamp_ns'] and
                                rec['truth'][w]['stamp_ns'][-1] >= want_ns for w in WHEELS):
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
            return
    rec['timed_out'] = True


def main() -> int:
    args = parse_args()
    for what, items in (('--stop-at', args.stop_at), ('--nan-at', args.nan_at),
                        ('--foreign-at', args.foreign_at), ('--bad-joint-at', args.bad_joint_at),
                        ('--garbage-at', args.garbage_at)):
        _wheel_steps(items, what)      # a bad argument exits before rclpy
    extra = _extra_commands(args.extra)
    record = _recorded_groups(args.record)

    rclpy.init()
    node = rclpy.create_node('rgiwm_sim_probe')
    rec = _new_record()
    done = {'diag': False}
    _subscribe_global(node, rec, record, args.until_steps, done)
    for wheel in WHEELS:
        _subscribe_wheel(node, rec, record, wheel)
    if args.respond == 'ramp':
        for wheel in WHEELS:
            node.create_subscription(JointState, ENCODERS.name(wheel),
                                     Responder(node, rec, args, wheel, extra),
                                     topic_qos(ENCODERS))

    print('probe: ready', flush=True)
    if args.ready_file:
        open(args.ready_file, 'w', encoding='utf-8').close()
    try:
        _spin(node, rec, args, done)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        with open(args.out, 'w', encoding='utf-8') as f:
            json.dump(rec, f)
        print(f'probe: wrote {args.out}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

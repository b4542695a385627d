"""The one ground-truth publisher (rgiwm_sim.truth: the simulator node's and the lab car's),
in-process on stand-in publishers: the messages are decoded from the bytes it publishes."""

import math

import numpy as np
from geometry_msgs.msg import TwistStamped
from rclpy.serialization import deserialize_message
from rgiwm_interfaces.msg import GearCollision, WheelGroundTruth, WheelGroundTruthArray

from rgiwm_common.metrics import detect_collisions
from rgiwm_common.plant_params import PlantParams
from rgiwm_sim.truth import GroundTruthPublisher

MS = 1_000_000


class _Pub:
    def __init__(self, topic):
        self.topic_name, self.sent = topic, []

    def publish(self, msg):
        self.sent.append(msg)


class _Node:
    def __init__(self):
        self.pubs = {}

    def create_publisher(self, msg_type, topic, qos):
        self.pubs[topic] = _Pub(topic)
        return self.pubs[topic]


class _Plant:
    """The accessors GroundTruthPublisher reads; the torsion angle per wheel is set by hand."""

    def __init__(self, params):
        self.params = params
        self.dth = np.zeros(len(params.wheel_names))

    def __getattr__(self, name):
        if name == 'torsion_angle_rad':
            return lambda: self.dth
        if name == 'vehicle_speed_mps':
            return lambda: 2.5
        return lambda: np.arange(len(self.params.wheel_names), dtype=float) + 0.25


def test_contact_collisions_batches_and_stamps_of_a_subset_of_the_wheels():
    params = PlantParams()
    half = params.wheel('rear_right').half_backlash_rad
    node, plant = _Node(), _Plant(params)
    truth = GroundTruthPublisher(node, plant, ['rear_right'], MS, 2, 'test')
    truth.warm_up()
    assert all(not p.sent for p in node.pubs.values())      # the warm-up publishes nothing
    right = params.wheel_names.index('rear_right')
    dth = [0.0, half, np.nextafter(half, 1.0), -half - 1e-3, 0.0]
    for k, x in enumerate(dth):
        plant.dth[:] = 9.0                                    # the other wheel: never read
        plant.dth[right] = x
        truth.publish(k)
    truth.flush()
    batches = [deserialize_message(b, WheelGroundTruthArray)
               for b in node.pubs['/rear_right/ground_truth'].sent]
    assert [len(b.samples) for b in batches] == [2, 2, 1]
    samples = [s for b in batches for s in b.samples]
    assert [s.header.stamp.nanosec for s in samples] == [k * MS for k in range(5)]
    assert [s.torsion_angle_rad for s in samples] == dth
    W = WheelGroundTruth
    assert [s.contact for s in samples] == [W.CONTACT_GAP, W.CONTACT_GAP, W.CONTACT_POSITIVE,
                                            W.CONTACT_NEGATIVE, W.CONTACT_GAP]
    assert {s.backlash_width_rad for s in samples} == {2 * half}
    assert {s.header.frame_id for s in samples} == {'rear_right'}
    events = [deserialize_message(b, GearCollision) if isinstance(b, bytes) else b
              for b in node.pubs['/gear_collisions'].sent]
    want = detect_collisions([k * MS for k in range(5)], dth, 2 * half, [0.25 + right] * 5)
    assert [(e.header.stamp.nanosec, e.index, e.flank, e.wheel) for e in events] == \
        [(c.stamp_ns, c.index, c.flank, 'rear_right') for c in want] == \
        [(2 * MS, 1, 1, 'rear_right'), (3 * MS, 2, -1, 'rear_right')]
    assert truth.collisions == [2]
    speeds = [deserialize_message(b, TwistStamped) for b in node.pubs['/vehicle/velocity'].sent]
    assert [v.twist.linear.x for v in speeds] == [2.5] * 5
    assert not any(math.isnan(s.joint_torque_nm) for s in samples)

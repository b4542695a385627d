"""The plant's ground truth on ROS: the one publisher of the simulator node and the lab car.

Per sample ``k`` (stamp ``k * T``), for each published wheel: one sample of
``<wheel>/ground_truth`` (rgiwm_interfaces/WheelGroundTruthArray, ``batch_steps`` consecutive
samples per message, :class:`rgiwm_common.batch.SampleBatcher`; the partial batch goes out on
:meth:`GroundTruthPublisher.flush`), its ``contact`` field by
:func:`rgiwm_common.metrics.contact_flank`, and a ``/gear_collisions`` event when the
wheel's online :class:`rgiwm_common.metrics.CollisionDetector` sees one; then one
``/vehicle/velocity``. The per-sample messages go out as bytes packed by the fixed-layout
codecs of :mod:`rgiwm_common.cdr` (built once from the rclpy classes' fields; a changed .msg
whose values are not the ones packed here stops the node at start-up).

A snapshot (:meth:`GroundTruthPublisher.snapshot`) is a copy of the plant's present state as
Python floats: the lab car's real-time loop hands it to a thread of its own that publishes it.
"""

from __future__ import annotations

from typing import Any
from collections.abc import Sequence

from geometry_msgs.msg import TwistStamped
from rclpy.serialization import serialize_message
from rgiwm_interfaces.msg import GearCollision, WheelGroundTruth, WheelGroundTruthArray

from rgiwm_common import cdr
from rgiwm_common.batch import SampleBatcher
from rgiwm_common.contract import GEAR_COLLISIONS, GROUND_TRUTH, VEHICLE_VELOCITY
from rgiwm_common.contract_ros import qos_profile, to_time_msg
from rgiwm_common.metrics import Collision, CollisionDetector, contact_flank

__all__ = ['GroundTruthPublisher', 'truth_codecs']

#: contact_flank's state -> WheelGroundTruth.contact
_CONTACT = {0: WheelGroundTruth.CONTACT_GAP, 1: WheelGroundTruth.CONTACT_POSITIVE,
            -1: WheelGroundTruth.CONTACT_NEGATIVE}


def truth_codecs(wheels: Sequence[str], who: str) -> tuple[list, Any]:
    """The fixed-layout codecs (rgiwm_common.cdr) of each wheel's ground-truth batches (frame
    id: the wheel) and of the vehicle velocity (frame id ``base_link``), built from the rclpy
    classes' fields; raises CdrLayoutError (naming ``who``) when their values are not the ones
    this module packs."""
    truth = [cdr.checked_order(cdr.wheel_ground_truth_array(
        w, WheelGroundTruth.get_fields_and_field_types(),
        WheelGroundTruthArray.get_fields_and_field_types()), cdr.GROUND_TRUTH_VALUES, who)
        for w in wheels]
    velocity = cdr.checked_order(cdr.twist_stamped(
        'base_link', fields=TwistStamped.get_fields_and_field_types()), cdr.TWIST_VALUES, who)
    return truth, velocity


class GroundTruthPublisher:
    """The ground truth of ``wheels`` (a subset of the plant's, any order) of ``plant`` (a
    ``rgiwm_sim.plant.Plant``) on ``node``'s publishers; ``who`` names the node in a layout
    error."""

    def __init__(self, node: Any, plant: Any, wheels: Sequence[str], period_ns: int,
                 batch_steps: int, who: str) -> None:
        self.plant = plant
        self.wheels = list(wheels)
        self.period_ns = period_ns
        names = list(plant.params.wheel_names)
        self._index = [names.index(w) for w in self.wheels]
        wheel_params = [plant.params.wheel(w) for w in self.wheels]
        self._backlash = [float(p.backlash_width_rad) for p in wheel_params]
        self._half = [p.half_backlash_rad for p in wheel_params]
        self.truth_pubs = [node.create_publisher(WheelGroundTruthArray, GROUND_TRUTH.name(w),
                                                 qos_profile(GROUND_TRUTH.qos))
                           for w in self.wheels]
        self.vehicle_pub = node.create_publisher(TwistStamped, VEHICLE_VELOCITY.name(),
                                                 qos_profile(VEHICLE_VELOCITY.qos))
        self.collision_pub = node.create_publisher(GearCollision, GEAR_COLLISIONS.name(),
                                                   qos_profile(GEAR_COLLISIONS.qos))
        self.detectors = [CollisionDetector(p.backlash_width_rad) for p in wheel_params]
        #: collisions per wheel so far (the diagnostics, the 'done' lines)
        self.collisions = [0] * len(self.wheels)
        truth, self._velocity_codec = truth_codecs(self.wheels, who)
        self._batchers = [SampleBatcher(c, batch_steps, p.publish)
                          for c, p in zip(truth, self.truth_pubs)]

    def warm_up(self) -> None:
        """The per-sample path once on throw-away state (docs/architecture.md, "Warm-up before
        arming"): the plant's accessors of a snapshot, a full batch (and a single sample)
        packed by each ground-truth codec through a throw-away batcher (the array codec builds
        its layout per batch size on first use), the velocity codec, a detector and a
        collision event's message serialized; nothing is published."""
        self.snapshot(0)
        gap = _CONTACT[contact_flank(0.0, self._half[0])]
        for batcher in self._batchers:
            for n in {1, batcher.steps}:
                scratch = SampleBatcher(batcher.codec, n, lambda data: None)
                for k in range(n):
                    scratch.append(k, *(0.0,) * 12, gap)
        self._velocity_codec.pack(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        detector = CollisionDetector(self._backlash[0])
        for k, dth in enumerate((0.0, self._backlash[0], 0.0, -self._backlash[0])):
            hit = detector.update(k * self.period_ns, dth, 1.0)
            if hit is not None:
                serialize_message(self._event(0, k * self.period_ns, hit))

    def snapshot(self, k: int) -> tuple:
        """Sample ``k``: the plant's present state, copied (Python floats, the same doubles)."""
        p = self.plant
        return (k, p.motor_angle_rad().tolist(), p.load_angle_rad().tolist(),
                p.motor_velocity_radps().tolist(), p.load_velocity_radps().tolist(),
                p.torsion_angle_rad().tolist(), p.torsional_velocity_radps().tolist(),
                p.joint_torque_nm().tolist(), p.motor_torque_nm().tolist(), p.slip().tolist(),
                p.friction_coefficient().tolist(), p.driving_force_n().tolist(),
                float(p.vehicle_speed_mps()))

    def publish(self, k: int) -> None:
        """Ground truth of sample ``k`` (the plant's present state), stamped ``k * T``."""
        self.publish_snapshot(self.snapshot(k))

    def publish_snapshot(self, snap: tuple) -> None:
        """Publish one :meth:`snapshot` (any one thread; snapshots in sample order)."""
        k, thm, thl, wm, wl, dth, dw, ts, tm, slip, mu, fd, speed = snap
        stamp_ns = k * self.period_ns
        for j, i in enumerate(self._index):
            theta_s = dth[i]
            # GROUND_TRUTH_VALUES' order
            self._batchers[j].append(
                stamp_ns, thm[i], thl[i], wm[i], wl[i], theta_s, dw[i], ts[i], tm[i], slip[i],
                mu[i], fd[i], self._backlash[j], _CONTACT[contact_flank(theta_s, self._half[j])])
            hit = self.detectors[j].update(stamp_ns, theta_s, dw[i])
            if hit is not None:
                self.collisions[j] += 1
                self.collision_pub.publish(self._event(j, stamp_ns, hit))
        self.vehicle_pub.publish(self._velocity_codec.pack(stamp_ns, speed, 0.0, 0.0, 0.0, 0.0,
                                                           0.0))

    def flush(self) -> None:
        """The partial ground-truth batches (the end of a run, a stop): no sample is lost."""
        for batcher in self._batchers:
            batcher.flush()

    def _event(self, j: int, stamp_ns: int, hit: Collision) -> GearCollision:
        event = GearCollision()
        event.header.stamp = to_time_msg(stamp_ns)
        event.header.frame_id = self.wheels[j]
        event.wheel = self.wheels[j]
        event.index = hit.index
        event.flank = hit.flank
        event.torsional_velocity_radps = hit.torsional_velocity_radps
        return event

"""The rclpy face of :mod:`rgiwm_common.contract`: QoS profiles and stamp messages (nodes only).

Every node, the recorder and the probes take their QoSProfile objects and their
``builtin_interfaces/Time`` conversions from here; nothing else builds one.
"""

from __future__ import annotations

import functools
import math

from builtin_interfaces.msg import Duration, Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from rgiwm_common.contract import QosSpec, Topic, split_stamp_ns

__all__ = ['qos_profile', 'topic_qos', 'to_time_msg', 'to_duration_msg', 'stamp_fields',
           'time_msg_as_written']


@functools.cache
def qos_profile(spec: QosSpec) -> QoSProfile:
    """The QoSProfile of a contract QosSpec (reliable, keep-last)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                    else DurabilityPolicy.VOLATILE))


def topic_qos(topic: Topic, depth: int | None = None) -> QoSProfile:
    """The QoS of ``topic``; ``depth`` overrides the history depth of a volatile topic (the
    recorder subscribes deeper than the publishers keep)."""
    spec = topic.qos
    if depth is not None and not spec.transient_local:
        spec = QosSpec(depth=depth)
    return qos_profile(spec)


def to_time_msg(ns: int, out: Time | None = None) -> Time:
    """A ``builtin_interfaces/Time`` of integer nanoseconds (filled into ``out`` if given)."""
    sec, nanosec = split_stamp_ns(ns)
    if out is None:
        return Time(sec=sec, nanosec=nanosec)
    out.sec = sec
    out.nanosec = nanosec
    return out


def to_duration_msg(seconds: float) -> Duration:
    """A ``builtin_interfaces/Duration`` of ``seconds`` (>= 0), to the nearest nanosecond."""
    sec = int(math.floor(seconds))
    return Duration(sec=sec, nanosec=int(round((seconds - sec) * 1e9)))


def stamp_fields(msg) -> tuple[int, int]:
    """``(sec, nanosec)`` of ``msg.header.stamp`` as written, canonical or not: for the checks
    that a node answers a stamp exactly as it came (``nanosec`` >= 1e9 is another writing of
    the same instant; :func:`rgiwm_common.contract.header_stamp_ns` gives the instant)."""
    return int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)


def time_msg_as_written(sec: int, nanosec: int) -> Time:
    """A ``builtin_interfaces/Time`` with exactly these fields, canonical or not (tests and
    probes of how a node answers an unusual writing of a stamp; nodes use
    :func:`to_time_msg`)."""
    return Time(sec=sec, nanosec=nanosec)

"""The rclpy side of :mod:`rgiwm_common.cdr`: read a raw JointState sample, fast or general.

A node that takes its 1 kHz JointState samples raw (``raw=True``) reads each one
through a :class:`JointStateReader`: the fixed-layout codec when the bytes are exactly the
expected message (the normal case), rclpy's ``deserialize_message`` otherwise (a foreign
publisher, other names, other array lengths), so that the node's core sees the same
``(stamp_ns, names, values)`` either way and decides about the sample exactly as with a
message object. Bytes that do not deserialize at all give None: the caller treats them as a
malformed sample.
"""

from __future__ import annotations

from collections.abc import Sequence

from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from rgiwm_common.cdr import FixedCodec
from rgiwm_common.contract import time_ns

__all__ = ['JointStateReader']

_FIELDS = ('position', 'velocity', 'effort')


class JointStateReader:
    """Reads serialized JointState samples of one fixed layout (``codec``, from
    :func:`rgiwm_common.cdr.joint_state`), whose values are the array ``field``."""

    def __init__(self, codec: FixedCodec, field: str) -> None:
        if codec.joint_names is None:
            raise ValueError('JointStateReader: the codec is not a JointState codec')
        if field not in _FIELDS:
            raise ValueError(f'JointStateReader: field must be one of {", ".join(_FIELDS)}, '
                             f'got {field!r}')
        prefix = f'{field}['
        if codec.value_names and not all(n.startswith(prefix) for n in codec.value_names):
            raise ValueError(f'JointStateReader: the codec carries {codec.value_names[0]}, '
                             f'not {field}')
        self.codec = codec
        self.field = field
        #: The names handed out on the fast path (a list, as the cores compare them; shared:
        #: not to be modified by the caller).
        self.names: list[str] = list(codec.joint_names)
        self.fast = 0       #: samples read by the codec
        self.general = 0    #: samples read by deserialize_message
        self.unreadable = 0  #: bytes that are no JointState at all

    def read(self, data: bytes) -> tuple[int, Sequence[str], Sequence[float]] | None:
        """``(stamp_ns, names, values of field)`` of one serialized JointState, or None."""
        got = self.codec.unpack(data)
        if got is not None:
            self.fast += 1
            return got[0], self.names, got[1]
        try:
            msg = deserialize_message(data, JointState)
        except Exception:  # noqa: BLE001 - rclpy raises RMWError (and others) on broken bytes
            self.unreadable += 1
            return None
        self.general += 1
        return time_ns(msg.header.stamp), list(msg.name), list(getattr(msg, self.field))

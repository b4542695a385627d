"""Batches of per-step samples for the recorder-only topics (no ROS import).

``<wheel>/ground_truth`` and ``<wheel>/controller_state`` are read by the recorder only, so
their publishers send ``recorder_batch_steps`` consecutive samples per message (the arrays
``rgiwm_interfaces/WheelGroundTruthArray`` and ``WheelControllerStateArray``; docs/topics.md):
one Fast DDS write and one recorder wake-up per N steps instead of per step.
:class:`SampleBatcher` is that decision, ROS-free: a node appends each step's sample; when N are
collected they are packed by the array codec (:class:`rgiwm_common.cdr.ArrayCodec`) into one
serialized message and handed to ``publish`` (a callable taking bytes: in a node, the typed
publisher's ``publish``); :meth:`SampleBatcher.flush` hands over the partial batch (the end of a
run, an ordered stop), so that no sample is lost: the messages of a run, concatenated, hold
every appended sample exactly once, in order.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ['RECORDER_BATCH_STEPS_MIN', 'RECORDER_BATCH_STEPS_MAX',
           'RECORDER_BATCH_STEPS_DEFAULT', 'RECORDER_BATCH_STEPS_BOUNDS', 'SampleBatcher']

#: ``recorder_batch_steps``: samples per message, 1 (one per message, still the array type)
#: to 100 (0.1 s at 1 kHz: the recorder's queue depth of 1000 messages still holds 100 s).
RECORDER_BATCH_STEPS_MIN = 1
RECORDER_BATCH_STEPS_MAX = 100
RECORDER_BATCH_STEPS_DEFAULT = 10
#: The bounds as the parameter dataclasses' field metadata (rgiwm_common.params.check_bounds).
RECORDER_BATCH_STEPS_BOUNDS = {'min': RECORDER_BATCH_STEPS_MIN,
                               'max': RECORDER_BATCH_STEPS_MAX}


class SampleBatcher:
    """Collects samples ``(stamp_ns, *values)`` and publishes them ``steps`` at a time.

    ``codec``: an object with ``pack(samples) -> bytes`` (an ArrayCodec); ``steps``: samples
    per message, an int in [1, 100]; ``publish``: called with each packed message. Within a
    message the stamps increase strictly. A sample at or before the previous one's stamp (the
    car's sample clock re-anchoring backwards on its wall epoch, docs/can.md "Time"; a repeated
    sample) is not an error and is not dropped: the batch so far is published first and the
    sample starts the next one (counted in ``restarts``), so the messages, concatenated, still
    hold every sample exactly once in the order it came.
    """

    def __init__(self, codec, steps: int, publish: Callable[[bytes], object]) -> None:
        if isinstance(steps, bool) or not isinstance(steps, int) or not (
                RECORDER_BATCH_STEPS_MIN <= steps <= RECORDER_BATCH_STEPS_MAX):
            raise ValueError(f'recorder_batch_steps: an int in [{RECORDER_BATCH_STEPS_MIN}, '
                             f'{RECORDER_BATCH_STEPS_MAX}], got {steps!r}')
        self.codec = codec
        self.steps = steps
        self._publish = publish
        self._samples: list[tuple] = []
        self._last_stamp_ns: int | None = None
        #: messages and samples handed to ``publish`` so far
        self.messages = 0
        self.samples = 0
        #: batches ended early by a stamp at or before the previous one
        self.restarts = 0

    @property
    def pending(self) -> int:
        """Samples appended and not yet published."""
        return len(self._samples)

    def append(self, stamp_ns: int, *values) -> bool:
        """Take one sample; publish the batch when it is full. True when it published."""
        if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
            self.restarts += 1
            self.flush()                 # the order within a message holds; nothing is lost
        self._last_stamp_ns = stamp_ns
        self._samples.append((stamp_ns, *values))
        if len(self._samples) >= self.steps:
            self._send()
            return True
        return False

    def flush(self) -> int:
        """Publish the partial batch, if any; returns how many samples it held (0: nothing
        was published)."""
        n = len(self._samples)
        if n:
            self._send()
        return n

    def _send(self) -> None:
        samples, self._samples = self._samples, []
        data = self.codec.pack(samples)
        self._publish(data)
        self.messages += 1
        self.samples += len(samples)

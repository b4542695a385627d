"""The car's sample clock as the bridge reconstructs it; no ROS import, times passed in.

An encoder sample's stamp is **not** the moment the bridge happened to receive it: it is the
time of the car's sample clock, ``stamp = epoch + n * T`` with ``n`` the number of sample
periods ``T`` since the first sample the bridge saw. ``n`` follows the alive counter of the
encoder frames (one CAN FD frame per wheel and sample, both encoders in it; its 4-bit
counter advances by 1 per sample, docs/can.md): each new sample advances ``n`` by the
counter's step (mod 16), so a lost sample advances it by 2 and stamps stay on the grid.
Consequences:

- consecutive stamps differ by exactly ``T`` (the controller's stamp-spacing check is never
  fooled by receive jitter, on the car or on a loaded lab machine);
- in **lockstep** (lab only) the fake car advances its plant by one period only when both
  wheels' answers to sample ``k`` arrived, so ``n * T`` *is* the plant's virtual time; with
  ``epoch = 0`` the stamps are exactly the simulator's ``k * T`` (docs/can.md, "Time").

Two modes (``TimeSourceParams.mode``):

``realtime``
    The bridge's safety checks run on its own monotonic clock (``CLOCK_MONOTONIC``). With
    ``stamp_epoch: wall`` (the car) the epoch is the receive time of the first sample
    (``CLOCK_REALTIME``), and the clock is re-anchored (counted, ``resyncs``) when the stamp and
    the receive time drift apart by more than ``max_offset_s`` (the car's oscillator against
    the bridge's clock, or more than 8 lost samples, beyond which the 4-bit counter is
    ambiguous); with ``stamp_epoch: zero`` (lab) ``epoch = 0`` and the stamps are the fake
    car's plant time.
``lockstep``
    Only on a lab bus (``udp_multicast``, ``virtual``; refused on ``socketcan``). Stamps are
    ``n * T`` from 0, and the bridge's **safety clock is the virtual time** of the latest sample
    received (``now_ns``): a command timeout of 20 ms means 20 sample periods without a valid
    answer, the age of an answer is counted in sample periods. A slow machine slows the whole
    loop down but never trips a check: in lockstep no sample is sent before both answers to the
    previous one arrived. A hung process stops virtual time (the plant stands still); the fake
    car then ends the run after its wall-clock ``lockstep_timeout_s``.
"""

from __future__ import annotations

import collections
import dataclasses

__all__ = ['TimeSourceParams', 'SampleClock', 'LAB_INTERFACES']

#: Interfaces on which lockstep (virtual time) is allowed: never a real car's bus.
LAB_INTERFACES = ('udp_multicast', 'virtual')
_MODULUS = 16


@dataclasses.dataclass(frozen=True)
class TimeSourceParams:
    """Where the bridge's time comes from (``time_source.*`` in can_bridge.yaml)."""

    #: realtime: safety on the bridge's monotonic clock; lockstep: on the samples' virtual time
    mode: str = dataclasses.field(default='realtime',
                                  metadata={'choices': ('realtime', 'lockstep')})
    #: wall: epoch = receive time of the first sample (the car); zero: epoch = 0 (lab)
    stamp_epoch: str = dataclasses.field(default='wall', metadata={'choices': ('wall', 'zero')})
    #: the car's sample period T (s): one encoder sample per wheel every T
    sample_period_s: float = dataclasses.field(default=0.001,
                                               metadata={'min': 0.0001, 'max': 0.1})
    #: wall epoch only: re-anchor when stamp and receive time differ by more than this (s);
    #: at most 8 sample periods (the 4-bit alive counter is unambiguous up to 8 lost samples)
    max_offset_s: float = dataclasses.field(default=0.005, metadata={'min': 0.0001, 'max': 0.8})
    #: lockstep only: hold each wheel's encoder samples until its encoder publisher has matched
    #: this many subscriptions (its controller and the recorders; the launcher sets 2), so that
    #: no sample is published before every reader can receive it (a reader that the graph
    #: shows is not yet matched by this writer: seen as 58 samples missing from a bag under
    #: load); 0 = publish at once. In virtual time waiting costs nothing: the fake car advances
    #: only on answers. Never on the car: there a sample is for now or never.
    lockstep_encoder_subscribers: int = dataclasses.field(default=0,
                                                          metadata={'min': 0, 'max': 10})


class SampleClock:
    """Sample counter and stamp of each wheel's encoder samples (see the module doc).

    ``sample(wheel, counter, rx_ns)`` is called for every valid encoder frame (one per sample;
    ``rx_ns`` its receive time, ``CLOCK_REALTIME``); it returns the sample's stamp (ns).
    ``counts``: ``samples``, ``skipped`` (sample periods lost between received samples),
    ``resyncs`` (re-anchored, wall epoch only).
    """

    def __init__(self, params: TimeSourceParams) -> None:
        self.params = params
        self.period_ns = int(round(params.sample_period_s * 1e9))
        self._max_offset_ns = int(round(params.max_offset_s * 1e9))
        self._wall = params.stamp_epoch == 'wall' and params.mode == 'realtime'
        self._epoch_ns: int | None = None
        #: per wheel: (last counter, its n)
        self._last: dict[str, tuple[int, int]] = {}
        self._latest_ns = 0
        self.counts: collections.Counter[str] = collections.Counter()

    @property
    def lockstep(self) -> bool:
        return self.params.mode == 'lockstep'

    def now_ns(self) -> int:
        """Virtual time: the stamp of the latest sample received (0 before the first)."""
        return self._latest_ns

    def sample(self, wheel: str, counter: int, rx_ns: int) -> int:
        """The stamp (ns) of the sample of ``wheel`` whose frames carry alive ``counter``."""
        last = self._last.get(wheel)
        if self._epoch_ns is None:
            self._epoch_ns = rx_ns if self._wall else 0
        if last is None:
            # Another wheel may have started the clock already: join it at the nearest n.
            n = 0 if not self._last else max(m for _, m in self._last.values())
            self.counts['samples'] += 1
        elif counter == last[0]:
            # the same sample again: never from the bridge's FrameReceiver (it drops a repeated
            # counter), kept so that a repeat can never move the clock
            n = last[1]
        else:
            step = (counter - last[0]) % _MODULUS
            n = last[1] + step
            self.counts['samples'] += 1
            self.counts['skipped'] += step - 1
        stamp = self._epoch_ns + n * self.period_ns
        if self._wall and abs(rx_ns - stamp) > self._max_offset_ns:
            self._epoch_ns += rx_ns - stamp      # re-anchor on this sample's receive time
            stamp = rx_ns
            self.counts['resyncs'] += 1
        self._last[wheel] = (counter, n)
        if stamp > self._latest_ns:
            self._latest_ns = stamp
        return stamp

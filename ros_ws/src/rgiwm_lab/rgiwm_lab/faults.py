"""Fault injection for the fake car (tests and the fault benchmark only; never on the car).

One ``TxFaultInjector`` sits in the fake car's transmit path (``FakeCar.tx_hook``) and, while
active, changes what the car puts on the bus, as a failing car would:

- ``silence``: the bus goes away, nothing of the car's is sent (encoder and status frames);
- ``corrupt``: every encoder frame goes out with its CRC byte inverted, in its own frame format
  (CAN FD, bit rate switch) so that the CRC rule, not the format rule, rejects it (a burst of
  corrupt frames: a bad connector, EMI);
- ``replay``: every encoder frame is the last good frame of its identifier again, same alive
  counter, same angles (a stuck transmitter, or a replay of one frame).

The bridge must answer each with zero torque within its encoder timeout (no fresh sample, so
nothing to answer: ``NO_ENCODER``). It is switched on and off by SIGUSR2 (``install_signal``)
or by ``set_active``; ``on_ns``/``off_ns`` record when (wall clock, the bus timestamps' clock).
"""

from __future__ import annotations

import collections
import signal
import time

import can

__all__ = ['FAULT_MODES', 'TxFaultInjector', 'install_signal']

FAULT_MODES = ('silence', 'corrupt', 'replay')


class TxFaultInjector:
    """``__call__(message)`` -> the message to send instead, or None to send nothing.

    ``encoder_ids``: the arbitration IDs of the car's encoder frames (only those are corrupted
    or replayed; ``silence`` drops every frame)."""

    def __init__(self, mode: str, encoder_ids) -> None:
        if mode not in FAULT_MODES:
            raise ValueError(f'--inject: must be one of {", ".join(FAULT_MODES)}, got {mode!r}')
        self.mode = mode
        self._encoder_ids = frozenset(encoder_ids)
        self._last: dict[int, can.Message] = {}
        self._pending: bool | None = None
        self.active = False
        self.on_ns: list[int] = []
        self.off_ns: list[int] = []
        self.counts: collections.Counter[str] = collections.Counter()

    def request_toggle(self) -> None:
        """Async-signal-safe: the change takes effect at the next frame sent."""
        self._pending = not self.active if self._pending is None else not self._pending

    def set_active(self, active: bool) -> None:
        if active != self.active:
            self.active = active
            (self.on_ns if active else self.off_ns).append(time.time_ns())

    def __call__(self, message: can.Message) -> can.Message | None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            self.set_active(pending)
        aid = message.arbitration_id
        if not self.active:
            if aid in self._encoder_ids:
                self._last[aid] = message
            return message
        if self.mode == 'silence':
            self.counts['dropped'] += 1
            return None
        if aid not in self._encoder_ids:
            return message
        if self.mode == 'corrupt':
            data = bytearray(message.data)
            data[0] ^= 0xFF
            self.counts['corrupted'] += 1
            return can.Message(arbitration_id=aid, data=bytes(data), is_extended_id=False,
                               dlc=message.dlc, is_fd=message.is_fd,
                               bitrate_switch=message.bitrate_switch)
        old = self._last.get(aid)
        if old is None:
            return message
        self.counts['replayed'] += 1
        return can.Message(arbitration_id=aid, data=bytes(old.data), is_extended_id=False,
                           dlc=old.dlc, is_fd=old.is_fd, bitrate_switch=old.bitrate_switch)

    def stats(self) -> dict:
        return {'mode': self.mode, 'active': self.active, 'on_ns': self.on_ns,
                'off_ns': self.off_ns, **self.counts}


def install_signal(injector: TxFaultInjector, signum: int = signal.SIGUSR2) -> None:
    """SIGUSR2 toggles the fault."""
    signal.signal(signum, lambda *_: injector.request_toggle())

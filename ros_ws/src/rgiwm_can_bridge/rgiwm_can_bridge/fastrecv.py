"""Receiving CAN frames from python-can's udp_multicast bus with less Python per frame.

No ROS import. python-can's ``UdpMulticastBus.recv`` runs several layers of Python for every
datagram: ``BusABC.recv`` (its clock, the software filters, a log call),
``_recv_internal``, the socket wrapper (``select`` before every datagram, even when several are
queued), ``unpack_message``. On the lab's bus the bridge also receives its own torque frames
(multicast loops back to every member socket) and drops them only after all of that.
:class:`FrameSource` reads the bus's own socket: a datagram already queued is taken without a
``select``, the msgpack blob is unpacked, a frame whose identifier is not accepted is dropped
before a ``can.Message`` is built, and an accepted one becomes exactly the ``can.Message``
python-can would give (``check=True``, the kernel's SO_TIMESTAMPNS receive time as
``timestamp``). CAN FD frames (the encoder frames, docs/can.md) are returned exactly when the bus
was opened FD (``bus.protocol`` CAN_FD: ``params.bus_kwargs`` opens every bus so) and dropped
otherwise, as python-can's own receive does. Errors are python-can's:
``can.CanOperationError`` for a socket failure, a datagram that does not unpack or a message
that fails its checks.

Any other interface (socketcan, virtual, ...), or a udp_multicast bus whose internals are not
the ones this module knows (another python-can version), is read through ``bus.recv``
unchanged; ``fast`` says which.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
from collections.abc import Callable, Iterable

import can

__all__ = ['FrameSource']

_SO_TIMESTAMPNS = 35          # python-can's constant (Linux)
_TIMESPEC = struct.Struct('@ll')
_STANDARD_MASK = 0x7FF


class FrameSource:
    """``recv(timeout_s)`` of ``bus`` (a ``can.Message`` or None after the timeout).

    ``accept_ids``: only these 11-bit identifiers are returned (the same as python-can
    filters ``{'can_id': i, 'can_mask': 0x7FF}``); None returns every frame.
    ``ignore_ids`` (fast path only): data frames with exactly these identifiers (a sender's
    own frames, looped back) are dropped before a ``can.Message`` is built and reported to
    ``on_ignored()`` instead (the fake car counts them as its receiver would: ``ignored``).
    """

    def __init__(self, bus: can.BusABC, accept_ids: Iterable[int] | None = None,
                 ignore_ids: Iterable[int] = (),
                 on_ignored: Callable[[], None] | None = None) -> None:
        self.bus = bus
        self.accept = frozenset(accept_ids) if accept_ids is not None else None
        self.ignore = frozenset(ignore_ids)
        self._on_ignored = on_ignored
        self.dropped = 0     #: frames of other identifiers dropped before becoming a Message
        mc = getattr(bus, '_multicast', None)
        sock = getattr(mc, '_socket', None)
        self.fast = (type(bus).__name__ == 'UdpMulticastBus' and isinstance(sock, socket.socket)
                     and getattr(mc, 'timestamp_nanosecond', False) is True
                     and isinstance(getattr(mc, 'max_buffer', None), int))
        try:
            import msgpack   # noqa: PLC0415 - python-can's own dependency of udp_multicast
        except ImportError:
            self.fast = False
        if not self.fast:
            return
        self._unpackb = msgpack.unpackb
        # A socket object of its own on a duplicate of the bus's descriptor: python-can's
        # send sets a timeout on its socket object, and a socket object with a timeout waits
        # (poll) before every receive even with MSG_DONTWAIT; this one has none, so a receive
        # returns at once when nothing is queued (``select`` then waits).
        self._sock = socket.socket(sock.family, sock.type, sock.proto,
                                   fileno=os.dup(sock.fileno()))
        self._max = mc.max_buffer
        self._anc = socket.CMSG_SPACE(_TIMESPEC.size)
        self._fd_ok = getattr(bus, 'protocol', can.CanProtocol.CAN_FD) is can.CanProtocol.CAN_FD

    def close(self) -> None:
        """Close the duplicate descriptor (the bus itself is closed by its owner)."""
        if self.fast:
            self._sock.close()

    def recv(self, timeout_s: float) -> can.Message | None:
        if not self.fast:
            return self.bus.recv(timeout=timeout_s)
        sock = self._sock
        deadline = None
        while True:
            try:
                data, anc, _flags, _addr = sock.recvmsg(self._max, self._anc, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                now = time.monotonic()
                if deadline is None:
                    deadline = now + timeout_s
                left = deadline - now
                if left <= 0:
                    return None
                try:
                    ready, _, _ = select.select([sock], [], [], left)
                except (OSError, ValueError) as err:
                    raise can.CanOperationError(f'Failed to wait for IP/UDP socket: {err}') \
                        from err
                if not ready:
                    return None
                continue
            except OSError as err:
                raise can.CanOperationError(f'Failed to receive: {err}') from err
            msg = self._message(data, anc)
            if msg is not None:
                return msg
            # A dropped frame (another identifier, or an ignored one): the timeout holds all
            # the same, as in python-can's recv, so that a stream of other frames cannot keep
            # the caller here (the bridge's receive thread is its watchdog's clock).
            now = time.monotonic()
            if deadline is None:
                deadline = now + timeout_s
            elif now >= deadline:
                return None

    def queued(self, max_n: int = 256,
               on_error: Callable[[can.CanOperationError], None] | None = None
               ) -> list[can.Message]:
        """Every accepted frame of what is queued now, in order, without waiting: datagrams
        are read until the socket has none (at most ``max_n``, the rest stays for the next
        call), dropped and ignored frames are skipped and counted as in :meth:`recv`.

        The fake car's receive per period. ``recv(0.0)`` is not that: like python-can's
        ``recv`` it gives up after a dropped frame once its (zero) timeout has passed, so a
        caller reading ``while recv(0.0)`` stops at the second frame of its own in a row and
        leaves the rest queued; with two own encoder frames per period in a row, a backlog
        never shrank and the socket's buffer overflowed (UDP RcvbufErrors: ~10 % of the
        frames lost at the fake car in a real-time lab run, seen as alive-counter jumps).
        On any other interface: ``bus.recv(0.0)`` until it gives None (or ``max_n``).

        A datagram that is no frame raises ``can.CanOperationError`` as in :meth:`recv`, and
        the frames read before it in this call are lost with it; with ``on_error`` it is
        handed to ``on_error`` instead and the reading goes on (the fake car counts it)."""
        out: list[can.Message] = []
        if not self.fast:
            for _ in range(max_n):
                try:
                    msg = self.bus.recv(timeout=0.0)
                except can.CanOperationError as err:
                    if on_error is None:
                        raise
                    on_error(err)
                    continue
                if msg is None:
                    break
                out.append(msg)
            return out
        sock = self._sock
        for _ in range(max_n):
            try:
                data, anc, _flags, _addr = sock.recvmsg(self._max, self._anc, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as err:
                raise can.CanOperationError(f'Failed to receive: {err}') from err
            try:
                msg = self._message(data, anc)
            except can.CanOperationError as err:
                if on_error is None:
                    raise
                on_error(err)
                continue
            if msg is not None:
                out.append(msg)
        return out

    def _message(self, data: bytes, anc: list) -> can.Message | None:
        if len(anc) != 1 or anc[0][0] != socket.SOL_SOCKET or anc[0][1] != _SO_TIMESTAMPNS:
            raise can.CanOperationError('received control message type that was not requested')
        sec, nsec = _TIMESPEC.unpack(anc[0][2])
        if nsec >= 1_000_000_000:
            raise can.CanOperationError(f'Timestamp nanoseconds field was out of range: {nsec}')
        try:
            fields = self._unpackb(data, raw=False)
            aid = fields.get('arbitration_id')
        except Exception as err:   # python-can wraps every failure alike
            raise can.CanOperationError('could not unpack received message') from err
        if self.accept is not None and type(aid) is int \
                and (aid & _STANDARD_MASK) not in self.accept:
            self.dropped += 1
            return None
        if aid in self.ignore and fields.get('is_error_frame') is False:
            self.dropped += 1
            if self._on_ignored is not None:
                self._on_ignored()
            return None
        fields['timestamp'] = sec + nsec * 1.0e-9
        try:
            msg = can.Message(check=True, **fields)
        except Exception as err:
            raise can.CanOperationError('could not unpack received message') from err
        if msg.is_fd and not self._fd_ok:
            return None
        return msg

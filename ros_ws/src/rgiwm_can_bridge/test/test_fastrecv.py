"""rgiwm_can_bridge.fastrecv.FrameSource gives exactly the frames python-can's own recv gives on
udp_multicast (same messages, same filtering, same errors), and falls back to ``bus.recv`` on
any other interface. Needs the private loopback-only namespace of scripts/test.sh."""

import socket
import time

import can
import pytest

from rgiwm_can_bridge.fastrecv import FrameSource
from rgiwm_common.loopback import interface_names, require_loopback_only

GROUP = '239.74.163.9'        # apart from the other tests' bus
PORT = 43199
ACCEPT = (0x101, 0x102, 0x201)

only_loopback = interface_names() == ['lo']
pytestmark = pytest.mark.skipif(not only_loopback,
                                reason='needs a private network namespace with only loopback '
                                       '(run through scripts/test.sh)')


def bus(**kw):
    require_loopback_only()   # this test opens udp_multicast buses itself (not bus_kwargs)
    return can.Bus(interface='udp_multicast', channel=GROUP, port=PORT, **kw)


def fields(msg):
    return (msg.arbitration_id, bytes(msg.data), msg.dlc, msg.is_extended_id, msg.is_fd,
            msg.is_remote_frame, msg.is_error_frame, msg.bitrate_switch,
            msg.error_state_indicator, msg.channel)


def frames():
    out = []
    for i in range(60):
        aid = (0x101, 0x102, 0x201, 0x300, 0x7FF)[i % 5]
        out.append(can.Message(arbitration_id=aid, is_extended_id=False, is_fd=False,
                               data=bytes([(i * 7 + j) & 0xFF for j in range(i % 9)])))
    # an extended identifier whose low 11 bits match: python-can's filter passes it too
    out.append(can.Message(arbitration_id=0x1F0000 | 0x101, is_extended_id=True, data=b'\x01'))
    out.append(can.Message(arbitration_id=0x102, is_fd=True, data=bytes(range(12))))
    return out


def test_same_frames_as_python_can():
    filters = [{'can_id': i, 'can_mask': 0x7FF} for i in ACCEPT]
    tx, fast_bus, ref, every = bus(), bus(can_filters=filters), bus(can_filters=filters), bus()
    source = FrameSource(fast_bus, ACCEPT)
    unfiltered = FrameSource(every)
    try:
        assert source.fast and unfiltered.fast
        sent = frames()
        t0 = time.time()
        for msg in sent:
            tx.send(msg)
        got, want, got_all = [], [], []
        while (m := source.recv(0.2)) is not None:
            got.append(m)
        while (m := ref.recv(timeout=0.2)) is not None:
            want.append(m)
        while (m := unfiltered.recv(0.2)) is not None:
            got_all.append(m)
        assert [fields(m) for m in got] == [fields(m) for m in want]
        assert len(got) == sum(1 for m in sent if m.arbitration_id & 0x7FF in ACCEPT)
        assert source.dropped == len(sent) - len(got)
        assert [fields(m) for m in got_all] == [fields(m) for m in sent]
        for m in got + got_all:
            assert isinstance(m.timestamp, float) and abs(m.timestamp - t0) < 60
    finally:
        source.close()
        unfiltered.close()
        for b in (tx, fast_bus, ref, every):
            b.shutdown()


def test_timeout_gives_none():
    """Also after a send with a timeout on the same bus (python-can then puts a timeout on
    its socket object; the bridge sends that way)."""
    rx = bus()
    source = FrameSource(rx)
    try:
        assert source.recv(0.0) is None
        assert source.recv(0.02) is None
        rx.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b''), timeout=0.5)
        m = source.recv(1.0)           # its own frame, looped back by multicast
        assert m is not None and m.arbitration_id == 0x101
        t0 = time.monotonic()
        assert source.recv(0.0) is None
        assert source.recv(0.0) is None
        assert time.monotonic() - t0 < 0.4       # no wait for the socket's 0.5 s timeout
    finally:
        source.close()
        rx.shutdown()


def test_other_frames_queued_do_not_hold_recv_past_its_timeout():
    """200 frames of an identifier it does not accept are queued: recv(0) gives None after
    at most two of them (python-can's recv does the same), not after draining them all: a
    stream of foreign frames cannot keep the bridge's receive thread, its watchdog's clock,
    from ticking."""
    tx, rx = bus(), bus()
    source = FrameSource(rx, ACCEPT)
    try:
        for _ in range(200):
            tx.send(can.Message(arbitration_id=0x300, is_extended_id=False, data=b'\x00'))
        time.sleep(0.2)                # all delivered to rx's socket (loopback)
        assert source.recv(0.0) is None
        assert 1 <= source.dropped <= 2, source.dropped
        for _ in range(1000):          # the rest is dropped in later calls, as before
            if source.dropped == 200:
                break
            assert source.recv(0.05) is None
        assert source.dropped == 200
    finally:
        source.close()
        tx.shutdown()
        rx.shutdown()


def test_a_datagram_that_is_no_frame_is_an_error_like_python_can():
    rx, ref = bus(), bus()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    source = FrameSource(rx)
    try:
        tx.sendto(b'\xc1 not msgpack', (GROUP, PORT))
        with pytest.raises(can.CanOperationError):
            ref.recv(timeout=1.0)
        with pytest.raises(can.CanOperationError):
            source.recv(1.0)
        # and the next good frame is read as usual
        good = bus()
        try:
            good.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b'\x05'))
        finally:
            good.shutdown()
        m = source.recv(1.0)
        assert m is not None and m.arbitration_id == 0x101 and bytes(m.data) == b'\x05'
    finally:
        source.close()
        tx.close()
        rx.shutdown()
        ref.shutdown()


def test_other_interfaces_use_their_own_recv():
    a = can.Bus(interface='virtual', channel='fastrecv_test')
    b = can.Bus(interface='virtual', channel='fastrecv_test')
    try:
        source = FrameSource(b, ACCEPT)
        assert not source.fast
        a.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b'\x01'))
        m = source.recv(1.0)
        assert m is not None and m.arbitration_id == 0x101
    finally:
        a.shutdown()
        b.shutdown()


def test_ignored_ids_are_dropped_and_reported():
    """The fake car's own frames: dropped before a Message, each one reported; an error frame
    with such an identifier, and every other frame, still come through."""
    tx, rx = bus(), bus()
    ignored = []
    source = FrameSource(rx, ignore_ids=(0x300,), on_ignored=lambda: ignored.append(1))
    try:
        sent = [can.Message(arbitration_id=aid, is_extended_id=False, data=b'\x01\x02')
                for aid in (0x300, 0x101, 0x300, 0x300, 0x102)]
        sent.append(can.Message(arbitration_id=0x300, is_extended_id=False, is_error_frame=True,
                                data=b''))
        for msg in sent:
            tx.send(msg)
        got = []
        while (m := source.recv(0.2)) is not None:
            got.append(m)
        assert [(m.arbitration_id, m.is_error_frame) for m in got] == \
            [(0x101, False), (0x102, False), (0x300, True)]
        assert len(ignored) == 3 and source.dropped == 3
    finally:
        source.close()
        tx.shutdown()
        rx.shutdown()


def test_queued_gives_every_queued_frame_past_runs_of_ignored_ones():
    """The fake car's receive per period: two own frames in a row, then the commands, five
    times over. ``queued()`` returns all ten commands in one call, in order, and counts the
    ten own frames; ``while recv(0.0)`` (the old drain) stopped at the second own frame and
    left the commands queued. At most ``max_n`` datagrams per call: the rest stays queued."""
    tx, rx = bus(), bus()
    ignored = []
    source = FrameSource(rx, ignore_ids=(0x300, 0x301), on_ignored=lambda: ignored.append(1))
    try:
        for k in range(5):
            for aid in (0x300, 0x301, 0x101, 0x102):
                tx.send(can.Message(arbitration_id=aid, is_extended_id=False, data=bytes([k])))
        time.sleep(0.2)                # all delivered to rx's socket (loopback)
        got = source.queued()
        assert [(m.arbitration_id, m.data[0]) for m in got] == \
            [(aid, k) for k in range(5) for aid in (0x101, 0x102)]
        assert len(ignored) == 10 and source.dropped == 10
        assert source.queued() == []
        for k in range(3):
            tx.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes([k])))
        time.sleep(0.2)
        assert [m.data[0] for m in source.queued(max_n=2)] == [0, 1]
        assert [m.data[0] for m in source.queued(max_n=2)] == [2]
    finally:
        source.close()
        tx.shutdown()
        rx.shutdown()


def test_queued_hands_a_datagram_that_is_no_frame_to_on_error_and_reads_on():
    tx, rx = bus(), bus()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    source = FrameSource(rx)
    errors = []
    try:
        tx.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b'\x01'))
        raw.sendto(b'\xc1 not msgpack', (GROUP, PORT))
        tx.send(can.Message(arbitration_id=0x102, is_extended_id=False, data=b'\x02'))
        time.sleep(0.2)
        got = source.queued(on_error=errors.append)
        assert [m.arbitration_id for m in got] == [0x101, 0x102]
        assert len(errors) == 1 and isinstance(errors[0], can.CanOperationError)
        raw.sendto(b'\xc1 not msgpack', (GROUP, PORT))
        time.sleep(0.2)
        with pytest.raises(can.CanOperationError):   # without on_error: python-can's way
            source.queued()
    finally:
        source.close()
        raw.close()
        tx.shutdown()
        rx.shutdown()


def test_queued_on_other_interfaces_reads_until_none():
    a = can.Bus(interface='virtual', channel='fastrecv_queued')
    b = can.Bus(interface='virtual', channel='fastrecv_queued')
    try:
        source = FrameSource(b)
        for k in range(4):
            a.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes([k])))
        assert [m.data[0] for m in source.queued()] == [0, 1, 2, 3]
        assert source.queued() == []
    finally:
        a.shutdown()
        b.shutdown()


def test_fd_encoder_frames_reach_the_bridge_receive_set_only_on_an_fd_bus():
    """The bridge's receive set (both CAN FD encoder frames, the classic status frames) through
    a bus opened as rgiwm opens every bus (fd=True): every frame, as python-can gives it; on a
    bus opened classic (fd=False) python-can drops the FD frames and so does FrameSource."""
    from rgiwm_can_bridge.codec import (EncoderFrame, FrameCodec, FrameKind, InverterFault,
                                        InverterState, InverterStatusFrame)
    from rgiwm_can_bridge.params import BusParams, bus_kwargs
    codec = FrameCodec()
    wheels = ('rear_left', 'rear_right')
    rx_ids = [codec.arbitration_id(k, w) for k in (FrameKind.ENCODER, FrameKind.INVERTER_STATUS)
              for w in wheels]
    sent = []
    for k in range(10):
        for w in wheels:
            sent.append(codec.encode(EncoderFrame(w, k, 1000 + k, -1, 2000 + k, 3)))
        sent.append(codec.encode(InverterStatusFrame(wheels[k % 2], k, InverterState.RUNNING,
                                                     InverterFault.NONE, 1.0)))
    kw = dict(bus_kwargs(BusParams('udp_multicast', GROUP, 0)), port=PORT)
    tx, fd_bus, classic_bus, ref = bus(), can.Bus(**kw), bus(fd=False), can.Bus(**kw)
    fd_source, classic_source = FrameSource(fd_bus, rx_ids), FrameSource(classic_bus, rx_ids)
    try:
        assert fd_source.fast and classic_source.fast
        for msg in sent:
            tx.send(msg)
        got, got_classic, want = [], [], []
        while (m := fd_source.recv(0.2)) is not None:
            got.append(m)
        while (m := classic_source.recv(0.2)) is not None:
            got_classic.append(m)
        while (m := ref.recv(timeout=0.2)) is not None:
            want.append(m)
        assert [fields(m) for m in got] == [fields(m) for m in want] == \
            [fields(m) for m in sent]
        assert all(m.is_fd and m.bitrate_switch for m in got if m.arbitration_id in
                   codec.ids(FrameKind.ENCODER))
        assert [codec.decode(m) for m in got] == [codec.decode(m) for m in sent]
        assert [fields(m) for m in got_classic] == [fields(m) for m in sent if not m.is_fd]
    finally:
        fd_source.close()
        classic_source.close()
        for b in (tx, fd_bus, classic_bus, ref):
            b.shutdown()

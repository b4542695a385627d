"""The car's sample clock (sampleclock.py), the time-source parameters and the controller's stop
command: cores in-process, injected time (the lockstep fake car: rgiwm_lab's
test_lockstep_car.py)."""

from pathlib import Path

import pytest

from rgiwm_can_bridge.codec import FrameCodec
from rgiwm_can_bridge.params import ParameterError, load_bridge_params
from rgiwm_can_bridge.safety import CommandWatchdog, FaultReason, SafetyParams
from rgiwm_can_bridge.sampleclock import SampleClock, TimeSourceParams

MS = 1_000_000
WHEELS = ('rear_left', 'rear_right')


# -- the sample clock --------------------------------------------------------------------------
def _feed(clock, wheel, counters, rx):
    return [clock.sample(wheel, c, t) for c, t in zip(counters, rx)]


def test_stamps_advance_by_exactly_one_period_whatever_the_receive_jitter():
    clock = SampleClock(TimeSourceParams(stamp_epoch='wall'))
    t0 = 1_700_000_000 * 10**9
    jitter = [0, 900_000, -300_000, 2_400_000, 100, -800_000, 0, 1_000_000]
    rx = [t0 + k * MS + j for k, j in enumerate(jitter)]
    stamps = _feed(clock, 'rear_left', [k % 16 for k in range(len(rx))], rx)
    assert [s - stamps[0] for s in stamps] == [k * MS for k in range(len(rx))]
    assert stamps[0] == t0 and clock.counts['resyncs'] == 0


def test_a_repeated_counter_never_moves_the_clock_and_lost_samples_keep_the_grid():
    clock = SampleClock(TimeSourceParams(mode='lockstep', stamp_epoch='zero'))
    # counter 0 twice (a repeat: the FrameReceiver drops it before the clock, but the clock
    # alone must not move on it either), 1 twice, then 2 and 3 lost, 4 twice
    got = _feed(clock, 'rear_left', [0, 0, 1, 1, 4, 4], [0] * 6)
    assert got == [0, 0, MS, MS, 4 * MS, 4 * MS]
    assert clock.counts['skipped'] == 2 and clock.counts['samples'] == 3
    c2 = SampleClock(TimeSourceParams(mode='lockstep', stamp_epoch='zero'))
    assert _feed(c2, 'rear_right', [14, 15, 0, 1], [0] * 4) == [0, MS, 2 * MS, 3 * MS]


def test_lockstep_stamps_and_virtual_time_do_not_depend_on_the_receive_time():
    a = SampleClock(TimeSourceParams(mode='lockstep', stamp_epoch='wall'))
    b = SampleClock(TimeSourceParams(mode='lockstep', stamp_epoch='zero'))
    slow = [k * 250 * MS for k in range(5)]        # a machine 250x slower than real time
    fast = [k * 10_000 for k in range(5)]
    assert _feed(a, 'rear_left', range(5), slow) == _feed(b, 'rear_left', range(5), fast) \
        == [k * MS for k in range(5)]
    assert a.now_ns() == 4 * MS


def test_second_wheel_joins_the_first_wheels_clock():
    clock = SampleClock(TimeSourceParams(mode='lockstep', stamp_epoch='zero'))
    _feed(clock, 'rear_left', [3, 4, 5], [0] * 3)
    assert clock.sample('rear_right', 9, 0) == 2 * MS


def test_wall_epoch_re_anchors_after_a_drift_beyond_max_offset():
    clock = SampleClock(TimeSourceParams(stamp_epoch='wall', max_offset_s=0.005))
    t0 = 10**18
    assert clock.sample('rear_left', 0, t0) == t0
    assert clock.sample('rear_left', 1, t0 + MS + 4 * MS) == t0 + MS     # within 5 ms
    # 20 samples lost (counter says +4): the receive time is 20 ms later -> re-anchored on it
    assert clock.sample('rear_left', 5, t0 + 21 * MS) == t0 + 21 * MS
    assert clock.counts['resyncs'] == 1
    assert clock.sample('rear_left', 6, t0 + 22 * MS) == t0 + 22 * MS


def _bridge_file(tmp_path, **ts):
    body = ', '.join(f'{k}: {v}' for k, v in ts.items())
    path = tmp_path / 'b.yaml'
    path.write_text('can_bridge:\n  ros__parameters:\n'
                    '    bus: {interface: socketcan, channel: can0}\n'
                    f'    time_source: {{{body}}}\n')
    return path


def test_lockstep_is_refused_on_a_car_bus(tmp_path):
    with pytest.raises(ParameterError, match='time_source.mode: lockstep .* only for a lab bus'):
        load_bridge_params(_bridge_file(tmp_path, mode='lockstep'))
    with pytest.raises(ParameterError, match='time_source.max_offset_s: must be <= 8 sample'):
        load_bridge_params(_bridge_file(tmp_path, max_offset_s=0.02))
    with pytest.raises(ParameterError, match="time_source.mode: must be one of"):
        load_bridge_params(_bridge_file(tmp_path, mode='virtual'))
    with pytest.raises(ParameterError, match='time_source.lockstep_encoder_subscribers: only '
                       'with mode lockstep .* got 2 with mode realtime'):
        load_bridge_params(_bridge_file(tmp_path, lockstep_encoder_subscribers=2))
    with pytest.raises(ParameterError, match='time_source.lockstep_encoder_subscribers'):
        load_bridge_params(_bridge_file(tmp_path, lockstep_encoder_subscribers=11))


def test_the_lab_lockstep_bridge_waits_for_controller_and_recorder():
    """The launcher's lab lockstep file holds samples for 2 readers; real time never holds."""
    import yaml
    from rgiwm_launch.graph import bridge_params_text
    template = yaml.safe_load((Path(__file__).parents[1] / 'config' / 'can_bridge.yaml')
                              .read_text())
    lab = bridge_params_text(template, 'udp_multicast', '239.74.163.2', 'lockstep', True, 0.001,
                             0.0)['can_bridge']['ros__parameters']['time_source']
    assert lab['lockstep_encoder_subscribers'] == 2
    for mode, is_lab in (('realtime', True), ('realtime', False)):
        ts = bridge_params_text(template, 'udp_multicast', '239.74.163.2', mode, is_lab, 0.001,
                                1.0)['can_bridge']['ros__parameters']['time_source']
        assert ts.get('lockstep_encoder_subscribers', 0) == 0, (mode, is_lab)


def test_the_controllers_stop_command_is_counted_apart_and_holds_zero():
    dog = CommandWatchdog(SafetyParams(recovery_good_commands_n=1), 0)
    dog.on_sample_published(5 * MS, 0)
    assert dog.on_command(2.0, 5 * MS, MS).enable
    d = dog.on_command(0.0, 5 * MS + 1, MS)            # rgiwm_control's last command
    assert not d.enable and dog.fault is FaultReason.STOPPED
    assert dog.counts['STOPPED'] == 1 and dog.counts['UNANSWERED'] == 0
    # ... but a non-zero torque 1 ns after a sample is a plain unanswered command
    d = dog.on_command(3.0, 5 * MS + 1, MS)
    assert not d.enable and dog.counts['UNANSWERED'] == 1


# -- the codec's fast paths (CRC table, DBC-driven bit layout) against the references ----------
def test_crc_table_equals_crccheck_and_the_check_value():
    import random

    from rgiwm_can_bridge.codec import checksum, checksum_reference
    rng = random.Random(11)
    for aid in (0x000, 0x100, 0x110, 0x112, 0x121, 0x7FF):
        for n in range(12):                 # up to the FD encoder frame's 11 bytes
            for _ in range(100):
                payload = bytes(rng.randrange(256) for _ in range(n))
                assert checksum(aid, payload) == checksum_reference(aid, payload)
    from crccheck.crc import Crc8SaeJ1850
    assert Crc8SaeJ1850.calc(b'123456789') == 0x4B


def test_fast_layout_gives_cantools_bytes_and_values_for_every_frame():
    import random
    codec = FrameCodec()
    rng = random.Random(7)
    # the CAN FD encoder frames (12 bytes, 88 bits of signals) as well as the classic ones
    assert sorted((m.name, m.is_fd, m.length) for m in codec._by_key.values()
                  if m.is_fd) == [('ENC_RL', True, 12), ('ENC_RR', True, 12)]
    for msg in codec._by_key.values():
        fast = codec._fast[msg.frame_id]
        for _ in range(500):
            values = {}
            for sig in msg.signals:
                if sig.scale == 1:
                    values[sig.name] = rng.randint(int(sig.minimum), int(sig.maximum))
                else:
                    values[sig.name] = round(rng.uniform(sig.minimum, sig.maximum), 2)
            ref = bytes(msg.encode(values, scaling=True, padding=False, strict=True))
            assert bytes(fast.encode(values)) == ref, (msg.name, values)
            assert fast.decode(ref) == msg.decode(ref, decode_choices=False, scaling=True)
        sig = msg.signals[-1]
        bad = {s.name: (s.minimum if s.minimum is not None else 0) for s in msg.signals}
        bad[sig.name] = sig.maximum + 1
        import cantools
        with pytest.raises(cantools.database.EncodeError):
            fast.encode(bad)

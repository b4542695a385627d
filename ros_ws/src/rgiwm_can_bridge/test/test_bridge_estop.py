"""Emergency stop in the safety core (rgiwm_can_bridge.safety.EmergencyStop with the wheels'
CommandWatchdogs), in-process, time injected (integer ns of the bridge's monotonic clock), and
its persistence (rgiwm_can_bridge.estopstate.StopStateFile, a real file in a test directory)."""

import json
import os

from rgiwm_can_bridge.estopstate import FORMAT, StopStateFile
from rgiwm_can_bridge.safety import CommandWatchdog, EmergencyStop, FaultReason, SafetyParams

MS = 1_000_000
P = SafetyParams(command_timeout_s=0.02, command_max_age_s=0.01, max_abs_torque_nm=100.0,
                 recovery_good_commands_n=5, encoder_timeout_s=0.005, answer_window_n=16)
WALL0 = 1_765_000_000 * 10**9


class Car:
    """Two wheels' closed loops at 1 kHz: sample k published at t = k ms, answered at once."""

    def __init__(self, store=None, persisted_engaged=False, no_stop_pending=True):
        self.t = 0
        self.wds = [CommandWatchdog(P, 0), CommandWatchdog(P, 0)]
        self.estop = EmergencyStop(self.wds, 0, persisted_engaged, store)
        if no_stop_pending:                  # the launcher's latched data=false at start
            self.estop.on_message(False, 0)

    def step(self, torque_nm=3.0):
        out = []
        for wd in self.wds:
            stamp = WALL0 + self.t
            wd.on_sample_published(stamp, self.t)
            out.append(wd.on_command(torque_nm, stamp, self.t + MS // 4))
        self.t += MS
        return out

    def run(self, n, torque_nm=3.0):
        return [d for _ in range(n) for d in self.step(torque_nm)]


def enabled(decisions):
    return [d for d in decisions if d.enable or d.torque_nm != 0.0]


def healthy_car():
    car = Car()
    car.run(P.recovery_good_commands_n)
    assert all(wd.healthy for wd in car.wds)
    return car


def test_stop_gives_zero_for_both_wheels_at_once_and_holds_through_valid_commands():
    car = healthy_car()
    assert len(enabled(car.step())) == 2
    now = car.t
    out = car.estop.on_message(True, now)
    # one zero decision per wheel, returned by the call itself: sent before any next command
    assert [(d.torque_nm, d.enable, d.fault) for d in out] == \
        [(0.0, False, FaultReason.EMERGENCY_STOP)] * 2
    assert car.estop.engaged and car.estop.counts['engaged'] == 1
    held = car.run(2000)                     # a perfect stream of answers: all held at zero
    assert not enabled(held) and len(held) == 4000
    assert all(wd.fault is FaultReason.EMERGENCY_STOP for wd in car.wds)
    assert all(wd.counts['EMERGENCY_STOP'] == 1 for wd in car.wds)


def test_false_does_not_release_only_the_reset_does():
    car = healthy_car()
    car.estop.on_message(True, car.t)
    for _ in range(3):
        assert car.estop.on_message(False, car.t) == []
    assert car.estop.engaged and car.estop.counts['release_messages'] == 1 + 3
    assert not enabled(car.run(100))
    ok, msg = car.estop.reset(car.t)
    assert ok and 'reset' in msg and not car.estop.engaged
    assert car.estop.counts['resets'] == 1


def test_after_reset_a_fresh_stream_is_needed_and_nothing_before_the_reset_counts():
    car = healthy_car()
    car.estop.on_message(True, car.t)
    car.run(P.recovery_good_commands_n * 3)         # valid commands during the stop
    car.estop.reset(car.t)
    first = [car.step() for _ in range(P.recovery_good_commands_n)]
    # zero for the first N-1 commands after the reset, then the torque
    assert all(not enabled(step) for step in first[:-1])
    assert len(enabled(first[-1])) == 2
    assert all(wd.healthy and wd.counts['recoveries'] == 2 for wd in car.wds)


def test_a_gap_in_the_stream_after_the_reset_restarts_the_count():
    car = healthy_car()
    car.estop.on_message(True, car.t)
    car.estop.reset(car.t)
    car.run(P.recovery_good_commands_n - 1)
    car.t += 30 * MS                                 # no sample, no command: > both timeouts
    for wd in car.wds:
        wd.check(car.t)
    again = [car.step() for _ in range(P.recovery_good_commands_n)]
    assert all(not enabled(step) for step in again[:-1]) and len(enabled(again[-1])) == 2


def test_a_stop_during_the_recovery_needs_another_reset():
    car = healthy_car()
    car.estop.on_message(True, car.t)
    car.estop.reset(car.t)
    car.run(P.recovery_good_commands_n - 2)
    car.estop.on_message(True, car.t)
    assert car.estop.counts['engaged'] == 2
    assert not enabled(car.run(500))
    car.estop.reset(car.t)
    assert len(enabled(car.run(P.recovery_good_commands_n))) == 2


def test_a_repeated_stop_message_re_asserts_and_a_reset_when_not_engaged_changes_nothing():
    car = healthy_car()
    ok, msg = car.estop.reset(car.t)
    assert ok and 'not engaged' in msg and car.estop.counts['resets_not_engaged'] == 1
    assert len(enabled(car.step())) == 2             # still healthy
    car.estop.on_message(True, car.t)
    out = car.estop.on_message(True, car.t)          # again: zero decisions again, one engage
    assert len(out) == 2 and not enabled(out) and car.estop.counts['engaged'] == 1
    assert car.estop.counts['stop_messages'] == 2


def test_a_stop_at_start_up_holds_past_the_start_up_recovery():
    car = Car()                                      # faulted NO_COMMAND, never healthy
    car.estop.on_message(True, 0)
    assert not enabled(car.run(3 * P.recovery_good_commands_n))
    car.estop.reset(car.t)
    assert len(enabled(car.run(P.recovery_good_commands_n))) == 2


def test_other_faults_during_the_stop_are_still_counted_and_still_need_recovery():
    car = healthy_car()
    car.estop.on_message(True, car.t)
    wd = car.wds[0]
    wd.on_sample_published(WALL0 + car.t, car.t)
    wd.on_command(float('nan'), WALL0 + car.t, car.t)        # a NaN answer during the stop
    assert wd.counts['NON_FINITE'] == 1 and wd.fault is FaultReason.NON_FINITE
    car.estop.reset(car.t)
    assert not enabled(car.run(P.recovery_good_commands_n - 1))
    assert len(enabled(car.step())) == 2


# -- the start, and the persisted stop --------------------------------------------------------
def test_a_bridge_starts_held_until_it_sees_the_state():
    car = Car(no_stop_pending=False)
    assert car.estop.state == EmergencyStop.PENDING and not car.estop.known
    assert not enabled(car.run(5 * P.recovery_good_commands_n))    # valid answers: still zero
    car.estop.on_message(False, car.t)                              # "no stop pending"
    assert car.estop.state == EmergencyStop.RELEASED
    assert car.estop.counts['no_stop_pending'] == 1
    first = [car.step() for _ in range(P.recovery_good_commands_n)]
    assert all(not enabled(s) for s in first[:-1]) and len(enabled(first[-1])) == 2


def test_a_reset_also_ends_the_start_hold():
    car = Car(no_stop_pending=False)
    ok, msg = car.estop.reset(car.t)
    assert ok and 'no stop pending' in msg and car.estop.counts['resets_at_start'] == 1
    assert len(enabled(car.run(P.recovery_good_commands_n))) == 2


def test_false_after_a_stop_at_start_does_not_release_it():
    car = Car(no_stop_pending=False)
    car.estop.on_message(True, car.t)
    car.estop.on_message(False, car.t)
    assert car.estop.engaged and car.estop.counts['no_stop_pending'] == 0
    assert not enabled(car.run(100))


def test_a_persisted_stop_holds_from_the_start_and_false_never_releases_it(tmp_path):
    store = StopStateFile(tmp_path / 'state' / 'estop.json')
    assert store.engage(123, 'test') == ''
    persisted = store.read()
    assert persisted.engaged and persisted.since_wall_ns == 123
    car = Car(store, persisted.engaged)                  # data=false right after the start
    assert car.estop.engaged and car.estop.counts['engaged_at_start'] == 1
    assert all(wd.fault is FaultReason.EMERGENCY_STOP for wd in car.wds)
    for _ in range(3):
        car.estop.on_message(False, car.t)
    assert not enabled(car.run(5 * P.recovery_good_commands_n))
    ok, msg = car.estop.reset(car.t)                     # only the reset: the file goes too
    assert ok and 'reset' in msg and not store.path.exists()
    assert not store.read().engaged
    assert len(enabled(car.run(P.recovery_good_commands_n))) == 2


def test_a_stop_is_persisted_when_it_engages_and_read_by_the_next_start(tmp_path):
    store = StopStateFile(tmp_path / 'estop.json')
    car = Car(store)
    car.run(P.recovery_good_commands_n)
    car.estop.on_message(True, car.t, wall_ns=1_765_000_000_000_000_000, by='pid 1')
    doc = json.loads(store.path.read_text())
    assert doc['format'] == FORMAT and doc['engaged'] is True
    assert doc['since_wall_ns'] == 1_765_000_000_000_000_000
    again = Car(store, store.read().engaged)             # a restarted bridge
    assert again.estop.engaged and not enabled(again.run(100))


def test_a_reset_that_cannot_clear_the_file_fails_and_the_stop_holds(tmp_path):
    store = StopStateFile(tmp_path / 'state' / 'estop.json')
    car = Car(store)
    car.estop.on_message(True, car.t)
    assert store.path.is_file()
    store.path.unlink()
    store.path.mkdir()                                   # a directory: unlink fails
    ok, msg = car.estop.reset(car.t)
    assert not ok and 'NOT reset' in msg and car.estop.engaged
    assert car.estop.counts['reset_failures'] == 1 and not enabled(car.run(100))


def test_a_stop_that_cannot_be_persisted_still_holds(tmp_path):
    (tmp_path / 'file').write_text('')
    store = StopStateFile(tmp_path / 'file' / 'estop.json')     # parent is a file
    car = Car(store)
    car.run(P.recovery_good_commands_n)
    out = car.estop.on_message(True, car.t)
    assert len(out) == 2 and car.estop.engaged and car.estop.counts['persist_errors'] == 1
    assert 'cannot persist' in car.estop.store_error and not enabled(car.run(100))


def test_what_the_state_file_says(tmp_path):
    d = tmp_path / 'state'
    store = StopStateFile(d / 'estop.json')
    assert not store.read().engaged                      # no directory: nothing persisted
    d.mkdir(mode=0o700)
    assert not store.read().engaged                      # no file: nothing persisted
    # anything but a valid "engaged" record counts as engaged, never as released
    for text in ('', '{', 'null', '[]', '{"engaged": false}',
                 json.dumps({'format': FORMAT, 'engaged': False}),
                 json.dumps({'format': 'other 2', 'engaged': True})):
        store.path.write_text(text)
        got = store.read()
        assert got.engaged, (text, got)
    store.path.unlink()
    store.path.mkdir()                                   # not a regular file
    assert store.read().engaged
    store.path.rmdir()
    os.symlink(tmp_path / 'elsewhere.json', store.path)  # a symlink (dangling)
    assert store.read().engaged
    store.path.unlink()
    d.chmod(0o777)                                       # others could delete the file
    got = store.read()
    assert got.engaged and 'writable by others' in got.detail
    d.chmod(0o700)
    assert not store.read().engaged

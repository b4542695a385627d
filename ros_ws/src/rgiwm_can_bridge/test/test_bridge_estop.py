"""Emergency stop in the safety core (rgiwm_can_bridge.safety.EmergencyStop with the wheels'
CommandWatchdogs), in-process, time injected (integer ns of the bridge's monotonic clock)."""

from rgiwm_can_bridge.safety import CommandWatchdog, EmergencyStop, FaultReason, SafetyParams

MS = 1_000_000
P = SafetyParams(command_timeout_s=0.02, command_max_age_s=0.01, max_abs_torque_nm=100.0,
                 recovery_good_commands_n=5, encoder_timeout_s=0.005, answer_window_n=16)
WALL0 = 1_765_000_000 * 10**9


class Car:
    """Two wheels' closed loops at 1 kHz: sample k published at t = k ms, answered at once."""

    def __init__(self):
        self.t = 0
        self.wds = [CommandWatchdog(P, 0), CommandWatchdog(P, 0)]
        self.estop = EmergencyStop(self.wds)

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
    assert car.estop.engaged and car.estop.counts['release_messages'] == 3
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

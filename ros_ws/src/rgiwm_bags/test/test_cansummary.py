"""The CAN path's verdict (rgiwm_bags.cansummary.summarize) on diagnostics as data."""

from rgiwm_bags.cansummary import summarize


def _diags(mode='realtime', p99='2.0', late='0', trips='0', misses='0', steps='10000',
           samples='10001', stale='0', resumed: str | None = None):
    wheel = {'encoder_samples': samples, 'encoder_stale': stale, 'torque_frames': '9990',
             'zero_frames': '10', 'command_LATE': late,
             'command_NO_ENCODER': trips, 'command_TIMEOUT': '0', 'command_STOPPED': '1',
             **({} if resumed is None else {'command_NO_ENCODER_resumed': resumed}),
             'loop_age_run_p50_ms': '1.0', 'loop_age_run_p99_ms': p99,
             'loop_age_run_max_ms': '9.0', 'loop_age_run_n': '10000'}
    bridge = {'can_bridge: bus': {'rx': '42000', 'accepted': '42000',
                                  'time_source': f'{mode}, epoch zero'},
              'can_bridge: rear_left': dict(wheel), 'can_bridge: rear_right': dict(wheel)}
    loop = {'mode': mode, 'steps': steps, 'tx_frames': '42000', 'timing_misses': misses,
            'timing_resyncs': '0'}
    car = {'fake_car: loop': loop,
           'fake_car: rear_left inverter': {'_message': 'RUNNING NONE', 'commands': '10000'}}
    return {'/can_bridge/diagnostics': bridge, '/fake_car/diagnostics': car}


def test_a_healthy_realtime_run_held_its_rate():
    lines, ok = summarize('proposed', _diags())
    assert ok and lines[-1].startswith('  verdict: the loop held its rate')
    assert any('stopped 1' in ln for ln in lines)


def test_realtime_that_did_not_hold_says_so_plainly_and_why():
    for kw, why in ((dict(p99='5.5'), 'loop age p99 5.50 ms > 5 ms'),
                    (dict(late='3'), '3 LATE'),
                    (dict(trips='1'), '1 watchdog trips'),
                    (dict(misses='101'), '101 deadlines missed (1.0 % > 1 %)')):
        lines, ok = summarize('proposed', _diags(**kw))
        assert not ok, kw
        assert lines[-1].startswith('  verdict: THE LOOP DID NOT HOLD ITS RATE: ') and \
            why in lines[-1], (kw, lines[-1])
    lines, ok = summarize('proposed', _diags(misses='100'))
    assert ok                                  # 1 % of the deadlines is the limit


def test_lockstep_fails_on_any_trip_and_ignores_wall_clock_figures():
    lines, ok = summarize('proposed', _diags(mode='lockstep', p99='300.0', misses='0'))
    assert ok and lines[-1] == '  verdict: lockstep, no safety check tripped'
    lines, ok = summarize('proposed', _diags(mode='lockstep', late='1'))
    assert not ok and 'FAILED: safety checks tripped in a lockstep run' in lines[-1]


def test_no_bridge_diagnostics_is_not_a_pass():
    lines, ok = summarize('proposed', {})
    assert not ok and 'no /can_bridge/diagnostics' in lines[0]


def test_realtime_samples_that_never_reached_the_controllers_are_a_failure():
    lines, ok = summarize('proposed', _diags(samples='8386', stale='1615'))
    assert not ok and 'rear_left: 1614 of 10000 samples never reached the controllers ' \
        '(1615 stale at the bridge)' in lines[-1], lines[-1]
    lines, ok = summarize('proposed', _diags(samples='9998'))   # the start-up margin
    assert ok, lines[-1]


def test_published_samples_missing_from_the_bag_fail_any_run():
    full = {'/rear_left/encoders': 10001, '/rear_right/encoders': 10001}
    for mode in ('realtime', 'lockstep'):
        lines, ok = summarize('proposed', _diags(mode=mode), full)
        assert ok and '    encoder samples: 10001 published, 0 stale, 10001 in ' \
            'the bag' in lines, lines
        lines, ok = summarize('proposed', _diags(mode=mode),
                              dict(full, **{'/rear_right/encoders': 9000}))
        assert not ok and 'rear_right: 1001 published encoder samples are not in the bag' \
            in lines[-1], lines[-1]


def test_the_trip_at_the_end_of_the_sample_stream_is_not_the_loops():
    # The fake car stops first in an ordered stop: one NO_ENCODER trip no sample followed.
    lines, ok = summarize('proposed', _diags(trips='1', resumed='0'))
    assert ok and lines[-1].startswith('  verdict: the loop held its rate'), lines[-1]
    assert any('NO_ENCODER 1, 1 of them at the end of the sample stream' in ln for ln in lines)
    # a gap within the stream (resumed) is the loop's, and so is every trip but the last
    lines, ok = summarize('proposed', _diags(trips='2', resumed='1'))
    assert not ok and 'rear_left: 1 watchdog trips' in lines[-1], lines[-1]
    assert ', ;' not in lines[-1] and 'trips, ' not in lines[-1].split('rear_right')[0]
    # a bag without the counter (an older bridge) counts every trip
    lines, ok = summarize('proposed', _diags(trips='1'))
    assert not ok and 'rear_left: 1 watchdog trips' in lines[-1]
    # lockstep: the safety clock is virtual, any trip is a failure
    lines, ok = summarize('proposed', _diags(mode='lockstep', trips='1', resumed='0'))
    assert not ok and 'rear_left: 1 watchdog trips' in lines[-1]


def test_torque_frames_corrupt_or_lost_at_the_inverter_fail_the_run():
    """The car side's count: a torque frame lost between the bridge and the inverter shows
    there as an alive-counter jump (the fake car's drain once lost 2-10 % of them while the
    bridge's own counts looked clean). Any such frame fails the run, in either mode."""
    for mode in ('realtime', 'lockstep'):
        d = _diags(mode=mode)
        d['/fake_car/diagnostics']['fake_car: rear_left inverter']['corrupt'] = '537'
        lines, ok = summarize('proposed', d)
        assert not ok, mode
        assert 'rear_left inverter: 537 corrupt or lost torque frames' in lines[-1], lines[-1]
        assert '(0 faults, 537 corrupt frames)' in '\n'.join(lines)


def test_a_can_run_that_failed_gives_the_verdict_a_reason_per_problem():
    from rgiwm_bags.verdict import can_reasons
    assert can_reasons('proposed', _diags(), None) == []
    assert can_reasons('proposed', {}, None) == []        # no CAN path (the simulator's bag)
    assert can_reasons('proposed', _diags(p99='12.0', misses='200'), None) == [
        'proposed: the loop did not hold its rate: 200 deadlines missed (2.0 % > 1 %)',
        'proposed: the loop did not hold its rate: loop age p99 12.00 ms > 5 ms']
    assert can_reasons('conventional', _diags(mode='lockstep', late='1'), None) == [
        'conventional: the CAN path failed its checks: rear_left: 1 LATE',
        'conventional: the CAN path failed its checks: rear_right: 1 LATE']

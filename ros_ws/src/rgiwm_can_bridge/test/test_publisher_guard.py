"""Who may command a wheel (safety.PublisherGuard, CommandWatchdog.on_command(refused=...)):
the publisher the wheel armed with, alone. ROS-free: the matched counts, the graph's endpoints
and the time are arguments (docs/can.md, "Rules in force")."""

import pytest

from rgiwm_can_bridge.safety import (CommandWatchdog, Endpoint, FaultReason, PublisherGuard,
                                     SafetyParams, gid_text)

MS = 1_000_000
TOPIC = '/rear_left/motor_torque_command'
CTL = Endpoint(bytes(range(16)), '/rear_left/rgiwm_controller')
ROGUE = Endpoint(bytes(range(100, 116)), '/rogue')
#: a rogue started under the controller's node name: only its GID differs
TWIN = Endpoint(bytes(range(200, 216)), CTL.node)
NEW_CTL = Endpoint(bytes(range(50, 66)), CTL.node)          # the controller, restarted


class Graph:
    """What the bridge's graph lists on the topic; counts the lookups."""

    def __init__(self, *pubs):
        self.pubs = list(pubs)
        self.lookups = 0

    def __call__(self):
        self.lookups += 1
        return list(self.pubs)


def armed_guard():
    guard, graph = PublisherGuard('rear_left', TOPIC), Graph(CTL)
    assert guard.check(1, 1, 0, graph) is None
    guard.events.clear()
    return guard, graph


def events(guard):
    out = list(guard.events)
    guard.events.clear()
    return out


def test_gid_text_is_dotted_hex():
    assert gid_text(bytes([1, 15, 127, 255])) == '01.0f.7f.ff'
    assert str(CTL) == f'{CTL.node} (gid {gid_text(CTL.gid)})'
    assert str(Endpoint(b'\x01')) == '? (gid 01)'


def test_no_publisher_yet_is_no_command_then_the_single_one_arms():
    guard, graph = PublisherGuard('rear_left', TOPIC), Graph()
    assert guard.check(0, 0, 0, graph) is FaultReason.NO_COMMAND
    graph.pubs = [CTL]
    assert guard.check(1, 1, 1 * MS, graph) is None
    assert guard.armed == CTL and guard.counts['armings'] == 1
    assert events(guard) == [('info', f'rear_left: armed with {CTL} on {TOPIC}: only it may '
                                      'command this wheel')]


def test_the_fast_path_looks_nothing_up():
    guard, graph = armed_guard()
    n = graph.lookups
    for k in range(1000):
        assert guard.check(1, 1, k * MS, graph) is None
    assert graph.lookups == n


def test_a_second_publisher_holds_zero_while_it_is_there_and_is_named():
    guard, graph = armed_guard()
    graph.pubs = [CTL, ROGUE]
    assert guard.check(2, 2, 5 * MS, graph) is FaultReason.FOREIGN_PUBLISHER
    assert guard.foreign == (ROGUE,) and guard.counts['foreign_seen'] == 1
    [(level, text)] = events(guard)
    assert level == 'error' and text.startswith(
        f'rear_left: FOREIGN PUBLISHER on {TOPIC}: {ROGUE} (2 matched; armed: {CTL})')
    n = graph.lookups
    assert all(guard.check(2, 2, (6 + k) * MS, graph) is FaultReason.FOREIGN_PUBLISHER
               for k in range(100))
    assert graph.lookups == n                     # named: nothing more to look up
    graph.pubs = [CTL]                            # it leaves: the armed one alone again
    assert guard.check(1, 2, 200 * MS, graph) is None
    assert guard.foreign == () and guard.armed == CTL
    assert events(guard)[0][1].startswith('rear_left: foreign publisher gone')
    assert guard.counts['foreign_seen'] == 1 and guard.foreign_seen_ever


@pytest.mark.parametrize('rogue', [ROGUE, TWIN], ids=['own_name', 'controller_name'])
def test_a_rogue_under_any_name_is_foreign(rogue):
    guard, graph = armed_guard()
    graph.pubs = [rogue, CTL]
    assert guard.check(2, 2, 0, graph) is FaultReason.FOREIGN_PUBLISHER
    assert guard.foreign == (rogue,) and guard.armed == CTL


def test_a_publisher_listed_next_to_the_armed_one_is_foreign_even_if_not_matched():
    """When the graph is looked at (the match status changed), a second publisher it lists is
    foreign even if it is not matched (incompatible QoS, or not yet): no waiting to find out.
    One that is listed but never matches changes no count and is not looked for: it can
    deliver nothing."""
    guard, graph = armed_guard()
    graph.pubs = [CTL, ROGUE]
    assert guard.check(1, 1, 0, graph) is None                   # no change: not looked at
    assert guard.check(1, 2, 1 * MS, graph) is FaultReason.FOREIGN_PUBLISHER
    assert guard.check(1, 2, 2 * MS, graph) is FaultReason.FOREIGN_PUBLISHER   # persistent


def test_a_publisher_that_matched_and_left_between_two_checks_is_caught_once():
    guard, graph = armed_guard()
    # total 1 -> 2, current 1: someone matched and left; it may have sent the command
    assert guard.check(1, 2, 0, graph) is FaultReason.FOREIGN_PUBLISHER
    assert guard.counts['foreign_seen'] == 1
    assert 'matched and left before it could be identified' in events(guard)[0][1]
    assert guard.check(1, 2, 1 * MS, graph) is None           # latched once, then recovery


def test_an_unlisted_then_unnamed_foreigner_is_named_when_the_graph_knows_it():
    guard, graph = armed_guard()
    assert guard.check(2, 2, 0, graph) is FaultReason.FOREIGN_PUBLISHER   # not listed yet
    assert 'a publisher not listed yet' in events(guard)[0][1]
    anon = Endpoint(ROGUE.gid, '')
    graph.pubs = [CTL, anon]
    n = graph.lookups
    assert guard.check(2, 2, 5 * MS, graph) is FaultReason.FOREIGN_PUBLISHER
    assert graph.lookups == n                     # not before retry_ns (10 ms)
    assert guard.check(2, 2, 10 * MS, graph) is FaultReason.FOREIGN_PUBLISHER
    assert f'? (gid {gid_text(ROGUE.gid)})' in events(guard)[0][1]
    graph.pubs = [CTL, ROGUE]
    assert guard.check(2, 2, 20 * MS, graph) is FaultReason.FOREIGN_PUBLISHER
    assert f'{ROGUE} (2 matched' in events(guard)[0][1]
    assert guard.foreign == (ROGUE,) and guard.counts['foreign_seen'] == 1   # one appearance
    n = graph.lookups
    guard.check(2, 2, 100 * MS, graph)
    assert graph.lookups == n


def test_a_controller_restart_re_arms_once_through_the_recovery():
    guard, graph = armed_guard()
    graph.pubs = []
    assert guard.check(0, 1, 0, graph) is FaultReason.PUBLISHER_GONE
    assert guard.gone and guard.counts['gone'] == 1
    assert events(guard)[0][0] == 'warning'
    assert guard.check(0, 1, 5 * MS, graph) is FaultReason.PUBLISHER_GONE
    graph.pubs = [Endpoint(NEW_CTL.gid, '')]        # listed, its node not known yet
    assert guard.check(1, 2, 10 * MS, graph) is FaultReason.PUBLISHER_CHANGED
    assert guard.check(1, 2, 15 * MS, graph) is FaultReason.PUBLISHER_CHANGED
    graph.pubs = [NEW_CTL]
    # the node of the armed one: re-armed, PUBLISHER_CHANGED latched once (the watchdog's
    # recovery then needs a fresh stream), then its commands pass the guard
    assert guard.check(1, 2, 20 * MS, graph) is FaultReason.PUBLISHER_CHANGED
    assert guard.check(1, 2, 21 * MS, graph) is None
    assert guard.armed == NEW_CTL and not guard.gone
    assert guard.counts['rearmings'] == 1 and guard.counts['armings'] == 1
    assert not guard.foreign_seen_ever
    assert any(lv == 'warning' and 're-armed with' in t for lv, t in events(guard))


def test_another_node_after_the_armed_one_left_is_foreign():
    guard, graph = armed_guard()
    graph.pubs = []
    guard.check(0, 1, 0, graph)
    graph.pubs = [ROGUE]
    assert guard.check(1, 2, 1 * MS, graph) is FaultReason.FOREIGN_PUBLISHER
    assert guard.armed == CTL and guard.gone and guard.foreign == (ROGUE,)
    assert 'not of /rear_left/rgiwm_controller' in events(guard)[-1][1]


def test_replaced_between_two_checks_follows_the_restart_rules():
    guard, graph = armed_guard()
    graph.pubs = [NEW_CTL]                          # 1 -> 0 -> 1 never seen at 0
    assert guard.check(1, 2, 0, graph) is FaultReason.PUBLISHER_CHANGED
    assert guard.check(1, 2, 1 * MS, graph) is None and guard.armed == NEW_CTL
    guard2, graph2 = armed_guard()
    graph2.pubs = [ROGUE]
    assert guard2.check(1, 2, 0, graph2) is FaultReason.FOREIGN_PUBLISHER


def test_a_foreign_twin_never_takes_over_when_the_controller_leaves():
    guard, graph = armed_guard()
    graph.pubs = [CTL, TWIN]
    assert guard.check(2, 2, 0, graph) is FaultReason.FOREIGN_PUBLISHER
    graph.pubs = [TWIN]                             # the real one goes, the twin stays
    assert guard.check(1, 2, 1 * MS, graph) is FaultReason.FOREIGN_PUBLISHER
    assert guard.counts['rearmings'] == 0 and guard.armed == CTL


def test_two_publishers_before_arming_arm_neither():
    guard, graph = PublisherGuard('rear_left', TOPIC), Graph(CTL, ROGUE)
    assert guard.check(2, 2, 0, graph) is FaultReason.FOREIGN_PUBLISHER
    assert guard.armed is None and set(guard.foreign) == {CTL, ROGUE}
    assert 'none armed yet' in events(guard)[0][1]
    graph.pubs = [CTL]                              # one leaves: still neither is trusted
    assert guard.check(1, 2, 1 * MS, graph) is FaultReason.FOREIGN_PUBLISHER
    assert guard.armed is None


def test_arming_does_not_wait_for_the_node_name():
    guard, graph = PublisherGuard('rear_left', TOPIC), Graph(Endpoint(CTL.gid, ''))
    assert guard.check(1, 1, 0, graph) is None      # armed on its GID
    assert guard.armed == Endpoint(CTL.gid, '')
    assert '(its node: when the graph knows it)' in events(guard)[0][1]
    graph.pubs = [CTL]
    assert guard.check(1, 1, 10 * MS, graph) is None
    assert guard.armed == CTL
    assert events(guard) == [('info', f'rear_left: the armed publisher is {CTL}')]


def test_a_lookup_that_fails_is_asked_again():
    guard, graph = armed_guard()

    def broken():
        raise RuntimeError('graph not available')

    with pytest.raises(RuntimeError):
        guard.check(2, 2, 0, broken)
    graph.pubs = [CTL, ROGUE]
    assert guard.check(2, 2, 0, graph) is FaultReason.FOREIGN_PUBLISHER


def test_without_a_total_count_the_current_count_still_decides():
    guard, graph = PublisherGuard('rear_left', TOPIC), Graph(CTL)
    assert guard.check(1, None, 0, graph) is None
    graph.pubs = [CTL, ROGUE]
    assert guard.check(2, None, 1 * MS, graph) is FaultReason.FOREIGN_PUBLISHER
    graph.pubs = [CTL]
    assert guard.check(1, None, 2 * MS, graph) is None


# -- the watchdog's side: a refused command never passes, never counts for a recovery --------
P = SafetyParams(command_timeout_s=0.02, command_max_age_s=0.01, recovery_good_commands_n=3,
                 encoder_timeout_s=0.005, answer_window_n=16)


def test_a_refused_command_is_zero_latched_and_answers_nothing():
    wd = CommandWatchdog(P, 0)
    t = 0
    for _ in range(P.recovery_good_commands_n):        # healthy
        wd.on_sample_published(t, t)
        d = wd.on_command(5.0, t, t)
        t += MS
    assert d.enable
    wd.on_sample_published(t, t)
    d = wd.on_command(5.0, t, t, refused=FaultReason.FOREIGN_PUBLISHER)
    assert not d.enable and d.torque_nm == 0.0 and d.fault is FaultReason.FOREIGN_PUBLISHER
    assert wd.fault is FaultReason.FOREIGN_PUBLISHER
    assert wd.counts['FOREIGN_PUBLISHER'] == 1
    # the sample it answered is still unanswered: the armed controller's answer is no duplicate
    d = wd.on_command(5.0, t, t)
    assert wd.counts['DUPLICATE'] == 0 and not d.enable        # recovering: 1 of 3
    t += MS
    # a refused command in the middle of a recovery streak starts it again
    wd.on_sample_published(t, t)
    wd.on_command(5.0, t, t, refused=FaultReason.PUBLISHER_CHANGED)
    out = []
    for _ in range(P.recovery_good_commands_n):
        t += MS
        wd.on_sample_published(t, t)
        out.append(wd.on_command(5.0, t, t))
    assert [d.enable for d in out] == [False] * (P.recovery_good_commands_n - 1) + [True]


def test_with_a_recovery_of_one_a_refused_command_still_never_passes():
    """Lockstep's recovery_good_commands_n = 1: the refusal is not a 'valid command'."""
    wd = CommandWatchdog(SafetyParams(recovery_good_commands_n=1), 0)
    wd.on_sample_published(0, 0)
    assert not wd.on_command(5.0, 0, 0, refused=FaultReason.FOREIGN_PUBLISHER).enable
    wd.on_sample_published(MS, MS)
    assert wd.on_command(5.0, MS, MS).enable

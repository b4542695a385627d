"""Which commands the simulator applies (rgiwm_sim.lockstep.CommandGate; issue 9 sec. 2), in
process: the gate, the plant core and a stand-in controller answering every sample with the
conventional ramp 7 t N m (as tests/helpers/rgiwm_sim_probe.py does for the node tests)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rgiwm_common.metrics import CollisionDetector
from rgiwm_sim.lockstep import REASONS, REJECTED_EXIT_CODE, CommandGate
from rgiwm_common.plant_params import PlantParams
from rgiwm_sim.plant import Plant

WHEELS = ('rear_left', 'rear_right')
T_NS = 1_000_000
JOINT = {w: [f'{w}_motor'] for w in WHEELS}


def lockstep_run(steps: int = 600, before=None, after=None):
    """``steps`` lockstep periods. At step k, ``before(k)`` gives (wheel, stamp_ns, names,
    efforts) commands that arrive before the real answers, ``after(k)`` those after them.
    Returns (gate, applied torque per step and wheel, collisions per wheel)."""
    pp = PlantParams.table3()
    plant = Plant(pp)
    gate = CommandGate(WHEELS, T_NS)
    detectors = [CollisionDetector(wp.backlash_width_rad) for wp in pp.wheels]
    applied, collisions = [], [0, 0]
    for k in range(steps):
        gate.open_step(k)
        for w, stamp, names, efforts in (before(k) if before else []):
            gate.on_command(WHEELS.index(w), stamp, names, efforts)
        for i, w in enumerate(WHEELS):
            assert gate.on_command(i, k * T_NS, JOINT[w], [7.0 * k * T_NS * 1e-9]) is None
        for w, stamp, names, efforts in (after(k) if after else []):
            gate.on_command(WHEELS.index(w), stamp, names, efforts)
        assert gate.waiting() == []
        applied.append(list(gate.torque_nm))
        plant.step(np.array(gate.torque_nm))
        for i in range(len(WHEELS)):
            if detectors[i].update((k + 1) * T_NS, float(plant.torsion_angle_rad()[i]),
                                   float(plant.torsional_velocity_radps()[i])) is not None:
                collisions[i] += 1
    gate.close()
    return gate, np.array(applied), collisions


@pytest.fixture(scope='module')
def clean():
    return lockstep_run()


def test_clean_run_rejects_nothing(clean):
    gate, applied, collisions = clean
    assert gate.rejected_total() == 0 and gate.summary() == ''
    np.testing.assert_array_equal(applied[:, 0], 7.0 * np.arange(600) * T_NS * 1e-9)
    assert collisions[0] >= 2 and collisions == [collisions[0]] * 2


def test_stray_150_nm_command_stamped_1000_s_is_rejected_and_the_run_stays_clean(clean):
    # Issue 9 sec. 2, first case: it used to be held, and every later real command dropped.
    def stray(k):
        return [('rear_left', 1000 * 1_000_000_000, JOINT['rear_left'], [150.0])] if k == 100 \
            else []

    gate, applied, collisions = lockstep_run(before=stray)
    assert gate.rejected[0] == {**dict.fromkeys(REASONS, 0), 'stamp_ahead': 1}
    assert gate.rejected_total(1) == 0
    np.testing.assert_array_equal(applied, clean[1])      # never applied, never held
    assert collisions == clean[2]
    assert gate.summary() == ("sim: rejected 1 command (rear_left: 1 stamp after the current "
                              "step); the run's physics may be wrong")
    # the launcher uses 4-6 for its own verdicts
    assert REJECTED_EXIT_CODE not in (0, 2, 3, 4, 5, 6)


def test_command_stamped_2_s_ahead_is_rejected_and_the_step_still_waits():
    # Issue 9 sec. 2, second case: a controller answered a NaN sample 2 s ahead; the
    # simulator then ran open loop at 0 N m for 2 s. Now the step keeps waiting for its answer
    # (the lockstep timeout ends the run if none comes).
    gate = CommandGate(WHEELS, T_NS)
    gate.open_step(300)
    assert gate.on_command(0, 2300 * T_NS, JOINT['rear_left'], [0.0]) == 'stamp_ahead'
    assert gate.waiting() == [0, 1]
    assert gate.on_command(1, 300 * T_NS, JOINT['rear_right'], [2.1]) is None
    assert gate.waiting() == [0]
    assert gate.on_command(0, 300 * T_NS, JOINT['rear_left'], [2.1]) is None
    assert gate.waiting() == [] and gate.torque_nm == [2.1, 2.1]
    gate.open_step(301)
    assert gate.waiting() == [0, 1]      # the ahead command is not waiting for step 2300


def test_2_s_ahead_before_the_real_answers_changes_nothing(clean):
    gate, applied, collisions = lockstep_run(
        before=lambda k: [('rear_right', (k + 2000) * T_NS, JOINT['rear_right'], [0.0])]
        if k == 200 else [])
    np.testing.assert_array_equal(applied, clean[1])
    assert collisions == clean[2] and gate.rejected[1]['stamp_ahead'] == 1


@pytest.mark.parametrize('stamp_ns, names, efforts, reason', [
    (99 * T_NS, ['rear_left_motor'], [1.0], 'stamp_behind'),
    (100 * T_NS - 1, ['rear_left_motor'], [1.0], 'stamp_behind'),
    (100 * T_NS + 1, ['rear_left_motor'], [1.0], 'stamp_ahead'),
    (100 * T_NS, ['rear_right_motor'], [1.0], 'bad_joint'),
    (100 * T_NS, ['rear_left_motor', 'x'], [1.0], 'bad_joint'),
    (100 * T_NS, ['rear_left_motor'], [1.0, 2.0], 'bad_joint'),
    (100 * T_NS, ['rear_left_motor'], [], 'bad_joint'),
])
def test_foreign_or_broken_commands_are_never_applied(stamp_ns, names, efforts, reason):
    gate = CommandGate(WHEELS, T_NS)
    gate.open_step(100)
    gate.torque_nm[0] = 5.0                     # what the last step applied
    assert gate.on_command(0, stamp_ns, names, efforts) == reason
    assert gate.waiting() == [0, 1] and gate.torque_nm[0] == 5.0
    assert gate.on_command(0, 100 * T_NS, ['rear_left_motor'], [6.0]) is None
    assert gate.torque_nm[0] == 6.0 and gate.rejected[0][reason] == 1


def test_second_command_for_the_step_is_a_duplicate_and_the_first_stays():
    gate = CommandGate(WHEELS, T_NS)
    gate.open_step(7)
    assert gate.on_command(0, 7 * T_NS, JOINT['rear_left'], [1.5]) is None
    assert gate.on_command(0, 7 * T_NS, JOINT['rear_left'], [150.0]) == 'duplicate'
    assert gate.torque_nm[0] == 1.5


def test_nonfinite_answer_gives_zero_torque_for_the_step_and_counts():
    gate = CommandGate(WHEELS, T_NS)
    gate.open_step(550)
    gate.torque_nm[1] = 3.0
    assert gate.on_command(1, 550 * T_NS, JOINT['rear_right'], [math.nan]) == 'nonfinite'
    assert gate.waiting() == [0] and gate.torque_nm[1] == 0.0
    assert gate.summary().startswith('sim: rejected 1 command (rear_right: 1 non-finite effort)')


def test_after_close_nothing_is_counted():
    gate = CommandGate(WHEELS, T_NS)
    gate.open_step(10)
    gate.close()
    assert gate.on_command(0, 10_000 * T_NS, JOINT['rear_left'], [1.0]) == 'closed'
    assert gate.rejected_total() == 0


def test_unreadable_bytes_are_counted_per_wheel_but_neither_applied_nor_rejected():
    # Issue 13: the node takes commands raw; bytes that are no JointState have no stamp,
    # names or effort to judge. The gate counts them (until closed) and nothing else changes:
    # the step still waits for its answer, which is then applied as usual.
    gate = CommandGate(WHEELS, T_NS)
    gate.open_step(400)
    gate.torque_nm[0] = 2.5
    assert gate.on_unreadable(0) and gate.on_unreadable(0)
    assert gate.unreadable == [2, 0]
    assert gate.waiting() == [0, 1] and gate.torque_nm[0] == 2.5
    assert gate.rejected_total() == 0 and gate.summary() == ''
    assert gate.on_command(0, 400 * T_NS, JOINT['rear_left'], [2.8]) is None
    assert gate.torque_nm[0] == 2.8 and gate.waiting() == [1]
    gate.close()
    assert not gate.on_unreadable(1) and gate.unreadable == [2, 0]


def test_realtime_holds_late_answers_and_rejects_the_future():
    gate = CommandGate(WHEELS, T_NS, lockstep=False)
    gate.open_step(5)
    assert gate.on_command(0, 4 * T_NS, JOINT['rear_left'], [4.0]) is None     # late answer
    assert gate.on_command(0, 4 * T_NS, JOINT['rear_left'], [9.0]) == 'stale'
    assert gate.on_command(0, 6 * T_NS, JOINT['rear_left'], [150.0]) == 'stamp_ahead'
    gate.count_late()
    assert gate.torque_nm[0] == 4.0 and gate.late == [1, 1] and gate.stale == [1, 0]
    assert gate.rejected_total() == 1

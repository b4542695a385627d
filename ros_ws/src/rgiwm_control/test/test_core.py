"""The controller's per-sample decisions in-process (rgiwm_control.core; issue 9 sec. 3, issue 10
sec. 5): which encoder samples are used, what a rejected one is answered with, and how control
resumes. Time is the samples' stamps; the plant core stands in for the car, in lockstep: the
answer stamped k T is applied over step k, an answer with any other stamp is not (as the
simulator's CommandGate does)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rgiwm_common.metrics import CollisionDetector
from rgiwm_control.core import FAULTS, ControllerCore, SampleRules
from rgiwm_control.design import ControllerParams
from rgiwm_control.law import make_controller
from rgiwm_control.reference import Profile, Trajectory
from rgiwm_common.plant_params import PlantParams
from rgiwm_sim.plant import Plant

T_NS = 1_000_000
WHEELS = ('rear_left', 'rear_right')
NAMES = {w: [f'{w}_motor', f'{w}_wheel'] for w in WHEELS}
#: 1000 s and ~30 years after the start: the stray stamps of issue 9.
YEARS_NS = 30 * 365 * 86400 * 1_000_000_000


def ramp(method: str) -> Trajectory:
    return Trajectory.from_profile(Profile(final_nm=64.0 if method == 'proposed' else 70.0,
                                           ramp_time_s=10.0))


def closed_loop(method: str = 'proposed', steps: int = 600, inject=None):
    """Plant + one core per wheel, lockstep, ``steps`` periods. ``inject(k, wheel, stamp,
    positions)`` returns the list of (stamp_ns, positions) the controller gets at step k
    (default: the true sample only). Returns per wheel: applied torque per step, every
    (stamp, torque, fault) answer, collisions; and the cores."""
    pp = PlantParams.table3()
    plant = Plant(pp)
    params = dataclasses.replace(ControllerParams(), method=method)
    cores = {w: ControllerCore(params, w) for w in WHEELS}
    for c in cores.values():
        c.set_reference(ramp(method), 0)
    detectors = {w: CollisionDetector(wp.backlash_width_rad) for w, wp in zip(WHEELS, pp.wheels)}
    applied = {w: [] for w in WHEELS}
    answers = {w: [] for w in WHEELS}
    collisions = {w: 0 for w in WHEELS}
    for k in range(steps):
        stamp = k * T_NS
        thm, thl = plant.encoder_angles_rad()
        torque = np.zeros(len(WHEELS))
        for i, w in enumerate(WHEELS):
            true = [float(thm[i]), float(thl[i])]
            samples = inject(k, w, stamp, true) if inject else [(stamp, true)]
            step_torque = None
            for s_ns, pos in samples:
                tm, _, fault = cores[w].on_sample(s_ns, NAMES[w], pos)
                answers[w].append((s_ns, tm, fault))
                if s_ns == stamp and step_torque is None:
                    step_torque = tm
            assert step_torque is not None, (w, k, 'no answer for the step')
            torque[i] = step_torque
            applied[w].append(step_torque)
        plant.step(torque)
        dth, dw = plant.torsion_angle_rad(), plant.torsional_velocity_radps()
        for i, w in enumerate(WHEELS):
            if detectors[w].update((k + 1) * T_NS, float(dth[i]), float(dw[i])) is not None:
                collisions[w] += 1
    return {'applied': {w: np.array(v) for w, v in applied.items()}, 'answers': answers,
            'collisions': collisions, 'cores': cores}


@pytest.fixture(scope='module')
def clean():
    return closed_loop()


def test_clean_run_accepts_every_sample_and_equals_the_bare_law(clean):
    # The core adds nothing to a good stream: its commands are the law's on the same inputs.
    for w in WHEELS:
        core = clean['cores'][w]
        assert core.faults == 0 and core.accepted == 600 and core.bridged_samples == 0
    assert clean['collisions'] == {'rear_left': 1, 'rear_right': 1}
    plant = Plant(PlantParams.table3())
    laws = [make_controller(ControllerParams()) for _ in WHEELS]
    bare = []
    for k in range(600):
        thm, thl = plant.encoder_angles_rad()
        tm = np.array([law.step(float(thm[i]), float(thl[i]), ramp('proposed')(k * T_NS * 1e-9))
                       .motor_torque_command_nm for i, law in enumerate(laws)])
        bare.append(tm)
        plant.step(tm)
    bare = np.array(bare)
    for i, w in enumerate(WHEELS):
        np.testing.assert_array_equal(clean['applied'][w], bare[:, i])


def test_sample_stamped_years_ahead_is_answered_with_zero_and_does_not_lock_out(clean):
    # Issue 9 sec. 3: one encoder message stamped years ahead (an extra, foreign message).
    bogus_at = 300

    def inject(k, w, stamp, true):
        if w == 'rear_left' and k == bogus_at:
            return [(stamp, true), (YEARS_NS, [true[0] + 0.01, true[1]])]
        return [(stamp, true)]

    run = closed_loop(inject=inject)
    core = run['cores']['rear_left']
    bogus = [a for a in run['answers']['rear_left'] if a[0] == YEARS_NS]
    assert bogus == [(YEARS_NS, 0.0, 'stamp_gap')]          # zero, not -92.8 N m
    assert core.faults_by_reason['stamp_gap'] == 1 and core.faults == 1
    # no lock-out: every later sample controlled, the commands exactly those of the clean run
    # (the bogus sample never touched the law's state nor the reference point)
    np.testing.assert_array_equal(run['applied']['rear_left'], clean['applied']['rear_left'])
    assert core.accepted == 600 and core.last_accepted_stamp_ns == 599 * T_NS
    assert run['collisions'] == clean['collisions']


def test_first_sample_stamped_years_ahead_is_overcome_by_the_real_stream():
    # Nothing to check the very first sample against: it is used. The real stream then does
    # not fit it (stamps behind), and is taken up after resume_samples consistent samples.
    def inject(k, w, stamp, true):
        if w == 'rear_left' and k == 0:
            return [(YEARS_NS, true), (stamp, true)]
        return [(stamp, true)]

    run = closed_loop(steps=300, inject=inject)
    core = run['cores']['rear_left']
    n = core.rules.resume_samples
    faults = [a[2] for a in run['answers']['rear_left'][1:]]
    assert faults[:n - 1] == ['stamp_not_advancing'] * (n - 1)
    assert all(f is None for f in faults[n - 1:])
    assert core.resumed == 1 and core.last_accepted_stamp_ns == 299 * T_NS


@pytest.mark.parametrize('kind', ['nan', 'angle_jump', 'missing_joint'])
def test_one_bad_sample_gives_zero_torque_once_then_control_goes_on(clean, kind):
    bad_at = 400     # in contact, at about 2.6 N m joint torque

    def inject(k, w, stamp, true):
        if w == 'rear_left' and k == bad_at:
            if kind == 'nan':
                return [(stamp, [math.nan, true[1]])]
            if kind == 'angle_jump':
                return [(stamp, [true[0] + 2.0, true[1]])]   # 2 rad in 1 ms: 2000 rad/s
            return [(stamp, [true[0]])]
        return [(stamp, true)]

    run = closed_loop(inject=inject)
    core = run['cores']['rear_left']
    want = {'nan': 'nonfinite', 'angle_jump': 'angle_jump', 'missing_joint': 'malformed'}[kind]
    assert core.faults == 1 and core.faults_by_reason[want] == 1, core.faults_by_reason
    a = run['applied']['rear_left']
    c = clean['applied']['rear_left']
    assert a[bad_at] == 0.0 and c[bad_at] != 0.0
    np.testing.assert_array_equal(a[:bad_at], c[:bad_at])
    # the next sample is controlled again (bridged over the rejected one), and the command
    # goes straight back to the clean run's (no ramp from zero, no overshoot)
    assert core.bridged_samples == 1
    assert abs(a[bad_at + 1] - c[bad_at + 1]) < 0.05 * abs(c[bad_at + 1])
    assert np.max(np.abs(a[bad_at + 1:] - c[bad_at + 1:])) < 1.0   # encoder-quantum jitter
    assert core.accepted == 599
    assert run['collisions'] == clean['collisions']   # one collision, as in the clean run


def test_missed_samples_are_bridged_and_too_many_start_a_resumption(clean):
    # Samples 300-301 lost (no message at all: the hardware held the last command); samples
    # 450-459 lost: more than max_missed_samples, the stream is taken up again.
    def inject(k, w, stamp, true):
        if w == 'rear_left' and (k in (300, 301) or 450 <= k < 460):
            return []
        return [(stamp, true)]

    # A lost sample gets no answer: the hardware holds the last command over its period.
    held = {'last': {w: 0.0 for w in WHEELS}}
    plant = Plant(PlantParams.table3())
    params = ControllerParams()
    core = ControllerCore(params, 'rear_left')
    core.set_reference(ramp('proposed'), 0)
    other = ControllerCore(params, 'rear_right')
    other.set_reference(ramp('proposed'), 0)
    faults, applied = [], []
    for k in range(600):
        thm, thl = plant.encoder_angles_rad()
        stamp = k * T_NS
        samples = inject(k, 'rear_left', stamp, [float(thm[0]), float(thl[0])])
        if samples:
            tm, _, fault = core.on_sample(stamp, NAMES['rear_left'], samples[0][1])
            held['last']['rear_left'] = tm
            faults.append((k, fault))
        applied.append(held['last']['rear_left'])
        tr, _, _ = other.on_sample(stamp, NAMES['rear_right'], [float(thm[1]), float(thl[1])])
        plant.step(np.array([held['last']['rear_left'], tr]))
    faults = dict(faults)
    assert faults[302] is None and core.bridged_samples == 2      # 2 missed: bridged
    c = clean['applied']['rear_left']
    assert abs(applied[302] - c[302]) < 0.5      # the clean run's own jitter is ~0.6 N m
    n = core.rules.resume_samples
    assert [faults[k] for k in range(460, 460 + n - 1)] == ['stamp_gap'] * (n - 1)
    assert faults[460 + n - 1] is None and core.resumed == 1
    assert all(faults[k] is None for k in range(460 + n - 1, 600))
    # resumed without a torque jump: the first command makes up for the 4 ms at zero torque
    # (here 7.0 N m against the clean run's 3.2), and within 10 ms the commands
    # are the clean run's again, up to its own jitter
    k0 = 460 + n - 1
    assert abs(applied[k0] - c[k0]) < 5.0, (applied[k0], c[k0])
    assert max(abs(applied[k] - c[k]) for k in range(k0 + 10, 600)) < 1.0


def test_recovery_after_a_burst_of_bad_samples_needs_consecutive_good_ones():
    # An encoder that jumps for good by 10 rad: no sample fits the reference point; five
    # consecutive consistent ones take it up; a NaN in the middle restarts the count.
    params = ControllerParams()
    core = ControllerCore(params, 'rear_left')
    core.set_reference(ramp('proposed'), 0)
    fresh = make_controller(params)
    out = []
    for k in range(40):
        thm = 2.0 * k * 1e-3 + (10.0 if k >= 20 else 0.0)
        thl = 0.4 * k * 1e-3
        pos = [math.nan, thl] if k == 22 else [thm, thl]
        out.append(core.on_sample(k * T_NS, NAMES['rear_left'], pos))
        if k < 20:
            want = fresh.step(thm, thl, ramp('proposed')(k * T_NS * 1e-9))
            assert out[-1][0] == want.motor_torque_command_nm
    faults = [o[2] for o in out]
    assert faults[:20] == [None] * 20
    assert faults[20:22] == ['angle_jump'] * 2
    assert faults[22] == 'nonfinite'
    # from 23 on: 23, 24, 25, 26 rejected (4 of 5), 27 is the fifth: controlled; from 24 on
    # the reference point (19) is more than max_missed_samples back
    assert faults[23:27] == ['angle_jump'] + ['stamp_gap'] * 3
    assert faults[27:] == [None] * 13
    assert all(o[0] == 0.0 for o in out[20:27])
    # the velocity estimate after resuming is the stream's (2 rad/s), not a jump of 10 rad
    assert out[27][1].motor_velocity_estimate_radps == pytest.approx(2.0, abs=0.05)
    # and the estimated joint torque goes on from where it was (the observer's history was
    # shifted with the new velocity estimate)
    assert abs(out[27][1].joint_torque_estimate_nm - out[19][1].joint_torque_estimate_nm) < 2.0


@pytest.mark.parametrize('dt_ns, fault', [
    (0, 'stamp_not_advancing'), (-T_NS, 'stamp_not_advancing'), (T_NS // 2 - 1, 'stamp_early'),
    (T_NS // 2, None), (3 * T_NS // 2, None), (9 * T_NS // 2, None),
    (9 * T_NS // 2 + 1, 'stamp_gap'), (1000 * 1_000_000_000, 'stamp_gap')])
def test_stamp_window(dt_ns, fault):
    core = ControllerCore(ControllerParams(), 'rear_left')
    core.set_reference(ramp('proposed'), 0)
    assert core.on_sample(10 * T_NS, NAMES['rear_left'], [0.0, 0.0])[2] is None
    assert core.on_sample(10 * T_NS + dt_ns, NAMES['rear_left'], [0.0, 0.0])[2] == fault


def test_stamp_tolerance_narrows_the_window():
    rules = SampleRules(stamp_tolerance_periods=0.25)
    for dt_ns, fault in [(3 * T_NS // 4 - 1, 'stamp_early'), (3 * T_NS // 4, None),
                         (17 * T_NS // 4, None), (17 * T_NS // 4 + 1, 'stamp_gap')]:
        core = ControllerCore(ControllerParams(), 'rear_left', rules)
        core.set_reference(ramp('proposed'), 0)
        core.on_sample(0, NAMES['rear_left'], [0.0, 0.0])
        assert core.on_sample(dt_ns, NAMES['rear_left'], [0.0, 0.0])[2] == fault, dt_ns
    with pytest.raises(ValueError, match='stamp_tolerance_periods'):
        SampleRules(stamp_tolerance_periods=0.6)


def test_angle_bounds_scale_with_the_stamp_difference():
    rules = SampleRules()
    for dthm, dthl, dt_ns, fault in [
            (0.99, 0.0, T_NS, None), (1.01, 0.0, T_NS, 'angle_jump'),
            (-1.01, 0.0, T_NS, 'angle_jump'), (0.0, 0.29, T_NS, None),
            (0.0, 0.31, T_NS, 'angle_jump'), (1.99, 0.59, 2 * T_NS, None)]:
        core = ControllerCore(ControllerParams(), 'rear_left', rules)
        core.set_reference(ramp('proposed'), 0)
        core.on_sample(0, NAMES['rear_left'], [5.0, 1.0])
        assert core.on_sample(dt_ns, NAMES['rear_left'], [5.0 + dthm, 1.0 + dthl])[2] == fault


def test_every_fault_has_a_description_and_bad_rules_are_refused():
    core = ControllerCore(ControllerParams(), 'rear_left')
    assert set(core.faults_by_reason) == set(FAULTS)
    assert core.on_sample(0, NAMES['rear_left'], [0.0, 0.0]) == (0.0, None, 'no_reference')
    with pytest.raises(ValueError, match='resume_samples'):
        SampleRules(resume_samples=2)


def test_resume_on_a_moving_wheel_has_no_torque_spike():
    # 10 samples lost at 2.45 s (motor at ~8 rad/s, reference 15.7 N m): the stream is taken
    # up with the law's velocity estimates re-seeded from it. (Restarting the law instead, as
    # at the start of a run, asked 100 N m and then the 200 N m limit here: its velocity
    # estimates restart from zero on a turning motor.)
    params = ControllerParams()
    plant = Plant(PlantParams.table3())
    cores = [ControllerCore(params, w) for w in WHEELS]
    for c in cores:
        c.set_reference(ramp('proposed'), 0)
    held, applied = 0.0, []
    for k in range(2600):
        thm, thl = plant.encoder_angles_rad()
        if not 2450 <= k < 2460:
            held = cores[0].on_sample(k * T_NS, NAMES['rear_left'], [float(thm[0]),
                                                                      float(thl[0])])[0]
        applied.append(held)
        right = cores[1].on_sample(k * T_NS, NAMES['rear_right'], [float(thm[1]), float(thl[1])])
        plant.step(np.array([held, right[0]]))
    k0 = 2460 + cores[0].rules.resume_samples - 1
    assert cores[0].resumed == 1 and applied[k0 - 1] == 0.0 and applied[k0] != 0.0
    reference_nm = ramp('proposed')(k0 * 1e-3)
    assert max(abs(v) for v in applied[k0:]) < reference_nm + 10.0, applied[k0:k0 + 10]
    assert abs(applied[-1] - cores[1].last_answer_nm) < 2.0   # back with the other wheel


def test_warm_up_compiles_the_samples_kernels_and_leaves_a_run_bit_identical():
    """rgiwm_control.core.warm_up: the law and the reference interpolation are compiled (or
    loaded) by it, through every pre-meshing phase, and a core fed after it answers exactly
    as one fed without it (it works on throw-away cores only)."""
    from rgiwm_control.core import warm_up
    from rgiwm_control.law import law_step
    from rgiwm_control.premesh import PreMeshConfig
    from rgiwm_control.reference import interpolate

    params = ControllerParams(method='conventional')
    pm = PreMeshConfig(enabled=True, hold_s=0.002)

    def run():
        core = ControllerCore(params, 'rear_left', pre_mesh=pm)
        core.set_reference(Trajectory([0.0, 0.01], [0.0, 5.0]), 0)
        thm = -0.5 * params.nominal_backlash_width_rad - 2e-3
        return [core.on_sample(k * 1_000_000, ['rear_left_motor', 'rear_left_wheel'],
                               (thm + 1e-6 * k, 0.0))[0] for k in range(40)]

    before = run()
    assert warm_up(params, 'rear_left', pre_mesh=pm) > 100
    assert interpolate.signatures and law_step.signatures
    assert run() == before

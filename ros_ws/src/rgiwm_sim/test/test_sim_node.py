"""The simulator node as a real process: lockstep, time-outs, non-finite commands, parameter
errors, real-time mode (issue 3, "The node"; topics: docs/topics.md).

Every test starts sim_node from the install space and a stand-in controller/recorder process
(tests/helpers/rgiwm_sim_probe.py) through scripts/env.sh, inside the private network namespace
of scripts/test.sh, with a time-out on every wait, and ends them with SIGINT.
"""

from __future__ import annotations

import math
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[4] / 'tests' / 'helpers'))

from rgiwm_nodetest import (HELPERS, PLANT_FILE, Processes, edited_params,
                            executable, read_json, require_confined, wait_exit, wait_for_file)

from rgiwm_sim.node import load_sim_config

WHEELS = ('rear_left', 'rear_right')
PLANT, SETTINGS = load_sim_config(PLANT_FILE)
T_S = PLANT.control_period_s
T_NS = int(round(T_S * 1e9))
#: 7 t N m: the conventional ramp (70 N m in 10 s) of the paper's sec. IV-B.
SLOPE_NM_PER_S = 7.0
GAP, POSITIVE, NEGATIVE = 0, 1, 2   # WheelGroundTruth.CONTACT_*


@pytest.fixture(autouse=True, scope='module')
def _confined() -> None:
    require_confined()


@pytest.fixture
def procs():
    p = Processes()
    try:
        yield p
    finally:
        p.stop_all()


def run_sim(tmp_path: Path, procs: Processes, *, duration_s: float, probe_args=(),
            params: Path = PLANT_FILE, mode: str = 'lockstep', timeout_s: float = 40.0):
    """Start the probe, then sim_node; wait for the sim to end; return (sim end, probe data)."""
    out, ready = tmp_path / 'probe.json', tmp_path / 'probe.ready'
    probe = procs.start(['python', HELPERS / 'rgiwm_sim_probe.py', '--out', out,
                         '--ready-file', ready, '--max-wall-s', timeout_s + 20, *probe_args])
    wait_for_file(ready, [probe], 20.0, 'rgiwm_sim_probe')
    sim = procs.start([executable('rgiwm_sim', 'sim_node'), '--ros-args',
                       '-p', f'params_file:={params}', '-p', f'mode:={mode}',
                       '-p', f'duration_s:={duration_s}', '-p', 'expected_recorders:=1'])
    sim_end = wait_exit(procs, sim, timeout_s, 'sim_node')
    if '--until-steps' in probe_args:
        wait_exit(procs, probe, 10.0, 'rgiwm_sim_probe (--until-steps)')
    else:
        procs.stop(probe)
    return sim_end, read_json(out, 'rgiwm_sim_probe')


def wheel_status(data: dict, wheel: str) -> dict[str, str]:
    """The newest /sim/diagnostics key-value pairs of ``wheel`` (status rgiwm_sim/<wheel>)."""
    name = f'rgiwm_sim/{wheel}'
    found = [entry[name] for entry in data['diagnostics'] if name in entry]
    assert found, f'no /sim/diagnostics status {name} arrived'
    return found[-1]


def contact_entries(contact: list[int]) -> list[int]:
    """Sample indices where the contact state becomes a flank it was not on before."""
    return [k for k in range(1, len(contact))
            if contact[k] != GAP and contact[k] != contact[k - 1]]


# -- lockstep, conventional ramp ------------------------------------------------------------

#: The ramp run's one NaN command: rear_right, step 550 (after its first collisions, so the
#: contact-time and collision checks below are not affected by it).
NAN_WHEEL, NAN_STEP = 'rear_right', 550
#: Its foreign commands (issue 9 sec. 2), each sent just before the real answer of its step:
#: 150 N m stamped 1000 s on rear_left at step 100, and 0 N m stamped 2 s ahead on rear_right
#: at step 200. Both must be rejected: never applied, never held.
EXTRA = ['rear_left:100:1000:150', 'rear_right:200:2.2:0']
#: The raw command path (issue 13): rear_left's real answer of step 300 in a layout the fixed
#: codec refuses (read by rclpy's deserializer, applied as usual); a two-joint command of the
#: right stamp before rear_right's answer of step 300 (bad_joint, through the same fallback);
#: bytes that are no JointState at all before rear_left's answers of steps 400 and 450
#: (counted as unreadable, logged, never applied, no rejection).
FOREIGN_AT, BAD_JOINT_AT = 'rear_left:300', 'rear_right:300'
GARBAGE_AT = ['rear_left:400', 'rear_left:450']
REJECTED_LINE = ("sim: rejected 4 commands (rear_left: 1 stamp after the current step; "
                 "rear_right: 1 stamp after the current step, 1 wrong joint name or effort "
                 "length, 1 non-finite effort); the run's physics may be wrong")


@pytest.fixture(scope='module')
def ramp_run(tmp_path_factory):
    """0.6 s of lockstep simulation, both wheels answered with 7 t N m, but NaN once, two
    foreign commands (EXTRA), one answer in a foreign layout, one two-joint command and two
    unreadable ones."""
    tmp = tmp_path_factory.mktemp('ramp')
    p = Processes()
    try:
        yield run_sim(tmp, p, duration_s=0.6, probe_args=[
            '--until-steps', '600', '--nan-at', f'{NAN_WHEEL}:{NAN_STEP}',
            *(a for e in EXTRA for a in ('--extra', e)), '--foreign-at', FOREIGN_AT,
            '--bad-joint-at', BAD_JOINT_AT, *(a for g in GARBAGE_AT for a in ('--garbage-at', g))])
    finally:
        p.stop_all()


def test_lockstep_ramp_run_completes_then_fails_for_its_rejected_commands(ramp_run):
    # Every step published (the run went on to its end), then exit code 7 and one line.
    sim, data = ramp_run
    assert sim.returncode == 7 and not sim.killed, sim.stderr
    assert data['extra_sent'] == 2
    lines = sim.stderr.splitlines()
    assert lines.count(REJECTED_LINE) == 1, sim.stderr
    done = next(i for i, x in enumerate(lines) if 'done:' in x)
    assert lines.index(REJECTED_LINE) > done, sim.stderr     # after the run completed
    assert 'Traceback' not in sim.stderr
    n = 600
    for wheel in WHEELS:
        assert data['truth'][wheel]['stamp_ns'] == [k * T_NS for k in range(n + 1)], wheel
        assert data['encoders'][wheel]['stamp_ns'] == [k * T_NS for k in range(n + 1)], wheel
    for wheel in WHEELS:
        assert wheel_status(data, wheel)['steps'] == str(n)


def test_lockstep_applies_each_command_over_its_own_step(ramp_run):
    # Ground truth at stamp k T carries the torque held over the step that ended there: the
    # command that answered the encoders of step k - 1, i.e. 7 (k - 1) T (0 for the NaN);
    # the foreign commands were never applied nor held.
    _, data = ramp_run
    for wheel in WHEELS:
        torque = np.array(data['truth'][wheel]['motor_torque_nm'][1:])
        want = SLOPE_NM_PER_S * np.arange(len(torque)) * T_S
        if wheel == NAN_WHEEL:
            want[NAN_STEP] = 0.0
        np.testing.assert_allclose(torque, want, rtol=0, atol=1e-12, err_msg=wheel)


def test_nonfinite_command_gives_zero_torque_and_is_counted(ramp_run):
    sim, data = ramp_run
    assert re.search(rf'{NAN_WHEEL}: non-finite motor-torque command', sim.stderr), sim.stderr
    truth = dict(zip(data['truth'][NAN_WHEEL]['stamp_ns'],
                     data['truth'][NAN_WHEEL]['motor_torque_nm']))
    assert truth[(NAN_STEP + 1) * T_NS] == 0.0            # the NaN of that step, not applied
    assert truth[NAN_STEP * T_NS] != 0.0 and truth[(NAN_STEP + 2) * T_NS] != 0.0
    assert all(math.isfinite(v) for v in truth.values())
    assert max(truth) == 600 * T_NS                       # the run went on to its end
    for wheel in WHEELS:
        want = '1' if wheel == NAN_WHEEL else '0'
        assert wheel_status(data, wheel)['nonfinite_commands'] == want, wheel


def test_rejections_are_counted_per_wheel_and_reason_on_diagnostics(ramp_run):
    _, data = ramp_run
    left, right = wheel_status(data, 'rear_left'), wheel_status(data, 'rear_right')
    assert (left['rejected_commands'], left['rejected_stamp_ahead']) == ('1', '1')
    assert (right['rejected_commands'], right['rejected_stamp_ahead'],
            right['rejected_bad_joint'], right['rejected_nonfinite']) == ('3', '1', '1', '1')
    assert left['rejected_bad_joint'] == '0'
    for values in (left, right):
        assert values['rejected_stamp_behind'] == values['rejected_duplicate'] == '0'


def test_raw_commands_of_a_foreign_layout_go_through_the_fallback_and_the_gate(ramp_run):
    # Issue 13: the sim takes its commands raw. A valid command the fixed codec refuses (frame
    # id, a velocity) is read by rclpy's deserializer and applied like any answer; a two-joint
    # one is rejected as bad_joint by the gate, as a message object was.
    sim, data = ramp_run
    assert (data['foreign_sent'], data['bad_joint_sent']) == (1, 1)
    wheel, step = FOREIGN_AT.split(':')
    truth = dict(zip(data['truth'][wheel]['stamp_ns'], data['truth'][wheel]['motor_torque_nm']))
    assert truth[(int(step) + 1) * T_NS] == SLOPE_NM_PER_S * int(step) * T_NS * 1e-9
    left, right = wheel_status(data, 'rear_left'), wheel_status(data, 'rear_right')
    assert left['commands_read_general'] == right['commands_read_general'] == '1'
    # every other command on the fast path: the answers of steps 0..599 (600 of 601 may have
    # come before the last diagnostics), the stray ones; one answer of rear_left was foreign
    assert int(left['commands_read_fast']) in (600, 601)
    assert int(right['commands_read_fast']) in (601, 602)
    assert re.search(r'rear_right: motor-torque command rejected \(wrong joint name or effort '
                     r'length; step 300\), not applied', sim.stderr), sim.stderr


def test_unreadable_commands_are_counted_and_logged_never_applied(ramp_run):
    # Bytes that are no JointState (a typed take dropped them without a trace): counted per
    # wheel on /sim/diagnostics, logged, nothing applied, no rejection (REJECTED_LINE does not
    # count them), and the step still waited for its real answer (the torque test above).
    sim, data = ramp_run
    assert data['garbage_sent'] == 2
    left, right = wheel_status(data, 'rear_left'), wheel_status(data, 'rear_right')
    assert (left['unreadable_commands'], right['unreadable_commands']) == ('2', '0')
    for n, step in ((1, 400), (2, 450)):
        assert re.search(rf'rear_left: unreadable motor-torque command \(\d+ bytes that are no '
                         rf'sensor_msgs/JointState; step {step}\), not applied \({n} so far\)',
                         sim.stderr), sim.stderr
    done = next(x for x in sim.stderr.splitlines() if 'done:' in x)
    assert re.search(r'commands read fast/general/unreadable rear_left 60[01]/1/2, '
                     r'rear_right 60[12]/1/0$', done), done
    assert 'Traceback' not in sim.stderr


def test_free_flight_contact_time_is_analytic(ramp_run):
    # Motor torque 7 t across the gap L with the load at rest: 7 t^3 / (6 Jm) = L.
    sim, data = ramp_run
    for wheel, wp in zip(WHEELS, PLANT.wheels):
        t_contact_s = (6.0 * wp.motor_inertia_kgm2 * wp.backlash_width_rad / 7.0) ** (1.0 / 3.0)
        truth = data['truth'][wheel]
        first = next(k for k, c in enumerate(truth['contact']) if c != GAP)
        assert abs(truth['stamp_ns'][first] * 1e-9 - t_contact_s) <= T_S, (wheel, t_contact_s)
        assert truth['contact'][first] == POSITIVE
        assert truth['torsion_angle_rad'][first] > 0.5 * wp.backlash_width_rad
        assert truth['torsion_angle_rad'][first - 1] <= 0.5 * wp.backlash_width_rad
        events = [c for c in data['collisions'] if c['wheel'] == wheel]
        assert events, f'no /gear_collisions for {wheel}'
        assert events[0]['stamp_ns'] == truth['stamp_ns'][first]
        assert (events[0]['index'], events[0]['flank'], events[0]['frame_id']) == (1, 1, wheel)
        assert events[0]['torsional_velocity_radps'] > 0.0


def test_conventional_ramp_collides_again_on_the_driving_flank(ramp_run):
    # Fig. 7(d), conventional: the torsion angle crosses the backlash border more than once.
    _, data = ramp_run
    for wheel in WHEELS:
        truth = data['truth'][wheel]
        entries = contact_entries(truth['contact'])
        events = [c for c in data['collisions'] if c['wheel'] == wheel]
        assert len(entries) >= 2, (wheel, entries)
        assert [c['stamp_ns'] for c in events] == [truth['stamp_ns'][k] for k in entries]
        assert [c['index'] for c in events] == list(range(1, len(events) + 1))
        assert all(c['flank'] == 1 for c in events[1:]), events
        # between the impacts the teeth separated (back into the gap), they did not just touch
        for a, b in zip(entries, entries[1:]):
            assert GAP in truth['contact'][a:b], (wheel, a, b)
    for wheel in WHEELS:
        assert int(wheel_status(data, wheel)['gear_collisions']) == len(
            contact_entries(data['truth'][wheel]['contact']))


def test_encoders_are_20_bit_angles_of_the_true_state(ramp_run):
    _, data = ramp_run
    for wheel in WHEELS:
        enc, truth = data['encoders'][wheel], data['truth'][wheel]
        assert enc['name'] == [f'{wheel}_motor', f'{wheel}_wheel']
        assert enc['velocity_len'] == 0 and enc['effort_len'] == 0   # not measured
        bits = PLANT.encoder_resolution_bits
        quantum = 2.0 * math.pi / 2 ** bits
        pos = np.array(enc['position'])
        counts = pos / quantum
        np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
        true = np.column_stack([truth['motor_angle_rad'], truth['load_angle_rad']])
        assert np.all(np.abs(pos - true) < quantum)
        assert pos[-1, 0] - pos[0, 0] > 1000 * quantum   # the motor really turned


def test_clock_advances_at_its_period(ramp_run):
    _, data = ramp_run
    clock = np.array(data['clock_ns'])
    period_ns = int(round(SETTINGS.clock_period_s * 1e9))
    assert clock[0] == 0 and clock[-1] == 600 * T_NS
    assert np.all(np.diff(clock) == period_ns)


# -- lockstep timeout -------------------------------------------------------------------------

def test_lockstep_timeout_names_the_wheel_and_the_step(tmp_path, procs):
    params = edited_params(PLANT_FILE, tmp_path / 'plant.yaml', 'rgiwm_sim',
                           lambda d: d['sim'].update(lockstep_timeout_s=0.5))
    sim, data = run_sim(tmp_path, procs, duration_s=0.5, params=params, timeout_s=30.0,
                        probe_args=['--stop-at', 'rear_right:40'])
    assert sim.returncode != 0 and not sim.killed, sim.stderr
    errors = [line for line in sim.stderr.splitlines() if 'error' in line.lower()]
    assert any(re.search(r'\brear_right\b.*\bstep 40\b', line) for line in errors), sim.stderr
    assert not any('rear_left' in line for line in errors), errors
    # the run stopped at that step: step 40's samples went out, none after
    assert data['truth']['rear_right']['stamp_ns'][-1] == 40 * T_NS
    assert data['sent'] == {'rear_left': 41, 'rear_right': 40}


# -- parameter file errors --------------------------------------------------------------------

@pytest.mark.parametrize('edit, field, why', [
    (lambda d: d['plant']['wheel'].update(moter_inertia_kgm2=0.3),
     'plant.wheel.moter_inertia_kgm2', 'unknown parameter'),
    (lambda d: d['plant']['wheel'].update(motor_inertia_kgm2=-0.3),
     'plant.wheel.motor_inertia_kgm2', '> 0'),
    (lambda d: d['sim'].update(recorder_batch_steps=0), 'sim.recorder_batch_steps', '>= 1'),
], ids=['unknown key', 'negative inertia', 'batch of 0'])
def test_malformed_parameter_file_stops_the_node_naming_the_field(tmp_path, procs, edit, field,
                                                                   why):
    params = edited_params(PLANT_FILE, tmp_path / 'plant.yaml', 'rgiwm_sim', edit)
    sim = procs.start([executable('rgiwm_sim', 'sim_node'), '--ros-args',
                       '-p', f'params_file:={params}'])
    end = wait_exit(procs, sim, 20.0, 'sim_node with a bad parameter file')
    assert end.returncode == 2, end.stderr
    line = next((x for x in end.stderr.splitlines() if x.startswith('error:')), '')
    assert f'{field}:' in line and why in line, end.stderr
    assert 'Traceback' not in end.stderr


# -- real-time mode ---------------------------------------------------------------------------

#: Real-time run length [s]. Real-time mode does not wait for subscribers, and here discovery
#: is bimodal: at once, or (about 1 run in 6) only after the ~3 s periodic announcement; a 1 s
#: run could end before the probe has seen it. The encoder rate is judged over the last 0.5 s.
REALTIME_S = 4.0
REALTIME_STEPS = int(round(REALTIME_S / T_S))
WINDOW_STEPS = 500


@pytest.fixture(scope='module')
def realtime_run(tmp_path_factory):
    """A real-time run that nobody answers (the probe records only the encoders: on this
    shared 2-core machine a probe taking every topic starves the 1 kHz loop)."""
    tmp = tmp_path_factory.mktemp('realtime')
    p = Processes()
    load = os.getloadavg()[0]   # what the others take, before our two processes start
    try:
        sim, data = run_sim(tmp, p, duration_s=REALTIME_S, mode='realtime',
                            probe_args=['--respond', 'none', '--record', 'encoders'])
        data['load_before'] = max(load, os.getloadavg()[0])
        yield sim, data
    finally:
        p.stop_all()


def _log_time_s(line: str) -> float:
    return float(re.search(r'\[(\d+\.\d+)\] \[rgiwm_sim\]', line).group(1))


def _log_lines(sim) -> tuple[str, str]:
    lines = sim.stderr.splitlines()
    start = next((x for x in lines if 'realtime simulation' in x), None)
    done = next((x for x in lines if 'done:' in x), None)
    assert start and done, sim.stderr
    return start, done


def _skip_if_loop_starved(sim, data) -> None:
    """Skip the wall-clock figures when the machine could not give the loop a core of its own:
    a 1-min load average above cores + 1 around the run (it includes this session's own
    earlier processes; all passed here up to 2.9 on 2 cores, a 50 ms stall and its catch-up
    burst failed them at 4.4), or a median tick lateness above one period."""
    p50_us = float(re.search(r'tick lateness p50 (\d+) us', _log_lines(sim)[1]).group(1))
    cores = os.cpu_count() or 1
    if data['load_before'] > cores + 1 or p50_us > T_S * 1e6:
        pytest.skip(f'machine too busy to judge real time: load average '
                    f'{data["load_before"]:.1f} on {cores} cores, median tick lateness '
                    f'{p50_us:.0f} us')


def test_realtime_counts_late_commands_and_never_runs_ahead(realtime_run):
    # From the node's own report, so that it holds however busy the machine is.
    sim, _ = realtime_run
    assert sim.returncode == 0 and not sim.killed, sim.stderr
    start, done = _log_lines(sim)
    assert _log_time_s(done) - _log_time_s(start) >= REALTIME_S - 0.01   # never ahead of the clock
    n = REALTIME_STEPS
    assert re.search(rf'done: {n} steps;', done), done
    assert re.search(rf'late commands rear_left {n}, rear_right {n}', done), done  # nobody answered


def test_realtime_runs_for_its_duration_of_wall_time(realtime_run):
    sim, data = realtime_run
    _skip_if_loop_starved(sim, data)
    start, done = _log_lines(sim)
    # from the start-up log line: includes the kernel warm-up before the loop's t0
    assert _log_time_s(done) - _log_time_s(start) <= REALTIME_S + 1.5
    for wheel in WHEELS:
        values = wheel_status(data, wheel)
        assert values['steps'] == str(REALTIME_STEPS)
        assert values['late_commands'] == str(REALTIME_STEPS)
        assert values['nonfinite_commands'] == '0'
        # the loop's own wall time since its t0
        assert REALTIME_S - 0.01 <= float(values['wall_time_s']) <= REALTIME_S + 0.05, values


def _window(enc: dict) -> tuple[np.ndarray, np.ndarray]:
    stamps, arrival = np.array(enc['stamp_ns']), np.array(enc['arrival_s'])
    keep = stamps > (REALTIME_STEPS - WINDOW_STEPS) * T_NS
    return stamps[keep], arrival[keep]


def test_realtime_publishes_every_encoder_step_in_order(realtime_run):
    sim, data = realtime_run
    _skip_if_loop_starved(sim, data)
    for wheel in WHEELS:
        stamps, arrival = _window(data['encoders'][wheel])
        assert len(stamps) == WINDOW_STEPS, f'{wheel}: {len(stamps)} encoder messages at the end'
        assert np.all(np.diff(stamps) == T_NS)        # consecutive steps, none lost
        # The arrival rate is a wall-clock figure (scripts/bench_realtime.py measures it): a
        # stall and its catch-up burst once gave 4608 Hz over this window under load, with
        # every step there and in order. Order and completeness are what is asserted here.
        assert np.all(np.diff(arrival) >= 0)


def test_realtime_ticks_follow_the_wall_clock(realtime_run):
    # Catches a stall that the no-drift deadlines then replay back to back (found here: the
    # first plant.step() loaded the numba kernel inside the loop, tick lateness p99 ~0.3 s; now
    # warmed up before t0).
    sim, data = realtime_run
    _skip_if_loop_starved(sim, data)
    done = _log_lines(sim)[1]
    p99_us = float(re.search(r'tick lateness p50 \d+ us, p99 (\d+) us', done).group(1))
    assert p99_us < 30_000, f'tick lateness p99 {p99_us / 1e3:.0f} ms'

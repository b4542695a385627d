"""The controller node as a real process (issue 4, "Nodes"; topics: docs/topics.md).

Each test starts controller_node from the install space in the namespace /rear_left and a
stand-in simulator and reference generator (tests/helpers/rgiwm_controller_probe.py) through
scripts/env.sh, inside the private network namespace of scripts/test.sh, with a time-out on
every wait, and ends them with SIGINT.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[4] / 'tests' / 'helpers'))

from rgiwm_nodetest import (CONTROLLER_FILE, HELPERS, Processes, edited_params,
                            executable, read_json, require_confined, wait_exit)

from rgiwm_control.core import ControllerCore
from rgiwm_control.design import load_controller_params
from rgiwm_control.reference import Trajectory

WHEEL = 'rear_left'
T_NS = 1_000_000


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


def run_controller(tmp_path: Path, procs: Processes, method: str, probe_args=(),
                   timeout_s: float = 40.0):
    """controller_node (/rear_left, ``method``) against the probe; (controller end, data).
    One controller state per message (``recorder_batch_steps`` 1): the probe reads the states
    before the controller is stopped, so a partial batch would come after it (the batches and
    the stop: tests/test_controller_stop_batches.py)."""
    out = tmp_path / 'probe.json'
    ctrl = procs.start([executable('rgiwm_control', 'controller_node'), '--ros-args',
                        '-r', f'__ns:=/{WHEEL}', '-p', f'params_file:={CONTROLLER_FILE}',
                        '-p', f'method:={method}', '-p', 'recorder_batch_steps:=1'])
    probe = procs.start(['python', HELPERS / 'rgiwm_controller_probe.py', '--out', out,
                         '--wheel', WHEEL, *probe_args])
    wait_exit(procs, probe, timeout_s, 'rgiwm_controller_probe')
    end = procs.stop(ctrl)
    assert end.returncode == 0 and not end.killed, f'controller did not end cleanly:\n{end.stderr}'
    return end, read_json(out, 'rgiwm_controller_probe')


def by_stamp(items: list[dict]) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    for item in items:
        out.setdefault(item['stamp_ns'], []).append(item)
    return out


def test_proposed_one_command_per_encoder_message_and_zero_for_nan(tmp_path, procs):
    steps, nan_at = 200, 120
    ctrl, data = run_controller(tmp_path, procs, 'proposed', [
        '--joint', f'{WHEEL}_joint_torque', '--points', '0:0', '10:64',
        '--steps', str(steps), '--nan-at', str(nan_at)])
    assert data['attempts'][-1]['armed'], data['attempts']
    assert data['missing_answer'] is None, f'no command for stamp {data["missing_answer"]} ns'
    sent = data['sent']['stamp_ns']
    assert sent == [k * T_NS for k in range(steps)]
    # exactly one command per encoder message, stamped with its stamp, in order
    assert [c['stamp_ns'] for c in data['commands']] == sent
    assert all(c['name'] == [f'{WHEEL}_motor'] and len(c['effort']) == 1
               for c in data['commands'])
    effort = {c['stamp_ns']: c['effort'][0] for c in data['commands']}
    assert all(math.isfinite(v) for v in effort.values())
    # NaN in an encoder message: zero torque, and no controller state for it
    assert effort[nan_at * T_NS] == 0.0
    assert 'zero torque commanded' in ctrl.stderr
    states = data['states']
    assert [s['stamp_ns'] for s in states] == [t for t in sent if t != nan_at * T_NS]
    assert [s['step'] for s in states] == list(range(steps - 1))
    assert all(s['method'] == 'proposed' and s['frame_id'] == WHEEL for s in states)
    for s in states:
        assert s['motor_torque_command_nm'] == effort[s['stamp_ns']]
        assert s['reference_nm'] == pytest.approx(6.4 * s['stamp_ns'] * 1e-9, abs=1e-12)
    # the commands are the controller core's on the same inputs (the NaN sample rejected, the
    # law bridged over it), bit for bit
    for t_ns, (_thm, _thl), torque_nm in core_answers('proposed', data, [0.0, 10.0], [0.0, 64.0]):
        assert effort[t_ns] == torque_nm, t_ns
    assert any(v != 0.0 for t, v in effort.items() if t > nan_at * T_NS)


def core_answers(method: str, data: dict, times_s, values_nm):
    """(stamp, angles, torque) of ControllerCore fed what the probe sent, in order."""
    core = ControllerCore(load_controller_params(CONTROLLER_FILE, overrides={'method': method}),
                          WHEEL)
    core.set_reference(Trajectory(times_s, values_nm), 0)
    names = [f'{WHEEL}_motor', f'{WHEEL}_wheel']
    return [(t_ns, pos, core.on_sample(t_ns, names, pos)[0])
            for t_ns, pos in zip(data['sent']['stamp_ns'], data['sent']['position'])]


def test_sample_stamped_years_ahead_gets_zero_and_control_goes_on(tmp_path, procs):
    # Issue 9 sec. 3: one encoder message stamped ~30 years ahead after step 100. It used to
    # be answered with -92.8 N m and to lock the controller out for the rest of the run.
    steps, bogus_at = 200, 100
    ctrl, data = run_controller(tmp_path, procs, 'proposed', [
        '--joint', f'{WHEEL}_joint_torque', '--points', '0:0', '10:64',
        '--steps', str(steps), '--bogus-at', str(bogus_at)])
    assert data['missing_answer'] is None, f'no command for stamp {data["missing_answer"]} ns'
    sent = data['sent']['stamp_ns']
    bogus_ns = sent[bogus_at + 1]
    assert bogus_ns == 30 * 365 * 86400 * 10**9 and len(sent) == steps + 1   # ~30 years
    # one answer per message, each stamped with the stamp of the sample it answers
    assert [c['stamp_ns'] for c in data['commands']] == sent
    effort = {c['stamp_ns']: c['effort'][0] for c in data['commands']}
    assert effort[bogus_ns] == 0.0
    assert 'zero torque commanded: stamp_gap' in ctrl.stderr
    # every later sample controlled: a state for each, and the same commands as without the
    # bogus sample
    states = [s['stamp_ns'] for s in data['states']]
    assert states == [t for t in sent if t != bogus_ns]
    clean = {t: tm for t, _, tm in core_answers('proposed', {'sent': {
        'stamp_ns': [t for t in sent if t != bogus_ns],
        'position': [p for t, p in zip(sent, data['sent']['position']) if t != bogus_ns]}},
        [0.0, 10.0], [0.0, 64.0])}
    assert all(effort[t] == clean[t] for t in clean)
    assert any(effort[t] != 0.0 for t in clean if t > bogus_at * T_NS)


def test_raw_samples_foreign_layout_odd_stamp_and_garbage(tmp_path, procs):
    # Issue 13: the controller takes its encoder samples raw. A sample the fixed codec refuses
    # (names reversed, a frame id) is read by rclpy's deserializer and controlled like any
    # other; a stamp in a non-canonical form (sec - 1, nanosec + 1e9) is the same instant to
    # the core and is answered with the stamp as it came (command and state); bytes that are
    # no JointState are counted and logged, nothing answered, and control goes on.
    steps, foreign_at, odd_at, garbage_at = 120, 40, 60, 80
    ctrl, data = run_controller(tmp_path, procs, 'proposed', [
        '--joint', f'{WHEEL}_joint_torque', '--points', '0:0', '10:64', '--steps', str(steps),
        '--foreign-at', str(foreign_at), '--odd-stamp-at', str(odd_at),
        '--garbage-at', str(garbage_at)])
    assert data['missing_answer'] is None, f'no command for stamp {data["missing_answer"]} ns'
    assert data['garbage_sent'] == 1
    sent = data['sent']['stamp_ns']
    assert sent == [k * T_NS for k in range(steps)]
    # one answer per readable sample, in order; the garbage got none
    assert [c['stamp_ns'] for c in data['commands']] == sent
    # every command the core's on the same samples, bit for bit (the foreign one included)
    effort = {c['stamp_ns']: c['effort'][0] for c in data['commands']}
    for t_ns, _, torque_nm in core_answers('proposed', data, [0.0, 10.0], [0.0, 64.0]):
        assert effort[t_ns] == torque_nm, t_ns
    assert [s['stamp_ns'] for s in data['states']] == sent
    assert [s['step'] for s in data['states']] == list(range(steps))
    # the stamps as they came: canonical everywhere but at odd_at
    odd = [-1, odd_at * T_NS + 1_000_000_000]
    for items in (data['commands'], data['states']):
        assert [x['sec_nanosec'] for x in items] == [
            odd if k == odd_at else [0, k * T_NS] for k in range(steps)]
    assert 'unreadable encoder sample' in ctrl.stderr and '(1 so far)' in ctrl.stderr
    # the odd stamp is still the codec's layout (read fast; only its answer is restamped)
    assert (f'{WHEEL}: encoder samples read: {steps - 1} fast, 1 general, 1 unreadable'
            in ctrl.stderr), ctrl.stderr
    assert 'Traceback' not in ctrl.stderr


def test_conventional_passes_the_ramp_through(tmp_path, procs):
    steps = 300
    _, data = run_controller(tmp_path, procs, 'conventional', [
        '--joint', f'{WHEEL}_motor_torque', '--points', '0:0', '10:70', '--steps', str(steps)])
    assert data['attempts'][-1]['armed'], data['attempts']
    assert [c['stamp_ns'] for c in data['commands']] == [k * T_NS for k in range(steps)]
    for c in data['commands']:
        assert c['effort'][0] == pytest.approx(7.0 * c['stamp_ns'] * 1e-9, rel=0, abs=1e-12)
    states = by_stamp(data['states'])
    assert all(len(v) == 1 and v[0]['method'] == 'conventional' for v in states.values())
    assert all(v[0]['reference_nm'] == v[0]['motor_torque_command_nm'] for v in states.values())


def test_reference_for_the_wrong_quantity_leaves_it_unarmed(tmp_path, procs):
    # A motor-torque reference to a joint-torque controller is ignored: no encoder subscription.
    # Then the right one arms it (so the first wait could have seen a subscription).
    ctrl, data = run_controller(tmp_path, procs, 'proposed', [
        '--joint', f'{WHEEL}_motor_torque', '--joint', f'{WHEEL}_joint_torque',
        '--arm-timeout-s', '2', '--steps', '20'])
    wrong, right = data['attempts']
    assert wrong['joint'] == f'{WHEEL}_motor_torque' and not wrong['armed'], data['attempts']
    assert wrong['waited_s'] >= 2.0
    assert right['joint'] == f'{WHEEL}_joint_torque' and right['armed'], data['attempts']
    assert 'ignored' in ctrl.stderr and f'{WHEEL}_joint_torque' in ctrl.stderr
    assert [c['stamp_ns'] for c in data['commands']] == [k * T_NS for k in range(20)]


@pytest.mark.parametrize('edit, field, why', [
    (lambda d: d['controller'].update(p_gain_nm_per_radps=10.0),
     'controller.p_gain_nm_per_radps', 'unknown parameter'),
    (lambda d: d['controller'].update(nominal_motor_inertia_kgm2=-0.3),
     'controller.nominal_motor_inertia_kgm2', '> 0'),
    (lambda d: d['node'].update(recorder_batch_steps=101), 'node.recorder_batch_steps',
     '<= 100'),
], ids=['unknown key', 'negative inertia', 'batch of 101'])
def test_bad_controller_file_stops_the_node_naming_the_field(tmp_path, procs, edit, field, why):
    params = edited_params(CONTROLLER_FILE, tmp_path / 'controller.yaml', 'rgiwm_controller',
                           edit)
    ctrl = procs.start([executable('rgiwm_control', 'controller_node'), '--ros-args',
                        '-r', f'__ns:=/{WHEEL}', '-p', f'params_file:={params}'])
    end = wait_exit(procs, ctrl, 20.0, 'controller_node with a bad parameter file')
    assert end.returncode == 2, end.stderr
    line = next((x for x in end.stderr.splitlines() if x.startswith('error:')), '')
    assert f'{field}:' in line and why in line, end.stderr
    assert 'Traceback' not in end.stderr

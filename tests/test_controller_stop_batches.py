"""A controller stopped by SIGINT in the middle of a run leaves every answered sample's state in
the bag (issue 13: the controller states go out in batches of ``recorder_batch_steps``).

The recorder records /rear_left/motor_torque_command and /rear_left/controller_state; the
controller (batches of 10, ``expected_recorders`` 1: it arms only once the recorder listens)
answers the stand-in simulator (tests/helpers/rgiwm_controller_probe.py), which pauses after
the answer of sample 123 (124 answered samples: 12 full batches and 4 states pending). The
controller gets SIGINT then, the probe after it, the recorder last (the launcher's stop order).
In the bag: the state of every answered sample, exactly once, in stamp order, steps 0..123
consecutive, in 13 messages of which only the last is shorter. Order and completeness only; no
timing.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from rgiwm_common.contract import samples_of
from rgiwm_nodetest import (CONTROLLER_FILE, HELPERS, Processes, executable, read_json,
                            require_confined, wait_for_file)

WHEEL = 'rear_left'
T_NS = 1_000_000
BATCH = 10
PAUSE_AT = 123          # the last answered sample before the stop: 124 answers, 124 % 10 = 4


@pytest.fixture(autouse=True, scope='module')
def _confined() -> None:
    require_confined()


def _read_bag(bag: Path) -> dict:
    from rosbags.highlevel import AnyReader
    out = {'commands': [], 'states': [], 'state_messages': []}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            m = reader.deserialize(raw, conn.msgtype)
            if conn.topic.endswith('/motor_torque_command'):
                out['commands'].append(m.header.stamp.sec * 1_000_000_000
                                       + m.header.stamp.nanosec)
            elif conn.topic.endswith('/controller_state'):
                out['state_messages'].append(len(m.samples))
                out['states'] += [(s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec,
                                   s.step, s.header.frame_id) for s in samples_of(m)]
    return out


def test_sigint_mid_run_publishes_the_partial_batch_before_the_controller_exits(tmp_path):
    procs = Processes()
    bag = tmp_path / 'bag'
    pause = tmp_path / 'paused'
    out = tmp_path / 'probe.json'
    try:
        rec = procs.start([executable('rgiwm_bags', 'recorder'), '-o', bag, '--topics',
                           f'/{WHEEL}/motor_torque_command', f'/{WHEEL}/controller_state'])
        ctrl = procs.start([executable('rgiwm_control', 'controller_node'), '--ros-args',
                            '-r', f'__ns:=/{WHEEL}', '-p', f'params_file:={CONTROLLER_FILE}',
                            '-p', 'method:=proposed', '-p', 'expected_recorders:=1',
                            '-p', f'recorder_batch_steps:={BATCH}'])
        probe = procs.start(['python', HELPERS / 'rgiwm_controller_probe.py', '--out', out,
                             '--wheel', WHEEL, '--joint', f'{WHEEL}_joint_torque',
                             '--points', '0:0', '10:64', '--steps', '100000',
                             '--arm-timeout-s', '60', '--answer-timeout-s', '30',
                             '--pause-at', str(PAUSE_AT), '--pause-file', pause])
        wait_for_file(pause, [rec, ctrl, probe], 120.0, 'the probe pausing mid-run')
        ctrl_end = procs.stop(ctrl, timeout_s=30.0)     # SIGINT mid-run
        assert ctrl_end.returncode == 0 and not ctrl_end.killed, ctrl_end.stderr[-3000:]
        probe_end = procs.stop(probe, timeout_s=30.0)
        assert probe_end.returncode == 0, probe_end.stderr[-3000:]
        rec_end = procs.stop(rec, timeout_s=60.0)       # the recorder last
        assert rec_end.returncode == 0 and not rec_end.killed, rec_end.stderr[-3000:]
    finally:
        procs.stop_all()
    data = read_json(out, 'rgiwm_controller_probe')
    assert data['missing_answer'] is None
    answered = [k * T_NS for k in range(PAUSE_AT + 1)]
    assert data['sent']['stamp_ns'] == answered
    got = _read_bag(bag)
    # every sample answered, then the zero torque of the stop (1 ns after the last answer)
    assert got['commands'] == [*answered, answered[-1] + 1]
    # the state of every answered sample, once, in order, consecutive steps
    assert [s[0] for s in got['states']] == answered
    assert [s[1] for s in got['states']] == list(range(PAUSE_AT + 1))
    assert {s[2] for s in got['states']} == {WHEEL}
    # batches of 10, the partial one last (it went out on SIGINT: 124 = 12 * 10 + 4)
    assert got['state_messages'] == [BATCH] * ((PAUSE_AT + 1) // BATCH) + [(PAUSE_AT + 1) % BATCH]
    # the recorder counts the samples (run.yaml, and its last lines)
    import yaml
    run = yaml.safe_load((bag / 'run.yaml').read_text(encoding='utf-8'))
    n = len(got['state_messages'])
    assert run['topics'][f'/{WHEEL}/controller_state'] == {
        'type': 'rgiwm_interfaces/msg/WheelControllerStateArray', 'latched': False,
        'received': n, 'written': n, 'samples': PAUSE_AT + 1}
    assert (f'/{WHEEL}/controller_state: received {n}, written {n} ({PAUSE_AT + 1} samples)'
            in rec_end.stderr), rec_end.stderr[-2000:]

"""The whole node graph as processes, closed loop (issue 4, acceptance: "one short closed-loop
run of the whole graph as processes").

reference_node, one controller_node per rear wheel (proposed method), sim_node in lockstep for
0.5 s of simulation time, and a recorder probe (tests/helpers/rgiwm_sim_probe.py --respond none)
that the simulator waits for (expected_recorders:=1). The graph is run twice, concurrently on two
ROS domains: lockstep makes the two runs bit-identical.
"""

from __future__ import annotations

import pytest
from rgiwm_nodetest import (CONTROLLER_FILE, HELPERS, PLANT_FILE, SCENARIO_FILE, Processes,
                            executable, read_json, wait_exit, wait_for_file)

WHEELS = ('rear_left', 'rear_right')
DURATION_S = 0.5
STEPS = 500
T_NS = 1_000_000
GAP = 0   # WheelGroundTruth.CONTACT_GAP


def start_graph(tmp, procs: Processes, domain_id: int, method: str = 'proposed') -> dict:
    """Start one graph on ROS domain ``domain_id``; returns its processes by name."""
    def on_domain(argv):
        return procs.start(['env', f'ROS_DOMAIN_ID={domain_id}', *argv])

    graph = {'probe': on_domain([
        'python', HELPERS / 'rgiwm_sim_probe.py', '--respond', 'none',
        '--out', tmp / 'probe.json', '--ready-file', tmp / 'probe.ready',
        '--until-steps', str(STEPS), '--record', 'truth,commands,vehicle,encoders,collisions',
        '--max-wall-s', '90'])}
    graph['reference'] = on_domain([
        executable('rgiwm_control', 'reference_node'), '--ros-args',
        '-p', f'params_file:={SCENARIO_FILE}', '-p', f'method:={method}',
        '-p', 'use_sim_time:=true'])
    for wheel in WHEELS:
        graph[wheel] = on_domain([
            executable('rgiwm_control', 'controller_node'), '--ros-args',
            '-r', f'__ns:=/{wheel}', '-p', f'params_file:={CONTROLLER_FILE}',
            '-p', f'method:={method}'])
    wait_for_file(tmp / 'probe.ready', list(graph.values()), 20.0, 'graph start')
    graph['sim'] = on_domain([
        executable('rgiwm_sim', 'sim_node'), '--ros-args',
        '-p', f'params_file:={PLANT_FILE}', '-p', 'mode:=lockstep',
        '-p', f'duration_s:={DURATION_S}', '-p', 'expected_recorders:=1'])
    return graph


def finish_graph(tmp, procs: Processes, graph: dict) -> dict:
    """Wait for the simulator and the probe to end, stop the rest; the probe's data plus every
    node's stderr."""
    sim_end = wait_exit(procs, graph['sim'], 60.0, 'sim_node')
    assert sim_end.returncode == 0 and not sim_end.killed, sim_end.stderr
    wait_exit(procs, graph['probe'], 15.0, 'rgiwm_sim_probe (--until-steps)')
    ends = {name: procs.stop(graph[name]) for name in ('reference', *WHEELS)}
    for name, end in ends.items():
        assert end.returncode == 0 and not end.killed, f'{name}:\n{end.stderr}'
        assert 'error' not in end.stderr.lower(), f'{name}:\n{end.stderr}'
    data = read_json(tmp / 'probe.json', 'rgiwm_sim_probe')
    data['stderr'] = {'sim': sim_end.stderr, **{n: e.stderr for n, e in ends.items()}}
    return data


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """The same graph twice, at the same time on two ROS domains (lockstep: however the two
    compete for the CPU, the results must not differ)."""
    procs = Processes()
    try:
        dirs = [tmp_path_factory.mktemp(f'run{i}') for i in range(2)]
        graphs = [start_graph(d, procs, domain_id) for d, domain_id in zip(dirs, (42, 43))]
        return [finish_graph(d, procs, g) for d, g in zip(dirs, graphs)]
    finally:
        procs.stop_all()


def test_every_step_of_both_wheels_is_closed_by_its_controller(runs):
    data = runs[0]
    for wheel in WHEELS:
        commands = data['commands'][wheel]
        stamps = commands['stamp_ns']
        # one command per encoder message: steps 0..499 drive the run; the answer to the final
        # sample (stamp 0.5 s) may or may not arrive before the probe stops listening
        assert stamps[:STEPS] == [k * T_NS for k in range(STEPS)], wheel
        assert stamps[STEPS:] in ([], [STEPS * T_NS]), wheel
        assert all(len(e) == 1 for e in commands['effort'])
        # ground truth at (k+1) T carries the torque the controller commanded at step k
        truth = data['truth'][wheel]
        assert truth['stamp_ns'] == [k * T_NS for k in range(STEPS + 1)], wheel
        assert truth['motor_torque_nm'][1:] == [e[0] for e in commands['effort'][:STEPS]]
        assert max(abs(e[0]) for e in commands['effort']) > 0.0
    assert f'done: {STEPS} steps' in data['stderr']['sim']
    for wheel in WHEELS:
        assert 'armed' in data['stderr'][wheel], data['stderr'][wheel]


def test_proposed_method_collides_once_per_wheel(runs):
    data = runs[0]
    for wheel in WHEELS:
        contact = data['truth'][wheel]['contact']
        entries = [k for k in range(1, len(contact))
                   if contact[k] != GAP and contact[k] != contact[k - 1]]
        assert len(entries) == 1, (wheel, entries)
        events = [c for c in data['collisions'] if c['wheel'] == wheel]
        assert [(c['index'], c['flank'], c['stamp_ns']) for c in events] == [
            (1, 1, data['truth'][wheel]['stamp_ns'][entries[0]])], events


def test_two_runs_are_bit_identical(runs):
    first, second = runs
    for wheel in WHEELS:
        a, b = first['truth'][wheel], second['truth'][wheel]
        assert len(a['joint_torque_nm']) == STEPS + 1
        assert a['joint_torque_nm'] == b['joint_torque_nm'], wheel     # float64, exactly
        assert a['torsion_angle_rad'] == b['torsion_angle_rad'], wheel
        assert (first['commands'][wheel]['effort'][:STEPS]
                == second['commands'][wheel]['effort'][:STEPS]), wheel
    assert first['vehicle']['speed_mps'] == second['vehicle']['speed_mps']
    assert max(abs(x) for x in first['truth']['rear_left']['joint_torque_nm']) > 0.0

"""The whole node graph as processes, closed loop (issue 4, acceptance: "one short closed-loop
run of the whole graph as processes").

reference_node, one controller_node per rear wheel (proposed method), sim_node in lockstep for
0.5 s of simulation time, and a recorder probe (tests/helpers/rgiwm_sim_probe.py --respond none)
that the simulator and the controllers wait for (expected_recorders:=1, the arming handshake of
docs/topics.md; without it a controller may arm before the probe hears its commands). The graph is run twice, concurrently on two
ROS domains: lockstep makes the two runs bit-identical. Last, the main job scripts/sim.sh end to
end, shortened to 0.5 s.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from rgiwm_sim.plant import load_plant_params
from rgiwm_nodetest import (CONTROLLER_FILE, HELPERS, PLANT_FILE, ROOT, SCENARIO_FILE,
                            Processes, descendants, end_pids, executable, read_json, wait_exit,
                            wait_for_file)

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
        '--until-steps', str(STEPS),
        '--record', 'truth,commands,states,vehicle,encoders,collisions',
        '--max-wall-s', '90'])}
    graph['reference'] = on_domain([
        executable('rgiwm_control', 'reference_node'), '--ros-args',
        '-p', f'params_file:={SCENARIO_FILE}', '-p', f'method:={method}',
        '-p', 'use_sim_time:=true'])
    for wheel in WHEELS:
        graph[wheel] = on_domain([
            executable('rgiwm_control', 'controller_node'), '--ros-args',
            '-r', f'__ns:=/{wheel}', '-p', f'params_file:={CONTROLLER_FILE}',
            '-p', f'method:={method}', '-p', 'expected_recorders:=1'])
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
        # and one controller state per command, the same torque
        states = data['states'][wheel]
        assert states['stamp_ns'] == stamps, wheel
        assert states['step'] == list(range(len(stamps)))
        assert set(states['method']) == {'proposed'}
        assert states['motor_torque_command_nm'] == [e[0] for e in commands['effort']]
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


def _session_logs(bags: Path) -> str:
    """The last lines of every node log of a sim.sh session (for failure messages)."""
    parts = []
    for log in sorted(bags.glob('*/logs/*/*')):
        lines = log.read_text(encoding='utf-8', errors='replace').splitlines()[-4:]
        parts.append(f'--- {log.relative_to(bags)}\n' + '\n'.join(lines))
    return '\n'.join(parts)


def test_main_job_end_to_end(tmp_path):
    # scripts/sim.sh, shortened to 0.5 s: both methods through the whole graph, recorded, then
    # the report. We are already inside test.sh's private namespace, set up and built:
    # RGIWM_IN_NETNS=1 skips sim.sh's own setup.sh and namespace.
    procs = Processes()
    bags = tmp_path / 'bags'
    left: dict[int, bytes] = {}
    try:
        job = procs.start(['env', 'RGIWM_IN_NETNS=1', 'RGIWM_SIM_DOMAIN_ID=44', 'bash',
                           ROOT / 'scripts' / 'sim.sh', '--duration', str(DURATION_S),
                           '--bags-dir', bags])
        try:
            job.wait(timeout=120.0)
        except subprocess.TimeoutExpired:
            left = descendants(job.pid)
            tree = subprocess.run(['ps', '-o', 'pid,ppid,etime,stat,args', '--pid',
                                   ','.join(map(str, [job.pid, *left]))],
                                  capture_output=True, text=True).stdout
            end = procs.stop(job, timeout_s=30.0)
            pytest.fail(f'scripts/sim.sh did not end within 120 s\nstderr:\n{end.stderr[-2000:]}'
                        f'\nlogs:\n{_session_logs(bags)}\nprocesses:\n{tree}')
        end = procs.stop(job)
    finally:
        procs.stop_all()
        # sim.sh's INT trap stops the nodes it tracks, not every child: end what is left
        end_pids(left)
    assert end.returncode == 0 and not end.killed, (end.stderr[-3000:], _session_logs(bags))
    for method in ('conventional', 'proposed'):
        assert f'== {method}: paper_start, {DURATION_S:g} s ==' in end.stderr
    paths = dict(line.split(':', 1) for line in end.stdout.splitlines()[-5:])
    table = Path(paths['table'].split('(')[0].strip())
    assert table.is_file() and table.is_relative_to(bags)
    assert 'comparison' in table.read_text(encoding='utf-8')
    assert Path(paths['figure'].strip()).is_file()
    bag_dirs = [Path(p) for p in paths['bags'].split()]
    assert [p.name.rsplit('_', 1)[1] for p in bag_dirs] == ['conventional', 'proposed']
    for bag in bag_dirs:
        assert list(bag.glob('*.mcap')), f'no MCAP file in {bag}'
    metrics = json.loads((table.parent / 'metrics.json').read_text(encoding='utf-8'))
    runs = {run['method']: run['metrics']['wheels'] for run in metrics['runs']}
    plant = load_plant_params(PLANT_FILE)
    for wheel in WHEELS:
        conventional, proposed = runs['conventional'][wheel], runs['proposed'][wheel]
        # the free-flight contact of the 7 t ramp (issue 3): (6 Jm L / 7)^(1/3) = 0.2111 s,
        # within one control period
        wp = plant.wheel(wheel)
        t_contact_s = (6.0 * wp.motor_inertia_kgm2 * wp.backlash_width_rad / 7.0) ** (1 / 3)
        assert conventional['collisions'][0]['time_s'] == pytest.approx(
            t_contact_s, abs=plant.control_period_s)
        assert conventional['n_collisions'] >= 2          # Fig. 7(d): it hits again
        assert proposed['n_collisions'] == 1
        largest = max(i['peak_joint_torque_nm'] for i in conventional['impacts'])
        assert max(i['peak_joint_torque_nm'] for i in proposed['impacts']) < largest

"""The whole node graph as processes, closed loop (issue 4, acceptance: "one short closed-loop
run of the whole graph as processes").

The graph launcher (rgiwm_launch sim, the one definition of the graph that scripts/sim.sh also
uses) runs the reference generator, one controller per rear wheel (proposed method), the
simulator in lockstep for 0.5 s of simulation time and the recorder; the data come from the
recorder's bag. The graph is run twice, concurrently, each launcher taking a ROS domain of its
own (issue 9: two runs in one network namespace used to see each other's messages, 103 and 109
collisions instead of 1): lockstep makes the two runs bit-identical. Last, the main job
scripts/sim.sh end to end, shortened to 0.5 s.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest
from rgiwm_common.contract import samples_of
from rgiwm_common.plant_params import load_plant_params
from rgiwm_nodetest import (PLANT_FILE, ROOT, Processes, descendants, end_pids, wait_exit)

WHEELS = ('rear_left', 'rear_right')
DURATION_S = 0.5
STEPS = 500
T_NS = 1_000_000
GAP = 0   # WheelGroundTruth.CONTACT_GAP


def start_graph(tmp, procs: Processes, method: str = 'proposed'):
    """One run of the launcher (domain allocated by the launcher)."""
    return procs.start(['rgiwm_launch', 'sim', '--method', method,
                        '--duration', str(DURATION_S), '--bag', tmp / 'bag',
                        '--log-dir', tmp / 'logs'])


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def bag_data(bag: Path) -> dict:
    """The run as the tests below read it, from the recorder's bag (arrival order per topic)."""
    from rosbags.highlevel import AnyReader
    data = {'truth': {w: {'stamp_ns': [], 'motor_torque_nm': [], 'contact': [],
                          'joint_torque_nm': [], 'torsion_angle_rad': []} for w in WHEELS},
            'commands': {w: {'stamp_ns': [], 'effort': []} for w in WHEELS},
            'states': {w: {'stamp_ns': [], 'step': [], 'method': [],
                           'motor_torque_command_nm': []} for w in WHEELS},
            'vehicle': {'speed_mps': []}, 'collisions': []}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            m = reader.deserialize(raw, conn.msgtype)
            wheel, _, leaf = conn.topic.strip('/').partition('/')
            if leaf == 'ground_truth':   # batches of samples (docs/topics.md)
                t = data['truth'][wheel]
                data.setdefault('truth_messages', {}).setdefault(wheel, 0)
                data['truth_messages'][wheel] += 1
                for x in samples_of(m):
                    t['stamp_ns'].append(_stamp_ns(x.header))
                    for key in ('motor_torque_nm', 'contact', 'joint_torque_nm',
                                'torsion_angle_rad'):
                        t[key].append(getattr(x, key))
            elif leaf == 'motor_torque_command':
                data['commands'][wheel]['stamp_ns'].append(_stamp_ns(m.header))
                data['commands'][wheel]['effort'].append(list(m.effort))
            elif leaf == 'controller_state':
                s = data['states'][wheel]
                for x in samples_of(m):
                    s['stamp_ns'].append(_stamp_ns(x.header))
                    for key in ('step', 'method', 'motor_torque_command_nm'):
                        s[key].append(getattr(x, key))
            elif conn.topic == '/vehicle/velocity':
                data['vehicle']['speed_mps'].append(m.twist.linear.x)
            elif conn.topic == '/gear_collisions':
                data['collisions'].append({'wheel': m.wheel, 'index': m.index, 'flank': m.flank,
                                           'stamp_ns': _stamp_ns(m.header)})
    return data


def finish_graph(tmp, procs: Processes, job) -> dict:
    """Wait for the launcher to end (exit 0); the bag's data plus every process's log and the
    launcher's stderr."""
    end = wait_exit(procs, job, 240.0, 'rgiwm_launch sim')
    assert end.returncode == 0 and not end.killed, end.stderr
    logs = {p.stem: p.read_text(encoding='utf-8') for p in (tmp / 'logs').glob('*.log')}
    for name, text in logs.items():
        if name != 'sim':
            assert 'error' not in text.lower(), f'{name}:\n{text}'
    data = bag_data(tmp / 'bag')
    data['stderr'] = logs
    data['launcher'] = end.stderr
    return data


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """The same graph twice, at the same time, each launcher on a domain of its own (lockstep:
    however the two compete for the CPU, the results must not differ)."""
    procs = Processes()
    try:
        dirs = [tmp_path_factory.mktemp(f'run{i}') for i in range(2)]
        jobs = [start_graph(d, procs) for d in dirs]
        return [finish_graph(d, procs, j) for d, j in zip(dirs, jobs)]
    finally:
        procs.stop_all()


def test_concurrent_runs_take_different_domains(runs):
    domains = [int(re.search(r'\[launch\] ROS domain (\d+) \(allocated', r['launcher'])[1])
               for r in runs]
    assert domains[0] != domains[1], domains
    for run in runs:
        for wheel in WHEELS:
            assert [c['index'] for c in run['collisions'] if c['wheel'] == wheel] == [1], wheel


def test_every_step_of_both_wheels_is_closed_by_its_controller(runs):
    data = runs[0]
    for wheel in WHEELS:
        commands = data['commands'][wheel]
        stamps = commands['stamp_ns']
        # one command per encoder message: steps 0..499 drive the run; the answer to the final
        # sample (stamp 0.5 s) may or may not arrive before the simulator ends; last of all the
        # controller's zero torque on stopping, stamped 1 ns after its last answer
        assert stamps[:STEPS] == [k * T_NS for k in range(STEPS)], wheel
        assert stamps[STEPS:] in ([(STEPS - 1) * T_NS + 1], [STEPS * T_NS, STEPS * T_NS + 1]), \
            wheel
        assert commands['effort'][-1] == [0.0], wheel
        assert all(len(e) == 1 for e in commands['effort'])
        stamps = stamps[:-1]   # the answers: one state each
        # ground truth at (k+1) T carries the torque the controller commanded at step k
        truth = data['truth'][wheel]
        assert truth['stamp_ns'] == [k * T_NS for k in range(STEPS + 1)], wheel
        # in batches of recorder_batch_steps (10, config/plant.yaml), the last one shorter
        assert data['truth_messages'][wheel] == -(-(STEPS + 1) // 10), wheel
        assert truth['motor_torque_nm'][1:] == [e[0] for e in commands['effort'][:STEPS]]
        assert max(abs(e[0]) for e in commands['effort']) > 0.0
        # and one controller state per command, the same torque
        states = data['states'][wheel]
        assert states['stamp_ns'] == stamps, wheel
        assert states['step'] == list(range(len(stamps)))
        assert set(states['method']) == {'proposed'}
        assert states['motor_torque_command_nm'] == [e[0] for e in commands['effort'][:-1]]
    assert f'done: {STEPS} steps' in data['stderr']['sim']
    for wheel in WHEELS:
        assert 'armed' in data['stderr'][f'controller_{wheel}'], data['stderr']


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
        job = procs.start(['env', 'RGIWM_IN_NETNS=1', 'bash',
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
    # The two methods ran at the same time, each on a domain of its own: both launchers had
    # their domain before either recorder closed its bag.
    lines = end.stderr.splitlines()
    # 'in', not startswith: the two launchers share sim.sh's stderr, and a line of one could
    # land behind an unfinished line of the other. Once in a full suite (session 5) the line
    # was not found at the start of any line; cause not known: the message now shows stderr.
    domain_at = {m: next((i for i, x in enumerate(lines) if f'[{m}] [launch] ROS domain' in x),
                         None) for m in ('conventional', 'proposed')}
    assert None not in domain_at.values(), (domain_at, end.stderr[-4000:])
    closed_at = [i for i, x in enumerate(lines) if '] recorder: closed' in x]
    assert len(closed_at) >= 2 and max(domain_at.values()) < min(closed_at), end.stderr[-3000:]
    domains = {m: int(re.search(r'ROS domain (\d+)', lines[i])[1]) for m, i in domain_at.items()}
    assert domains['conventional'] != domains['proposed'], domains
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

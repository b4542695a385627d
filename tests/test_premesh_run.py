"""The pre-meshing start (issue 12) through the whole node graph: scripts/sim.sh with the
experiment scenario and plant (teeth in the middle of the gap), shortened to 3 s, both methods;
the bag's controller states and ground truth, and the report's pre-meshing lines. Then a
pre-meshing that times out: zero torque, the fault in the log, a failing exit code."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import pytest
from rgiwm_bags.premesh_data import PHASE_FAULT, PHASE_HOLD, PHASE_PRE_MESH, PHASE_REFERENCE
from rgiwm_common.contract import samples_of
from rgiwm_control.reference import load_scenario
from rgiwm_nodetest import ROOT, Processes, descendants, edited_params, end_pids
from rgiwm_common.plant_params import load_plant_params

WHEELS = ('rear_left', 'rear_right')
CONFIG = ROOT / 'ros_ws' / 'src'
SCENARIO = CONFIG / 'rgiwm_control' / 'config' / 'experiment.yaml'
PLANT = CONFIG / 'rgiwm_sim' / 'config' / 'plant_experiment.yaml'
CONTACT_NEGATIVE = 2   # WheelGroundTruth.CONTACT_NEGATIVE


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _sim_sh(tmp: Path, *args, domain: int, timeout_s: float = 400.0):
    procs = Processes()
    bags = tmp / 'bags'
    left: dict[int, bytes] = {}
    try:
        job = procs.start(['env', 'RGIWM_IN_NETNS=1', f'RGIWM_SIM_DOMAIN_ID={domain}', 'bash',
                           ROOT / 'scripts' / 'sim.sh', *args, '--bags-dir', bags])
        try:
            job.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            left = descendants(job.pid)
            end = procs.stop(job, timeout_s=30.0)
            pytest.fail(f'scripts/sim.sh did not end within {timeout_s:g} s\n'
                        f'{end.stderr[-2000:]}')
        end = procs.stop(job)
    finally:
        procs.stop_all()
        end_pids(left)
    return end, bags


def _read(bag: Path) -> dict:
    from rosbags.highlevel import AnyReader
    out = {w: {'state': [], 'truth': []} for w in WHEELS}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections
                 if c.topic.rsplit('/', 1)[-1] in ('controller_state', 'ground_truth')]
        for conn, _, raw in reader.messages(connections=conns):
            wheel, _, leaf = conn.topic.strip('/').partition('/')
            # both topics carry batches of samples (docs/topics.md)
            for m in samples_of(reader.deserialize(raw, conn.msgtype)):
                if leaf == 'controller_state':
                    out[wheel]['state'].append((_stamp_ns(m.header), m.phase,
                                                m.motor_torque_command_nm,
                                                m.mesh_detected_time_s,
                                                m.torsion_angle_at_mesh_rad,
                                                m.torsion_angle_measured_rad, m.reference_time_s))
                else:
                    out[wheel]['truth'].append((_stamp_ns(m.header), m.contact,
                                                m.torsion_angle_rad))
    for w in WHEELS:
        out[w]['state'].sort()
        out[w]['truth'].sort()
    return out


def test_experiment_run_meshes_on_the_negative_flank_then_runs_the_ramps(tmp_path):
    end, bags = _sim_sh(tmp_path, '--scenario', SCENARIO, '--plant', PLANT, '--duration', '3',
                        domain=46)
    assert end.returncode == 0, end.stderr[-3000:]
    cfg = load_scenario(SCENARIO).pre_mesh
    half = 0.5 * load_plant_params(PLANT).wheel('rear_left').backlash_width_rad
    paths = dict(line.split(':', 1) for line in end.stdout.splitlines()[-5:])
    bag_dirs = [Path(p) for p in paths['bags'].split()]
    assert [p.name.rsplit('_', 1)[1] for p in bag_dirs] == ['conventional', 'proposed']
    report = Path(paths['table'].split('(')[0].strip()).read_text(encoding='utf-8')
    for bag in bag_dirs:
        data = _read(bag)
        for wheel in WHEELS:
            states, truth = data[wheel]['state'], data[wheel]['truth']
            phases = [s[1] for s in states]
            # the order of the phases: pre_mesh from the first step, hold, reference to the end
            k_hold = phases.index(PHASE_HOLD)
            k_ref = phases.index(PHASE_REFERENCE)
            assert set(phases[:k_hold]) == {PHASE_PRE_MESH} and k_hold > 0
            assert set(phases[k_hold:k_ref]) == {PHASE_HOLD}
            assert set(phases[k_ref:]) == {PHASE_REFERENCE} and PHASE_FAULT not in phases
            detected_s, dtheta_det = states[k_hold][3], states[k_hold][4]
            # the detection: the stamp of the first hold step, within the timeout, at the flank
            assert detected_s == pytest.approx(states[k_hold][0] * 1e-9, abs=1e-9)
            assert detected_s < cfg.timeout_s
            assert dtheta_det == states[k_hold][5] <= -half + cfg.tolerance_rad
            assert all(math.isnan(s[3]) for s in states[:k_hold])
            # the reference's t = 0 is detection + hold_s
            assert states[k_ref][0] == states[k_hold][0] + round(cfg.hold_s * 1e9)
            assert states[k_ref][6] == 0.0
            # never beyond the limit during the phase
            assert max(abs(s[2]) for s in states[:k_ref]) <= cfg.max_abs_torque_nm
            # ground truth: in contact on the coast flank when the reference starts
            by_stamp = {t[0]: t for t in truth}
            at_start = by_stamp[states[k_ref][0]]
            assert at_start[1] == CONTACT_NEGATIVE and at_start[2] < -half
            # and the ramp then crosses to the driving flank (the reference is applied)
            assert truth[-1][2] > half
        # the report names the phase, per wheel
        section = report.split(f'== {bag.name.rsplit("_", 1)[1]}: ')[1].split('\n== ')[0]
        for wheel in WHEELS:
            line = next(ln for ln in section.splitlines()
                        if ln.startswith(f'  {wheel}: pre-mesh detected at'))
            assert line.endswith('(negative flank)'), line


def test_a_pre_meshing_timeout_commands_zero_and_fails_the_run(tmp_path):
    # 20 ms timeout: the teeth need ~0.15 s from the middle of the gap to the flank.
    scen = edited_params(SCENARIO, tmp_path / 'timeout.yaml', 'rgiwm_reference',
                         lambda p: p['scenario']['pre_mesh'].update(timeout_s=0.02))
    end, bags = _sim_sh(tmp_path, '--scenario', scen, '--plant', PLANT, '--duration', '0.3',
                        '--methods', 'conventional', domain=47)
    assert end.returncode == 4, end.stderr[-3000:]
    assert 'controller' in end.stderr and 'exit code 8' in end.stderr, end.stderr[-3000:]
    bag = next(p for p in bags.iterdir() if p.name.endswith('_conventional'))
    for wheel in WHEELS:
        states = _read(bag)[wheel]['state']
        phases = [s[1] for s in states]
        k_fault = phases.index(PHASE_FAULT)
        assert set(phases[k_fault:]) == {PHASE_FAULT}
        assert states[k_fault][0] == round(0.02 * 1e9)
        assert all(s[2] == 0.0 for s in states[k_fault:])
        assert all(s[2] != 0.0 for s in states[:k_fault])
    logs = '\n'.join(p.read_text(encoding='utf-8', errors='replace')
                     for p in bags.glob('*/logs/conventional/*'))
    assert 'pre-mesh FAULT: no contact on the negative flank within timeout_s = 0.02 s' in logs

"""The pre-meshing start (rgiwm_control.premesh through ControllerCore), in-process, in closed
loop with the plant core: 1 ms lockstep as the simulator node runs it (sample at t_k, command
held over [t_k, t_k + T]), 20-bit encoders, optional white noise added here on both angles."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from rgiwm_common import ParameterError
from rgiwm_control.core import ControllerCore
from rgiwm_control.design import ControllerParams
from rgiwm_control.premesh import (PHASE_FAULT, PHASE_HOLD, PHASE_PRE_MESH, PHASE_REFERENCE,
                                   REFERENCE_ONSET_S, PreMesh, PreMeshConfig, onset_time_s)
from rgiwm_control.reference import (Profile, Trajectory, load_scenario,
                                     scenario_from_mapping)
from rgiwm_common.plant_params import PlantParams, WheelParams
from rgiwm_sim.plant import Plant

from pathlib import Path

CONFIG = Path(__file__).resolve().parents[1] / 'config'
PERIOD_NS = 1_000_000
ON = PreMeshConfig(enabled=True)
HALF_GAP_RAD = 0.5 * WheelParams().backlash_width_rad


def closed_loop(method: str, gap: float, n_steps: int, cfg: PreMeshConfig | None = ON,
                noise_rad: float = 0.0, params: ControllerParams | None = None,
                profile: Profile | None = None, seed: int = 1):
    """Both wheels, ``n_steps`` periods from rest with the teeth at ``gap`` (units of L/2).
    Returns (cores, per-step records of wheel 0: phase, command [N m], true dtheta [rad],
    true joint torque [N m], stamp [ns])."""
    pp = PlantParams(wheels=(dataclasses.replace(WheelParams(), initial_gap_position=gap),) * 2)
    plant = Plant(pp)
    cp = dataclasses.replace(params or ControllerParams(), method=method)
    cores = [ControllerCore(cp, w, pre_mesh=cfg) for w in pp.wheel_names]
    prof = profile or Profile(final_nm=64.0 if method == 'proposed' else 70.0, ramp_time_s=10.0)
    for c in cores:
        c.set_reference(Trajectory.from_profile(prof), 0)
    rng = np.random.default_rng(seed)
    rec = {k: [] for k in ('phase', 'tm', 'dtheta', 'ts', 'stamp')}
    tms = np.zeros((n_steps, len(cores)))
    for k in range(n_steps):
        m, l_ = plant.encoder_angles_rad()
        tq = []
        for i, c in enumerate(cores):
            thm, thl = m[i], l_[i]
            if noise_rad:
                thm += noise_rad * rng.standard_normal()
                thl += noise_rad * rng.standard_normal()
            t, _, fault = c.on_sample(k * PERIOD_NS, [c.motor_joint, c.load_joint], [thm, thl])
            assert fault is None
            tq.append(t)
        tms[k] = tq
        rec['phase'].append(cores[0].phase)
        rec['tm'].append(tq[0])
        rec['dtheta'].append(float(plant.torsion_angle_rad()[0]))
        rec['ts'].append(float(plant.joint_torque_nm()[0]))
        rec['stamp'].append(k * PERIOD_NS)
        plant.step(tq)
    out = {k: np.array(v) for k, v in rec.items()}
    out['tm_all'] = tms
    return cores, out


@pytest.mark.parametrize('method', ['proposed', 'conventional'])
@pytest.mark.parametrize('gap', [0.0, 1.0, -1.0])
def test_meshing_on_the_negative_flank_within_the_timeout(method, gap):
    # From the middle of the gap (the experiment plant), from the driving flank (the worst
    # case: the whole gap to cross) and from the coast flank (the paper's start: at once).
    cores, rec = closed_loop(method, gap, 1200)
    for core in cores:
        pm = core.premesh
        assert pm.detected_ns is not None and pm.detected_ns < ON.timeout_s * 1e9
        assert pm.detected_dtheta_rad <= -HALF_GAP_RAD + ON.tolerance_rad
        assert pm.reference_origin_ns == pm.detected_ns + round(ON.hold_s * 1e9)
        assert core.phase == PHASE_REFERENCE
    pm = cores[0].premesh
    k_det, k_end = pm.detected_ns // PERIOD_NS, pm.reference_origin_ns // PERIOD_NS
    # the phases in order: PRE_MESH up to the detection, HOLD, then the reference
    assert set(rec['phase'][:k_det]) == {PHASE_PRE_MESH}
    assert set(rec['phase'][k_det:k_end]) == {PHASE_HOLD}
    assert set(rec['phase'][k_end:]) == {PHASE_REFERENCE}
    # the detection is real contact on the coast flank, and the hold keeps it (the plant's own
    # torsion angle, not the encoders'): at the phase end the teeth touch, the joint torque < 0
    assert rec['dtheta'][k_det] < -HALF_GAP_RAD + ON.tolerance_rad
    assert rec['dtheta'][k_end] < -HALF_GAP_RAD and rec['ts'][k_end] < 0.0
    assert np.all(rec['dtheta'][k_det:k_end + 1] < -HALF_GAP_RAD + ON.tolerance_rad)
    # at the end of the gap crossing the debounce: the detection is debounce_samples - 1 after
    # the first sample at the flank
    at_flank = np.flatnonzero(rec['dtheta'] <= -HALF_GAP_RAD + ON.tolerance_rad)
    assert k_det >= at_flank[0] + ON.debounce_samples - 1
    # the torque of the phase: the configured one at rest, then with the damping (it brakes
    # the approach: positive while the motor runs towards the flank faster than 0.15 rad/s),
    # within the limit, and pushing on the flank through the hold
    pre = rec['tm_all'][:k_end]
    assert np.all(pre[0] == ON.motor_torque_nm)
    assert np.abs(pre).max() <= ON.max_abs_torque_nm
    assert np.all(rec['tm_all'][k_end - 100:k_end] < 0.0)


@pytest.mark.parametrize('method', ['proposed', 'conventional'])
def test_never_more_than_the_torque_limit_even_with_large_noise(method):
    # 0.5 mrad white noise on both angles (~2600 counts of the 20-bit encoder; the velocity
    # estimate's noise then swings the damping term far beyond the limit): the clamp holds,
    # and meshing is still detected within the timeout.
    cfg = dataclasses.replace(ON, max_abs_torque_nm=3.0, tolerance_rad=2e-3)
    cores, rec = closed_loop(method, 0.0, 1500, cfg=cfg, noise_rad=5e-4)
    pm = cores[0].premesh
    assert pm.detected_ns is not None and pm.detected_ns < cfg.timeout_s * 1e9
    k_end = pm.reference_origin_ns // PERIOD_NS
    pre = rec['tm_all'][:k_end]
    assert np.abs(pre).max() <= cfg.max_abs_torque_nm
    assert np.isclose(np.abs(pre).max(), cfg.max_abs_torque_nm)   # the noise reached the clamp
    assert rec['dtheta'][k_end] < -HALF_GAP_RAD


def test_the_limit_holds_for_any_configuration_and_angle():
    # The state machine alone, with arbitrary velocity estimates (noise, garbage).
    rng = np.random.default_rng(7)
    for _ in range(50):
        limit = float(rng.uniform(0.1, 20.0))
        cfg = PreMeshConfig(enabled=True, motor_torque_nm=-float(rng.uniform(0.01, limit)),
                            max_abs_torque_nm=limit,
                            velocity_damping_nm_per_radps=float(rng.uniform(0.0, 100.0)))
        ctl_limit = float(rng.uniform(0.05, 30.0))
        pm = PreMesh(cfg, HALF_GAP_RAD, ctl_limit)
        for w in list(rng.normal(0.0, 1e3, 200)) + [math.inf, -math.inf, math.nan]:
            assert abs(pm.torque_nm(w)) <= min(limit, ctl_limit)


def test_timeout_gives_zero_torque_and_the_fault_for_good():
    # The controller's nominal backlash is twice the plant's: the flank it waits for is never
    # reached (the motor rests on the real one), so the phase times out.
    params = dataclasses.replace(ControllerParams(), nominal_backlash_width_rad=0.0732)
    cfg = dataclasses.replace(ON, timeout_s=0.3)
    cores, rec = closed_loop('conventional', 0.0, 800, cfg=cfg, params=params)
    pm = cores[0].premesh
    k_fault = pm.fault_ns // PERIOD_NS
    assert pm.detected_ns is None and pm.fault_ns == round(cfg.timeout_s * 1e9)
    assert pm.event is None or 'FAULT' in pm.event
    assert set(rec['phase'][:k_fault]) == {PHASE_PRE_MESH}
    assert set(rec['phase'][k_fault:]) == {PHASE_FAULT}
    assert np.all(rec['tm_all'][:k_fault] < 0.0)
    assert np.all(rec['tm_all'][k_fault:] == 0.0)      # the 70 N m ramp never reaches the motor
    assert math.isnan(cores[0].reference_time_s(799 * PERIOD_NS))


def test_the_fault_event_is_one_line_naming_the_timeout():
    pm = PreMesh(dataclasses.replace(ON, timeout_s=0.005), HALF_GAP_RAD)
    events = [pm.event for k in range(10) if pm.on_sample(k * PERIOD_NS, 0.0) is not None]
    events = [e for e in events if e]
    assert len(events) == 1 and '\n' not in events[0]
    assert events[0].startswith('pre-mesh FAULT: no contact on the negative flank within '
                                'timeout_s = 0.005 s')


def test_the_reference_starts_after_the_hold():
    # Conventional: the command is the reference itself, so its time axis is visible. A 1 s
    # ramp to 10 N m: t = 0 is the detection + hold_s; over the onset T_on the ramp's time
    # runs as t^2/(2 T_on) and the hold torque is blended out, then the ramp runs T_on/2 late.
    prof = Profile(final_nm=10.0, ramp_time_s=1.0)
    cores, rec = closed_loop('conventional', -1.0, 1500, profile=prof)
    core = cores[0]
    origin = core.premesh.reference_origin_ns
    k0 = origin // PERIOD_NS
    n_on = round(REFERENCE_ONSET_S * 1e3)
    assert origin == core.premesh.detected_ns + 500 * PERIOD_NS
    assert rec['tm'][k0] == rec['tm'][k0 - 1] == core.hold_torque_nm < 0.0   # continuous
    assert np.all(rec['tm'][:k0] < 0.0)                   # the pre-meshing torque before
    for dk in (n_on, 250, 900):
        assert rec['tm'][k0 + dk] == pytest.approx(prof.final_nm * (dk - n_on / 2) / 1000,
                                                   abs=1e-12)
        assert core.reference_time_s((k0 + dk) * PERIOD_NS) == pytest.approx(dk * 1e-3)
    assert core.reference_time_s((k0 - 100) * PERIOD_NS) == pytest.approx(-0.1)
    assert onset_time_s(0.5 * REFERENCE_ONSET_S) == pytest.approx(REFERENCE_ONSET_S / 8)


#: One count of the 20-bit encoders [rad]: the experiment plant's encoder noise (1 count RMS).
COUNT_RAD = 2.0 * math.pi / 2 ** 20


@pytest.mark.parametrize('method, noise_rad, bound_nm', [
    # Conventional: the ramp's 7 N m/s is 0.007 N m per sample; the blend from the hold torque
    # (|T_hold| <= 1.5 N m, smoothstep over T_on: slope <= 1.5 |T_hold| / T_on) adds <= 0.023.
    ('conventional', 0.0, 0.035), ('conventional', COUNT_RAD, 0.035),
    # Proposed: up to 0.8 N m per sample is the loop's own step on the ramp, after the
    # transition too (no noise): bound 1.5. One count of white noise on both encoders alone
    # gives 3.1-3.9 N m per sample in the reference phase (its derivative through the minor
    # loop; seeds 1-6, 300 ms on), 3.1-4.9 over the transition: bound 8, twice the noise.
    # Before the smooth onset: 17 N m in one sample, a +26 N m pulse.
    ('proposed', 0.0, 1.5), ('proposed', COUNT_RAD, 8.0),
])
def test_no_torque_jump_at_the_reference_start(method, noise_rad, bound_nm):
    # The middle of the gap (the experiment plant): from the last HOLD sample over the first
    # 300 ms of the reference, the command changes by at most bound_nm per sample and stays
    # small (the reference is < 2 N m there). (The hold's own noise, D times the noise of the
    # velocity estimate, is the pre-meshing's, tested above.)
    cores, rec = closed_loop(method, 0.0, 1100, noise_rad=noise_rad)
    for i, core in enumerate(cores):
        k0 = core.premesh.reference_origin_ns // PERIOD_NS
        seg = rec['tm_all'][k0 - 1:k0 + 300, i]
        assert np.abs(np.diff(seg)).max() <= bound_nm
        assert np.abs(seg).max() <= 6.0          # (up to 4.4 N m with noise; 27 before)
    # and the transition is not quieter than the run after it by accident: the phase did end
    assert set(rec['phase'][k0:]) == {PHASE_REFERENCE}


def test_without_pre_mesh_the_core_is_bit_identical():
    # No namespace, or enabled: false: the same commands, bit for bit, as the core without the
    # argument (the main job's runs therefore do not change).
    base_cores, base = closed_loop('proposed', -1.0, 1500, cfg=None)
    _, off = closed_loop('proposed', -1.0, 1500, cfg=PreMeshConfig(enabled=False))
    assert base_cores[0].premesh is None
    assert np.array_equal(base['tm_all'], off['tm_all'])
    assert set(base['phase']) == {PHASE_REFERENCE}
    ref = [ControllerCore(ControllerParams(), 'rear_left') for _ in range(2)]
    pm = [ControllerCore(ControllerParams(), 'rear_left', pre_mesh=PreMeshConfig())]
    assert pm[0].premesh is None and ref[0].premesh is None


def test_debounce_needs_consecutive_samples_and_a_rejection_breaks_them():
    pm = PreMesh(dataclasses.replace(ON, debounce_samples=3, hold_s=0.0), HALF_GAP_RAD)
    at, off = -HALF_GAP_RAD, 0.0
    seq = [at, at, off, at, at]
    for k, d in enumerate(seq):
        assert pm.on_sample(k * PERIOD_NS, d) == PHASE_PRE_MESH
    pm.reject()
    assert pm.on_sample(5 * PERIOD_NS, at) == PHASE_PRE_MESH     # the run starts again
    assert pm.on_sample(6 * PERIOD_NS, at) == PHASE_PRE_MESH
    assert pm.on_sample(7 * PERIOD_NS, at) == PHASE_REFERENCE    # hold_s = 0: at once
    assert pm.detected_ns == pm.reference_origin_ns == 7 * PERIOD_NS


def test_tolerance_must_lie_inside_the_half_gap():
    with pytest.raises(ParameterError, match='pre_mesh.tolerance_rad'):
        PreMesh(dataclasses.replace(ON, tolerance_rad=0.01), 0.005)


# --- the scenario reader --------------------------------------------------------------------

def _scenario(**pre_mesh):
    return {'name': 's', 'duration_s': 1.0, 'pre_mesh': pre_mesh,
            'proposed': {'rear_left': {'profile': 'ramp'}}}


def test_shipped_scenarios():
    assert not load_scenario(CONFIG / 'paper_start.yaml').pre_mesh.enabled
    exp = load_scenario(CONFIG / 'experiment.yaml')
    assert exp.pre_mesh.enabled and exp.pre_mesh.motor_torque_nm == -1.5
    assert exp.profiles == load_scenario(CONFIG / 'paper_start.yaml').profiles


@pytest.mark.parametrize('field, value, message', [
    ('motor_torque_nm', 1.0, 'must be <= 0'),
    ('motor_torque_nm', 0.0, 'must be < 0 N m'),
    ('motor_torque_nm', -6.0, 'exceeds max_abs_torque_nm = 5 N m'),
    ('motor_torque_nm', -25.0, 'must be >= -20'),
    ('max_abs_torque_nm', 25.0, 'must be <= 20'),
    ('max_abs_torque_nm', 0.0, 'must be > 0'),
    ('tolerance_rad', 0.02, 'must be <= 0.01'),
    ('tolerance_rad', -1e-3, 'must be >= 0'),
    ('debounce_samples', 0, 'must be >= 1'),
    ('debounce_samples', 1000, 'must be <= 100'),
    ('hold_s', -1.0, 'must be >= 0'),
    ('timeout_s', 0.0, 'must be > 0'),
    ('timeout_s', 100.0, 'must be <= 60'),
    ('velocity_damping_nm_per_radps', -1.0, 'must be >= 0'),
    ('timeout_s', 'soon', ''),
    ('enabled', 'yes', ''),
])
def test_scenario_reader_bounds(field, value, message):
    with pytest.raises(ParameterError) as err:
        scenario_from_mapping(_scenario(**{'enabled': True, field: value}), where='f: scenario.')
    text = str(err.value)
    assert text.startswith(f'f: scenario.pre_mesh.{field}') and '\n' not in text, text
    assert message in text


def test_scenario_reader_unknown_key_and_wrong_shape():
    with pytest.raises(ParameterError, match=r'^f: scenario\.pre_mesh\.torque_nm'):
        scenario_from_mapping(_scenario(torque_nm=-1.0), where='f: scenario.')
    bad = dict(_scenario(), pre_mesh=[1, 2])
    with pytest.raises(ParameterError, match=r'^f: scenario\.pre_mesh: expected a mapping'):
        scenario_from_mapping(bad, where='f: scenario.')


def test_scenario_cli_bad_pre_mesh_is_one_line_exit_2(tmp_path):
    text = (CONFIG / 'experiment.yaml').read_text(encoding='utf-8').replace(
        'motor_torque_nm: -1.5', 'motor_torque_nm: 1.5')
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text, encoding='utf-8')
    done = subprocess.run([sys.executable, '-m', 'rgiwm_control.reference', str(bad)],
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.count('\n') == 1 and 'scenario.pre_mesh.motor_torque_nm' in done.stderr
    assert 'Traceback' not in done.stderr

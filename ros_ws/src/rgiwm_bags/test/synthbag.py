"""Synthetic rgiwm runs written as real bags (rosbags writer) with known collisions and peaks.

Not collected by pytest. A run is 3 s at 1 kHz on both wheels; its collisions, their flanks
and the impact peaks are placed by hand (``EXPECTED``), so the report's numbers can be checked
against them. Everything goes through BagWriter, as the recorder writes it.
"""

from pathlib import Path

import numpy as np

from rgiwm_common.contract import (CONTROLLER_STATE, GEAR_COLLISIONS, GROUND_TRUTH,
                                   SIM_DIAGNOSTICS, TORQUE_REFERENCE, VEHICLE_VELOCITY, WHEELS,
                                   reference_joint, split_stamp_ns)

from rgiwm_bags.bagwriter import BagWriter, TopicSpec, default_topics, make_typestore

L = 0.0366
H = L / 2
N = 3001  # samples: 0 .. 3 s
DT_NS = 1_000_000
#: samples per ground-truth / controller-state message (recorder_batch_steps; the last of the
#: run holds N % BATCH = 1)
BATCH = 10

#: per method and wheel: [(collision time s, flank, peak time s, peak N m)]; the rear_right
#: wheel gets the same events 0.1 s later and peaks scaled by 0.8.
EXPECTED = {
    'conventional': [(0.5, +1, 0.52, 9.5), (1.0, -1, 1.01, -2.0), (1.2, +1, 1.25, 6.0)],
    'proposed': [(0.7, +1, 0.75, 4.3)],
}
TM_RAMP_NM_PER_S = 7.0   # conventional Tm* ramp (70 N m in 10 s)
TS_RAMP_NM_PER_S = 1.0   # proposed Ts* ramp (slow, so that the impact peaks stand out)
TRACKING_ERROR_NM = 0.5  # proposed: Ts = Ts* + 0.5 away from the impacts
ESTIMATE_ERROR_NM = 0.25  # proposed: estimate = Ts - 0.25
SPEED_MPS_PER_S = {'conventional': 1.0, 'proposed': 0.99}


def events(method, wheel):
    """The hand-placed events of one wheel: [(t_col s, flank, t_peak s, peak N m)]."""
    shift, scale = (0.0, 1.0) if wheel == 'rear_left' else (0.1, 0.8)
    return [(tc + shift, f, tp + shift, pk * scale) for tc, f, tp, pk in EXPECTED[method]]


def signals(method, wheel):
    """(t s, dtheta rad, Ts N m, reference_nm of controller_state, estimate N m)."""
    t = np.arange(N) / 1000.0
    ev = events(method, wheel)
    dtheta = np.full(N, -H)  # at rest on the coast flank border: in the gap (eq. 6)
    for n, (tc, flank, _, _) in enumerate(ev):
        end = ev[n + 1][0] if n + 1 < len(ev) else 99.0
        dtheta[(t >= tc - 1e-9) & (t < end - 1e-9)] = flank * 1.5 * H
    if method == 'proposed':
        ref = TS_RAMP_NM_PER_S * t
        ts = np.where(dtheta > H, ref + TRACKING_ERROR_NM, 0.0)
        est = ts - ESTIMATE_ERROR_NM
    else:
        ref = TM_RAMP_NM_PER_S * t
        ts = np.where(dtheta > H, 1.0, np.where(dtheta < -H, -0.5, 0.0))
        est = np.full(N, np.nan)
    for _, _, tp, pk in ev:
        ts[int(round(tp * 1000))] = pk
    return t, dtheta, ts, ref, est


def write_run(path, method, plant_file=None, scenario='synthetic', diagnostics=()):
    """Write one synthetic run as a bag at ``path``; returns the bag directory.

    ``diagnostics``: /sim/diagnostics messages to add at the end, each {wheel: {key: value}}
    (status rgiwm_sim/<wheel>, as the simulator publishes them)."""
    store = make_typestore()
    T = store.types['builtin_interfaces/msg/Time']
    Hd = store.types['std_msgs/msg/Header']
    G = store.types['rgiwm_interfaces/msg/WheelGroundTruth']
    C = store.types['rgiwm_interfaces/msg/WheelControllerState']
    GA = store.types['rgiwm_interfaces/msg/WheelGroundTruthArray']
    CA = store.types['rgiwm_interfaces/msg/WheelControllerStateArray']
    batches = {(topic, wheel): [] for wheel in WHEELS
               for topic in (GROUND_TRUTH.name(wheel), CONTROLLER_STATE.name(wheel))}

    def batched(topic, wheel, sample, k):
        batch = batches[(topic, wheel)]
        batch.append(sample)
        if len(batch) == BATCH or k == N - 1:
            put(topic, (GA if 'ground_truth' in topic else CA)(list(batch)), k)
            batch.clear()
    GC = store.types['rgiwm_interfaces/msg/GearCollision']
    TW = store.types['geometry_msgs/msg/TwistStamped']
    Tw = store.types['geometry_msgs/msg/Twist']
    V3 = store.types['geometry_msgs/msg/Vector3']
    JT = store.types['trajectory_msgs/msg/JointTrajectory']
    JTP = store.types['trajectory_msgs/msg/JointTrajectoryPoint']
    D = store.types['builtin_interfaces/msg/Duration']
    topics = [t for t in default_topics() if not t.name.endswith(('encoders', 'command'))]
    idx = {t.name: i for i, t in enumerate(topics)}
    w = BagWriter(Path(path), topics, store, {'scenario': scenario, 'method': method},
                  attach=[plant_file] if plant_file else [])

    def hdr(k, frame=''):
        return Hd(T(*split_stamp_ns(k * DT_NS)), frame)

    def put(topic, msg, k):
        w.write(idx[topic], 1_700_000_000_000_000_000 + k * DT_NS,
                store.serialize_cdr(msg, msg.__msgtype__))

    ramp = TS_RAMP_NM_PER_S if method == 'proposed' else TM_RAMP_NM_PER_S
    for wheel in WHEELS:
        pts = [JTP(np.array([], float), np.array([], float), np.array([], float),
                   np.array([e], float), D(s, 0)) for s, e in ((0, 0.0), (10, 10 * ramp))]
        put(TORQUE_REFERENCE.name(wheel), JT(hdr(0), [reference_joint(wheel, method)], pts), 0)
    sig = {wh: signals(method, wh) for wh in WHEELS}
    index = {wh: 0 for wh in sig}
    for k in range(N):
        for wheel, (t, dth, ts, ref, est) in sig.items():
            contact = 1 if dth[k] > H else (2 if dth[k] < -H else 0)
            batched(GROUND_TRUTH.name(wheel), wheel, G(
                hdr(k), motor_angle_rad=0.0, load_angle_rad=0.0, motor_velocity_radps=0.0,
                load_velocity_radps=10.0 * t[k], torsion_angle_rad=float(dth[k]),
                torsional_velocity_radps=float(k), joint_torque_nm=float(ts[k]),
                motor_torque_nm=float(ref[k]) if method == 'conventional' else float(ts[k]) + 1,
                slip_ratio=0.0, friction_coefficient=0.0, driving_force_n=0.0,
                backlash_width_rad=L, contact=contact), k)
            batched(CONTROLLER_STATE.name(wheel), wheel, C(
                hdr(k), method=method, step=k, reference_nm=float(ref[k]),
                joint_torque_reference_filtered_nm=float(ref[k]) if method == 'proposed'
                else float('nan'),
                joint_torque_estimate_nm=float(est[k]), torsional_velocity_feedforward_radps=0.0,
                torsional_velocity_reference_radps=0.0, motor_velocity_reference_radps=0.0,
                motor_velocity_estimate_radps=0.0, load_velocity_estimate_radps=0.0,
                motor_torque_unlimited_nm=0.0, motor_torque_command_nm=0.0, limited=False,
                # the pre-meshing fields (issue 12): a run without it
                phase=0, reference_time_s=t[k], torsion_angle_measured_rad=float(dth[k]),
                mesh_detected_time_s=float('nan'), torsion_angle_at_mesh_rad=float('nan')), k)
            if k and dth[k] != dth[k - 1] and abs(dth[k]) > H:
                index[wheel] += 1
                put(GEAR_COLLISIONS.name(), GC(hdr(k), wheel, index[wheel],
                                           1 if dth[k] > 0 else -1, float(k)), k)
        put(VEHICLE_VELOCITY.name(), TW(hdr(k, 'base_link'), Tw(
            V3(SPEED_MPS_PER_S[method] * k / 1000.0, 0.0, 0.0), V3(0.0, 0.0, 0.0))), k)
    DA = store.types['diagnostic_msgs/msg/DiagnosticArray']
    DS = store.types['diagnostic_msgs/msg/DiagnosticStatus']
    KV = store.types['diagnostic_msgs/msg/KeyValue']
    for n, entry in enumerate(diagnostics):
        status = [DS(level=0, name=f'rgiwm_sim/{wheel}', message='', hardware_id=wheel,
                     values=[KV(k, str(v)) for k, v in values.items()])
                  for wheel, values in entry.items()]
        put(SIM_DIAGNOSTICS.name(), DA(hdr(N - 1), status), N - 1 + n)
    w.close()
    return Path(path)


def conventional_reference_nm(tm_nm, d):
    """Ts that Tm* transmits (independent re-derivation of eqs. (1), (2), (7), rigid, no slip)."""
    j_out = (d['load_inertia_kgm2'] + d['vehicle_mass_kg'] * d['tire_radius_m'] ** 2) / \
        d['gear_ratio'] ** 2
    # Jm a = Tm - Ts and Ts = J_out a  =>  Ts = Tm J_out / (Jm + J_out)
    return tm_nm * j_out / (d['motor_inertia_kgm2'] + j_out)


__all__ = ['EXPECTED', 'events', 'signals', 'write_run', 'conventional_reference_nm', 'TopicSpec']

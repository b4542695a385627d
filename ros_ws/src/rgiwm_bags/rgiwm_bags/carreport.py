"""The report of a run without ground truth (the car): what the bag can show. No ROS import.

The car has no ``<wheel>/ground_truth``: the true torsion angle, joint torque and the
simulator's collision events do not exist there. What a car bag has, and this module shows per
wheel: the samples and their time span, the motor-torque commands (min/max/RMS), the torsion
angle as the encoders measure it, ``dtheta_enc = theta_m - g * theta_l`` (g: the gear ratio of
the plant file attached to the run), the joint-torque estimate of the proposed controller
(controller_state), and **estimated** gear collisions.

Why estimated from the encoders' torsion angle (and not left out): the encoders resolve
2 pi / 2^20 = 6 urad, the backlash gap L of Table III is ~6,100 counts wide, so a crossing of
the gap's border is visible in the encoder angles at every sample; what the encoders cannot
know is where the gap sits (the angle offset between the two encoders). The estimate takes the
run's start as the reference: at rest, teeth on the flank the plant file names
(``initial_gap_position``, -1 = coast flank, as the simulator starts), so
``dtheta = dtheta_enc - dtheta_enc(0) + initial_gap_position * L / 2``; then the one collision
definition of rgiwm_common.metrics applies. It is an estimate: shaft compliance, encoder
mounting and a car that does not start at rest on that flank move it; the report says so.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from rgiwm_bags.bagdata import _find_drivetrain
from rgiwm_common import WHEELS, read_yaml
from rgiwm_common.contract import ENCODERS, GROUND_TRUTH, header_stamp_ns, samples_of
from rgiwm_common.metrics import detect_collisions
from rgiwm_common.plant_params import WheelParams

__all__ = ['has_ground_truth', 'CarRun', 'load_car_run', 'format_car_run', 'car_run_json']


def has_ground_truth(bag: str | Path) -> bool:
    """True when the bag has ``<wheel>/ground_truth`` messages (sim or lab); False for a car
    run (encoder messages, no ground truth). A bag that cannot be read or has neither counts
    as True: the full reader (bagdata.load_run) then says what is wrong."""
    bag = Path(bag)
    if bag.is_file():
        bag = bag.parent
    try:
        with AnyReader([bag]) as reader:
            truth = any(c.topic in GROUND_TRUTH.names() and c.msgcount
                        for c in reader.connections)
            encoders = any(c.topic in ENCODERS.names() and c.msgcount
                           for c in reader.connections)
    except Exception:  # noqa: BLE001 - let load_run report an unreadable bag
        return True
    # A bag with neither (nothing recorded) is no car run either: load_run says what is missing.
    return truth or not encoders


class CarRun:
    """Per wheel arrays of a car bag (stamps ns, angles rad, torques N m)."""

    def __init__(self, path: Path, method: str, scenario: str) -> None:
        self.path = path
        self.method = method
        self.scenario = scenario
        self.encoders: dict[str, np.ndarray] = {}     # (n, 3): stamp, theta_m, theta_l
        self.commands: dict[str, np.ndarray] = {}     # (n, 2): stamp, T_m
        self.estimate: dict[str, np.ndarray] = {}     # (n, 2): stamp, T^s
        self.drivetrain: dict[str, Any] = {}
        self.drivetrain_source = 'Table III defaults'


def load_car_run(bag: str | Path) -> CarRun:
    """Read the encoder, command and controller-state topics of a bag without ground truth."""
    bag = Path(bag)
    info: dict[str, Any] = {}
    if (bag / 'run.yaml').is_file():
        info = read_yaml(bag / 'run.yaml', 'run.yaml') or {}
    run = CarRun(bag, str(info.get('method') or 'unknown'), str(info.get('scenario') or ''))
    enc: dict[str, list] = {}
    cmd: dict[str, list] = {}
    est: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections
                 if c.topic.rsplit('/', 1)[-1] in ('encoders', 'motor_torque_command',
                                                   'controller_state')]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            wheel, leaf = conn.topic.strip('/').split('/', 1)
            stamp = header_stamp_ns(m) if leaf != 'controller_state' else 0
            if leaf == 'encoders' and len(m.position) == 2:
                enc.setdefault(wheel, []).append((stamp, m.position[0], m.position[1]))
            elif leaf == 'motor_torque_command' and len(m.effort) == 1:
                cmd.setdefault(wheel, []).append((stamp, m.effort[0]))
            elif leaf == 'controller_state':   # batches of samples (docs/topics.md)
                est.setdefault(wheel, []).extend(
                    (header_stamp_ns(x), x.joint_torque_estimate_nm) for x in samples_of(m))
    for src, dst in ((enc, run.encoders), (cmd, run.commands), (est, run.estimate)):
        for w, rows in src.items():
            dst[w] = np.array(sorted(rows), dtype=np.float64)
    wheels = sorted(set(run.encoders) | set(run.commands)) or list(WHEELS)
    found = _find_drivetrain(bag, info, wheels)
    run.drivetrain = found[0] if found else {w: WheelParams() for w in wheels}
    if found:
        run.drivetrain_source = found[1]
    return run


def _wheel_figures(run: CarRun, wheel: str) -> dict[str, Any]:
    out: dict[str, Any] = {'wheel': wheel}
    e = run.encoders.get(wheel)
    c = run.commands.get(wheel)
    s = run.estimate.get(wheel)
    p = run.drivetrain.get(wheel)
    if c is not None and len(c):
        tm = c[:, 1]
        fin = tm[np.isfinite(tm)]
        out.update(commands=int(len(tm)), command_min_nm=float(fin.min()) if fin.size else None,
                   command_max_nm=float(fin.max()) if fin.size else None,
                   command_rms_nm=float(np.sqrt(np.mean(fin ** 2))) if fin.size else None)
    if e is not None and len(e) and p is not None:
        stamps = e[:, 0].astype(np.int64)
        d_enc = e[:, 1] - p.gear_ratio * e[:, 2]
        half = p.half_backlash_rad
        dth = d_enc - d_enc[0] + p.initial_gap_position * half
        cols = detect_collisions(stamps, dth, p.backlash_width_rad)
        t0 = stamps[0]
        out.update(samples=int(len(stamps)), span_s=float((stamps[-1] - t0) / 1e9),
                   torsion_min_rad=float(dth.min()), torsion_max_rad=float(dth.max()),
                   estimated_collisions=len(cols),
                   estimated_collision_times_s=[float((col.stamp_ns - t0) / 1e9)
                                                for col in cols[:10]])
    if s is not None and len(s):
        fin = s[:, 1][np.isfinite(s[:, 1])]
        if fin.size:
            out.update(joint_torque_estimate_min_nm=float(fin.min()),
                       joint_torque_estimate_max_nm=float(fin.max()))
    return out


def car_run_json(run: CarRun) -> dict[str, Any]:
    """The figures of :func:`format_car_run` as data (metrics.json)."""
    wheels = sorted(set(run.encoders) | set(run.commands))
    return {'bag': str(run.path), 'method': run.method, 'scenario': run.scenario,
            'ground_truth': False, 'drivetrain_source': run.drivetrain_source,
            'wheels': {w: _wheel_figures(run, w) for w in wheels}}


def _f(x: Any, fmt: str = '.3f') -> str:
    return 'n/a' if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else format(x, fmt)


def format_car_run(run: CarRun) -> str:
    """The text block of one run without ground truth."""
    doc = car_run_json(run)
    lines = [f'== {run.method}: {run.path}',
             f'   scenario {run.scenario or "?"}; NO GROUND TRUTH (a car run): the metrics of '
             f'docs/metrics.md need it. Shown: commands, the encoders\' torsion angle, the '
             f'estimate; collisions ESTIMATED from the encoders (gear ratio, L and the start '
             f'flank from {run.drivetrain_source}; docs/can.md, "The car")']
    for w, f in doc['wheels'].items():
        lines.append(f'  {w}: {f.get("samples", 0)} encoder samples over {_f(f.get("span_s"))} s,'
                     f' {f.get("commands", 0)} commands (T_m min/max/RMS '
                     f'{_f(f.get("command_min_nm"), ".2f")}/{_f(f.get("command_max_nm"), ".2f")}/'
                     f'{_f(f.get("command_rms_nm"), ".2f")} N m)')
        if 'estimated_collisions' in f:
            times = ', '.join(f'{t:.3f}' for t in f['estimated_collision_times_s'])
            lines.append(f'    torsion angle from the encoders: {_f(f["torsion_min_rad"], ".4f")} '
                         f'.. {_f(f["torsion_max_rad"], ".4f")} rad; estimated gear collisions: '
                         f'{f["estimated_collisions"]}' + (f' (at {times} s)' if times else ''))
        if 'joint_torque_estimate_max_nm' in f:
            lines.append(f'    joint-torque estimate T^s: '
                         f'{_f(f["joint_torque_estimate_min_nm"], ".2f")} .. '
                         f'{_f(f["joint_torque_estimate_max_nm"], ".2f")} N m')
    return '\n'.join(lines)

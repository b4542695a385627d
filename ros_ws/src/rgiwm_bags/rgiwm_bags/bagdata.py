"""A recorded run as numpy arrays: bag (rosbags) -> :mod:`rgiwm_common.metrics` inputs.

No ROS import.

Messages are decoded with the definitions embedded in the bag (the workspace need not be
built), sorted by their ``header.stamp`` (integer ns; simulation time in the simulator), which
is the time axis of every metric, figure and rerun view; the MCAP log time (receive time)
is not used. ``<wheel>/ground_truth`` and ``<wheel>/controller_state`` carry batches of samples
(WheelGroundTruthArray, WheelControllerStateArray; docs/topics.md): every sample is read out of
its array (a bag recorded before the batches, one sample per message, reads the same), and
their counts in ``topic_counts`` are samples, not messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from collections.abc import Iterable

import numpy as np
from rosbags.highlevel import AnyReader

from rgiwm_bags.premesh_data import load_pre_mesh
from rgiwm_common import WHEELS, ParameterError, read_yaml
from rgiwm_common.contract import (CONTROLLER_STATE, GEAR_COLLISIONS, GROUND_TRUTH,
                                   SIM_DIAGNOSTICS, TORQUE_REFERENCE, VEHICLE_VELOCITY,
                                   duration_ns, samples_of, time_ns)
from rgiwm_common.metrics import Collision, VehicleSeries, WheelSeries
from rgiwm_common.plant_params import WheelParams, load_plant_params

__all__ = ['BagDataError', 'RunData', 'data_checks', 'drivetrain_from_plant_file', 'load_run']


class BagDataError(Exception):
    """A bag cannot be read as an rgiwm run (missing, unreadable, no usable topic)."""


@dataclass
class RunData:
    """One run read from its bag.

    wheels: per wheel with ground truth; vehicle: /vehicle/velocity (None if absent);
    sim_collisions: /gear_collisions as published online by the simulator, per wheel;
    filtered_reference_nm: per wheel (stamps ns, Q_TsOB-filtered Ts* [N m]) from controller_state;
    references: the latched torque_reference per wheel (joint name, times s, efforts N m);
    drivetrain: per wheel, for the conventional reference; drivetrain_source says from where.
    sim_rejections: per wheel, the simulator's rejected motor-torque commands by reason (its
    last /sim/diagnostics; docs/topics.md), only the reasons that occurred.
    """

    path: Path
    method: str
    scenario: str
    run_info: dict[str, Any]
    wheels: dict[str, WheelSeries]
    vehicle: VehicleSeries | None
    sim_collisions: dict[str, list[Collision]] = field(default_factory=dict)
    filtered_reference_nm: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    references: dict[str, tuple[str, np.ndarray, np.ndarray]] = field(default_factory=dict)
    topic_counts: dict[str, int] = field(default_factory=dict)
    drivetrain: dict[str, WheelParams] = field(default_factory=dict)
    drivetrain_source: str = 'Table III defaults'
    notes: list[str] = field(default_factory=list)
    sim_rejections: dict[str, dict[str, int]] = field(default_factory=dict)
    #: per wheel, the time [s] from which the metrics count collisions: the reference start of
    #: a pre-meshed run (rgiwm_bags.premesh_data); absent = from 0
    metrics_from_s: dict[str, float] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """The method, or the bag's name when the method is unknown."""
        return self.method if self.method not in ('', 'unknown') else self.path.name


def _stamp_ns(header: Any) -> int:
    return time_ns(header.stamp)


def drivetrain_from_plant_file(path: str | Path, wheels: Iterable[str] = WHEELS,
                               node_name: str = 'rgiwm_sim') -> dict[str, WheelParams]:
    """Per-wheel WheelParams from a plant parameter file, read by the one plant reader
    (rgiwm_common.plant_params.load_plant_params: every key validated). A wheel the file does
    not name gets Table III. Raises ParameterError for a file that is not a valid plant file.
    """
    plant = load_plant_params(path, node_name)
    return {w: plant.wheel(w) if w in plant.wheel_names else WheelParams() for w in wheels}


def _find_drivetrain(bag: Path, run_info: dict[str, Any], wheels: Iterable[str]
                     ) -> tuple[dict[str, WheelParams], str] | None:
    for entry in run_info.get('parameter_files') or []:
        copy = bag / entry.get('copy', '') if isinstance(entry, dict) else None
        if copy is None or not copy.is_file():
            continue
        try:
            return drivetrain_from_plant_file(copy, wheels), str(copy.relative_to(bag))
        except (ParameterError, OSError):   # not a plant file: try the next one
            continue
    return None


def data_checks(wheels: dict[str, WheelSeries], counts: dict[str, int]) -> list[str]:
    """Warnings about missing samples: ground-truth stamp gaps, and 1 kHz topics of a wheel
    whose sample count (``counts``: messages, samples for the batched topics) differs from its
    ground truth (a lost or an unanswered sample)."""
    notes = []
    for wheel, s in wheels.items():
        n = s.gt_stamp_ns.size
        d = np.diff(s.gt_stamp_ns)
        if d.size:
            period = float(np.median(d))
            big = d[d > 1.5 * period]
            if big.size:
                missing = int(np.sum(np.round(big / period) - 1))
                notes.append(f'{wheel}/ground_truth: {missing} samples missing in {big.size} gaps')
        for leaf in ('encoders', 'motor_torque_command', 'controller_state'):
            topic = f'/{wheel}/{leaf}'
            # A controller that stops sends one last zero-torque command after its last answer.
            allowed = (n, n + 1) if leaf == 'motor_torque_command' else (n,)
            if topic in counts and counts[topic] not in allowed:
                notes.append(f'{topic}: {counts[topic]} samples, {wheel}/ground_truth has {n} '
                             '(samples lost or not answered)')
    return notes


def load_run(bag: str | Path, plant_file: str | Path | None = None) -> RunData:
    """Read a bag directory (or its .mcap) into a RunData.

    ``plant_file`` overrides the plant parameter file attached to the run (run.yaml). Raises
    BagDataError for a missing or unreadable bag or one without ground truth nor controller
    state.
    """
    bag = Path(bag)
    if bag.is_file() and bag.suffix == '.mcap':
        bag = bag.parent
    if not bag.exists():
        raise BagDataError(f'{bag}: no such bag')
    if not bag.is_dir():
        raise BagDataError(f'{bag}: not a bag directory (nor its .mcap file)')
    if not (bag / 'metadata.yaml').is_file():
        raise BagDataError(f'{bag}: no metadata.yaml; if the recorder was killed, run '
                           f'"bag_reindex {bag}" first')
    run_info: dict[str, Any] = {}
    if (bag / 'run.yaml').is_file():
        try:
            run_info = read_yaml(bag / 'run.yaml', 'run.yaml') or {}
        except ParameterError as err:
            raise BagDataError(str(err)) from err
        if not isinstance(run_info, dict):
            raise BagDataError(f'{bag / "run.yaml"}: expected a mapping, got '
                               f'{type(run_info).__name__}')

    gt: dict[str, list[tuple]] = {}
    cs: dict[str, list[tuple]] = {}
    vel: list[tuple[int, float]] = []
    cols: dict[str, list[tuple]] = {}
    refs: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
    rejections: dict[str, dict[str, int]] = {}
    methods: set[str] = set()
    counts: dict[str, int] = {}
    try:
        with AnyReader([bag]) as reader:
            batched = (GROUND_TRUTH.leaf, CONTROLLER_STATE.leaf)
            for c in reader.connections:
                # the batched topics are counted by their samples, below
                if c.topic.rsplit('/', 1)[-1] in batched:
                    counts.setdefault(c.topic, 0)
                else:
                    counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
            wanted = [c for c in reader.connections if c.topic.rsplit('/', 1)[-1] in (
                GROUND_TRUTH.leaf, CONTROLLER_STATE.leaf, TORQUE_REFERENCE.leaf)
                or c.topic in (VEHICLE_VELOCITY.name(), GEAR_COLLISIONS.name(),
                               SIM_DIAGNOSTICS.name())]
            for conn, _, raw in reader.messages(connections=wanted):
                m = reader.deserialize(raw, conn.msgtype)
                leaf = conn.topic.rsplit('/', 1)[-1]
                wheel = conn.topic.strip('/').split('/')[0]
                if leaf == 'ground_truth':
                    rows = gt.setdefault(wheel, [])
                    for x in samples_of(m):
                        rows.append((
                            _stamp_ns(x.header), x.torsion_angle_rad, x.torsional_velocity_radps,
                            x.joint_torque_nm, x.motor_torque_nm, x.load_velocity_radps,
                            x.backlash_width_rad))
                        counts[conn.topic] += 1
                elif leaf == 'controller_state':
                    rows = cs.setdefault(wheel, [])
                    for x in samples_of(m):
                        methods.add(x.method)
                        rows.append((
                            _stamp_ns(x.header), x.reference_nm, x.joint_torque_estimate_nm,
                            x.joint_torque_reference_filtered_nm))
                        counts[conn.topic] += 1
                elif leaf == 'torque_reference':
                    t0 = _stamp_ns(m.header)
                    times = np.array([(t0 + duration_ns(p.time_from_start)) / 1e9
                                      for p in m.points])
                    eff = np.array([p.effort[0] if len(p.effort) else math.nan for p in m.points])
                    refs[wheel] = (m.joint_names[0] if len(m.joint_names) else '', times, eff)
                elif conn.topic == VEHICLE_VELOCITY.name():
                    vel.append((_stamp_ns(m.header), m.twist.linear.x))
                elif conn.topic == SIM_DIAGNOSTICS.name():
                    for st in m.status:   # the newest counts win (they only grow)
                        values = {kv.key: kv.value for kv in st.values}
                        if st.name.startswith('rgiwm_sim/') and 'rejected_commands' in values:
                            rejections[st.name.split('/', 1)[1]] = {
                                k[len('rejected_'):]: int(v) for k, v in values.items()
                                if k.startswith('rejected_') and k != 'rejected_commands'
                                and v.isdigit() and int(v)}
                elif conn.topic == GEAR_COLLISIONS.name():
                    cols.setdefault(m.wheel, []).append((
                        _stamp_ns(m.header), int(m.index), int(m.flank),
                        float(m.torsional_velocity_radps)))
    except Exception as err:
        raise BagDataError(f'{bag}: cannot read the bag: {err}') from err

    notes: list[str] = []
    method = str(run_info.get('method') or '')
    if methods:
        from_msgs = methods.pop() if len(methods) == 1 else ''
        if method in ('', 'unknown'):
            method = from_msgs
        elif from_msgs and from_msgs != method:
            notes.append(f'run.yaml says method {method!r}, controller_state says {from_msgs!r}')
    method = method or 'unknown'

    wheels: dict[str, WheelSeries] = {}
    filtered: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for wheel in sorted(gt):
        g = np.array(sorted(gt[wheel]), dtype=np.float64)
        c = np.array(sorted(cs.get(wheel, [])), dtype=np.float64).reshape(-1, 4)
        g_st = np.array([row[0] for row in sorted(gt[wheel])], dtype=np.int64)
        c_st = np.array([row[0] for row in sorted(cs.get(wheel, []))], dtype=np.int64)
        if np.any(np.diff(g_st) <= 0):
            notes.append(f'{wheel}: ground-truth stamps not strictly increasing')
        wheels[wheel] = WheelSeries(
            wheel=wheel, method=method, gt_stamp_ns=g_st, torsion_angle_rad=g[:, 1],
            torsional_velocity_radps=g[:, 2], joint_torque_nm=g[:, 3], motor_torque_nm=g[:, 4],
            load_velocity_radps=g[:, 5], backlash_width_rad=g[:, 6], cs_stamp_ns=c_st,
            cs_reference_nm=c[:, 1], cs_estimate_nm=c[:, 2])
        filtered[wheel] = (c_st, c[:, 3])
        if wheel not in cs:
            notes.append(f'{wheel}: no controller_state: no reference, no estimate')
    if not wheels:
        raise BagDataError(f'{bag}: no <wheel>/ground_truth messages (a simulator run is needed '
                           'for the metrics)')
    notes += data_checks(wheels, counts)
    vehicle = None
    if vel:
        v = sorted(vel)
        vehicle = VehicleSeries(np.array([x[0] for x in v], dtype=np.int64),
                                np.array([x[1] for x in v], dtype=np.float64))
    sim_cols = {w: [Collision(s, i, f, dw) for s, i, f, dw in sorted(lst)]
                for w, lst in cols.items()}

    drivetrain = {w: WheelParams() for w in wheels}
    source = 'Table III defaults (no plant file attached to the run)'
    found = None
    if plant_file is not None:
        found = (drivetrain_from_plant_file(plant_file, wheels), str(plant_file))
    else:
        found = _find_drivetrain(bag, run_info, wheels)
    if found:
        drivetrain, source = found
    # A pre-meshed run's metrics count from its reference start (the pre-meshing contact is
    # made on purpose; docs/metrics.md).
    starts = {w: s.reference_start_s for w, s in load_pre_mesh(bag).items()
              if math.isfinite(s.reference_start_s)}
    return RunData(bag, method, str(run_info.get('scenario') or ''), run_info, wheels, vehicle,
                   sim_cols, filtered, refs, counts, drivetrain, source, notes,
                   {w: r for w, r in rejections.items() if r}, metrics_from_s=starts)

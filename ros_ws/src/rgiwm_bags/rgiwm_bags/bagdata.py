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
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple
from collections.abc import Callable, Iterable

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import ReaderError as Rosbag2ReaderError
from rosbags.serde import SerdeError

from rgiwm_bags.premesh_data import PreMeshSummary, summarise
from rgiwm_common import WHEELS, ParameterError, read_yaml
from rgiwm_common.contract import (CONTROLLER_STATE, GEAR_COLLISIONS, GROUND_TRUTH,
                                   SIM_DIAGNOSTICS, TORQUE_REFERENCE, VEHICLE_VELOCITY, Topic,
                                   duration_ns, header_stamp_ns, samples_of, time_ns)
from rgiwm_common.metrics import Collision, VehicleSeries, WheelSeries
from rgiwm_common.plant_params import WheelParams, load_plant_params
from rgiwm_sim.diagnostics import rejections_of, wheel_of_status

__all__ = ['BagDataError', 'DiagnosticStatusRecord', 'READERS', 'RunData', 'data_checks',
           'drivetrain_from_plant_file', 'load_run']


class BagDataError(Exception):
    """A bag cannot be read as an rgiwm run (missing, unreadable, no usable topic)."""


class DiagnosticStatusRecord(NamedTuple):
    """One DiagnosticStatus of a recorded diagnostics message."""

    name: str
    level: int
    message: str
    values: dict[str, str]


@dataclass
class RunData:
    """One run read from its bag.

    wheels: per wheel with ground truth; vehicle: /vehicle/velocity (None if absent);
    sim_collisions: /gear_collisions as published online by the simulator, per wheel;
    filtered_reference_nm: per wheel (stamps ns, Q_TsOB-filtered Ts* [N m]) from controller_state;
    references: the latched torque_reference per wheel (joint name, times s, efforts N m);
    drivetrain: per wheel, for the conventional reference; drivetrain_source says from where.
    sim_rejections: per wheel, the simulator's rejected motor-torque commands by reason (its
    last /sim/diagnostics, keys of rgiwm_sim.diagnostics; docs/topics.md), only the reasons
    that occurred.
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
    #: per wheel, the pre-meshing summary (rgiwm_bags.premesh_data; {} without pre-meshing);
    #: None: not read with the run (a RunData built in memory): read from the bag when asked
    pre_mesh: dict[str, PreMeshSummary] | None = None
    #: every diagnostics message of the bag, per topic in the order recorded, as its statuses
    #: (for the CAN path, emergency-stop and compute-time readers); None as for pre_mesh
    diagnostics: dict[str, list[list[DiagnosticStatusRecord]]] | None = None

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
    """Read a bag directory (or its .mcap) into a RunData, in one pass over its messages.

    ``plant_file`` overrides the plant parameter file attached to the run (run.yaml). Raises
    BagDataError for a missing or unreadable bag (naming the topic and the field that cannot be
    read) or one without ground truth nor controller state.
    """
    bag = _bag_directory(Path(bag))
    run_info = _read_run_info(bag)
    raw = _read_messages(bag)
    notes: list[str] = []
    method = _method_of(run_info, raw.methods, notes)
    wheels, filtered = _wheel_series(raw, method, notes)
    if not wheels:
        raise BagDataError(f'{bag}: no <wheel>/ground_truth messages (a simulator run is needed '
                           'for the metrics)')
    notes += data_checks(wheels, raw.counts)
    vehicle = None
    if raw.velocity:
        v = sorted(raw.velocity)
        vehicle = VehicleSeries(np.array([x[0] for x in v], dtype=np.int64),
                                np.array([x[1] for x in v], dtype=np.float64))
    sim_cols = {w: [Collision(s, i, f, dw) for s, i, f, dw in sorted(lst)]
                for w, lst in raw.collisions.items()}
    drivetrain, source = _drivetrain_of(bag, run_info, wheels, plant_file)
    pre_mesh = raw.pre_mesh_summaries()
    # A pre-meshed run's metrics count from its reference start (the pre-meshing contact is
    # made on purpose; docs/metrics.md).
    starts = {w: s.reference_start_s for w, s in pre_mesh.items()
              if math.isfinite(s.reference_start_s)}
    return RunData(bag, method, str(run_info.get('scenario') or ''), run_info, wheels, vehicle,
                   sim_cols, filtered, raw.references, raw.counts, drivetrain, source, notes,
                   {w: r for w, r in raw.rejections.items() if r}, metrics_from_s=starts,
                   pre_mesh=pre_mesh, diagnostics=raw.diagnostics)


def _bag_directory(bag: Path) -> Path:
    """The bag directory of a directory or its .mcap; BagDataError if it is none."""
    if bag.is_file() and bag.suffix == '.mcap':
        bag = bag.parent
    if not bag.exists():
        raise BagDataError(f'{bag}: no such bag')
    if not bag.is_dir():
        raise BagDataError(f'{bag}: not a bag directory (nor its .mcap file)')
    if not (bag / 'metadata.yaml').is_file():
        raise BagDataError(f'{bag}: no metadata.yaml; if the recorder was killed, run '
                           f'"bag_reindex {bag}" first')
    return bag


def _read_run_info(bag: Path) -> dict[str, Any]:
    """The run's run.yaml as a mapping ({} when the bag has none)."""
    if not (bag / 'run.yaml').is_file():
        return {}
    try:
        run_info = read_yaml(bag / 'run.yaml', 'run.yaml') or {}
    except ParameterError as err:
        raise BagDataError(str(err)) from err
    if not isinstance(run_info, dict):
        raise BagDataError(f'{bag / "run.yaml"}: expected a mapping, got '
                           f'{type(run_info).__name__}')
    return run_info


@dataclass
class _RawRun:
    """What one pass over a bag's messages collects, topic by topic (the readers below)."""

    counts: dict[str, int] = field(default_factory=dict)
    ground_truth: dict[str, list[tuple]] = field(default_factory=dict)
    controller_state: dict[str, list[tuple]] = field(default_factory=dict)
    #: per wheel, (stamp_ns, phase, command_nm, detected_s, dtheta_at_mesh_rad) per sample;
    #: None once a sample without the pre-meshing fields was read (an older bag)
    pre_mesh: dict[str, list[tuple]] | None = field(default_factory=dict)
    methods: set[str] = field(default_factory=set)
    references: dict[str, tuple[str, np.ndarray, np.ndarray]] = field(default_factory=dict)
    velocity: list[tuple[int, float]] = field(default_factory=list)
    collisions: dict[str, list[tuple]] = field(default_factory=dict)
    rejections: dict[str, dict[str, int]] = field(default_factory=dict)
    diagnostics: dict[str, list[list[DiagnosticStatusRecord]]] = field(default_factory=dict)

    def pre_mesh_summaries(self) -> dict[str, PreMeshSummary]:
        """Per wheel, the pre-meshing summary ({} without pre-meshing)."""
        if self.pre_mesh is None:
            return {}
        summaries = {w: summarise(w, rows) for w, rows in self.pre_mesh.items()}
        return {w: s for w, s in summaries.items() if s is not None}


#: A reader gets the run being collected, the wheel (None for a global topic), the topic's
#: absolute name and one deserialised message.
Reader = Callable[[_RawRun, 'str | None', str, Any], None]


def _read_ground_truth(run: _RawRun, wheel: str | None, topic: str, m: Any) -> None:
    rows = run.ground_truth.setdefault(wheel, [])
    for x in samples_of(m):
        rows.append((
            _stamp_ns(x.header), x.torsion_angle_rad, x.torsional_velocity_radps,
            x.joint_torque_nm, x.motor_torque_nm, x.load_velocity_radps, x.backlash_width_rad))
        run.counts[topic] += 1


def _read_controller_state(run: _RawRun, wheel: str | None, topic: str, m: Any) -> None:
    rows = run.controller_state.setdefault(wheel, [])
    for x in samples_of(m):
        run.methods.add(x.method)
        rows.append((
            _stamp_ns(x.header), x.reference_nm, x.joint_torque_estimate_nm,
            x.joint_torque_reference_filtered_nm))
        run.counts[topic] += 1
        _collect_pre_mesh(run, wheel, x)


def _collect_pre_mesh(run: _RawRun, wheel: str | None, x: Any) -> None:
    """The pre-meshing fields of one controller-state sample of a wheel of the contract."""
    if run.pre_mesh is None or wheel not in WHEELS:
        return
    if not hasattr(x, 'phase'):
        run.pre_mesh = None     # a bag recorded before the fields: no summary
        return
    run.pre_mesh.setdefault(wheel, []).append((
        header_stamp_ns(x), int(x.phase), float(x.motor_torque_command_nm),
        float(x.mesh_detected_time_s), float(x.torsion_angle_at_mesh_rad)))


def _read_torque_reference(run: _RawRun, wheel: str | None, topic: str, m: Any) -> None:
    t0 = _stamp_ns(m.header)
    times = np.array([(t0 + duration_ns(p.time_from_start)) / 1e9 for p in m.points])
    eff = np.array([p.effort[0] if len(p.effort) else math.nan for p in m.points])
    run.references[wheel] = (m.joint_names[0] if len(m.joint_names) else '', times, eff)


def _read_vehicle_velocity(run: _RawRun, wheel: str | None, topic: str, m: Any) -> None:
    run.velocity.append((_stamp_ns(m.header), m.twist.linear.x))


def _read_gear_collisions(run: _RawRun, wheel: str | None, topic: str, m: Any) -> None:
    run.collisions.setdefault(m.wheel, []).append((
        _stamp_ns(m.header), int(m.index), int(m.flank), float(m.torsional_velocity_radps)))


def _read_sim_diagnostics(run: _RawRun, wheel: str | None, topic: str, m: Any) -> None:
    """The simulator's rejected commands per wheel (rgiwm_sim.diagnostics' keys); the newest
    counts win (they only grow)."""
    for st in m.status:
        values = {kv.key: kv.value for kv in st.values}
        sim_wheel = wheel_of_status(st.name, values)
        if sim_wheel is not None:
            run.rejections[sim_wheel] = rejections_of(values)


#: The reader of each topic the metrics need, by its contract topic. Per-wheel topics are
#: matched by their last name part in any namespace, global ones by their name.
READERS: dict[Topic, Reader] = {
    GROUND_TRUTH: _read_ground_truth,
    CONTROLLER_STATE: _read_controller_state,
    TORQUE_REFERENCE: _read_torque_reference,
    VEHICLE_VELOCITY: _read_vehicle_velocity,
    GEAR_COLLISIONS: _read_gear_collisions,
    SIM_DIAGNOSTICS: _read_sim_diagnostics,
}
_BY_LEAF = {t.leaf: t for t in READERS if t.per_wheel}
_BY_NAME = {t.name(): t for t in READERS if not t.per_wheel}
_DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'


def _reader_of(topic: str) -> tuple[Reader, str | None] | None:
    """The reader and the wheel (namespace; None for a global topic) of a topic, if any."""
    if topic in _BY_NAME:
        return READERS[_BY_NAME[topic]], None
    leaf = topic.rsplit('/', 1)[-1]
    if leaf in _BY_LEAF:
        return READERS[_BY_LEAF[leaf]], topic.strip('/').split('/')[0]
    return None


def _keep_diagnostics(run: _RawRun, topic: str, m: Any) -> None:
    """Every diagnostics message as its statuses, for the readers of a RunData's diagnostics
    (CAN path, emergency stop, compute time): the bag is not read again for them."""
    run.diagnostics.setdefault(topic, []).append([
        DiagnosticStatusRecord(st.name, _level_of(st.level), st.message,
                               {kv.key: kv.value for kv in st.values})
        for st in m.status])


def _level_of(level: Any) -> int:
    """A DiagnosticStatus level (a byte, as rosbags may deserialise it) as an int."""
    if isinstance(level, (bytes, bytearray)):
        return int.from_bytes(bytes(level), 'little')
    return int(level)


def _count_connections(run: _RawRun, connections: Iterable[Any]) -> None:
    """Messages per topic; the batched topics are counted by their samples (by the readers)."""
    batched = (GROUND_TRUTH.leaf, CONTROLLER_STATE.leaf)
    for c in connections:
        if c.topic.rsplit('/', 1)[-1] in batched:
            run.counts.setdefault(c.topic, 0)
        else:
            run.counts[c.topic] = run.counts.get(c.topic, 0) + c.msgcount


def _read_messages(bag: Path) -> _RawRun:
    """One pass over the bag: each wanted message to its topic's reader. BagDataError naming
    the bag, the topic and the field when one cannot be read."""
    run = _RawRun()
    topic = '(opening the bag)'
    try:
        with AnyReader([bag]) as reader:
            _count_connections(run, reader.connections)
            wanted = [c for c in reader.connections
                      if _reader_of(c.topic) or c.msgtype == _DIAGNOSTIC_ARRAY]
            for conn, _, data in reader.messages(connections=wanted):
                topic = conn.topic
                _read_one(run, topic, reader.deserialize(data, conn.msgtype), conn.msgtype)
    except AttributeError as err:
        raise BagDataError(f'{bag}: {topic}: no field {err.name!r} in its messages '
                           f'({err})') from err
    except (TypeError, ValueError, IndexError) as err:
        raise BagDataError(f'{bag}: {topic}: a field that cannot be read: {err}') from err
    except (AnyReaderError, Rosbag2ReaderError, SerdeError, OSError, struct.error) as err:
        raise BagDataError(f'{bag}: cannot read the bag: {topic}: {err}') from err
    return run


def _read_one(run: _RawRun, topic: str, m: Any, msgtype: str) -> None:
    found = _reader_of(topic)
    if found is not None:
        reader, wheel = found
        reader(run, wheel, topic, m)
    if msgtype == _DIAGNOSTIC_ARRAY:
        _keep_diagnostics(run, topic, m)


def _method_of(run_info: dict[str, Any], methods: set[str], notes: list[str]) -> str:
    """The run's method: run.yaml's, else the controller state's (a disagreement noted)."""
    method = str(run_info.get('method') or '')
    if methods:
        from_msgs = next(iter(methods)) if len(methods) == 1 else ''
        if method in ('', 'unknown'):
            method = from_msgs
        elif from_msgs and from_msgs != method:
            notes.append(f'run.yaml says method {method!r}, controller_state says {from_msgs!r}')
    return method or 'unknown'


def _wheel_series(raw: _RawRun, method: str, notes: list[str]
                  ) -> tuple[dict[str, WheelSeries], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Per wheel with ground truth, its series and its filtered reference (stamps, N m)."""
    wheels: dict[str, WheelSeries] = {}
    filtered: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for wheel in sorted(raw.ground_truth):
        gt_rows = sorted(raw.ground_truth[wheel])
        cs_rows = sorted(raw.controller_state.get(wheel, []))
        g = np.array(gt_rows, dtype=np.float64)
        c = np.array(cs_rows, dtype=np.float64).reshape(-1, 4)
        g_st = np.array([row[0] for row in gt_rows], dtype=np.int64)
        c_st = np.array([row[0] for row in cs_rows], dtype=np.int64)
        if np.any(np.diff(g_st) <= 0):
            notes.append(f'{wheel}: ground-truth stamps not strictly increasing')
        wheels[wheel] = WheelSeries(
            wheel=wheel, method=method, gt_stamp_ns=g_st, torsion_angle_rad=g[:, 1],
            torsional_velocity_radps=g[:, 2], joint_torque_nm=g[:, 3], motor_torque_nm=g[:, 4],
            load_velocity_radps=g[:, 5], backlash_width_rad=g[:, 6], cs_stamp_ns=c_st,
            cs_reference_nm=c[:, 1], cs_estimate_nm=c[:, 2])
        filtered[wheel] = (c_st, c[:, 3])
        if wheel not in raw.controller_state:
            notes.append(f'{wheel}: no controller_state: no reference, no estimate')
    return wheels, filtered


def _drivetrain_of(bag: Path, run_info: dict[str, Any], wheels: Iterable[str],
                   plant_file: str | Path | None) -> tuple[dict[str, WheelParams], str]:
    """Per wheel, the drivetrain for the conventional reference, and where it comes from."""
    if plant_file is not None:
        return drivetrain_from_plant_file(plant_file, wheels), str(plant_file)
    found = _find_drivetrain(bag, run_info, wheels)
    if found:
        return found
    return ({w: WheelParams() for w in wheels},
            'Table III defaults (no plant file attached to the run)')

"""The pre-meshing start as recorded: read, summarised, printed, drawn. No ROS import.

The controller state (rgiwm_interfaces/WheelControllerState, docs/topics.md) carries per step
``phase`` (0 reference, 1 pre_mesh, 2 hold, 3 fault), ``mesh_detected_time_s`` and
``torsion_angle_at_mesh_rad`` (NaN until the detection). Bags of runs before these fields, and
runs without pre-meshing (every step phase 0, no detection), have no summary.

Three small hooks for the report and the rerun export (kept here so that those modules change
by one call each):

- :func:`load_pre_mesh` (bag -> per-wheel :class:`PreMeshSummary`; rgiwm_bags.bagdata reads
  the same fields in its one pass, :func:`pre_mesh_of` takes them from the RunData);
- :func:`pre_mesh_report_lines` (one line per wheel for the run's table, via
  :func:`format_pre_mesh`): report.py prints them after each run's table;
- :func:`log_pre_mesh_rerun` (a ``phase`` series per wheel in the rerun recording):
  rerun_export.export calls it per run.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Mapping
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from rgiwm_common.contract import (CONTROLLER_STATE, WHEELS, header_stamp_ns, samples_of,
                                   topic_by_name)

__all__ = ['PreMeshSummary', 'load_pre_mesh', 'pre_mesh_of', 'summarise', 'format_pre_mesh',
           'log_pre_mesh_rerun', 'pre_mesh_report_lines', 'PHASE_NAMES']

PHASE_REFERENCE, PHASE_PRE_MESH, PHASE_HOLD, PHASE_FAULT = 0, 1, 2, 3
PHASE_NAMES = {0: 'reference', 1: 'pre_mesh', 2: 'hold', 3: 'fault'}


@dataclass(frozen=True)
class PreMeshSummary:
    """One wheel's pre-meshing phase as its controller recorded it."""

    wheel: str
    stamp_ns: np.ndarray            #: controller-state stamps [ns]
    phase: np.ndarray               #: phase per stamp (uint8 values above)
    command_nm: np.ndarray          #: motor-torque command per stamp [N m]
    detected_time_s: float          #: stamp of the detection [s] (NaN: none)
    dtheta_at_detection_rad: float  #: measured torsion angle then [rad] (NaN: none)
    reference_start_s: float        #: first stamp in phase reference after the phase [s]
    fault_time_s: float             #: first stamp in phase fault [s] (NaN: none)
    max_abs_torque_nm: float        #: largest |command| during pre_mesh and hold [N m]
    torque_at_detection_nm: float   #: the command at the detection [N m]
    torque_at_rest_nm: float        #: the first command of the phase (motor at rest) [N m]

    @property
    def faulted(self) -> bool:
        """True when the phase timed out."""
        return not math.isnan(self.fault_time_s)


def summarise(wheel: str, rows: list[tuple]) -> PreMeshSummary | None:
    """Rows (stamp_ns, phase, command_nm, detected_s, dtheta_at_mesh_rad) -> a summary, or None
    when the run had no pre-meshing (every phase 0)."""
    if not rows:
        return None
    rows = sorted(rows)
    st = np.array([r[0] for r in rows], dtype=np.int64)
    ph = np.array([r[1] for r in rows], dtype=np.uint8)
    cmd = np.array([r[2] for r in rows], dtype=np.float64)
    det = np.array([r[3] for r in rows], dtype=np.float64)
    dth = np.array([r[4] for r in rows], dtype=np.float64)
    if not np.any(ph != PHASE_REFERENCE):
        return None
    known = np.flatnonzero(np.isfinite(det))
    detected_s = float(det[known[0]]) if known.size else math.nan
    dtheta = float(dth[known[0]]) if known.size else math.nan
    in_phase = (ph == PHASE_PRE_MESH) | (ph == PHASE_HOLD)
    pre_end = np.flatnonzero(in_phase)
    after = np.flatnonzero(ph == PHASE_REFERENCE)
    after = after[after > pre_end[-1]] if pre_end.size else after
    faults = np.flatnonzero(ph == PHASE_FAULT)
    k_det = (np.flatnonzero(st == round(detected_s * 1e9)) if known.size
             else np.array([], dtype=np.int64))
    return PreMeshSummary(
        wheel=wheel, stamp_ns=st, phase=ph, command_nm=cmd, detected_time_s=detected_s,
        dtheta_at_detection_rad=dtheta,
        reference_start_s=float(st[after[0]]) * 1e-9 if after.size else math.nan,
        fault_time_s=float(st[faults[0]]) * 1e-9 if faults.size else math.nan,
        max_abs_torque_nm=float(np.abs(cmd[in_phase]).max()) if in_phase.any() else math.nan,
        torque_at_detection_nm=float(cmd[k_det[0]]) if k_det.size else math.nan,
        torque_at_rest_nm=float(cmd[in_phase][0]) if in_phase.any() else math.nan)


def load_pre_mesh(bag: str | Path) -> dict[str, PreMeshSummary]:
    """Per wheel, the pre-meshing summary of a bag directory ({} when there was none, or the
    bag predates the fields). Read once per bag and process (the report and the rerun export
    both ask)."""
    bag = Path(bag)
    if not (bag / 'metadata.yaml').is_file():
        return {}   # not a recorded bag (a RunData built in memory)
    return _load(str(bag.resolve()))


@functools.lru_cache(maxsize=8)
def _load(bag: str) -> dict[str, PreMeshSummary]:
    rows: dict[str, list[tuple]] = {}
    with AnyReader([Path(bag)]) as reader:
        conns = [c for c in reader.connections
                 if c.topic in CONTROLLER_STATE.names(WHEELS)]
        for conn, _, raw in reader.messages(connections=conns):
            _, wheel = topic_by_name(conn.topic)
            out_rows = rows.setdefault(wheel, [])
            for x in samples_of(reader.deserialize(raw, conn.msgtype)):   # batches of samples
                if not hasattr(x, 'phase'):
                    return {}
                out_rows.append((
                    header_stamp_ns(x), int(x.phase),
                    float(x.motor_torque_command_nm), float(x.mesh_detected_time_s),
                    float(x.torsion_angle_at_mesh_rad)))
    out = {}
    for wheel, r in rows.items():
        s = summarise(wheel, r)
        if s is not None:
            out[wheel] = s
    return out


def _true_dtheta_at(series: Any, time_s: float) -> float:
    """The ground-truth torsion angle [rad] at ``time_s`` (NaN when unknown)."""
    if series is None or math.isnan(time_s) or not len(series.gt_stamp_ns):
        return math.nan
    k = int(np.searchsorted(series.gt_stamp_ns, round(time_s * 1e9)))
    return float(series.torsion_angle_rad[min(k, len(series.gt_stamp_ns) - 1)])


def format_pre_mesh(summaries: Mapping[str, PreMeshSummary],
                    wheels: Mapping[str, Any] | None = None) -> list[str]:
    """One line per wheel for the run's table; ``wheels`` (RunData.wheels) adds the true
    torsion angle and flank at the reference start (ground truth, the simulator's)."""
    out = []
    for name in sorted(summaries):
        s = summaries[name]
        if s.faulted:
            out.append(f'  {name}: PRE-MESH FAILED: no contact on the negative flank; timeout at '
                       f'{s.fault_time_s:.3f} s, zero torque since (largest |Tm| '
                       f'{s.max_abs_torque_nm:.3f} N m)')
            continue
        line = (f'  {name}: pre-mesh detected at {s.detected_time_s:.3f} s, dtheta '
                f'{s.dtheta_at_detection_rad:+.5f} rad; torque {s.torque_at_rest_nm:+.3f} N m '
                f'(at detection {s.torque_at_detection_nm:+.3f}, largest |Tm| '
                f'{s.max_abs_torque_nm:.3f} N m); reference from {s.reference_start_s:.3f} s')
        series = (wheels or {}).get(name)
        true = _true_dtheta_at(series, s.reference_start_s)
        if not math.isnan(true):
            half = float(series.half_backlash_rad[0])
            flank = ('negative flank' if true <= -half else
                     'positive flank' if true >= half else 'in the gap')
            line += f', true dtheta then {true:+.5f} rad ({flank})'
        out.append(line)
    return out


def pre_mesh_of(run: Any) -> dict[str, PreMeshSummary]:
    """A RunData's pre-meshing summaries: those read with the run (rgiwm_bags.bagdata), else
    (a RunData built in memory) its bag's."""
    found = getattr(run, 'pre_mesh', None)
    return load_pre_mesh(run.path) if found is None else found


def pre_mesh_report_lines(run: Any) -> list[str]:
    """The report's pre-meshing block for a RunData ([] without pre-meshing)."""
    lines = format_pre_mesh(pre_mesh_of(run), run.wheels)
    return ['  pre-meshing start'] + lines if lines else []


def log_pre_mesh_rerun(rec: Any, run: Any, root: str, timeline: str) -> None:
    """The phase per stamp as a series ``/<root>/<wheel>/phase`` (0 reference, 1 pre_mesh,
    2 hold, 3 fault) of the rerun recording ``rec``, for a RunData with pre-meshing."""
    for wheel, summary in pre_mesh_of(run).items():
        _log_phase(rec, f'/{root}/{wheel}', summary, root, timeline)


def _log_phase(rec: Any, base: str, summary: PreMeshSummary, root: str, timeline: str) -> None:
    import rerun as rr  # noqa: PLC0415 - rerun only when a recording is written
    path = f'{base}/phase'
    rec.log(path, rr.SeriesLines(colors=[[120, 120, 120, 255]],
                                 names=[f'{root}: phase (0 ref, 1 pre-mesh, 2 hold, 3 fault)']),
            static=True)
    rr.send_columns(path, indexes=[rr.TimeColumn(timeline, duration=summary.stamp_ns.astype(
        'timedelta64[ns]'))], columns=rr.Scalars.columns(
            scalars=summary.phase.astype(np.float64)), recording=rec)

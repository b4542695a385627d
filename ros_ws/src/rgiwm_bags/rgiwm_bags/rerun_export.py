"""``rerun_export``: bags -> one rerun recording (.rrd) with the paper's Fig. 7 panels per wheel.

Every run goes under its own entity root (``/conventional/...``, ``/proposed/...``, else the
bag's name), so two runs overlay in the same views as in the paper. Time line ``sim_time``:
the messages' header stamps (a duration; simulation time in the simulator). Entities per run
(units in the names)::

    /<run>/vehicle/speed_mps                               (a) vehicle speed V
    /<run>/<wheel>/motor_torque_nm                         (b) motor torque Tm (applied)
    /<run>/<wheel>/joint_torque/{true,reference,estimate}_nm   (c) Ts, its reference, the estimate
    /<run>/<wheel>/torsion_angle_rad                       (d) dtheta
    /<run>/<wheel>/backlash_rad                            (d) the borders +L/2 and -L/2 (two
                                                           series; once per wheel if L is common)
    /<run>/<wheel>/collisions                              (d) collision events (points at dtheta)

Scalars are sent with ``send_columns`` (one call per series, not per sample). The default
blueprint lays out one column per wheel with the four time-series views (a)-(d). Usage::

    rerun_export BAG [BAG ...] -o FILE.rrd [--plant FILE]
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from rgiwm_bags.bagdata import BagDataError, RunData, load_run
from rgiwm_bags.premesh_data import load_pre_mesh, log_pre_mesh_rerun
from rgiwm_common.metrics import RunMetrics, compute_run_metrics, joint_torque_reference_nm

__all__ = ['PANELS', 'blueprint', 'entity_roots', 'export', 'main']

TIMELINE = 'sim_time'

#: run label -> RGB; other labels get the fallback colours in order.
RUN_COLORS = {'conventional': (31, 119, 180), 'proposed': (214, 39, 40)}
_FALLBACK = [(44, 160, 44), (148, 103, 189), (140, 86, 75), (227, 119, 194)]

#: panel key -> (title, y unit)
PANELS = {
    'a': ('(a) vehicle speed', 'm/s'),
    'b': ('(b) motor torque', 'N m'),
    'c': ('(c) joint torque', 'N m'),
    'd': ('(d) torsion angle', 'rad'),
}


def entity_roots(runs: Sequence[RunData]) -> list[str]:
    """A unique entity root per run: its method, else the bag name (suffixed when repeated)."""
    roots: list[str] = []
    for r in runs:
        base = ''.join(c if c.isalnum() or c in '_-' else '_' for c in r.label)
        name, n = base, 2
        while name in roots:
            name, n = f'{base}_{n}', n + 1
        roots.append(name)
    return roots


def blueprint(roots: Sequence[str], wheels: Sequence[str],
              phase_panel: bool = False):  # -> rrb.Blueprint
    """One column per wheel, views (a)-(d) each showing every run (and the pre-meshing phase
    when ``phase_panel``)."""
    import rerun.blueprint as rrb
    # the curves rise to the right (start-up): the legend goes where they are not
    legend = rrb.Corner2D.LeftTop
    columns = []
    for w in wheels:
        views = [
            rrb.TimeSeriesView(name=f'{PANELS["a"][0]} [{PANELS["a"][1]}], {w}', origin='/', plot_legend=legend,
                               contents=[f'/{r}/vehicle/speed_mps' for r in roots]),
            rrb.TimeSeriesView(name=f'{PANELS["b"][0]} [{PANELS["b"][1]}], {w}', origin='/', plot_legend=legend,
                               contents=[f'/{r}/{w}/motor_torque_nm' for r in roots]),
            rrb.TimeSeriesView(name=f'{PANELS["c"][0]} [{PANELS["c"][1]}], {w}', origin='/', plot_legend=legend,
                               contents=[f'/{r}/{w}/joint_torque/**' for r in roots]),
            rrb.TimeSeriesView(name=f'{PANELS["d"][0]} [{PANELS["d"][1]}], {w}', origin='/', plot_legend=legend,
                               contents=[e for r in roots for e in (
                                   f'/{r}/{w}/torsion_angle_rad', f'/{r}/{w}/backlash_rad',
                                   f'/{r}/{w}/collisions')]),
        ]
        if phase_panel:   # issue 12: the pre-meshing phase (rgiwm_bags.premesh_data)
            views.append(rrb.TimeSeriesView(
                name=f'phase (0 ref, 1 pre-mesh, 2 hold, 3 fault), {w}', origin='/',
                plot_legend=legend, contents=[f'/{r}/{w}/phase' for r in roots]))
        columns.append(rrb.Vertical(*views, name=w))
    return rrb.Blueprint(rrb.Horizontal(*columns), collapse_panels=True)


def _series(rec, path: str, stamps_ns: np.ndarray, values: np.ndarray) -> None:
    import rerun as rr
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    keep = np.all(np.isfinite(values.reshape(values.shape[0], -1)), axis=1)
    rr.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=stamps_ns[keep].astype('timedelta64[ns]'))],
                    columns=rr.Scalars.columns(scalars=values[keep]), recording=rec)


def export(runs: Sequence[RunData], metrics: Sequence[RunMetrics], path: str | Path,
           application_id: str = 'rgiwm') -> Path:
    """Write the runs (with their metrics, for the collisions) to ``path`` (.rrd)."""
    import rerun as rr
    path = Path(path)
    roots = entity_roots(runs)
    wheels = sorted({w for r in runs for w in r.wheels})
    rec = rr.RecordingStream(application_id, recording_id=f'rgiwm-{"-".join(roots)}')
    phase_panel = any(load_pre_mesh(r.path) for r in runs)
    rec.save(str(path), default_blueprint=blueprint(roots, wheels, phase_panel))
    fallback = iter(_FALLBACK)
    drawn_borders: dict[str, list[np.ndarray]] = {}
    for run, m, root in zip(runs, metrics, roots):
        rgb = RUN_COLORS.get(run.method) or next(fallback, (90, 90, 90))
        color = list(rgb) + [255]
        light = [int(c + (255 - c) * 0.45) for c in rgb] + [255]
        dark = [int(c * 0.55) for c in rgb] + [255]
        if run.vehicle is not None:
            p = f'/{root}/vehicle/speed_mps'
            rec.log(p, rr.SeriesLines(colors=[color], names=[f'{root}: V [m/s]']), static=True)
            _series(rec, p, run.vehicle.stamp_ns, run.vehicle.speed_mps)
        for wheel, s in run.wheels.items():
            base = f'/{root}/{wheel}'
            ref = joint_torque_reference_nm(s, run.drivetrain.get(wheel))
            ref_name = 'Ts* [N m]' if run.method != 'conventional' else 'Ts transmitted by Tm* [N m]'
            lines = [
                ('motor_torque_nm', color, 'Tm [N m]', s.gt_stamp_ns, s.motor_torque_nm),
                ('joint_torque/true_nm', color, 'Ts [N m]', s.gt_stamp_ns, s.joint_torque_nm),
                ('joint_torque/reference_nm', light, ref_name, s.gt_stamp_ns, ref),
                ('joint_torque/estimate_nm', dark, 'Ts estimate [N m]', s.cs_stamp_ns,
                 s.cs_estimate_nm),
                ('torsion_angle_rad', color, 'dtheta [rad]', s.gt_stamp_ns, s.torsion_angle_rad),
            ]
            for leaf, c, name, st, val in lines:
                if not np.any(np.isfinite(val)):
                    continue  # e.g. no estimate in the conventional method
                rec.log(f'{base}/{leaf}', rr.SeriesLines(colors=[c], names=[f'{root}: {name}']),
                        static=True)
                _series(rec, f'{base}/{leaf}', st, val)
            # backlash borders +-L/2 per sample, one entity with two series; drawn once per
            # wheel when the runs share the same L (the paper's case), else per run
            half = 0.5 * s.backlash_width_rad
            if not any(np.array_equal(half, h) for h in drawn_borders.setdefault(wheel, [])):
                drawn_borders[wheel].append(half)
                rec.log(f'{base}/backlash_rad', rr.SeriesLines(
                    colors=[[0, 0, 0, 255]] * 2, widths=[1.0] * 2,
                    names=[f'{root}: +L/2 [rad]', f'{root}: -L/2 [rad]']), static=True)
                _series(rec, f'{base}/backlash_rad', s.gt_stamp_ns, np.column_stack([half, -half]))
            cols = m.wheels[wheel].collisions
            rec.log(f'{base}/collisions', rr.SeriesPoints(
                colors=[dark], markers=['cross'], marker_sizes=[6.0],
                names=[f'{root}: gear collision']), static=True)
            if cols:
                ct = np.array([c.stamp_ns for c in cols], dtype=np.int64)
                cy = np.interp(ct.astype(np.float64), s.gt_stamp_ns.astype(np.float64),
                               s.torsion_angle_rad)
                _series(rec, f'{base}/collisions', ct, cy)
        log_pre_mesh_rerun(rec, run, root, TIMELINE)   # issue 12 (rgiwm_bags.premesh_data)
    rec.flush()
    rec.disconnect()
    return path


def _main(argv: Sequence[str] | None = None) -> int:
    from rgiwm_common.cli import ArgumentParser, existing_file, output_file
    ap = ArgumentParser(prog='rerun_export', description='rgiwm bags -> rerun .rrd '
                        'with the Fig. 7 panels (docs/bags.md)')
    ap.add_argument('bags', nargs='+', type=Path)
    ap.add_argument('-o', '--output', type=output_file, required=True, help='.rrd file to write')
    ap.add_argument('--plant', type=existing_file,
                    help='plant file for the conventional reference')
    args = ap.parse_args(argv)
    runs = [load_run(b, args.plant) for b in args.bags]
    metrics = [compute_run_metrics(list(r.wheels.values()), r.vehicle, r.drivetrain) for r in runs]
    export(runs, metrics, args.output)
    print(f'rerun_export: wrote {args.output} ({", ".join(entity_roots(runs))})')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (module docstring): exit 0; 2 with one line for a bad argument or a bag
    that cannot be read."""
    from rgiwm_common.cli import run_cli
    return run_cli(_main, argv, 'rerun_export', expected=(BagDataError,))

if __name__ == '__main__':
    sys.exit(main())

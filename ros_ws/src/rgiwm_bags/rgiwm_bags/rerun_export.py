"""``rerun_export``: bags -> one rerun recording (.rrd) with the paper's Fig. 7 (or Fig. 8) panels.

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
blueprint (:func:`view_specs`, :func:`blueprint`): per wheel a column with the whole run and a
column zoomed on the collision phase ``[0, --zoom-s]`` (fixed visible time range); Fig. 7's
views (a)-(d), or with ``--layout fig8`` (default for experiment scenarios) Fig. 8's
(a) motor torque, (b) Ts* and the estimate of the proposed run, (c) torsion angle. Every view
has a fixed y range from its data, and its legend sits in a corner that holds no sample
(checked on the data, for the legend's size from its entries); a view without such a corner
hides its legend. A text view above the plots gives the colour key (conventional blue,
proposed red, lighter: reference, darker: estimate and collisions, black: +-L/2), so that no
legend is needed to tell the methods apart. Runs that failed (rgiwm_bags.verdict) have their
verdict as a text document (``/verdict``) in a view on top of everything. Usage::

    rerun_export BAG [BAG ...] -o FILE.rrd [--plant FILE] [--zoom-s 1.5] [--layout auto|fig7|fig8]
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Mapping, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rgiwm_bags.bagdata import BagDataError, RunData, load_run
from rgiwm_bags.panels import (DEFAULT_ZOOM_S, FIG7_PANELS, FIG8_PANELS, MAX_ZOOM_S, free_corner,
                               is_experiment, legend_box, y_range)
from rgiwm_bags.premesh_data import log_pre_mesh_rerun
from rgiwm_bags.verdict import Verdict, verdict_of
from rgiwm_common.cli import ArgumentParser, existing_file, finite_float, output_file, run_cli
from rgiwm_common.metrics import (NS_PER_S, RunMetrics, compute_run_metrics,
                                  joint_torque_reference_nm)

__all__ = ['KEY_ENTITY', 'LAYOUTS', 'PANELS', 'VERDICT_ENTITY', 'ViewSpec', 'blueprint',
           'choose_layout', 'entity_roots', 'export', 'key_text', 'main', 'verdict_markdown',
           'view_specs']

TIMELINE = 'sim_time'
LAYOUTS = ('auto', 'fig7', 'fig8')

#: run label -> RGB; other labels get the fallback colours in order.
RUN_COLORS = {'conventional': (31, 119, 180), 'proposed': (214, 39, 40)}
_FALLBACK = [(44, 160, 44), (148, 103, 189), (140, 86, 75), (227, 119, 194)]

#: panel key -> (title, y unit) of Fig. 7 (kept under its old name).
PANELS = FIG7_PANELS


@dataclass(frozen=True)
class ViewSpec:
    """One TimeSeriesView of the blueprint, in plain values (what :func:`blueprint` builds).

    time_range_s: the visible time range [s] (None: the whole run, auto); y_range: fixed y
    range in the panel's unit (None: auto); legend: a :data:`rgiwm_bags.panels.CORNERS` name,
    or None for a hidden legend; legend_box: the (width, height) fractions the legend was
    assumed to cover (rgiwm_bags.panels.legend_box).
    """

    name: str
    wheel: str
    panel: str
    zoom: bool
    contents: tuple[str, ...]
    time_range_s: tuple[float, float] | None
    y_range: tuple[float, float] | None
    legend: str | None
    legend_box: tuple[float, float] = (0.0, 0.0)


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


def choose_layout(layout: str, runs: Sequence[RunData]) -> str:
    """'fig7' or 'fig8': ``layout`` itself, or for 'auto' fig8 when every run is an experiment
    scenario (rgiwm_bags.panels.is_experiment), else fig7."""
    if layout != 'auto':
        return layout
    return 'fig8' if is_experiment(r.scenario for r in runs) else 'fig7'


def _contents(layout: str, panel: str, roots: Sequence[str], wheel: str,
              estimate_roots: Sequence[str]) -> list[str]:
    w = wheel
    if layout == 'fig8':
        if panel == 'a':
            return [f'/{r}/{w}/motor_torque_nm' for r in roots]
        if panel == 'b':
            return [e for r in estimate_roots for e in (f'/{r}/{w}/joint_torque/reference_nm',
                                                        f'/{r}/{w}/joint_torque/estimate_nm')]
        return [e for r in roots for e in (f'/{r}/{w}/torsion_angle_rad', f'/{r}/{w}/backlash_rad',
                                           f'/{r}/{w}/collisions')]
    if panel == 'a':
        return [f'/{r}/vehicle/speed_mps' for r in roots]
    if panel == 'b':
        return [f'/{r}/{w}/motor_torque_nm' for r in roots]
    if panel == 'c':
        return [f'/{r}/{w}/joint_torque/{leaf}' for r in roots
                for leaf in ('true_nm', 'reference_nm', 'estimate_nm')]
    return [e for r in roots for e in (f'/{r}/{w}/torsion_angle_rad', f'/{r}/{w}/backlash_rad',
                                       f'/{r}/{w}/collisions')]


def view_specs(roots: Sequence[str], wheels: Sequence[str], layout: str = 'fig7',
               zoom_s: float = DEFAULT_ZOOM_S,
               data: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
               estimate_roots: Sequence[str] | None = None,
               names: Mapping[str, Sequence[str]] | None = None) -> list[ViewSpec]:
    """Every view of the blueprint, per wheel the whole-run views then the zoom views.

    ``data``: entity path -> (t s, values) of what was logged, ``names``: entity path -> its
    series names (the legend entries); they give the fixed y ranges and the legend corners
    (without data: auto ranges, legend bottom right). ``estimate_roots``: the runs with a
    joint-torque estimate (Fig. 8 (b)); default: the roots named 'proposed'.
    """
    panels = FIG8_PANELS if layout == 'fig8' else FIG7_PANELS
    if estimate_roots is None:
        estimate_roots = [r for r in roots if r == 'proposed']
    data = data or {}
    names = names or {}
    t_end = max((float(np.max(t)) for t, _ in data.values() if len(t)), default=None)
    out: list[ViewSpec] = []
    for w in wheels:
        for zoom in ((False, True) if zoom_s > 0 else (False,)):
            for key, (title, unit) in panels.items():
                contents = _contents(layout, key, roots, w, estimate_roots)
                series = [data[c] for c in contents if c in data]
                entries = [n for c in contents if c in data for n in names.get(c, [c])]
                name = f'{title} [{unit}], {w}'
                if zoom:
                    name += f', zoom 0-{zoom_s:g} s'
                t_range = (0.0, zoom_s) if zoom else None
                y_lim, legend, box = None, 'RightBottom', (0.0, 0.0)
                if series:
                    t_span = t_range or (0.0, t_end)
                    y_lim = y_range(series, t_span)
                    box = legend_box(entries, len(panels))
                    if zoom:  # the zoom column is 2/3 as wide as the whole-run column
                        box = (min(1.0, 1.5 * box[0]), box[1])
                    if y_lim is not None:
                        legend = free_corner(series, t_span, y_lim, box)
                out.append(ViewSpec(name, w, key, zoom, tuple(contents), t_range, y_lim, legend,
                                    box))
    return out


KEY_ENTITY = '/key'
#: The verdict of failed runs (rgiwm_bags.verdict), a markdown text document.
VERDICT_ENTITY = '/verdict'


def verdict_markdown(verdict: Verdict) -> str:
    """The verdict of failed runs as the markdown of its text document."""
    return f'**{verdict.headline}**\n\n' + '\n'.join(f'- {r}' for r in verdict.reasons)


def key_text(roots: Sequence[str]) -> str:
    """The colour key shown above the plots (markdown)."""
    names = {'conventional': 'conventional **blue**', 'proposed': 'proposed **red**'}
    runs = ', '.join(names.get(r, r) for r in roots)
    return (f'{runs}; lighter: the reference (Ts*, or the Ts that Tm* transmits), darker: the '
            'estimate and the gear collisions (crosses); black: the backlash borders ±L/2. '
            'Right-hand columns: the collision phase. Hover a curve for its name.')


def blueprint(roots: Sequence[str], wheels: Sequence[str], layout: str = 'fig7',
              zoom_s: float = DEFAULT_ZOOM_S,
              data: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
              estimate_roots: Sequence[str] | None = None,
              names: Mapping[str, Sequence[str]] | None = None,
              failed: bool = False) -> rrb.Blueprint:
    """The rerun blueprint of :func:`view_specs`: the colour key on top (``failed``: below the
    verdict, :data:`VERDICT_ENTITY`); per wheel a column of whole-run views and, with a zoom, a
    narrower column of zoom views with a fixed visible time range."""
    specs = view_specs(roots, wheels, layout, zoom_s, data, estimate_roots, names)

    def view(s: ViewSpec):
        kw = {}
        if s.time_range_s is not None:
            t0 = rrb.TimeRangeBoundary.absolute(seconds=s.time_range_s[0])
            t1 = rrb.TimeRangeBoundary.absolute(seconds=s.time_range_s[1])
            kw['time_ranges'] = rrb.VisibleTimeRange(TIMELINE, start=t0, end=t1)
            kw['axis_x'] = rrb.TimeAxis(view_range=rrb.TimeRange(start=t0, end=t1))
        if s.y_range is not None:
            kw['axis_y'] = rrb.ScalarAxis(range=s.y_range)
        legend = (rrb.PlotLegend(getattr(rrb.Corner2D, s.legend), visible=True)
                  if s.legend else rrb.PlotLegend(visible=False))
        return rrb.TimeSeriesView(name=s.name, origin='/', contents=list(s.contents),
                                  plot_legend=legend, **kw)

    columns, shares = [], []
    for w in wheels:
        for zoom in (False, True):
            views = [view(s) for s in specs if s.wheel == w and s.zoom == zoom]
            if views:
                columns.append(rrb.Vertical(*views, name=f'{w}, zoom' if zoom else w))
                shares.append(2 if zoom else 3)
    key = rrb.TextDocumentView(origin=KEY_ENTITY, name='key')
    plots = rrb.Horizontal(*columns, column_shares=shares)
    if failed:   # the verdict on top of everything
        verdict = rrb.TextDocumentView(origin=VERDICT_ENTITY, name='RUN FAILED')
        return rrb.Blueprint(rrb.Vertical(verdict, key, plots, row_shares=[2, 1, 16]),
                             collapse_panels=True)
    return rrb.Blueprint(rrb.Vertical(key, plots, row_shares=[1, 16]), collapse_panels=True)


def _series(rec, path: str, stamps_ns: np.ndarray, values: np.ndarray) -> None:
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    keep = np.all(np.isfinite(values.reshape(values.shape[0], -1)), axis=1)
    duration = stamps_ns[keep].astype('timedelta64[ns]')
    rr.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=duration)],
                    columns=rr.Scalars.columns(scalars=values[keep]), recording=rec)


def _entities(runs: Sequence[RunData], metrics: Sequence[RunMetrics], roots: Sequence[str]):
    """What the recording holds: [(path, 'line'|'points', colours, widths, names, stamps_ns,
    values)] in logging order."""
    out = []
    fallback = iter(_FALLBACK)
    drawn_borders: dict[str, list[np.ndarray]] = {}
    for run, m, root in zip(runs, metrics, roots):
        rgb = RUN_COLORS.get(run.method) or next(fallback, (90, 90, 90))
        color = list(rgb) + [255]
        light = [int(c + (255 - c) * 0.45) for c in rgb] + [255]
        dark = [int(c * 0.55) for c in rgb] + [255]
        if run.vehicle is not None:
            out.append((f'/{root}/vehicle/speed_mps', 'line', [color], None, [f'{root}: V [m/s]'],
                        run.vehicle.stamp_ns, run.vehicle.speed_mps))
        for wheel, s in run.wheels.items():
            base = f'/{root}/{wheel}'
            ref = joint_torque_reference_nm(s, run.drivetrain.get(wheel))
            ref_name = ('Ts* [N m]' if run.method != 'conventional'
                        else 'Ts transmitted by Tm* [N m]')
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
                out.append((f'{base}/{leaf}', 'line', [c], None, [f'{root}: {name}'], st, val))
            # backlash borders +-L/2 per sample, one entity with two series; drawn once per
            # wheel when the runs share the same L (the paper's case), else per run
            half = s.half_backlash_rad
            if not any(np.array_equal(half, h) for h in drawn_borders.setdefault(wheel, [])):
                drawn_borders[wheel].append(half)
                out.append((f'{base}/backlash_rad', 'line', [[0, 0, 0, 255]] * 2, [1.0] * 2,
                            [f'{root}: +L/2 [rad]', f'{root}: -L/2 [rad]'], s.gt_stamp_ns,
                            np.column_stack([half, -half])))
            cols = m.wheels[wheel].collisions
            ct = np.array([c.stamp_ns for c in cols], dtype=np.int64)
            cy = np.interp(ct.astype(np.float64), s.gt_stamp_ns.astype(np.float64),
                           s.torsion_angle_rad)
            out.append((f'{base}/collisions', 'points', [dark], None,
                        [f'{root}: gear collision'], ct, cy))
    return out


def export(runs: Sequence[RunData], metrics: Sequence[RunMetrics], path: str | Path,
           application_id: str = 'rgiwm', layout: str = 'auto',
           zoom_s: float = DEFAULT_ZOOM_S, verdict: Verdict | None = None) -> Path:
    """Write the runs (with their metrics, for the collisions) to ``path`` (.rrd), with the
    blueprint of ``layout`` ('auto': :func:`choose_layout`) and a zoom on [0, zoom_s] s
    (0: none). A failed ``verdict`` (default: rgiwm_bags.verdict.verdict_of the runs) is a
    text document at :data:`VERDICT_ENTITY`, on top of the blueprint."""
    verdict = verdict_of(runs) if verdict is None else verdict
    path = Path(path)
    roots = entity_roots(runs)
    wheels = sorted({w for r in runs for w in r.wheels})
    entities = _entities(runs, metrics, roots)
    data = {p: (np.asarray(st, dtype=np.float64) / NS_PER_S, np.asarray(v, dtype=np.float64))
            for p, *_, st, v in entities}
    names = {p: n for p, _, _, _, n, _, _ in entities}
    est_roots = [root for run, root in zip(runs, roots)
                 if any(np.any(np.isfinite(s.cs_estimate_nm)) for s in run.wheels.values())]
    rec = rr.RecordingStream(application_id, recording_id=f'rgiwm-{"-".join(roots)}')
    rec.save(str(path), default_blueprint=blueprint(roots, wheels, choose_layout(layout, runs),
                                                    zoom_s, data, est_roots, names,
                                                    failed=not verdict.held))
    if not verdict.held:
        rec.log(VERDICT_ENTITY, rr.TextDocument(verdict_markdown(verdict),
                                                media_type=rr.MediaType.MARKDOWN), static=True)
    rec.log(KEY_ENTITY, rr.TextDocument(key_text(roots), media_type=rr.MediaType.MARKDOWN),
            static=True)
    for p, kind, colors, widths, names, st, val in entities:
        if kind == 'points':
            rec.log(p, rr.SeriesPoints(colors=colors, markers=['cross'], marker_sizes=[6.0],
                                       names=names), static=True)
            if len(st):
                _series(rec, p, st, val)
            continue
        kw = {'widths': widths} if widths else {}
        rec.log(p, rr.SeriesLines(colors=colors, names=names, **kw), static=True)
        _series(rec, p, st, val)
    for run, root in zip(runs, roots):
        log_pre_mesh_rerun(rec, run, root, TIMELINE)   # pre-meshing (rgiwm_bags.premesh_data)
    rec.flush()
    rec.disconnect()
    return path


def _main(argv: Sequence[str] | None = None) -> int:
    ap = ArgumentParser(prog='rerun_export', description='rgiwm bags -> rerun .rrd '
                        'with the Fig. 7 panels (docs/bags.md)')
    ap.add_argument('bags', nargs='+', type=Path)
    ap.add_argument('-o', '--output', type=output_file, required=True, help='.rrd file to write')
    ap.add_argument('--plant', type=existing_file,
                    help='plant file for the conventional reference')
    ap.add_argument('--zoom-s', type=finite_float(0.0, MAX_ZOOM_S, unit='s'),
                    default=DEFAULT_ZOOM_S, help=f's, zoom views on [0, this], in [0, '
                    f'{MAX_ZOOM_S:g}], 0: none (default {DEFAULT_ZOOM_S:g})')
    ap.add_argument('--layout', choices=LAYOUTS, default='auto',
                    help='fig7, fig8, or auto: fig8 for experiment scenarios (default auto)')
    args = ap.parse_args(argv)
    runs = [load_run(b, args.plant) for b in args.bags]
    metrics = [compute_run_metrics(list(r.wheels.values()), r.vehicle, r.drivetrain,
                                   from_time_s=r.metrics_from_s) for r in runs]
    export(runs, metrics, args.output, layout=args.layout, zoom_s=args.zoom_s)
    print(f'rerun_export: wrote {args.output} ({", ".join(entity_roots(runs))}; '
          f'{choose_layout(args.layout, runs)} layout)')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (module docstring): exit 0; 2 with one line for a bad argument or a bag
    that cannot be read."""
    return run_cli(_main, argv, 'rerun_export', expected=(BagDataError,))

if __name__ == '__main__':
    sys.exit(main())

"""``report``: the run metrics of one or two bags, the paper comparison, Fig. 7/8 as PNG, JSON, rrd.

Reads bags (never live topics); every number comes from :mod:`rgiwm_common.metrics`. Usage::

    report BAG [BAG ...] [--compare CONV_BAG PROP_BAG] [--png FILE] [--fig8 FILE] [--rrd FILE]
           [--json FILE|-] [--plant FILE] [--end-time 10] [--rms-start 2] [--window 0.1]
           [--zoom-s 1.5]

Given a conventional and a proposed run (recognised from run.yaml or controller_state.method,
or given in that order with ``--compare``), it prints the comparison next to the paper's values
(section IV-C) and the acceptance checks (ACCEPTANCE). No ROS import.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any, TextIO
from collections.abc import Sequence

import numpy as np

from rgiwm_common.cli import ArgumentParser, existing_file, finite_float, output_file, run_cli

from rgiwm_bags.bagdata import BagDataError, RunData, load_run
from rgiwm_bags.computetime import compute_time_lines
from rgiwm_bags.carreport import car_run_json, format_car_run, has_ground_truth, load_car_run
from rgiwm_bags.estopdata import estop_verdict
from rgiwm_bags.panels import (DEFAULT_ZOOM_S, FIG7_PANELS, FIG8_PANELS, MAX_ZOOM_S,
                               is_experiment, y_range)
from rgiwm_bags.premesh_data import pre_mesh_report_lines
from rgiwm_bags.verdict import Verdict, verdict_of
from rgiwm_common.metrics import (NS_PER_S, PAPER_FIG7, VIBRATION_CUTOFF_HZ, Comparison,
                                RunMetrics, compare, compute_run_metrics,
                                joint_torque_reference_nm)

__all__ = ['ACCEPTANCE', 'acceptance_checks', 'format_comparison', 'format_run', 'main',
           'make_figure', 'metrics_to_json', 'parse_args', 'write_figure']

#: The acceptance thresholds for proposed vs conventional under the paper's conditions.
ACCEPTANCE = {
    'largest_impact_reduction_min_pct': 45.0,
    'first_impact_reduction_min_pct': 30.0,
    'tracking_rms_max_nm': 1.0,
    'estimate_rms_max_nm': 1.0,
    'speed_difference_max_pct': 3.0,
}


def _f(x: float, fmt: str = '.3f', width: int = 0) -> str:
    s = 'n/a' if x is None or not math.isfinite(x) else format(x, fmt)
    return s.rjust(width) if width else s


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], indent: str = '  ') -> list[str]:
    cols = [header, *rows]
    widths = [max(len(r[i]) for r in cols) for i in range(len(header))]
    def line(r: Sequence[str]) -> str:
        first = r[0].ljust(widths[0])
        cells = (c.rjust(w) for c, w in zip(r[1:], widths[1:]))
        return indent + '  '.join([first, *cells]).rstrip()
    return [line(header), indent + '  '.join('-' * w for w in widths), *map(line, rows)]


def format_run(run: RunData, m: RunMetrics) -> str:
    """The per-run table: every collision with its impact, then one summary line per wheel."""
    git = run.run_info.get('git') or {}
    commit = (git.get('commit') or '?')[:10] + (' (dirty)' if git.get('dirty') else '')
    out = [f'== {run.label}: {run.path}',
           f'   scenario {run.scenario or "?"}, commit {commit}, metrics up to '
           f'{m.end_time_s:.3f} s; conventional reference from: {run.drivetrain_source}']
    out += [f'   note: {n}' for n in run.notes]
    if run.metrics_from_s:
        out.append('   collisions counted from the reference start (the pre-meshing contact '
                   'before it is on purpose): ' + ', '.join(
                       f'{w} {t:.3f} s' for w, t in sorted(run.metrics_from_s.items())))
    if run.sim_rejections:
        total = sum(sum(r.values()) for r in run.sim_rejections.values())
        detail = '; '.join(f'{w}: ' + ', '.join(f'{n} {reason}' for reason, n in r.items())
                           for w, r in sorted(run.sim_rejections.items()))
        out.append(f'   RUN FAILED: the simulator rejected {total} motor-torque '
                   f'command{"s" if total != 1 else ""} ({detail}); its physics may be wrong '
                   '(docs/topics.md)')
    for name, w in m.wheels.items():
        ref_name = 'Ts* [N m]' if w.method != 'conventional' else 'Ts(Tm*) [N m]'
        out.append(f'  {name}: {w.n_collisions} gear collisions up to {w.end_time_s:g} s')
        rows = [[str(i.collision.index), _f(i.collision.time_s, '.4f'),
                 f'{i.collision.flank:+d}', _f(i.collision.torsional_velocity_radps, '.3f'),
                 _f(i.peak_time_s, '.4f'), _f(i.peak_joint_torque_nm, '.3f'),
                 _f(i.reference_nm, '.3f'), _f(i.overshoot_nm, '+.3f')]
                for i in w.impacts if i.collision.stamp_ns <= w.end_time_s * NS_PER_S]
        if rows:
            out += _table(['#', 'time [s]', 'flank', 'dw [rad/s]', 'peak at [s]',
                           'peak Ts [N m]', ref_name, 'overshoot [N m]'], rows, '    ')
        online = run.sim_collisions.get(name)
        if online is not None:
            same = [(c.stamp_ns, c.flank) for c in online] == \
                   [(c.stamp_ns, c.flank) for c in w.collisions]
            out.append(f'    simulator /gear_collisions: {len(online)} '
                       f'({"the same" if same else "DIFFERENT from the ground-truth count"})')
    rows = [[name, str(w.n_collisions), _f(w.first_impact_peak_nm), _f(w.largest_impact_peak_nm),
             _f(w.load_velocity_at_end_radps), _rms_window(w),
             _f(w.tracking_rms_nm, '.4f'), _f(w.estimate_rms_nm, '.4f')]
            for name, w in m.wheels.items()]
    out += ['  summary'] + _table(
        ['wheel', 'collisions', 'first peak [N m]', 'largest peak [N m]',
         f'w_l({m.end_time_s:g} s) [rad/s]', 'RMS window [s]', 'tracking RMS [N m]',
         'estimate RMS [N m]'], rows, '    ')
    out.append(f'  vehicle speed at {m.end_time_s:g} s: '
               f'{_f(m.vehicle_speed_at_end_mps, ".4f")} m/s')
    vib = {name: w.estimate_vibration_rms_nm for name, w in m.wheels.items()}
    if any(math.isfinite(v) for v in vib.values()):
        out.append(f'  estimate vibration RMS (above {VIBRATION_CUTOFF_HZ:g} Hz, zero-phase; RMS '
                   'window): ' + ', '.join(f'{k} {_f(v, ".4f")} N m' for k, v in vib.items()))
    return '\n'.join(out)


#: What an acceptance line says for a metric whose window the run did not reach.
NOT_JUDGED = 'not judged: shorter than the window'


def _rms_window(w) -> str:
    """The RMS window of a wheel's summary row: ``[from, to]``, or that the run ended first."""
    if not w.rms_window_reached:
        return f'{NOT_JUDGED} (from {w.rms_from_s:.3f} s, run to {w.rms_to_s:.3f} s)'
    return f'[{w.rms_from_s:.3f}, {w.rms_to_s:.3f}]'


#: Why a check is not judged when one of the runs has nothing to compare (no impact, no
#: collision: a run too short for one, or a car without a collision at all).
NOTHING_TO_COMPARE = 'not judged: nothing to compare'


def _judged(value: float, passed: bool) -> bool | str:
    """``passed``, or :data:`NOTHING_TO_COMPARE` when ``value`` is no number (n/a)."""
    return passed if math.isfinite(value) else NOTHING_TO_COMPARE


def acceptance_checks(cmp: Comparison, prop: RunMetrics) -> list[tuple[str, bool | str]]:
    """The paper's claims as acceptance criteria, each as (description, passed); passed is
    why it is not judged instead (a str: :data:`NOT_JUDGED` for an RMS whose window the run
    does not reach, :data:`NOTHING_TO_COMPARE` for a reduction of an impact that one of the
    runs does not have and for fewer collisions than a conventional run without any)."""
    a = ACCEPTANCE
    checks = []
    for name, w in cmp.wheels.items():
        largest, first = w.largest_impact_reduction_pct, w.first_impact_reduction_pct
        checks.append((f'{name}: largest impact reduced by >= '
                       f'{a["largest_impact_reduction_min_pct"]:g} % '
                       f'({_f(largest, ".1f")} %)',
                       _judged(largest, largest >= a['largest_impact_reduction_min_pct'])))
        checks.append((f'{name}: first impact reduced by >= '
                       f'{a["first_impact_reduction_min_pct"]:g} % '
                       f'({_f(first, ".1f")} %)',
                       _judged(first, first >= a['first_impact_reduction_min_pct'])))
        checks.append((f'{name}: fewer collisions '
                       f'({w.collisions_proposed} < {w.collisions_conventional})',
                       w.collisions_proposed < w.collisions_conventional
                       if w.collisions_conventional else NOTHING_TO_COMPARE))
        p = prop.wheels[name]
        judged = p.rms_window_reached
        checks.append((f'{name}: tracking RMS <= {a["tracking_rms_max_nm"]:g} N m '
                       f'({_f(p.tracking_rms_nm, ".4f")})',
                       p.tracking_rms_nm <= a['tracking_rms_max_nm'] if judged else NOT_JUDGED))
        checks.append((f'{name}: estimate RMS <= {a["estimate_rms_max_nm"]:g} N m '
                       f'({_f(p.estimate_rms_nm, ".4f")})',
                       p.estimate_rms_nm <= a['estimate_rms_max_nm'] if judged else NOT_JUDGED))
    speed = cmp.speed_difference_pct
    checks.append((f'vehicle speeds within {a["speed_difference_max_pct"]:g} % '
                   f'({_f(speed, "+.2f")} %)',
                   _judged(speed, abs(speed) <= a['speed_difference_max_pct'])))
    return checks


def format_comparison(cmp: Comparison, conv: RunMetrics, prop: RunMetrics) -> str:
    """The comparison table next to the paper's values, and the paper's claims as checks."""
    out = ['== comparison: conventional (motor-torque control) vs proposed (joint-torque control)']
    paper = PAPER_FIG7
    rows = []
    for name, w in cmp.wheels.items():
        rows += [
            [f'{name} collisions', str(w.collisions_conventional), str(w.collisions_proposed),
             _f(w.collision_reduction_pct, '.1f'), paper['collisions']],
            [f'{name} largest impact [N m]', _f(w.largest_impact_conventional_nm),
             _f(w.largest_impact_proposed_nm), _f(w.largest_impact_reduction_pct, '.1f'),
             f'{paper["largest_impact_conventional_nm"]} -> {paper["largest_impact_proposed_nm"]}, '
             f'{paper["largest_impact_reduction_pct"]} %'],
            [f'{name} first impact [N m]', _f(w.first_impact_conventional_nm),
             _f(w.first_impact_proposed_nm), _f(w.first_impact_reduction_pct, '.1f'), '-'],
            [f'{name} tracking RMS [N m]', _f(conv.wheels[name].tracking_rms_nm, '.4f'),
             _f(prop.wheels[name].tracking_rms_nm, '.4f'), '', '-'],
            [f'{name} estimate RMS [N m]', 'n/a', _f(prop.wheels[name].estimate_rms_nm, '.4f'),
             '', '-'],
            [f'{name} est. vibration [N m]', _f(conv.wheels[name].estimate_vibration_rms_nm, '.4f'),
             _f(prop.wheels[name].estimate_vibration_rms_nm, '.4f'), '', '-'],
        ]
    rows.append([f'vehicle speed at {prop.end_time_s:g} s [m/s]',
                 _f(cmp.speed_conventional_mps, '.4f'),
                 _f(cmp.speed_proposed_mps, '.4f'),
                 f'{_f(cmp.speed_difference_pct, "+.2f")} (diff)',
                 paper['speed_at_10s']])
    out += _table(['metric', 'conventional', 'proposed', 'reduction [%]', 'paper (sec. IV-C)'],
                  rows)
    out.append("  acceptance: the paper's claims (sec. IV-C), a comparison with the "
               'paper under its conditions, not a verdict on the run:')
    out += [f'    [{_verdict(ok)}] {text}' for text, ok in acceptance_checks(cmp, prop)]
    return '\n'.join(out)


def _verdict(ok: bool | str) -> str:
    return ok if isinstance(ok, str) else 'PASS' if ok else 'FAIL'


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        d = {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
        for prop in ('first_impact_peak_nm', 'largest_impact_peak_nm', 'time_s', 'peak_time_s'):
            if hasattr(type(x), prop):
                d[prop] = _jsonable(getattr(x, prop))
        return d
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def metrics_to_json(runs: Sequence[RunData], metrics: Sequence[RunMetrics],
                    cmp: Comparison | None = None, proposed: RunMetrics | None = None,
                    verdict: Verdict | None = None) -> dict[str, Any]:
    """Everything the tables show, as plain JSON types (NaN -> null).

    ``proposed`` (the proposed run's metrics) is needed with ``cmp`` for the acceptance checks.
    A failed ``verdict`` comes first, as ``verdict`` (runs that held have none).
    """
    doc: dict[str, Any] = {}
    if verdict is not None and not verdict.held:
        doc['verdict'] = verdict.to_json()
    doc |= {'runs': [
        {'bag': str(r.path), 'method': r.method, 'scenario': r.scenario,
         'git': r.run_info.get('git'), 'drivetrain_source': r.drivetrain_source,
         'drivetrain': _jsonable(r.drivetrain), 'notes': r.notes, 'metrics': _jsonable(m)}
        for r, m in zip(runs, metrics)], 'paper': PAPER_FIG7, 'acceptance_thresholds': ACCEPTANCE}
    if cmp is not None and proposed is not None:
        doc['comparison'] = _jsonable(cmp)
        doc['acceptance'] = [{'check': t, 'passed': None if isinstance(ok, str) else ok}
                             for t, ok in acceptance_checks(cmp, proposed)]
    return doc


COLORS = {'conventional': 'tab:blue', 'proposed': 'tab:red'}
_FALLBACK_COLORS = ['tab:green', 'tab:purple', 'tab:brown', 'tab:pink']


def _run_colors(runs: Sequence[RunData]) -> list[str]:
    fallback = iter(_FALLBACK_COLORS)
    return [COLORS.get(r.method) or next(fallback, 'tab:gray') for r in runs]


def _draw_panel(ax, layout: str, key: str, wheel: str, runs: Sequence[RunData],
                metrics: Sequence[RunMetrics], colors: Sequence[str], lw: float
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Draw one panel of Fig. 7 or Fig. 8 for one wheel; returns the (t s, y) series drawn."""
    drawn: list[tuple[np.ndarray, np.ndarray]] = []

    def plot(t, y, *args, **kw):
        ax.plot(t, y, *args, **kw)
        drawn.append((np.asarray(t, dtype=np.float64), np.asarray(y, dtype=np.float64)))

    # Fig. 8: (a) motor torque, (b) Ts* with the estimate, (c) torsion angle
    kind = {'fig7': {'a': 'speed', 'b': 'motor', 'c': 'joint', 'd': 'torsion'},
            'fig8': {'a': 'motor', 'b': 'estimate', 'c': 'torsion'}}[layout][key]
    halves = []
    for run, m, color in zip(runs, metrics, colors):
        if wheel not in run.wheels:
            continue
        s = run.wheels[wheel]
        t = s.gt_stamp_ns / NS_PER_S
        has_est = bool(np.any(np.isfinite(s.cs_estimate_nm)))
        if kind == 'speed' and run.vehicle is not None:
            plot(run.vehicle.stamp_ns / NS_PER_S, run.vehicle.speed_mps, color=color, lw=lw + 0.4,
                 label=f'{run.label}: V')
        elif kind == 'motor':
            plot(t, s.motor_torque_nm, color=color, lw=lw, label=f'{run.label}: Tm')
        elif kind == 'joint':
            plot(t, s.joint_torque_nm, color=color, lw=lw, label=f'{run.label}: Ts')
            ref = joint_torque_reference_nm(s, run.drivetrain.get(wheel))
            ref_label = 'Ts*' if run.method != 'conventional' else 'Ts transmitted by Tm*'
            plot(t, ref, color=color, lw=lw + 0.3, ls='--', alpha=0.8,
                 label=f'{run.label}: {ref_label}')
            if has_est:
                plot(s.cs_stamp_ns / NS_PER_S, s.cs_estimate_nm, color='k', lw=lw, ls=':',
                     label=f'{run.label}: Ts estimate')
            imps = m.wheels[wheel].impacts
            if imps:
                ax.plot([i.peak_time_s for i in imps], [i.peak_joint_torque_nm for i in imps],
                        ls='none', marker='o', ms=5, mfc='none', mec=color, mew=1.2,
                        label=f'{run.label}: impact peaks')
        elif kind == 'estimate' and has_est:
            ref = joint_torque_reference_nm(s, run.drivetrain.get(wheel))
            plot(s.cs_stamp_ns / NS_PER_S, s.cs_estimate_nm, color=color, lw=lw,
                 label=f'{run.label}: Ts estimate')
            plot(t, ref, color='k', lw=lw + 0.4, ls='--', label=f'{run.label}: Ts*')
        elif kind == 'torsion':
            plot(t, s.torsion_angle_rad, color=color, lw=lw, label=f'{run.label}: dtheta')
            halves.append(float(np.nanmax(s.half_backlash_rad)))
            cols = m.wheels[wheel].collisions
            if cols:
                ct = np.array([c.stamp_ns for c in cols]) / NS_PER_S
                ax.plot(ct, np.interp(ct, t, s.torsion_angle_rad), ls='none', marker='x', ms=7,
                        mew=1.5, color=color, label=f'{run.label}: gear collisions')
    if halves:
        half = max(halves)
        for y in (half, -half):
            ax.axhline(y, color='k', ls=':', lw=1.2, label='backlash borders ±L/2')
        drawn.append((np.array([0.0]), np.array([-half])))
        drawn.append((np.array([0.0]), np.array([half])))
    return drawn


#: The band on top of the figures of failed runs (RGB 0..1) and the colour of its text.
BANNER_RGB = (0.8, 0.0, 0.0)
BANNER_TEXT_RGB = (1.0, 1.0, 1.0)
#: in of figure height per line of the band
_BANNER_LINE_IN = 0.24


def make_figure(runs: Sequence[RunData], metrics: Sequence[RunMetrics], layout: str = 'fig7',
                zoom_s: float = DEFAULT_ZOOM_S,
                verdict: Verdict | None = None):  # -> matplotlib.figure.Figure
    """The paper's panels, all runs overlaid, as a matplotlib Figure (Agg).

    ``layout`` 'fig7': (a) vehicle speed [m/s], (b) motor torque [N m], (c) joint torque true /
    reference / estimate with the impact peaks [N m], (d) torsion angle [rad] with the
    backlash borders ±L/2 and the collisions; 'fig8': (a) motor torque, (b) the proposed run's
    Ts* and estimate, (c) the torsion angle. Per wheel a column over the whole run (the zoom
    range shaded) and, for ``zoom_s`` > 0, a column over [0, zoom_s] s with its own y range;
    the legends, one per row, sit in a column of their own to the right of the data.
    A failed ``verdict`` is a red band across the top with its headline and reasons
    (``fig.rgiwm_axes[('banner', False, '')]``), and the title names a failed run instead of
    the paper's figure.
    """
    import matplotlib  # noqa: PLC0415 - matplotlib only when a figure is asked for
    matplotlib.use('Agg')
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415 - likewise
    from matplotlib.figure import Figure  # noqa: PLC0415 - likewise

    panels = FIG8_PANELS if layout == 'fig8' else FIG7_PANELS
    wheels = sorted({w for r in runs for w in r.wheels})
    colors = _run_colors(runs)
    parts = [(w, z) for w in wheels for z in ((False, True) if zoom_s > 0 else (False,))]
    ratios = [2.0 if z else 3.0 for _, z in parts] + [1.9]  # the last: the legends, ~2.9 in
    width = 1.5 + sum(ratios) * 1.55
    failed = verdict is not None and not verdict.held
    banner = verdict.lines() if failed else []
    banner_in = _BANNER_LINE_IN * len(banner) + 0.15
    height = 2.75 * len(panels) + 1.1 + (banner_in if failed else 0.0)
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    top = 1 if failed else 0
    heights = ([banner_in / 2.75] if failed else []) + [1.0] * len(panels)
    gs = fig.add_gridspec(len(panels) + top, len(parts) + 1, width_ratios=ratios,
                          height_ratios=heights)
    first_full = {}
    axes: dict[tuple[str, bool, str], Any] = {}
    if failed:
        bax = fig.add_subplot(gs[0, :])
        bax.set_facecolor(BANNER_RGB)
        bax.set_xticks([])
        bax.set_yticks([])
        for spine in bax.spines.values():
            spine.set_color(BANNER_RGB)
        bax.text(0.005, 0.5, '\n'.join(banner), transform=bax.transAxes, ha='left',
                 va='center', color=BANNER_TEXT_RGB, fontsize=10, fontweight='bold')
        axes[('banner', False, '')] = bax
    for row, (key, (title, unit)) in enumerate(panels.items()):
        handles: dict[str, Any] = {}
        for col, (wheel, zoom) in enumerate(parts):
            share = first_full.get(zoom)
            ax = fig.add_subplot(gs[row + top, col], sharex=share)
            first_full.setdefault(zoom, ax)
            axes[(wheel, zoom, key)] = ax
            drawn = _draw_panel(ax, layout, key, wheel, runs, metrics, colors,
                                1.0 if zoom else 0.8)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=8)
            if zoom:
                ax.set_xlim(0.0, zoom_s)
                lim = y_range(drawn, (0.0, zoom_s), margin=0.06)
                if lim is not None:
                    ax.set_ylim(*lim)
            else:
                ax.set_ylabel(f'{title}\n[{unit}]', fontsize=9)
                if zoom_s > 0:
                    ax.axvspan(0.0, zoom_s, color='0.9', zorder=0, lw=0)
            if row == 0:
                n = {r.label: len(m.wheels[wheel].collisions) for r, m in zip(runs, metrics)
                     if wheel in m.wheels}
                counts = ', '.join(f'{k} {v}' for k, v in n.items())
                ax.set_title(f'{wheel}, zoom 0-{zoom_s:g} s' if zoom else
                             f'{wheel} (gear collisions: {counts})', fontsize=10)
            if row == len(panels) - 1:
                ax.set_xlabel('time [s]', fontsize=9)
            else:
                ax.tick_params(labelbottom=False)
            for h, lab in zip(*ax.get_legend_handles_labels()):
                handles.setdefault(lab, h)
        lax = fig.add_subplot(gs[row + top, len(parts)])
        lax.axis('off')
        lax.legend(list(handles.values()), list(handles.keys()), loc='center left', fontsize=8,
                   frameon=True, borderaxespad=0.0)
        axes[('legend', False, key)] = lax
    which = 'Fig. 8 (experiment)' if layout == 'fig8' else 'Fig. 7 (simulation)'
    zoom_text = f'; grey band: the zoom range 0-{zoom_s:g} s' if zoom_s > 0 else ''
    what = (f'a FAILED run (red band): not valid, {which} panels' if failed
            else f"the paper's {which} panels")
    fig.suptitle(f'rgiwm: {what}; conventional (blue) vs proposed (red); '
                 f'dotted black: backlash borders ±L/2{zoom_text}', fontsize=11)
    fig.set_layout_engine('constrained')
    fig.rgiwm_axes = axes  # (wheel, zoom, panel) -> Axes, for the tests
    return fig


def write_figure(runs: Sequence[RunData], metrics: Sequence[RunMetrics], path: str | Path,
                 layout: str = 'fig7', zoom_s: float = DEFAULT_ZOOM_S,
                 verdict: Verdict | None = None) -> None:
    """:func:`make_figure` saved as a PNG."""
    fig = make_figure(runs, metrics, layout, zoom_s, verdict)
    fig.savefig(path, dpi=100)


def _pair(runs: Sequence[RunData]) -> tuple[int, int] | None:
    methods = [r.method for r in runs]
    if 'conventional' in methods and 'proposed' in methods:
        return methods.index('conventional'), methods.index('proposed')
    return None


#: Longest metrics horizon [s] accepted by --end-time (rgiwm_control.reference.MAX_TIME_S).
MAX_END_TIME_S = 3600.0
#: Longest impact window [s] accepted by --window.
MAX_WINDOW_S = 10.0


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The report's command line; a bad value exits 2 with one line (rgiwm_common.cli)."""
    ap = ArgumentParser(prog='report', description='Run metrics from rgiwm bags '
                        '(docs/metrics.md), the comparison with the paper, Fig. 7 panels.')
    ap.add_argument('bags', nargs='*', type=Path, help='bag directories')
    ap.add_argument('--compare', nargs=2, type=Path, metavar=('CONV_BAG', 'PROP_BAG'),
                    help='conventional and proposed bag, in this order')
    ap.add_argument('--png', type=output_file, help='write the Fig. 7 panels here (for '
                    'experiment scenarios also Fig. 8, as <name>_fig8<suffix>, unless --fig8)')
    ap.add_argument('--fig8', type=output_file, help="write the Fig. 8 panels (experiment: motor "
                    "torque, Ts* and estimate, torsion angle) here")
    ap.add_argument('--zoom-s', type=finite_float(0.0, MAX_ZOOM_S, unit='s'),
                    default=DEFAULT_ZOOM_S, help=f's, zoom panels (PNG) and views (rrd) on [0, '
                    f'this], in [0, {MAX_ZOOM_S:g}], 0: none (default {DEFAULT_ZOOM_S:g})')
    ap.add_argument('--rrd', type=output_file, help='also write the rerun recording (rerun_export)')
    ap.add_argument('--json', type=output_file,
                    help="write all metrics as JSON to this file ('-': stdout)")
    ap.add_argument('--plant', type=existing_file, help='plant parameter file for the '
                    'conventional reference (default: the one attached to each run, else '
                    'Table III)')
    ap.add_argument('--end-time', type=finite_float(0.0, MAX_END_TIME_S, lo_open=True, unit='s'),
                    default=10.0, help=f's, metrics end, in (0, {MAX_END_TIME_S:g}] (default 10)')
    ap.add_argument('--rms-start', type=finite_float(0.0, MAX_END_TIME_S, unit='s'), default=2.0,
                    help='s, RMS window starts at max(this, first collision); >= 0 and below '
                         '--end-time (default 2)')
    ap.add_argument('--window', type=finite_float(0.0, MAX_WINDOW_S, lo_open=True, unit='s'),
                    default=0.1, help=f's, impact window, in (0, {MAX_WINDOW_S:g}] (default 0.1)')
    args = ap.parse_args(argv)
    if not args.bags and not args.compare:
        ap.error('give at least one bag')
    if not args.rms_start < args.end_time:
        ap.error(f'argument --rms-start: must be below --end-time ({args.end_time:g} s), got '
                 f'{args.rms_start:g}')
    return args


def _car_runs(paths: list, args: argparse.Namespace) -> list:
    """Bags without ground truth (the car, rgiwm_bags.carreport): printed here, what they can
    show; returns the other paths (the full report). Only the JSON gets the car's figures."""
    others = [p for p in paths if has_ground_truth(p)]
    cars = [load_car_run(p) for p in paths if p not in others]
    for run in cars:
        print(format_car_run(run))
        print()
    if cars and not others and args.json and str(args.json) != '-':
        Path(args.json).write_text(json.dumps({'runs': [car_run_json(r) for r in cars]},
                                              indent=1) + '\n', encoding='utf-8')
        print(f'report: metrics {args.json} (no figure, no rerun recording: no ground truth)')
    return others


def _main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    paths = list(args.bags) + (list(args.compare) if args.compare else [])
    if not args.compare:
        paths = _car_stops_first(paths, args)
    if not paths:
        return 0
    runs = [load_run(p, args.plant) for p in paths]
    metrics = [compute_run_metrics(list(r.wheels.values()), r.vehicle, r.drivetrain,
                                   args.end_time, args.rms_start, args.window,
                                   from_time_s=r.metrics_from_s) for r in runs]
    pair = (len(paths) - 2, len(paths) - 1) if args.compare else _pair(runs)
    json_out = None if args.json is None else str(args.json)
    text_out = sys.stderr if json_out == '-' else sys.stdout
    verdict = verdict_of(runs)     # once; shown first, in the JSON, on every figure, in the rrd
    _print_runs(runs, metrics, verdict, text_out)
    cmp = None
    if pair:
        cmp = compare(metrics[pair[0]], metrics[pair[1]])
        print(format_comparison(cmp, metrics[pair[0]], metrics[pair[1]]), file=text_out)
    _write_figures(runs, metrics, args, verdict, text_out)
    if json_out:
        doc = json.dumps(metrics_to_json(runs, metrics, cmp,
                                         metrics[pair[1]] if pair else None, verdict), indent=1)
        if json_out == '-':
            print(doc)
        else:
            Path(json_out).write_text(doc + '\n', encoding='utf-8')
            print(f'report: metrics {json_out}', file=text_out)
    return 0


def _car_stops_first(paths: list[str], args: argparse.Namespace) -> list[str]:
    """Car bags (no ground truth) have no figures; an emergency stop engaged in one still
    comes first (rgiwm_bags.estopdata). The other runs' stop is in their verdict. Returns the
    runs left for the metrics (_car_runs)."""
    out = sys.stderr if str(args.json) == '-' else sys.stdout
    failed = estop_verdict([p for p in paths if not has_ground_truth(p)])
    for line in failed:
        print(line, file=out)
    if failed:
        print(file=out)
    return _car_runs(paths, args)


def _print_runs(runs: list[RunData], metrics: list[Any], verdict: Verdict, text_out: TextIO
                ) -> None:
    """The verdict first, then each run's table with its pre-meshing start and compute time."""
    for line in verdict.lines():
        print(line, file=text_out)
    if not verdict.held:
        print(file=text_out)
    for r, m in zip(runs, metrics):
        print(format_run(r, m), file=text_out)
        for line in pre_mesh_report_lines(r):   # the pre-meshing start (rgiwm_bags.premesh_data)
            print(line, file=text_out)
        for line in compute_time_lines(r):   # rgiwm_bags.computetime
            print(line, file=text_out)
        print(file=text_out)


def _write_figures(runs: list[RunData], metrics: list[Any], args: argparse.Namespace,
                   verdict: Verdict, text_out: TextIO) -> None:
    """Fig. 7 (--png), Fig. 8 (--fig8, or next to --png for an experiment) and the rerun
    recording (--rrd), each named on ``text_out``."""
    fig8 = args.fig8
    if fig8 is None and args.png and is_experiment(r.scenario for r in runs):
        fig8 = Path(args.png).with_name(f'{Path(args.png).stem}_fig8{Path(args.png).suffix}')
    if args.png:
        write_figure(runs, metrics, args.png, 'fig7', args.zoom_s, verdict)
        print(f'report: figure {args.png}', file=text_out)
    if fig8:
        write_figure(runs, metrics, fig8, 'fig8', args.zoom_s, verdict)
        print(f'report: figure {fig8}', file=text_out)
    if args.rrd:
        # rerun (and its blueprint module) only when a recording is asked for
        from rgiwm_bags.rerun_export import export  # noqa: PLC0415
        export(runs, metrics, args.rrd, zoom_s=args.zoom_s, verdict=verdict)
        print(f'report: rerun recording {args.rrd}', file=text_out)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (module docstring): exit 0; 2 with one line on stderr for a bad argument,
    a bag that cannot be read (missing, not a bag, not reindexed) or a bad plant file."""
    return run_cli(_main, argv, 'report', expected=(BagDataError,))

if __name__ == '__main__':
    sys.exit(main())

"""``report``: the run metrics of one or two bags, the paper comparison, Fig. 7 as PNG, JSON, rrd.

Reads bags (never live topics); every number comes from :mod:`rgiwm_common.metrics`. Usage::

    report BAG [BAG ...] [--compare CONV_BAG PROP_BAG] [--png FILE] [--rrd FILE] [--json FILE|-]
           [--plant FILE] [--end-time 10] [--rms-start 2] [--window 0.1]

Given a conventional and a proposed run (recognised from run.yaml or controller_state.method,
or given in that order with ``--compare``), it prints the comparison next to the paper's values
(section IV-C) and the acceptance checks of issue 4. No ROS import.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rgiwm_common.cli import ArgumentParser, existing_file, finite_float, output_file, run_cli

from rgiwm_bags.bagdata import BagDataError, RunData, load_run
from rgiwm_common.metrics import (NS_PER_S, PAPER_FIG7, Comparison, RunMetrics, compare,
                                compute_run_metrics, joint_torque_reference_nm)

__all__ = ['ACCEPTANCE', 'acceptance_checks', 'format_comparison', 'format_run', 'main',
           'metrics_to_json', 'parse_args', 'write_figure']

#: issue 4's acceptance thresholds for proposed vs conventional under the paper's conditions.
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
        return indent + '  '.join([first, *(c.rjust(w) for c, w in zip(r[1:], widths[1:]))]).rstrip()
    return [line(header), indent + '  '.join('-' * w for w in widths), *map(line, rows)]


def format_run(run: RunData, m: RunMetrics) -> str:
    """The per-run table: every collision with its impact, then one summary line per wheel."""
    git = run.run_info.get('git') or {}
    commit = (git.get('commit') or '?')[:10] + (' (dirty)' if git.get('dirty') else '')
    out = [f'== {run.label}: {run.path}',
           f'   scenario {run.scenario or "?"}, commit {commit}, metrics up to '
           f'{m.end_time_s:.3f} s; conventional reference from: {run.drivetrain_source}']
    out += [f'   note: {n}' for n in run.notes]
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
             _f(w.load_velocity_at_end_radps), f'[{w.rms_from_s:.3f}, {w.rms_to_s:.3f}]',
             _f(w.tracking_rms_nm, '.4f'), _f(w.estimate_rms_nm, '.4f')]
            for name, w in m.wheels.items()]
    out += ['  summary'] + _table(
        ['wheel', 'collisions', 'first peak [N m]', 'largest peak [N m]',
         f'w_l({m.end_time_s:g} s) [rad/s]', 'RMS window [s]', 'tracking RMS [N m]',
         'estimate RMS [N m]'], rows, '    ')
    out.append(f'  vehicle speed at {m.end_time_s:g} s: {_f(m.vehicle_speed_at_end_mps, ".4f")} m/s')
    return '\n'.join(out)


def acceptance_checks(cmp: Comparison, prop: RunMetrics) -> list[tuple[str, bool]]:
    """issue 4's acceptance criteria, each as (description, passed)."""
    a = ACCEPTANCE
    checks = []
    for name, w in cmp.wheels.items():
        checks.append((f'{name}: largest impact reduced by >= {a["largest_impact_reduction_min_pct"]:g} % '
                       f'({_f(w.largest_impact_reduction_pct, ".1f")} %)',
                       w.largest_impact_reduction_pct >= a['largest_impact_reduction_min_pct']))
        checks.append((f'{name}: first impact reduced by >= {a["first_impact_reduction_min_pct"]:g} % '
                       f'({_f(w.first_impact_reduction_pct, ".1f")} %)',
                       w.first_impact_reduction_pct >= a['first_impact_reduction_min_pct']))
        checks.append((f'{name}: fewer collisions ({w.collisions_proposed} < {w.collisions_conventional})',
                       w.collisions_proposed < w.collisions_conventional))
        p = prop.wheels[name]
        checks.append((f'{name}: tracking RMS <= {a["tracking_rms_max_nm"]:g} N m '
                       f'({_f(p.tracking_rms_nm, ".4f")})', p.tracking_rms_nm <= a['tracking_rms_max_nm']))
        checks.append((f'{name}: estimate RMS <= {a["estimate_rms_max_nm"]:g} N m '
                       f'({_f(p.estimate_rms_nm, ".4f")})', p.estimate_rms_nm <= a['estimate_rms_max_nm']))
    checks.append((f'vehicle speeds within {a["speed_difference_max_pct"]:g} % '
                   f'({_f(cmp.speed_difference_pct, "+.2f")} %)',
                   abs(cmp.speed_difference_pct) <= a['speed_difference_max_pct']))
    return checks


def format_comparison(cmp: Comparison, conv: RunMetrics, prop: RunMetrics) -> str:
    """The comparison table next to the paper's values, and issue 4's acceptance checks."""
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
            [f'{name} estimate RMS [N m]', 'n/a', _f(prop.wheels[name].estimate_rms_nm, '.4f'), '', '-'],
        ]
    rows.append([f'vehicle speed at {prop.end_time_s:g} s [m/s]', _f(cmp.speed_conventional_mps, '.4f'),
                 _f(cmp.speed_proposed_mps, '.4f'), f'{_f(cmp.speed_difference_pct, "+.2f")} (diff)',
                 paper['speed_at_10s']])
    out += _table(['metric', 'conventional', 'proposed', 'reduction [%]', 'paper (sec. IV-C)'], rows)
    out.append('  acceptance (issue 4):')
    out += [f'    [{"PASS" if ok else "FAIL"}] {text}' for text, ok in acceptance_checks(cmp, prop)]
    return '\n'.join(out)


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
                    cmp: Comparison | None = None, proposed: RunMetrics | None = None
                    ) -> dict[str, Any]:
    """Everything the tables show, as plain JSON types (NaN -> null).

    ``proposed`` (the proposed run's metrics) is needed with ``cmp`` for the acceptance checks.
    """
    doc: dict[str, Any] = {'runs': [
        {'bag': str(r.path), 'method': r.method, 'scenario': r.scenario,
         'git': r.run_info.get('git'), 'drivetrain_source': r.drivetrain_source,
         'drivetrain': _jsonable(r.drivetrain), 'notes': r.notes, 'metrics': _jsonable(m)}
        for r, m in zip(runs, metrics)], 'paper': PAPER_FIG7, 'acceptance_thresholds': ACCEPTANCE}
    if cmp is not None and proposed is not None:
        doc['comparison'] = _jsonable(cmp)
        doc['acceptance'] = [{'check': t, 'passed': ok}
                             for t, ok in acceptance_checks(cmp, proposed)]
    return doc


COLORS = {'conventional': 'tab:blue', 'proposed': 'tab:red'}


def write_figure(runs: Sequence[RunData], metrics: Sequence[RunMetrics], path: str | Path) -> None:
    """The paper's Fig. 7 panels per wheel (columns), all runs overlaid, as a PNG (matplotlib Agg).

    (a) vehicle speed [m/s], (b) motor torque [N m], (c) joint torque true / reference /
    estimate [N m], (d) torsion angle [rad] with the backlash borders +-L/2 and collisions.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    wheels = sorted({w for r in runs for w in r.wheels})
    fig, axes = plt.subplots(4, len(wheels), figsize=(6.5 * len(wheels), 11), sharex=True,
                             squeeze=False)
    for col, wheel in enumerate(wheels):
        ax = axes[:, col]
        for run, m in zip(runs, metrics):
            if wheel not in run.wheels:
                continue
            s = run.wheels[wheel]
            color = COLORS.get(run.method, None)
            t = s.gt_stamp_ns / NS_PER_S
            if run.vehicle is not None:
                ax[0].plot(run.vehicle.stamp_ns / NS_PER_S, run.vehicle.speed_mps, color=color,
                           label=run.label)
            ax[1].plot(t, s.motor_torque_nm, color=color, lw=0.8, label=run.label)
            ax[2].plot(t, s.joint_torque_nm, color=color, lw=0.8, label=f'{run.label}: Ts')
            ref = joint_torque_reference_nm(s, run.drivetrain.get(wheel))
            ref_label = 'Ts*' if run.method != 'conventional' else 'Ts transmitted by Tm*'
            ax[2].plot(t, ref, color=color, lw=1.0, ls='--', label=f'{run.label}: {ref_label}')
            if np.any(np.isfinite(s.cs_estimate_nm)):
                ax[2].plot(s.cs_stamp_ns / NS_PER_S, s.cs_estimate_nm, color='k', lw=0.7, ls=':',
                           label=f'{run.label}: estimate')
            ax[3].plot(t, s.torsion_angle_rad, color=color, lw=0.8, label=run.label)
            wm = m.wheels[wheel]
            if wm.collisions:
                ct = np.array([c.stamp_ns for c in wm.collisions]) / NS_PER_S
                cy = np.interp(ct, t, s.torsion_angle_rad)
                ax[3].plot(ct, cy, ls='none', marker='x', ms=7, color=color,
                           label=f'{run.label}: {len(wm.collisions)} collisions')
        half = 0.5 * np.nanmax([np.nanmax(r.wheels[wheel].backlash_width_rad)
                                for r in runs if wheel in r.wheels])
        for y in (half, -half):
            ax[3].axhline(y, color='k', ls=':', lw=1.0)
        ax[0].set_title(f'{wheel}')
        for a, label in zip(ax, ('(a) vehicle speed [m/s]', '(b) motor torque [N m]',
                                 '(c) joint torque [N m]', '(d) torsion angle [rad]')):
            a.set_ylabel(label)
            a.grid(True, alpha=0.3)
            a.legend(fontsize=7, loc='best')
        ax[-1].set_xlabel('time [s]')
    fig.suptitle('rgiwm: paper Fig. 7 panels (dotted in (d): backlash borders +-L/2)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
    ap.add_argument('--png', type=output_file, help='write the Fig. 7 panels here')
    ap.add_argument('--rrd', type=output_file, help='also write the rerun recording (rerun_export)')
    ap.add_argument('--json', type=output_file,
                    help="write all metrics as JSON to this file ('-': stdout)")
    ap.add_argument('--plant', type=existing_file, help='plant parameter file for the '
                    'conventional reference (default: the one attached to each run, else Table III)')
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
    from rgiwm_bags.carreport import car_run_json, format_car_run, has_ground_truth, load_car_run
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
    paths = _car_runs(paths, args) if not args.compare else paths
    if not paths:
        return 0
    runs = [load_run(p, args.plant) for p in paths]
    metrics = [compute_run_metrics(list(r.wheels.values()), r.vehicle, r.drivetrain,
                                   args.end_time, args.rms_start, args.window) for r in runs]
    pair = (len(paths) - 2, len(paths) - 1) if args.compare else _pair(runs)
    json_out = None if args.json is None else str(args.json)
    text_out = sys.stderr if json_out == '-' else sys.stdout
    for r, m in zip(runs, metrics):
        print(format_run(r, m), file=text_out)
        print(file=text_out)
    cmp = None
    if pair:
        cmp = compare(metrics[pair[0]], metrics[pair[1]])
        print(format_comparison(cmp, metrics[pair[0]], metrics[pair[1]]), file=text_out)
    if args.png:
        write_figure(runs, metrics, args.png)
        print(f'report: figure {args.png}', file=text_out)
    if args.rrd:
        from rgiwm_bags.rerun_export import export
        export(runs, metrics, args.rrd)
        print(f'report: rerun recording {args.rrd}', file=text_out)
    if json_out:
        doc = json.dumps(metrics_to_json(runs, metrics, cmp,
                                         metrics[pair[1]] if pair else None), indent=1)
        if json_out == '-':
            print(doc)
        else:
            Path(json_out).write_text(doc + '\n', encoding='utf-8')
            print(f'report: metrics {json_out}', file=text_out)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (module docstring): exit 0; 2 with one line on stderr for a bad argument,
    a bag that cannot be read (missing, not a bag, not reindexed) or a bad plant file."""
    return run_cli(_main, argv, 'report', expected=(BagDataError,))

if __name__ == '__main__':
    sys.exit(main())

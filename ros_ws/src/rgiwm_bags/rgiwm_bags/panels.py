"""What the PNG figures (report) and the rerun blueprint (rerun_export) share: the Fig. 7 and
Fig. 8 panel lists, the collision-phase zoom, the choice of the layout, and the check that a
legend corner is free of data. No ROS, no matplotlib, no rerun import.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

__all__ = ['CORNERS', 'DEFAULT_ZOOM_S', 'EXPERIMENT_MARK', 'FIG7_PANELS', 'FIG8_PANELS',
           'LEGEND_BOX', 'LEGEND_PX', 'MAX_ZOOM_S', 'corner_box', 'legend_box', 'free_corner',
           'is_experiment', 'samples_in_box', 'y_range']

#: s, default end of the collision-phase zoom (the paper's start: collisions in the first ~1.2 s).
DEFAULT_ZOOM_S = 1.5
#: s, longest zoom accepted by --zoom-s (0 switches the zoom off).
MAX_ZOOM_S = 3600.0

#: panel key -> (title, y unit): Fig. 7, the simulation (sec. IV-C).
FIG7_PANELS = {
    'a': ('(a) vehicle speed', 'm/s'),
    'b': ('(b) motor torque', 'N m'),
    'c': ('(c) joint torque', 'N m'),
    'd': ('(d) torsion angle', 'rad'),
}
#: panel key -> (title, y unit): Fig. 8, the experiment (sec. V-B): (a) motor torque, (b) the
#: joint-torque reference with the estimate of the proposed method, (c) the torsion angle with
#: the backlash borders.
FIG8_PANELS = {
    'a': ('(a) motor torque', 'N m'),
    'b': ('(b) joint torque Ts*, estimate', 'N m'),
    'c': ('(c) torsion angle', 'rad'),
}

#: A run whose scenario name contains this is an experiment scenario (pre-meshing start,
#: encoder noise, inverter lag), shown as Fig. 8 by default.
EXPERIMENT_MARK = 'experiment'

#: The four legend corners, in the order they are tried.
CORNERS = ('RightBottom', 'RightTop', 'LeftTop', 'LeftBottom')
#: Fractions (of the view's width, height) a legend is assumed to cover in its corner when its
#: size is not known (:func:`legend_box` gives it from the entries).
LEGEND_BOX = (0.4, 0.45)
#: The rerun web viewer's legend, measured on a 1900 x 1100 px screenshot of the 4-row Fig. 7
#: blueprint (views of ~570 x 210 px): ~30 px + 6 px per character wide, ~10 px + 20 px per
#: entry high; times a 15 % margin.
LEGEND_PX = {'view_w': 570.0, 'view_h': 210.0, 'w0': 30.0, 'w_char': 6.0, 'h0': 10.0,
             'h_entry': 20.0, 'margin': 1.15}


def legend_box(names: Sequence[str], rows: int = 4) -> tuple[float, float]:
    """(width, height) fractions of a view that a rerun legend with these entry names covers
    (:data:`LEGEND_PX`; a layout of ``rows`` rows instead of 4 has taller views)."""
    p = LEGEND_PX
    if not names:
        return (0.0, 0.0)
    view_h = p['view_h'] * 4.0 / max(rows, 1)
    w = p['margin'] * (p['w0'] + p['w_char'] * max(len(n) for n in names)) / p['view_w']
    h = p['margin'] * (p['h0'] + p['h_entry'] * len(names)) / view_h
    return (min(w, 1.0), min(h, 1.0))


def is_experiment(scenarios: Iterable[str]) -> bool:
    """True when there is at least one scenario name and every one names an experiment."""
    names = list(scenarios)
    return bool(names) and all(EXPERIMENT_MARK in (n or '') for n in names)


def y_range(series: Sequence[tuple[np.ndarray, np.ndarray]], t_range_s: tuple[float, float],
            margin: float = 0.05) -> tuple[float, float] | None:
    """(lo, hi) of every finite value of ``series`` ((t s, values) pairs; values 1-D or one
    column per line) with ``t`` in ``t_range_s``, widened by ``margin`` of the span on both
    sides; None when there is no such value."""
    lo, hi = np.inf, -np.inf
    for t, v in series:
        t = np.asarray(t, dtype=np.float64)
        if not t.size:   # an empty series (no collision in the run): nothing to span
            continue
        v = np.asarray(v, dtype=np.float64).reshape(t.size, -1)
        sel = (t >= t_range_s[0]) & (t <= t_range_s[1])
        vals = v[sel]
        vals = vals[np.isfinite(vals)]
        if vals.size:
            lo, hi = min(lo, float(vals.min())), max(hi, float(vals.max()))
    if not np.isfinite(lo):
        return None
    span = hi - lo if hi > lo else max(abs(hi), 1.0) * 0.1
    return lo - margin * span, hi + margin * span


def corner_box(corner: str, t_range_s: tuple[float, float], y_lim: tuple[float, float],
               box: tuple[float, float] = LEGEND_BOX) -> tuple[float, float, float, float]:
    """(t0, t1, y0, y1) that a legend in ``corner`` covers, in data units."""
    (ta, tb), (ya, yb) = t_range_s, y_lim
    w, h = (tb - ta) * box[0], (yb - ya) * box[1]
    t0, t1 = (tb - w, tb) if corner.startswith('Right') else (ta, ta + w)
    y0, y1 = (ya, ya + h) if corner.endswith('Bottom') else (yb - h, yb)
    return t0, t1, y0, y1


def samples_in_box(series: Sequence[tuple[np.ndarray, np.ndarray]],
                   rect: tuple[float, float, float, float]) -> int:
    """Number of finite samples (t, y) of ``series`` inside ``rect`` = (t0, t1, y0, y1)."""
    t0, t1, y0, y1 = rect
    n = 0
    for t, v in series:
        t = np.asarray(t, dtype=np.float64)
        if not t.size:   # an empty series (no collision in the run): nothing to span
            continue
        v = np.asarray(v, dtype=np.float64).reshape(t.size, -1)
        sel = (t >= t0) & (t <= t1)
        vals = v[sel]
        n += int(np.count_nonzero(np.isfinite(vals) & (vals >= y0) & (vals <= y1)))
    return n


def free_corner(series: Sequence[tuple[np.ndarray, np.ndarray]], t_range_s: tuple[float, float],
                y_lim: tuple[float, float], box: tuple[float, float] = LEGEND_BOX) -> str | None:
    """The first corner of :data:`CORNERS` whose legend box holds no sample, else None."""
    for corner in CORNERS:
        if samples_in_box(series, corner_box(corner, t_range_s, y_lim, box)) == 0:
            return corner
    return None

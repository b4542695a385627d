"""The Fig. 7 / Fig. 8 PNGs and the rerun blueprint: zoom on the collision phase, legends off the
data, the Fig. 8 layout for experiment scenarios; on synthetic bags (synthbag, no ROS)."""

import json
import subprocess
import sys

import numpy as np
import pytest

import synthbag
from rgiwm_bags import rerun_export as rx
from rgiwm_bags.bagdata import load_run
from rgiwm_bags.panels import CORNERS, corner_box, samples_in_box
from rgiwm_bags.report import make_figure
from rgiwm_common.metrics import NS_PER_S, compute_run_metrics

ZOOM_S = 1.5


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp('views')
    return {'paper': (synthbag.write_run(d / 'conv', 'conventional'),
                      synthbag.write_run(d / 'prop', 'proposed')),
            'experiment': (synthbag.write_run(d / 'xconv', 'conventional', scenario='experiment'),
                           synthbag.write_run(d / 'xprop', 'proposed', scenario='experiment'))}


@pytest.fixture(scope='module')
def loaded(bags):
    runs = [load_run(b) for b in bags['paper']]
    metrics = [compute_run_metrics(list(r.wheels.values()), r.vehicle, r.drivetrain,
                                   end_time_s=3.0) for r in runs]
    return runs, metrics


def run(mod, *args):
    return subprocess.run([sys.executable, '-m', f'rgiwm_bags.{mod}', *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def _overlap(a, b):
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


@pytest.mark.parametrize('layout', ['fig7', 'fig8'])
def test_figure_legends_are_off_every_data_axes(loaded, layout):
    runs, metrics = loaded
    fig = make_figure(runs, metrics, layout, ZOOM_S)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    axes = fig.rgiwm_axes
    data = [ax.get_window_extent(r) for (w, _, _), ax in axes.items() if w != 'legend']
    legends = [ax.get_legend() for (w, _, _), ax in axes.items() if w == 'legend']
    assert len(legends) == (4 if layout == 'fig7' else 3) and all(legends)
    for leg in legends:
        box = leg.get_window_extent(r)
        assert not any(_overlap(box, d) for d in data)
    # no legend inside a data axes at all
    assert all(ax.get_legend() is None for (w, _, _), ax in axes.items() if w != 'legend')
    # every series of both methods is named in a legend
    labels = {t.get_text() for leg in legends for t in leg.get_texts()}
    torsion = 'd' if layout == 'fig7' else 'c'
    for m in ('conventional', 'proposed'):
        assert {f'{m}: dtheta', f'{m}: gear collisions', f'{m}: Tm'} <= labels
    assert 'backlash borders ±L/2' in labels
    if layout == 'fig8':
        assert {'proposed: Ts*', 'proposed: Ts estimate'} <= labels
        assert not any(t.startswith('conventional: Ts') for t in labels)
    else:
        assert {'conventional: impact peaks', 'proposed: impact peaks'} <= labels
    # the zoom axes: fixed to [0, 1.5] s, with the borders, every collision and peak in view
    for wheel in ('rear_left', 'rear_right'):
        zd = axes[(wheel, True, torsion)]
        assert zd.get_xlim() == pytest.approx((0.0, ZOOM_S))
        lo, hi = zd.get_ylim()
        assert lo < -synthbag.H and hi > synthbag.H
        marks = {m: sorted(x for line in zd.get_lines() if line.get_marker() == 'x'
                           and line.get_label() == f'{m}: gear collisions'
                           for x in line.get_xdata()) for m in ('conventional', 'proposed')}
        for m in marks:
            want = [tc for tc, *_ in synthbag.events(m, wheel) if tc <= ZOOM_S]
            assert marks[m] == pytest.approx(want) and want
        if layout == 'fig7':
            zc = axes[(wheel, True, 'c')]
            lo, hi = zc.get_ylim()
            for m in ('conventional', 'proposed'):
                for _, _, _tp, pk in synthbag.events(m, wheel):
                    assert lo < pk < hi
        full = axes[(wheel, False, torsion)]
        assert full.get_xlim()[1] > 2.9  # the whole run


def test_pngs_for_fig7_and_fig8(bags, tmp_path):
    import matplotlib.image
    res = run('report', *bags['paper'], '--end-time', 3, '--png', tmp_path / 'f7.png',
              '--fig8', tmp_path / 'f8.png', '--zoom-s', 1.3)
    assert res.returncode == 0, res.stderr
    for name in ('f7.png', 'f8.png'):
        img = matplotlib.image.imread(tmp_path / name)
        assert img.shape[1] > 1600 and img.shape[0] > 800
        assert img[..., :3].std() > 0.05
    assert not (tmp_path / 'f7_fig8.png').exists()  # not an experiment: no automatic Fig. 8
    # experiment scenarios: --png also writes Fig. 8 next to it
    res = run('report', *bags['experiment'], '--end-time', 3, '--png', tmp_path / 'x.png')
    assert res.returncode == 0, res.stderr
    assert (tmp_path / 'x.png').is_file() and (tmp_path / 'x_fig8.png').is_file()
    assert f'figure {tmp_path / "x_fig8.png"}' in res.stdout
    res = run('report', *bags['paper'], '--zoom-s', 'nan')
    assert res.returncode == 2 and '--zoom-s' in res.stderr and 'Traceback' not in res.stderr


def test_vibration_row_and_json(bags, tmp_path):
    out = tmp_path / 'm.json'
    res = run('report', *bags['paper'], '--end-time', 3, '--json', out)
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    runs = {r['method']: r for r in doc['runs']}
    # the synthetic estimate is a ramp in the RMS window [2, 3] s: no vibration
    for wheel in ('rear_left', 'rear_right'):
        assert runs['proposed']['metrics']['wheels'][wheel]['estimate_vibration_rms_nm'] \
            == pytest.approx(0.0, abs=1e-6)
        assert runs['conventional']['metrics']['wheels'][wheel]['estimate_vibration_rms_nm'] is None
    assert 'rear_left est. vibration [N m]' in res.stdout
    assert 'estimate vibration RMS (above 20 Hz' in res.stdout


def _data(runs, metrics):
    roots = rx.entity_roots(runs)
    ents = rx._entities(runs, metrics, roots)
    return roots, {p: (np.asarray(st, dtype=np.float64) / NS_PER_S, np.asarray(v, dtype=np.float64))
                   for p, *_, st, v in ents}, {p: n for p, _, _, _, n, _, _ in ents}


@pytest.mark.parametrize('layout', ['fig7', 'fig8'])
def test_rerun_blueprint_zoom_views_and_legend_corners(loaded, layout):
    runs, metrics = loaded
    roots, data, names = _data(runs, metrics)
    wheels = ['rear_left', 'rear_right']
    specs = rx.view_specs(roots, wheels, layout, ZOOM_S, data, names=names)
    n_panels = 4 if layout == 'fig7' else 3
    assert len(specs) == 2 * 2 * n_panels
    zoom = [s for s in specs if s.zoom]
    assert len(zoom) == 2 * n_panels and all(s.time_range_s == (0.0, ZOOM_S) for s in zoom)
    t_end = (synthbag.N - 1) / 1000.0
    moved = 0
    for s in specs:
        series = [data[c] for c in s.contents if c in data]
        assert series, s.name
        span = s.time_range_s or (0.0, t_end)
        # the legend box grows with the entries (and their length)
        entries = [n for c in s.contents if c in data for n in names[c]]
        assert s.legend_box[1] > 0.075 * len(entries) and s.legend_box[0] > 0.2
        if s.legend is not None:
            box = corner_box(s.legend, span, s.y_range, s.legend_box)
            assert samples_in_box(series, box) == 0, s.name
        else:  # hidden only when every corner would cover data
            assert all(samples_in_box(series, corner_box(c, span, s.y_range, s.legend_box))
                       for c in CORNERS), s.name
        # the old top-left legend would have covered data in the torque / torsion views
        old = samples_in_box(series, corner_box('LeftTop', span, s.y_range, s.legend_box))
        moved += old > 0 and s.legend != 'LeftTop'
    assert moved > 0
    assert any(s.legend for s in zoom) and any(s.legend for s in specs if not s.zoom)
    torsion = [s for s in zoom if s.panel == ('d' if layout == 'fig7' else 'c')]
    for s in torsion:  # borders and collision markers of both methods in the zoom views
        assert {f'/{r}/{s.wheel}/collisions' for r in roots} <= set(s.contents)
        assert f'/conventional/{s.wheel}/backlash_rad' in s.contents
        assert s.y_range[0] < -synthbag.H and s.y_range[1] > synthbag.H
    if layout == 'fig8':
        b = [s for s in specs if s.panel == 'b']
        assert all(set(s.contents) == {f'/proposed/{s.wheel}/joint_torque/reference_nm',
                                       f'/proposed/{s.wheel}/joint_torque/estimate_nm'} for s in b)

    # the rerun objects carry the same ranges and corners
    import rerun.blueprint as rrb
    bp = rx.blueprint(roots, wheels, layout, ZOOM_S, data, names=names)
    views, texts = [], []

    def walk(c):
        for x in getattr(c, 'contents', []) or []:
            if isinstance(x, rrb.TimeSeriesView):
                views.append(x)
            elif isinstance(x, rrb.TextDocumentView):
                texts.append(x)
            else:
                walk(x)
    walk(bp.root_container)
    assert [t.origin for t in texts] == [rx.KEY_ENTITY]  # the colour key, outside every plot
    key = rx.key_text(roots)
    assert 'conventional **blue**' in key and 'proposed **red**' in key
    assert [v.name for v in views] == [s.name for s in specs if s.wheel == 'rear_left'] + \
        [s.name for s in specs if s.wheel == 'rear_right']
    by_name = {s.name: s for s in specs}
    for v in views:
        s = by_name[v.name]
        legend = v.properties['PlotLegend']
        text = repr(legend)
        if s.legend:
            assert f'corner=[{getattr(rrb.Corner2D, s.legend).value}]' in text and 'True' in text
        else:
            assert 'visible=[False]' in text
        if s.zoom:
            assert "'end': 1500000000, 'start': 0" in repr(v.properties['VisibleTimeRanges'])
            assert "'end': 1500000000, 'start': 0" in repr(v.properties['TimeAxis'])
        else:
            assert 'VisibleTimeRanges' not in v.properties


def test_rerun_export_layout_choice(bags, tmp_path):
    runs = [load_run(b) for b in bags['experiment']]
    assert rx.choose_layout('auto', runs) == 'fig8'
    assert rx.choose_layout('fig7', runs) == 'fig7'
    assert rx.choose_layout('auto', [load_run(b) for b in bags['paper']]) == 'fig7'
    res = run('rerun_export', *bags['experiment'], '-o', tmp_path / 'x.rrd', '--zoom-s', 1.0)
    assert res.returncode == 0, res.stderr
    assert 'fig8 layout' in res.stdout
    from rerun.chunk import RrdReader
    assert RrdReader(tmp_path / 'x.rrd').blueprints()
    res = run('rerun_export', *bags['experiment'], '-o', tmp_path / 'y.rrd', '--layout', 'fig9')
    assert res.returncode == 2 and '--layout' in res.stderr


def test_corner_check_sees_data():
    t = np.linspace(0.0, 10.0, 1001)
    rising = [(t, t)]  # fills the diagonal: top-right and bottom-left hold data
    assert samples_in_box(rising, corner_box('RightTop', (0, 10), (0, 10))) > 0
    assert samples_in_box(rising, corner_box('LeftBottom', (0, 10), (0, 10))) > 0
    assert samples_in_box(rising, corner_box('RightBottom', (0, 10), (0, 10))) == 0
    assert samples_in_box(rising, corner_box('LeftTop', (0, 10), (0, 10))) == 0
    assert CORNERS[0] == 'RightBottom'


def test_y_range_skips_a_series_without_samples():
    """A run without collisions (e.g. 0.1 s long) has empty series: they scale nothing (the
    rerun export died on them with a reshape error)."""
    from rgiwm_bags.panels import y_range
    empty = (np.zeros(0), np.zeros(0))
    assert y_range([empty], (0.0, 1.0)) is None
    lo, hi = y_range([empty, (np.array([0.0, 1.0]), np.array([2.0, 4.0]))], (0.0, 1.0))
    assert lo < 2.0 and hi > 4.0

"""report and rerun_export on synthetic bags whose collisions and peaks are placed by hand."""

import json
import subprocess
import sys
from collections import Counter

import pytest

import synthbag
from rgiwm_bags.bagwriter import BagWriter, TopicSpec, make_typestore

# a plant file that differs from Table III, so that using it (not the defaults) is visible
PLANT = {'motor_inertia_kgm2': 0.4, 'load_inertia_kgm2': 1.0, 'gear_ratio': 5.0,
         'tire_radius_m': 0.3, 'vehicle_mass_kg': 500.0}
PLANT_YAML = f"""rgiwm_sim:
  ros__parameters:
    plant:
      control_period_s: 0.001
      wheel:
        motor_inertia_kgm2: 0.3
        load_inertia_kgm2: {PLANT['load_inertia_kgm2']}
        gear_ratio: {PLANT['gear_ratio']}
        tire_radius_m: {PLANT['tire_radius_m']}
        vehicle_mass_share_kg: {PLANT['vehicle_mass_kg']}
      rear_left:
        motor_inertia_kgm2: {PLANT['motor_inertia_kgm2']}
      rear_right:
        motor_inertia_kgm2: {PLANT['motor_inertia_kgm2']}
"""


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp('bags')
    plant = d / 'plant.yaml'
    plant.write_text(PLANT_YAML)
    return (synthbag.write_run(d / 'conv', 'conventional', plant),
            synthbag.write_run(d / 'prop', 'proposed', plant))


def run(mod, *args):
    res = subprocess.run([sys.executable, '-m', f'rgiwm_bags.{mod}', *map(str, args)],
                         capture_output=True, text=True, timeout=120)
    return res


@pytest.fixture(scope='module')
def report_json(bags, tmp_path_factory):
    out = tmp_path_factory.mktemp('report') / 'm.json'
    res = run('report', '--compare', *bags, '--end-time', 3, '--json', out)
    assert res.returncode == 0, res.stderr
    return json.loads(out.read_text()), res.stdout


def test_collisions_impacts_and_references(report_json):
    doc, _ = report_json
    runs = {r['method']: r for r in doc['runs']}
    assert runs['conventional']['drivetrain_source'] == 'params/plant.yaml'
    for method, r in runs.items():
        for wheel in ('rear_left', 'rear_right'):
            w = r['metrics']['wheels'][wheel]
            t, _, _, ref, _ = synthbag.signals(method, wheel)
            want = synthbag.events(method, wheel)
            assert w['n_collisions'] == len(want)
            assert [c['flank'] for c in w['collisions']] == [f for _, f, _, _ in want]
            assert [c['time_s'] for c in w['collisions']] == pytest.approx([e[0] for e in want])
            for imp, (_, _, tp, pk) in zip(w['impacts'], want):
                assert imp['peak_time_s'] == pytest.approx(tp)
                assert imp['peak_joint_torque_nm'] == pytest.approx(pk)
                k = int(round(tp * 1000))
                if method == 'proposed':
                    r_nm = ref[k]  # Ts*
                else:               # what Tm* transmits, with the attached plant file
                    r_nm = synthbag.conventional_reference_nm(ref[k], PLANT)
                assert imp['reference_nm'] == pytest.approx(r_nm)
                assert imp['overshoot_nm'] == pytest.approx(pk - r_nm)
            assert w['first_impact_peak_nm'] == pytest.approx(want[0][3])
            assert w['largest_impact_peak_nm'] == pytest.approx(max((e[3] for e in want), key=abs))
            assert w['rms_from_s'] == pytest.approx(2.0) and w['rms_to_s'] == pytest.approx(3.0)
        v = synthbag.SPEED_MPS_PER_S[method] * 3.0
        assert r['metrics']['vehicle_speed_at_end_mps'] == pytest.approx(v)
    p = runs['proposed']['metrics']['wheels']['rear_left']
    assert p['tracking_rms_nm'] == pytest.approx(synthbag.TRACKING_ERROR_NM)
    assert p['estimate_rms_nm'] == pytest.approx(synthbag.ESTIMATE_ERROR_NM)
    assert runs['conventional']['metrics']['wheels']['rear_left']['estimate_rms_nm'] is None


def test_comparison_reductions(report_json):
    doc, text = report_json
    cmp = doc['comparison']
    for wheel in ('rear_left', 'rear_right'):
        conv = synthbag.events('conventional', wheel)
        prop = synthbag.events('proposed', wheel)
        c = cmp['wheels'][wheel]
        lc = max(abs(e[3]) for e in conv)
        lp = max(abs(e[3]) for e in prop)
        assert c['largest_impact_reduction_pct'] == pytest.approx((lc - lp) / lc * 100)
        fc, fp = abs(conv[0][3]), abs(prop[0][3])
        assert c['first_impact_reduction_pct'] == pytest.approx((fc - fp) / fc * 100)
        assert (c['collisions_conventional'], c['collisions_proposed']) == (len(conv), len(prop))
    want = (synthbag.SPEED_MPS_PER_S['proposed'] / synthbag.SPEED_MPS_PER_S['conventional']
            - 1) * 100
    assert cmp['speed_difference_pct'] == pytest.approx(want)
    assert {a['check'].split(':')[0] for a in doc['acceptance']} >= {'rear_left', 'rear_right'}
    # the printed table: the paper's values next to ours, and the acceptance lines
    assert '9.5 -> 4.3, 54.7 %' in text
    assert text.count('[PASS]') + text.count('[FAIL]') == len(doc['acceptance'])
    assert 'simulator /gear_collisions: 3 (the same)' in text


def test_pair_is_found_from_the_runs_in_any_order(bags, tmp_path):
    out = tmp_path / 'm.json'
    res = run('report', bags[1], bags[0], '--end-time', 3, '--json', out)
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    c = doc['comparison']['wheels']['rear_left']
    assert c['largest_impact_conventional_nm'] == pytest.approx(9.5)
    assert c['largest_impact_proposed_nm'] == pytest.approx(4.3)


def test_png_of_the_fig7_panels(bags, tmp_path):
    import matplotlib.image
    png = tmp_path / 'fig7.png'
    res = run('report', *bags, '--end-time', 3, '--png', png)
    assert res.returncode == 0, res.stderr
    img = matplotlib.image.imread(png)
    assert img.shape[0] > 800 and img.shape[1] > 1000
    assert img[..., :3].std() > 0.05  # not a blank canvas


def test_unreadable_bags_are_reported(tmp_path, bags):
    res = run('report', tmp_path / 'nothing')
    assert res.returncode == 2 and 'no such bag' in res.stderr
    killed = tmp_path / 'killed'
    killed.mkdir()
    (killed / 'killed.mcap').write_bytes((bags[0] / 'conv.mcap').read_bytes()[:100_000])
    res = run('report', killed)
    assert res.returncode == 2 and 'bag_reindex' in res.stderr
    # a bag without ground truth (e.g. recorded on the car) is not a run the metrics can use
    store = make_typestore()
    w = BagWriter(tmp_path / 'enc',
                  [TopicSpec('/rear_left/encoders', 'sensor_msgs/msg/JointState')], store)
    w.close()
    res = run('report', tmp_path / 'enc')
    assert res.returncode == 2 and 'ground_truth' in res.stderr


def _rrd_rows(path):
    from rerun.chunk import RrdReader
    reader = RrdReader(path)
    rows, times = Counter(), {}
    for chunk in reader.stream().to_chunks():
        if chunk.is_static:
            continue
        rows[chunk.entity_path] += chunk.num_rows
        batch = chunk.to_record_batch()
        if 'sim_time' in batch.schema.names:
            t = batch.column('sim_time').cast('int64').to_numpy()
            lo, hi = times.get(chunk.entity_path, (t.min(), t.max()))
            times[chunk.entity_path] = (min(lo, t.min()), max(hi, t.max()))
    return rows, times, reader


def test_rerun_export_has_every_panel_entity(bags, tmp_path):
    rrd = tmp_path / 'cmp.rrd'
    res = run('rerun_export', *bags, '-o', rrd)
    assert res.returncode == 0, res.stderr
    rows, times, reader = _rrd_rows(rrd)
    assert reader.blueprints(), 'no blueprint in the recording'
    n = synthbag.N
    for root in ('conventional', 'proposed'):
        assert rows[f'/{root}/vehicle/speed_mps'] == n
        for wheel in ('rear_left', 'rear_right'):
            for leaf in ('motor_torque_nm', 'joint_torque/true_nm', 'joint_torque/reference_nm',
                         'torsion_angle_rad'):
                assert rows[f'/{root}/{wheel}/{leaf}'] == n, (root, wheel, leaf)
                assert times[f'/{root}/{wheel}/{leaf}'] == (0, (n - 1) * synthbag.DT_NS)
            assert rows[f'/{root}/{wheel}/collisions'] == len(synthbag.events(root, wheel))
            # the borders once per wheel: both runs have the same L
            assert rows[f'/{root}/{wheel}/backlash_rad'] == (n if root == 'conventional' else 0)
        est = f'/{root}/rear_left/joint_torque/estimate_nm'
        assert rows[est] == (n if root == 'proposed' else 0)
    res = subprocess.run(['rerun', 'rrd', 'verify', str(rrd)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


def test_report_writes_the_rrd_too_and_rerun_reads_our_mcap(bags, tmp_path):
    rrd = tmp_path / 'r.rrd'
    res = run('report', *bags, '--end-time', 3, '--rrd', rrd)
    assert res.returncode == 0, res.stderr
    assert _rrd_rows(rrd)[0]['/proposed/rear_left/torsion_angle_rad'] == synthbag.N
    # rerun's own MCAP importer opens a recorded bag, custom messages included
    conv = tmp_path / 'mcap.rrd'
    res = subprocess.run(['rerun', 'mcap', 'convert', str(bags[1] / 'prop.mcap'), '-o', str(conv)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    rows, _, _ = _rrd_rows(conv)
    topics = {p for p in rows if 'ground_truth' in p or 'controller_state' in p}
    assert any('rear_left/ground_truth' in p for p in topics), sorted(rows)[:20]
    # one row per message: the batches of the ground truth and the controller state (every
    # sample is in its row; the report's own .rrd above has one row per sample)
    assert max(rows[p] for p in topics) >= -(-synthbag.N // synthbag.BATCH)
    res = subprocess.run(['rerun', 'rrd', 'verify', str(conv)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


def test_data_checks_name_gaps_and_count_mismatches():
    import numpy as np
    from rgiwm_bags.bagdata import data_checks
    from rgiwm_common.metrics import WheelSeries
    st = np.delete(np.arange(1000, dtype=np.int64) * 1_000_000, [10, 11, 500])  # 3 lost samples
    z = np.zeros(st.size)
    s = WheelSeries('rear_left', 'proposed', st, z, z, z, z, z, z + 0.0366, st, z, z)
    notes = data_checks({'rear_left': s}, {'/rear_left/encoders': st.size,
                                           '/rear_left/motor_torque_command': st.size - 1})
    assert notes == ['rear_left/ground_truth: 3 samples missing in 2 gaps',
                     f'/rear_left/motor_torque_command: {st.size - 1} samples, rear_left/'
                     f'ground_truth has {st.size} (samples lost or not answered)']
    assert data_checks({'rear_left': s}, {'/rear_left/encoders': st.size})[1:] == []


def test_a_run_whose_simulator_rejected_commands_is_marked_failed(tmp_path):
    # The simulator's last /sim/diagnostics counts win; a clean run's (all zero, or an older
    # simulator without the counts) adds no line.
    zero = {f'rejected_{r}': 0 for r in ('stamp_behind', 'stamp_ahead', 'duplicate',
                                         'bad_joint', 'nonfinite')}
    early = {'rear_left': {'steps': 1000, 'rejected_commands': 0, **zero}}
    late = {'rear_left': {'steps': 3000, 'rejected_commands': 1, **zero,
                          'rejected_stamp_ahead': 1},
            'rear_right': {'steps': 3000, 'rejected_commands': 3, **zero,
                           'rejected_stamp_ahead': 1, 'rejected_nonfinite': 2}}
    bad = synthbag.write_run(tmp_path / 'bad', 'conventional', diagnostics=[early, late])
    clean = synthbag.write_run(tmp_path / 'clean', 'proposed', diagnostics=[early])
    old = synthbag.write_run(tmp_path / 'old', 'proposed',
                             diagnostics=[{'rear_left': {'steps': 3000, 'late_commands': 0}}])
    res = run('report', bad, clean, old, '--end-time', 3)
    assert res.returncode == 0, res.stderr
    # (the run's own line; the verdict's, first in the report, is tested below)
    failed = [line for line in res.stdout.splitlines() if line.startswith('   RUN FAILED')]
    assert failed == ['   RUN FAILED: the simulator rejected 4 motor-torque commands (rear_left: '
                      '1 stamp_ahead; rear_right: 1 stamp_ahead, 2 nonfinite); its physics may '
                      'be wrong (docs/topics.md)'], res.stdout
    # the line belongs to the bad run's block
    blocks = res.stdout.split('== ')
    assert 'RUN FAILED' in next(b for b in blocks if b and str(bad) in b.splitlines()[0])


# --- the verdict: a failed run says so first, on every output --------------------------------

_ZERO = {f'rejected_{r}': 0 for r in ('stamp_behind', 'stamp_ahead', 'duplicate', 'bad_joint',
                                      'nonfinite')}
_REJECTED = {'rear_left': {'steps': 3000, 'rejected_commands': 2, **_ZERO,
                           'rejected_stamp_ahead': 2}}
_VERDICT = ["RUN FAILED (commands rejected): these results are not valid (not the paper's "
            "comparison); 1 reason:",
            '  - conventional: the simulator rejected 2 motor-torque commands']


def _banner_rows(png):
    """Rows of the PNG that are mostly the banner's red, from the top down."""
    import matplotlib.image
    import numpy as np
    from rgiwm_bags.report import BANNER_RGB
    img = matplotlib.image.imread(png)[..., :3]
    red = np.all(np.abs(img - np.array(BANNER_RGB)) < 0.02, axis=2)
    return np.flatnonzero(red.mean(axis=1) > 0.5), img.shape[0]


@pytest.fixture(scope='module')
def failed_run(tmp_path_factory):
    d = tmp_path_factory.mktemp('failed')
    bad = synthbag.write_run(d / 'bad', 'conventional', diagnostics=[_REJECTED])
    clean = synthbag.write_run(d / 'clean', 'proposed')
    res = run('report', bad, clean, '--end-time', 3, '--png', d / 'fig7.png', '--rrd',
              d / 'r.rrd', '--json', d / 'm.json')
    assert res.returncode == 0, res.stderr
    return d, res.stdout


def test_a_failed_runs_report_and_json_start_with_the_verdict(failed_run):
    d, out = failed_run
    assert out.splitlines()[:3] == [*_VERDICT, '']
    doc = json.loads((d / 'm.json').read_text())
    assert list(doc)[0] == 'verdict'
    assert doc['verdict'] == {'held': False, 'reasons': [_VERDICT[1][4:]]}


def test_a_failed_runs_figure_has_the_red_band_on_top(failed_run, bags, tmp_path):
    d, _ = failed_run
    rows, height = _banner_rows(d / 'fig7.png')
    assert rows.size > 10 and rows.max() < 0.1 * height, (rows, height)
    # a run that held: no band
    res = run('report', *bags, '--end-time', 3, '--png', tmp_path / 'held.png')
    assert res.returncode == 0, res.stderr
    assert _banner_rows(tmp_path / 'held.png')[0].size == 0


def test_the_figure_of_a_failed_run_names_it_in_the_band_and_the_title(tmp_path):
    from rgiwm_bags.bagdata import load_run
    from rgiwm_bags.report import make_figure
    from rgiwm_bags.verdict import verdict_of
    from rgiwm_common.metrics import compute_run_metrics
    runs = [load_run(synthbag.write_run(tmp_path / 'bad', 'conventional',
                                        diagnostics=[_REJECTED])),
            load_run(synthbag.write_run(tmp_path / 'clean', 'proposed'))]
    metrics = [compute_run_metrics(list(r.wheels.values()), r.vehicle, r.drivetrain, 3.0)
               for r in runs]
    for layout in ('fig7', 'fig8'):
        fig = make_figure(runs, metrics, layout, verdict=verdict_of(runs))
        texts = [t.get_text() for t in fig.rgiwm_axes[('banner', False, '')].texts]
        assert texts == ['\n'.join(_VERDICT)]
        assert "the paper's" not in fig._suptitle.get_text()
        assert 'FAILED' in fig._suptitle.get_text()
        held = make_figure(runs[1:], metrics[1:], layout, verdict=verdict_of(runs[1:]))
        assert ('banner', False, '') not in held.rgiwm_axes
        assert "the paper's Fig." in held._suptitle.get_text()


def test_a_failed_runs_rerun_recording_has_the_verdict_on_top(failed_run):
    from rerun.chunk import RrdReader
    d, _ = failed_run
    reader = RrdReader(d / 'r.rrd')
    texts = [chunk.to_record_batch().column('TextDocument:text').to_pylist()
             for chunk in reader.stream().to_chunks() if chunk.entity_path == '/verdict']
    assert len(texts) == 1 and _VERDICT[1][4:] in texts[0][0][0], texts
    assert 'RUN FAILED' in texts[0][0][0]


def test_the_verdict_is_every_reason_of_every_run_one_line_each(tmp_path):
    from rgiwm_bags.bagdata import load_run
    from rgiwm_bags.verdict import REASONS, verdict_of
    bad = load_run(synthbag.write_run(tmp_path / 'bad', 'conventional', diagnostics=[_REJECTED]))
    clean = load_run(synthbag.write_run(tmp_path / 'clean', 'proposed'))
    assert verdict_of([clean]).held and verdict_of([clean]).lines() == []
    assert verdict_of([bad, clean]).lines() == _VERDICT
    # a reason is one function of a run
    def stopped(run):
        return [f'{run.label}: emergency stop engaged'] if run.method == 'proposed' else []
    v = verdict_of([bad, clean], (*REASONS, stopped))
    assert v.reasons == (_VERDICT[1][4:], 'proposed: emergency stop engaged')
    assert v.lines()[0].endswith('2 reasons:') and not v.held
    # the headline names what failed: a marked check by its kind, another by its name
    assert v.lines()[0].startswith('RUN FAILED (commands rejected; stopped): ')


def test_a_run_shorter_than_the_rms_window_is_not_judged(tmp_path, monkeypatch):
    """A 1.5 s pair with the default RMS window [max(2 s, first collision), end]: the window is
    not reached, so the RMS lines say "not judged", never FAIL or an inverted window; the
    metrics the run does reach (impacts, collisions, speed) are judged as usual."""
    monkeypatch.setattr(synthbag, 'N', 1501)   # samples 0 .. 1.5 s (every event in it)
    conv = synthbag.write_run(tmp_path / 'conv', 'conventional')
    prop = synthbag.write_run(tmp_path / 'prop', 'proposed')
    out = tmp_path / 'm.json'
    res = run('report', '--compare', conv, prop, '--json', out)
    assert res.returncode == 0, res.stderr
    text = res.stdout
    assert '[FAIL]' not in text, text
    assert '[2.000, 1.500]' not in text
    lines = text.splitlines()
    not_judged = [ln for ln in lines if ln.strip().startswith('[not judged: shorter than the '
                                                              'window]')]
    assert len(not_judged) == 4, text   # tracking and estimate RMS, both wheels
    assert all(' RMS <= ' in ln for ln in not_judged)
    assert sum('not judged: shorter than the window (from 2.000 s, run to 1.500 s)' in ln
               for ln in lines) == 4, text   # each run's summary row, both wheels
    assert text.count('[PASS]') == 7, text   # 3 per wheel, and the speeds
    doc = json.loads(out.read_text())
    m = doc['runs'][1]['metrics']['wheels']['rear_left']
    assert m['rms_window_reached'] is False and m['tracking_rms_nm'] is None
    assert [a['passed'] for a in doc['acceptance']].count(None) == 4


def test_a_run_without_impacts_is_not_judged_on_them(tmp_path, monkeypatch):
    """A pair without any collision (a run too short for one, or a car that has none): the
    impact reductions and "fewer collisions" have nothing to compare and say so, never FAIL."""
    for method in ('conventional', 'proposed'):
        monkeypatch.setitem(synthbag.EXPECTED, method, [])
    conv = synthbag.write_run(tmp_path / 'conv', 'conventional')
    prop = synthbag.write_run(tmp_path / 'prop', 'proposed')
    out = tmp_path / 'm.json'
    res = run('report', '--compare', conv, prop, '--json', out)
    assert res.returncode == 0, res.stderr
    text = res.stdout
    about = [ln.strip() for ln in text.splitlines()
             if 'impact reduced' in ln or 'fewer collisions' in ln]
    assert about and not any(ln.startswith('[FAIL]') for ln in about), text
    nothing = [ln.strip() for ln in text.splitlines()
               if ln.strip().startswith('[not judged: nothing to compare]')]
    assert len(nothing) == 6, text   # largest and first impact, collisions; both wheels
    assert sum('impact reduced' in ln for ln in nothing) == 4
    doc = json.loads(out.read_text())
    assert [a['passed'] for a in doc['acceptance']].count(None) == 6

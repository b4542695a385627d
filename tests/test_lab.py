"""scripts/lab.sh as a process (issue 11, section 2): the paper's comparison through the CAN
path in lockstep against the simulator's run of the same scenario, and its determinism.

Inside the private network namespace of scripts/test.sh (udp_multicast stays on loopback;
``RGIWM_IN_NETNS=1`` tells the scripts that the namespace exists). A short run (1.5 s: both
methods' first collisions happen before 1.2 s) keeps the suite fast. Assertions are on the
reports' figures and counters, never on wall-clock time.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from rgiwm_nodetest import ROOT, require_confined

DURATION = '1.5'
HANG_S = 900.0   # only against a hung test: 2 methods, lockstep on a loaded machine


def _script(name: str, bags: Path, *args: str) -> Path:
    done = subprocess.run(['bash', str(ROOT / 'scripts' / name), '--duration', DURATION,
                           '--bags-dir', str(bags), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=HANG_S, env={**os.environ, 'RGIWM_IN_NETNS': '1'})
    assert done.returncode == 0, f'{name} exit {done.returncode}:\n{done.stderr[-4000:]}'
    sessions = [p for p in bags.iterdir() if (p / 'report.txt').is_file()]
    assert len(sessions) == 1, sessions
    return sessions[0]


def _metrics(session: Path) -> dict[tuple[str, str], dict]:
    doc = json.loads((session / 'metrics.json').read_text())
    return {(r['method'], w): m for r in doc['runs'] for w, m in r['metrics']['wheels'].items()}


def _normalised(report: str, bags: Path) -> str:
    """The report without what differs between two runs by construction: the bag and session
    names (time of day), the commit line, the wall-clock figures of the CAN summary (loop age,
    lockstep wall time and answer waits: informative, measured on the bridge's and the fake
    car's monotonic clocks) and the nodes' compute time per sample (thread CPU time)."""
    text = report.replace(str(bags), 'BAGS')
    text = re.sub(r'\d{8}-\d{6}', 'STAMP', text)
    text = re.sub(r'commit \S+( \(dirty\))?', 'commit X', text)
    text = re.sub(r'loop age p50/p99/max [0-9./]+ ms', 'loop age', text)
    text = re.sub(r'lockstep, [0-9.]+ s wall, real-time factor [0-9.]+, answer wait '
                  r'p50/p99/max [0-9./]+ us', 'lockstep', text)
    # the nodes' CPU time per sample (rgiwm_bags.computetime): measured, not simulated
    text = re.sub(r'compute time per sample .*', 'compute time', text)
    return text


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    require_confined()
    base = tmp_path_factory.mktemp('lab')
    sim = _script('sim.sh', base / 'sim')
    # a group of this test's own (the bridge's process tests use 239.74.163.2)
    lab1 = _script('lab.sh', base / 'lab1', '--lockstep', '--channel', '239.74.163.73')
    lab2 = _script('lab.sh', base / 'lab2', '--channel', '239.74.163.73')   # lockstep: default
    return sim, lab1, lab2


def test_lab_lockstep_matches_the_simulator(runs):
    sim, lab, _ = runs
    s, lb = _metrics(sim), _metrics(lab)
    assert sorted(s) == sorted(lb) == sorted((m, w) for m in ('conventional', 'proposed')
                                            for w in ('rear_left', 'rear_right'))
    for key in s:
        assert lb[key]['n_collisions'] == s[key]['n_collisions'] >= 1, key
        for peak in ('first_impact_peak_nm', 'largest_impact_peak_nm'):
            assert lb[key][peak] == pytest.approx(s[key][peak], rel=0.01), (key, peak)
    # The collisions happen at the same samples: the stamps are the plant's virtual time k T.
    for key in s:
        assert [c['stamp_ns'] for c in lb[key]['collisions']] == \
            [c['stamp_ns'] for c in s[key]['collisions']], key


def test_lab_report_has_the_can_path_and_no_safety_trip(runs):
    _, lab, _ = runs
    report = (lab / 'report.txt').read_text()
    for method in ('conventional', 'proposed'):
        assert re.search(rf'CAN path, {method} \(.*\) \(lockstep;', report), method
    assert report.count('verdict: lockstep, no safety check tripped') == 2
    for wheel in ('rear_left', 'rear_right'):
        lines = [ln for ln in report.splitlines() if ln.startswith(f'  {wheel}: ')
                 and 'torque frames' in ln]
        assert len(lines) == 2, lines
        for ln in lines:
            assert 'watchdog trips 0 ' in ln and 'LATE 0,' in ln and 'UNANSWERED 0,' in ln
            assert 'stopped 1;' in ln     # the controller's last zero-torque command
    # Every sample answered and applied: steps = duration / T, no inverter fault.
    assert report.count('fake car: 1500 steps') == 2
    assert '(0 faults, 0 corrupt frames)' in report and 'FAULT' not in report


def test_two_lab_runs_give_identical_reports(runs):
    _, lab1, lab2 = runs
    r1, r2 = (_normalised((p / 'report.txt').read_text(), p.parent) for p in (lab1, lab2))
    assert r1 == r2
    m1, m2 = _metrics(lab1), _metrics(lab2)
    assert m1 == m2


def test_realtime_never_passes_silently(tmp_path):
    """lab.sh --realtime on whatever this machine gives: the report's verdict says whether the
    loop held its rate, and the exit code agrees with it (0 held, 9 did not: never a silent
    pass). Which of the two happens depends on the machine's load; the agreement does not."""
    require_confined()
    done = subprocess.run(['bash', str(ROOT / 'scripts' / 'lab.sh'), '--realtime', '--duration',
                           '1', '--methods', 'proposed', '--channel', '239.74.163.75',
                           '--bags-dir', str(tmp_path)], cwd=ROOT, capture_output=True,
                          text=True, timeout=HANG_S, env={**os.environ, 'RGIWM_IN_NETNS': '1'})
    assert done.returncode in (0, 9), f'exit {done.returncode}:\n{done.stderr[-4000:]}'
    report = next(tmp_path.glob('*/report.txt')).read_text()
    verdicts = re.findall(r'^  verdict: (.*)$', report, re.M)
    assert len(verdicts) == 1, report
    held = verdicts[0].startswith('the loop held its rate')
    assert held or verdicts[0].startswith('THE LOOP DID NOT HOLD ITS RATE: '), verdicts
    assert done.returncode == (0 if held else 9), (done.returncode, verdicts)
    assert re.search(r'encoder samples: \d+ published, \d+ stale, \d+ in the bag',
                     report), report


#: Inside the run's network namespace: wait for 500 torque frames with Enable = 1 on the run's
#: bus (both wheels: 250 samples, 0.25 s of the run's time had torque), say so, exit. No ROS: a
#: python-can listener.
_TORQUE_EAR = """
import sys, can
from rgiwm_can_bridge.codec import FrameCodec, TorqueCommandFrame
from rgiwm_can_bridge.params import BusParams, bus_kwargs
codec = FrameCodec()
bus = can.Bus(**bus_kwargs(BusParams('udp_multicast', sys.argv[1], 0)))
print('listening', flush=True)
n = 0
while n < 500:
    msg = bus.recv(timeout=1.0)
    if msg is None:
        continue
    try:
        frame = codec.decode(msg)
    except Exception:
        continue
    n += isinstance(frame, TorqueCommandFrame) and frame.enable
print('torque', flush=True)
bus.shutdown()
"""


def test_estop_from_another_shell_stops_a_lab_run_and_the_run_says_so(tmp_path):
    """A lockstep lab run in a network namespace of its own (scripts/netns.sh, as lab.sh makes
    from a shell); ``estop`` with no arguments from this process (outside that namespace, a
    second shell) finds the run's record, stops it and names it; the run completes, exits 10
    and its report's first line says that the emergency stop was engaged. Mid-run by
    construction: a listener on the run's bus reports its first enabled torque frame, then the
    fake car is held (SIGSTOP) while the stop is sent, however loaded the machine."""
    require_confined()
    from rgiwm_common.liveruns import live_runs
    group = '239.74.163.77'
    runs, state, bags = tmp_path / 'runs', tmp_path / 'state', tmp_path / 'bags'
    env = {**os.environ, 'RGIWM_RUN_DIR': str(runs), 'RGIWM_STATE_DIR': str(state)}
    env.pop('RGIWM_IN_NETNS', None)               # netns.sh: a namespace of the run's own
    lab = subprocess.Popen(['bash', str(ROOT / 'scripts' / 'netns.sh'), 'bash',
                            str(ROOT / 'scripts' / 'lab.sh'), '--duration', '3', '--methods',
                            'proposed', '--channel', group, '--bags-dir', str(bags)],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=env, start_new_session=True)
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(lab.stderr), daemon=True)
    reader.start()
    car = ear = None
    try:
        found: list = []
        while not found and lab.poll() is None:   # the launcher records the run first
            found = live_runs(runs)[0] if runs.exists() else []
            time.sleep(0.05)
        assert len(found) == 1, (found, ''.join(err[-30:]))
        run = found[0]
        assert run.backend == 'lab' and run.method == 'proposed', run
        ear = subprocess.Popen(['nsenter', f'--target={run.pid}', '--net', '--',
                                sys.executable, '-c', _TORQUE_EAR, group],
                               stdout=subprocess.PIPE, text=True)
        assert ear.stdout.readline().strip() == 'listening'
        assert ear.stdout.readline().strip() == 'torque', ''.join(err[-30:])
        car = dict(live_runs(runs)[0][0].processes)['fake_car']
        os.kill(car, signal.SIGSTOP)                  # the run is on, and stays on
        stop = subprocess.run([sys.executable, '-m', 'rgiwm_can_bridge.estop'],
                              capture_output=True, text=True, timeout=HANG_S,
                              env={**os.environ, 'RGIWM_RUN_DIR': str(runs)})
        os.kill(car, signal.SIGCONT)
        car = None
        assert stop.returncode == 0, stop
        lines = stop.stdout.strip().splitlines()
        assert len(lines) == 1, stop.stdout
        assert lines[0].startswith(f'estop: {run.name} (ROS domain {run.domain_id}, ') \
            and 'emergency stop sent (data=true)' in lines[0], lines
        lab.communicate(timeout=HANG_S)
    finally:
        if car is not None:
            os.kill(car, signal.SIGCONT)
        if ear is not None and ear.poll() is None:
            ear.kill()
            ear.communicate()
        if lab.poll() is None:
            os.killpg(lab.pid, signal.SIGINT)
            lab.communicate(timeout=120)
    reader.join(timeout=10)
    assert lab.returncode == 10, ''.join(err[-30:])
    report = next(bags.glob('*/report.txt')).read_text()
    first, second = report.splitlines()[:2]
    assert first.startswith('RUN FAILED (EMERGENCY STOP'), report[:2000]
    m = re.match(r'  - proposed: EMERGENCY STOP engaged 1 time: at '
                 r'(\d+\.\d{3}) s, held to the end of the run; zero torque on every wheel for '
                 r'(\d+\.\d{3}) s of the (3\.\d{3}) s run', second)
    assert m, report[:2000]
    at_s, held_s, span_s = (float(x) for x in m.groups())
    # after the 250 samples with torque the listener saw; held from there to the end
    assert at_s >= 0.249 and held_s == pytest.approx(span_s - at_s, abs=0.002), first
    assert 'verdict: FAILED: the EMERGENCY STOP was engaged (1 time)' in report
    # torque before the stop (mid-run): at least the listener's
    frames = [int(x) for x in re.findall(r'(\d+) torque frames', report)]
    assert len(frames) == 2 and sum(frames) >= 500, frames
    assert live_runs(runs) == ([], 0)             # the record went with the run

"""Faults end to end through the lab path: fake car + CAN bridge + controller as processes over
udp_multicast (fault_scenarios.py does the work; scripts/bench_faults.py runs the same
scenarios for the figures). One test per fault: the time from the fault to zero torque on the
bus is measured on the bus's own timestamps and printed (informative); asserted are the order
of events (fault before detection before the fault ends; only zero torque after the
detection; the torque back only after the fault ended, after a fresh stream) and the bridge's
counters (the reason of each fault), never a wall-clock bound.

Also: the emergency stop lands in a bag (the recorder records /emergency_stop, std_msgs/Bool),
and it outlives the bridge: a bridge started while a stop is persisted, or restarted after one
engaged, sends no Enable = 1 frame until the reset.
"""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fault_scenarios as fs   # a helper next to this file, not a package

from rgiwm_can_bridge.estopstate import StopStateFile, state_file

only_loopback = [name for _, name in socket.if_nameindex()] == ['lo']
pytestmark = [
    pytest.mark.skipif(not only_loopback,
                       reason='needs a private network namespace with only loopback '
                              '(run through scripts/test.sh)'),
    pytest.mark.skipif(os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST',
                       reason='needs the project environment (source scripts/env.sh)'),
]


@pytest.mark.parametrize('fault', fs.FAULTS)
def test_fault_ends_in_zero_torque_on_the_bus(tmp_path, fault):
    result = fs.SCENARIOS[fault](tmp_path)
    print(f'{fault}: fault -> zero torque on the bus (ms, informative): '
          f'{ {w: round(r.delay_ms, 1) for w, r in result.wheels.items()} }; enabled frames '
          f'between fault and detection: '
          f'{ {w: r.enabled_after_onset_n for w, r in result.wheels.items()} }; own trip '
          f'(not a transient before): { {w: r.own_trip for w, r in result.wheels.items()} } '
          f'{result.notes}')
    assert set(result.wheels) == set(fs.WHEELS)
    for r in result.wheels.values():
        assert r.zero_s > r.onset_s


def test_emergency_stop_is_recorded_in_the_bag(tmp_path):
    """The recorder records /emergency_stop (std_msgs/Bool, latched) next to the bridge's
    diagnostics: the bag holds data=true, and a diagnostics report with the stop engaged."""
    from rosbags.highlevel import AnyReader

    bag = tmp_path / 'bag'
    with fs.Lab(tmp_path / 'lab') as lab:
        rec = lab.start('recorder', ['-m', 'rgiwm_bags.recorder', '--output', str(bag),
                                     '--topics', '/emergency_stop=std_msgs/msg/Bool',
                                     '/can_bridge/diagnostics=diagnostic_msgs/msg/DiagnosticArray',
                                     '--latched', '/emergency_stop'])
        rec_out = fs.Lines(rec.stdout)
        rec_out.wait(lambda e: 'recorder: ready' in e.get('raw', ''), 60, 'recorder ready')
        lab.healthy_stream()
        sent = lab.estop('--subscribers', '2')          # the bridge and the recorder
        assert sent['subscribers'] == 2, sent
        lab.diagnostics(lambda e: fs.counter(e, 'emergency_stop', 'engaged_now') == 1,
                        what='the stop in the diagnostics')
        lab.diagnostics(lambda e: True, what='one more report')
        time.sleep(0.5)
        code, _ = lab.stop(rec, timeout_s=30)
        assert code == 0, lab.stderr_of(rec)
    with AnyReader([bag]) as reader:
        stops, engaged = [], []
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == '/emergency_stop':
                assert conn.msgtype == 'std_msgs/msg/Bool'
                stops.append(msg.data)
            else:
                engaged += [s for s in msg.status if s.name == 'can_bridge: emergency_stop'
                            and any(kv.key == 'engaged_now' and kv.value == '1'
                                    for kv in s.values)]
    # the stand-in controller's latched "no stop pending" at start, then the stop
    assert stops == [False, True]
    assert engaged


def test_estop_without_a_bridge_says_so_and_exits_1():
    proc = subprocess.run([sys.executable, '-m', 'rgiwm_can_bridge.estop', '--here',
                           '--wait-s', '1'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc
    assert 'no CAN bridge subscribes' in proc.stderr and 'Traceback' not in proc.stderr


def test_estop_without_a_running_run_says_so_and_exits_1(tmp_path):
    """No record (and a stale one: a PID that is not the recorded process) in the run
    directory: nothing to stop, one line, exit 1."""
    runs = tmp_path / 'runs'
    runs.mkdir(mode=0o700)
    (runs / 'run-1.json').write_text(json.dumps({
        'format': 'rgiwm-run 1', 'name': 'gone', 'domain_id': 77, 'pid': 1,
        'pid_start': 'not-a-start-time', 'netns': 'net:[1]', 'userns': 'user:[1]'}))
    proc = subprocess.run([sys.executable, '-m', 'rgiwm_can_bridge.estop', '--wait-s', '1'],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, 'RGIWM_RUN_DIR': str(runs)})
    assert proc.returncode == 1, proc
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'no running rgiwm run found' in lines[0], proc.stderr
    assert '1 stale records ignored' in lines[0]


def test_estop_bad_argument_is_one_line_and_exit_2():
    proc = subprocess.run([sys.executable, '-m', 'rgiwm_can_bridge.estop', '--wait-s', 'nan'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        'estop: error: argument --wait-s: must be in 0.1..600 s, got nan']


def _commands_seen(n):
    """A diagnostics predicate: the bridge checked at least ``n`` commands of every wheel (the
    stand-in controller answers every sample: valid answers, enough to have passed torque many
    times over without the stop)."""
    return lambda e: all(fs.counter(e, w, 'command_commands') >= n for w in fs.WHEELS)


def _enabled_after(frames, since_s):
    return {w: sum(1 for ts, f in frames.torque[w] if ts > since_s and f.enable)
            for w in fs.WHEELS}


def test_a_bridge_started_while_a_stop_is_persisted_passes_no_torque_until_the_reset(tmp_path):
    state = StopStateFile(state_file(tmp_path / 'lab' / 'state'))
    assert state.engage(time.time_ns(), 'test') == ''
    with fs.Lab(tmp_path / 'lab') as lab:
        n = 5 * lab.p.recovery_n
        diag = lab.diagnostics(_commands_seen(n), what=f'{n} commands per wheel')
        time.sleep(0.3)                                  # the ear reads what is in flight
        assert _enabled_after(lab.frames(), 0.0) == {w: 0 for w in fs.WHEELS}
        assert fs.counter(diag, 'emergency_stop', 'engaged_now') == 1, fs.statuses(diag)
        assert fs.counter(diag, 'emergency_stop', 'engaged_at_start') == 1
        reset = lab.estop('--reset')
        assert reset['ok'] and 'reset after' in reset['message'], reset
        t_reset = reset['t_ns'] / 1e9
        lab.wait_torque(since_s=t_reset, what='after the reset')
        frames = lab.frames()
    assert all(frames.torque[w] for w in fs.WHEELS)
    # zero torque only, from the first frame until the reset; the torque only after it
    assert _enabled_after(frames, 0.0) == _enabled_after(frames, t_reset)
    assert all(n >= 1 for n in _enabled_after(frames, t_reset).values())
    assert not state.path.exists()                       # the reset cleared it


def test_a_held_stop_holds_a_restarted_bridge_from_its_first_frame(tmp_path):
    """``estop --hold`` running, the bridge killed (SIGKILL) and started again: the new bridge
    sends no Enable = 1 frame (the stop persisted; the held latched message comes later)."""
    with fs.Lab(tmp_path / 'lab') as lab:
        lab.healthy_stream()
        hold = lab.start('estop', ['-m', 'rgiwm_can_bridge.estop', '--here', '--json',
                                   '--wait-s', '30', '--hold'])
        sent = fs.Lines(hold.stdout).wait(lambda e: 'ok' in e, 60, 'the held stop sent')
        assert sent['ok'], sent
        old = lab.diagnostics(lambda e: fs.counter(e, 'emergency_stop', 'engaged_now') == 1,
                              what='the stop engaged')
        old_n = min(fs.counter(old, w, 'command_commands') for w in fs.WHEELS)
        lab.bridge.kill()
        lab.bridge.communicate(timeout=10)
        t_kill = time.time()
        bridge_yaml = lab.dir / 'can_bridge.yaml'
        lab.bridge = lab.start('bridge', ['-m', 'rgiwm_can_bridge.node', '--ros-args',
                                          '-p', f'params_file:={bridge_yaml}'])
        # the new bridge's first report (its counters start again), then n commands later
        lab.diagnostics(lambda e: any(fs.counter(e, w, 'command_commands') < old_n
                                      for w in fs.WHEELS), timeout_s=60,
                        what='a report of the new bridge')
        n = 5 * lab.p.recovery_n
        diag = lab.diag.wait(lambda e: e.get('event') == 'diagnostics' and _commands_seen(n)(e),
                             60, f'the new bridge: {n} commands per wheel')
        assert fs.counter(diag, 'emergency_stop', 'engaged_now') == 1
        time.sleep(0.3)                                  # the ear reads what is in flight
        frames = lab.frames()
    new = {w: [f for ts, f in frames.torque[w] if ts > t_kill] for w in fs.WHEELS}
    assert all(new.values()), 'no frame of the new bridge'
    assert _enabled_after(frames, t_kill) == {w: 0 for w in fs.WHEELS}

"""Faults end to end through the lab path: fake car + CAN bridge + controller as processes over
udp_multicast (fault_scenarios.py does the work; scripts/bench_faults.py runs the same
scenarios for the figures). One test per fault: the time from the fault to zero torque on the
bus is measured on the bus's own timestamps and printed (informative); asserted are the order
of events (fault before detection before the fault ends; only zero torque after the
detection; the torque back only after the fault ended, after a fresh stream) and the bridge's
counters (the reason of each fault), never a wall-clock bound.

Also: the emergency stop lands in a bag (the recorder records /emergency_stop, std_msgs/Bool).
"""

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fault_scenarios as fs   # a helper next to this file, not a package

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
    assert stops == [True]
    assert engaged


def test_estop_without_a_bridge_says_so_and_exits_1():
    proc = subprocess.run([sys.executable, '-m', 'rgiwm_can_bridge.estop', '--wait-s', '1'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc
    assert 'no CAN bridge subscribes' in proc.stderr and 'Traceback' not in proc.stderr


def test_estop_bad_argument_is_one_line_and_exit_2():
    proc = subprocess.run([sys.executable, '-m', 'rgiwm_can_bridge.estop', '--wait-s', 'nan'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        'estop: error: argument --wait-s: must be in 0.1..600 s, got nan']

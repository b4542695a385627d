"""One owner per wheel (docs/can.md, "Rules in force"): the bridge takes each wheel's torque
commands only from the publisher it armed with.

As processes over udp_multicast (fault_scenarios.Lab: fake car, bridge, the controller stand-in
``can_command_publisher``): a rogue (rogue_publisher.py) subscribes to rear_left's encoder
samples and answers every 20th sample with 50 N m, stamped with the sample's own stamp, faster
than the controller (no executor on its path). Before the rule such a rogue put frames with
Enable = 1 and its torque on the bus whenever it answered first (10 in 6 s at 1 kHz), the
bridge latching DUPLICATE only afterwards. Checked on the bus (the test's own listener): not one
frame with the rogue's torque, for a rogue with a name of its own and for one started under the
controller's node name (``-r __node:=``); the bridge names it (node and GID) in its diagnostics
and its log, holds rear_left at zero torque while it is there, gives the torque back through
the normal recovery once it is gone, never touches rear_right, and exits 5 (a foreign
publisher was seen). And a controller restart: the new publisher (same node name) re-arms,
counted, the torque back only after a fresh stream.
"""

import os
import re
import socket
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import fault_scenarios as fs   # noqa: E402 - a helper next to this file, not a package

only_loopback = [name for _, name in socket.if_nameindex()] == ['lo']
pytestmark = [
    pytest.mark.skipif(not only_loopback,
                       reason='needs a private network namespace with only loopback '
                              '(run through scripts/test.sh)'),
    pytest.mark.skipif(os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST',
                       reason='needs the project environment (source scripts/env.sh)'),
]

ROGUE_NM = 50.0
EVERY_N = 20
#: rogue answers per rogue: enough races (before the rule, ~1 in 15 of them won at 1 kHz)
ANSWERS_N = 150
CONTROLLER_NODE = 'can_command_publisher'      # the stand-in's node name


def _rogue_frames(frames: fs.Frames) -> list:
    return [(ts, f) for ts, f in frames.torque['rear_left']
            if f.enable or abs(f.torque_nm - ROGUE_NM) < 0.006]


def _values(diag, wheel):
    return fs.statuses(diag)[wheel]['values']


def test_a_rogue_answering_first_never_gets_a_frame_on_the_bus(tmp_path):
    with fs.Lab(tmp_path) as lab:
        lab.healthy_stream()
        armed = lab.diagnostics(lambda e: _values(e, 'rear_left')['armed_publisher']
                                .startswith('/'), what='the armed publisher, named')
        armed_pub = _values(armed, 'rear_left')['armed_publisher']
        assert armed_pub.startswith(f'/{CONTROLLER_NODE} (gid '), armed_pub
        for label, extra in (('own name', []),
                             ('the controller\'s name',
                              ['--ros-args', '-r', f'__node:={CONTROLLER_NODE}'])):
            rogue = lab.start('rogue', [str(HERE / 'rogue_publisher.py'), '--wheel', 'rear_left',
                                        '--every', str(EVERY_N), '--torque-nm', str(ROGUE_NM),
                                        *extra])
            out = fs.Lines(rogue.stdout)
            ready = out.wait(lambda e: e.get('event') == 'ready', 60, f'rogue ({label}) ready')
            out.wait(lambda e: e.get('event') == 'counts' and e['answered'] >= ANSWERS_N, 120,
                     f'{ANSWERS_N} answers of the rogue ({label})')
            diag = lab.diagnostics(lambda e: _values(e, 'rear_left')['fault'] ==
                                   'FOREIGN_PUBLISHER' and 'gid' in
                                   _values(e, 'rear_left').get('foreign_publishers', ''),
                                   what=f'FOREIGN_PUBLISHER named ({label})')
            v = _values(diag, 'rear_left')
            assert v['foreign_publishers'].startswith(ready['node'] + ' (gid '), v
            assert v['armed_publisher'] == armed_pub            # the armed one stays armed
            assert fs.statuses(diag)['rear_left']['message'].startswith('zero torque'), diag
            # rear_right untouched by the rule (a LATE there is the loaded machine's timing)
            right = _values(diag, 'rear_right')
            assert right['fault'] != 'FOREIGN_PUBLISHER', right
            assert int(right['publisher_foreign_seen']) == 0, right
            code, _ = lab.stop(rogue)
            assert code in (0, -2), lab.stderr_of(rogue)
            t_gone = time.time()
            # the rogue gone, the armed controller's torque comes back (normal recovery)
            lab.wait_torque(since_s=t_gone, what=f'after the rogue ({label}) left')
        diag = lab.diagnostics(lambda e: _values(e, 'rear_left')['fault'] == 'NONE',
                               what='rear_left healthy again')
        v = _values(diag, 'rear_left')
        assert int(v['publisher_foreign_seen']) == 2, v
        assert int(v['publisher_armings']) == 1 and int(v['publisher_rearmings']) == 0, v
        code, _ = lab.stop(lab.bridge)
        log = lab.stderr_of(lab.bridge)
        frames = lab.frames()
    assert code == 5, log                     # a foreign publisher was seen: exit 5
    assert re.search(r'rear_left: FOREIGN PUBLISHER on /rear_left/motor_torque_command: '
                     r'/rogue_publisher \(gid [0-9a-f.]+\)', log), log
    assert re.search(rf'rear_left: FOREIGN PUBLISHER on /rear_left/motor_torque_command: '
                     rf'/{CONTROLLER_NODE} \(gid [0-9a-f.]+\)', log), log
    rogue = [(ts, f) for ts, f in frames.torque['rear_left'] if abs(f.torque_nm - ROGUE_NM) < 0.006]
    assert rogue == [], rogue[:5]
    assert all(abs(f.torque_nm - fs.TORQUE_NM) < 0.006 for _, f in frames.torque['rear_left']
               if f.enable)
    assert not [f for _, f in frames.torque['rear_right'] if abs(f.torque_nm - ROGUE_NM) < 0.01]
    assert frames.undecodable == 0


def test_a_controller_restart_re_arms_through_the_recovery(tmp_path):
    with fs.Lab(tmp_path) as lab:
        lab.healthy_stream()
        first = lab.diagnostics(lambda e: all(_values(e, w)['armed_publisher'].startswith('/')
                                              for w in fs.WHEELS), what='armed, named')
        code, _ = lab.stop(lab.ctl)
        t_stop = time.time()
        lab.wait_zero(t_stop)
        lab.diagnostics(lambda e: all(_values(e, w)['fault'] == 'PUBLISHER_GONE'
                                      for w in fs.WHEELS), what='PUBLISHER_GONE')
        lab.ctl, lab.ctl_out = lab.start_controller()
        t_new = time.time()
        lab.wait_torque(since_s=t_new, what='from the restarted controller')
        diag = lab.diagnostics(lambda e: all(_values(e, w)['fault'] == 'NONE'
                                             for w in fs.WHEELS), what='healthy again')
        code, _ = lab.stop(lab.bridge)
        log = lab.stderr_of(lab.bridge)
        frames = lab.frames()
    assert code == 0, log                     # a restart is no foreign publisher
    for w in fs.WHEELS:
        v, v0 = _values(diag, w), _values(first, w)
        assert int(v['publisher_rearmings']) == 1 and int(v['publisher_foreign_seen']) == 0, v
        assert v['armed_publisher'] != v0['armed_publisher']          # a new GID
        assert v['armed_publisher'].split(' (gid ')[0] == f'/{CONTROLLER_NODE}'
        assert f'{w}: re-armed with /{CONTROLLER_NODE} (gid ' in log, log
        # the torque came back only after a fresh stream: the recovery's zero answers first
        back = next(ts for ts, f in frames.torque[w] if ts > t_new and f.enable)
        zeros = [ts for ts, f in frames.torque[w] if t_new <= ts < back and fs.is_zero(f)]
        assert len(zeros) >= fs.LabParams().recovery_n - 1, (w, len(zeros))

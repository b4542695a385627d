"""The private network is checked, not trusted: with an interface besides lo, nothing of rgiwm
opens a udp_multicast CAN bus, whatever RGIWM_IN_NETNS says.

Each case runs tests/helpers/veth_probe.py in a nested network namespace of its own
(``unshare -n``) that holds, next to lo, a veth d0 with an address and the default route, as a
lab machine would, and no route of multicast to lo. The command runs with this test's
environment, RGIWM_IN_NETNS=1 included (scripts/test.sh exports it): every entry point must
refuse with one line and exit code 2, and not a single packet may leave through d0. The first
case sends multicast datagrams by hand and shows that the counters do see them. The nested
namespace has no route to anything outside it, so nothing reaches a real network.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from rgiwm_nodetest import require_confined
from rgiwm_testproc import HELPERS, ROOT, last_json_line

GROUP = '239.74.163.2'   # the lab's default group, as in the run that sent 16,832 datagrams
HANG_S = 900.0

#: a raw multicast sender: what python-can's udp_multicast does with every frame
SEND_BY_HAND = ('import socket\n'
                's = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n'
                'for _ in range(5):\n'
                f'    s.sendto(b"frame", ("{GROUP}", 43113))\n')


def probe(*argv: str) -> dict:
    require_confined()
    done = subprocess.run(['unshare', '--net', sys.executable, str(HELPERS / 'veth_probe.py'),
                           '--', *argv], capture_output=True, text=True, timeout=HANG_S)
    assert done.returncode == 0, f'veth_probe failed:\n{done.stdout}\n{done.stderr}'
    result = last_json_line(done.stdout)
    print(json.dumps(result))  # shown by pytest -s / on failure: the measured packets
    return result


def env_sourced(*argv: str) -> tuple[str, ...]:
    """``argv`` after scripts/env.sh (the installed entry points on PATH)."""
    return ('bash', '-c', 'source "$0/scripts/env.sh" && exec "$@"', str(ROOT), *argv)


def refusal_line(result: dict) -> str:
    lines = [ln for ln in result['stderr'].splitlines() if ln.strip()]
    assert len(lines) == 1, result
    return lines[0]


def test_the_counters_see_multicast_sent_out_of_the_veth():
    """Proof that the cases below can fail: a datagram to the group leaves through d0."""
    result = probe(sys.executable, '-c', SEND_BY_HAND)
    assert result['returncode'] == 0, result
    assert result['tx_packets'] >= 5 and result['rx_packets'] >= 5, result


@pytest.mark.parametrize('name, argv, prog', [
    ('lab.sh', ('bash', 'scripts/lab.sh', '--duration', '2', '--methods', 'proposed',
                '--bags-dir', '{tmp}/bags'), 'lab.sh'),
    ('sim.sh', ('bash', 'scripts/sim.sh', '--duration', '2', '--methods', 'proposed',
                '--bags-dir', '{tmp}/bags'), 'sim.sh'),
    ('car.sh', ('bash', 'scripts/car.sh', '--interface', 'udp_multicast', '--channel', GROUP,
                '--duration', '2', '--bags-dir', '{tmp}/bags'), 'car.sh'),
    ('netns.sh', ('bash', 'scripts/netns.sh', sys.executable, '-c', SEND_BY_HAND), 'netns.sh'),
    ('fake_car', env_sourced('fake_car', '--duration-s', '2'), 'bus.interface udp_multicast'),
    ('rgiwm_launch lab', env_sourced('rgiwm_launch', 'lab', '--method', 'proposed', '--duration',
                                     '2', '--bag', '{tmp}/bag', '--log-dir', '{tmp}/logs'),
     '--interface udp_multicast'),
])
def test_refused_with_an_interface_besides_lo(name, argv, prog, tmp_path):
    result = probe(*(a.replace('{tmp}', str(tmp_path)) for a in argv))
    assert result['returncode'] == 2, result
    line = refusal_line(result)
    assert prog in line and 'd0' in line and 'besides lo' in line, result
    assert result['tx_packets'] == 0 and result['rx_packets'] == 0, result
    assert not any(tmp_path.iterdir()), 'refused, yet it made bags or logs'


def test_the_check_itself_reads_the_kernel_not_the_environment():
    """rgiwm_common.loopback run by path with the system's python3, as the scripts do."""
    script = ROOT / 'ros_ws/src/rgiwm_common/rgiwm_common/loopback.py'
    result = probe('python3', '-I', str(script), '--prog', 'x.sh')
    assert result['returncode'] == 2, result
    assert refusal_line(result).startswith('x.sh: refused: this network namespace has d0, d1'), \
        result
    here = subprocess.run(['python3', '-I', str(script)], capture_output=True, text=True,
                          timeout=60)
    assert (here.returncode, here.stderr) == (0, ''), here   # the test's own namespace: lo only

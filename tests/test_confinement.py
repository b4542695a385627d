"""DDS of two nodes started through scripts/env.sh stays on loopback.

Each case runs tests/helpers/confinement_probe.py in a nested network namespace of its own
(``unshare -n``) that holds, next to lo, a veth interface with a test address and the default
route, as a real machine would. With the project's environment not a single packet may leave
through it; with ROS_AUTOMATIC_DISCOVERY_RANGE unset (Fast DDS defaults) packets do leave,
which shows that the first case really checks something. The nested namespace has no route to
anything outside it, so the second case cannot reach a real network either.
"""

from __future__ import annotations

import subprocess
import sys

from rgiwm_testproc import HELPERS, last_json_line

DURATION_S = 3.0
MIN_ECHOES = 50  # at 100 Hz for 3 s, after discovery: normally about 250


def probe(*args: str) -> dict:
    done = subprocess.run(
        ['unshare', '--net', sys.executable, str(HELPERS / 'confinement_probe.py'),
         '--duration-s', str(DURATION_S), *args],
        capture_output=True, text=True, timeout=90)
    assert done.returncode == 0, f'confinement_probe failed:\n{done.stdout}\n{done.stderr}'
    result = last_json_line(done.stdout)
    print(result)  # shown by pytest -s / on failure: the measured packets
    return result


def test_no_packet_leaves_loopback_with_the_project_environment():
    result = probe()
    ping, pong = result['ping'], result['pong']
    for node in (ping, pong):
        assert node['returncode'] == 0 and not node['killed'], node['stderr_tail']
    # the exchange happened ...
    assert ping['sent'] > 0 and pong['received'] > 0
    assert ping['received'] >= MIN_ECHOES, result
    # ... and nothing went out through the non-loopback interface
    assert result['tx_packets_after'] - result['tx_packets_before'] == 0, result
    assert result['rx_packets_after'] - result['rx_packets_before'] == 0, result


def test_default_fast_dds_settings_do_send_out_the_veth():
    """Proof that the check above can fail: without the setting, packets leave through d0."""
    result = probe('--without-localhost')
    sent = result['tx_packets_after'] - result['tx_packets_before']
    assert sent > 0, result
    # the other end of the veth saw them
    assert result['rx_packets_after'] - result['rx_packets_before'] > 0, result

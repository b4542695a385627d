"""Count the packets two ROS 2 nodes send through a non-loopback interface.

Run it ONLY as ``unshare -n python confinement_probe.py ...`` (tests/test_confinement.py does):
it refuses to run in a network namespace that has any interface besides lo. In its fresh
namespace it builds what a real machine has, a second interface with an address and the
default route (a veth pair d0/d1, 198.51.100.1/24 on d0, TEST-NET-2, IPv6 off so that the
kernel's own neighbour discovery does not count), then starts the ping and pong nodes through
scripts/env.sh, lets them exchange messages for --duration-s, ends them with SIGINT and reads
the counters of d0 again (shutdown announcements included). Nothing leaves the machine: d1,
the other end, is in the same namespace.

Usage: unshare -n python confinement_probe.py [--without-localhost] [--duration-s 3]
  --without-localhost  unset ROS_AUTOMATIC_DISCOVERY_RANGE after env.sh (Fast DDS defaults)
Prints one JSON line: tx_packets_before/after (d0), rx_packets_before/after (d1), ping, pong.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from rgiwm_testproc import HELPERS, interface_names, last_json_line, start, stop


def ip(*args: str) -> str:
    """Run ``ip args``; raise with its stderr if it fails."""
    done = subprocess.run(['ip', *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f'ip {" ".join(args)}: {done.stderr.strip()}')
    return done.stdout


def link_stats(name: str) -> dict:
    """Counters of interface ``name`` (``ip -s -j link show``: stats64 when present)."""
    (link,) = json.loads(ip('-s', '-j', 'link', 'show', 'dev', name))
    return link.get('stats64', link.get('stats'))


def disable_ipv6(name: str) -> None:
    path = Path('/proc/sys/net/ipv6/conf') / name / 'disable_ipv6'
    if path.exists():
        path.write_text('1\n')


def add_veth(prog: str) -> bool:
    """In a fresh network namespace (only lo, else one line and False): lo up and a veth pair
    d0/d1 with a default route through d0, so that any packet leaving loopback is counted."""
    names = interface_names()
    if names != ['lo']:
        print(f'{prog}: expected a fresh network namespace (only lo), found {names}',
              file=sys.stderr)
        return False
    ip('link', 'set', 'lo', 'up')
    ip('link', 'add', 'd0', 'type', 'veth', 'peer', 'name', 'd1')
    disable_ipv6('d0')
    disable_ipv6('d1')
    ip('addr', 'add', '198.51.100.1/24', 'dev', 'd0')
    ip('link', 'set', 'd0', 'up')
    ip('link', 'set', 'd1', 'up')
    ip('route', 'add', 'default', 'dev', 'd0')
    time.sleep(0.5)  # let the links settle before the first reading
    return True


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--without-localhost', action='store_true')
    parser.add_argument('--duration-s', type=float, default=3.0, help='ping-pong time [s]')
    args = parser.parse_args()

    if not add_veth('confinement_probe'):
        return 2

    unset = ['ROS_AUTOMATIC_DISCOVERY_RANGE'] if args.without_localhost else []
    tx_before = link_stats('d0')['tx']['packets']
    rx_before = link_stats('d1')['rx']['packets']
    pong = start(['python', str(HELPERS / 'pingpong_node.py'), 'pong'], unset)
    ping = start(['python', str(HELPERS / 'pingpong_node.py'), 'ping'], unset)
    try:
        time.sleep(args.duration_s)
    finally:
        ping_end = stop(ping)
        pong_end = stop(pong)
    tx_after = link_stats('d0')['tx']['packets']
    rx_after = link_stats('d1')['rx']['packets']

    def report(end) -> dict:
        try:
            counts = last_json_line(end.stdout)
        except ValueError:
            counts = {}
        return {**counts, 'returncode': end.returncode, 'killed': end.killed,
                'stderr_tail': end.stderr[-2000:]}

    print(json.dumps({
        'without_localhost': args.without_localhost,
        'duration_s': args.duration_s,
        'tx_packets_before': tx_before, 'tx_packets_after': tx_after,
        'rx_packets_before': rx_before, 'rx_packets_after': rx_after,
        'ping': report(ping_end), 'pong': report(pong_end),
    }), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

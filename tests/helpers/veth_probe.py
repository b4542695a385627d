"""Run one command in a namespace that has a real-looking interface; count what leaves through it.

Run it ONLY as ``unshare -n python veth_probe.py -- COMMAND...`` (tests/test_loopback_only.py
does): it refuses to run in a network namespace that has any interface besides lo. In its fresh
namespace it builds what a lab machine has, a veth pair d0/d1 with 198.51.100.1/24 on d0 and the
default route through d0 (as tests/helpers/confinement_probe.py), but no route of 224.0.0.0/4
to lo, so a multicast datagram goes out of d0. Then it runs COMMAND with the caller's
environment (RGIWM_IN_NETNS=1 inherited from scripts/test.sh: the variable says "inside", the
kernel says otherwise) and reads d0's counters again. Nothing leaves the machine: d1, the other
end, is in the same namespace.

Prints one JSON line: returncode, stdout/stderr (tails), tx_packets (d0) and rx_packets (d1)
during COMMAND.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

from confinement_probe import add_veth, link_stats
from rgiwm_testproc import ROOT

TIMEOUT_S = 600.0   # only against a hang: a refusal takes a second or two


def main() -> int:
    argv = sys.argv[1:]
    if argv[:1] == ['--']:
        argv = argv[1:]
    if not argv:
        print('veth_probe: usage: unshare -n python veth_probe.py -- COMMAND...', file=sys.stderr)
        return 2
    if not add_veth('veth_probe'):
        return 2
    tx_before = link_stats('d0')['tx']['packets']
    rx_before = link_stats('d1')['rx']['packets']
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=TIMEOUT_S)
        code: int | str = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)   # its own session: everything it started
        out, err = proc.communicate()
        code = 'timeout'
    tx_after = link_stats('d0')['tx']['packets']
    rx_after = link_stats('d1')['rx']['packets']
    print(json.dumps({'returncode': code, 'stdout': out[-3000:], 'stderr': err[-3000:],
                      'tx_packets': tx_after - tx_before,
                      'rx_packets': rx_after - rx_before}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

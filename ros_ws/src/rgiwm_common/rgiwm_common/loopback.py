"""Is this network namespace loopback only? The one check, asked of the kernel. Stdlib only.

python-can's ``udp_multicast`` bus sends every CAN frame as a UDP datagram to a multicast group
(239.74.163.2 by default); with any interface besides lo in the namespace, those datagrams go
out of it (16,832 in a 2 s lab run). DDS is kept on loopback by scripts/env.sh, but the CAN bus
is not. So nothing that opens a udp_multicast bus trusts the environment (``RGIWM_IN_NETNS``
says only that a script *meant* to be inside a private namespace): it asks the kernel which
interfaces this process's network namespace holds, and refuses unless the answer is ``lo``
alone.

The interfaces come from ``socket.if_nameindex()`` (netlink/ioctl on the calling process's own
namespace; /sys/class/net is not remounted by ``unshare -n`` and would show the host's), and,
should that fail, from ``/proc/self/net/dev`` (also per namespace). An interface that is down
counts too: it can be brought up.

Used by ``rgiwm_can_bridge.params.bus_kwargs`` (every udp_multicast bus of rgiwm is opened
with its keywords, so the check runs before the socket exists), the launcher's bus check, the
tests' session fixtures, and the scripts, which run this file with the system's python3 before
anything else (no venv, no build)::

    python3 -I loopback.py --prog lab.sh     # nothing printed, exit 0: only lo here
                                            # one line on stderr, exit 2: anything else
"""

from __future__ import annotations

import socket
import sys
from collections.abc import Sequence

__all__ = ['NotLoopbackOnlyError', 'interface_names', 'require_loopback_only', 'EXIT_NOT_LOOPBACK']

#: The project's exit code of bad input (rgiwm_launch.policy.EXIT_BAD_INPUT).
EXIT_NOT_LOOPBACK = 2


class NotLoopbackOnlyError(RuntimeError):
    """This network namespace has an interface besides lo; the message is the one line."""


def _proc_net_dev(path: str = '/proc/self/net/dev') -> list[str]:
    """Interface names of ``path`` (two header lines, then ``name: counters`` per line)."""
    with open(path, encoding='ascii') as f:
        lines = f.read().splitlines()[2:]
    return [line.partition(':')[0].strip() for line in lines if ':' in line]


def interface_names() -> list[str]:
    """The network interfaces of this process's network namespace, from the kernel."""
    try:
        return sorted(name for _, name in socket.if_nameindex())
    except OSError:
        return sorted(_proc_net_dev())


def require_loopback_only(what: str = 'udp_multicast') -> None:
    """Raise :class:`NotLoopbackOnlyError` unless this namespace holds nothing but ``lo``.

    ``what`` names the thing refused (it starts the message).
    """
    names = interface_names()
    others = [n for n in names if n != 'lo']
    if others or not names:
        raise NotLoopbackOnlyError(
            f'{what}: refused: this network namespace has {", ".join(others) or "no lo"} '
            f'besides lo, and its datagrams would leave through them; run inside a private '
            f'namespace with only loopback (scripts/netns.sh; RGIWM_IN_NETNS does not count)')


def main(argv: Sequence[str] | None = None) -> int:
    """``[--prog NAME]``: exit 0 in a loopback-only namespace, else one line and exit 2."""
    args = list(sys.argv[1:] if argv is None else argv)
    prog = 'loopback'
    if len(args) == 2 and args[0] == '--prog':
        prog = args[1]
    elif args:
        print(f'loopback.py: usage: loopback.py [--prog NAME], got {args}', file=sys.stderr)
        return EXIT_NOT_LOOPBACK
    try:
        require_loopback_only(prog)
    except NotLoopbackOnlyError as err:
        print(err, file=sys.stderr)
        return EXIT_NOT_LOOPBACK
    return 0


if __name__ == '__main__':
    sys.exit(main())

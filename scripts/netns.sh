#!/usr/bin/env bash
# Run a command inside a private network namespace that has nothing but loopback: the one place
# where rgiwm enters it (scripts/test.sh, sim.sh, lab.sh, bench.sh and the bench_*.py scripts
# all come through here). Inside: lo up, multicast on, 224.0.0.0/4 routed to lo (python-can's
# udp_multicast, docs/can.md), a refusal if any other interface is there, scripts/env.sh sourced
# (DDS on loopback: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and RGIWM_IN_NETNS=1 exported.
#
#   scripts/netns.sh [--or-here] [--] COMMAND [ARG...]
#
# Root makes the namespace with `unshare --net`, anybody else with an unprivileged user
# namespace (`unshare --user --map-root-user --net`). When neither is possible: exit 2 with one
# line, or with --or-here, a warning and COMMAND here (DDS still stays on loopback through
# scripts/env.sh; nothing that uses udp_multicast may take this way), with RGIWM_NETNS_HERE=1
# exported so that a script re-running itself through here does not come back.
# Already inside (RGIWM_IN_NETNS=1): checked (ros_ws/src/rgiwm_common/rgiwm_common/loopback.py:
# the kernel's list of this namespace's interfaces must be lo alone, whatever the variable
# says), the environment sourced and COMMAND run at once.
# Exit status: COMMAND's; 2 no namespace possible or a non-loopback interface inside.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
or_here=
while [ $# -gt 0 ]; do
    case $1 in
        --or-here) or_here=1; shift ;;
        --) shift; break ;;
        *) break ;;
    esac
done
[ $# -gt 0 ] || { echo "netns.sh: usage: scripts/netns.sh [--or-here] [--] COMMAND [ARG...]" >&2; exit 2; }

# The kernel, not the environment, says whether this namespace is loopback only.
loopback_only() { python3 -I "$1/ros_ws/src/rgiwm_common/rgiwm_common/loopback.py" --prog netns.sh; }

if [ -n "${RGIWM_IN_NETNS:-}" ]; then
    loopback_only "$root" || exit 2
    # shellcheck source=scripts/env.sh
    source "$root/scripts/env.sh"
    exec "$@"
fi

if [ "$(id -u)" = 0 ]; then
    netns=(unshare --net)
else
    netns=(unshare --user --map-root-user --net)
fi
if ! "${netns[@]}" true 2>/dev/null; then
    if [ -n "$or_here" ]; then
        echo "netns.sh: no private network namespace here (root or unprivileged user namespaces" \
             "needed); running here, DDS on loopback through ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" >&2
        export RGIWM_NETNS_HERE=1      # tried: the caller must not come back here
        # shellcheck source=scripts/env.sh
        source "$root/scripts/env.sh"
        exec "$@"
    fi
    echo "netns.sh: cannot create a private network namespace (root, or unprivileged user" \
         "namespaces: \`unshare -rn true\` must work; util-linux unshare and iproute2 ip on PATH)" >&2
    exit 2
fi
command -v ip >/dev/null 2>&1 || { echo "netns.sh: 'ip' (iproute2) is missing" >&2; exit 2; }

exec "${netns[@]}" bash -c '
    set -euo pipefail
    ip link set lo up
    ip link set lo multicast on
    ip route add 224.0.0.0/4 dev lo 2>/dev/null || true
    python3 -I "$0/ros_ws/src/rgiwm_common/rgiwm_common/loopback.py" --prog netns.sh || exit 2
    export RGIWM_IN_NETNS=1
    source "$0/scripts/env.sh"
    exec "$@"
' "$root" "$@"

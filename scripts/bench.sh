#!/usr/bin/env bash
# The speed figures of issue 6 (scripts/bench.py says which): sets up, then runs the benchmark
# inside a private network namespace (root: unshare -n; else unshare -rn), DDS on loopback.
#   scripts/bench.sh [--quick] [--skip-graph] [--skip-realtime] [--skip-sweep]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [ -z "${RGIWM_IN_NETNS:-}" ]; then
    bash "$root/scripts/setup.sh" >&2
    if [ "$(id -u)" = 0 ]; then
        exec unshare -n env RGIWM_IN_NETNS=1 bash "$0" "$@"
    elif unshare -rn true 2>/dev/null; then
        exec unshare -rn env RGIWM_IN_NETNS=1 bash "$0" "$@"
    fi
    echo "bench.sh: no private network namespace here; DDS stays on loopback through" \
         "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" >&2
else
    ip link set lo up
    ip link set lo multicast on 2>/dev/null || true
fi
# shellcheck source=scripts/env.sh
source "$root/scripts/env.sh"
exec python "$root/scripts/bench.py" "$@"

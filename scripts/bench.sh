#!/usr/bin/env bash
# The four speed figures (scripts/bench.py says which): sets up, then runs the benchmark
# inside a private network namespace (root: unshare -n; else unshare -rn), DDS on loopback.
#   scripts/bench.sh [--quick] [--skip-graph] [--skip-realtime] [--skip-sweep]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [ -z "${RGIWM_IN_NETNS:-}${RGIWM_NETNS_HERE:-}" ]; then
    bash "$root/scripts/setup.sh" >&2
    exec bash "$root/scripts/netns.sh" --or-here bash "$0" "$@"
fi
# shellcheck source=scripts/env.sh
source "$root/scripts/env.sh"
exec python "$root/scripts/bench.py" "$@"

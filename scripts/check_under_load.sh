#!/usr/bin/env bash
# The suite's stability check (docs/setup.md): fresh clones of the committed HEAD run
# .ci/run one after the other while one core is kept busy by a background process.
#
# Usage: scripts/check_under_load.sh [--runs N] [--no-load] [--keep]
#   --runs N    clones in a row (default 3)
#   --no-load   no busy core (the same check on an idle machine, for comparison)
#   --keep      keep the clones (default: removed after a passing run)
# Each clone shares this checkout's .venv (symlinked, so the pinned wheels are not downloaded
# again; setup.sh still checks them and builds the workspace from nothing). Prints one line
# per run (exit code, wall time, pytest's summary) and exits non-zero if any run failed.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
runs=3
load=1
keep=0
while [ $# -gt 0 ]; do
    case $1 in
        --runs) runs=${2:?--runs needs a number}; shift 2 ;;
        --no-load) load=0; shift ;;
        --keep) keep=1; shift ;;
        -h|--help) sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "check_under_load.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
case $runs in ''|*[!0-9]*|0) echo "check_under_load.sh: --runs must be a positive integer" >&2; exit 2 ;; esac
[ -x "$root/.venv/bin/python" ] || bash "$root/scripts/setup.sh"

busy=
cleanup() { [ -z "$busy" ] || kill "$busy" 2>/dev/null || true; }
trap cleanup EXIT
if [ "$load" = 1 ]; then
    nice -n 0 python3 -c 'while True: pass' &
    busy=$!
    echo "[load] one core kept busy by pid $busy"
fi

failed=0
base=$(mktemp -d /tmp/rgiwm-load-XXXXXX)
for i in $(seq 1 "$runs"); do
    clone=$base/clone$i
    git clone -q "$root" "$clone"
    ln -s "$root/.venv" "$clone/.venv"
    t0=$SECONDS
    set +e
    (cd "$clone" && CI=true bash .ci/run </dev/null >"$base/run$i.log" 2>&1)
    rc=$?
    set -e
    summary=$(grep -E '^[0-9]+ (passed|failed)|[0-9]+ passed' "$base/run$i.log" | tail -n 1)
    echo "[run $i/$runs] exit $rc in $((SECONDS - t0)) s, load $(cut -d' ' -f1-3 /proc/loadavg): $summary"
    if [ "$rc" -ne 0 ]; then
        failed=$((failed + 1))
        grep -E '^(FAILED|ERROR) ' "$base/run$i.log" | sed 's/^/    /' || true
        echo "    log: $base/run$i.log"
    elif [ "$keep" = 0 ]; then
        rm -rf "$clone"
    fi
done
echo "[load] $((runs - failed)) of $runs runs passed (logs in $base)"
[ "$failed" = 0 ]

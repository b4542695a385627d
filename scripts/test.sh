#!/usr/bin/env bash
# Run the whole test suite of rgiwm: set up (quick when nothing changed), then pytest over
# ros_ws/src/*/test and tests/ inside a private network namespace that has only loopback
# (lo up, multicast on, 224.0.0.0/4 routed to lo for python-can's udp_multicast), so that
# no test can send a packet off this machine.
#
# Usage: scripts/test.sh [pytest arguments...]
#   scripts/test.sh                         everything
#   scripts/test.sh -k plant                everything, filtered by pytest's -k
#   scripts/test.sh tests/test_confinement.py -x
#                                           only the given paths (any argument that names an
#                                           existing file or directory replaces the default set)
# Environment: RGIWM_TEST_SKIP_SETUP=1 skips scripts/setup.sh (you know the build is current).
# Lint gate: `ruff check` (the venv's ruff, pinned in requirements.txt; rules in ruff.toml, see
# docs/setup.md "Lint") runs first, over the whole tree; a lint error fails with exit code 1
# before any test runs.
# Exit status: pytest's (0 = all passed); 1 also when no test was collected or lint failed.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"

if [ "${RGIWM_TEST_SKIP_SETUP:-0}" != 1 ]; then
    bash "$ROOT/scripts/setup.sh" || { echo "scripts/test.sh: set-up failed, no tests run" >&2; exit 1; }
fi

# The lint gate, before any test.
echo "[test] ruff check (ruff.toml)"
[ -x "$ROOT/.venv/bin/ruff" ] || { echo "scripts/test.sh: .venv/bin/ruff is missing: run scripts/setup.sh" >&2; exit 1; }
if ! "$ROOT/.venv/bin/ruff" check --no-cache --config "$ROOT/ruff.toml" --quiet "$ROOT"; then
    echo "scripts/test.sh: FAILED: lint errors (listed above; 'ruff check --fix' fixes some), no tests run" >&2
    exit 1
fi

# A private network namespace: as root directly, otherwise in a user namespace of our own.
# (made by scripts/netns.sh, the one place that enters it; checked here first for the message)
if [ "$(id -u)" != 0 ] && ! unshare --user --map-root-user --net true 2>/dev/null; then
    cat >&2 <<'EOF'
scripts/test.sh: cannot create a private network namespace. The tests start ROS 2 nodes and
python-can's udp_multicast bus and must not reach any real network, so they run only inside one.
Needed: root, or unprivileged user namespaces (`unshare -rn true` must work; on Debian:
sysctl kernel.unprivileged_userns_clone=1, and user.max_user_namespaces > 0), and util-linux's
unshare and iproute2's ip on PATH.
EOF
    exit 1
fi
command -v ip >/dev/null 2>&1 || { echo "scripts/test.sh: 'ip' (iproute2) is missing" >&2; exit 1; }

# Test paths: the default set, unless the arguments name some.
named=0
for arg in "$@"; do
    case $arg in -*) continue ;; esac
    [ -e "${arg%%::*}" ] && named=1
done
paths=()
if [ "$named" = 0 ]; then
    for dir in "$ROOT"/ros_ws/src/*/test "$ROOT/tests"; do
        [ -d "$dir" ] && paths+=("${dir#"$ROOT"/}")
    done
fi

# The emergency stop's state and the run records of this session's own (scripts/env.sh
# defaults are per user): a stop a test persists never holds the user's bridges, and an `estop`
# of a test never reaches the user's runs (docs/can.md, "Emergency stop").
session_dir=$(mktemp -d "${TMPDIR:-/tmp}/rgiwm-test.XXXXXX")
export RGIWM_STATE_DIR=$session_dir/state RGIWM_RUN_DIR=$session_dir/runs

echo "[test] pytest in a private network namespace: ${paths[*]:-} $*"
set +e
# importlib: test files of the same name in several packages (test_node.py, ...) do not
# collide; -rfE: a line per failure and error in the summary.
# A namespace of its own always (RGIWM_IN_NETNS from the caller does not count).
env -u RGIWM_IN_NETNS bash "$ROOT/scripts/netns.sh" python -m pytest --import-mode=importlib -rfE "${paths[@]}" "$@"
rc=$?
# Fast DDS segments of participants the tests SIGKILLed (fault tests) stay in /dev/shm until
# removed: Fast DDS's own cleaner takes only those no live participant holds.
bash "$ROOT/scripts/netns.sh" python -c 'from rgiwm_launch.cli import clean_fastdds_shm as c
n = c()
if n: print(f"[test] Fast DDS shared memory: {n} segment(s) of killed participants removed")' \
    || true
rm -rf "$session_dir"
set -e
case $rc in
    0) echo "[test] all tests passed" ;;
    5) echo "scripts/test.sh: pytest collected no tests (wrong -k or path?): counted as a failure" >&2; rc=1 ;;
    *) echo "scripts/test.sh: FAILED (pytest exit code $rc)" >&2 ;;
esac
exit "$rc"

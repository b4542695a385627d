#!/usr/bin/env bash
# Benchmark of the plant core (prints figures; not a test): scripts/bench_plant.sh [--accuracy]
# [--repeats N] [--duration S]. See scripts/bench_plant.py. Starts no ROS node.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
# shellcheck source=scripts/env.sh
source "$ROOT/scripts/env.sh"
exec python "$ROOT/scripts/bench_plant.py" "$@"

#!/usr/bin/env bash
# The main job: the paper's comparison (sec. IV) through the whole node graph, recorded as bags.
#
#   scripts/sim.sh [--duration S] [--scenario FILE] [--plant FILE] [--controller FILE]
#                  [--methods "conventional proposed"] [--bags-dir DIR]
#
# For each method, the graph launcher (rgiwm_launch sim: recorder, reference generator, one
# controller per wheel, lockstep simulator, each with its log; docs/architecture.md), the
# methods at the same time, each on a ROS domain of its own; then the report reads both bags,
# prints the comparison next to the paper's values, writes the Fig. 7 panels (PNG) and the rerun
# recording. --duration: 0 < S <= 600 s (default: the scenario's). RGIWM_SIM_DOMAIN_ID=N forces
# the domain (the methods then run in turn, as with RGIWM_SIM_IN_TURN=1). Exit code: the
# launcher's of the run that failed first (docs/architecture.md), 130 on Ctrl-C (every run
# stopped in order), 2 for bad input. Sets itself up first; runs in a private network namespace.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
# Ctrl-C reaches the launcher even when started with SIGINT ignored (nohup, `&`)
# shellcheck source=scripts/sigint.sh
source "$root/scripts/sigint.sh" "$@"
duration=
scenario_file=$root/ros_ws/src/rgiwm_control/config/paper_start.yaml
plant_file=$root/ros_ws/src/rgiwm_sim/config/plant.yaml
controller_file=$root/ros_ws/src/rgiwm_control/config/controller.yaml
methods="conventional proposed"
bags_dir=$root/bags

usage() { sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; }
need() { [ $# -ge 2 ] || { echo "sim.sh: $1 needs a value (see --help)" >&2; exit 2; }; }
while [ $# -gt 0 ]; do
    case "$1" in
        --duration) need "$@"; duration=$2; shift 2 ;;
        --scenario) need "$@"; scenario_file=$(realpath -m "$2"); shift 2 ;;
        --plant) need "$@"; plant_file=$(realpath -m "$2"); shift 2 ;;
        --controller) need "$@"; controller_file=$(realpath -m "$2"); shift 2 ;;
        --methods) need "$@"; methods=$2; shift 2 ;;
        --bags-dir) need "$@"; bags_dir=$(realpath -m "$2"); shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "sim.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
# Arguments first, before any set-up: stdlib python, the launcher's own definitions.
check=(--methods "$methods" ${RGIWM_SIM_DOMAIN_ID+--env-domain-id "$RGIWM_SIM_DOMAIN_ID"})
[ -z "$duration" ] || check+=(--duration "$duration")
python3 "$root/ros_ws/src/rgiwm_launch/rgiwm_launch/cliargs.py" --prog sim.sh "${check[@]}" || exit 2
for f in "$scenario_file" "$plant_file" "$controller_file"; do
    [ -f "$f" ] || { echo "sim.sh: no such file: $f" >&2; exit 2; }
done

if [ -z "${RGIWM_IN_NETNS:-}${RGIWM_NETNS_HERE:-}" ]; then
    bash "$root/scripts/setup.sh" >&2
    args=(--scenario "$scenario_file" --plant "$plant_file" --controller "$controller_file"
          --methods "$methods" --bags-dir "$bags_dir" ${duration:+--duration "$duration"})
    exec bash "$root/scripts/netns.sh" --or-here bash "$0" "${args[@]}"
fi

# Inside a namespace: the kernel must list lo alone here (RGIWM_IN_NETNS does not prove it).
if [ -n "${RGIWM_IN_NETNS:-}" ]; then
    python3 -I "$root/ros_ws/src/rgiwm_common/rgiwm_common/loopback.py" --prog sim.sh || exit 2
fi
# shellcheck source=scripts/env.sh
source "$root/scripts/env.sh"
# The launcher runs the comparison (rgiwm_launch.compare): the methods' launchers, the first
# failure named and passed on, Ctrl-C to every run in order (exit 130), then the report.
run=(--scenario "$scenario_file" --plant "$plant_file" --controller "$controller_file"
     --methods "$methods" --bags-dir "$bags_dir" ${duration:+--duration "$duration"}
     ${RGIWM_SIM_DOMAIN_ID:+--domain-id "$RGIWM_SIM_DOMAIN_ID"})
[ "${RGIWM_SIM_IN_TURN:-0}" != 1 ] || run+=(--in-turn)
exec rgiwm_launch compare --prog sim.sh "${run[@]}"

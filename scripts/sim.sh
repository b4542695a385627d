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
# launcher's of the run that failed first (docs/architecture.md), 2 for bad input. Sets itself
# up first; runs in a private network namespace.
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
files=(--scenario "$scenario_file" --plant "$plant_file" --controller "$controller_file"
       ${duration:+--duration "$duration"})
# The files against each other (periods, wheels, backlash): one line and exit 2 on a mismatch.
read -r scenario_name duration < <(rgiwm_launch check "${files[@]}" --methods "$methods" || echo FAILED)
[ "$scenario_name" != FAILED ] || exit 2
files+=(--duration "$duration")

stamp=$(date +%Y%m%d-%H%M%S)
session=$bags_dir/${stamp}_${scenario_name}_comparison
mkdir -p "$session/logs"

# The methods' graphs run at the same time, each on a ROS domain of its own (lockstep: each
# result is what it is alone, bit for bit; docs/performance.md "The main job"). A forced domain
# (RGIWM_SIM_DOMAIN_ID) or RGIWM_SIM_IN_TURN=1 runs them one after the other.
in_turn=${RGIWM_SIM_IN_TURN:-0}
[ -z "${RGIWM_SIM_DOMAIN_ID:-}" ] || in_turn=1
declare -A pid_of code_of
stop_all() { for m in "${!pid_of[@]}"; do kill -INT "${pid_of[$m]}" 2>/dev/null || true; done; }
trap stop_all INT TERM
launch() {   # method: start its launcher in the background
    local method=$1 bag=$bags_dir/${stamp}_${scenario_name}_$1
    echo "== $method: $scenario_name, ${duration} s ==" >&2
    rgiwm_launch sim --method "$method" "${files[@]}" --bag "$bag" --log-dir "$session/logs/$method" \
        ${RGIWM_SIM_DOMAIN_ID:+--domain-id "$RGIWM_SIM_DOMAIN_ID"} &
    pid_of[$method]=$!
}
failed=   # the method whose run failed first (not 7: rejected commands, the bag whole)
ended() {   # method code: keep its exit code; a run that failed outright stops the others
    unset "pid_of[$1]"
    code_of[$1]=$2
    if [ "$2" -ne 0 ] && [ "$2" -ne 7 ] && [ -z "$failed" ]; then failed=$1; stop_all; fi
}
if [ "$in_turn" = 1 ]; then
    for method in $methods; do
        launch "$method"
        pid=${pid_of[$method]}
        code=0; wait "$pid" || code=$?
        while kill -0 "$pid" 2>/dev/null; do code=0; wait "$pid" || code=$?; done
        ended "$method" "$code"
        [ -z "$failed" ] || break
    done
else
    for method in $methods; do launch "$method"; done
    while [ "${#pid_of[@]}" -gt 0 ]; do
        done_pid=; code=0
        wait -n -p done_pid "${pid_of[@]}" || code=$?
        [ -n "$done_pid" ] || continue   # a trapped Ctrl-C/SIGTERM interrupted the wait
        for m in "${!pid_of[@]}"; do [ "${pid_of[$m]}" != "$done_pid" ] || ended "$m" "$code"; done
    done
fi
if [ -n "$failed" ]; then
    echo "sim.sh: the $failed run failed (exit code ${code_of[$failed]}); logs in $session/logs/$failed" >&2
    exit "${code_of[$failed]}"
fi
bags=()
rejected=
for method in $methods; do
    # 7: the simulator rejected foreign or broken commands but completed the run: the bag is
    # whole, so the report still runs (it marks the run RUN FAILED); sim.sh then fails.
    [ "${code_of[$method]}" -ne 7 ] || rejected=${rejected:+$rejected, }$method
    bags+=("$bags_dir/${stamp}_${scenario_name}_$method")
done

echo "== report ==" >&2
report "${bags[@]}" --png "$session/fig7.png" --rrd "$session/comparison.rrd" \
    --json "$session/metrics.json" | tee "$session/report.txt"

echo
echo "bags:    ${bags[*]}"
echo "table:   $session/report.txt (metrics: $session/metrics.json)"
echo "figure:  $session/fig7.png"
echo "rerun:   $session/comparison.rrd  (scripts/view.sh ${bags[*]})"
echo "logs:    $session/logs"
if [ -n "$rejected" ]; then
    echo "sim.sh: FAILED: the simulator rejected foreign or broken motor-torque commands in the" \
         "$rejected run (see RUN FAILED in the report; logs in $session/logs/$rejected)" >&2
    exit 7
fi

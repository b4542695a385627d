#!/usr/bin/env bash
# The main job: the paper's comparison (sec. IV) through the whole node graph, recorded as bags.
#
#   scripts/sim.sh [--duration S] [--scenario FILE] [--plant FILE] [--controller FILE]
#                  [--methods "conventional proposed"] [--bags-dir DIR]
#
# For each method: the recorder, the reference generator, one controller per rear wheel and the
# simulator in lockstep, as separate processes; then the report reads both bags and prints the
# comparison next to the paper's values, writes the Fig. 7 panels (PNG) and the rerun recording.
# Sets itself up first (scripts/setup.sh: quick when nothing changed). Runs the graph inside a
# private network namespace when it can (root, or unprivileged user namespaces), and always with
# DDS confined to loopback (scripts/env.sh).
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
duration=10
scenario_file=$root/ros_ws/src/rgiwm_control/config/paper_start.yaml
plant_file=$root/ros_ws/src/rgiwm_sim/config/plant.yaml
controller_file=$root/ros_ws/src/rgiwm_control/config/controller.yaml
methods="conventional proposed"
bags_dir=$root/bags

usage() { sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'; }
while [ $# -gt 0 ]; do
    case "$1" in
        --duration) duration=$2; shift 2 ;;
        --scenario) scenario_file=$(realpath "$2"); shift 2 ;;
        --plant) plant_file=$(realpath "$2"); shift 2 ;;
        --controller) controller_file=$(realpath "$2"); shift 2 ;;
        --methods) methods=$2; shift 2 ;;
        --bags-dir) bags_dir=$(realpath -m "$2"); shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "sim.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
for f in "$scenario_file" "$plant_file" "$controller_file"; do
    [ -f "$f" ] || { echo "sim.sh: no such file: $f" >&2; exit 2; }
done

if [ -z "${RGIWM_IN_NETNS:-}" ]; then
    bash "$root/scripts/setup.sh" >&2
    args=(--duration "$duration" --scenario "$scenario_file" --plant "$plant_file"
          --controller "$controller_file" --methods "$methods" --bags-dir "$bags_dir")
    if [ "$(id -u)" = 0 ]; then
        exec unshare -n env RGIWM_IN_NETNS=1 bash "$0" "${args[@]}"
    elif unshare -rn true 2>/dev/null; then
        exec unshare -rn env RGIWM_IN_NETNS=1 bash "$0" "${args[@]}"
    fi
    echo "sim.sh: no private network namespace here; DDS stays on loopback through" \
         "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" >&2
else
    ip link set lo up
fi

# shellcheck source=scripts/env.sh
source "$root/scripts/env.sh"
# Nodes of this job talk on their own domain so that a graph left running elsewhere can't mix in.
export ROS_DOMAIN_ID=${RGIWM_SIM_DOMAIN_ID:-$ROS_DOMAIN_ID}

scenario_name=$(python -c "import sys; from rgiwm_control.reference import load_scenario; print(load_scenario(sys.argv[1]).name)" "$scenario_file")
stamp=$(date +%Y%m%d-%H%M%S)
mkdir -p "$bags_dir"
session=$bags_dir/${stamp}_${scenario_name}_comparison
mkdir -p "$session/logs"
lib=$root/ros_ws/install
# ament_python executables live in install/<pkg>/lib/<pkg>/ (no ros2 run among the wheels).
bin() { echo "$lib/$1/lib/$1/$2"; }

pids=()
recorder_pid=
stop_all() {
    # Controllers and generator first (SIGINT), then the recorder, which closes its bag.
    local pid
    for pid in "${pids[@]}"; do kill -INT "$pid" 2>/dev/null || true; done
    for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null || true; done
    pids=()
}
stop_recorder() {
    # The recorder drains its queue and closes the bag on SIGINT.
    if [ -n "$recorder_pid" ]; then
        kill -INT "$recorder_pid" 2>/dev/null || true
        wait "$recorder_pid" 2>/dev/null || true
        recorder_pid=
    fi
}
trap 'echo "sim.sh: interrupted, stopping the nodes" >&2; stop_all; stop_recorder; exit 130' INT TERM

run_method() {
    local method=$1 bag=$2 log=$session/logs/$1
    mkdir -p "$log"
    echo "== $method: $scenario_name, ${duration} s ==" >&2
    "$(bin rgiwm_bags recorder)" --output "$bag" --scenario "$scenario_name" --method "$method" \
        --attach "$scenario_file" "$plant_file" "$controller_file" \
        >"$log/recorder.out" 2>"$log/recorder.err" &
    recorder_pid=$!
    local rec=$recorder_pid
    local waited=0
    until grep -q 'recorder: ready' "$log/recorder.out" 2>/dev/null; do
        sleep 0.2; waited=$((waited + 1))
        if ! kill -0 "$rec" 2>/dev/null || [ $waited -gt 300 ]; then
            echo "sim.sh: the recorder did not start; see $log/recorder.err" >&2
            tail -5 "$log/recorder.err" >&2; stop_recorder; return 1
        fi
    done
    "$(bin rgiwm_control reference_node)" --ros-args \
        -p params_file:="$scenario_file" -p method:="$method" -p use_sim_time:=true \
        >"$log/reference.log" 2>&1 &
    pids+=($!)
    local wheel
    for wheel in rear_left rear_right; do
        "$(bin rgiwm_control controller_node)" --ros-args -r __ns:=/$wheel \
            -p params_file:="$controller_file" -p method:="$method" -p expected_recorders:=1 \
            >"$log/controller_$wheel.log" 2>&1 &
        pids+=($!)
    done
    local code=0
    "$(bin rgiwm_sim sim_node)" --ros-args -p params_file:="$plant_file" \
        -p mode:=lockstep -p duration_s:="$duration" -p expected_recorders:=1 \
        2> >(tee "$log/sim.err" | sed -u "s/^/[$method] /" | grep --line-buffered '^\[.*\] \[sim\]\|error' >&2) \
        >"$log/sim.out" || code=$?
    stop_all
    stop_recorder
    if [ $code -ne 0 ]; then
        echo "sim.sh: the simulator failed ($code); logs in $log" >&2
        tail -5 "$log/sim.err" >&2
        return $code
    fi
    tail -3 "$log/recorder.out" >&2 || true
}

bags=()
for method in $methods; do
    bag=$bags_dir/${stamp}_${scenario_name}_${method}
    run_method "$method" "$bag"
    bags+=("$bag")
done

echo "== report ==" >&2
"$(bin rgiwm_bags report)" "${bags[@]}" --png "$session/fig7.png" --rrd "$session/comparison.rrd" \
    --json "$session/metrics.json" | tee "$session/report.txt"

echo
echo "bags:    ${bags[*]}"
echo "table:   $session/report.txt (metrics: $session/metrics.json)"
echo "figure:  $session/fig7.png"
echo "rerun:   $session/comparison.rrd  (scripts/view.sh ${bags[*]})"
echo "logs:    $session/logs"

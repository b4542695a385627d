#!/usr/bin/env bash
# The paper's comparison (sec. IV) through the CAN path: CAN bridge + fake car instead of the
# simulator, recorded as bags, with the same outputs as scripts/sim.sh.
#
#   scripts/lab.sh [--lockstep | --realtime] [--duration S] [--scenario FILE] [--plant FILE]
#                  [--controller FILE] [--methods "conventional proposed"] [--bags-dir DIR]
#                  [--interface I] [--channel C] [--priority none|fifo]
#                  [--bridge-params FILE] [--car-params FILE]
#
# For each method, the graph launcher (rgiwm_launch lab: recorder, CAN bridge, reference
# generator, one controller per wheel, fake car with the plant, each with its log;
# docs/architecture.md, docs/can.md) on a ROS domain of its own; then the report (comparison,
# Fig. 7, rerun) and the CAN path's figures from the bags (bridge diagnostics, fake car
# statistics). --lockstep (default): virtual time, deterministic, as fast as the machine allows;
# --realtime: the fake car on its absolute 1 kHz schedule (the report says when the loop did not
# hold its rate). The bus: any python-can interface (default udp_multicast 239.74.163.2, inside
# the private network namespace this script makes). --priority (--realtime): the launcher's
# SCHED_FIFO data path (default none, measured: docs/can.md; fifo = layered SCHED_FIFO).
# Emergency stop, from any shell of this user: `estop` (docs/can.md); a run during which it was
# engaged is reported (the report's first line says so) and ends the session with exit 10 (the
# methods after it are not run: the stop stays engaged until `estop --reset`).
# --bridge-params/--car-params: the bridge's and the fake car's files to start from (default the
# package's config/can_bridge.yaml, config/fake_car.yaml); every file is checked first
# (rgiwm_launch check --can lab), before any node of any run starts.
# Exit code: the launcher's, 2 bad input.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
# Ctrl-C reaches the launcher even when started with SIGINT ignored (nohup, `&`)
# shellcheck source=scripts/sigint.sh
source "$root/scripts/sigint.sh" "$@"
duration=
scenario_file=$root/ros_ws/src/rgiwm_control/config/paper_start.yaml
plant_file=$root/ros_ws/src/rgiwm_sim/config/plant.yaml
controller_file=$root/ros_ws/src/rgiwm_control/config/controller.yaml
bridge_file=$root/ros_ws/src/rgiwm_can_bridge/config/can_bridge.yaml
car_file=$root/ros_ws/src/rgiwm_lab/config/fake_car.yaml
methods="conventional proposed"
bags_dir=$root/bags
mode=lockstep
interface=udp_multicast
channel=239.74.163.2
priority=

usage() { sed -n '2,21p' "$0" | sed 's/^# \{0,1\}//'; }
need() { [ $# -ge 2 ] || { echo "lab.sh: $1 needs a value (see --help)" >&2; exit 2; }; }
while [ $# -gt 0 ]; do
    case "$1" in
        --lockstep) mode=lockstep; shift ;;
        --realtime) mode=realtime; shift ;;
        --duration) need "$@"; duration=$2; shift 2 ;;
        --scenario) need "$@"; scenario_file=$(realpath -m "$2"); shift 2 ;;
        --plant) need "$@"; plant_file=$(realpath -m "$2"); shift 2 ;;
        --controller) need "$@"; controller_file=$(realpath -m "$2"); shift 2 ;;
        --bridge-params) need "$@"; bridge_file=$(realpath -m "$2"); shift 2 ;;
        --car-params) need "$@"; car_file=$(realpath -m "$2"); shift 2 ;;
        --methods) need "$@"; methods=$2; shift 2 ;;
        --bags-dir) need "$@"; bags_dir=$(realpath -m "$2"); shift 2 ;;
        --interface) need "$@"; interface=$2; shift 2 ;;
        --channel) need "$@"; channel=$2; shift 2 ;;
        --priority) need "$@"; priority=$2; shift 2
            case "$priority" in none|fifo) ;; *) echo "lab.sh: --priority: must be none or fifo, got '$priority'" >&2; exit 2 ;; esac ;;
        -h|--help) usage; exit 0 ;;
        *) echo "lab.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
check=(--methods "$methods" ${RGIWM_SIM_DOMAIN_ID+--env-domain-id "$RGIWM_SIM_DOMAIN_ID"})
[ -z "$duration" ] || check+=(--duration "$duration")
python3 "$root/ros_ws/src/rgiwm_launch/rgiwm_launch/cliargs.py" --prog lab.sh "${check[@]}" || exit 2
for f in "$scenario_file" "$plant_file" "$controller_file" "$bridge_file" "$car_file"; do
    [ -f "$f" ] || { echo "lab.sh: no such file: $f" >&2; exit 2; }
done

if [ -z "${RGIWM_IN_NETNS:-}" ]; then
    bash "$root/scripts/setup.sh" >&2
    args=(--"$mode" --scenario "$scenario_file" --plant "$plant_file" --controller "$controller_file"
          --bridge-params "$bridge_file" --car-params "$car_file"
          --methods "$methods" --bags-dir "$bags_dir" --interface "$interface" --channel "$channel"
          ${duration:+--duration "$duration"} ${priority:+--priority "$priority"})
    # loopback only, multicast routed to it (python-can's udp_multicast; docs/can.md); no
    # namespace: refused (udp_multicast must not reach a real network)
    exec bash "$root/scripts/netns.sh" bash "$0" "${args[@]}"
fi

# Inside: the kernel must list lo alone here (RGIWM_IN_NETNS only says someone meant it to).
python3 -I "$root/ros_ws/src/rgiwm_common/rgiwm_common/loopback.py" --prog lab.sh || exit 2
# shellcheck source=scripts/env.sh
source "$root/scripts/env.sh"
files=(--scenario "$scenario_file" --plant "$plant_file" --controller "$controller_file"
       ${duration:+--duration "$duration"})
can_files=(--bridge-params "$bridge_file" --car-params "$car_file")
read -r scenario_name duration < <(rgiwm_launch check "${files[@]}" --methods "$methods" \
    --can lab "$interface" "$channel" --mode "$mode" "${can_files[@]}" || echo FAILED)
[ "$scenario_name" != FAILED ] || exit 2
files+=(--duration "$duration")

stamp=$(date +%Y%m%d-%H%M%S)
session=$bags_dir/${stamp}_${scenario_name}_lab-${mode}
mkdir -p "$session/logs"

launcher=
trap '[ -z "$launcher" ] || kill -INT "$launcher" 2>/dev/null || true' INT TERM
bags=()
estop_code=0
for method in $methods; do
    bag=$bags_dir/${stamp}_${scenario_name}_lab-${mode}_${method}
    echo "== $method: $scenario_name, ${duration} s, lab ($mode, $interface:$channel) ==" >&2
    rgiwm_launch lab --method "$method" "${files[@]}" --bag "$bag" --log-dir "$session/logs/$method" \
        --mode "$mode" --interface "$interface" --channel "$channel" "${can_files[@]}" \
        ${priority:+--priority "$priority"} \
        ${RGIWM_SIM_DOMAIN_ID:+--domain-id "$RGIWM_SIM_DOMAIN_ID"} &
    launcher=$!
    code=0; wait "$launcher" || code=$?
    while kill -0 "$launcher" 2>/dev/null; do code=0; wait "$launcher" || code=$?; done
    launcher=
    if [ "$code" -eq 10 ]; then
        # the emergency stop was engaged: the bag is complete, reported below; no more methods
        estop_code=10
        bags+=("$bag")
        echo "lab.sh: EMERGENCY STOP during the $method run (exit code 10): reporting it; the" \
             "methods after it are not run (reset: estop --reset)" >&2
        break
    fi
    if [ "$code" -ne 0 ]; then
        echo "lab.sh: the $method run failed (exit code $code); logs in $session/logs/$method" >&2
        exit "$code"
    fi
    bags+=("$bag")
done

echo "== report ==" >&2
set +e
report "${bags[@]}" --png "$session/fig7.png" --rrd "$session/comparison.rrd" \
    --json "$session/metrics.json" > "$session/report.txt"
report_code=$?
# The CAN path's figures (bridge diagnostics, fake car statistics) and the verdict on them.
can_summary "${bags[@]}" >> "$session/report.txt"
can_code=$?
set -e
cat "$session/report.txt"

echo
echo "bags:    ${bags[*]}"
echo "table:   $session/report.txt (metrics: $session/metrics.json)"
echo "figure:  $session/fig7.png"
echo "rerun:   $session/comparison.rrd  (scripts/view.sh ${bags[*]})"
echo "logs:    $session/logs"
if [ "$report_code" -ne 0 ]; then
    echo "lab.sh: the report failed (exit code $report_code)" >&2
    exit "$report_code"
fi
if [ "$estop_code" -ne 0 ]; then
    echo "lab.sh: FAILED: the emergency stop was engaged during the run (first line of" \
         "$session/report.txt)" >&2
    exit "$estop_code"
fi
if [ "$can_code" -ne 0 ]; then
    echo "lab.sh: FAILED: the CAN path did not pass (see the verdict lines of the report:" \
         "$session/report.txt)" >&2
    exit "$can_code"
fi

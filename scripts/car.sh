#!/usr/bin/env bash
# Drive the car: the CAN bridge on the car's bus, the reference generator, one controller per
# wheel and the recorder, for one method; then the report of the recorded run.
#
#   scripts/car.sh [--interface socketcan] [--channel can0] [--method proposed]
#                  [--scenario FILE] [--controller FILE] [--plant FILE] [--duration S]
#                  [--bags-dir DIR] [--encoder-wait S] [--priority none|fifo] [--dry-run]
#
# Refuses to start (one line, exit 2, nothing left running) when the interface or channel does
# not exist or is down, or when the bridge sees no encoder samples of every wheel within
# --encoder-wait s (default 2) after opening the bus; no controller is armed before that
# (docs/can.md, "The car"). Ctrl-C or SIGTERM stops everything in order: the bridge first (zero
# torque with Enable = 0 from its signal on, its zero-torque frames the last on the bus), then
# the reference, the controllers (their last zero-torque command), the recorder. Every run is
# recorded (bag with /can_bridge/diagnostics) and reported (no ground truth on the car: see the
# report). --dry-run prints what would start.
# --priority fifo: the launcher's layered SCHED_FIFO data path once the run is on (default none;
# docs/architecture.md). Emergency stop, from any shell of this user: `estop` (docs/can.md);
# a stop persisted before the start holds the whole run at zero torque until `estop --reset`.
# Exit code: the launcher's (docs/architecture.md); 2 bad input or refused; 5 a foreign
# publisher (also one the bridge refused on a wheel's torque commands, even after a Ctrl-C); 10
# the emergency stop was engaged during the run (reported); 130 interrupted.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
# Ctrl-C reaches the launcher even when started with SIGINT ignored (nohup, `&`)
# shellcheck source=scripts/sigint.sh
source "$root/scripts/sigint.sh" "$@"
duration=
scenario_file=$root/ros_ws/src/rgiwm_control/config/paper_start.yaml
plant_file=$root/ros_ws/src/rgiwm_sim/config/plant.yaml
controller_file=$root/ros_ws/src/rgiwm_control/config/controller.yaml
method=proposed
bags_dir=$root/bags
interface=socketcan
channel=can0
encoder_wait=2
dry_run=
priority=

usage() { sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'; }
need() { [ $# -ge 2 ] || { echo "car.sh: $1 needs a value (see --help)" >&2; exit 2; }; }
while [ $# -gt 0 ]; do
    case "$1" in
        --interface) need "$@"; interface=$2; shift 2 ;;
        --channel) need "$@"; channel=$2; shift 2 ;;
        --method) need "$@"; method=$2; shift 2 ;;
        --duration) need "$@"; duration=$2; shift 2 ;;
        --scenario) need "$@"; scenario_file=$(realpath -m "$2"); shift 2 ;;
        --plant) need "$@"; plant_file=$(realpath -m "$2"); shift 2 ;;
        --controller) need "$@"; controller_file=$(realpath -m "$2"); shift 2 ;;
        --bags-dir) need "$@"; bags_dir=$(realpath -m "$2"); shift 2 ;;
        --encoder-wait) need "$@"; encoder_wait=$2; shift 2 ;;
        --priority) need "$@"; priority=$2; shift 2
            case "$priority" in none|fifo) ;; *) echo "car.sh: --priority: must be none or fifo, got '$priority'" >&2; exit 2 ;; esac ;;
        --dry-run) dry_run=1; shift ;;
        -h|--help) usage; exit 0 ;;
        *) echo "car.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
check=(--methods "$method" ${RGIWM_SIM_DOMAIN_ID+--env-domain-id "$RGIWM_SIM_DOMAIN_ID"})
[ -z "$duration" ] || check+=(--duration "$duration")
python3 "$root/ros_ws/src/rgiwm_launch/rgiwm_launch/cliargs.py" --prog car.sh "${check[@]}" || exit 2
case "$method" in *[\ ,]*) echo "car.sh: --method: one method per run, got '$method'" >&2; exit 2 ;; esac
for f in "$scenario_file" "$plant_file" "$controller_file"; do
    [ -f "$f" ] || { echo "car.sh: no such file: $f" >&2; exit 2; }
done
# udp_multicast (the lab's and the tests' stand-in for the car's bus) only inside a private
# network namespace that holds nothing but lo, as the kernel lists it (RGIWM_IN_NETNS does not
# count); socketcan needs the namespace that has the CAN interface (DDS then stays on this host
# through ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, scripts/env.sh).
if [ "$interface" = udp_multicast ]; then
    python3 -I "$root/ros_ws/src/rgiwm_common/rgiwm_common/loopback.py" \
        --prog "car.sh: --interface udp_multicast (the car's bus is socketcan)" || exit 2
fi

# shellcheck source=scripts/env.sh
source "$root/scripts/env.sh"
files=(--scenario "$scenario_file" --plant "$plant_file" --controller "$controller_file"
       ${duration:+--duration "$duration"})
check_can=(--can car "$interface" "$channel"); [ -z "$dry_run" ] || check_can=()
read -r scenario_name duration < <(rgiwm_launch check "${files[@]}" --methods "$method" \
    "${check_can[@]}" || echo FAILED)
[ "$scenario_name" != FAILED ] || exit 2
files+=(--duration "$duration")

stamp=$(date +%Y%m%d-%H%M%S)
bag=$bags_dir/${stamp}_${scenario_name}_car_${method}
session=$bags_dir/${stamp}_${scenario_name}_car
car=(rgiwm_launch car --method "$method" "${files[@]}" --bag "$bag" --log-dir "$session/logs"
     --interface "$interface" --channel "$channel" --encoder-wait "$encoder_wait"
     ${priority:+--priority "$priority"} ${RGIWM_SIM_DOMAIN_ID:+--domain-id "$RGIWM_SIM_DOMAIN_ID"})
if [ -n "$dry_run" ]; then
    # the run's parameter files go to a directory of the dry run's own, removed after it
    dry_logs=$(mktemp -d)
    code=0; "${car[@]}" --log-dir "$dry_logs" --dry-run || code=$?
    rm -rf -- "$dry_logs"
    exit "$code"
fi
echo "== car: $method, $scenario_name, ${duration} s, $interface:$channel ==" >&2
echo "   stop: Ctrl-C (or SIGTERM to $$): zero torque, Enable = 0 as the last frames" >&2
echo "   emergency stop, from any shell of this user: source scripts/env.sh && estop   (reset: estop --reset)" >&2

launcher=
trap '[ -z "$launcher" ] || kill -INT "$launcher" 2>/dev/null || true' INT TERM
"${car[@]}" &
launcher=$!
code=0; wait "$launcher" || code=$?
while kill -0 "$launcher" 2>/dev/null; do code=0; wait "$launcher" || code=$?; done
launcher=
if [ "$code" -ne 0 ] && [ "$code" -ne 130 ] && [ "$code" -ne 10 ]; then
    [ "$code" -eq 2 ] || echo "car.sh: the run failed (exit code $code); logs in $session/logs" >&2
    exit "$code"
fi
if [ ! -f "$bag/run.yaml" ]; then
    echo "car.sh: no complete bag at $bag (exit code $code); logs in $session/logs" >&2
    exit "$(( code ? code : 4 ))"
fi

echo "== report ==" >&2
set +e
report "$bag" --png "$session/fig7.png" --rrd "$session/run.rrd" --json "$session/metrics.json" \
    > "$session/report.txt"
report_code=$?
can_summary "$bag" >> "$session/report.txt"
set -e
cat "$session/report.txt"
echo
echo "bag:     $bag"
echo "table:   $session/report.txt (metrics: $session/metrics.json)"
echo "logs:    $session/logs"
[ "$report_code" -eq 0 ] || { echo "car.sh: the report failed (exit code $report_code)" >&2; exit "$report_code"; }
exit "$code"

#!/usr/bin/env bash
# Look at rgiwm runs in rerun: the paper's Fig. 7 panels per wheel, runs overlaid.
#
#   scripts/view.sh [options] BAG [BAG ...]    export the bags to one .rrd, then open it
#   scripts/view.sh [options] FILE.rrd         open an existing recording
#
# Options:
#   -o, --output FILE.rrd  where to write the export (default: next to the first bag,
#                          <bag>.rrd, or <bag>+<second bag name>.rrd for two runs)
#   --web                  serve rerun's web viewer on 127.0.0.1 instead of opening a window
#                          (ports: --web-port 9090 for the page, --grpc-port 9876 for the data)
#   --no-open              only write the .rrd and say how to open it
#   --plant FILE           plant parameter file for the conventional reference (default: the
#                          one attached to each run)
# Without a display ($DISPLAY / $WAYLAND_DISPLAY) it writes the .rrd and prints how to open it.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
usage() { sed -n '2,17p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }

out=
web=0
open=1
web_port=9090
grpc_port=9876
plant=()
inputs=()
while [ $# -gt 0 ]; do
    case $1 in
        -o|--output) out=$2; shift 2 ;;
        --web) web=1; shift ;;
        --web-port) web_port=$2; shift 2 ;;
        --grpc-port) grpc_port=$2; shift 2 ;;
        --no-open) open=0; shift ;;
        --plant) plant=(--plant "$2"); shift 2 ;;
        -h|--help) usage; exit 0 ;;
        -*) echo "view.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
        *) inputs+=("$1"); shift ;;
    esac
done
[ ${#inputs[@]} -gt 0 ] || { usage >&2; exit 2; }

# shellcheck source=scripts/env.sh
source "$root/scripts/env.sh"

if [ ${#inputs[@]} -eq 1 ] && [[ ${inputs[0]} == *.rrd ]]; then
    rrd=${inputs[0]}
    [ -f "$rrd" ] || { echo "view.sh: no such file: $rrd" >&2; exit 2; }
else
    for b in "${inputs[@]}"; do
        [ -d "$b" ] || { echo "view.sh: not a bag directory: $b" >&2; exit 2; }
    done
    if [ -z "$out" ]; then
        first=${inputs[0]%/}
        out=$first
        [ ${#inputs[@]} -gt 1 ] && out=$first+$(basename "${inputs[1]%/}")
        out=$out.rrd
    fi
    python -m rgiwm_bags.rerun_export "${inputs[@]}" "${plant[@]}" -o "$out"
    rrd=$out
fi

url="http://127.0.0.1:$web_port/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A$grpc_port%2Fproxy&renderer=webgl"
if [ "$open" = 0 ]; then
    echo "view.sh: wrote $rrd"
    echo "  open it with:      rerun $rrd"
    echo "  or in a browser:   scripts/view.sh --web $rrd   (then $url)"
    exit 0
fi
if [ "$web" = 1 ]; then
    echo "view.sh: serving $rrd on 127.0.0.1 only; open $url (Ctrl-C to stop)"
    exec rerun "$rrd" --serve-web --bind 127.0.0.1 --web-viewer-port "$web_port" --port "$grpc_port"
fi
if [ -n "${DISPLAY:-}${WAYLAND_DISPLAY:-}" ]; then
    echo "view.sh: opening $rrd in the rerun viewer"
    exec rerun "$rrd"
fi
echo "view.sh: no display here; wrote $rrd"
echo "  on a machine with a display:  rerun $rrd"
echo "  from here, in a browser:      scripts/view.sh --web $rrd   then open $url"
echo "  (through ssh: ssh -L $web_port:127.0.0.1:$web_port -L $grpc_port:127.0.0.1:$grpc_port <this host>)"

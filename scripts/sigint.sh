# shellcheck shell=bash
# Sourced at the top of sim.sh, lab.sh and car.sh (`source "$root/scripts/sigint.sh" "$@"`),
# which stop their launcher in order on Ctrl-C through `trap ... INT`. A shell started with
# SIGINT ignored (`nohup`, `cmd &` in a script, some CI runners) cannot trap it: bash silently
# drops a trap on a signal that was ignored when it started, so Ctrl-C or `kill -INT` would
# never reach the launcher (seen: the car's run went on for its whole --duration after a
# Ctrl-C). Then the script runs itself again, with SIGINT back at its default.
if [ -n "${RGIWM_SIGINT_RESET:-}" ]; then
    unset RGIWM_SIGINT_RESET           # done; not for the children
elif [ -r "/proc/$$/status" ]; then
    _rgiwm_ign=$(awk '/^SigIgn:/ {print $2}' "/proc/$$/status")
    if (( 0x${_rgiwm_ign:-0} & 2 )); then  # bit 1: SIGINT (2)
        # (python3 also ignores SIGPIPE and SIGXFSZ itself: back to their defaults too)
        RGIWM_SIGINT_RESET=1 exec python3 -c 'import os, signal, sys
for s in (signal.SIGINT, signal.SIGPIPE, signal.SIGXFSZ):
    signal.signal(s, signal.SIG_DFL)
os.execvp(sys.argv[1], sys.argv[1:])' bash "$0" "$@"
    fi
    unset _rgiwm_ign
fi

# shellcheck shell=bash
# The one environment file of rgiwm. Source it (never execute it), from any directory:
#     source scripts/env.sh
# Every script of the project sources it; a user sources it to run a node by hand.
# It
#   - sets RGIWM_ROOT (the checkout) and activates its .venv,
#   - sources ros_ws/install/setup.bash if the workspace has been built (scripts/setup.sh),
#     and puts every package's executables (install/<pkg>/lib/<pkg>/) on PATH,
#   - sets RMW_IMPLEMENTATION=rmw_fastrtps_cpp and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
#     (DDS discovery by unicast to 127.0.0.1 only: see docs/setup.md, "Why loopback"),
#   - sets ROS_DOMAIN_ID=42 unless it is already exported (0..101),
#   - unsets what could widen DDS beyond loopback (ROS_STATIC_PEERS, ROS_DISCOVERY_SERVER,
#     Fast DDS profile files, the deprecated ROS_LOCALHOST_ONLY), saying so on stderr.
# Safe under `set -u` and `set -e`. Returns 1 (without exiting the shell) when .venv is missing.
# RGIWM_ENV_SKIP_WORKSPACE=1 skips ros_ws/install (scripts/setup.sh uses it before building).

if [ "${BASH_SOURCE[0]}" = "${0}" ]; then
    echo "scripts/env.sh sets variables in the calling shell: source it (source scripts/env.sh)" >&2
    exit 2
fi

_rgiwm_env_main() {
    local root venv old_root var entry kept had_u
    local -a parts
    root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd) || return 1
    venv=$root/.venv
    if [ ! -x "$venv/bin/python" ]; then
        echo "scripts/env.sh: $venv is missing: run scripts/setup.sh first" >&2
        return 1
    fi

    # Another checkout's environment in this shell: drop its paths first, so that its venv,
    # its install space and its ROS libraries cannot shadow ours.
    old_root=${RGIWM_ROOT:-}
    if [ -n "$old_root" ] && [ "$old_root" != "$root" ]; then
        for var in PATH LD_LIBRARY_PATH PYTHONPATH AMENT_PREFIX_PATH CMAKE_PREFIX_PATH COLCON_PREFIX_PATH; do
            kept=
            IFS=: read -r -a parts <<<"${!var:-}"
            for entry in "${parts[@]}"; do
                case $entry in "$old_root"|"$old_root"/*|'') ;; *) kept=${kept:+$kept:}$entry ;; esac
            done
            if [ -n "$kept" ]; then export "$var=$kept"; else unset "$var"; fi
        done
    fi
    export RGIWM_ROOT=$root

    # The venv, activated by hand (equivalent to bin/activate, but idempotent and set -u safe;
    # the prompt is left alone).
    export VIRTUAL_ENV=$venv
    case ":${PATH:-}:" in
        *":$venv/bin:"*) ;;
        *) export PATH=$venv/bin${PATH:+:$PATH} ;;
    esac
    unset PYTHONHOME
    # The wheels' bootstrapper (.pth) re-executes python once with LD_LIBRARY_PATH set to the
    # venv's ROS libraries and marks that in _ROS_WHEELS_BOOTSTRAP_COMPLETE; a mark inherited
    # from another venv would skip that step for ours.
    case ":${LD_LIBRARY_PATH:-}:" in
        *":$venv/lib:"*) ;;
        *) unset _ROS_WHEELS_BOOTSTRAP_COMPLETE ;;
    esac

    # ament_index lookups (message type support, rmw) must find the venv's packages.
    case ":${AMENT_PREFIX_PATH:-}:" in
        *":$venv:"*) ;;
        *) export AMENT_PREFIX_PATH=${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$venv ;;
    esac

    # The workspace, if built. colcon's and ament's setup files read unset variables.
    if [ "${RGIWM_ENV_SKIP_WORKSPACE:-0}" != 1 ] && [ -f "$root/ros_ws/install/setup.bash" ]; then
        had_u=0
        case $- in *u*) had_u=1; set +u ;; esac
        # shellcheck disable=SC1091
        source "$root/ros_ws/install/setup.bash"
        if [ "$had_u" = 1 ]; then set -u; fi
        # There is no `ros2 run` among the wheels: put each package's executables
        # (install/<pkg>/lib/<pkg>/, e.g. sim_node, report, sweep) on PATH instead.
        for entry in "$root"/ros_ws/install/*/lib/*/; do
            entry=${entry%/}
            [ -d "$entry" ] && [ "$(basename "$entry")" = "$(basename "$(dirname "$(dirname "$entry")")")" ] || continue
            case ":$PATH:" in
                *":$entry:"*) ;;
                *) export PATH=$entry:$PATH ;;
            esac
        done
    elif [ "${RGIWM_ENV_SKIP_WORKSPACE:-0}" != 1 ]; then
        echo "scripts/env.sh: ros_ws is not built yet (no ros_ws/install/setup.bash): run scripts/setup.sh" >&2
    fi

    # ROS 2 middleware: Fast DDS, discovery on this machine's loopback only.
    export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    for var in ROS_STATIC_PEERS ROS_DISCOVERY_SERVER FASTRTPS_DEFAULT_PROFILES_FILE \
               FASTDDS_DEFAULT_PROFILES_FILE ROS_LOCALHOST_ONLY; do
        if [ -n "${!var+x}" ]; then
            echo "scripts/env.sh: unsetting $var=${!var} (rgiwm keeps DDS on loopback)" >&2
            unset "$var"
        fi
    done
    export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-42}
    case $ROS_DOMAIN_ID in
        ''|*[!0-9]*)
            echo "scripts/env.sh: ROS_DOMAIN_ID='$ROS_DOMAIN_ID' is not an integer 0..101" >&2
            return 1 ;;
    esac
    if [ "$ROS_DOMAIN_ID" -gt 101 ]; then
        echo "scripts/env.sh: ROS_DOMAIN_ID=$ROS_DOMAIN_ID is outside 0..101 (ROS 2's safe range on Linux)" >&2
        return 1
    fi
    return 0
}
# The status of this file is the status of the set-up (1: see the message on stderr).
if _rgiwm_env_main; then unset -f _rgiwm_env_main; true; else unset -f _rgiwm_env_main; false; fi

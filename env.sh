# Source me: `source env.sh` after `make setup`.
# Gives a shell with the ROS 2 Jazzy environment (the PyPI wheels in .venv, or a sourced system
# Jazzy), the ros_ws overlay, and every gr-* command on PATH. Network settings are left as they
# are: set ROS_AUTOMATIC_DISCOVERY_RANGE yourself (see README, "Networking").
_gr_root=$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)
if [ ! -f "$_gr_root/.venv/.gr-deps-stamp" ] || [ ! -f "$_gr_root/ros_ws/install/local_setup.bash" ]; then
    echo "env.sh: run 'make setup' in $_gr_root first" >&2
    return 1 2>/dev/null || exit 1
fi
if [ "$(cat "$_gr_root/.venv/.gr-ros-mode")" = system ] && [ "${ROS_DISTRO:-}" != jazzy ]; then
    # shellcheck disable=SC1091
    source /opt/ros/jazzy/setup.bash
fi
# shellcheck disable=SC1091
source "$_gr_root/.venv/bin/activate"
if [ "$(cat "$_gr_root/.venv/.gr-ros-mode")" = pip ]; then
    case ":${AMENT_PREFIX_PATH:-}:" in
        *":$VIRTUAL_ENV:"*) ;;
        *) export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
    esac
fi
# shellcheck disable=SC1091
source "$_gr_root/ros_ws/install/local_setup.bash"
case ":$PATH:" in
    *":$_gr_root/.bin:"*) ;;
    *) export PATH="$_gr_root/.bin:$PATH" ;;
esac
# Fast DDS over UDP, not shared memory: with SHM a SIGKILLed node stalls every reliable write
# to it for about a second until Fast DDS drops the dead reader, so a crashed recorder or tilt
# filter delayed the controller's stop by 1-3 s (tests/test_fault_recovery.py). Set your own
# value before sourcing to override (e.g. DEFAULT for SHM + UDP). Measured: under
# ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps picks its own transports and this has no
# effect (shared memory stays on); see docs/closed_loop.md.
export FASTDDS_BUILTIN_TRANSPORTS="${FASTDDS_BUILTIN_TRANSPORTS:-UDPv4}"
export GR_ROBOT_ROOT="$_gr_root"
unset _gr_root

# shellcheck shell=bash
# Environment for running minebl_ros against the repo-local ROS 2 Jazzy venv.
#
#   source scripts/env.sh        # from bash, any cwd
#
# What it does (idempotent, safe under `set -u`):
#  * activates .venv (PATH, VIRTUAL_ENV) - override with MINEBL_VENV=/path;
#  * exports LD_LIBRARY_PATH (venv lib/ + site-packages/ros_*.libs) and
#    _ROS_WHEELS_BOOTSTRAP_COMPLETE=1.  The wheels install
#    site-packages/ros_wheels_bootstrapper.pth which, when that guard variable
#    is unset, computes the same LD_LIBRARY_PATH and os.execve()s the
#    interpreter once more; setting both here means every python process
#    (and everything it spawns with the inherited environment) starts once;
#  * AMENT_PREFIX_PATH=<venv> (ament index of the wheels: CMake typesupport
#    discovery, rmw/rosidl lookup at run time);
#  * sources install/setup.bash when the workspace has been built
#    (minebl_msgs + minebl_ros on AMENT_PREFIX_PATH/PYTHONPATH/LD_LIBRARY_PATH),
#    unless MINEBL_ENV_NO_INSTALL is set (the colcon build recipe does that),
#    and puts the package's executables on PATH (install/minebl_ros/lib/minebl_ros:
#    the `minebl` console script and the four nodes), so `minebl ...` runs as typed;
#  * ROS_AUTOMATIC_DISCOVERY_RANGE defaults to LOCALHOST.
# Without a venv but with an apt-installed Jazzy it sources /opt/ros/jazzy instead.

_minebl_env_main() {
  local here root venv sp d
  here="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd -P)"
  root="${MINEBL_ROOT:-$(dirname "$here")}"
  venv="${MINEBL_VENV:-$root/.venv}"

  _minebl_prepend() { # var dir: prepend dir to colon list var unless present
    local cur="${!1:-}"
    case ":$cur:" in
      *":$2:"*) ;;
      *) printf -v "$1" '%s' "$2${cur:+:$cur}" ;;
    esac
    export "${1?}"
  }

  if [ -x "$venv/bin/python3" ]; then
    export VIRTUAL_ENV="$venv"
    _minebl_prepend PATH "$venv/bin"
    for sp in "$venv"/lib/python3.*/site-packages; do
      [ -d "$sp" ] || continue
      for d in "$sp"/ros_*.libs; do
        [ -d "$d" ] && _minebl_prepend LD_LIBRARY_PATH "$d"
      done
    done
    _minebl_prepend LD_LIBRARY_PATH "$venv/lib"
    export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
    _minebl_prepend AMENT_PREFIX_PATH "$venv"
  elif [ -f /opt/ros/jazzy/setup.bash ]; then
    # shellcheck disable=SC1091
    . /opt/ros/jazzy/setup.bash
  else
    echo "scripts/env.sh: no venv at $venv (run 'make venv') and no /opt/ros/jazzy" >&2
    return 1
  fi

  if [ -f "$root/install/setup.bash" ] && [ -z "${MINEBL_ENV_NO_INSTALL:-}" ]; then
    # colcon's setup files reference unset variables; relax nounset meanwhile.
    case $- in *u*) set +u; . "$root/install/setup.bash"; set -u ;; *) . "$root/install/setup.bash" ;; esac
    if [ -d "$root/install/minebl_ros/lib/minebl_ros" ]; then
      _minebl_prepend PATH "$root/install/minebl_ros/lib/minebl_ros"
    fi
  fi

  export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
  unset -f _minebl_prepend
}

_minebl_env_main "$@"
_minebl_env_rc=$?
unset -f _minebl_env_main
# shellcheck disable=SC2317
return "$_minebl_env_rc" 2>/dev/null || exit "$_minebl_env_rc"

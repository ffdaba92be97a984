# Sourced by scripts/run and scripts/test: creates (or reuses) .venv with everything the suite needs.
# Where a ROS 2 Jazzy install is sourced (ROS_DISTRO=jazzy and its rclpy importable), the venv
# sees the system packages and the registry's ROS wheels are not installed.
set -euo pipefail
HEXAPOD_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$HEXAPOD_ROOT/.venv"
PY="${PYTHON:-python3}"

system_jazzy=0
if [ "${ROS_DISTRO:-}" = "jazzy" ] && "$PY" -c "import rclpy" >/dev/null 2>&1; then
  system_jazzy=1
fi

if [ ! -x "$VENV/bin/python" ]; then
  if [ "$system_jazzy" = 1 ]; then
    "$PY" -m venv --system-site-packages "$VENV"
  else
    "$PY" -m venv "$VENV"
  fi
fi

# Reinstall only when the requirements or the packaging change (a stamp of their hash).
stamp="$VENV/.hexapod-stamp"
want="$(cat "$HEXAPOD_ROOT/requirements.txt" "$HEXAPOD_ROOT/requirements-ros.txt" "$HEXAPOD_ROOT/requirements-nodeps.txt" \
        "$HEXAPOD_ROOT"/src/*/setup.py "$HEXAPOD_ROOT"/src/*/setup.cfg | sha256sum | cut -c1-16)-$system_jazzy"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "[hexapod_ros] installing into $VENV" >&2
  "$VENV/bin/python" -m pip install -q --upgrade pip "setuptools>=68" wheel >/dev/null
  "$VENV/bin/python" -m pip install -q -r "$HEXAPOD_ROOT/requirements.txt"
  "$VENV/bin/python" -m pip install -q --no-deps -r "$HEXAPOD_ROOT/requirements-nodeps.txt"
  if [ "$system_jazzy" = 0 ]; then
    "$VENV/bin/python" -m pip install -q -r "$HEXAPOD_ROOT/requirements-ros.txt"
  fi
  "$VENV/bin/python" -m pip install -q --no-deps --no-build-isolation \
    -e "$HEXAPOD_ROOT/src/hexapod_msgs_py" -e "$HEXAPOD_ROOT/src/hexapod_ros"
  echo "$want" > "$stamp"
fi

# A Ctrl-C while the interpreter itself starts (site-packages' .pth hooks, the ROS wheels'
# bootstrapper: up to 0.7 s on a loaded machine) is one line and exit 130 for hexapod-ros, not
# Python's KeyboardInterrupt traceback: a hook that runs before every other one installs the
# handler hexapod_ros.cli.main takes over once it loads (only for hexapod-ros' own command line).
# The ROS wheels' bootstrapper re-executes the interpreter: a signal caught just before its exec
# would be lost (a bringup sent SIGINT then ran on), so the hook blocks SIGINT/SIGTERM until the
# re-executed interpreter's hook unblocks them (pending signals survive an exec)
site_dir="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
cp "$HEXAPOD_ROOT/scripts/00_hexapod_ros_interrupt.pth" "$site_dir/"

# DDS stays on loopback, always; each run gets its own domain unless one is given.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 100) + 1 ))}"
export PATH="$VENV/bin:$PATH"

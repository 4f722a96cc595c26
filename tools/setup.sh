#!/usr/bin/env bash
# make setup: everything this package needs, installed once, idempotent.
#
#  1. ROS 1: an existing ROS Noetic (/opt/ros/noetic) is used as it is; otherwise
#     Debian's own ROS 1 packages (ros_comm 1.15) are installed with apt-get (sudo when
#     not root).  Nothing is installed when everything is already there.
#  2. A venv on /usr/bin/python3 with the system site packages (so it sees rospy),
#     holding the pinned PyPI packages of requirements.txt, requirements-nodeps.txt
#     (gtsam, without its declared dependencies) and xacro when the system has none.
#  3. A catkin workspace in .build/ws whose src/ links this repository, built with
#     catkin_make under the venv's python.
#  3b. When the venv's python is not 3.8 and a Python 3.8 exists (pyenv's, or python3.8
#     on PATH; PYTHON38=/path/to/python3.8 chooses one): a second venv .build/venv38
#     (no system site packages: it cannot load the system's ROS) with the same pinned
#     packages, in which `make test` runs the tests that need no ROS again - the promise
#     that the core runs on ROS Noetic's Python 3.8 (docs/noetic.md).
#  4. .build/env.sh, which every make target sources: ROS, workspace, venv first on PATH,
#     and ROS_IP=127.0.0.1 unless ROS_IP or ROS_HOSTNAME is set (nodes on loopback only).
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
BUILD="$ROOT/.build"
VENV="$BUILD/venv"
WS="$BUILD/ws"
PKG=ndt2d_mapping
mkdir -p "$BUILD"

say() { printf '\033[1m[setup]\033[0m %s\n' "$*"; }
die() { printf '\033[1;31m[setup] error:\033[0m %s\n' "$*" >&2; exit 1; }

as_root() {
  if [ "$(id -u)" = 0 ]; then "$@"
  elif command -v sudo >/dev/null 2>&1; then sudo "$@"
  else die "need root to run: $* (no sudo found); run it as root, then make setup again"
  fi
}

# Names of Debian's ROS 1 packages this package needs (Debian 12 'bookworm').
DEBIAN_PKGS="ros-core python3-rospy python3-roslaunch python3-rostest python3-rosbag
  python3-tf2-ros python3-tf2-msgs python3-std-msgs python3-std-srvs python3-sensor-msgs
  python3-nav-msgs python3-geometry-msgs python3-visualization-msgs python3-diagnostic-msgs
  python3-rosgraph-msgs python3-rostopic python3-rosservice python3-rosnode python3-rosparam
  ros-std-srvs ros-sensor-msgs ros-nav-msgs ros-geometry-msgs ros-visualization-msgs
  ros-robot-state-publisher catkin librostest-dev ros-message-generation ros-message-runtime python3-genpy
  python3-venv python3-dev python3-yaml python3-setuptools python3-tk cmake g++"
# The same for ROS Noetic on Ubuntu 20.04.
NOETIC_PKGS="ros-noetic-ros-base ros-noetic-robot-state-publisher ros-noetic-tf2-ros
  ros-noetic-rostest ros-noetic-visualization-msgs ros-noetic-nav-msgs ros-noetic-sensor-msgs
  ros-noetic-std-srvs ros-noetic-diagnostic-msgs ros-noetic-rosbag ros-noetic-xacro
  ros-noetic-message-generation ros-noetic-message-runtime
  python3-venv python3-dev python3-tk"

missing_dpkg() {  # prints the packages of "$@" that dpkg does not have installed
  local p
  for p in "$@"; do
    dpkg-query -W -f='${Status}\n' "$p" 2>/dev/null | grep -q '^install ok installed' || printf '%s ' "$p"
  done
}

apt_install() {
  say "installing with apt-get: $*"
  as_root env DEBIAN_FRONTEND=noninteractive apt-get update -q
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "$@"
}

# ---------------------------------------------------------------- 1. ROS 1
ROS_SETUP=""
if [ -f /opt/ros/noetic/setup.bash ]; then
  ROS_SETUP=/opt/ros/noetic/setup.bash
  say "using the existing ROS Noetic in /opt/ros/noetic"
  # shellcheck disable=SC2086
  miss=$(missing_dpkg $NOETIC_PKGS)
  [ -z "$miss" ] || apt_install $miss
elif command -v dpkg-query >/dev/null 2>&1 && [ -f /etc/debian_version ]; then
  # shellcheck disable=SC2086
  miss=$(missing_dpkg $DEBIAN_PKGS)
  if [ -n "$miss" ]; then
    apt_install $miss
  else
    say "Debian's ROS 1 packages are installed"
  fi
else
  die "no ROS 1 found: install ROS Noetic (/opt/ros/noetic) or use Debian 12, then make setup again"
fi
/usr/bin/python3 -c 'import rospy, roslaunch, tf2_ros, rosbag' 2>/dev/null || [ -n "$ROS_SETUP" ] \
  || die "/usr/bin/python3 cannot import rospy/roslaunch/tf2_ros/rosbag after installing ROS"

# ---------------------------------------------------------------- 2. venv
stamp_of() { cat "$@" 2>/dev/null | sha1sum | cut -c1-16; }
REQ_STAMP=$(stamp_of "$ROOT/requirements.txt" "$ROOT/requirements-nodeps.txt")
if [ ! -x "$VENV/bin/python" ]; then
  say "creating the venv $VENV on /usr/bin/python3 (with system site packages)"
  /usr/bin/python3 -m venv --system-site-packages "$VENV"
fi
if [ "$(cat "$VENV/.requirements-stamp" 2>/dev/null)" != "$REQ_STAMP" ]; then
  say "installing the pinned PyPI packages (requirements.txt)"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check -r "$ROOT/requirements.txt" 2> >(grep -v "is ignored: it is neither" >&2)
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps -r "$ROOT/requirements-nodeps.txt" 2> >(grep -v "is ignored: it is neither" >&2)
  "$VENV/bin/python" -c 'import gtsam; gtsam.Pose2(0, 0, 0)' || die "gtsam does not import in the venv (see requirements-nodeps.txt)"
  # xacro: ROS Noetic ships a ROS 1 xacro; Debian has none, so PyPI's is used.  The
  # robot description uses relative includes only, so both flavours read it.
  if ! ( [ -n "$ROS_SETUP" ] && . "$ROS_SETUP" && "$VENV/bin/python" -c 'import xacro' ) 2>/dev/null; then
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check 'xacro==2.1.1'
  fi
  echo "$REQ_STAMP" > "$VENV/.requirements-stamp"
else
  say "venv up to date"
fi

# ---------------------------------------------------------------- 3. catkin workspace
mkdir -p "$WS/src"
ln -sfn "$ROOT" "$WS/src/$PKG"
WS_STAMP=$(stamp_of "$ROOT/CMakeLists.txt" "$ROOT/package.xml" "$ROOT/setup.py" "$ROOT"/srv/*.srv; ls "$ROOT/scripts" "$ROOT/tests")
if [ "$(cat "$WS/.build-stamp" 2>/dev/null)" != "$WS_STAMP" ] || [ ! -f "$WS/devel/setup.bash" ]; then
  say "building the catkin workspace $WS"
  (
    set +u
    [ -z "$ROS_SETUP" ] || . "$ROS_SETUP"
    export PATH="$VENV/bin:$PATH"
    cd "$WS"
    catkin_make -DPYTHON_EXECUTABLE="$VENV/bin/python" -DCATKIN_ENABLE_TESTING=ON > "$BUILD/catkin_make.log" 2>&1 \
      || { tail -n 40 "$BUILD/catkin_make.log" >&2; exit 1; }
  ) || die "catkin_make failed (full log: $BUILD/catkin_make.log)"
  echo "$WS_STAMP" > "$WS/.build-stamp"
else
  say "catkin workspace up to date"
fi

# ---------------------------------------------------------------- 3b. Python 3.8 venv
VENV38="$BUILD/venv38"
python38_candidates() {  # one path a line, best first; each is tried by find_python38
  [ -z "${PYTHON38:-}" ] || echo "$PYTHON38"
  command -v python3.8 2>/dev/null || true          # may be a pyenv shim with no 3.8 selected
  local root
  for root in "$(pyenv root 2>/dev/null || true)" "${PYENV_ROOT:-}" "$HOME/.pyenv"; do
    [ -z "$root" ] || { ls -d "$root"/versions/3.8*/bin/python3.8 2>/dev/null || true; } | sort -rV
  done
  echo /usr/bin/python3.8
}
find_python38() {  # the first candidate that runs, is 3.8 and can make a venv
  local candidate
  while read -r candidate; do
    [ -n "$candidate" ] && [ -x "$candidate" ] || continue
    if "$candidate" -c 'import sys, ensurepip, venv; sys.exit(sys.version_info[:2] != (3, 8))' 2>/dev/null; then
      echo "$candidate"; return 0
    fi
  done < <(python38_candidates)
  return 1
}
if "$VENV/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 8))'; then
  say "the venv's python is 3.8 already (Noetic): no second venv for Python 3.8"
elif ! PY38=$(find_python38); then
  say "no Python 3.8 found (pyenv's, python3.8 on PATH, or PYTHON38=...): make test runs the main suite only"
else
  PY38_STAMP=$(stamp_of "$ROOT/requirements.txt" "$ROOT/requirements-nodeps.txt"; "$PY38" -VV; echo "$PY38")
  if [ ! -x "$VENV38/bin/python" ] || [ "$(cat "$VENV38/.requirements-stamp" 2>/dev/null)" != "$PY38_STAMP" ]; then
    say "creating the Python 3.8 venv $VENV38 on $PY38 (no system site packages) with the pinned packages"
    rm -rf "$VENV38"
    "$PY38" -m venv "$VENV38"
    pip38() { "$VENV38/bin/python" -m pip install -q --disable-pip-version-check "$@" 2> >(grep -v "is ignored: it is neither" >&2); }
    pip38 -r "$ROOT/requirements.txt"
    pip38 --no-deps -r "$ROOT/requirements-nodeps.txt"
    pip38 'xacro==2.1.1' 'PyYAML==6.0.2'         # no ROS here: PyPI's xacro (as on Debian) and YAML
    # The package from this checkout, as the catkin devel space gives it to the main venv.
    "$VENV38/bin/python" -c 'import site, sys; open(site.getsitepackages()[0] + "/ndt2d_mapping_src.pth", "w").write(sys.argv[1] + "\n")' "$ROOT/src"
    check=$("$VENV38/bin/python" -c 'import gtsam, pybullet, ndt2d_mapping; gtsam.Pose2(0, 0, 0)' 2>&1) \
      || die "the Python 3.8 venv $VENV38 cannot import gtsam, pybullet and ndt2d_mapping: $check"
    echo "$PY38_STAMP" > "$VENV38/.requirements-stamp"
  else
    say "Python 3.8 venv up to date ($PY38)"
  fi
fi

# ---------------------------------------------------------------- 4. environment
cat > "$BUILD/env.sh" <<ENV
# Generated by tools/setup.sh: source it to use ndt2d_mapping from this checkout.
set +u
${ROS_SETUP:+. $ROS_SETUP}
. "$WS/devel/setup.bash"
export PATH="$ROOT/scripts:$VENV/bin:\$PATH"   # the package's commands, then the venv's python
export ROS_HOME="\${ROS_HOME:-$BUILD/ros_home}"
export PYTHONDONTWRITEBYTECODE=1
# ROS 1 has no authentication: without ROS_IP or ROS_HOSTNAME every node (and roscore)
# listens on all interfaces.  Loopback only, unless you chose an address (README, Security).
if [ -z "\${ROS_IP:-}" ] && [ -z "\${ROS_HOSTNAME:-}" ]; then export ROS_IP=127.0.0.1; fi
ENV
say "ready: source .build/env.sh to use the package from a shell"

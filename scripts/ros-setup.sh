#!/usr/bin/env bash
# ROS 1 for the bench bridge and its tests (tdcr/plant/bench.py, tests/test_bench_ros.py).
#
# 1. Installs Debian's ROS 1 packages (roscore, rospy and the standard messages) when any is
#    missing: apt-get as root, or through sudo.
# 2. Makes ONLY the ROS modules importable from the virtualenv given as $1 (default .venv):
#    a folder of symlinks to them, put on the venv's path by a .pth file. The .pth line is
#    appended to sys.path after site-packages, and the folder holds no other module, so
#    Debian's numpy, yaml etc. can never shadow the venv's pinned packages.
set -euo pipefail
VENV="${1:-.venv}"
PACKAGES="ros-core python3-rospy python3-std-msgs python3-std-srvs python3-geometry-msgs python3-sensor-msgs"
# Top-level modules rospy and the messages import (measured with Debian's python3); their own
# pure-Python dependencies (PyYAML, pyparsing, python-dateutil) come pinned from the "bench" extra.
MODULES="rospy rosgraph catkin rosgraph_msgs roslib rospkg catkin_pkg genpy genmsg roscpp std_msgs std_srvs geometry_msgs sensor_msgs"
DIST=/usr/lib/python3/dist-packages

missing=""
for package in $PACKAGES; do
    dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || missing="$missing $package"
done
if [ -n "$missing" ]; then
    echo "ros-setup: installing Debian packages:$missing"
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends -qq $missing
fi

LINKS="$(cd "$VENV" && pwd -P)/ros-python"
mkdir -p "$LINKS"
for module in $MODULES; do
    [ -e "$DIST/$module" ] || { echo "ros-setup: $DIST/$module is missing (Debian package not installed?)" >&2; exit 1; }
    ln -sfn "$DIST/$module" "$LINKS/$module"
done
SITE="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
echo "$LINKS" > "$SITE/tdcr-ros.pth"
"$VENV/bin/python" - <<'PY'
from tdcr.plant.bench_wire import use_ros

use_ros(1)  # ROS 2's packages of the same names (scripts/ros2-setup.sh) come first otherwise
import numpy, rospy, std_srvs.srv, geometry_msgs.msg, sensor_msgs.msg  # noqa: F401
assert "/usr/lib/python3/dist-packages" not in numpy.__file__, numpy.__file__
print(f"ros-setup: rospy {rospy.__file__} importable; numpy {numpy.__version__} from the venv")
PY

#!/usr/bin/env bash
# Idempotent set-up: the virtual environment with the pinned dependencies, then the colcon build.
# Called by `make setup`; safe to call directly. Work is skipped when its stamp is newer than
# every input, so a second run takes seconds.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
# One set-up at a time per checkout (parallel `make test` runs share the venv and the build).
exec 9>"$root/.gr-setup.lock"
flock 9
venv=.venv
python=${PYTHON:-python3.11}

# Which ROS: a sourced system Jazzy (apt, Python 3.12) or the PyPI wheels in the venv.
if [ "${ROS_DISTRO:-}" = jazzy ] && python3 -c 'import rclpy' >/dev/null 2>&1; then
    mode=system
    python=python3
else
    mode=pip
fi

deps_stamp=$venv/.gr-deps-stamp
need_deps=0
if [ ! -f "$deps_stamp" ] || [ "$(cat "$venv/.gr-ros-mode" 2>/dev/null)" != "$mode" ]; then
    need_deps=1
else
    for f in requirements/*.txt constraints.txt; do
        [ "$f" -nt "$deps_stamp" ] && need_deps=1
    done
fi

if [ "$need_deps" = 1 ]; then
    if ! command -v "$python" >/dev/null 2>&1; then
        echo "setup: $python not found; the PyPI ROS 2 Jazzy wheels need CPython 3.11" \
             "(or source /opt/ros/jazzy/setup.bash first to use a system Jazzy)" >&2
        exit 1
    fi
    echo "setup: creating $venv ($mode ROS) with $($python --version 2>&1)"
    rm -rf "$venv"
    if [ "$mode" = system ]; then
        "$python" -m venv --system-site-packages "$venv"
    else
        "$python" -m venv "$venv"
    fi
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade 'pip==26.3'
    # system Jazzy: rosdep has installed the keyed dependencies (README); the rest from pip
    reqs=(-r requirements/system-jazzy.txt -r requirements/dev.txt)
    [ "$mode" = pip ] && reqs=(-r requirements/ros.txt -r requirements/python.txt)
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
        "${reqs[@]}" -c constraints.txt
    echo "$mode" > "$venv/.gr-ros-mode"
    touch "$deps_stamp"
fi

# colcon build, redone only when a package's build inputs changed (Python sources are linked by
# --symlink-install and need no rebuild).
build_stamp=ros_ws/install/.gr-build-stamp
need_build=0
if [ ! -f "$build_stamp" ] || [ "$deps_stamp" -nt "$build_stamp" ]; then
    need_build=1
elif [ -n "$(find src config -newer "$build_stamp" \( -name setup.py -o -name setup.cfg \
        -o -name package.xml -o -path '*/resource/*' -o -path '*/launch/*' -o -path '*/config/*' \
        \) -print -quit)" ]; then
    need_build=1
elif [ -n "$(find src config \( -path '*/launch' -o -path '*/config' -o -path 'config' \) \
        -type d -newer "$build_stamp" -print -quit)" ]; then
    need_build=1  # a config or launch file was removed or renamed
fi

if [ "$need_build" = 1 ]; then
    echo 'setup: colcon build --symlink-install (ros_ws)'
    # The stamp takes the time the build STARTED: a file added during the build is newer than
    # it, so the next set-up installs it.
    touch "$venv/.gr-build-start"
    (
        # shellcheck disable=SC1091
        source "$venv/bin/activate"
        if [ "$mode" = pip ]; then
            export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
        fi
        cd ros_ws
        build() {
            colcon --log-base log build --symlink-install --event-handlers console_cohesion- \
                summary+ > build.log 2>&1
        }
        if ! build; then
            # Stale links from a renamed or removed data file make an incremental
            # --symlink-install fail with 'File exists': rebuild from scratch once.
            echo 'setup: incremental build failed; clean rebuild'
            rm -rf build install log
            build || { cat build.log >&2; exit 1; }
        fi
        tail -n 3 build.log
        rm -f build.log
    )
    mv "$venv/.gr-build-start" "$build_stamp"
fi

# Command-line tools by name: .bin/ links every gr-* console script of the overlay.
rm -rf .bin && mkdir -p .bin
for script in ros_ws/install/*/lib/*/gr-*; do
    [ -e "$script" ] && ln -sfn "$root/$script" ".bin/$(basename "$script")"
done
echo "setup: ready ($mode ROS). Use: source env.sh"

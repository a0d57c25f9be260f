#!/usr/bin/env bash
# CI step after scripts/test.sh: build and test this package as a ROS 2 user does, with colcon, in
# a fresh workspace (a temporary directory) on top of the project's venv (ROS 2 Jazzy from PyPI
# wheels). colcon-common-extensions and ament_flake8's flake8 plugins come from PyPI into a
# separate venv layered on .venv, so .venv itself is left as it is.
#
#   scripts/colcon_test.sh [PYTEST_ARGS ...]     (default: the whole suite)
#
# Fails when the build writes to stderr (colcon's "had stderr output"), or when a test fails.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/bootstrap.sh"
. "$root/scripts/ros_env.sh"
# a sandbox setting that makes setuptools warn "byte-compiling is disabled" on stderr
unset PYTHONDONTWRITEBYTECODE

tmp="$(mktemp -d -t pwl-colcon.XXXXXX)"
trap 'rm -rf "$tmp"' EXIT
base_site="$("$root/.venv/bin/python" -c 'import sysconfig; print(sysconfig.get_path("purelib"))')"
"$root/.venv/bin/python" -m venv --without-pip "$tmp/venv"     # pip: the project venv's
site="$("$tmp/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_path("purelib"))')"
# addsitedir, not a bare path: the ROS wheels' own .pth (library preloading) must run too
echo "import site; site.addsitedir('$base_site')" > "$site/pwl_project_venv.pth"
# the plugins rosdep brings with ament_flake8 on a Jazzy install: test_flake8 must stay clean
"$tmp/venv/bin/python" -m pip install -q --disable-pip-version-check colcon-common-extensions \
  flake8-builtins flake8-comprehensions flake8-docstrings flake8-import-order flake8-quotes \
  > "$tmp/pip.log" 2>&1 || { tail -n 30 "$tmp/pip.log" >&2; exit 1; }
export PATH="$tmp/venv/bin:$PATH"
# what sourcing a ROS install provides: the ROS wheels' libraries (as the project venv's python
# finds them) and its ament prefix (message definitions, the ament index)
LD_LIBRARY_PATH="$("$root/.venv/bin/python" -c 'import os; print(os.environ.get("LD_LIBRARY_PATH", ""))')"
export LD_LIBRARY_PATH
export AMENT_PREFIX_PATH="$root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"

# the workspace: src/pwl_identifier holds the repository's files (tracked and new, not ignored)
mkdir -p "$tmp/ws/src/pwl_identifier"
if git -C "$root" rev-parse --git-dir >/dev/null 2>&1; then
  (cd "$root" && git ls-files -z --cached --others --exclude-standard \
     | xargs -0 cp --parents -t "$tmp/ws/src/pwl_identifier" 2>/dev/null || true)
else
  (cd "$root" && tar --exclude=.venv --exclude=build --exclude=install --exclude=log -cf - .) \
    | tar -C "$tmp/ws/src/pwl_identifier" -xf -
fi
cd "$tmp/ws"
start=$SECONDS
colcon build --event-handlers console_cohesion+ 2>&1 | tee "$tmp/build.log"
if grep -q 'had stderr output' "$tmp/build.log"; then
  echo "colcon_test: colcon build wrote to stderr (see above)" >&2
  exit 1
fi
if [ "$#" -gt 0 ]; then
  colcon test --event-handlers console_direct- --pytest-args "$@"
else
  colcon test --event-handlers console_direct-
fi
colcon test-result --verbose
echo "colcon_test: build and test green in $((SECONDS - start)) s"

#!/usr/bin/env bash
# Quick start, command 1: set up what is missing, then run the live demo
# (simulator node + identifier node on a local ROS graph, SDOF then 3DOF paper cases).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/bootstrap.sh"
. "$root/scripts/ros_env.sh"
exec "$root/.venv/bin/python" -m pwl_identifier.cli.demo "$@"

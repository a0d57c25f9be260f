# Sourced by the project's scripts: confine DDS to loopback and pick a domain id of our own.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
unset ROS_LOCALHOST_ONLY
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  # 1..100: a per-process id, so that concurrent runs on one machine do not see each other.
  export ROS_DOMAIN_ID=$(( ($$ % 100) + 1 ))
fi

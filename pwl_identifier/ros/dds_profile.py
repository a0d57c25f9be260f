"""Fast DDS writer settings for the nodes that publish samples (the simulator, the player).

A reliable Fast DDS writer announces what it has sent with a heartbeat every 3 s by default; a
reader asks for a lost message again only after a heartbeat. On a lossy link (between hosts) a
lost sample message is then repaired after up to 3 s, or never when the writer's keep-last
history has moved on (measured between two network namespaces at 5 % packet loss and 20 ms
delay: 18 of 19 windows, 110 samples dropped per run with the default heartbeat; 19 of 19
windows, none dropped with 5 ms). A 5 ms heartbeat repairs within a few milliseconds and lets
``pwl_bag play --fast`` learn promptly that a reader has taken a message.

The profile is applied only with Fast DDS (``RMW_IMPLEMENTATION`` unset or ``rmw_fastrtps*``)
and only when the user has not chosen a profile file of their own
(``FASTRTPS_DEFAULT_PROFILES_FILE`` / ``FASTDDS_DEFAULT_PROFILES_FILE``), which then wins.
"""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager

__all__ = ['HEARTBEAT_PERIOD_NS', 'writer_heartbeat_profile']

HEARTBEAT_PERIOD_NS = 5_000_000
"""Heartbeat period of the sample writers, ns."""

_PROFILE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <publisher profile_name="pwl_sample_writer" is_default_profile="true">
    <times><heartbeatPeriod><sec>0</sec><nanosec>{ns}</nanosec></heartbeatPeriod></times>
  </publisher>
</profiles>
"""

_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'


@contextmanager
def writer_heartbeat_profile(period_ns: int = HEARTBEAT_PERIOD_NS):
    """Within the block, Fast DDS writers created by this process send a heartbeat every
    ``period_ns`` (set before ``rclpy.init``); yields the profile's path, or ``None`` when the
    profile does not apply (another RMW, or the user's own profile file)."""
    rmw = os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    if not rmw.startswith('rmw_fastrtps') or os.environ.get(_ENV) \
            or os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        yield None
        return
    fd, path = tempfile.mkstemp(prefix='pwl_writer_', suffix='.xml')
    with os.fdopen(fd, 'w') as f:
        f.write(_PROFILE_XML.format(ns=int(period_ns)))
    os.environ[_ENV] = path
    try:
        yield path
    finally:
        os.environ.pop(_ENV, None)
        try:
            os.unlink(path)
        except OSError:
            pass

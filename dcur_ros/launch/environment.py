"""The environment every process that dcur-ros starts gets (no rclpy here).

DDS discovery stays on this machine unless the user chose otherwise, and tests can
give each run its own ROS_DOMAIN_ID.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from collections.abc import Mapping
from pathlib import Path

LOCALHOST_DEFAULTS = {
    "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
    "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
}


def ros_environment(base: Mapping[str, str] | None = None, domain_id: int | None = None) -> dict[str, str]:
    """A copy of `base` (default os.environ) with the localhost defaults filled in.

    A value the user already set is kept; `domain_id`, when given, overrides.
    """
    env = dict(os.environ if base is None else base)
    for key, value in LOCALHOST_DEFAULTS.items():
        env.setdefault(key, value)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def apply_localhost_defaults() -> None:
    """Fill in the localhost defaults in this process (before rclpy.init)."""
    for key, value in LOCALHOST_DEFAULTS.items():
        os.environ.setdefault(key, value)


def die_with_parent() -> None:
    """In a child before exec: get SIGTERM when the parent dies (Linux PR_SET_PDEATHSIG).

    A node or a run never outlives what started it, even when that is killed with
    SIGKILL (a sweep, a Ray worker): the kernel tells the child, which then stops cleanly.
    """
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)


AUTOGROUP = Path("/proc/self/autogroup")


def keep_niceness() -> None:
    """In a child before exec, in its own session: lower its autogroup to the child's niceness.

    With Linux's autogroup scheduling (`kernel.sched_autogroup_enabled`, on by default on many
    distributions) every session is a scheduling group, the groups share the CPU equally, and a
    nice value counts only inside its group. A run started with `nice -n 19 dcur sweep ...`
    gives each worker and node a session of its own, and each would get a full share again,
    as much as the user's interactive work. Setting the group's nice value keeps it low.
    """
    niceness = os.nice(0)
    if niceness > 0:
        with contextlib.suppress(OSError):
            AUTOGROUP.write_text(str(niceness))


def prepare_child_session() -> None:
    """What every process dcur-ros starts in a new session runs before exec."""
    die_with_parent()
    keep_niceness()

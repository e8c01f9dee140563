"""Finding the processes a supervised run started (for fault-injection tests)."""

from __future__ import annotations

import time
from pathlib import Path


def children_of(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of every live process whose parent is `pid`."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) != pid:
                continue
            cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
        found.append((int(stat.parent.name), cmdline))
    return found


def child_running(pid: int, needle: str) -> int | None:
    for child, cmdline in children_of(pid):
        if needle in cmdline:
            return child
    return None


def gone(pid: int) -> bool:
    """Whether process `pid` has exited (no longer there, or a zombie)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state in ("Z", "X")


def wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    """Waits up to `timeout_s` for every process of `pids` to exit; returns those still running."""
    deadline = time.monotonic() + timeout_s
    while any(not gone(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [pid for pid in pids if not gone(pid)]

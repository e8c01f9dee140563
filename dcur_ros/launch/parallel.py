"""Many runs side by side on this machine, each in a worker process of its own.

`run_parallel(runs, jobs, work_dir)` writes each run to WORK/runs/NAME.json, starts
`python -m dcur_ros.launch.worker` on it, at most `jobs` at a time, and logs each to
WORK/logs/NAME.log. Runs over ROS keep apart by their own namespaces, so they need no
other coordination. A failed run does not stop the others; they are all named at the end.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from dcur_ros.errors import DcurError
from dcur_ros.launch.environment import ros_environment
from dcur_ros.launch.worker import write_run_file
from dcur_ros.run import Run


@dataclass(frozen=True)
class NamedRun:
    name: str
    run: Run


def run_parallel(runs: Sequence[NamedRun], jobs: int, work_dir: Path,
                 report: Callable[[str], None] = print, poll_s: float = 0.2) -> None:
    """Run `runs`, `jobs` at a time; DcurError naming the failed runs (and their logs) at the end."""
    logs = work_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    pending = list(runs)
    running: list[tuple[NamedRun, subprocess.Popen, float]] = []
    failed: list[str] = []
    try:
        while pending or running:
            while pending and len(running) < max(1, jobs):
                item = pending.pop(0)
                run_file = write_run_file(work_dir / "runs" / f"{item.name}.json", item.run)
                with open(logs / f"{item.name}.log", "w") as log:
                    process = subprocess.Popen(
                        [sys.executable, "-m", "dcur_ros.launch.worker", str(run_file)],
                        stdout=log, stderr=subprocess.STDOUT, env=ros_environment(), start_new_session=True)
                running.append((item, process, time.monotonic()))
                report(f"started {item.name}")
            for entry in list(running):
                item, process, started = entry
                if process.poll() is None:
                    continue
                running.remove(entry)
                ok = process.returncode == 0
                status = "done" if ok else f"FAILED (exit {process.returncode}; log {logs / item.name}.log)"
                report(f"{item.name} {status} in {time.monotonic() - started:.0f} s")
                if not ok:
                    failed.append(item.name)
            time.sleep(poll_s)
    finally:
        for _, process, _ in running:
            _stop(process)
    if failed:
        raise DcurError(f"runs failed: {', '.join(failed)}; see {logs}")


def _stop(process: subprocess.Popen) -> None:
    """SIGINT the worker's process group (its nodes too), then SIGKILL after a grace time."""
    import os

    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGINT)
    try:
        process.wait(timeout=15)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait()

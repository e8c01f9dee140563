"""Processes a test starts and stops, and finding those a supervised run started (fault injection)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dcur_ros.transitions import Transition
from tests.helpers.project import ROOT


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


class ProcessGroup:
    """Processes a test started; all are stopped (SIGINT, then SIGKILL) at teardown."""

    def __init__(self, env: dict[str, str], log_dir: Path) -> None:
        self.env = env
        self.log_dir = log_dir
        self.processes: list[tuple[str, subprocess.Popen, Path]] = []

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log_path = self.log_dir / f"{name}.log"
        log = open(log_path, "w")  # noqa: SIM115 - the child owns it
        process = subprocess.Popen(argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                   start_new_session=True, cwd=ROOT)
        log.close()
        self.processes.append((name, process, log_path))
        return process

    def dcur(self, name: str, *args: str) -> subprocess.Popen:
        return self.start(name, [sys.executable, "-m", "dcur_ros.cli", *args])

    def log(self, name: str) -> str:
        for other, _, path in self.processes:
            if other == name:
                return path.read_text(errors="replace")
        raise KeyError(name)

    def logs(self) -> list[tuple[str, str]]:
        """Return (name, log text) of every process started, in the order they started."""
        return [(name, path.read_text(errors="replace")) for name, _, path in self.processes]

    def stop(self, name: str, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        for other, process, _ in self.processes:
            if other == name:
                if process.poll() is None:
                    os.killpg(process.pid, sig)
                return process.wait(timeout=timeout)
        raise KeyError(name)

    def stop_all(self) -> None:
        for _, process, _ in self.processes:
            if process.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(process.pid, signal.SIGINT)
        deadline = time.monotonic() + 10
        for _, process, _ in self.processes:
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()


FAKE_PROVENANCE = '{"dcur.env_id": "Fake-v0", "dcur.observation_dim": 2, "dcur.action_dim": 1}'
"""What a logger started by `start_logger` records: transitions of 2 observation and 1 action values."""


def start_logger(processes: ProcessGroup, bag: Path, *options: str) -> subprocess.Popen:
    """A logger node recording to `bag`, for a test that plays the producer (no simulator to describe)."""
    return processes.dcur("logger", "node", "logger", "--out", str(bag), "--provenance", FAKE_PROVENANCE,
                          "--describe-timeout", "0", *options)


def fake_transition(index: int, **fields: object) -> Transition:
    """Transition `index` of the kind `start_logger`'s logger records: episodes of 2 steps."""
    step = index % 2
    values = {"index": index, "episode": index // 2, "step": step,
              "observation": np.array([step, step + 1.0]), "action": np.array([0.5]), "reward": 1.0,
              "next_observation": np.array([step + 1.0, step + 2.0]),
              "terminated": False, "truncated": index % 2 == 1, **fields}
    return Transition(**values)

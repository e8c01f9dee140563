"""Shared fixtures: every test gets its own ROS_DOMAIN_ID and stops what it starts."""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from dcur_ros.launch.environment import ros_environment

ROOT = Path(__file__).resolve().parents[1]
DOMAINS_PER_WORKER = 50
"""ROS domain IDs 1-200: pytest-xdist worker k (gwK) takes 1 + 50k .. 50 + 50k, so tests
running side by side in other workers never share a domain (up to 4 workers)."""


def _worker_index() -> int:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return int(worker[2:]) % 4 if worker[2:].isdigit() else 0


_domain_ids = itertools.count()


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


@pytest.fixture
def domain_id() -> int:
    return 1 + _worker_index() * DOMAINS_PER_WORKER + next(_domain_ids) % DOMAINS_PER_WORKER


@pytest.fixture
def ros_env(domain_id: int, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    env = ros_environment(domain_id=domain_id)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION"):
        monkeypatch.setenv(key, env[key])
    return env


@pytest.fixture
def processes(ros_env: dict[str, str], tmp_path: Path) -> Iterator[ProcessGroup]:
    group = ProcessGroup(ros_env, tmp_path)
    yield group
    group.stop_all()


def run_dcur(args: list[str], env: dict[str, str] | None = None,
             timeout: float = 600) -> subprocess.CompletedProcess:
    """`dcur ARGS` as a separate process, output captured."""
    return subprocess.run([sys.executable, "-m", "dcur_ros.cli", *args], env=env, capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


SLOW_FIRST = ("test_learning_pendulum", "test_resume", "test_ray", "test_learn_ros", "test_flow_control",
              "test_sweep", "test_cohort_resume", "test_teach_ros", "test_isolation", "test_concurrent_eval",
              "test_player", "test_stream_integrity", "test_policy_node", "test_export")
"""Files that take longest, started first so that `pytest -n N --dist loadfile` ends them early."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        stem = Path(str(item.fspath)).stem
        return SLOW_FIRST.index(stem) if stem in SLOW_FIRST else len(SLOW_FIRST)

    items.sort(key=rank)  # stable: the order within a file is kept

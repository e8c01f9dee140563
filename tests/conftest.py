"""Shared fixtures: every test gets its own ROS_DOMAIN_ID and stops what it starts."""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

# Before torch is first imported, here and in every process the tests start (they inherit it):
# pytest -n 3 on 2 cores leaves no core for torch's intra-op threads, whose spin-waiting only
# burns CPU that the other workers need. The runs themselves set 1 thread (train.torch_threads).
os.environ.setdefault("OMP_NUM_THREADS", "1")

from dcur_ros.launch.environment import ros_environment
from tests.helpers.proctools import ProcessGroup
from tests.helpers.project import ROOT

DOMAINS_PER_WORKER = 50
"""ROS domain IDs 1-200: pytest-xdist worker k (gwK) takes 1 + 50k .. 50 + 50k, so tests
running side by side in other workers never share a domain (up to 4 workers)."""


def _worker_index() -> int:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return int(worker[2:]) % 4 if worker[2:].isdigit() else 0


_domain_ids = itertools.count()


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


LOG_TAIL_CHARS = 6000
"""How much of each process's log a failed test prints: enough to see why, from a CI run's output."""


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    report = yield
    if report.when == "call":
        item.stash[_call_failed] = report.failed
    return report


_call_failed = pytest.StashKey[bool]()


@pytest.fixture
def processes(ros_env: dict[str, str], tmp_path: Path,
              request: pytest.FixtureRequest) -> Iterator[ProcessGroup]:
    """Processes a test starts; a failed test prints the end of each one's log."""
    group = ProcessGroup(ros_env, tmp_path)
    yield group
    group.stop_all()
    if request.node.stash.get(_call_failed, False):
        for name, text in group.logs():
            print(f"----- {name}.log (last {LOG_TAIL_CHARS} characters) -----\n{text[-LOG_TAIL_CHARS:]}")


SLOW_FIRST = ("test_ray", "test_student_checkpoint", "test_learning_pendulum", "test_resume",
              "test_learn_ros", "test_flow_control", "test_teach_ros", "test_stream_integrity",
              "test_sweep", "test_isolation", "test_concurrent_eval", "test_cohort", "test_determinism",
              "test_cohort_ros", "test_player", "test_logger_pipeline", "test_policy_node")
"""Files that take longest (wall time within `make test`), started first so that `pytest -n N
--dist loadfile` ends them early rather than leaving one alone on the last worker. xdist keeps
this order only with `--no-loadscope-reorder`; by default it starts the files with the most
tests first, which put the long files of few tests (test_ray, the pendulum) at the end."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        stem = Path(str(item.fspath)).stem
        return SLOW_FIRST.index(stem) if stem in SLOW_FIRST else len(SLOW_FIRST)

    items.sort(key=rank)  # stable: the order within a file is kept

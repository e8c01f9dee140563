"""`dcur sweep --engine ray` on a real local Ray instance (loopback, dashboard off).

The same experiment gives the same results as the local engine; a Ray worker killed
mid-run is retried and every run finishes exactly once; cancelling the sweep leaves no
ROS node behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dcur_ros.results.runlog import read_progress
from tests.helpers.csvtools import without_wall_time
from tests.helpers.experiments import tiny_experiment
from tests.helpers.project import ROOT, run_dcur

pytest.importorskip("ray")
pytestmark = pytest.mark.timeout(500)

TINY = tiny_experiment(seeds="90")


def _ray_env(env: dict[str, str]) -> dict[str, str]:
    return {**env, "RAY_USAGE_STATS_ENABLED": "0"}


def _status(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "status.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _processes_naming(text: str) -> list[tuple[int, int, str]]:
    """(pid, parent pid, command line) of every process whose command line contains `text`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if text in cmdline:
            found.append((int(entry.name), parent, cmdline))
    return found


@pytest.fixture(scope="module")
def local_results(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("local")
    (base / "tiny.toml").write_text(TINY)
    result = run_dcur(["sweep", str(base / "tiny.toml"), "--out", str(base / "out"), "--jobs", "2"])
    assert result.returncode == 0, result.stdout + result.stderr
    return base / "out"


def _assert_same_results(out: Path, reference: Path) -> None:
    for leaf in ("ip-td3-all-on0-s90", "ip-td3-scale_c1.1-on0-s90"):
        run_dir = out / "students" / "offline" / leaf
        assert _status(run_dir)["state"] == "done"
        rows = read_progress(run_dir)
        assert len(rows) == 2
        twin = reference / run_dir.relative_to(out)
        assert without_wall_time(rows) == without_wall_time(read_progress(twin))


def test_a_ray_sweep_equals_the_local_one(tmp_path, ros_env, local_results):
    (tmp_path / "tiny.toml").write_text(TINY)
    result = run_dcur(["sweep", str(tmp_path / "tiny.toml"), "--out", str(tmp_path / "out"),
                       "--engine", "ray", "--jobs", "2"], env=_ray_env(ros_env), timeout=400)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "3 run(s) done now" in result.stdout
    _assert_same_results(tmp_path / "out", local_results)


def test_a_killed_ray_worker_is_retried_and_every_run_finishes_once(tmp_path, ros_env, local_results):
    (tmp_path / "tiny.toml").write_text(TINY)
    out = tmp_path / "out"
    sweep = subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", "sweep", str(tmp_path / "tiny.toml"),
                              "--out", str(out), "--engine", "ray", "--jobs", "1"], cwd=ROOT,
                             env=_ray_env(ros_env), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    try:
        victim_run = out / "students" / "offline" / "ip-td3-all-on0-s90"
        deadline = time.monotonic() + 300
        killed = None
        while killed is None:
            assert time.monotonic() < deadline, "the student never ran"
            assert sweep.poll() is None, sweep.communicate()
            if _status(victim_run).get("state") == "running" and (victim_run / "progress.csv").exists():
                # One CPU: the two students train as one cohort, in one worker process.
                workers = [w for w in _processes_naming("dcur_ros.launch.worker") if "cohorts" in w[2]
                           and str(out) in w[2]]
                if workers:
                    # Run at the sweep's niceness, not Ray's 15 for its workers (starved under load).
                    assert os.getpriority(os.PRIO_PROCESS, workers[0][0]) == os.nice(0)
                    killed = workers[0][1]  # the Ray worker that runs the task
                    parent = Path(f"/proc/{killed}/cmdline").read_bytes().decode(errors="replace")
                    assert parent.startswith("ray::"), parent
                    os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        stdout, stderr = sweep.communicate(timeout=400)
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
            sweep.wait()
    assert sweep.returncode == 0, stdout + stderr
    assert "3 run(s) done now, 0 already done, 0 failed" in stdout
    _assert_same_results(out, local_results)
    assert not _processes_naming(str(out)), "nothing of the sweep outlives it"


def test_cancelling_a_ray_sweep_leaves_no_ros_node_behind(tmp_path, ros_env):
    text = tiny_experiment(ros=True, teacher_epochs=30, seeds="90")
    (tmp_path / "ros.toml").write_text(text)
    out = tmp_path / "out"
    sweep = subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", "sweep", str(tmp_path / "ros.toml"),
                              "--out", str(out), "--engine", "ray", "--jobs", "1"], cwd=ROOT,
                             env=_ray_env(ros_env), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while len([p for p in _processes_naming(str(out)) if "dcur_nodes." in p[2]]) < 3:
            assert time.monotonic() < deadline, "the teacher's nodes never started"
            assert sweep.poll() is None, sweep.communicate()
            time.sleep(0.1)
        os.kill(sweep.pid, signal.SIGINT)
        stdout, stderr = sweep.communicate(timeout=120)
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
            sweep.wait()
    assert sweep.returncode == 130, stdout + stderr
    assert "interrupted" in stdout
    deadline = time.monotonic() + 20
    while _processes_naming(str(out)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _processes_naming(str(out)), _processes_naming(str(out))
    assert _status(out / "teachers" / "ip")["state"] == "interrupted"

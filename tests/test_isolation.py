"""Runs isolated by default: runs started side by side on one ROS_DOMAIN_ID never meet.

Two `dcur teach` and two `dcur learn` runs are started about 1 s apart with no
namespace flag; each must equal its in-process twin, bag and CSV.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from dcur_ros.bag.reader import load_transitions, open_bag
from dcur_ros.results.runlog import read_config, read_progress
from tests.helpers.csvtools import without_wall_time
from tests.helpers.project import ROOT, run_dcur

pytestmark = pytest.mark.timeout(500)

TEACH = ["--env", "InvertedPendulum-v5", "--algo", "td3", "--steps-per-epoch", "500", "--epochs", "2",
         "--set", "start_steps=300", "--set", "update_after=200", "--set", "hidden_sizes=32,32",
         "--set", "num_test_episodes=2"]
LEARN = ["--algo", "td3", "--steps-per-epoch", "500", "--epochs", "2", "--set", "update_after=200",
         "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=2", "--curriculum", "scale:c=1.1",
         "--online", "5"]


def _side_by_side(commands: list[list[str]], env: dict[str, str]) -> list[subprocess.CompletedProcess]:
    """Start `commands` about 1 s apart and wait for all of them."""
    processes = []
    for argv in commands:
        processes.append(subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", *argv], env=env, cwd=ROOT,
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        time.sleep(1.0)
    results = []
    for process in processes:
        stdout, stderr = process.communicate(timeout=400)
        results.append(subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr))
    return results


def _assert_same_transitions(bag_a, bag_b) -> None:
    a, b = load_transitions(bag_a), load_transitions(bag_b)
    assert len(a) == len(b) > 0
    for name in ("episode", "step", "observations", "actions", "rewards", "next_observations",
                 "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_two_teach_and_two_learn_runs_side_by_side_equal_their_in_process_twins(tmp_path, ros_env):
    seeds = ("3", "4")
    ros = _side_by_side([["teach", *TEACH, "--seed", seed, "--out", str(tmp_path / f"ros_t{seed}")]
                         for seed in seeds], ros_env)
    for result in ros:
        assert result.returncode == 0, result.stdout + result.stderr
    for seed in seeds:
        local = run_dcur(["teach", "--in-process", *TEACH, "--seed", seed,
                          "--out", str(tmp_path / f"t{seed}")])
        assert local.returncode == 0, local.stderr
        ros_dir, local_dir = tmp_path / f"ros_t{seed}", tmp_path / f"t{seed}"
        _assert_same_transitions(ros_dir / "bag", local_dir / "bag")
        assert without_wall_time(read_progress(ros_dir)) == without_wall_time(read_progress(local_dir))

    namespaces = [read_config(tmp_path / f"ros_t{seed}")["namespace"] for seed in seeds]
    assert len(set(namespaces)) == 2, namespaces
    assert all(ns.startswith("/dcur/ros_t") for ns in namespaces), namespaces
    for seed, result in zip(seeds, ros, strict=True):
        assert f"namespace {read_config(tmp_path / f'ros_t{seed}')['namespace']}" in result.stdout
    assert open_bag(tmp_path / "ros_t3" / "bag").provenance["dcur.namespace"] == namespaces[0]

    # Two students of one teacher bag, side by side, each with its own player.
    students = ("90", "91")
    ros = _side_by_side([["learn", "--bag", str(tmp_path / "t3"), *LEARN, "--seed", seed,
                          "--out", str(tmp_path / f"ros_s{seed}")] for seed in students], ros_env)
    for result in ros:
        assert result.returncode == 0, result.stdout + result.stderr
    for seed in students:
        local = run_dcur(["learn", "--in-process", "--bag", str(tmp_path / "t3"), *LEARN, "--seed", seed,
                          "--out", str(tmp_path / f"s{seed}")])
        assert local.returncode == 0, local.stderr
        rows = read_progress(tmp_path / f"ros_s{seed}")
        assert len(rows) == 2
        assert without_wall_time(rows) == without_wall_time(read_progress(tmp_path / f"s{seed}"))

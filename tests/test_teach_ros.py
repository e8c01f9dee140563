"""`dcur teach` over ROS: three processes, the same data as in-process, and faults."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from dcur_ros.bag.reader import load_transitions, read_evaluations
from dcur_ros.results.runlog import read_config, read_progress
from tests.helpers.csvtools import without_wall_time
from tests.helpers.proctools import child_running, children_of, wait_gone
from tests.helpers.project import ROOT, run_dcur
from tests.helpers.rosclient import wait_for

pytestmark = pytest.mark.timeout(400)

SMALL = ["--env", "InvertedPendulum-v5", "--algo", "td3", "--seed", "3", "--steps-per-epoch", "1000",
         "--set", "start_steps=500", "--set", "update_after=300", "--set", "hidden_sizes=32,32",
         "--set", "num_test_episodes=3"]
FIELDS = ("episode", "step", "observations", "actions", "rewards", "next_observations",
          "terminated", "truncated")




@pytest.mark.parametrize(("algo", "stepping"), [("td3", "segments"), ("sac", "segments"),
                                               ("td3", "step-by-step")])
def test_ros_teacher_equals_in_process(tmp_path, ros_env, algo, stepping):
    """Segments (sim/act: the simulator acts with a copy of the policy and the loop's random
    streams; SAC also draws from torch's) and single steps (sim/step) give in-process's data."""
    ros_out, local_out = tmp_path / "ros", tmp_path / "local"
    args = [*SMALL, "--algo", algo, "--epochs", "2"]
    ros = run_dcur(["teach", *args, *(["--step-by-step"] if stepping == "step-by-step" else []),
                    "--out", str(ros_out)], env=ros_env)
    assert ros.returncode == 0, ros.stdout + ros.stderr
    assert "bag:" in ros.stdout and "2000 transitions" in ros.stdout
    teacher_log = (ros_out / "logs" / "teacher.log").read_text()
    assert ("sim/act" if stepping == "segments" else "sim/step") in teacher_log.split("training steps: ")[1]
    local = run_dcur(["teach", "--in-process", *args, "--out", str(local_out)], env=ros_env)
    assert local.returncode == 0, local.stdout + local.stderr

    ros_bag, local_bag = load_transitions(ros_out / "bag"), load_transitions(local_out / "bag")
    assert len(ros_bag) == len(local_bag) == 2000
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(ros_bag, name), getattr(local_bag, name), err_msg=name)
    assert without_wall_time(read_progress(ros_out)) == without_wall_time(read_progress(local_out))
    ros_evals, local_evals = read_evaluations(ros_out / "bag"), read_evaluations(local_out / "bag")
    assert [e.episode_returns for e in ros_evals] == [e.episode_returns for e in local_evals]
    assert len(ros_evals) == 2
    config, local_config = read_config(ros_out), read_config(local_out)
    differ = {key for key in {*config, *local_config} if config.get(key) != local_config.get(key)}
    how = {"step_by_step"} if stepping == "step-by-step" else set()
    assert differ == {"producer", "ros", "namespace", "out", "bag", *how}, differ  # how it ran and where


def _start_teach(out, env) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "dcur_ros.cli", "teach", *SMALL, "--epochs", "20", "--out", str(out)],
        env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_first_epoch(teach: subprocess.Popen, out) -> None:
    def progressed() -> bool:
        assert teach.poll() is None, teach.communicate()
        progress = out / "progress.csv"
        return progress.exists() and len(progress.read_text().splitlines()) >= 2
    wait_for(progressed, 240, "the teacher's first epoch")


def test_killing_the_simulator_stops_all_and_keeps_the_bag(tmp_path, ros_env):
    out = tmp_path / "run"
    teach = _start_teach(out, ros_env)
    try:
        _wait_for_first_epoch(teach, out)
        simulator = child_running(teach.pid, "dcur_nodes.simulator")
        assert simulator is not None
        nodes = [pid for pid, command in children_of(teach.pid) if "dcur_nodes." in command]
        assert len(nodes) == 3, nodes
        os.kill(simulator, signal.SIGKILL)
        _, stderr = teach.communicate(timeout=60)
    finally:
        if teach.poll() is None:
            teach.kill()
    assert teach.returncode != 0
    assert "simulator" in stderr and "SIGKILL" in stderr, stderr
    assert "Traceback" not in stderr
    # The launcher has exited: its nodes, reparented or not, must be gone with it.
    assert not wait_gone(nodes, 10), "all nodes must have stopped"

    bag = out / "bag"
    if not (bag / "metadata.yaml").exists():
        recovered = run_dcur(["bag", "recover", str(bag)], env=ros_env)
        assert recovered.returncode == 0, recovered.stderr
    verified = run_dcur(["bag", "verify", str(bag)], env=ros_env)
    assert verified.returncode == 0, verified.stdout + verified.stderr
    arrays = load_transitions(bag)
    assert len(arrays) >= 1000, "at least the first epoch's transitions are in the bag"
    assert arrays.first_index == 0


def test_ctrl_c_stops_all_cleanly_with_a_verifiable_bag(tmp_path, ros_env):
    out = tmp_path / "run"
    teach = _start_teach(out, ros_env)
    try:
        _wait_for_first_epoch(teach, out)
        teach.send_signal(signal.SIGINT)
        stdout, stderr = teach.communicate(timeout=60)
    finally:
        if teach.poll() is None:
            teach.kill()
    assert teach.returncode == 130, stdout + stderr
    assert "interrupted" in stdout + stderr
    assert "Traceback" not in stderr
    bag = out / "bag"
    assert (bag / "metadata.yaml").exists(), "the logger must close the bag on Ctrl-C"
    verified = run_dcur(["bag", "verify", str(bag)], env=ros_env)
    assert verified.returncode == 0, verified.stdout + verified.stderr
    assert len(load_transitions(bag)) >= 1000

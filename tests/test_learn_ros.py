"""`dcur learn` over ROS: player, student and simulator as processes.

Same seed and curriculum give the same CSV as in-process; bad bags fail before any
training; a dead player or simulator stops the student with a message naming it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from dcur_ros.bag import BagWriter
from dcur_ros.results.runlog import read_config, read_progress
from tests.helpers.csvtools import without_wall_time
from tests.helpers.proctools import child_running, children_of, wait_gone
from tests.helpers.project import ROOT, run_dcur
from tests.helpers.rosclient import wait_for

pytestmark = pytest.mark.timeout(400)

TEACH = ["--env", "InvertedPendulum-v5", "--algo", "td3", "--seed", "5", "--steps-per-epoch", "1000",
         "--set", "start_steps=500", "--set", "update_after=300", "--set", "hidden_sizes=32,32",
         "--set", "num_test_episodes=2"]
LEARN = ["--algo", "td3", "--steps-per-epoch", "1000", "--set", "update_after=300",
         "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=2", "--seed", "91"]


@pytest.fixture(scope="module")
def teacher_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("teacher") / "run"
    result = run_dcur(["teach", "--in-process", *TEACH, "--epochs", "3", "--out", str(out)])
    assert result.returncode == 0, result.stderr
    return out




@pytest.mark.parametrize(("curriculum", "online"), [("scale:c=1.0", "5"), ("add:p=2K,f=1K", "0")])
def test_ros_student_equals_in_process(teacher_dir, tmp_path, ros_env, curriculum, online):
    common = ["learn", "--bag", str(teacher_dir), *LEARN, "--curriculum", curriculum, "--online", online,
              "--epochs", "3"]
    ros = run_dcur([*common, "--out", str(tmp_path / "ros")], env=ros_env)
    assert ros.returncode == 0, ros.stdout + ros.stderr
    local = run_dcur([*common, "--in-process", "--out", str(tmp_path / "local")], env=ros_env)
    assert local.returncode == 0, local.stdout + local.stderr
    ros_rows, local_rows = read_progress(tmp_path / "ros"), read_progress(tmp_path / "local")
    assert "test episodes on a local copy" in (tmp_path / "ros" / "logs" / "student.log").read_text()
    assert len(ros_rows) == 3
    assert without_wall_time(ros_rows) == without_wall_time(local_rows)
    if curriculum.startswith("add"):
        assert ros_rows[-1]["window_low"] > 0, "C_add with p > 0 must drop old indices"
    if online != "0":
        assert ros_rows[-1]["student_buffer_size"] == (3000 - 300) // 20


def _learn_fails(args, env, tmp_path) -> str:
    out = tmp_path / "student"
    result = run_dcur(["learn", *args, *LEARN, "--curriculum", "all", "--epochs", "2", "--out", str(out)],
                      env=env, timeout=180)
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    assert not (out / "progress.csv").exists() or read_progress(out) == [], "failed before training"
    return result.stderr


def test_bag_from_another_environment_is_refused(teacher_dir, tmp_path, ros_env):
    stderr = _learn_fails(["--bag", str(teacher_dir), "--env", "Hopper-v5"], ros_env, tmp_path)
    assert "obs_dim" in stderr or "dims" in stderr, stderr
    assert "(4, 1)" in stderr or "4" in stderr


def test_empty_bag_is_refused(tmp_path, ros_env):
    bag = tmp_path / "empty"
    with BagWriter(bag, {"env_id": "InvertedPendulum-v5", "observation_dim": 4, "action_dim": 1}):
        pass
    stderr = _learn_fails(["--bag", str(bag)], ros_env, tmp_path)
    assert "no transitions" in stderr, stderr


def test_bag_with_a_gap_is_refused(teacher_dir, tmp_path, ros_env):
    source, bag = teacher_dir / "bag", tmp_path / "gap"
    with Reader(source) as reader:
        writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
        metadata = yaml.safe_load((source / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        for key, value in (metadata.get("custom_data") or {}).items():
            writer.set_custom_data(key, value)
        writer.open()
        connections = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                                   rihs01=c.digest) for c in reader.connections}
        skipped = False
        for connection, timestamp, data in reader.messages():
            if connection.topic == "/dcur/transitions" and not skipped and timestamp > 0:
                index = int(np.frombuffer(data[4:12], dtype="<u8")[0])
                if index == 1234:
                    skipped = True
                    continue
            writer.write(connections[connection.id], timestamp, data)
        writer.close()
    stderr = _learn_fails(["--bag", str(bag)], ros_env, tmp_path)
    assert "gap" in stderr and "1234" in stderr, stderr


@pytest.mark.parametrize("victim", ["player", "simulator"])
def test_a_dead_node_stops_the_student_and_keeps_its_csv(teacher_dir, tmp_path, ros_env, victim):
    out = tmp_path / "student"
    learn = subprocess.Popen(
        [sys.executable, "-m", "dcur_ros.cli", "learn", "--bag", str(teacher_dir), *LEARN,
         "--curriculum", "scale:c=1.0", "--online", "10", "--epochs", "30", "--out", str(out)],
        env=ros_env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def first_epoch() -> bool:
            assert learn.poll() is None, learn.communicate()
            progress = out / "progress.csv"
            return progress.exists() and len(progress.read_text().splitlines()) >= 2
        wait_for(first_epoch, 240, "the student's first epoch")
        pid = child_running(learn.pid, f"dcur_nodes.{victim}")
        assert pid is not None
        nodes = [child for child, command in children_of(learn.pid) if "dcur_nodes." in command]
        assert pid in nodes and len(nodes) >= 3, nodes  # player, student, simulator
        os.kill(pid, signal.SIGKILL)
        _, stderr = learn.communicate(timeout=60)
    finally:
        if learn.poll() is None:
            learn.kill()
    assert learn.returncode != 0
    assert victim in stderr and "Traceback" not in stderr, stderr
    assert not wait_gone(nodes, 10), "every node stops with its launcher"
    rows = read_progress(out)
    assert len(rows) >= 1 and rows[0]["epoch"] == 1


def test_a_student_testing_on_the_simulators_services_equals_in_process(teacher_dir, tmp_path, processes):
    """`test_env: simulator`: the test episodes go through sim/eval/* instead of a local copy."""
    from dcur_ros.launch.ros import learn_nodes
    from dcur_ros.run import LearnRun

    overrides = ["update_after=300", "hidden_sizes=32,32", "num_test_episodes=2"]
    labels = {"sweep": {"experiment": "tiny", "block": "online"}}  # a sweep's, which the node must keep
    run = LearnRun.create(bag=teacher_dir, curriculum="scale:c=1.0", out=tmp_path / "ros", epochs=2, seed=91,
                          steps_per_epoch=1000, overrides=overrides, online_percent=5, ros=True,
                          labels=labels)
    nodes = learn_nodes(run, "InvertedPendulum-v5")
    params_file = run.out / "ros" / "params.yaml"
    params = yaml.safe_load(params_file.read_text())
    params["/**/student"]["ros__parameters"]["test_env"] = "simulator"
    params_file.write_text(yaml.safe_dump(params))
    started = {node.name: processes.start(node.name, list(node.argv)) for node in nodes}
    assert started["student"].wait(timeout=300) == 0, processes.log("student")[-2000:]
    assert "test episodes on the services of simulator (sim/eval)" in processes.log("student")
    local = run_dcur(["learn", "--bag", str(teacher_dir), *LEARN, "--curriculum", "scale:c=1.0",
                      "--online", "5", "--epochs", "2", "--in-process", "--out", str(tmp_path / "local")],
                     env=processes.env)
    assert local.returncode == 0, local.stdout + local.stderr
    rows = read_progress(tmp_path / "ros")
    assert len(rows) == 2 and without_wall_time(rows) == without_wall_time(read_progress(tmp_path / "local"))
    assert read_config(tmp_path / "ros")["sweep"] == labels["sweep"]

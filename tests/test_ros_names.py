"""The nodes as a ROS user expects them: namespaces, parameter files, declared parameters, help."""

from __future__ import annotations

import shlex
import subprocess
import sys

import pytest
import yaml
from dcur_interfaces.srv import DescribeEnv
from rcl_interfaces.srv import DescribeParameters, GetParameters

from dcur_ros.launch.nodes import NODES, hyperparameter_parameters, node_command
from dcur_ros.namespaces import check_namespace, derived_namespace
from dcur_ros.run import LearnRun, TeachRun
from tests.helpers.project import ROOT, run_dcur
from tests.helpers.rosclient import call, ros_client

pytestmark = pytest.mark.timeout(180)


def test_a_node_uses_the_namespace_and_the_parameters_file_it_is_given(processes, tmp_path):
    params = tmp_path / "p.yaml"
    params.write_text(yaml.safe_dump({"/a/b/simulator": {"ros__parameters": {
        "env_id": "Pendulum-v1", "seed": 17, "max_episode_steps": 50}}}))
    processes.start("simulator", [sys.executable, "-m", "dcur_nodes.simulator",
                                  "--ros-args", "-r", "__ns:=/a/b", "--params-file", str(params)])
    with ros_client("probe") as (node, executor):
        describe = node.create_client(DescribeEnv, "/a/b/sim/describe")
        answer = call(node, executor, describe, DescribeEnv.Request(), timeout=60, resend_every=5)
        assert (answer.env_id, answer.seed, answer.max_episode_steps) == ("Pendulum-v1", 17, 50)

        names = ["env_id", "seed", "max_episode_steps", "clip_actions"]
        describe_parameters = node.create_client(DescribeParameters, "/a/b/simulator/describe_parameters")
        descriptors = call(node, executor, describe_parameters, DescribeParameters.Request(names=names))
        for descriptor in descriptors.descriptors:
            assert descriptor.read_only, descriptor.name
            assert descriptor.description, descriptor.name
        values = call(node, executor, node.create_client(GetParameters, "/a/b/simulator/get_parameters"),
                      GetParameters.Request(names=["seed"]))
        assert values.values[0].integer_value == 17
        assert not node.create_client(DescribeEnv, "/sim/describe").wait_for_service(timeout_sec=1.0)


def test_a_wrong_parameter_type_is_a_one_line_error(ros_env, tmp_path):
    params = tmp_path / "p.yaml"
    params.write_text(yaml.safe_dump({"/**/simulator": {"ros__parameters": {"seed": "seventeen"}}}))
    result = subprocess.run([sys.executable, "-m", "dcur_nodes.simulator", "--ros-args", "--params-file",
                             str(params)], env=ros_env, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "seed" in lines[0] and "integer" in lines[0], result.stderr


def test_dcur_node_help_lists_the_nodes_and_their_parameters():
    result = run_dcur(["node", "--help"], timeout=60)
    assert result.returncode == 0, result.stderr
    for name in NODES:
        assert name in result.stdout
    teacher = run_dcur(["node", "teacher", "--help"], timeout=60)
    assert teacher.returncode == 0, teacher.stderr
    assert "wait_for_logger" in teacher.stdout and "train.<field>" in teacher.stdout
    unknown = run_dcur(["node", "robot"], timeout=60)
    assert unknown.returncode == 2 and "unknown node 'robot'" in unknown.stderr


def test_dcur_node_options_fill_the_same_parameters():
    from dcur_ros.cli.node import node_ros_arguments

    argv = node_ros_arguments("teacher", ["--epochs", "3", "--set", "gamma=0.98", "--set", "hidden_sizes=8,8",
                                          "--namespace", "lab/run3", "--out", "/tmp/x"])
    assert argv[:3] == ["--ros-args", "-r", "__ns:=/lab/run3"]
    pairs = dict(argv[i + 1].split(":=", 1) for i in range(3, len(argv), 2))
    assert pairs == {"out": "/tmp/x", "train.epochs": "3", "td3.gamma": "0.98", "td3.hidden_sizes": "[8, 8]"}


def test_print_nodes_gives_every_node_its_namespace_and_parameters(tmp_path):
    result = run_dcur(["teach", "--env", "Pendulum-v1", "--epochs", "1", "--seed", "0", "--out",
                       str(tmp_path / "run"), "--namespace", "/lab/t0", "--print-nodes"], timeout=60)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert [shlex.split(line)[2] for line in lines] == ["dcur_nodes.simulator", "dcur_nodes.logger",
                                                      "dcur_nodes.teacher"]
    params_file = tmp_path / "run" / "ros" / "params.yaml"
    for line in lines:
        assert "__ns:=/lab/t0" in line and str(params_file.resolve()) in line
    document = yaml.safe_load(params_file.read_text())
    teacher = document["/**/teacher"]["ros__parameters"]
    assert teacher["train"]["epochs"] == 1 and teacher["td3"]["gamma"] == 0.99
    assert document["/**/simulator"]["ros__parameters"]["env_id"] == "Pendulum-v1"


def test_every_hyperparameter_parameter_has_a_description():
    for algo in ("td3", "sac", "bcq"):
        params = hyperparameter_parameters(algo)
        assert params and all(p.description for p in params), algo
        assert any(p.name == f"{algo}.batch_size" for p in params)


def test_namespaces_are_derived_unique_and_checked(tmp_path):
    first, second = derived_namespace(tmp_path / "my run.1"), derived_namespace(tmp_path / "my run.1")
    assert first != second and first.startswith("/dcur/my_run_1_")
    assert check_namespace(first) == first
    assert check_namespace("lab/run3") == "/lab/run3"
    for bad in ("/lab//x", "/1lab", "/lab/", "lab-3", ""):
        with pytest.raises(Exception, match="namespace"):
            check_namespace(bad)
    assert derived_namespace(tmp_path / "123").startswith("/dcur/run_123_")


def test_runs_round_trip_through_their_dicts(tmp_path):
    teach = TeachRun.create(env_id="Pendulum-v1", out=tmp_path / "t", epochs=2, seed=1,
                            overrides=["hidden_sizes=8,8", "start_steps=10"])
    assert teach.namespace.startswith("/dcur/t_")
    assert TeachRun.from_dict(teach.to_dict()) == teach
    learn = LearnRun.create(bag=tmp_path / "t", curriculum="scale:c=1.1", out=tmp_path / "s", epochs=2,
                            seed=90, algo="sac", online_percent=5, overrides=["target_entropy=-2"], ros=False)
    assert learn.namespace == "" and LearnRun.from_dict(learn.to_dict()) == learn
    assert learn.config.algo.target_entropy == -2.0


@pytest.mark.parametrize(("changes", "message"), [
    ({"online_percent": 150}, "online percentage"),
    ({"curriculum": "scale:c=-1"}, "c"),
    ({"algo": "ppo"}, "algorithm"),
    ({"overrides": ["gamma=2"]}, "gamma"),
])
def test_a_bad_run_is_refused_when_built(tmp_path, changes, message):
    options = {"bag": tmp_path, "curriculum": "all", "out": tmp_path / "s", "epochs": 1, "seed": 0, **changes}
    with pytest.raises(Exception, match=message):
        LearnRun.create(**options)


def test_node_command_runs_the_module_in_the_namespace(tmp_path):
    argv = node_command("player", "/x/y", tmp_path / "p.yaml")
    assert argv[1:3] == ["-m", "dcur_nodes.player"]
    assert argv[3:] == ["--ros-args", "-r", "__ns:=/x/y", "--params-file", str(tmp_path / "p.yaml")]

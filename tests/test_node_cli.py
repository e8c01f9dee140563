"""`dcur node NAME`: every node's --help works, and every boolean parameter can be set both ways."""

from __future__ import annotations

import uuid

import pytest

from dcur_ros.cli.node import node_ros_arguments
from dcur_ros.errors import DcurError
from dcur_ros.launch.nodes import (
    BOOL,
    NODES,
    STUDENT,
    TEACHER,
    cohort_member_entry,
    run_arguments,
    run_parameters,
)
from dcur_ros.run import LearnCohort, LearnRun, TeachRun
from tests.helpers.project import run_dcur
from tests.helpers.rosclient import call, ros_client, wait_for

pytestmark = pytest.mark.timeout(120)


@pytest.mark.parametrize("name", list(NODES))
def test_every_node_help_exits_0(name, ros_env):
    result = run_dcur(["node", name, "--help"], env=ros_env, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"usage: dcur node {name}") and "Traceback" not in result.stderr
    for param in NODES[name].parameters:
        assert param.option in result.stdout, param.name


BOOLEANS = [(kind.name, param) for kind in NODES.values() for param in kind.parameters if param.type == BOOL]


@pytest.mark.parametrize(("name", "param"), BOOLEANS, ids=[f"{n}.{p.name}" for n, p in BOOLEANS])
def test_every_boolean_parameter_can_be_set_true_or_false(name, param):
    negative = "--no-" + param.option.removeprefix("--")
    assert node_ros_arguments(name, [param.option]) == ["--ros-args", "-p", f"{param.name}:=true"]
    assert node_ros_arguments(name, [negative]) == ["--ros-args", "-p", f"{param.name}:=false"]
    assert node_ros_arguments(name, []) == [], "an option not given leaves the node's default"


def test_a_true_default_can_be_turned_off():
    assert node_ros_arguments("teacher", ["--no-tensorboard"]) == ["--ros-args", "-p", "tensorboard:=false"]
    assert node_ros_arguments("teacher", ["--step-by-step"]) == ["--ros-args", "-p", "step_by_step:=true"]
    assert node_ros_arguments("student", ["--no-tensorboard"]) == ["--ros-args", "-p", "tensorboard:=false"]


def test_the_run_fields_a_node_is_given_are_the_ones_it_rebuilds(tmp_path):
    """The launcher's run_parameters and the node's run_arguments carry every declared run field both ways."""
    teach = TeachRun.create(env_id="Pendulum-v1", out=tmp_path / "t", epochs=2, seed=3, overwrite=True,
                            tensorboard=False, checkpoint_every=4, compression="zstd", max_bag_size=1 << 20,
                            evaluation="concurrent")
    values = run_parameters(TEACHER, teach)
    assert values["out"] == str((tmp_path / "t").resolve()) and values["compression"] == "zstd"
    back = TeachRun(**run_arguments(TEACHER, TeachRun, values), config=teach.config,
                    ros=True, namespace=teach.namespace)
    assert back == teach and back.checkpoint_every == 4 and back.tensorboard is False
    bag = tmp_path / "t" / "bag"
    learn = LearnRun.create(bag=bag, curriculum="scale:c=1.1", out=tmp_path / "s", epochs=2, seed=90,
                            online_percent=2.5, env_id="Pendulum-v1", checkpoint_every=0,
                            evaluation="concurrent").replace(labels={"sweep": {"experiment": "x"}})
    values = run_parameters(STUDENT, learn)
    assert (values["curriculum"], values["online_percent"], values["bag"]) == \
        ("scale:c=1.1", 2.5, str(bag.resolve()))
    back = LearnRun(**run_arguments(STUDENT, LearnRun, values), config=learn.config, ros=True,
                    namespace=learn.namespace)
    assert back == learn and back.curriculum == learn.curriculum and back.online_percent == 2.5
    assert back.labels == learn.labels  # not compared by ==: a sweep's labels, in config.json either way
    assert cohort_member_entry(learn) == {"seed": 90, "curriculum": "scale:c=1.1", "out": values["out"],
                                          "labels": values["labels"]}
    assert run_arguments(STUDENT, LearnRun, {**values, "labels": {"a": 1}})["labels"] == {"a": 1}
    with pytest.raises(DcurError, match="parameter labels must be a JSON object"):
        run_arguments(STUDENT, LearnRun, {**values, "labels": "[1]"})
    cohort = LearnCohort.create(bag=bag, curricula=["all"], seeds=[90, 91], out=tmp_path / "c", epochs=2,
                                device="auto", checkpoint_every=3)
    assert run_parameters(STUDENT, cohort) == {"out": str((tmp_path / "c").resolve()), "overwrite": False,
                                               "checkpoint_every": 3, "resume": False, "device": "auto"}


def test_boolean_parameters_reach_the_node_both_ways(processes, ros_env):
    """A real simulator node's clip_actions, as dcur node options and as --ros-args -p, true and false."""
    from dcur_interfaces.srv import DescribeEnv

    cases = {"option_true": (["--clip-actions"], True), "option_false": (["--no-clip-actions"], False),
             "ros_true": (["--ros-args", "-p", "clip_actions:=true"], True),
             "ros_false": (["--ros-args", "-p", "clip_actions:=false"], False)}
    base = f"/bools_{uuid.uuid4().hex[:6]}"
    for case, (args, _) in cases.items():
        processes.dcur(case, "node", "simulator", "--env", "Pendulum-v1", "--namespace", f"{base}/{case}",
                       *args)
    with ros_client("bool_reader") as (node, executor):
        for case, (_, expected) in cases.items():
            client = node.create_client(DescribeEnv, f"{base}/{case}/sim/describe")
            wait_for(lambda c=client: c.wait_for_service(timeout_sec=0.1), 60, f"simulator {case}")
            assert call(node, executor, client, DescribeEnv.Request()).clip_actions is expected, case


def test_an_unknown_intruder_policy_stops_a_node_with_one_line(ros_env):
    import subprocess
    import sys

    argv = [sys.executable, "-m", "dcur_nodes.simulator", "--ros-args", "-p", "intruders:=maybe"]
    result = subprocess.run(argv, env=ros_env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "parameter intruders of node simulator is fail or warn, got 'maybe'" in result.stderr
    assert "Traceback" not in result.stderr

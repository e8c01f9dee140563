"""`dcur node NAME`: every node's --help works, and every boolean parameter can be set both ways."""

from __future__ import annotations

import uuid

import pytest

from dcur_ros.cli.node import node_ros_arguments
from dcur_ros.launch.nodes import BOOL, NODES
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
    assert node_ros_arguments("teacher", ["--no-segments"]) == ["--ros-args", "-p", "segments:=false"]
    assert node_ros_arguments("student", ["--no-tensorboard"]) == ["--ros-args", "-p", "tensorboard:=false"]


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

"""The simulator node answers wrong actions with an error reply and stays up."""

from __future__ import annotations

import math

import pytest
from dcur_interfaces.srv import DescribeEnv, ResetEnv, StepEnv

from tests.rosclient import call, ros_client

pytestmark = pytest.mark.timeout(120)


def test_wrong_actions_get_error_replies(processes):
    processes.dcur("simulator", "node", "simulator", "--env", "Hopper-v5", "--seed", "3")
    with ros_client("wrong_action_client") as (node, executor):
        describe = node.create_client(DescribeEnv, "sim/describe")
        reset = node.create_client(ResetEnv, "sim/reset")
        step = node.create_client(StepEnv, "sim/step")
        spec = call(node, executor, describe, DescribeEnv.Request(), timeout=60)
        assert (spec.env_id, spec.observation_dim, spec.action_dim) == ("Hopper-v5", 11, 3)

        before_reset = call(node, executor, step, StepEnv.Request(action=[0.0, 0.0, 0.0]))
        assert not before_reset.success and "reset" in before_reset.error

        assert call(node, executor, reset, ResetEnv.Request(seed=-1)).success
        bad_actions = {
            "wrong length": ([0.0, 0.0], "needs 3"),
            "nan": ([0.0, math.nan, 0.0], "not finite"),
            "inf": ([math.inf, 0.0, 0.0], "not finite"),
            "out of bounds": ([0.0, 1.5, 0.0], "outside the bounds"),
        }
        for name, (action, expected) in bad_actions.items():
            reply = call(node, executor, step, StepEnv.Request(action=action))
            assert not reply.success, name
            assert expected in reply.error, (name, reply.error)

        good = call(node, executor, step, StepEnv.Request(action=[0.1, -0.2, 0.3]))
        assert good.success, good.error
        assert good.transition.index == 0, "rejected actions must not use up an index"
        second = call(node, executor, step, StepEnv.Request(action=[0.1, -0.2, 0.3]))
        assert second.transition.index == 1
    assert processes.processes[0][1].poll() is None, "the simulator must stay up"


def test_clip_actions_clips_instead_of_rejecting(processes):
    processes.dcur("simulator", "node", "simulator", "--env", "Hopper-v5", "--clip-actions")
    with ros_client("clip_client") as (node, executor):
        reset = node.create_client(ResetEnv, "sim/reset")
        step = node.create_client(StepEnv, "sim/step")
        assert call(node, executor, reset, ResetEnv.Request(seed=5), timeout=60).success
        reply = call(node, executor, step, StepEnv.Request(action=[2.0, -3.0, 0.5]))
        assert reply.success, reply.error
        assert list(reply.transition.action) == [1.0, -1.0, 0.5]
        nan_reply = call(node, executor, step, StepEnv.Request(action=[math.nan, 0.0, 0.0]))
        assert not nan_reply.success

"""The simulator node answers wrong actions with an error reply and stays up."""

from __future__ import annotations

import math

import pytest
from dcur_interfaces.srv import ActEnv, DescribeEnv, ResetEnv, StepEnv

from tests.helpers.rosclient import call, ros_client

pytestmark = pytest.mark.timeout(120)


def test_wrong_actions_get_error_replies(processes):
    processes.dcur("simulator", "node", "simulator", "--env", "Hopper-v5", "--seed", "3")
    with ros_client("wrong_action_client") as (node, executor):
        describe = node.create_client(DescribeEnv, "sim/describe")
        reset = node.create_client(ResetEnv, "sim/reset")
        step = node.create_client(StepEnv, "sim/step")
        spec = call(node, executor, describe, DescribeEnv.Request(), timeout=60, resend_every=5)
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
        assert call(node, executor, reset, ResetEnv.Request(seed=5), timeout=60, resend_every=5).success
        reply = call(node, executor, step, StepEnv.Request(action=[2.0, -3.0, 0.5]))
        assert reply.success, reply.error
        assert list(reply.transition.action) == [1.0, -1.0, 0.5]
        nan_reply = call(node, executor, step, StepEnv.Request(action=[math.nan, 0.0, 0.0]))
        assert not nan_reply.success


def test_act_takes_a_segment_and_refuses_bad_ones(processes):
    """sim/act: random steps in one call, numbered on from sim/step's; bad requests get error replies."""
    import numpy as np

    from dcur_ros.acting import MAX_SEGMENT_STEPS, generator_state

    processes.dcur("simulator", "node", "simulator", "--env", "Pendulum-v1", "--seed", "3")
    with ros_client("act_client") as (node, executor):
        reset = node.create_client(ResetEnv, "sim/reset")
        step = node.create_client(StepEnv, "sim/step")
        act = node.create_client(ActEnv, "sim/act")
        obs = call(node, executor, reset, ResetEnv.Request(seed=-1), timeout=60).observation
        assert call(node, executor, step, StepEnv.Request(action=[0.5])).transition.index == 0

        rng = np.random.default_rng(7)
        request = ActEnv.Request(first_step=1, steps=30, start_steps=10**6, episode_length=1,
                                 max_episode_length=20, rng_state=generator_state(rng))
        request.observation = list(obs)
        reply = call(node, executor, act, request)
        assert reply.success, reply.error
        batch = reply.transitions
        assert (batch.first_index, batch.count) == (1, 30)
        expected = np.random.default_rng(7).uniform(-2.0, 2.0, size=(30, 1))
        np.testing.assert_array_equal(np.asarray(batch.actions).reshape(30, 1), expected)
        assert list(batch.episode[18:20]) == [0, 1]  # the loop's limit of 20 steps reached after 19 more
        assert reply.rng_state != request.rng_state

        too_long = ActEnv.Request(steps=MAX_SEGMENT_STEPS + 1, max_episode_length=20,
                                  rng_state=generator_state(rng))
        reply = call(node, executor, act, too_long)
        assert not reply.success and "at most" in reply.error
        no_policy = ActEnv.Request(steps=3, start_steps=0, max_episode_length=20,
                                   rng_state=generator_state(rng))
        reply = call(node, executor, act, no_policy)
        assert not reply.success and "has none" in reply.error
        assert call(node, executor, step, StepEnv.Request(action=[0.5])).transition.index == 31
    assert processes.processes[0][1].poll() is None, "the simulator must stay up"


def test_an_environment_without_a_time_limit_is_capped_alike_in_process_and_over_ros():
    """A max_ep_len under the environment's limit (1000 where none is registered) becomes its time limit,
    for the in-process environments and for the simulator node's max_episode_steps parameter alike."""
    import gymnasium

    from dcur_ros.launch.ros import max_episode_steps
    from dcur_ros.sim import make_envs

    env_id = "dcur-test/UnlimitedPendulum-v0"
    if env_id not in gymnasium.registry:
        gymnasium.register(env_id, entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv",
                           max_episode_steps=None)
    for max_ep_len, cap in ((500, 500), (1000, 0), (2000, 0)):
        env, test_env = make_envs(env_id, 0, max_ep_len)
        assert env.spec.max_episode_steps == test_env.spec.max_episode_steps == (cap or 1000)
        env.close()
        test_env.close()
        assert max_episode_steps(env_id, max_ep_len) == cap, max_ep_len

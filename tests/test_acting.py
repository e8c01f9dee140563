"""Segments of the teacher's loop (`dcur_ros.acting`): where they end, and the same steps
whether taken here or by a `SegmentServer` with a copy of the policy and the streams' states."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dcur_ros.acting import (
    MAX_SEGMENT_STEPS,
    Segment,
    SegmentResult,
    SegmentServer,
    act_segment,
    actor_parameters,
    episode_lengths_after,
    generator_state,
    is_decision_point,
    load_actor_parameters,
    policy_description,
    segment_from,
    set_generator_state,
    take_steps,
    torch_stream,
)
from dcur_ros.algos import make_agent
from dcur_ros.config import TrainConfig
from dcur_ros.envstate import CountingEnv
from dcur_ros.errors import DcurError
from dcur_ros.sim import Simulator

ENV = "Pendulum-v1"


def _same(a: SegmentResult, b: SegmentResult) -> None:
    assert len(a.transitions) == len(b.transitions)
    for x, y in zip(a.transitions, b.transitions, strict=True):
        assert (x.index, x.episode, x.step, x.terminated, x.truncated) == \
            (y.index, y.episode, y.step, y.terminated, y.truncated)
        for field in ("observation", "action", "next_observation"):
            np.testing.assert_array_equal(getattr(x, field), getattr(y, field))
        assert x.reward == y.reward
    np.testing.assert_array_equal(a.observation, b.observation)


def test_segments_end_at_every_update_and_epoch_end():
    cfg = TrainConfig(epochs=2, steps_per_epoch=300, update_after=100, update_every=50, start_steps=120)
    total = cfg.epochs * cfg.steps_per_epoch
    t, ends = 0, []
    while t < total:
        segment = segment_from(t, cfg, total, episode_length=0)
        assert segment.steps >= 1 and segment.start_steps == 120
        assert not any(is_decision_point(u, cfg) for u in range(t, segment.end - 1))
        ends.append(segment.end - 1)
        t = segment.end
    assert ends == [100, 150, 200, 250, 299, 300, 350, 400, 450, 500, 550, 599]
    assert ends == [u for u in range(total) if is_decision_point(u, cfg)]


def test_episode_lengths_after_count_the_loops_resets():
    env = Simulator(ENV, seed=1)
    obs = env.reset()
    segment = Segment(first_step=0, steps=75, start_steps=10**9, episode_length=20, max_episode_length=30)
    result = take_steps(env, segment, obs, None, np.random.default_rng(0))
    lengths = episode_lengths_after(result.transitions, segment)
    assert lengths[:10] == [*range(21, 30), 0]
    assert lengths[10:41] == [*range(1, 30), 0, 1]
    assert [t.episode for t in result.transitions][9:11] == [0, 1]  # reset after the 30th step


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_a_server_copy_takes_the_same_steps(algo):
    """What crosses ROS (actor parameters, policy JSON, generator states) reproduces the loop's steps."""
    torch.manual_seed(5)
    spec = Simulator(ENV, seed=1).spec
    agent = make_agent(algo, spec, None, [4])
    with torch.no_grad():  # not the initial weights, so a copy that kept its own would differ
        for p in agent.actor.parameters():
            p.add_(0.01 * torch.randn_like(p))
    segment = Segment(first_step=40, steps=120, start_steps=70, episode_length=150, max_episode_length=200)

    local_env, remote_env = Simulator(ENV, seed=1), Simulator(ENV, seed=1)
    obs = local_env.reset()
    assert np.array_equal(obs, remote_env.reset())
    rng = np.random.default_rng(9)
    state, torch_state = generator_state(rng), torch_stream(agent)

    local = take_steps(local_env, segment, obs, agent, rng)
    local_after, torch_after = generator_state(rng), torch_stream(agent)
    assert (torch_after != torch_state) == (algo == "sac")  # SAC samples its actions from the stream

    torch.manual_seed(123)  # the server process's torch stream is not the teacher's
    remote, rng_after, torch_bytes = SegmentServer().take(
        remote_env, segment, obs, policy_description(agent), actor_parameters(agent), 1, state, torch_state)
    _same(local, remote)
    assert rng_after == local_after
    assert torch_bytes == torch_after
    assert len(local.transitions) == 120 and local.transitions[0].index == 0
    episodes = [t.episode for t in local.transitions]
    assert episodes[49] + 1 == episodes[50] == episodes[119]  # the loop's limit (200) after 50 steps


def test_counting_env_counts_a_remote_segment_as_local_steps():
    class Remote:
        """A SegmentPort that takes the steps on its own environment (as the simulator node does)."""

        def __init__(self) -> None:
            self.env = Simulator(ENV, seed=2)
            self.spec = self.env.spec

        def reset(self):
            return self.env.reset()

        def step(self, action):
            return self.env.step(action)

        def act_segment(self, segment, observation, agent, rng):
            return take_steps(self.env, segment, observation, agent, rng)

    local, remote = CountingEnv(Simulator(ENV, seed=2), track_episode=True), CountingEnv(Remote(),
                                                                                        track_episode=True)
    segment = Segment(first_step=0, steps=260, start_steps=10**9, episode_length=0, max_episode_length=100)
    results = []
    for env in (local, remote):
        obs = env.reset()
        results.append(act_segment(env, segment, obs, None, np.random.default_rng(3)))
    _same(*results)
    assert local.state(results[0].observation) == remote.state(results[1].observation)
    assert remote.resets == 3 and len(remote.actions) == 60


def test_bad_requests_are_clear_errors():
    env = Simulator(ENV, seed=1)
    obs = env.reset()
    server, rng = SegmentServer(), np.random.default_rng(0)
    agent = make_agent("td3", env.spec, None, [0])
    policy = Segment(first_step=0, steps=5, start_steps=0, episode_length=0, max_episode_length=10)
    with pytest.raises(DcurError, match="at most"):
        server.take(env, Segment(0, MAX_SEGMENT_STEPS + 1, 10**9, 0, 10), obs, "", np.zeros(0, np.float32),
                    1, generator_state(rng), b"")
    with pytest.raises(DcurError, match="has none"):
        server.take(env, policy, obs, "", np.zeros(0, np.float32), 1, generator_state(rng), b"")
    with pytest.raises(DcurError, match="parameters"):
        server.take(env, policy, obs, policy_description(agent), np.zeros(7, np.float32), 1,
                    generator_state(rng), b"")
    with pytest.raises(DcurError, match="not a numpy generator state"):
        server.take(env, policy, obs, policy_description(agent), actor_parameters(agent), 1, "{", b"")
    with pytest.raises(DcurError, match="not a policy description"):
        server.take(env, policy, obs, '{"algo": "nope"}', actor_parameters(agent), 1, generator_state(rng),
                    b"")
    with pytest.raises(DcurError, match="not a state"):
        set_generator_state(rng, '{"bit_generator": "PCG64"}')


def test_actor_parameters_round_trip():
    spec = Simulator(ENV, seed=1).spec
    a, b = make_agent("td3", spec, None, [1]), make_agent("td3", spec, None, [2])
    load_actor_parameters(b, actor_parameters(a))
    for x, y in zip(a.actor.state_dict().values(), b.actor.state_dict().values(), strict=True):
        assert torch.equal(x, y)

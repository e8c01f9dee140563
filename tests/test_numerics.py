"""Runs compute with subnormal numbers flushed to zero (dcur_ros.algos.numerics)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from dcur_ros.acting import Segment, SegmentServer, actor_parameters, generator_state, policy_description
from dcur_ros.algos import make_agent
from dcur_ros.algos.nets import MemberAdam
from dcur_ros.algos.numerics import use_run_numerics
from dcur_ros.config import TrainConfig
from dcur_ros.sim import Simulator
from dcur_ros.teach import seed_run
from dcur_ros.transitions import EnvSpec

SUBNORMAL = 1e-40
SPEC = EnvSpec("Pendulum-v1", 3, 1, (-2.0,), (2.0,), 200)


def flushes() -> bool:
    """Whether torch on this thread turns a subnormal result into zero."""
    return torch.tensor([SUBNORMAL], dtype=torch.float32).mul(1.0).item() == 0.0


@pytest.fixture(autouse=True)
def kept_subnormals():
    torch.set_flush_denormal(False)
    assert not flushes()
    yield
    use_run_numerics()


def test_make_agent_flushes_before_building_networks():
    make_agent("td3", SPEC, None, [0])
    assert flushes()


def test_seed_run_flushes_and_sets_threads():
    seed_run(TrainConfig(seed=3, torch_threads=1))
    assert flushes()
    assert torch.get_num_threads() == 1


def test_threads_started_afterwards_inherit_the_mode():
    use_run_numerics()
    seen = []
    thread = threading.Thread(target=lambda: seen.append(flushes()))
    thread.start()
    thread.join()
    assert seen == [True]


def test_adam_moment_of_an_inactive_weight_goes_to_zero_not_subnormal():
    weight = torch.nn.Parameter(torch.ones(1, 4))
    optimizer = MemberAdam([weight], lr=1e-3, members=1)
    weight.grad = torch.ones(1, 4)
    optimizer.step()
    optimizer.state[weight]["exp_avg"].fill_(1.2e-38)  # just above the smallest normal float32
    weight.grad = torch.zeros(1, 4)  # an inactive unit: no gradient, the moment only decays
    use_run_numerics()
    optimizer.step()
    assert torch.count_nonzero(optimizer.state[weight]["exp_avg"]) == 0

    torch.set_flush_denormal(False)
    optimizer.state[weight]["exp_avg"].fill_(1.2e-38)
    optimizer.step()
    assert 0 < optimizer.state[weight]["exp_avg"][0, 0].item() < torch.finfo(torch.float32).tiny


def test_the_simulators_acting_copy_flushes_too():
    env = Simulator("Pendulum-v1", 0, None, True)
    agent = make_agent("td3", env.spec, None, [0])
    torch.set_flush_denormal(False)
    server = SegmentServer()
    segment = Segment(first_step=0, steps=3, start_steps=0, episode_length=0, max_episode_length=200)
    result, _, _ = server.take(env, segment, env.reset(), policy_description(agent), actor_parameters(agent),
                               1, generator_state(np.random.default_rng(0)), b"")
    assert len(result.transitions) == 3
    assert flushes()
    env.close()

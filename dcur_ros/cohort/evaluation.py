"""Test episodes of a whole cohort, stepped together with one batched forward per step.

Each member runs its `episodes` deterministic test episodes in its own test environment
(seeded as its single run's), one after another, exactly as `evaluation.evaluate` does
for one agent; at every step the members still testing act together through one
`CohortAgent.act` call (one forward for all, and on a GPU one host sync), then each
steps its own environment. A member that has finished its episodes draws no more
random numbers, so each member's results equal its own evaluation. BCQ draws its test
latents, as a single run's test episodes do (`dcur_ros.evaluator.policy_snapshot`), from
generators seeded with `evaluation_seed(member seed, epoch)`, leaving the members' own
acting streams alone.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import torch

from dcur_ros.cohort.agents import CohortAgent
from dcur_ros.evaluator import evaluation_seed
from dcur_ros.transitions import EnvPort, EvaluationResult


def evaluate_cohort(agent: CohortAgent, test_envs: Sequence[EnvPort], episodes: int, max_ep_len: int,
                    epoch: int, env_steps: Sequence[int], gradient_steps: int,
                    start_time: float) -> list[EvaluationResult]:
    """One `EvaluationResult` per member, as `evaluate` gives it for that member alone."""
    own_generators = getattr(agent, "act_generators", None)
    if own_generators is not None:
        agent.act_generators = [torch.Generator(device=g.device).manual_seed(evaluation_seed(seed, epoch))
                                for g, seed in zip(own_generators, agent.seeds, strict=True)]
    try:
        return _test_episodes(agent, test_envs, episodes, max_ep_len, epoch, env_steps, gradient_steps,
                              start_time)
    finally:
        if own_generators is not None:
            agent.act_generators = own_generators


def _test_episodes(agent: CohortAgent, test_envs: Sequence[EnvPort], episodes: int, max_ep_len: int,
                   epoch: int, env_steps: Sequence[int], gradient_steps: int,
                   start_time: float) -> list[EvaluationResult]:
    members = len(test_envs)
    unused = [np.random.default_rng(0)] * members  # deterministic actions draw nothing from these
    returns: list[list[float]] = [[] for _ in range(members)]
    lengths: list[list[int]] = [[] for _ in range(members)]
    obs = np.zeros((members, agent.spec.observation_dim), dtype=np.float64)
    ep_ret = [0.0] * members
    ep_len = [0] * members
    active: list[int] = []
    for m, env in enumerate(test_envs):
        if episodes > 0:
            obs[m] = env.reset()
            active.append(m)
    while active:
        actions = agent.act(obs, True, unused, active)
        still: list[int] = []
        for m in active:
            transition = test_envs[m].step(actions[m])
            ep_ret[m] += transition.reward
            ep_len[m] += 1
            obs[m] = transition.next_observation
            if transition.done or ep_len[m] >= max_ep_len:
                returns[m].append(ep_ret[m])
                lengths[m].append(ep_len[m])
                ep_ret[m], ep_len[m] = 0.0, 0
                if len(returns[m]) == episodes:
                    continue
                obs[m] = test_envs[m].reset()
            still.append(m)
        active = still
    wall_time = time.monotonic() - start_time
    return [EvaluationResult(epoch=epoch, env_steps=int(env_steps[m]), gradient_steps=gradient_steps,
                             episode_returns=tuple(returns[m]), episode_lengths=tuple(lengths[m]),
                             wall_time=wall_time) for m in range(members)]

"""The teacher: SpinningUp's online off-policy loop, recording its whole history.

Every transition the teacher sees goes to the sink (a bag writer in-process, or
nothing when the ROS logger records the simulator's topic), so the teacher data of
DCUR is exactly the teacher's logged environment interaction, in order.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import torch

from dcur_ros.buffers import ReplayBuffer
from dcur_ros.config import TrainConfig
from dcur_ros.errors import DcurError
from dcur_ros.evaluation import NOT_APPLICABLE, EpochRecord, UpdateStats, epoch_record, evaluate, mean_or_nan
from dcur_ros.transitions import EnvPort, EnvSpec, EpisodeResult, EvaluationResult, TransitionSink

if TYPE_CHECKING:
    from dcur_ros.algos import Agent

OnEpoch = Callable[[EpochRecord, EvaluationResult], None]
"""Called after every epoch with its log row and its test episodes."""


def seed_run(train_cfg: TrainConfig) -> np.random.Generator:
    """Seed torch and set its threads; the returned Generator is the loop's only numpy randomness."""
    torch.manual_seed(train_cfg.seed)
    torch.set_num_threads(train_cfg.torch_threads)
    return np.random.default_rng(train_cfg.seed)


def check_spec(agent: Agent, spec: EnvSpec, what: str) -> None:
    if (agent.spec.observation_dim, agent.spec.action_dim) != (spec.observation_dim, spec.action_dim):
        raise DcurError(
            f"{what} {spec.env_id} has obs_dim={spec.observation_dim}, act_dim={spec.action_dim}, "
            f"but the agent was built for obs_dim={agent.spec.observation_dim}, "
            f"act_dim={agent.spec.action_dim}"
        )


def run_teacher(
    agent: Agent,
    train_cfg: TrainConfig,
    env: EnvPort,
    test_env: EnvPort,
    sink: TransitionSink | None = None,
    on_epoch: OnEpoch | None = None,
) -> list[EpochRecord]:
    """Train `agent` online for epochs * steps_per_epoch environment steps.

    SpinningUp's loop: uniform random actions for the first `start_steps` steps,
    then `agent.act` with exploration; from step `update_after` on, every
    `update_every` steps do `update_every` updates on minibatches from the agent's
    own replay buffer (which holds every step); after every epoch, test the
    deterministic policy. Every transition, finished episode and evaluation goes to
    `sink`. Returns one `EpochRecord` per epoch.
    """
    train_cfg.validate()
    check_spec(agent, env.spec, "environment")
    check_spec(agent, test_env.spec, "test environment")
    rng = seed_run(train_cfg)
    spec = env.spec
    total_steps = train_cfg.epochs * train_cfg.steps_per_epoch
    buffer = ReplayBuffer(spec.observation_dim, spec.action_dim, total_steps)
    low = np.asarray(spec.action_low, dtype=np.float64)
    high = np.asarray(spec.action_high, dtype=np.float64)

    start_time = time.monotonic()
    records: list[EpochRecord] = []
    stats = UpdateStats()
    train_returns: list[float] = []
    gradient_steps = 0
    obs = env.reset()
    ep_ret, ep_len = 0.0, 0
    for t in range(total_steps):
        action = rng.uniform(low, high) if t < train_cfg.start_steps else agent.act(obs, False, rng)
        transition = env.step(action)
        if sink is not None:
            sink.write_transition(transition)
        ep_ret += transition.reward
        ep_len += 1
        buffer.add(transition.observation, transition.action, transition.reward,
                   transition.next_observation, transition.terminated)
        obs = transition.next_observation

        if transition.done or ep_len >= train_cfg.max_ep_len:
            train_returns.append(ep_ret)
            if sink is not None:
                sink.write_episode(EpisodeResult(
                    episode=transition.episode,
                    episode_return=ep_ret,
                    length=ep_len,
                    first_index=transition.index - ep_len + 1,
                    end_index=transition.index + 1,
                    terminated=transition.terminated,
                    truncated=not transition.terminated,
                    wall_time=time.monotonic() - start_time,
                ))
            obs = env.reset()
            ep_ret, ep_len = 0.0, 0

        if t >= train_cfg.update_after and t % train_cfg.update_every == 0:
            for j in range(train_cfg.update_every):
                # SpinningUp passes the block-local j as TD3's policy-delay timer.
                stats.add(agent.update(buffer.sample(agent.batch_size, rng), j))
            gradient_steps += train_cfg.update_every

        if (t + 1) % train_cfg.steps_per_epoch == 0:
            evaluation = evaluate(agent, test_env, train_cfg.num_test_episodes, train_cfg.max_ep_len,
                                  epoch=(t + 1) // train_cfg.steps_per_epoch, env_steps=t + 1,
                                  gradient_steps=gradient_steps, start_time=start_time)
            if sink is not None:
                sink.write_evaluation(evaluation)
            record = epoch_record(evaluation, stats, (NOT_APPLICABLE, NOT_APPLICABLE), NOT_APPLICABLE,
                                  mean_or_nan(train_returns))
            records.append(record)
            stats.clear()
            train_returns.clear()
            if on_epoch is not None:
                on_epoch(record, evaluation)
    return records

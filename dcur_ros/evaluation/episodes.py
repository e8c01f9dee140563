"""Deterministic test episodes (one routine for any number of members), and the per-epoch record
that every run logs."""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dcur_ros.algos.agent import UpdateStats
from dcur_ros.transitions import EnvPort, EvaluationResult

if TYPE_CHECKING:
    from dcur_ros.algos import Agent

NOT_APPLICABLE = -1
"""Integer columns that do not apply to a run (a teacher has no curriculum window)."""


@dataclass(frozen=True)
class EpochRecord:
    """One row of a run's per-epoch log (progress.csv).

    Losses and Q means average the epoch's gradient steps (NaN if there were none).
    `overlap` is the student's state overlap with the teacher window (NaN if not measured).
    A teacher has no curriculum window (window_low = window_high = -1), and its
    `student_buffer_size` is -1; a student has no training episodes of its own unless
    it runs online (train_return_mean is then the mean of its online episodes).
    """

    epoch: int
    env_steps: int
    gradient_steps: int
    test_return_mean: float
    test_return_std: float
    test_return_min: float
    test_return_max: float
    test_length_mean: float
    q1_mean: float
    q2_mean: float
    loss_q: float
    loss_pi: float
    window_low: int
    window_high: int
    student_buffer_size: int
    train_return_mean: float
    overlap: float
    wall_time: float


def mean_or_nan(values: Iterable[float]) -> float:
    values = list(values)
    return float(np.mean(values)) if values else math.nan


def evaluate(agent: Agent, test_env: EnvPort, episodes: int, max_ep_len: int, epoch: int, env_steps: int,
             gradient_steps: int, start_time: float) -> EvaluationResult:
    """`evaluate_members` for an agent of one member."""
    return evaluate_members(agent, [test_env], episodes, max_ep_len, epoch, [env_steps], gradient_steps,
                            start_time)[0]


def evaluate_members(agent: Agent, test_envs: Sequence[EnvPort], episodes: int, max_ep_len: int,
                     epoch: int, env_steps: Sequence[int], gradient_steps: int,
                     start_time: float) -> list[EvaluationResult]:
    """Each member's `episodes` test episodes with its deterministic policy, in `test_envs[m]`.

    Like SpinningUp's `test_agent`: each episode ends at termination, truncation, or
    `max_ep_len` steps. A member runs its episodes one after another; at every step the
    members still testing act together in one `act` call, then each steps its own
    environment, and a member that is done draws nothing more, so member m's results do
    not depend on the others. `start_time` is a `time.monotonic()` reading; the results'
    wall_time is relative to it.
    """
    members = len(test_envs)
    unused = [np.random.default_rng(0)] * members  # deterministic actions draw nothing from these
    returns: list[list[float]] = [[] for _ in range(members)]
    lengths: list[list[int]] = [[] for _ in range(members)]
    obs = np.zeros((members, agent.spec.observation_dim), dtype=np.float64)
    ep_ret, ep_len = [0.0] * members, [0] * members
    active = [m for m in range(members) if episodes > 0]
    for m in active:
        obs[m] = test_envs[m].reset()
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


def collect_states(agent: Agent, env: EnvPort, count: int, max_ep_len: int, member: int = 0) -> np.ndarray:
    """`count` states visited by member `member`'s deterministic policy (episodes restart as in testing)."""
    unused = [np.random.default_rng(0)] * agent.members
    states = np.empty((count, env.spec.observation_dim), dtype=np.float32)
    rows = np.zeros((agent.members, env.spec.observation_dim), dtype=np.float64)
    obs, ep_len = env.reset(), 0
    for i in range(count):
        states[i] = obs
        rows[member] = obs
        transition = env.step(agent.act(rows, True, unused, [member])[member])
        obs, ep_len = transition.next_observation, ep_len + 1
        if transition.done or ep_len >= max_ep_len:
            obs, ep_len = env.reset(), 0
    return states


def epoch_record(
    evaluation: EvaluationResult,
    stats: UpdateStats,
    window: tuple[int, int],
    student_buffer_size: int,
    train_return_mean: float,
    overlap: float = math.nan,
) -> EpochRecord:
    """The log row of one epoch from its evaluation and its update diagnostics."""
    return EpochRecord(
        epoch=evaluation.epoch,
        env_steps=evaluation.env_steps,
        gradient_steps=evaluation.gradient_steps,
        test_return_mean=evaluation.mean_return,
        test_return_std=evaluation.std_return,
        test_return_min=evaluation.min_return,
        test_return_max=evaluation.max_return,
        test_length_mean=evaluation.mean_length,
        q1_mean=stats.mean("q1"),
        q2_mean=stats.mean("q2"),
        loss_q=stats.mean("loss_q"),
        loss_pi=stats.mean("loss_pi"),
        window_low=int(window[0]),
        window_high=int(window[1]),
        student_buffer_size=int(student_buffer_size),
        train_return_mean=float(train_return_mean),
        overlap=float(overlap),
        wall_time=evaluation.wall_time,
    )

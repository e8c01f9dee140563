"""Deterministic test episodes, and the per-epoch record that every run logs."""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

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


class UpdateStats:
    """Running means of an epoch's update diagnostics (`loss_q`, `q1`, `q2`, `loss_pi`)."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, info: dict[str, float]) -> None:
        for key, value in info.items():
            self.sums[key] = self.sums.get(key, 0.0) + value
            self.counts[key] = self.counts.get(key, 0) + 1

    def mean(self, key: str) -> float:
        count = self.counts.get(key, 0)
        return self.sums[key] / count if count else math.nan

    def clear(self) -> None:
        self.sums.clear()
        self.counts.clear()


def mean_or_nan(values: Iterable[float]) -> float:
    values = list(values)
    return float(np.mean(values)) if values else math.nan


def evaluate(
    agent: Agent,
    test_env: EnvPort,
    episodes: int,
    max_ep_len: int,
    epoch: int,
    env_steps: int,
    gradient_steps: int,
    start_time: float,
) -> EvaluationResult:
    """Run `episodes` test episodes with the agent's deterministic policy.

    Like SpinningUp's `test_agent`: each episode ends at termination, truncation, or
    `max_ep_len` steps. `start_time` is a `time.monotonic()` reading; the result's
    wall_time is relative to it.
    """
    unused_rng = np.random.default_rng(0)  # deterministic actions draw nothing
    returns: list[float] = []
    lengths: list[int] = []
    for _ in range(episodes):
        obs = test_env.reset()
        ep_ret, ep_len = 0.0, 0
        while True:
            transition = test_env.step(agent.act(obs, True, unused_rng))
            ep_ret += transition.reward
            ep_len += 1
            obs = transition.next_observation
            if transition.done or ep_len >= max_ep_len:
                break
        returns.append(ep_ret)
        lengths.append(ep_len)
    return EvaluationResult(
        epoch=epoch,
        env_steps=env_steps,
        gradient_steps=gradient_steps,
        episode_returns=tuple(returns),
        episode_lengths=tuple(lengths),
        wall_time=time.monotonic() - start_time,
    )


def collect_states(agent: Agent, env: EnvPort, count: int, max_ep_len: int) -> np.ndarray:
    """`count` states visited by the deterministic policy (episodes restart as in testing)."""
    unused_rng = np.random.default_rng(0)
    states = np.empty((count, env.spec.observation_dim), dtype=np.float32)
    obs, ep_len = env.reset(), 0
    for i in range(count):
        states[i] = obs
        transition = env.step(agent.act(obs, True, unused_rng))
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

"""The transition record and the environment interface shared by every loop.

An `EnvPort` is anything that can be reset and stepped: a gymnasium environment in
this process (`dcur_ros.sim.Simulator`), or a simulator node reached over ROS
(`nodes.clients.SimulatorClient`). The training loops only see this interface,
which is why the same loop gives the same result in-process and over ROS.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from dcur_ros.errors import ContinuityError


@dataclass(frozen=True)
class EnvSpec:
    """What a student or teacher must know about an environment."""

    env_id: str
    observation_dim: int
    action_dim: int
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    max_episode_steps: int

    @property
    def act_limit(self) -> float:
        """The symmetric action bound that SpinningUp assumes (high[0])."""
        return float(self.action_high[0])


@dataclass(frozen=True)
class Transition:
    """One environment step of a producer's history; `index` has no gaps."""

    index: int
    episode: int
    step: int
    observation: np.ndarray
    action: np.ndarray
    reward: float
    next_observation: np.ndarray
    terminated: bool
    truncated: bool

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


@dataclass(frozen=True)
class EpisodeResult:
    """A finished episode: transitions [first_index, end_index)."""

    episode: int
    episode_return: float
    length: int
    first_index: int
    end_index: int
    terminated: bool
    truncated: bool
    wall_time: float


@dataclass(frozen=True)
class EvaluationResult:
    """The deterministic test episodes after one epoch."""

    epoch: int
    env_steps: int
    gradient_steps: int
    episode_returns: tuple[float, ...]
    episode_lengths: tuple[int, ...]
    wall_time: float

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.episode_returns))

    @property
    def std_return(self) -> float:
        return float(np.std(self.episode_returns))

    @property
    def min_return(self) -> float:
        return float(np.min(self.episode_returns))

    @property
    def max_return(self) -> float:
        return float(np.max(self.episode_returns))

    @property
    def mean_length(self) -> float:
        return float(np.mean(self.episode_lengths))


class EnvPort(Protocol):
    """An environment that a loop drives: reset, then step until done."""

    spec: EnvSpec

    def reset(self) -> np.ndarray:
        """Start a new episode and return its first observation (float64)."""
        ...

    def step(self, action: np.ndarray) -> Transition:
        """Apply `action` (float64) and return the transition it produced."""
        ...


class TransitionSink(Protocol):
    """Where a producer's history goes (a bag writer, or nothing over ROS)."""

    def write_transition(self, transition: Transition) -> None: ...

    def write_episode(self, episode: EpisodeResult) -> None: ...

    def write_evaluation(self, evaluation: EvaluationResult) -> None: ...


@dataclass
class TransitionArrays:
    """A run of consecutive transitions as numpy arrays (row i is index first_index + i)."""

    first_index: int
    episode: np.ndarray  # (n,) uint32
    step: np.ndarray  # (n,) uint32
    observations: np.ndarray  # (n, observation_dim) float64
    actions: np.ndarray  # (n, action_dim) float64
    rewards: np.ndarray  # (n,) float64
    next_observations: np.ndarray  # (n, observation_dim) float64
    terminated: np.ndarray  # (n,) bool
    truncated: np.ndarray  # (n,) bool

    def __len__(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def observation_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    def check_from_zero(self, where: str) -> TransitionArrays:
        """Return these arrays if they start at index 0, as teacher data must; ContinuityError if not."""
        if self.first_index != 0:
            raise ContinuityError(f"{where} starts at index {self.first_index}, not 0")
        return self

    def take(self, rows: np.ndarray, first_index: int) -> TransitionArrays:
        """These rows, in this order, renumbered from `first_index`."""
        return TransitionArrays(
            first_index=first_index,
            episode=self.episode[rows],
            step=self.step[rows],
            observations=self.observations[rows],
            actions=self.actions[rows],
            rewards=self.rewards[rows],
            next_observations=self.next_observations[rows],
            terminated=self.terminated[rows],
            truncated=self.truncated[rows],
        )

    def transitions(self) -> Iterator[Transition]:
        """The rows as Transitions with indices first_index, first_index + 1, ... (the inverse
        of `from_transitions`)."""
        for row in range(len(self)):
            yield Transition(
                index=self.first_index + row,
                episode=int(self.episode[row]),
                step=int(self.step[row]),
                observation=self.observations[row],
                action=self.actions[row],
                reward=float(self.rewards[row]),
                next_observation=self.next_observations[row],
                terminated=bool(self.terminated[row]),
                truncated=bool(self.truncated[row]),
            )

    @classmethod
    def from_transitions(cls, transitions: list[Transition]) -> TransitionArrays:
        if not transitions:
            raise ValueError("no transitions")
        return cls(
            first_index=transitions[0].index,
            episode=np.array([t.episode for t in transitions], dtype=np.uint32),
            step=np.array([t.step for t in transitions], dtype=np.uint32),
            observations=np.stack([t.observation for t in transitions]).astype(np.float64),
            actions=np.stack([t.action for t in transitions]).astype(np.float64),
            rewards=np.array([t.reward for t in transitions], dtype=np.float64),
            next_observations=np.stack([t.next_observation for t in transitions]).astype(np.float64),
            terminated=np.array([t.terminated for t in transitions], dtype=bool),
            truncated=np.array([t.truncated for t in transitions], dtype=bool),
        )


class RecordedTransitions:
    """Transitions [0, size) kept in the chunks they were recorded in: a recording that grows.

    `append` accepts only the next contiguous chunk (a gap or a repeat is a ContinuityError);
    `take(start, stop)` returns rows [start, stop) as one `TransitionArrays`, whatever chunks
    they lie in. A logger keeps one for the students that follow it, a live player another.
    """

    def __init__(self, observation_dim: int, action_dim: int) -> None:
        self.observation_dim, self.action_dim = int(observation_dim), int(action_dim)
        self._chunks: list[TransitionArrays] = []
        self._starts: list[int] = []
        self.size = 0

    def append(self, arrays: TransitionArrays) -> None:
        if arrays.first_index != self.size:
            what = "gap" if arrays.first_index > self.size else "repeat"
            raise ContinuityError(f"recording {what}: expected index {self.size}, got {arrays.first_index}")
        if (arrays.observation_dim, arrays.action_dim) != (self.observation_dim, self.action_dim):
            raise ContinuityError(f"recording of obs_dim={self.observation_dim}, act_dim={self.action_dim} "
                                  f"given obs_dim={arrays.observation_dim}, act_dim={arrays.action_dim}")
        if len(arrays):
            self._chunks.append(arrays)
            self._starts.append(arrays.first_index)
            self.size += len(arrays)

    def take(self, start: int, stop: int) -> TransitionArrays:
        """Rows [start, stop), clipped to what is recorded (maybe none)."""
        start, stop = max(0, int(start)), min(int(stop), self.size)
        if stop <= start:
            return empty_arrays(self.observation_dim, self.action_dim, start)
        first = bisect.bisect_right(self._starts, start) - 1
        parts = []
        for chunk in self._chunks[first:]:
            if chunk.first_index >= stop:
                break
            rows = np.arange(max(start, chunk.first_index), min(stop, chunk.first_index + len(chunk)))
            parts.append(chunk.take(rows - chunk.first_index, int(rows[0])))
        if len(parts) == 1:
            return parts[0]
        return TransitionArrays(first_index=start, **{
            name: np.concatenate([getattr(part, name) for part in parts])
            for name in ("episode", "step", "observations", "actions", "rewards", "next_observations",
                         "terminated", "truncated")})


def empty_arrays(observation_dim: int, action_dim: int, first_index: int = 0) -> TransitionArrays:
    """No transitions, of these dims."""
    return TransitionArrays(
        first_index=first_index, episode=np.zeros(0, np.uint32), step=np.zeros(0, np.uint32),
        observations=np.zeros((0, observation_dim)), actions=np.zeros((0, action_dim)), rewards=np.zeros(0),
        next_observations=np.zeros((0, observation_dim)), terminated=np.zeros(0, bool),
        truncated=np.zeros(0, bool))


def random_arrays(n: int, obs_dim: int = 11, act_dim: int = 3, first_index: int = 0, seed: int = 0,
                  episode_length: int = 400, terminal_fraction: float = 0.1) -> TransitionArrays:
    """`n` random transitions in episodes of `episode_length` steps (truncated at their end).

    Synthetic teacher data for exercising codecs, buffers and transfers without an environment
    (the tests and the benchmarks use it).
    """
    rng = np.random.default_rng(seed)
    index = np.arange(n)
    return TransitionArrays(
        first_index=first_index,
        episode=(index // episode_length).astype(np.uint32),
        step=(index % episode_length).astype(np.uint32),
        observations=rng.standard_normal((n, obs_dim)),
        actions=rng.uniform(-1, 1, (n, act_dim)),
        rewards=rng.standard_normal(n),
        next_observations=rng.standard_normal((n, obs_dim)),
        terminated=rng.random(n) < terminal_fraction,
        truncated=index % episode_length == episode_length - 1,
    )

"""The old `gym` API of the reference code (reset -> obs; step -> obs, reward, done, info), on gymnasium."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

spaces = gymnasium.spaces

made: list[OldApiEnv] = []
"""Every environment made, in order, so that the runner can save and restore their random streams."""

seed_base: int | None = None
"""Set by the runner: environment k made is seeded with seed_base + k at its first reset.

gym < 0.26 seeded an environment that nobody seeded from the operating system's entropy, so
the reference's test episodes were not reproducible. Here they are, and a resumed run continues
the same episodes."""


class OldApiEnv:
    """A gymnasium environment as gym 0.21 showed it: `done` is terminated or truncated."""

    def __init__(self, env: gymnasium.Env, seed: int | None) -> None:
        self.env = env
        self.observation_space = env.observation_space
        self.action_space = env.action_space
        self.spec = env.spec
        self._seed = seed

    def reset(self) -> np.ndarray:
        seed, self._seed = self._seed, None
        observation, _ = self.env.reset(seed=seed)
        return observation

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        if truncated and not terminated:
            info["TimeLimit.truncated"] = True
        return observation, float(reward), bool(terminated or truncated), info

    def random_state(self) -> dict[str, Any]:
        """The environment's own generator and whether its first reset (the seeded one) is still to come."""
        return {"pending_seed": self._seed, "bit_generator": self.env.unwrapped.np_random.bit_generator.state}

    def set_random_state(self, state: dict[str, Any]) -> None:
        self._seed = state["pending_seed"]
        if self._seed is None:
            self.env.reset(seed=0)
            self.env.unwrapped.np_random.bit_generator.state = state["bit_generator"]

    def close(self) -> None:
        self.env.close()

    def __str__(self) -> str:
        return f"<OldApiEnv {self.env}>"


def make(env_id: str, **kwargs: Any) -> OldApiEnv:
    """`gym.make`: a gymnasium environment (with its registered time limit) under the old API."""
    seed = None if seed_base is None else seed_base + len(made)
    env = OldApiEnv(gymnasium.make(env_id, **kwargs), seed)
    made.append(env)
    return env

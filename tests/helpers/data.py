"""Small synthetic teacher data for tests and benchmarks (no environment needed)."""

from __future__ import annotations

import numpy as np

from dcur_ros.transitions import TransitionArrays


def random_arrays(n: int, obs_dim: int = 11, act_dim: int = 3, first_index: int = 0, seed: int = 0,
                  episode_length: int = 400, terminal_fraction: float = 0.1) -> TransitionArrays:
    """`n` random transitions in episodes of `episode_length` steps (truncated at their end)."""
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

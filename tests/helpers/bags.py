"""A small synthetic teacher history for bag tests: transitions, their episodes, and provenance."""

from __future__ import annotations

import numpy as np

from dcur_ros.transitions import EpisodeResult, Transition

OBS, ACT = 11, 3
PROVENANCE: dict[str, object] = {
    "env_id": "Hopper-v4",
    "observation_dim": OBS,
    "action_dim": ACT,
    "action_low": (-1.0, -1.0, -1.0),
    "action_high": (1.0, 1.0, 1.0),
    "seed": 7,
    "algo": "td3",
    "hyperparameters": {"lr": 0.001, "hidden": [256, 256]},
    "producer": "in-process",
    "team.note": "passed through",
}


def make_history(n: int, episode_len: int = 10, seed: int = 0):
    """n transitions in episodes of `episode_len` (last one unfinished) and their EpisodeResults."""
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((n + 1, OBS))
    transitions, episodes = [], []
    for i in range(n):
        ep, step = divmod(i, episode_len)
        last = step == episode_len - 1
        transitions.append(
            Transition(
                index=i,
                episode=ep,
                step=step,
                observation=obs[i],
                action=np.tanh(obs[i, :ACT]),
                reward=float(obs[i, 0] * 0.5),
                next_observation=obs[i + 1],
                terminated=last and ep % 2 == 0,
                truncated=last and ep % 2 == 1,
            )
        )
        if last:
            first = i - episode_len + 1
            episodes.append(
                EpisodeResult(
                    episode=ep,
                    episode_return=float(sum(t.reward for t in transitions[first:])),
                    length=episode_len,
                    first_index=first,
                    end_index=i + 1,
                    terminated=ep % 2 == 0,
                    truncated=ep % 2 == 1,
                    wall_time=0.01 * i,
                )
            )
    return transitions, episodes

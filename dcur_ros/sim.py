"""A gymnasium environment behind the `EnvPort` interface, with a gap-free index.

The simulator node is a thin ROS wrapper around `Simulator`; in-process runs use it
directly. Both therefore produce the same transitions for the same seed.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from dcur_ros.errors import DcurError, InvalidAction
from dcur_ros.transitions import EnvSpec, EpisodeResult, Transition

EVAL_SEED_OFFSET = 10_000
"""Test environments are seeded with seed + EVAL_SEED_OFFSET, as SpinningUp keeps a
separate `test_env`; evaluation then never disturbs the training episodes."""


def make_env(env_id: str, max_episode_steps: int | None = None, **options: Any) -> gym.Env:
    """`gymnasium.make` with a one-line error for an unknown id; `options` are the env's own (render_mode)."""
    try:
        kwargs = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
        return gym.make(env_id, **kwargs, **options)
    except gym.error.Error as exc:
        raise DcurError(f"cannot make environment {env_id!r}: {exc}") from None


def env_spec_of(env: gym.Env, env_id: str) -> EnvSpec:
    obs_space, act_space = env.observation_space, env.action_space
    if not isinstance(act_space, gym.spaces.Box) or not isinstance(obs_space, gym.spaces.Box):
        raise DcurError(f"{env_id}: dcur-ros needs Box observation and action spaces")
    max_steps = env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1000
    return EnvSpec(
        env_id=env_id,
        observation_dim=int(np.prod(obs_space.shape)),
        action_dim=int(np.prod(act_space.shape)),
        action_low=tuple(float(x) for x in act_space.low.ravel()),
        action_high=tuple(float(x) for x in act_space.high.ravel()),
        max_episode_steps=int(max_steps),
    )


class Simulator:
    """One gymnasium environment with a global transition index.

    The first `reset()` seeds the environment with `seed`; later resets continue
    its random stream, as SpinningUp does. Every `step` returns a `Transition`
    whose index increases by one, across episodes, without gaps. A wrong action
    raises `InvalidAction` and leaves the environment untouched.

    `over` wraps an environment made elsewhere (a robot on ROS topics, say) in the same way.
    """

    def __init__(
        self,
        env_id: str,
        seed: int,
        max_episode_steps: int | None = None,
        clip_actions: bool = False,
        env: gym.Env | None = None,
        spec: EnvSpec | None = None,
    ) -> None:
        self.env = make_env(env_id, max_episode_steps) if env is None else env
        self.spec = env_spec_of(self.env, env_id) if spec is None else spec
        self.seed = seed
        self.clip_actions = clip_actions
        self._low = np.asarray(self.spec.action_low, dtype=np.float64)
        self._high = np.asarray(self.spec.action_high, dtype=np.float64)
        self._seeded = False
        self._obs: np.ndarray | None = None
        self._start_time = time.monotonic()
        self.next_index = 0
        self.episode = -1
        self.episode_step = 0
        self.episode_return = 0.0
        self.episode_first_index = 0

    @classmethod
    def over(cls, env: gym.Env, spec: EnvSpec, seed: int, clip_actions: bool = False) -> Simulator:
        """A Simulator of `env`, whose spaces and time limit `spec` gives (`env` enforces the limit)."""
        return cls(spec.env_id, seed, clip_actions=clip_actions, env=env, spec=spec)

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is None and not self._seeded:
            seed = self.seed
        obs, _ = self.env.reset(seed=seed)
        self._seeded = True
        self._obs = np.asarray(obs, dtype=np.float64).ravel()
        self.episode += 1
        self.episode_step = 0
        self.episode_return = 0.0
        self.episode_first_index = self.next_index
        return self._obs.copy()

    def validate_action(self, action: np.ndarray) -> np.ndarray:
        """The action as float64, or `InvalidAction` naming what is wrong with it."""
        action = np.asarray(action, dtype=np.float64).ravel()
        if action.shape[0] != self.spec.action_dim:
            raise InvalidAction(
                f"action has {action.shape[0]} values, {self.spec.env_id} needs {self.spec.action_dim}"
            )
        if not np.all(np.isfinite(action)):
            raise InvalidAction(f"action is not finite: {action.tolist()}")
        if self.clip_actions:
            return np.clip(action, self._low, self._high)
        if np.any(action < self._low) or np.any(action > self._high):
            raise InvalidAction(
                f"action {action.tolist()} is outside the bounds "
                f"[{list(self.spec.action_low)}, {list(self.spec.action_high)}]"
            )
        return action

    def step(self, action: np.ndarray) -> Transition:
        if self._obs is None:
            raise InvalidAction("step before reset: call reset first")
        action = self.validate_action(action)
        next_obs, reward, terminated, truncated, _ = self.env.step(action)
        next_obs = np.asarray(next_obs, dtype=np.float64).ravel()
        transition = Transition(
            index=self.next_index,
            episode=self.episode,
            step=self.episode_step,
            observation=self._obs,
            action=action,
            reward=float(reward),
            next_observation=next_obs,
            terminated=bool(terminated),
            truncated=bool(truncated),
        )
        self.next_index += 1
        self.episode_step += 1
        self.episode_return += float(reward)
        self._obs = None if transition.done else next_obs
        return transition

    def finished_episode(self, transition: Transition) -> EpisodeResult | None:
        """The episode result if `transition` ended its episode, else None."""
        if not transition.done:
            return None
        return EpisodeResult(
            episode=transition.episode,
            episode_return=self.episode_return,
            length=self.episode_step,
            first_index=self.episode_first_index,
            end_index=transition.index + 1,
            terminated=transition.terminated,
            truncated=transition.truncated,
            wall_time=time.monotonic() - self._start_time,
        )

    def close(self) -> None:
        self.env.close()


def episode_limit(spec: EnvSpec, max_ep_len: int) -> int | None:
    """`max_ep_len` where it cuts the environment's episodes shorter than its own time limit, else None.

    The shorter cap becomes the environment's own time limit, so the bag marks it as truncation.
    An environment registered without a limit has 1000 (`env_spec_of`), in-process and over ROS alike.
    """
    return max_ep_len if max_ep_len < spec.max_episode_steps else None


def make_simulator(env_id: str, seed: int, max_ep_len: int) -> Simulator:
    """`Simulator(env_id, seed)` with its `episode_limit`."""
    env = Simulator(env_id, seed)
    limit = episode_limit(env.spec, max_ep_len)
    if limit is None:
        return env
    env.close()
    return Simulator(env_id, seed, max_episode_steps=limit)


def make_envs(env_id: str, seed: int, max_ep_len: int) -> tuple[Simulator, Simulator]:
    """Training env (seed) and test env (seed + EVAL_SEED_OFFSET), capped at max_ep_len steps."""
    return (make_simulator(env_id, seed, max_ep_len),
            make_simulator(env_id, seed + EVAL_SEED_OFFSET, max_ep_len))

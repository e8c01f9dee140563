"""Teacher data from the final policy rolled out with noise (DCUR appendix, "Roll out Snapshot Plus Noise").

Instead of the teacher's logged training history, the teacher data can be a rollout of
the final teacher policy pi_{theta_T} with noise injected for diverse coverage. The
paper defines two noise models; `NoiseSpec` holds either one:

* Gaussian, ``gaussian:max_std=LAMBDA,prob=XI``. For each episode k a standard
  deviation sigma_k ~ Unif(0, Lambda) is drawn and kept fixed for the whole episode;
  at every step, with probability xi, a_t = pi(s_t) + eps_t with
  eps_t ~ N(0, sigma_k^2 I), otherwise a_t = pi(s_t) (noise-free). The paper tried
  Lambda in {0, 0.25, ..., 1.5} and xi in {0.5, 0.75, 0.9}.
* Uniform, ``uniform:max_prob=XI_MAX``. For each episode k a probability
  xi_k ~ Unif(0, Xi) is drawn and kept fixed; at every step, with probability xi_k,
  the policy is ignored and a_t = eps_t with each component drawn uniformly and
  independently from the full action range, otherwise a_t = pi(s_t). The paper writes
  eps_t ~ Unif(-1, 1) for its [-1, 1]-bounded environments; here the range is the
  environment's own [low, high]. The paper tried Xi in {0.5, 1.0}.

pi(s_t) is the deterministic policy (`agent.act(obs, deterministic=True, ...)`).
Gaussian-noised actions are clipped to the action bounds, as TD3's exploration noise is
(the paper does not say; without clipping the environment would reject them). Every
random draw (sigma_k / xi_k, the coin per step, eps_t) comes from the one numpy
Generator passed to `rollout`, in a fixed order, so the same seed gives the same data.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvPort, EpisodeResult, TransitionSink

if TYPE_CHECKING:
    from dcur_ros.algos import Agent

GAUSSIAN = "gaussian"
UNIFORM = "uniform"


@dataclass(frozen=True)
class NoiseSpec:
    """One of the paper's two rollout noise models (see the module docstring).

    `kind` is ``"gaussian"`` (with `max_std` = Lambda and `prob` = xi) or
    ``"uniform"`` (with `max_prob` = Xi); the other fields are None.
    """

    kind: str
    max_std: float | None = None
    """Gaussian Lambda: sigma_k ~ Unif(0, Lambda) per episode (>= 0)."""
    prob: float | None = None
    """Gaussian xi: the probability of a noisy action at each step (in [0, 1])."""
    max_prob: float | None = None
    """Uniform Xi: xi_k ~ Unif(0, Xi) per episode (in [0, 1])."""

    KEYS: ClassVar[dict[str, tuple[str, ...]]] = {GAUSSIAN: ("max_std", "prob"), UNIFORM: ("max_prob",)}

    def __post_init__(self) -> None:
        keys = self.KEYS.get(self.kind)
        if keys is None:
            raise DcurError(f"unknown noise kind {self.kind!r}; choose one of {', '.join(self.KEYS)}")
        for name in ("max_std", "prob", "max_prob"):
            value = getattr(self, name)
            if name not in keys:
                if value is not None:
                    raise DcurError(f"{self.kind} noise takes no {name}; its keys are {', '.join(keys)}")
                continue
            if value is None:
                raise DcurError(f"{self.kind} noise needs {name} (e.g. {self.example()})")
            if not math.isfinite(value):
                raise DcurError(f"noise {name}={value} is not a finite number")
            if value < 0:
                raise DcurError(f"noise {name}={value} must not be negative")
            if name != "max_std" and value > 1:
                raise DcurError(f"noise {name}={value} is a probability and must be at most 1")

    @classmethod
    def parse(cls, text: str) -> NoiseSpec:
        """``gaussian:max_std=0.5,prob=0.9`` or ``uniform:max_prob=0.5`` to a NoiseSpec.

        Raises a one-line DcurError for an unknown kind or key, a repeated or missing
        key, a value that is not a number, a negative value, or a probability above 1.
        """
        kind, _, rest = text.strip().partition(":")
        kind = kind.strip().lower()
        if kind not in cls.KEYS:
            raise DcurError(f"unknown noise kind {kind!r} in {text!r}; use {cls._examples()}")
        values: dict[str, float] = {}
        for item in (part.strip() for part in rest.split(",")):
            if not item:
                continue
            key, eq, raw = item.partition("=")
            key = key.strip()
            if not eq:
                raise DcurError(f"noise {text!r}: {item!r} is not KEY=VALUE")
            if key not in cls.KEYS[kind]:
                raise DcurError(
                    f"noise {text!r}: unknown key {key!r} for {kind} noise; its keys are "
                    f"{', '.join(cls.KEYS[kind])}"
                )
            if key in values:
                raise DcurError(f"noise {text!r}: {key} is given twice")
            try:
                values[key] = float(raw)
            except ValueError:
                raise DcurError(f"noise {text!r}: {key}={raw.strip()!r} is not a number") from None
        missing = [key for key in cls.KEYS[kind] if key not in values]
        if missing:
            raise DcurError(f"noise {text!r} lacks {', '.join(missing)} (e.g. {cls.example_of(kind)})")
        return cls(kind=kind, **values)

    @classmethod
    def example_of(cls, kind: str) -> str:
        return "gaussian:max_std=0.5,prob=0.9" if kind == GAUSSIAN else "uniform:max_prob=0.5"

    @classmethod
    def _examples(cls) -> str:
        return " or ".join(cls.example_of(kind) for kind in cls.KEYS)

    def example(self) -> str:
        return self.example_of(self.kind)

    @property
    def spec(self) -> str:
        """The canonical string, which `parse` turns back into this NoiseSpec."""
        params = ",".join(f"{key}={getattr(self, key):g}" for key in self.KEYS[self.kind])
        return f"{self.kind}:{params}"

    def __str__(self) -> str:
        return self.spec

    def sample_episode(self, rng: np.random.Generator) -> EpisodeNoise:
        """The noise of one episode k: sigma_k ~ Unif(0, Lambda) with xi, or xi_k ~ Unif(0, Xi)."""
        if self.kind == GAUSSIAN:
            assert self.max_std is not None and self.prob is not None
            return EpisodeNoise(kind=self.kind, prob=self.prob, std=float(rng.uniform(0.0, self.max_std)))
        assert self.max_prob is not None
        return EpisodeNoise(kind=self.kind, prob=float(rng.uniform(0.0, self.max_prob)), std=None)


@dataclass(frozen=True)
class EpisodeNoise:
    """The noise fixed for one episode: `prob` is xi (Gaussian) or xi_k (uniform); `std` is sigma_k."""

    kind: str
    prob: float
    std: float | None

    @property
    def parameter(self) -> float:
        """The per-episode draw: sigma_k for Gaussian noise, xi_k for uniform noise."""
        return self.std if self.std is not None else self.prob

    def action(
        self,
        policy: Callable[[np.ndarray], np.ndarray],
        obs: np.ndarray,
        low: np.ndarray,
        high: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, bool]:
        """a_t for s_t = `obs` and whether it is noisy; `policy(obs)` is pi(s_t).

        One coin u ~ Unif[0, 1) is drawn per step and the action is noisy when u < prob.
        Gaussian: clip(pi(s_t) + sigma_k z, low, high) with z ~ N(0, I); uniform:
        Unif(low, high) per component (pi is not evaluated then).
        """
        noisy = bool(rng.random() < self.prob)
        if self.kind == GAUSSIAN:
            action = np.asarray(policy(obs), dtype=np.float64)
            if noisy:
                assert self.std is not None
                action = np.clip(action + self.std * rng.standard_normal(action.shape), low, high)
            return action, noisy
        if noisy:
            return rng.uniform(low, high), True
        return np.asarray(policy(obs), dtype=np.float64), False


@dataclass
class RolloutSummary:
    """What a rollout produced; `episode_noise[k]` is sigma_k (Gaussian) or xi_k (uniform)."""

    noise: str
    steps: int
    noisy_steps: int = 0
    episode_returns: list[float] = field(default_factory=list)
    episode_lengths: list[int] = field(default_factory=list)
    episode_noise: list[float] = field(default_factory=list)
    unfinished_steps: int = 0
    """Steps of the last episode, cut by `steps` before it ended (no episode message)."""
    wall_time: float = 0.0

    @property
    def episodes(self) -> int:
        """Finished episodes (each one has an episode message in the sink)."""
        return len(self.episode_returns)

    @property
    def mean_return(self) -> float | None:
        """Mean return of the finished episodes, None when none finished."""
        return float(np.mean(self.episode_returns)) if self.episode_returns else None

    @property
    def noisy_fraction(self) -> float:
        """Fraction of the steps whose action was noisy."""
        return self.noisy_steps / self.steps if self.steps else 0.0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (rollout.json)."""
        return {
            "noise": self.noise,
            "steps": self.steps,
            "episodes": self.episodes,
            "mean_return": self.mean_return,
            "noisy_steps": self.noisy_steps,
            "noisy_fraction": self.noisy_fraction,
            "unfinished_steps": self.unfinished_steps,
            "episode_returns": self.episode_returns,
            "episode_lengths": self.episode_lengths,
            "episode_noise": self.episode_noise,
            "wall_time": self.wall_time,
        }


def rollout(
    agent: Agent,
    env: EnvPort,
    noise: NoiseSpec,
    steps: int,
    max_ep_len: int,
    rng: np.random.Generator,
    sink: TransitionSink,
    on_steps: Callable[[int], None] | None = None,
) -> RolloutSummary:
    """Roll out the final teacher policy pi_{theta_T} with `noise` for `steps` env steps.

    Resets `env`, then steps it with the noisy actions of `noise` (see the module
    docstring): the per-episode draw (sigma_k or xi_k) happens at every reset. Every
    transition goes to `sink` as the environment returned it (its gap-free index),
    and every finished episode as an `EpisodeResult`. An episode ends when the env
    says so or after `max_ep_len` steps; in the latter case the last transition is
    marked truncated (the data then bootstraps there, as the teacher loop's cut does).
    An episode cut by the end of `steps` gets no episode message. `on_steps(n)` is
    called with the number of steps done since its last call (progress bars).
    All randomness comes from `rng`.
    """
    from dcur_ros.teach import check_spec

    if steps <= 0:
        raise DcurError(f"rollout steps must be positive, got {steps}")
    if max_ep_len <= 0:
        raise DcurError(f"max_ep_len must be positive, got {max_ep_len}")
    spec = env.spec
    check_spec(agent, spec, "environment")
    low = np.asarray(spec.action_low, dtype=np.float64)
    high = np.asarray(spec.action_high, dtype=np.float64)
    summary = RolloutSummary(noise=noise.spec, steps=steps)
    start_time = time.monotonic()
    reported = 0

    def policy(state: np.ndarray) -> np.ndarray:
        return agent.act(state, True, rng)  # deterministic: pi_{theta_T}(s_t), draws nothing

    obs = env.reset()
    episode_noise = noise.sample_episode(rng)
    ep_ret, ep_len = 0.0, 0
    for t in range(steps):
        action, noisy = episode_noise.action(policy, obs, low, high, rng)
        summary.noisy_steps += noisy
        transition = env.step(action)
        ep_ret += transition.reward
        ep_len += 1
        if not transition.done and ep_len >= max_ep_len:
            transition = dataclasses.replace(transition, truncated=True)
        sink.write_transition(transition)
        obs = transition.next_observation
        if transition.done:
            sink.write_episode(EpisodeResult(
                episode=transition.episode,
                episode_return=ep_ret,
                length=ep_len,
                first_index=transition.index - ep_len + 1,
                end_index=transition.index + 1,
                terminated=transition.terminated,
                truncated=transition.truncated,
                wall_time=time.monotonic() - start_time,
            ))
            summary.episode_returns.append(ep_ret)
            summary.episode_lengths.append(ep_len)
            summary.episode_noise.append(episode_noise.parameter)
            if on_steps is not None:
                on_steps(t + 1 - reported)
                reported = t + 1
            if t + 1 < steps:
                obs = env.reset()
                episode_noise = noise.sample_episode(rng)
            ep_ret, ep_len = 0.0, 0
    summary.unfinished_steps = ep_len
    summary.wall_time = time.monotonic() - start_time
    if on_steps is not None and steps > reported:
        on_steps(steps - reported)
    return summary

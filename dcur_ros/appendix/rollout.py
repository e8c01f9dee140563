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

**What is stored.** By default (``filter_noisy=True``) only the noise-free steps are
stored and `steps` counts *stored* tuples, which is what the original DCUR code did: DanielTakeshi/DCUR,
`spinup/teaching/load_policy.py`, `run_policy` loops ``while replay_buffer.size <
size`` and stores ``(o, a, r, o2, d)`` only ``if filter_samples == 'filter' and (not
random_act)``, where `random_act` is the per-step coin that applied the noise; its
`sample_varepsilon` asserts that every noise model is run with 'filter' ("The buffer
should only contain tuples w/NOISE-FREE actions"). Its `uniformeps_0.0_LAMBDA_XI_filter`
is the Gaussian model here and `nonaddunif_0.0_XI_filter` the uniform one. The noisy
steps are still taken in the environment, so the stored states are those the noisy
policy visits; they just never reach the data. With ``filter_noisy=False`` (``dcur
rollout --no-filter``) every environment step is stored, noisy or not, and `steps`
counts environment steps. The original's buffer was a flat array
of tuples with no episode structure; a bag also has episodes, and in filter mode they
are kept consistent this way:

* every stored tuple is an environment transition exactly as the environment returned
  it, (s_t, pi(s_t), r_t, s_{t+1}, terminated, truncated): a valid transition on its own,
  with its own true successor state. Consecutive stored tuples need not chain (a dropped
  noisy step may lie between them, so s' of one is then not s of the next); no tuple is
  stitched together from two steps;
* `index` counts stored tuples, gap-free from 0;
* a bag episode is the stored part of one environment episode; environment episodes
  with no stored tuple have no bag episode, so `episode` numbers the episodes that have
  stored tuples, from 0, and `step` counts the tuple's position among its episode's
  stored tuples (0, 1, ...), not the environment step;
* an episode message spans its stored tuples: `length` is their number and
  `episode_return` the sum of their rewards (the noisy steps' rewards are not in the
  data), and `terminated`/`truncated` are those of its last stored tuple. When the
  episode's final environment step was noisy, that last stored tuple is neither, and
  neither is the message: no flag is invented (students bootstrap on `terminated` only,
  and this s' is a real non-terminal state);
* the real environment episodes (their full return and length, the behaviour policy's
  performance, which the original logged as EpRet/EpLen) are in `RolloutSummary`.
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
from dcur_ros.transitions import EnvPort, EpisodeResult, Transition, TransitionSink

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

    def check_filterable(self) -> None:
        """Raise DcurError if this noise never takes a noise-free step (nothing to store).

        Only Gaussian noise with prob = 1 does: the uniform model's xi_k ~ Unif(0, Xi) is
        below 1 almost surely.
        """
        if self.kind == GAUSSIAN and self.prob == 1:
            raise DcurError(f"noise {self.spec} is noisy at every step, so storing only the noise-free "
                            "steps would store nothing; use prob < 1, or --no-filter to store every step")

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
    """What a rollout produced.

    `steps` is the number of transitions stored in the sink. The `episode_*` lists
    describe the finished *environment* episodes: `episode_returns[k]` and
    `episode_lengths[k]` are the full return and length of environment episode k
    (noisy steps included), `episode_noise[k]` its sigma_k (Gaussian) or xi_k (uniform).
    Without `filter` every environment step is stored, so these equal the bag's episode
    messages; with `filter` the messages describe only the stored tuples (see the module
    docstring).
    """

    noise: str
    steps: int
    filter: bool = False
    """True when only the noise-free steps were stored (the original's 'filter' mode)."""
    env_steps: int = 0
    """Environment steps taken; equals `steps` without `filter`."""
    noisy_steps: int = 0
    """Environment steps whose action was noisy (with `filter`, none of them is stored)."""
    stored_episodes: int = 0
    """Episode messages written to the sink (finished episodes with a stored tuple)."""
    episode_returns: list[float] = field(default_factory=list)
    episode_lengths: list[int] = field(default_factory=list)
    episode_noise: list[float] = field(default_factory=list)
    unfinished_steps: int = 0
    """Stored tuples of the last episode, cut by `steps` before it ended (no episode message)."""
    wall_time: float = 0.0

    @property
    def episodes(self) -> int:
        """Finished environment episodes (without `filter`, each one has an episode message)."""
        return len(self.episode_returns)

    @property
    def mean_return(self) -> float | None:
        """Mean environment return of the finished episodes, None when none finished."""
        return float(np.mean(self.episode_returns)) if self.episode_returns else None

    @property
    def noisy_fraction(self) -> float:
        """Fraction of the environment steps whose action was noisy."""
        return self.noisy_steps / self.env_steps if self.env_steps else 0.0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (rollout.json)."""
        return {
            "noise": self.noise,
            "filter": self.filter,
            "steps": self.steps,
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "stored_episodes": self.stored_episodes,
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
    *,
    filter_noisy: bool = True,
) -> RolloutSummary:
    """Roll out the final teacher policy pi_{theta_T} with `noise` until `steps` transitions are stored.

    Resets `env`, then steps it with the noisy actions of `noise` (see the module
    docstring): the per-episode draw (sigma_k or xi_k) happens at every reset. An
    episode ends when the env says so or after `max_ep_len` steps; in the latter case
    the last transition is marked truncated (the data then bootstraps there, as the
    teacher loop's cut does).

    With `filter_noisy` (the default, the original DCUR code's 'filter' mode) only the
    noise-free steps are stored and `steps` counts stored tuples; they are renumbered
    (index, episode, step) as the module docstring describes, so the bag stays gap-free
    and consistent. Without it every environment step is stored, so `steps` is the
    number of environment steps; every transition goes to `sink` as the environment
    returned it (its gap-free index), and every finished episode as an `EpisodeResult`.
    Raises DcurError if the noise is never noise-free (`NoiseSpec.check_filterable`).

    The rollout ends as soon as the `steps`-th transition is stored; an episode cut
    there gets no episode message. `on_steps(n)` is called with the number of
    transitions stored since its last call (progress bars). All randomness comes from
    `rng`, in the same order in both modes (the same seed takes the same environment
    steps; filtering only decides which of them are stored).
    """
    from dcur_ros.teach import check_spec  # torch; the CLI imports this module to parse --noise

    if steps <= 0:
        raise DcurError(f"rollout steps must be positive, got {steps}")
    if max_ep_len <= 0:
        raise DcurError(f"max_ep_len must be positive, got {max_ep_len}")
    if filter_noisy:
        noise.check_filterable()
    spec = env.spec
    check_spec(agent, spec, "environment")
    low = np.asarray(spec.action_low, dtype=np.float64)
    high = np.asarray(spec.action_high, dtype=np.float64)
    summary = RolloutSummary(noise=noise.spec, steps=steps, filter=bool(filter_noisy))
    start_time = time.monotonic()
    reported = 0

    def policy(state: np.ndarray) -> np.ndarray:
        return agent.act(state, True, rng)  # deterministic: pi_{theta_T}(s_t), draws nothing

    obs = env.reset()
    episode_noise = noise.sample_episode(rng)
    ep_ret, ep_len = 0.0, 0  # the environment episode
    stored = 0  # transitions in the sink
    stored_episodes = 0  # bag episodes begun (numbers 0, 1, ...)
    ep_stored_ret = 0.0  # filter mode: the reward of this environment episode's stored tuples
    last: Transition | None = None  # the last stored transition of this environment episode
    while stored < steps:
        action, noisy = episode_noise.action(policy, obs, low, high, rng)
        summary.noisy_steps += noisy
        transition = env.step(action)
        summary.env_steps += 1
        ep_ret += transition.reward
        ep_len += 1
        if not transition.done and ep_len >= max_ep_len:
            transition = dataclasses.replace(transition, truncated=True)
        obs = transition.next_observation
        if not (filter_noisy and noisy):
            if filter_noisy:
                if last is None:  # this episode's first stored tuple begins a bag episode
                    stored_episodes += 1
                transition = dataclasses.replace(
                    transition, index=stored, episode=stored_episodes - 1,
                    step=0 if last is None else last.step + 1)
                ep_stored_ret += transition.reward
            sink.write_transition(transition)
            stored += 1
            last = transition
        if transition.done:
            if last is not None:
                # Without filtering, last is this very transition and the episode is all of it.
                length = last.step + 1 if filter_noisy else ep_len
                sink.write_episode(EpisodeResult(
                    episode=last.episode,
                    episode_return=ep_stored_ret if filter_noisy else ep_ret,
                    length=length,
                    first_index=last.index - length + 1,
                    end_index=last.index + 1,
                    terminated=last.terminated,
                    truncated=last.truncated,
                    wall_time=time.monotonic() - start_time,
                ))
                summary.stored_episodes += 1
            summary.episode_returns.append(ep_ret)
            summary.episode_lengths.append(ep_len)
            summary.episode_noise.append(episode_noise.parameter)
            if on_steps is not None and stored > reported:
                on_steps(stored - reported)
                reported = stored
            if stored < steps:
                obs = env.reset()
                episode_noise = noise.sample_episode(rng)
            ep_ret, ep_len, ep_stored_ret, last = 0.0, 0, 0.0, None
    if last is not None:  # the last episode was cut by `steps`: its stored tuples have no message
        summary.unfinished_steps = last.step + 1 if filter_noisy else ep_len
    summary.wall_time = time.monotonic() - start_time
    if on_steps is not None and steps > reported:
        on_steps(steps - reported)
    return summary

"""Every hyperparameter of the teachers and students, in one visible place.

The defaults are SpinningUp's TD3/SAC defaults (which DCUR uses unchanged, apart from
250 epochs = 1M steps) and Fujimoto et al.'s continuous BCQ defaults. Every value can be
overridden from the command line with `--set key=value`; see `apply_overrides`.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from typing import Any, TypeVar, Union

from dcur_ros.errors import DcurError


@dataclass(frozen=True)
class TD3Config:
    """TD3 (Fujimoto et al. 2018) as in SpinningUp's PyTorch `td3`."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor and of each of the two critics (ReLU)."""
    gamma: float = 0.99
    """Discount factor."""
    polyak: float = 0.995
    """Target networks move as targ <- polyak * targ + (1 - polyak) * online."""
    pi_lr: float = 1e-3
    """Adam learning rate of the actor."""
    q_lr: float = 1e-3
    """Adam learning rate of the twin critics."""
    batch_size: int = 100
    """Minibatch size of every gradient update."""
    act_noise: float = 0.1
    """Std of the Gaussian exploration noise added to the actor's action when acting."""
    target_noise: float = 0.2
    """Std of the target policy smoothing noise added to the target action."""
    noise_clip: float = 0.5
    """The target policy smoothing noise is clipped to [-noise_clip, noise_clip]."""
    policy_delay: int = 2
    """The actor and the targets are updated on every `policy_delay`-th critic update."""

    def validate(self) -> None:
        _check_sizes(self.hidden_sizes)
        _check_range("gamma", self.gamma, 0.0, 1.0)
        _check_range("polyak", self.polyak, 0.0, 1.0)
        _check_positive(pi_lr=self.pi_lr, q_lr=self.q_lr, batch_size=self.batch_size,
                        policy_delay=self.policy_delay)
        _check_nonnegative(act_noise=self.act_noise, target_noise=self.target_noise,
                           noise_clip=self.noise_clip)


@dataclass(frozen=True)
class SACConfig:
    """SAC (Haarnoja et al. 2018) as in SpinningUp's PyTorch `sac`."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor and of each of the two critics (ReLU)."""
    gamma: float = 0.99
    """Discount factor."""
    polyak: float = 0.995
    """Target critics move as targ <- polyak * targ + (1 - polyak) * online (every update)."""
    lr: float = 1e-3
    """Adam learning rate of the actor, the critics, and (if learned) the temperature."""
    alpha: float = 0.2
    """Entropy temperature; the initial value when `learn_alpha` is true."""
    learn_alpha: bool = False
    """Tune alpha towards `target_entropy` (SpinningUp keeps alpha fixed)."""
    target_entropy: float | None = None
    """Entropy target when alpha is learned; None means -act_dim."""
    batch_size: int = 100
    """Minibatch size of every gradient update."""

    def validate(self) -> None:
        _check_sizes(self.hidden_sizes)
        _check_range("gamma", self.gamma, 0.0, 1.0)
        _check_range("polyak", self.polyak, 0.0, 1.0)
        _check_positive(lr=self.lr, batch_size=self.batch_size)
        _check_nonnegative(alpha=self.alpha)
        if self.learn_alpha and self.alpha <= 0:
            raise DcurError(f"alpha must be > 0 when learn_alpha is true, got {self.alpha}")


@dataclass(frozen=True)
class BCQConfig:
    """Continuous BCQ (Fujimoto et al. 2019), as in github.com/sfujim/BCQ."""

    actor_hidden_sizes: tuple[int, ...] = (400, 300)
    """Hidden widths of the perturbation model xi_phi(s, a)."""
    critic_hidden_sizes: tuple[int, ...] = (400, 300)
    """Hidden widths of each of the two critics."""
    vae_hidden_sizes: tuple[int, ...] = (750, 750)
    """Hidden widths of the VAE encoder and (mirrored) decoder."""
    latent_dim: int | None = None
    """VAE latent size; None means 2 * act_dim."""
    phi: float = 0.05
    """The perturbation is at most phi * act_limit in each action component."""
    lmbda: float = 0.75
    """Soft clipped double Q: lmbda * min(Q1, Q2) + (1 - lmbda) * max(Q1, Q2)."""
    n_sampled_actions: int = 10
    """Actions decoded per next state when computing the critic target."""
    n_act_samples: int = 100
    """Actions decoded per state when acting (argmax of Q1 over them); Fujimoto uses 100."""
    actor_lr: float = 1e-3
    """Adam learning rate of the perturbation model."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critics."""
    vae_lr: float = 1e-3
    """Adam learning rate of the VAE (Fujimoto: Adam's default)."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Target networks move as targ <- (1 - tau) * targ + tau * online, every update."""
    batch_size: int = 100
    """Minibatch size of every gradient update."""

    def validate(self) -> None:
        for sizes in (self.actor_hidden_sizes, self.critic_hidden_sizes, self.vae_hidden_sizes):
            _check_sizes(sizes)
        _check_range("gamma", self.gamma, 0.0, 1.0)
        _check_range("tau", self.tau, 0.0, 1.0)
        _check_range("lmbda", self.lmbda, 0.0, 1.0)
        _check_positive(actor_lr=self.actor_lr, critic_lr=self.critic_lr, vae_lr=self.vae_lr,
                        batch_size=self.batch_size, n_sampled_actions=self.n_sampled_actions,
                        n_act_samples=self.n_act_samples)
        _check_nonnegative(phi=self.phi)
        if self.latent_dim is not None:
            _check_positive(latent_dim=self.latent_dim)


@dataclass(frozen=True)
class TrainConfig:
    """The online (teacher) and offline (student) loop; SpinningUp's defaults, DCUR's epochs."""

    epochs: int = 250
    """Training epochs; DCUR uses 250 x 4000 = 1M steps (SpinningUp's default is 100)."""
    steps_per_epoch: int = 4000
    """Environment steps (teacher) or student clock steps per epoch; evaluation after each."""
    start_steps: int = 10000
    """Teacher: uniformly random actions for the first `start_steps` environment steps."""
    update_after: int = 1000
    """Teacher: first update at this step. Student: its clock t starts here (DCUR appendix)."""
    update_every: int = 50
    """Teacher: `update_every` updates every `update_every` steps. Student: the curriculum
    window is refreshed every `update_every` gradient steps, as in DCUR's code."""
    num_test_episodes: int = 10
    """Deterministic test episodes after every epoch."""
    max_ep_len: int = 1000
    """Episodes are cut (and bootstrapped) after this many steps."""
    seed: int = 0
    """Seeds torch, the loop's numpy Generator, and the environments."""
    torch_threads: int = 1
    """torch.set_num_threads for the run; small networks gain nothing from more."""
    overlap_states: int = 0
    """Student diagnostic (paper appendix, overlap analysis): if > 0, after every epoch
    the deterministic policy is rolled out in the test environment for this many
    states, and f_olap = 2 (1 - validation accuracy) of a classifier telling them from
    as many states of the teacher's eligible window is logged. The paper used 50,000;
    0 turns it off."""
    time_shaping_alpha: float = 0.0
    """Student (paper appendix, time-based reward shaping): if > 0, a time predictor
    h(s) ~ i/N is first fitted to the teacher states and every sampled minibatch (teacher
    and student rows) gets r + alpha * (h(s') - h(s)); see `dcur_ros.appendix.shaping`. Needs
    the whole teacher data up front (in-process only). 0 turns it off."""
    time_shaping_baseline: bool = True
    """Time shaping: subtract the baseline h(s); false gives r + alpha * h(s')."""
    time_shaping_sparse: bool = False
    """Time shaping: drop the environment reward (r = 0), learn from the shaping term only."""
    time_predictor_epochs: int = 10
    """Time shaping: passes of the time predictor's MSE regression over the teacher states."""

    def validate(self) -> None:
        _check_positive(epochs=self.epochs, steps_per_epoch=self.steps_per_epoch,
                        update_every=self.update_every, num_test_episodes=self.num_test_episodes,
                        max_ep_len=self.max_ep_len, torch_threads=self.torch_threads,
                        time_predictor_epochs=self.time_predictor_epochs)
        _check_nonnegative(start_steps=self.start_steps, update_after=self.update_after,
                           time_shaping_alpha=self.time_shaping_alpha)
        if self.time_shaping_sparse and self.time_shaping_alpha == 0:
            raise DcurError("time_shaping_sparse needs time_shaping_alpha > 0 (it would learn from r = 0)")
        total = self.epochs * self.steps_per_epoch
        if self.update_after >= total:
            raise DcurError(f"update_after ({self.update_after}) must be below epochs * steps_per_epoch "
                            f"({total})")


AlgoConfig = TD3Config | SACConfig | BCQConfig

ALGO_CONFIGS: dict[str, type[TD3Config] | type[SACConfig] | type[BCQConfig]] = {
    "td3": TD3Config,
    "sac": SACConfig,
    "bcq": BCQConfig,
}


def default_algo_config(algo: str) -> AlgoConfig:
    """The default hyperparameters of `algo` ("td3", "sac" or "bcq")."""
    try:
        return ALGO_CONFIGS[algo]()
    except KeyError:
        raise DcurError(f"unknown algorithm {algo!r}; choose one of {sorted(ALGO_CONFIGS)}") from None


@dataclass(frozen=True)
class RunConfig:
    """A whole run: the loop and the algorithm. `--set` keys may omit the `train.`/`algo.` prefix."""

    algo_name: str
    train: TrainConfig
    algo: AlgoConfig

    def validate(self) -> None:
        self.train.validate()
        self.algo.validate()


Config = TypeVar("Config")


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-ready dict of a config dataclass (tuples become lists)."""
    def convert(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: convert(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple | list):
            return [convert(v) for v in value]
        return value

    return convert(cfg)


def apply_overrides(cfg: Config, overrides: list[str] | tuple[str, ...]) -> Config:
    """A copy of `cfg` with each "key=value" applied, validated.

    Keys name fields; in a nested config a dotted path ("train.epochs") or, when it is
    unambiguous, the bare field name ("epochs") works. Values are parsed by the field's
    type: ints, floats ("3e-4"), bools (true/false/1/0/yes/no), "none" for optional
    fields, and comma-separated tuples ("400,300"). Unknown keys and unparsable values
    raise `DcurError`.
    """
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise DcurError(f"override {item!r} is not of the form key=value")
        path = _resolve_key(cfg, key)
        cfg = _replace_path(cfg, path, raw.strip(), key)
    validate = getattr(cfg, "validate", None)
    if validate is not None:
        validate()
    return cfg


def _fields(cfg: Any) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cfg)}


def _names_a_value(cfg: Any, parts: list[str]) -> bool:
    node = cfg
    for part in parts:
        if not dataclasses.is_dataclass(node) or part not in _fields(node):
            return False
        node = getattr(node, part)
    return not dataclasses.is_dataclass(node)


def _resolve_key(cfg: Any, key: str) -> list[str]:
    parts = key.split(".")
    if _names_a_value(cfg, parts):
        return parts
    if len(parts) == 1:
        matches = [
            [f.name, key]
            for f in dataclasses.fields(cfg)
            if dataclasses.is_dataclass(getattr(cfg, f.name)) and key in _fields(getattr(cfg, f.name))
        ]
        if len(matches) == 1:
            return matches[0]
        if len(matches) > 1:
            options = ", ".join(".".join(m) for m in matches)
            raise DcurError(f"override key {key!r} is ambiguous; use one of {options}")
    raise DcurError(f"unknown config key {key!r}; known keys: {', '.join(_known_keys(cfg))}")


def _known_keys(cfg: Any, prefix: str = "") -> list[str]:
    keys = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            keys.extend(_known_keys(value, f"{prefix}{f.name}."))
        elif f.name != "algo_name":
            keys.append(prefix + f.name)
    return keys


def _replace_path(cfg: Any, path: list[str], raw: str, key: str) -> Any:
    name = path[0]
    if len(path) > 1:
        return dataclasses.replace(cfg, **{name: _replace_path(getattr(cfg, name), path[1:], raw, key)})
    if name == "algo_name":
        raise DcurError("algo_name cannot be overridden; choose the algorithm with --algo")
    hint = typing.get_type_hints(type(cfg))[name]
    return dataclasses.replace(cfg, **{name: _parse_value(raw, hint, key)})


_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}


def _parse_value(raw: str, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if raw.lower() in ("none", "null", ""):
            return None
        return _parse_value(raw, args[0], key)
    try:
        if origin is tuple:
            item_type = typing.get_args(hint)[0]
            items = [s for s in raw.strip("()[] ").split(",") if s.strip()]
            if not items:
                raise ValueError("empty tuple")
            return tuple(_parse_value(s.strip(), item_type, key) for s in items)
        if hint is bool:
            if raw.lower() in _TRUE:
                return True
            if raw.lower() in _FALSE:
                return False
            raise ValueError("not a boolean")
        if hint is int:
            value = float(raw)
            if not value.is_integer():
                raise ValueError("not an integer")
            return int(value)
        if hint is float:
            value = float(raw)
            if not math.isfinite(value):
                raise ValueError("not finite")
            return value
        if hint is str:
            return raw
    except ValueError:
        type_name = getattr(hint, "__name__", str(hint))
        raise DcurError(f"bad value {raw!r} for {key}: expected {type_name}") from None
    raise DcurError(f"cannot override {key} (type {hint})")


def _check_sizes(sizes: tuple[int, ...]) -> None:
    if not sizes or any(int(s) <= 0 for s in sizes):
        raise DcurError(f"hidden sizes must be positive integers, got {sizes}")


def _check_range(name: str, value: float, low: float, high: float) -> None:
    if not low <= value <= high:
        raise DcurError(f"{name} must be in [{low}, {high}], got {value}")


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not value > 0:
            raise DcurError(f"{name} must be > 0, got {value}")


def _check_nonnegative(**values: float) -> None:
    for name, value in values.items():
        if not value >= 0:
            raise DcurError(f"{name} must be >= 0, got {value}")

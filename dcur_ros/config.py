"""Every hyperparameter of the teachers and students, in one visible place.

The defaults are SpinningUp's TD3/SAC defaults (which DCUR uses unchanged, apart from
250 epochs = 1M steps) and Fujimoto et al.'s continuous BCQ defaults. Every value can be
overridden from the command line with `--set key=value`; see `apply_overrides`.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import importlib
import inspect
import itertools
import math
import textwrap
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar, Union

from dcur_ros.errors import DcurError
from dcur_ros.roles import BOOKKEEPING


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
    torch_threads: int = field(default=1, metadata=BOOKKEEPING)
    """torch.set_num_threads for the run; small networks gain nothing from more."""
    overlap_states: int = 0
    """Student diagnostic (paper appendix, overlap analysis): if > 0, after every epoch
    the deterministic policy is rolled out in the test environment for this many
    states, and f_olap = 2 (1 - validation accuracy) of a classifier telling them from
    as many states of the teacher's eligible window is logged. The paper used 50,000;
    0 turns it off."""
    overlap_hidden_sizes: tuple[int, ...] = (256, 256)
    """Overlap classifier: hidden widths of its MLP (ReLU, one logit out), like the policy
    network. The original DCUR code (DanielTakeshi/DCUR, `OverlapOfflineRL`) also used
    256,256, with two softmax outputs."""
    overlap_lr: float = 1e-4
    """Overlap classifier: Adam learning rate; 1e-4 as in the original DCUR code."""
    overlap_weight_decay: float = 1e-6
    """Overlap classifier: Adam's weight decay (an L2 term added to the gradient, not
    AdamW); 1e-6 as in the original DCUR code. 0 turns it off."""
    overlap_batch_size: int = 100
    """Overlap classifier: minibatch size; 100 as in the original DCUR code. With
    `overlap_balanced_batches` each minibatch is half student, half teacher states."""
    overlap_balanced_batches: bool = True
    """Overlap classifier: draw every minibatch as batch_size // 2 student and as many
    teacher training states, uniformly with replacement, floor(2 n_train / batch_size)
    minibatches an epoch, as the original DCUR code did. False: one shuffled pass over
    the training split per epoch."""
    overlap_epochs: int = 20
    """Overlap classifier: training epochs; a fixed 20 as in the original DCUR code (or
    fewer if `overlap_patience` stops it early)."""
    overlap_patience: int = 0
    """Overlap classifier: if > 0, stop once the validation accuracy has not improved for
    this many epochs. 0 never stops early, as in the original DCUR code. Either way Acc
    is the best validation accuracy seen."""
    overlap_val_fraction: float = 0.2
    """Overlap classifier: share of each class held out (stratified) to measure the
    validation accuracy Acc. The original DCUR code also held out 20% (train_frac 0.8)."""
    overlap_standardize: bool = False
    """Overlap classifier: standardise the states with the training split's mean and std.
    False feeds raw states, as the original DCUR code did (MuJoCo state components
    differ in scale by orders of magnitude)."""
    time_shaping_alpha: float = 0.0
    """Student (paper appendix, time-based reward shaping): if > 0, a time predictor
    h(s) ~ i/N is first fitted to the teacher states and every sampled minibatch (teacher
    and student rows) gets r + alpha * (h(s') - h(s)), no bonus on terminal rows (see
    `time_shaping_zero_terminal`); see `dcur_ros.appendix.shaping`. Needs
    the whole teacher data up front (in-process only). 0 turns it off."""
    time_shaping_baseline: bool = True
    """Time shaping: subtract the baseline h(s); false gives r + alpha * h(s')."""
    time_shaping_sparse: bool = False
    """Time shaping: drop the environment reward (r = 0), learn from the shaping term only."""
    time_shaping_zero_terminal: bool = True
    """Time shaping: no bonus on terminal rows (done = terminated, not a time-limit cut), as
    the original DCUR code did (`offline_utils.get_revised_reward`: `r_extra[d == 1] = 0`).
    False shapes them too (the paper's equation as written)."""
    time_predictor_epochs: int = 80
    """Time shaping: passes of the time predictor's MSE regression over the teacher states;
    80 as the original DCUR code trained it (`bash/train_predictor_time.sh`, EP=80)."""
    time_predictor_hidden_sizes: tuple[int, ...] = (256, 256)
    """Time shaping: hidden widths of the time predictor h(s) (ReLU, sigmoid output). The
    original DCUR code also used 256,256 (with a linear output)."""
    time_predictor_lr: float = 1e-4
    """Time shaping: Adam learning rate of the time predictor; 1e-4 as in the original DCUR
    code (`noise_predictor.py`)."""
    time_predictor_batch_size: int = 256
    """Time shaping: minibatch size of the time predictor's regression. The original DCUR
    code used 64."""
    time_predictor_val_fraction: float = 0.1
    """Time shaping: share of the teacher states held out to report the time predictor's
    validation MSE (0 holds none out; it only affects which states it trains on). The
    original DCUR code held out 20%."""

    def validate(self) -> None:
        _check_positive(epochs=self.epochs, steps_per_epoch=self.steps_per_epoch,
                        update_every=self.update_every, num_test_episodes=self.num_test_episodes,
                        max_ep_len=self.max_ep_len, torch_threads=self.torch_threads,
                        overlap_lr=self.overlap_lr, overlap_batch_size=self.overlap_batch_size,
                        overlap_epochs=self.overlap_epochs,
                        time_predictor_epochs=self.time_predictor_epochs,
                        time_predictor_lr=self.time_predictor_lr,
                        time_predictor_batch_size=self.time_predictor_batch_size)
        _check_nonnegative(start_steps=self.start_steps, update_after=self.update_after,
                           overlap_states=self.overlap_states,
                           overlap_weight_decay=self.overlap_weight_decay,
                           overlap_patience=self.overlap_patience,
                           time_shaping_alpha=self.time_shaping_alpha)
        _check_sizes(self.overlap_hidden_sizes, "overlap_hidden_sizes")
        _check_sizes(self.time_predictor_hidden_sizes, "time_predictor_hidden_sizes")
        if self.overlap_balanced_batches and self.overlap_batch_size < 2:
            raise DcurError("overlap_balanced_batches needs overlap_batch_size >= 2 (half per class), got "
                            f"{self.overlap_batch_size}")
        if not 0 < self.overlap_val_fraction < 1:
            raise DcurError(f"overlap_val_fraction must be in (0, 1), got {self.overlap_val_fraction}")
        if not 0 <= self.time_predictor_val_fraction < 1:
            raise DcurError("time_predictor_val_fraction must be in [0, 1), got "
                            f"{self.time_predictor_val_fraction}")
        if self.time_shaping_sparse and self.time_shaping_alpha == 0:
            raise DcurError("time_shaping_sparse needs time_shaping_alpha > 0 (it would learn from r = 0)")
        total = self.epochs * self.steps_per_epoch
        if self.update_after >= total:
            raise DcurError(f"update_after ({self.update_after}) must be below epochs * steps_per_epoch "
                            f"({total})")


AlgoConfig = Any
"""An algorithm's config: the frozen dataclass `Algorithm.config` names (TD3Config, ...)."""


@dataclass(frozen=True)
class Algorithm:
    """One learning algorithm as every layer knows it: its name, its hyperparameters, its agent.

    `config` is a frozen dataclass of hyperparameters with defaults, field docstrings and a
    `validate()` (TD3Config, say): `--set`, `dcur config show`, config.json and the nodes'
    `<algo>.<field>` parameters all read it. `agent` is the agent class, a
    `dcur_ros.algos.agent.MemberAgent` with its `update`, its `act` and its deterministic
    `policy` for export, or "module:Class" to import it only when an agent is built, so that
    a run description stays torch-free. `teaches`: it may also be a teacher (every algorithm
    may be a student).
    """

    name: str
    config: type
    agent: str | type
    summary: str
    """One line for help texts: what it is and whose code it follows."""
    teaches: bool = True

    def agent_class(self) -> type:
        if not isinstance(self.agent, str):
            return self.agent
        module, _, name = self.agent.partition(":")
        return getattr(importlib.import_module(module), name)


ALGORITHMS: dict[str, Algorithm] = {}
"""Name -> algorithm: every algorithm `--algo` accepts. `register_algorithm` adds one."""


def register_algorithm(entry: Algorithm) -> Algorithm:
    """Make `entry` known to every layer under `entry.name`; DcurError if the name is taken."""
    if ALGORITHMS.get(entry.name, entry) != entry:
        raise DcurError(f"algorithm {entry.name!r} is already registered")
    ALGORITHMS[entry.name] = entry
    return entry


def algorithm(name: str) -> Algorithm:
    """The registered algorithm `name`; DcurError listing the known ones otherwise."""
    try:
        return ALGORITHMS[name]
    except (KeyError, TypeError):
        raise DcurError(f"unknown algorithm {name!r}; choose one of {sorted(ALGORITHMS)}") from None


class AlgorithmNames(Sequence[str]):
    """The names of the registered algorithms (teachers only if `teachers`), as registered now."""

    def __init__(self, teachers: bool) -> None:
        self.teachers = teachers

    def _names(self) -> list[str]:
        return [name for name, entry in ALGORITHMS.items() if entry.teaches or not self.teachers]

    def __getitem__(self, index: Any) -> Any:
        return self._names()[index]

    def __len__(self) -> int:
        return len(self._names())

    def __repr__(self) -> str:
        return repr(tuple(self._names()))

    def __str__(self) -> str:
        """"td3, sac or bcq", for help texts."""
        names = self._names()
        return " or ".join(filter(None, (", ".join(names[:-1]), names[-1]))) if names else ""


TEACH_ALGOS = AlgorithmNames(teachers=True)
"""The algorithms a teacher may use (td3, sac)."""
LEARN_ALGOS = AlgorithmNames(teachers=False)
"""The algorithms a student may use (td3, sac, bcq)."""

register_algorithm(Algorithm("td3", TD3Config, "dcur_ros.algos.td3:TD3",
                             "TD3 (Fujimoto et al. 2018), as SpinningUp's PyTorch td3"))
register_algorithm(Algorithm("sac", SACConfig, "dcur_ros.algos.sac:SAC",
                             "SAC (Haarnoja et al. 2018), as SpinningUp's PyTorch sac"))
register_algorithm(Algorithm("bcq", BCQConfig, "dcur_ros.algos.bcq:BCQ",
                             "continuous BCQ (Fujimoto et al. 2019), as github.com/sfujim/BCQ",
                             teaches=False))


def default_algo_config(algo: str) -> AlgoConfig:
    """The default hyperparameters of the registered algorithm `algo` ("td3", "sac", "bcq", ...)."""
    return algorithm(algo).config()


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


@dataclass(frozen=True)
class ConfigField:
    """One hyperparameter of a run, as `config_fields` describes it."""

    key: str
    """Dotted path under RunConfig: "train.epochs", "algo.gamma"."""
    name: str
    """The field name: "epochs"."""
    hint: Any
    """The resolved type hint: int, float, bool, str, tuple[int, ...], float | None, ..."""
    default: Any
    """The default value."""
    doc: str
    """The field's attribute docstring, whitespace collapsed to one paragraph."""


_SECTIONS = ("train", "algo")


def config_fields(algo: str) -> list[ConfigField]:
    """TrainConfig's fields (keys "train.*") then the algorithm's config ("algo.*")."""
    return list(_config_fields(algo))


def _config_fields(algo: str) -> tuple[ConfigField, ...]:
    return _fields_of(algorithm(algo).config)


@functools.cache
def _fields_of(algo_config: type) -> tuple[ConfigField, ...]:
    fields = []
    for section, cls in zip(_SECTIONS, (TrainConfig, algo_config), strict=True):
        hints = typing.get_type_hints(cls)
        docs = attribute_docs(cls)
        for f in dataclasses.fields(cls):
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            else:
                raise DcurError(f"{cls.__name__}.{f.name} has no default")
            fields.append(ConfigField(key=f"{section}.{f.name}", name=f.name, hint=hints[f.name],
                                      default=default, doc=docs.get(f.name, "")))
    return tuple(fields)


@functools.cache
def attribute_docs(cls: type) -> dict[str, str]:
    """{field: docstring} from the string literal right after each annotated field of `cls`.

    Empty when the source is not available (a bytecode-only install).
    """
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    tree = ast.parse(textwrap.dedent(source))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for stmt, following in itertools.pairwise(body):
        if (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)
                and isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)):
            docs[stmt.target.id] = " ".join(following.value.value.split())
    return docs


def config_from_values(algo: str, values: Mapping[str, Any], validate: bool = True) -> RunConfig:
    """A RunConfig (validated unless not `validate`) from {key: value}, keys as in `config_fields`.

    Values are already typed (from ROS parameters, say): lists (or tuples) for tuple
    fields, None for unset optionals; ints are accepted for floats and integral floats
    for ints, but nothing is parsed from strings except for str fields. Keys not given
    keep their defaults. Unknown keys, wrong types and invalid values raise `DcurError`.
    """
    fields = {f.key: f for f in _config_fields(algo)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise DcurError(f"unknown config key(s) {', '.join(map(repr, unknown))} for {algo}; "
                        f"known keys: {', '.join(fields)}")
    sections: dict[str, dict[str, Any]] = {section: {} for section in _SECTIONS}
    for key, value in values.items():
        field = fields[key]
        sections[key.partition(".")[0]][field.name] = _coerce_value(value, field.hint, key)
    cfg = RunConfig(algo_name=algo, train=TrainConfig(**sections["train"]),
                    algo=algorithm(algo).config(**sections["algo"]))
    if validate:
        cfg.validate()
    return cfg


def build_config(algo: str, epochs: int, seed: int, steps_per_epoch: int | None = None,
                 overrides: Sequence[str] = ()) -> RunConfig:
    """A run's config: the defaults, then epochs, seed and steps_per_epoch, then `--set` "key=value" texts."""
    values: dict[str, Any] = {"train.epochs": epochs, "train.seed": seed}
    if steps_per_epoch is not None:
        values["train.steps_per_epoch"] = steps_per_epoch
    return apply_overrides(config_from_values(algo, values, validate=False), list(overrides))


def config_from_document(document: Mapping[str, Any]) -> RunConfig:
    """The RunConfig that `to_dict(cfg)` recorded (config.json's algo_name, train and algo)."""
    try:
        algo = str(document["algo_name"])
        train, algo_values = dict(document["train"]), dict(document["algo"])
    except (KeyError, TypeError, ValueError):
        raise DcurError("a run description needs algo_name, train and algo") from None
    return config_from_values(algo, {**{f"train.{key}": value for key, value in train.items()},
                                     **{f"algo.{key}": value for key, value in algo_values.items()}})


def config_values(cfg: RunConfig) -> dict[str, Any]:
    """{key: value} for every field of `cfg` (tuples as lists), keys as in `config_fields`.

    The inverse of `config_from_values`: config_from_values(cfg.algo_name, config_values(cfg))
    == cfg.
    """
    values: dict[str, Any] = {}
    for section in _SECTIONS:
        sub = getattr(cfg, section)
        for f in dataclasses.fields(sub):
            value = getattr(sub, f.name)
            values[f"{section}.{f.name}"] = list(value) if isinstance(value, tuple) else value
    return values


def _coerce_value(value: Any, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (Union, types.UnionType):
        if value is None:
            return None
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _coerce_value(value, args[0], key)
    if origin is tuple and isinstance(value, list | tuple):
        return tuple(_coerce_value(v, typing.get_args(hint)[0], key) for v in value)
    if hint is bool and isinstance(value, bool):
        return value
    if hint is int and not isinstance(value, bool):
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    if (hint is float and isinstance(value, int | float) and not isinstance(value, bool)
            and math.isfinite(value)):
        return float(value)
    if hint is str and isinstance(value, str):
        return value
    type_name = getattr(hint, "__name__", None) if origin is None else None
    raise DcurError(f"bad value {value!r} ({type(value).__name__}) for {key}: expected "
                    f"{type_name or hint}")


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


def _check_sizes(sizes: tuple[int, ...], name: str = "hidden sizes") -> None:
    if not sizes or any(int(s) <= 0 for s in sizes):
        raise DcurError(f"{name} must be positive integers, got {sizes}")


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

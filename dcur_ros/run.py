"""A run: one teacher or one student, described once, validated once, passed down.

`TeachRun` and `LearnRun` are what every entry point builds and every launcher takes:
the CLI builds one from its arguments, the demo and (later) a sweep build thousands
from code, the in-process launcher (`dcur_ros.launch.inprocess`) and the ROS launcher
(`dcur_ros.launch.ros`) execute one, and the ROS nodes rebuild one from their
declared parameters. A run is a frozen dataclass: construction validates it, so a
run that exists is a run that can start.

Over ROS every run lives in a namespace of its own. Unless the user names one, it is
derived from the run directory plus a short random suffix
(`/dcur/<out dir name>_<6 hex digits>`), so any number of runs on one machine and one
ROS_DOMAIN_ID never see each other's topics or services. The namespace is recorded
in the run's config.json and printed at start.
"""

from __future__ import annotations

import dataclasses
import re
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from dcur_ros.config import RunConfig, TrainConfig, apply_overrides, default_algo_config, to_dict
from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvSpec

TEACH_ALGOS = ("td3", "sac")
LEARN_ALGOS = ("td3", "sac", "bcq")
BAG_SUBDIR = "bag"
"""Where a teach run puts its bag inside its run directory."""
NAMESPACE_ROOT = "/dcur"
"""Derived namespaces live under this one."""

_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def check_namespace(namespace: str) -> str:
    """`namespace` as an absolute ROS namespace; DcurError if it is not a valid one.

    A relative namespace ("lab/run3") is taken from the root ("/lab/run3"); "/" is the
    root namespace itself (every run there shares its names: isolation is then the user's).
    """
    text = namespace.strip()
    if text in ("", "/"):
        if text == "/":
            return "/"
        raise DcurError("the ROS namespace is empty")
    absolute = text if text.startswith("/") else f"/{text}"
    tokens = absolute[1:].rstrip("/").split("/")
    if absolute.endswith("/") or not all(_NAME_TOKEN.fullmatch(token) for token in tokens):
        raise DcurError(f"{namespace!r} is not a valid ROS namespace: use tokens of letters, digits "
                        "and underscores (not starting with a digit) separated by '/', e.g. /lab/run3")
    return absolute


def derived_namespace(out: Path) -> str:
    """A namespace of its own for the run in `out`: /dcur/<out dir name>_<6 random hex digits>."""
    name = re.sub(r"[^A-Za-z0-9_]+", "_", Path(out).resolve().name).strip("_") or "run"
    if name[0].isdigit():
        name = f"run_{name}"
    return f"{NAMESPACE_ROOT}/{name}_{secrets.token_hex(3)}"


def build_config(algo: str, epochs: int, seed: int, steps_per_epoch: int | None = None,
                 overrides: tuple[str, ...] | list[str] = ()) -> RunConfig:
    """The run's hyperparameters: defaults, then epochs/seed/steps_per_epoch, then "key=value" overrides."""
    train: dict[str, Any] = {"epochs": int(epochs), "seed": int(seed)}
    if steps_per_epoch is not None:
        train["steps_per_epoch"] = int(steps_per_epoch)
    try:
        train_cfg = TrainConfig(**train)
    except TypeError as exc:
        raise DcurError(str(exc)) from None
    cfg = RunConfig(algo_name=algo, train=train_cfg, algo=default_algo_config(algo))
    return apply_overrides(cfg, list(overrides))


def config_from_dict(document: dict[str, Any]) -> RunConfig:
    """The RunConfig recorded by `to_dict(cfg)` (as in config.json): algo_name, train, algo."""
    try:
        algo = str(document["algo_name"])
        train, algo_values = dict(document["train"]), dict(document["algo"])
    except (KeyError, TypeError):
        raise DcurError("a run description needs algo_name, train and algo") from None
    overrides = [f"train.{key}={_as_override(value)}" for key, value in train.items()]
    overrides += [f"algo.{key}={_as_override(value)}" for key, value in algo_values.items()]
    cfg = RunConfig(algo_name=algo, train=TrainConfig(), algo=default_algo_config(algo))
    return apply_overrides(cfg, overrides)


def _as_override(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, list | tuple):
        return ",".join(str(v) for v in value)
    return str(value)


def _check_out(out: Path | str | None) -> Path:
    if out is None or str(out) == "":
        raise DcurError("a run needs an output directory (--out)")
    return Path(out)


class _RunCommon:
    """What teach and learn runs share (both are frozen dataclasses with config, ros, ...)."""

    config: RunConfig
    ros: bool

    @property
    def algo(self) -> str:
        return self.config.algo_name

    @property
    def seed(self) -> int:
        return self.config.train.seed

    @property
    def producer(self) -> str:
        return "ros" if self.ros else "in-process"

    def replace(self, **changes: Any) -> Any:
        """A copy with `changes`, validated again."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class TeachRun(_RunCommon):
    """A teacher: TD3 or SAC learning `env_id` online; its whole history becomes the bag OUT/bag."""

    command: ClassVar[str] = "teach"

    env_id: str
    config: RunConfig
    out: Path
    ros: bool = True
    """Over ROS (simulator, teacher and logger nodes) or in this process."""
    namespace: str = ""
    """The ROS namespace of the run's nodes (over ROS; filled in by `create` when not given)."""
    overwrite: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", _check_out(self.out))
        if not self.env_id:
            raise DcurError("a teacher needs an environment id (--env)")
        if self.config.algo_name not in TEACH_ALGOS:
            raise DcurError(f"a teacher's algorithm is one of {', '.join(TEACH_ALGOS)}, "
                            f"got {self.config.algo_name!r}")
        self.config.validate()
        if self.namespace:
            object.__setattr__(self, "namespace", check_namespace(self.namespace))

    @classmethod
    def create(cls, *, env_id: str, out: Path | str, epochs: int, seed: int, algo: str = "td3",
               steps_per_epoch: int | None = None, overrides: tuple[str, ...] | list[str] = (),
               ros: bool = True, namespace: str | None = None, overwrite: bool = False) -> TeachRun:
        """A validated teach run; over ROS without a namespace, one of its own is derived from `out`."""
        out = _check_out(out)
        config = build_config(algo, epochs, seed, steps_per_epoch, overrides)
        return cls(env_id=env_id, config=config, out=out, ros=ros,
                   namespace=namespace or (derived_namespace(out) if ros else ""), overwrite=overwrite)

    @property
    def bag_path(self) -> Path:
        return self.out / BAG_SUBDIR

    def to_dict(self) -> dict[str, Any]:
        """The run as JSON-ready data (config.json holds it; `from_dict` reads it back)."""
        return {"command": self.command, "env_id": self.env_id, "out": str(self.out), "ros": self.ros,
                "namespace": self.namespace, "overwrite": self.overwrite, "bag": str(self.bag_path),
                **to_dict(self.config)}

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> TeachRun:
        _check_command(document, cls.command)
        return cls(env_id=str(document.get("env_id") or ""), config=config_from_dict(document),
                   out=document.get("out"), ros=bool(document.get("ros", True)),
                   namespace=str(document.get("namespace") or ""),
                   overwrite=bool(document.get("overwrite", False)))



@dataclass(frozen=True)
class LearnRun(_RunCommon):
    """A student: TD3, SAC or BCQ learning from a teacher's bag under a data curriculum."""

    command: ClassVar[str] = "learn"

    bag: Path
    """The teacher's bag directory (a teach run directory is resolved to its OUT/bag)."""
    curriculum: Curriculum
    config: RunConfig
    out: Path
    online_percent: float = 0.0
    """X% online: one exploring env step every round(100 / X) updates; 0 is offline."""
    env_id: str = ""
    """The student's environment; "" means the bag's."""
    ros: bool = True
    namespace: str = ""
    overwrite: bool = False
    extra: dict[str, Any] = field(default_factory=dict, compare=False)
    """Free-form labels recorded in config.json (a sweep's cell name, say)."""

    def __post_init__(self) -> None:
        from dcur_ros.learn import online_interval

        object.__setattr__(self, "out", _check_out(self.out))
        object.__setattr__(self, "bag", resolve_bag_path(Path(self.bag)))
        if isinstance(self.curriculum, str):
            object.__setattr__(self, "curriculum", Curriculum.parse(self.curriculum))
        if self.config.algo_name not in LEARN_ALGOS:
            raise DcurError(f"a student's algorithm is one of {', '.join(LEARN_ALGOS)}, "
                            f"got {self.config.algo_name!r}")
        self.config.validate()
        object.__setattr__(self, "online_percent", float(self.online_percent))
        if self.online_percent:
            online_interval(self.online_percent)
        if self.ros and self.config.train.time_shaping_alpha > 0:
            raise DcurError("time-predictor shaping trains on the whole teacher data before the first "
                            "update, which the curriculum-gated player never releases; use --in-process")
        if self.namespace:
            object.__setattr__(self, "namespace", check_namespace(self.namespace))

    @classmethod
    def create(cls, *, bag: Path | str, curriculum: str | Curriculum, out: Path | str, epochs: int,
               seed: int, algo: str = "td3", online_percent: float = 0.0,
               steps_per_epoch: int | None = None, overrides: tuple[str, ...] | list[str] = (),
               env_id: str | None = None, ros: bool = True, namespace: str | None = None,
               overwrite: bool = False) -> LearnRun:
        """A validated learn run; over ROS without a namespace, one of its own is derived from `out`."""
        out = _check_out(out)
        if isinstance(curriculum, str):
            curriculum = Curriculum.parse(curriculum)
        config = build_config(algo, epochs, seed, steps_per_epoch, overrides)
        return cls(bag=Path(bag), curriculum=curriculum, config=config, out=out,
                   online_percent=online_percent, env_id=env_id or "", ros=ros,
                   namespace=namespace or (derived_namespace(out) if ros else ""), overwrite=overwrite)

    def to_dict(self) -> dict[str, Any]:
        return {"command": self.command, "env_id": self.env_id, "bag": str(self.bag),
                "curriculum": self.curriculum.spec, "online_percent": self.online_percent,
                "out": str(self.out), "ros": self.ros, "namespace": self.namespace,
                "overwrite": self.overwrite, **self.extra, **to_dict(self.config)}

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> LearnRun:
        _check_command(document, cls.command)
        known = {"command", "env_id", "bag", "curriculum", "online_percent", "out", "ros", "namespace",
                 "overwrite", "algo_name", "train", "algo", "versions", "producer", "teacher_size",
                 "teacher_provenance"}
        return cls(bag=Path(str(document.get("bag") or "")), curriculum=str(document.get("curriculum", "")),
                   config=config_from_dict(document), out=document.get("out"),
                   online_percent=float(document.get("online_percent") or 0.0),
                   env_id=str(document.get("env_id") or ""), ros=bool(document.get("ros", True)),
                   namespace=str(document.get("namespace") or ""),
                   overwrite=bool(document.get("overwrite", False)),
                   extra={k: v for k, v in document.items() if k not in known})



Run = TeachRun | LearnRun


def run_from_dict(document: dict[str, Any]) -> Run:
    """A TeachRun or LearnRun from its `to_dict` form (say, a run file of a sweep)."""
    command = document.get("command") if isinstance(document, dict) else None
    if command == TeachRun.command:
        return TeachRun.from_dict(document)
    if command == LearnRun.command:
        return LearnRun.from_dict(document)
    raise DcurError(f"a run description's command is 'teach' or 'learn', got {command!r}")


def _check_command(document: dict[str, Any], command: str) -> None:
    if document.get("command", command) != command:
        raise DcurError(f"not a {command} run: command is {document.get('command')!r}")


def resolve_bag_path(path: Path) -> Path:
    """The bag directory: `path` itself, or `path/bag` for a teach run's directory."""
    if not (path / "metadata.yaml").exists() and (path / BAG_SUBDIR / "metadata.yaml").exists():
        return path / BAG_SUBDIR
    return path


def spec_provenance(spec: EnvSpec, seed: int | None = None) -> dict[str, object]:
    """What a bag records of the environment its transitions come from."""
    record: dict[str, object] = {
        "dcur.env_id": spec.env_id,
        "dcur.observation_dim": spec.observation_dim,
        "dcur.action_dim": spec.action_dim,
        "dcur.action_low": list(spec.action_low),
        "dcur.action_high": list(spec.action_high),
        "dcur.max_episode_steps": spec.max_episode_steps,
    }
    if seed is not None:
        record["dcur.seed"] = int(seed)
    return record


def teacher_provenance(run: TeachRun, spec: EnvSpec | None = None) -> dict[str, object]:
    """The provenance record of a teach run's bag (metadata.yaml custom_data).

    Over ROS the logger fills the environment's part from the simulator's describe
    service (`spec` None here); in-process it comes from the environment itself.
    """
    import json

    from dcur_ros import __version__

    record: dict[str, object] = {
        "dcur.version": __version__,
        "dcur.producer": run.producer,
        "dcur.algo": run.algo,
        "dcur.seed": run.seed,
        "dcur.hyperparameters": json.dumps(to_dict(run.config), sort_keys=True),
    }
    if run.namespace:
        record["dcur.namespace"] = run.namespace
    if spec is not None:
        record.update(spec_provenance(spec, run.seed))
    return record


def prepare_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse to write over a run directory that has files, unless `overwrite`."""
    if out.exists() and not out.is_dir():
        raise DcurError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise DcurError(f"--out {out} exists; pass --overwrite to replace it")

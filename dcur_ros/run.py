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
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from dcur_ros.config import RunConfig, TrainConfig, apply_overrides, default_algo_config, to_dict
from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import DcurError
from dcur_ros.evaluator import check_evaluation_mode, student_evaluation_mode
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


def _check_checkpoint_every(every: int) -> None:
    if not isinstance(every, int) or isinstance(every, bool) or every < 0:
        raise DcurError(f"checkpoint_every is a whole number of epochs >= 0 (0: never), got {every!r}")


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
    tensorboard: bool = True
    """Also write the progress.csv columns as TensorBoard scalars to OUT/tensorboard/."""
    checkpoint_every: int = 1
    """Checkpoint (OUT/checkpoint) every this many epochs and after the last; 0: never."""
    compression: str = "none"
    """The bag's MCAP chunk compression: none or zstd."""
    max_bag_size: int = 0
    """Split the bag into files of at most this many bytes; 0: one file."""
    evaluation: str = "inline"
    """Where the test episodes run: inline, concurrent (beside the next epoch's training) or auto
    (concurrent with 2 usable cores); the same results (`dcur_ros.evaluator`). Not a hyperparameter."""
    step_by_step: bool = False
    """Over ROS: one sim/step call per step, instead of one sim/act call per segment between two
    updates (`dcur_ros.acting`); the same results. Not a hyperparameter."""
    resume: bool = field(default=False, compare=False)
    """Continue the run in `out` from its last checkpoint (not recorded in config.json)."""

    def __post_init__(self) -> None:
        from dcur_ros.bag.writer import check_compression, check_max_bag_size

        object.__setattr__(self, "out", _check_out(self.out))
        _check_checkpoint_every(self.checkpoint_every)
        check_evaluation_mode(self.evaluation)
        object.__setattr__(self, "compression", check_compression(self.compression))
        object.__setattr__(self, "max_bag_size", check_max_bag_size(self.max_bag_size))
        if not self.env_id:
            raise DcurError("a teacher needs an environment id (--env)")
        if self.step_by_step and not self.ros:
            raise DcurError("--step-by-step applies over ROS (in-process steps need no round trips)")
        if self.config.algo_name not in TEACH_ALGOS:
            raise DcurError(f"a teacher's algorithm is one of {', '.join(TEACH_ALGOS)}, "
                            f"got {self.config.algo_name!r}")
        self.config.validate()
        if self.namespace:
            object.__setattr__(self, "namespace", check_namespace(self.namespace))

    @classmethod
    def create(cls, *, env_id: str, out: Path | str, epochs: int, seed: int, algo: str = "td3",
               steps_per_epoch: int | None = None, overrides: tuple[str, ...] | list[str] = (),
               ros: bool = True, namespace: str | None = None, overwrite: bool = False,
               tensorboard: bool = True, checkpoint_every: int = 1, compression: str = "none",
               max_bag_size: int = 0, evaluation: str = "inline", step_by_step: bool = False) -> TeachRun:
        """A validated teach run; over ROS without a namespace, one of its own is derived from `out`."""
        out = _check_out(out)
        config = build_config(algo, epochs, seed, steps_per_epoch, overrides)
        return cls(env_id=env_id, config=config, out=out, ros=ros,
                   namespace=namespace or (derived_namespace(out) if ros else ""), overwrite=overwrite,
                   tensorboard=tensorboard, checkpoint_every=checkpoint_every, compression=compression,
                   max_bag_size=max_bag_size, evaluation=evaluation, step_by_step=step_by_step)

    @property
    def bag_path(self) -> Path:
        return self.out / BAG_SUBDIR

    def to_dict(self) -> dict[str, Any]:
        """The run as JSON-ready data (config.json holds it; `from_dict` reads it back)."""
        return {"command": self.command, "env_id": self.env_id, "out": str(self.out), "ros": self.ros,
                "namespace": self.namespace, "overwrite": self.overwrite, "bag": str(self.bag_path),
                "tensorboard": self.tensorboard, "checkpoint_every": self.checkpoint_every,
                "compression": self.compression, "max_bag_size": self.max_bag_size,
                "evaluation": self.evaluation, "step_by_step": self.step_by_step, **to_dict(self.config)}

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> TeachRun:
        _check_command(document, cls.command)
        return cls(env_id=str(document.get("env_id") or ""), config=config_from_dict(document),
                   out=document.get("out"), ros=bool(document.get("ros", True)),
                   namespace=str(document.get("namespace") or ""),
                   overwrite=bool(document.get("overwrite", False)),
                   tensorboard=bool(document.get("tensorboard", True)),
                   checkpoint_every=int(document.get("checkpoint_every", 1)),
                   compression=str(document.get("compression") or "none"),
                   max_bag_size=int(document.get("max_bag_size") or 0),
                   evaluation=str(document.get("evaluation") or "inline"),
                   step_by_step=bool(document.get("step_by_step", False)))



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
    tensorboard: bool = True
    """Also write the progress.csv columns as TensorBoard scalars to OUT/tensorboard/."""
    checkpoint_every: int = 1
    """Checkpoint (OUT/checkpoint) every this many epochs and after the last; 0: never."""
    evaluation: str = "inline"
    """Where the test episodes run: inline, concurrent (beside the next epoch's training) or auto
    (concurrent with 2 usable cores); the same results (`dcur_ros.evaluator`). Not a hyperparameter."""
    resume: bool = field(default=False, compare=False)
    """Continue the run in `out` from its last checkpoint (not recorded in config.json)."""
    extra: dict[str, Any] = field(default_factory=dict, compare=False)
    """Free-form labels recorded in config.json (a sweep's cell name, say)."""

    def __post_init__(self) -> None:
        from dcur_ros.learn import online_interval

        object.__setattr__(self, "out", _check_out(self.out))
        _check_checkpoint_every(self.checkpoint_every)
        check_evaluation_mode(self.evaluation)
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
        student_evaluation_mode(self.evaluation, self.config.train.overlap_states)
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
               overwrite: bool = False, tensorboard: bool = True, checkpoint_every: int = 1,
               evaluation: str = "inline") -> LearnRun:
        """A validated learn run; over ROS without a namespace, one of its own is derived from `out`."""
        out = _check_out(out)
        if isinstance(curriculum, str):
            curriculum = Curriculum.parse(curriculum)
        config = build_config(algo, epochs, seed, steps_per_epoch, overrides)
        return cls(bag=Path(bag), curriculum=curriculum, config=config, out=out,
                   online_percent=online_percent, env_id=env_id or "", ros=ros,
                   namespace=namespace or (derived_namespace(out) if ros else ""), overwrite=overwrite,
                   tensorboard=tensorboard, checkpoint_every=checkpoint_every, evaluation=evaluation)

    def to_dict(self) -> dict[str, Any]:
        return {"command": self.command, "env_id": self.env_id, "bag": str(self.bag),
                "curriculum": self.curriculum.spec, "online_percent": self.online_percent,
                "out": str(self.out), "ros": self.ros, "namespace": self.namespace,
                "overwrite": self.overwrite, "tensorboard": self.tensorboard,
                "checkpoint_every": self.checkpoint_every, "evaluation": self.evaluation, **self.extra,
                **to_dict(self.config)}

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> LearnRun:
        _check_command(document, cls.command)
        known = {"command", "env_id", "bag", "curriculum", "online_percent", "out", "ros", "namespace",
                 "overwrite", "tensorboard", "checkpoint_every", "evaluation", "algo_name", "train", "algo",
                 "versions",
                 "producer", "teacher_size", "teacher_provenance"}
        return cls(bag=Path(str(document.get("bag") or "")), curriculum=str(document.get("curriculum", "")),
                   config=config_from_dict(document), out=document.get("out"),
                   online_percent=float(document.get("online_percent") or 0.0),
                   env_id=str(document.get("env_id") or ""), ros=bool(document.get("ros", True)),
                   namespace=str(document.get("namespace") or ""),
                   overwrite=bool(document.get("overwrite", False)),
                   tensorboard=bool(document.get("tensorboard", True)),
                   checkpoint_every=int(document.get("checkpoint_every", 1)),
                   evaluation=str(document.get("evaluation") or "inline"),
                   extra={k: v for k, v in document.items() if k not in known})



Run = TeachRun | LearnRun


def run_from_dict(document: dict[str, Any]) -> Run | LearnCohort:
    """A TeachRun, LearnRun or LearnCohort from its `to_dict` form (say, a run file of a sweep)."""
    command = document.get("command") if isinstance(document, dict) else None
    if command == TeachRun.command:
        return TeachRun.from_dict(document)
    if command == LearnRun.command:
        return LearnRun.from_dict(document)
    if command == LearnCohort.command:
        return LearnCohort.from_dict(document)
    raise DcurError(f"a run description's command is 'teach', 'learn' or 'learn-cohort', got {command!r}")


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


# --------------------------------------------------------------------------- cohorts

COHORT_SHARED = ("bag", "env_id", "online_percent", "ros", "tensorboard")
"""What every member of a cohort shares besides its hyperparameters (all but train.seed)."""


def member_name(curriculum: Curriculum | str, seed: int) -> str:
    """A cohort member's directory name: all_s90, scale_c1.1_s91, add_p800K_f0_s92."""
    spec = (Curriculum.parse(curriculum) if isinstance(curriculum, str) else curriculum).spec
    return f"{spec.replace(':', '_').replace('=', '').replace(',', '_')}_s{int(seed)}"


def parse_seeds(text: str | int) -> tuple[int, ...]:
    """"90-94" -> (90, ..., 94); "90,91" -> (90, 91); "90-92,95"; a single seed "90" or 90."""
    if isinstance(text, int) and not isinstance(text, bool):
        return (int(text),)
    seeds: list[int] = []
    for part in str(text).replace(" ", "").split(","):
        match = re.fullmatch(r"(-?\d+)(?:-(-?\d+))?", part)
        if not match:
            raise DcurError(f"bad seeds {text!r}: use a seed (90), a range (90-94) or a list (90,91)")
        first = int(match.group(1))
        last = first if match.group(2) is None else int(match.group(2))
        if last < first:
            raise DcurError(f"bad seed range {part!r}: the end is below the start")
        seeds.extend(range(first, last + 1))
    if len(set(seeds)) != len(seeds):
        raise DcurError(f"seeds {text!r} name a seed twice")
    return tuple(seeds)


def split_curricula(text: str) -> tuple[str, ...]:
    """"all,scale:c=1.1,add:p=800K,f=0" -> ("all", "scale:c=1.1", "add:p=800K,f=0").

    Commas separate curricula, except before a bare key=value (it continues the curriculum
    before it, as f=0 in add:p=800K,f=0); ';' always separates.
    """
    specs: list[str] = []
    for group in str(text).split(";"):
        current: list[str] = []
        for piece in (p.strip() for p in group.split(",")):
            if current and "=" in piece and ":" not in piece:
                current[-1] = f"{current[-1]},{piece}"
            elif piece:
                current.append(piece)
        specs += current
    if not specs:
        raise DcurError("empty curriculum string (expected e.g. add:f=50K, scale:c=1.1, all)")
    return tuple(specs)


@dataclass(frozen=True)
class LearnCohort:
    """Many students trained together in one process: the members of a cohort.

    Each member is a full `LearnRun` (its own curriculum, seed, run directory and, as files,
    exactly what that run alone would write); they share the teacher bag, the algorithm,
    every other hyperparameter, the online percentage and the environment, so their
    networks can be batched (`dcur_ros.cohort`). `out` holds what belongs to the cohort as
    a whole (cohort.json; over ROS, ros/params.yaml and logs/); the members' directories are
    usually inside it. `device` is where the networks live: cpu (default), cuda, or auto
    (cuda when a GPU is visible where the cohort runs). `execute(cohort)` runs it in this
    process or over ROS (one player, one student node hosting every member, one simulator
    per member).

    A cohort checkpoints every `checkpoint_every` epochs to OUT/checkpoint
    (`dcur_ros.results.cohort_resume`) and `resume` continues from there, in this process
    or over ROS (there the student node hosting the members writes and loads it).
    """

    command: ClassVar[str] = "learn-cohort"

    members: tuple[LearnRun, ...]
    out: Path
    ros: bool = True
    namespace: str = ""
    """The ROS namespace of the cohort's nodes (over ROS; every member records it)."""
    device: str = "cpu"
    overwrite: bool = False
    checkpoint_every: int = 1
    """Checkpoint the whole cohort (OUT/checkpoint) every this many epochs and after the last;
    0: never. Every member records it."""
    resume: bool = field(default=False, compare=False)
    """Continue the cohort in `out` from its last checkpoint (not recorded in cohort.json)."""

    def __post_init__(self) -> None:
        from dcur_ros.algos.agent import check_device

        object.__setattr__(self, "out", _check_out(self.out))
        members = tuple(self.members)
        if not members:
            raise DcurError("a cohort needs at least one member")
        if not all(isinstance(m, LearnRun) for m in members):
            raise DcurError("the members of a cohort are LearnRuns")
        object.__setattr__(self, "device", check_device(self.device))
        _check_checkpoint_every(self.checkpoint_every)
        if self.namespace:
            object.__setattr__(self, "namespace", check_namespace(self.namespace))
        elif self.ros:
            object.__setattr__(self, "namespace", derived_namespace(self.out))
        # Every member records the cohort's way of running, its namespace and how often it is
        # checkpointed (in the cohort's directory; a member never writes a checkpoint of its own).
        shared = (self.ros, self.namespace, self.checkpoint_every)
        members = tuple(m if (m.ros, m.namespace, m.checkpoint_every) == shared
                        else m.replace(ros=self.ros, namespace=self.namespace,
                                       checkpoint_every=self.checkpoint_every)
                        for m in members)
        object.__setattr__(self, "members", members)
        first = members[0]
        shared_train = dataclasses.replace(first.config.train, seed=0)
        for m in members:
            for name in COHORT_SHARED:
                if getattr(m, name) != getattr(first, name):
                    raise DcurError(f"the members of a cohort must share {name}: got "
                                    f"{getattr(first, name)!r} and {getattr(m, name)!r}")
            if (m.config.algo_name, m.config.algo) != (first.config.algo_name, first.config.algo) or \
                    dataclasses.replace(m.config.train, seed=0) != shared_train:
                raise DcurError("the members of a cohort must share the algorithm and every hyperparameter "
                                f"but the seed ({m.out} differs from {first.out})")
            if m.resume:
                raise DcurError("the members of a cohort resume with it (LearnCohort.resume), not alone")
        outs = [str(m.out.resolve()) for m in members]
        if len(set(outs)) != len(outs):
            raise DcurError("the members of a cohort need run directories of their own")

    @classmethod
    def create(cls, *, bag: Path | str, curricula: Sequence[str | Curriculum], seeds: Sequence[int],
               out: Path | str, epochs: int, algo: str = "td3", online_percent: float = 0.0,
               steps_per_epoch: int | None = None, overrides: tuple[str, ...] | list[str] = (),
               env_id: str | None = None, ros: bool = True, namespace: str | None = None,
               overwrite: bool = False, device: str = "cpu", tensorboard: bool = True,
               checkpoint_every: int = 1) -> LearnCohort:
        """Every (curriculum, seed), curriculum-major, each in OUT/`member_name(curriculum, seed)`."""
        out = _check_out(out)
        namespace = namespace or (derived_namespace(out) if ros else "")
        parsed = [Curriculum.parse(c) if isinstance(c, str) else c for c in curricula]
        if not parsed or not seeds:
            raise DcurError("a cohort needs at least one curriculum and one seed")
        members = tuple(
            LearnRun.create(bag=bag, curriculum=curriculum, out=out / member_name(curriculum, seed),
                            epochs=epochs, seed=int(seed), algo=algo, online_percent=online_percent,
                            steps_per_epoch=steps_per_epoch, overrides=overrides, env_id=env_id, ros=ros,
                            namespace=namespace, overwrite=overwrite, tensorboard=tensorboard,
                            checkpoint_every=checkpoint_every)
            for curriculum in parsed for seed in seeds)
        return cls(members=members, out=out, ros=ros, namespace=namespace, device=device, overwrite=overwrite,
                   checkpoint_every=checkpoint_every)

    @property
    def algo(self) -> str:
        return self.members[0].algo

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(m.seed for m in self.members)

    @property
    def curricula(self) -> tuple[Curriculum, ...]:
        return tuple(m.curriculum for m in self.members)

    @property
    def producer(self) -> str:
        return "ros" if self.ros else "in-process"

    def replace(self, **changes: Any) -> LearnCohort:
        """A copy with `changes`, validated again."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {"command": self.command, "out": str(self.out), "ros": self.ros, "namespace": self.namespace,
                "device": self.device, "overwrite": self.overwrite, "checkpoint_every": self.checkpoint_every,
                "members": [m.to_dict() for m in self.members]}

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> LearnCohort:
        _check_command(document, cls.command)
        members = document.get("members")
        if not isinstance(members, list):
            raise DcurError("a cohort description needs a list of members")
        return cls(members=tuple(LearnRun.from_dict(m) for m in members), out=document.get("out"),
                   ros=bool(document.get("ros", True)), namespace=str(document.get("namespace") or ""),
                   device=str(document.get("device") or "cpu"),
                   overwrite=bool(document.get("overwrite", False)),
                   checkpoint_every=int(document.get("checkpoint_every", 1)))


def cohort_key(run: LearnRun) -> tuple[Any, ...]:
    """What runs must share to train as one cohort: all but curriculum, seed, out and labels."""
    import json

    train = dataclasses.replace(run.config.train, seed=0)
    return (str(run.bag.resolve()), run.env_id, run.online_percent, run.ros, run.tensorboard,
            run.config.algo_name, json.dumps(to_dict(run.config.algo), sort_keys=True),
            json.dumps(to_dict(train), sort_keys=True))


def cohort_groups(runs: Sequence[LearnRun]) -> list[tuple[LearnRun, ...]]:
    """`runs` grouped into the cohorts they can form (`cohort_key`), in first-seen order.

    A sweep trains each group as `execute(LearnCohort(members=group, out=...))`.
    """
    groups: dict[tuple[Any, ...], list[LearnRun]] = {}
    for run in runs:
        groups.setdefault(cohort_key(run), []).append(run)
    return [tuple(group) for group in groups.values()]

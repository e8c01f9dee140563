"""A run: one teacher, one student or a cohort of students, described once, validated once.

`TeachRun`, `LearnRun` and `LearnCohort` are what every entry point builds and every launcher
takes: the CLI and experiment files build them, the in-process and ROS launchers execute them,
the ROS nodes rebuild them from their parameters. Each is a frozen dataclass whose fields say
once whether they define the run's result or are bookkeeping (`dcur_ros.roles`); config.json
(`to_dict`, `from_dict`), the sweep's check of a run directory (`run_identity`), the report's
pooling (`bookkeeping_keys`) and what a cohort's members share (`cohort_key`) are derived from
those declarations. Construction validates, so a run that exists is a run that can start.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Self

from dcur_ros.bag.writer import check_compression, check_max_bag_size
from dcur_ros.config import (
    LEARN_ALGOS,
    TEACH_ALGOS,
    RunConfig,
    TrainConfig,
    build_config,
    config_from_document,
    to_dict,
)
from dcur_ros.curriculum import Curriculum, online_interval
from dcur_ros.errors import DcurError
from dcur_ros.evaluation.scheduler import check_evaluation_mode, student_evaluation_mode
from dcur_ros.grid import member_name
from dcur_ros.namespaces import check_namespace, derived_namespace
from dcur_ros.robot import RobotSpec, load_robot_spec
from dcur_ros.roles import (
    BOOKKEEPING,
    DEFINES_RESULT,
    NOT_RECORDED,
    SHARED_BOOKKEEPING,
    SHARED_RESULT,
    bookkeeping_names,
    is_recorded,
    is_shared,
)

BAG_SUBDIR = "bag"
"""Where a teach run puts its bag inside its run directory."""
COMMAND = "command"
"""The key of config.json (and of a run file) that says which kind of run it describes."""
CONFIG_KEYS = ("algo_name", "train", "algo")
"""The keys under which a run's `RunConfig` is recorded (`dcur_ros.config.to_dict`)."""
LOG_ENTRIES: dict[str, bool] = {
    "producer": False, "versions": False, "cohort": False, "teacher_provenance": False, "teacher_size": True,
}
"""What config.json holds besides a run's fields, and whether it defines the result: how it ran
(producer), the library versions, the cohort it trained in, the teacher's provenance (the
report reads the teacher's algorithm from it) and the teacher data's size."""
INTRUDER_POLICIES = ("fail", "warn")
"""What a run's nodes do with a request or reply without the run's token (`intruders`)."""
SWEEP_LABEL = "sweep"
"""The label (a key of `LearnRun.labels`) under which a sweep records a run's experiment, block and
teacher: bookkeeping, like every label."""


def _check_checkpoint_every(every: int) -> None:
    if not isinstance(every, int) or isinstance(every, bool) or every < 0:
        raise DcurError(f"checkpoint_every is a whole number of epochs >= 0 (0: never), got {every!r}")


def check_intruder_policy(policy: str, what: str = "intruders") -> str:
    """Return `policy` if it is one of INTRUDER_POLICIES; DcurError naming `what` otherwise."""
    if policy not in INTRUDER_POLICIES:
        raise DcurError(f"{what} is {' or '.join(INTRUDER_POLICIES)}, got {policy!r}")
    return policy


def _check_intruders(policy: str, ros: bool) -> None:
    check_intruder_policy(policy)
    if policy != "fail" and not ros:
        raise DcurError(f"--intruders {policy} applies over ROS (an in-process run reads no ROS streams)")


def _check_out(out: Path | str | None) -> Path:
    if out is None or str(out) == "":
        raise DcurError("a run needs an output directory (--out)")
    return Path(out)


# --------------------------------------------------------------------------- derived from the fields


def _recorded_fields(cls: type) -> list[dataclasses.Field]:
    return [item for item in dataclasses.fields(cls) if is_recorded(item)]


def _as_json(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Curriculum):
        return value.spec
    if isinstance(value, tuple) and all(hasattr(v, "to_dict") for v in value):
        return [v.to_dict() for v in value]
    return value


def _from_json(cls: type, name: str, value: Any, hint: Any) -> Any:
    where = f"{cls.command} run description: {name}"
    if hint is Path or hint is Curriculum:
        if not isinstance(value, str):
            raise DcurError(f"{where} is a path or spec text, got {value!r}")
        return Path(value) if hint is Path else Curriculum.parse(value)
    if typing.get_origin(hint) is tuple:
        member = typing.get_args(hint)[0]
        if not isinstance(value, list):
            raise DcurError(f"{where} is a list, got {value!r}")
        return tuple(member.from_dict(v) for v in value)
    if hint is float and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if hint in (bool, int, str) and type(value) is hint:
        return value
    raise DcurError(f"{where} is a {getattr(hint, '__name__', hint)}, got {value!r}")


def _labels_field(cls: type) -> str | None:
    """The field of free-form labels (a dict recorded at the top level), if `cls` has one."""
    hints = typing.get_type_hints(cls)
    labels = [item.name for item in dataclasses.fields(cls) if typing.get_origin(hints[item.name]) is dict]
    return labels[0] if labels else None


def _known_keys(cls: type) -> set[str]:
    return {COMMAND, *CONFIG_KEYS, *LOG_ENTRIES, *cls.derived_keys,
            *(item.name for item in _recorded_fields(cls))}


def _to_dict(run: Any) -> dict[str, Any]:
    document: dict[str, Any] = {COMMAND: run.command}
    config: dict[str, Any] = {}
    for item in _recorded_fields(type(run)):
        value = getattr(run, item.name)
        if isinstance(value, RunConfig):
            config = to_dict(value)
        elif isinstance(value, dict):
            document.update(value)  # free-form labels, at the top level
        else:
            document[item.name] = _as_json(value)
    return {**document, **run.derived_entries(), **config}


def _from_dict(cls: type, document: Mapping[str, Any]) -> Any:
    if not isinstance(document, Mapping):
        raise DcurError(f"a {cls.command} run description is a JSON object")
    if document.get(COMMAND, cls.command) != cls.command:
        raise DcurError(f"not a {cls.command} run: command is {document.get(COMMAND)!r}")
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for item in _recorded_fields(cls):
        hint = hints[item.name]
        if hint is RunConfig:
            values[item.name] = config_from_document(document)
        elif item.name == _labels_field(cls):
            known = _known_keys(cls)
            values[item.name] = {k: v for k, v in document.items() if k not in known}
        elif document.get(item.name) is not None:
            values[item.name] = _from_json(cls, item.name, document[item.name], hint)
        elif item.default is dataclasses.MISSING and item.default_factory is dataclasses.MISSING:
            raise DcurError(f"a {cls.command} run description needs {item.name}")
    return cls(**values)


def bookkeeping_keys(cls: type) -> frozenset[str]:
    """The entries of a `cls` run's config.json (and run file) that change nothing it computes.

    Dotted for the loop's bookkeeping ("train.torch_threads"); `run_identity` leaves them out.
    """
    names = {name for name in bookkeeping_names(cls) if name != _labels_field(cls)}
    names |= {key for key, defines in LOG_ENTRIES.items() if not defines} | {SWEEP_LABEL}
    names |= {f"train.{name}" for name in bookkeeping_names(TrainConfig)}
    return frozenset({COMMAND, *names, *(k for k, defines in cls.derived_keys.items() if not defines)})


def run_identity(document: Mapping[str, Any]) -> dict[str, Any]:
    """The entries of a run file (or config.json) that define the result: bookkeeping and labels left out."""
    cls = _run_class(document)
    skip = bookkeeping_keys(cls)
    known = _known_keys(cls)
    has_labels = _labels_field(cls) is not None
    identity: dict[str, Any] = {}
    for key, value in document.items():
        if key in skip or (has_labels and key not in known):
            continue
        if key == "train" and isinstance(value, Mapping):
            value = {k: v for k, v in value.items() if f"train.{k}" not in skip}
        elif key == "members" and isinstance(value, list):
            value = [run_identity(m) for m in value]
        identity[key] = value
    return identity


class _Described:
    """What every run description shares: teach and learn runs and cohorts (frozen dataclasses with ros)."""

    command: ClassVar[str]
    derived_keys: ClassVar[dict[str, bool]] = {}
    """Entries `to_dict` adds that follow from the fields (a teacher's bag): do they define the result?"""
    ros: bool

    @property
    def producer(self) -> str:
        return "ros" if self.ros else "in-process"

    def replace(self, **changes: Any) -> Self:
        """A copy with `changes`, validated again."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def derived_entries(self) -> dict[str, Any]:
        return {}

    def to_dict(self) -> dict[str, Any]:
        """The run as JSON-ready data (config.json holds it; `from_dict` reads it back)."""
        return _to_dict(self)

    @classmethod
    def from_dict(cls, document: Mapping[str, Any]) -> Self:
        """The run that `to_dict` (or a run's config.json) describes."""
        return _from_dict(cls, document)


class _RunCommon(_Described):
    """What teach and learn runs share: one config, so one algorithm and one seed."""

    config: RunConfig

    @property
    def algo(self) -> str:
        return self.config.algo_name

    @property
    def seed(self) -> int:
        return self.config.train.seed


@dataclass(frozen=True)
class TeachRun(_RunCommon):
    """A teacher: TD3 or SAC learning `env_id` online; its whole history becomes the bag OUT/bag."""

    command: ClassVar[str] = "teach"
    derived_keys: ClassVar[dict[str, bool]] = {"bag": False}

    env_id: str = field(metadata=DEFINES_RESULT)
    config: RunConfig = field(metadata=DEFINES_RESULT)
    out: Path = field(metadata=BOOKKEEPING)
    ros: bool = field(default=True, metadata=BOOKKEEPING)
    """Over ROS (simulator, teacher and logger nodes) or in this process (the same results)."""
    namespace: str = field(default="", metadata=BOOKKEEPING)
    """The ROS namespace of the run's nodes (over ROS; filled in by `create` when not given)."""
    overwrite: bool = field(default=False, metadata=BOOKKEEPING)
    tensorboard: bool = field(default=True, metadata=BOOKKEEPING)
    """Also write the progress.csv columns as TensorBoard scalars to OUT/tensorboard/."""
    checkpoint_every: int = field(default=1, metadata=BOOKKEEPING)
    """Checkpoint (OUT/checkpoint) every this many epochs and after the last; 0: never."""
    compression: str = field(default="none", metadata=BOOKKEEPING)
    """The bag's MCAP chunk compression: none or zstd."""
    max_bag_size: int = field(default=0, metadata=BOOKKEEPING)
    """Split the bag into files of at most this many bytes; 0: one file."""
    evaluation: str = field(default="inline", metadata=BOOKKEEPING)
    """Where the test episodes run: inline, concurrent (beside the next epoch's training) or auto
    (concurrent with 2 usable cores); the same results (`dcur_ros.evaluation.scheduler`)."""
    step_by_step: bool = field(default=False, metadata=BOOKKEEPING)
    """Over ROS: one sim/step call per step, instead of one sim/act call per segment between two
    updates (`dcur_ros.acting`); the same results."""
    robot: str = field(default="", metadata=BOOKKEEPING)
    """A robot spec (TOML, `dcur_ros.robot`): the simulator node steps that robot on its standard
    topics instead of a gymnasium environment (over ROS only; `env_id` is robot:<name>)."""
    resume: bool = field(default=False, compare=False, metadata=NOT_RECORDED)
    """Continue the run in `out` from its last checkpoint (not recorded in config.json)."""
    intruders: str = field(default="fail", compare=False, metadata=NOT_RECORDED)
    """Over ROS, what every node does with a request or reply without the run's token: fail or warn
    (refuse it and log; dcur_nodes.transport.exchange). How the nodes are started, like resume: not
    recorded."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", _check_out(self.out))
        _check_checkpoint_every(self.checkpoint_every)
        _check_intruders(self.intruders, self.ros)
        check_evaluation_mode(self.evaluation)
        object.__setattr__(self, "compression", check_compression(self.compression))
        object.__setattr__(self, "max_bag_size", check_max_bag_size(self.max_bag_size))
        if not self.env_id:
            raise DcurError("a teacher needs an environment id (--env)")
        if self.step_by_step and not self.ros:
            raise DcurError("--step-by-step applies over ROS (in-process steps need no round trips)")
        if self.robot:
            self._check_robot()
        if self.config.algo_name not in TEACH_ALGOS:
            raise DcurError(f"a teacher's algorithm is one of {', '.join(TEACH_ALGOS)}, "
                            f"got {self.config.algo_name!r}")
        self.config.validate()
        if self.namespace:
            object.__setattr__(self, "namespace", check_namespace(self.namespace))

    @classmethod
    def create(cls, *, env_id: str, out: Path | str, epochs: int, seed: int, algo: str = "td3",
               steps_per_epoch: int | None = None, overrides: Sequence[str] = (),
               ros: bool = True, namespace: str | None = None, **bookkeeping_fields: Any) -> TeachRun:
        """A validated teach run; over ROS without a namespace, one of its own is derived from `out`.

        `bookkeeping_fields` are any other fields (overwrite, tensorboard, checkpoint_every, ...).
        """
        out = _check_out(out)
        config = build_config(algo, epochs, seed, steps_per_epoch, overrides)
        robot = bookkeeping_fields.get("robot")
        if robot:
            bookkeeping_fields["robot"] = str(Path(robot).resolve())
            spec = load_robot_spec(robot)
            if env_id and env_id != spec.env_id:
                raise DcurError(f"--env {env_id} and --robot {robot} ({spec.env_id}) name two environments")
            env_id = spec.env_id
        return cls(env_id=env_id, config=config, out=out, ros=ros,
                   namespace=namespace or (derived_namespace(out) if ros else ""), **bookkeeping_fields)

    @property
    def bag_path(self) -> Path:
        return self.out / BAG_SUBDIR

    def derived_entries(self) -> dict[str, Any]:
        return {"bag": str(self.bag_path)}

    def robot_spec(self) -> RobotSpec | None:
        """The robot this teacher learns on, read from its spec file, or None for a gymnasium env."""
        return load_robot_spec(self.robot) if self.robot else None

    def _check_robot(self) -> None:
        spec = self.robot_spec()
        assert spec is not None
        if not self.ros:
            raise DcurError("--robot runs over ROS (the simulator node steps the robot); drop --in-process")
        if self.env_id != spec.env_id:
            raise DcurError(f"the robot spec {self.robot} is {spec.env_id}, but the run's env_id is "
                            f"{self.env_id}")
        if self.evaluation == "concurrent" and not spec.test_namespace:
            raise DcurError(f"{spec.env_id} runs its test episodes on the robot between training steps, so "
                            "evaluation must be inline (or give the spec a test_namespace)")


@dataclass(frozen=True)
class LearnRun(_RunCommon):
    """A student: TD3, SAC or BCQ learning from a teacher's bag under a data curriculum."""

    command: ClassVar[str] = "learn"

    bag: Path = field(metadata=SHARED_BOOKKEEPING)
    """The teacher's bag directory (a teach run directory is resolved to its OUT/bag). Where the
    bag is, not what it holds: a bag moved elsewhere is the same teacher data (config.json
    records its provenance and size beside it), so the path is bookkeeping; the members of a
    cohort read one bag."""
    curriculum: Curriculum = field(metadata=DEFINES_RESULT)
    config: RunConfig = field(metadata=SHARED_RESULT)
    """Every member of a cohort shares it, but for the seed."""
    out: Path = field(metadata=BOOKKEEPING)
    online_percent: float = field(default=0.0, metadata=SHARED_RESULT)
    """X% online: one exploring env step every round(100 / X) updates; 0 is offline."""
    env_id: str = field(default="", metadata=SHARED_RESULT)
    """The student's environment; "" means the bag's."""
    ros: bool = field(default=True, metadata=SHARED_BOOKKEEPING)
    namespace: str = field(default="", metadata=BOOKKEEPING)
    overwrite: bool = field(default=False, metadata=BOOKKEEPING)
    tensorboard: bool = field(default=True, metadata=SHARED_BOOKKEEPING)
    """Also write the progress.csv columns as TensorBoard scalars to OUT/tensorboard/."""
    checkpoint_every: int = field(default=1, metadata=BOOKKEEPING)
    """Checkpoint (OUT/checkpoint) every this many epochs and after the last; 0: never."""
    evaluation: str = field(default="inline", metadata=BOOKKEEPING)
    """Where the test episodes run: inline, concurrent (beside the next epoch's training) or auto
    (concurrent with 2 usable cores); the same results (`dcur_ros.evaluation.scheduler`)."""
    follow: str = field(default="", metadata=SHARED_BOOKKEEPING)
    """A running teacher's ROS namespace: learn from its logger's recording as it grows (a live
    student, docs/live.md), with the same results as from the finished bag; "" learns from `bag`."""
    follow_timeout: float = field(default=600.0, metadata=SHARED_BOOKKEEPING)
    """Following: seconds to wait for the teacher to record more before giving up (0: forever)."""
    resume: bool = field(default=False, compare=False, metadata=NOT_RECORDED)
    """Continue the run in `out` from its last checkpoint (not recorded in config.json)."""
    intruders: str = field(default="fail", compare=False, metadata=NOT_RECORDED)
    """Over ROS, what every node does with a request or reply without the run's token: fail or warn
    (refuse it and log; dcur_nodes.transport.exchange). How the nodes are started, like resume: not
    recorded."""
    labels: dict[str, Any] = field(default_factory=dict, compare=False, metadata=BOOKKEEPING)
    """Free-form labels recorded at the top level of config.json (a sweep's, say)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", _check_out(self.out))
        _check_checkpoint_every(self.checkpoint_every)
        _check_intruders(self.intruders, self.ros)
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
        if self.follow:
            self._check_follow()

    def _check_follow(self) -> None:
        object.__setattr__(self, "follow", check_namespace(self.follow))
        if not self.ros:
            raise DcurError("--follow learns over ROS (the teacher's data comes from its logger); "
                            "drop --in-process")
        if self.curriculum.looks_ahead:
            raise DcurError(f"curriculum {self.curriculum.spec} looks ahead of the teacher (its window at "
                            "step t holds data recorded after t), so it cannot follow a running teacher; "
                            "use scale:c<=1 or add:p=...,f=0, or learn from the finished bag")
        if self.follow_timeout < 0:
            raise DcurError(f"--follow-timeout must be >= 0 seconds, got {self.follow_timeout:g}")

    @classmethod
    def create(cls, *, bag: Path | str, curriculum: str | Curriculum, out: Path | str, epochs: int,
               seed: int, algo: str = "td3", online_percent: float = 0.0,
               steps_per_epoch: int | None = None, overrides: Sequence[str] = (),
               env_id: str | None = None, ros: bool = True, namespace: str | None = None,
               **bookkeeping_fields: Any) -> LearnRun:
        """A validated learn run; over ROS without a namespace, one of its own is derived from `out`.

        `bookkeeping_fields` are any other fields (overwrite, tensorboard, checkpoint_every, ...).
        """
        out = _check_out(out)
        if isinstance(curriculum, str):
            curriculum = Curriculum.parse(curriculum)
        config = build_config(algo, epochs, seed, steps_per_epoch, overrides)
        return cls(bag=Path(bag), curriculum=curriculum, config=config, out=out,
                   online_percent=online_percent, env_id=env_id or "", ros=ros,
                   namespace=namespace or (derived_namespace(out) if ros else ""), **bookkeeping_fields)

    def env_id_of_data(self, provenance: Mapping[str, Any]) -> str:
        """The environment the student runs in: its own `env_id`, else the one its bag's provenance names."""
        env_id = self.env_id or str(provenance.get("dcur.env_id") or "")
        if not env_id:
            raise DcurError(f"bag {self.bag} has no dcur.env_id in its provenance; pass --env")
        return env_id


def resolve_bag_path(path: Path) -> Path:
    """The bag directory: `path` itself, or `path/bag` for a teach run's directory."""
    if not (path / "metadata.yaml").exists() and (path / BAG_SUBDIR / "metadata.yaml").exists():
        return path / BAG_SUBDIR
    return path


def prepare_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse to write over a run directory that has files, unless `overwrite`."""
    if out.exists() and not out.is_dir():
        raise DcurError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise DcurError(f"--out {out} exists; pass --overwrite to replace it")


# --------------------------------------------------------------------------- cohorts


def _shared_fields() -> list[str]:
    return [item.name for item in dataclasses.fields(LearnRun) if is_shared(item)]


def _shared_value(run: LearnRun, name: str) -> Any:
    """Field `name` of `run` as cohort members compare it: the config but the seed, a path resolved
    (the one bag the members read, where it is now; no identity records it)."""
    value = getattr(run, name)
    if isinstance(value, RunConfig):
        return json.dumps(to_dict(dataclasses.replace(value, train=dataclasses.replace(value.train, seed=0))),
                          sort_keys=True)
    if isinstance(value, Path):
        return str(value.resolve())
    return value


def cohort_key(run: LearnRun) -> tuple[Any, ...]:
    """What runs must share to train as one cohort: the fields declared shared, the config but the seed."""
    return tuple(_shared_value(run, name) for name in _shared_fields())


def cohort_groups(runs: Sequence[LearnRun]) -> list[tuple[LearnRun, ...]]:
    """`runs` grouped into the cohorts they can form (`cohort_key`), in first-seen order.

    A sweep trains each group as `execute(LearnCohort(members=group, out=...))`.
    """
    groups: dict[tuple[Any, ...], list[LearnRun]] = {}
    for run in runs:
        groups.setdefault(cohort_key(run), []).append(run)
    return [tuple(group) for group in groups.values()]


@dataclass(frozen=True)
class LearnCohort(_Described):
    """Many students trained together in one process: the members of a cohort.

    Each member is a full `LearnRun` (its own curriculum, seed, run directory and, as files,
    exactly what that run alone would write); they share what `LearnRun` declares shared
    (`cohort_key`), so their networks can be batched (`dcur_ros.cohort`). `out` holds what
    belongs to the cohort as a whole (cohort.json; over ROS, ros/params.yaml and logs/); the
    members' directories are usually inside it. `execute(cohort)` runs it in this process or
    over ROS (one player, one student node hosting every member, one simulator per member).
    It checkpoints every `checkpoint_every` epochs to OUT/checkpoint
    (`dcur_ros.results.student_checkpoint`) and `resume` continues from there.
    """

    command: ClassVar[str] = "learn-cohort"

    members: tuple[LearnRun, ...] = field(metadata=DEFINES_RESULT)
    out: Path = field(metadata=BOOKKEEPING)
    ros: bool = field(default=True, metadata=BOOKKEEPING)
    namespace: str = field(default="", metadata=BOOKKEEPING)
    """The ROS namespace of the cohort's nodes (over ROS; every member records it)."""
    device: str = field(default="cpu", metadata=BOOKKEEPING)
    """Where the networks live: cpu, cuda, or auto (cuda when a GPU is visible where it runs)."""
    overwrite: bool = field(default=False, metadata=BOOKKEEPING)
    checkpoint_every: int = field(default=1, metadata=BOOKKEEPING)
    """Checkpoint the whole cohort (OUT/checkpoint) every this many epochs and after the last;
    0: never. Every member records it."""
    resume: bool = field(default=False, compare=False, metadata=NOT_RECORDED)
    """Continue the cohort in `out` from its last checkpoint (not recorded in cohort.json)."""
    intruders: str = field(default="fail", compare=False, metadata=NOT_RECORDED)
    """Over ROS, what the cohort's nodes do with a publisher other than a stream's own producer
    (as `LearnRun.intruders`)."""

    def __post_init__(self) -> None:
        # algos imports torch; a run description stays torch-free (the CLI and the sweep planner load it).
        from dcur_ros.algos.agent import check_device

        object.__setattr__(self, "out", _check_out(self.out))
        members = tuple(self.members)
        if not members:
            raise DcurError("a cohort needs at least one member")
        if not all(isinstance(m, LearnRun) for m in members):
            raise DcurError("the members of a cohort are LearnRuns")
        object.__setattr__(self, "device", check_device(self.device))
        _check_checkpoint_every(self.checkpoint_every)
        _check_intruders(self.intruders, self.ros)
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
        for m in members:
            for name in _shared_fields():
                if _shared_value(m, name) == _shared_value(first, name):
                    continue
                if name == "config":
                    raise DcurError("the members of a cohort must share the algorithm and every "
                                    f"hyperparameter but the seed ({m.out} differs from {first.out})")
                raise DcurError(f"the members of a cohort must share {name}: got "
                                f"{getattr(first, name)!r} and {getattr(m, name)!r}")
            if m.resume:
                raise DcurError("the members of a cohort resume with it (LearnCohort.resume), not alone")
            if m.evaluation != "inline" and not self.single:
                raise DcurError(f"a cohort tests its members inline; evaluation {m.evaluation!r} applies to "
                                "single runs")
        outs = [str(m.out.resolve()) for m in members]
        if len(set(outs)) != len(outs):
            raise DcurError("the members of a cohort need run directories of their own")

    @classmethod
    def create(cls, *, bag: Path | str, curricula: Sequence[str | Curriculum], seeds: Sequence[int],
               out: Path | str, epochs: int, algo: str = "td3", online_percent: float = 0.0,
               steps_per_epoch: int | None = None, overrides: Sequence[str] = (),
               env_id: str | None = None, ros: bool = True, namespace: str | None = None,
               overwrite: bool = False, device: str = "cpu", tensorboard: bool = True,
               checkpoint_every: int = 1, intruders: str = "fail", **member_fields: Any) -> LearnCohort:
        """Every (curriculum, seed), curriculum-major, each in OUT/`member_name(curriculum, seed)`.

        `member_fields` are other fields every member shares (follow, follow_timeout).
        """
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
                            checkpoint_every=checkpoint_every, **member_fields)
            for curriculum in parsed for seed in seeds)
        return cls(members=members, out=out, ros=ros, namespace=namespace, device=device, overwrite=overwrite,
                   checkpoint_every=checkpoint_every, intruders=intruders)

    @classmethod
    def of_run(cls, run: LearnRun) -> LearnCohort:
        """A single student as the cohort of one it trains as: its own directory, namespace and checkpoint."""
        return cls(members=(run.replace(resume=False),), out=run.out, ros=run.ros, namespace=run.namespace,
                   overwrite=run.overwrite, checkpoint_every=run.checkpoint_every, resume=run.resume,
                   intruders=run.intruders)

    @property
    def single(self) -> bool:
        """A single run (`of_run`): one member, in the cohort's own directory.

        It writes what a single run writes: no cohort.json, no "cohort" in config.json, its
        simulator in the run's own namespace.
        """
        return len(self.members) == 1 and self.members[0].out.resolve() == self.out.resolve()

    @property
    def algo(self) -> str:
        return self.members[0].algo

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(m.seed for m in self.members)

    @property
    def curricula(self) -> tuple[Curriculum, ...]:
        return tuple(m.curriculum for m in self.members)


Run = TeachRun | LearnRun
RUN_CLASSES: dict[str, type[TeachRun] | type[LearnRun] | type[LearnCohort]] = {
    cls.command: cls for cls in (TeachRun, LearnRun, LearnCohort)}


def _run_class(document: Mapping[str, Any]) -> type[TeachRun] | type[LearnRun] | type[LearnCohort]:
    command = document.get(COMMAND) if isinstance(document, Mapping) else None
    if command not in RUN_CLASSES:
        raise DcurError(f"a run description's command is 'teach', 'learn' or 'learn-cohort', got {command!r}")
    return RUN_CLASSES[command]


def run_from_dict(document: Mapping[str, Any]) -> Run | LearnCohort:
    """A TeachRun, LearnRun or LearnCohort from its `to_dict` form (say, a run file of a sweep)."""
    return _run_class(document).from_dict(document)


def as_cohort(run: LearnRun | LearnCohort) -> LearnCohort:
    """The cohort `run` trains as: a single student is a cohort of one (`LearnCohort.of_run`)."""
    return run if isinstance(run, LearnCohort) else LearnCohort.of_run(run)

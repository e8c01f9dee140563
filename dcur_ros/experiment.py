"""An experiment file: the paper's grid written once, expanded into runs.

The paper's evidence is a grid, not a run: teachers (TD3 or SAC on a MuJoCo task), then
students under many curricula, 5 seeds each, offline and X% online, same- and
cross-algorithm. An experiment file (TOML, read with the standard library's tomllib; the
format with an example in docs/experiments.md) names the teachers and the student blocks;
`Experiment.load` expands it into `PlannedRun`s, each a `TeachRun` or `LearnRun`
(dcur_ros.run) with a stable name and directory, and the teacher it waits for. Nothing here
starts a process: the sweep engines (`dcur_ros.launch.sweep`) run the plan.

Directory layout under the sweep's output directory: `teachers/<teacher>/` and
`students/<block>/<teacher>-<algo>-<curriculum>-on<X>-s<seed>/`.
"""

from __future__ import annotations

import contextlib
import re
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dcur_ros.curriculum import Curriculum, online_interval
from dcur_ros.errors import DcurError
from dcur_ros.grid import curriculum_slug, parse_seeds
from dcur_ros.run import LEARN_ALGOS, SWEEP_LABEL, TEACH_ALGOS, LearnRun, Run, TeachRun

RUN_KEYS = {"epochs", "steps_per_epoch", "set", "ros"}
TEACHER_KEYS = RUN_KEYS | {"env", "algo", "seed"}
STUDENT_KEYS = RUN_KEYS | {"name", "teacher", "teachers", "algo", "algos", "curriculum", "curricula",
                           "seed", "seeds", "online_percent", "env", "live"}
TOP_KEYS = {"name", "description", "ros", "defaults", "teachers", "students"}
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


@dataclass(frozen=True)
class PlannedRun:
    """One run of an experiment: its stable name, what it is, and what it waits for."""

    name: str
    """Unique within the experiment; also its directory below the sweep's output directory."""
    run: Run
    after: tuple[str, ...] = ()
    """Names of the runs that must be done first (a student's teacher)."""
    beside: tuple[str, ...] = ()
    """Names of the runs it starts beside, once they have started (a live student's teacher)."""
    labels: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def kind(self) -> str:
        return self.run.command

    @property
    def gradient_steps(self) -> int:
        """Gradient updates of the run: one per step from update_after on (teacher and student alike)."""
        train = self.run.config.train
        return max(0, train.epochs * train.steps_per_epoch - train.update_after)

    @property
    def env_steps(self) -> int:
        """Environment steps of training (a teacher's every step; a student's online steps)."""
        train = self.run.config.train
        if isinstance(self.run, TeachRun):
            return train.epochs * train.steps_per_epoch
        if not self.run.online_percent:
            return 0
        return -(-self.gradient_steps // online_interval(self.run.online_percent))


@dataclass(frozen=True)
class Experiment:
    """An expanded experiment: every run, teachers first, with its directory under `out`."""

    name: str
    out: Path
    runs: tuple[PlannedRun, ...]
    source: Path | None = None

    @classmethod
    def load(cls, path: Path | str, out: Path | str | None = None) -> Experiment:
        """Read and expand an experiment file; `out` defaults to runs/<experiment name>."""
        path = Path(path)
        try:
            document = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise DcurError(f"experiment file {path} does not exist") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise DcurError(f"cannot read experiment file {path}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise DcurError(f"experiment file {path} is not valid TOML: {exc}") from None
        name = str(document.get("name") or path.stem)
        return cls.from_dict(document, Path(out) if out is not None else Path("runs") / name, source=path)

    @classmethod
    def from_dict(cls, document: Mapping[str, Any], out: Path, source: Path | None = None) -> Experiment:
        _check_keys(document, TOP_KEYS, "the experiment")
        name = str(document.get("name") or (source.stem if source else "experiment"))
        defaults = _table(document.get("defaults", {}), "[defaults]")
        _check_keys(defaults, RUN_KEYS, "[defaults]")
        ros_default = bool(document.get("ros", defaults.get("ros", True)))
        teachers_table = _table(document.get("teachers", {}), "[teachers]")
        runs: list[PlannedRun] = []
        teacher_runs: dict[str, TeachRun] = {}
        for teacher_name, spec in teachers_table.items():
            _check_name(teacher_name, "teacher")
            spec = _table(spec, f"[teachers.{teacher_name}]")
            where = f"[teachers.{teacher_name}]"
            _check_keys(spec, TEACHER_KEYS, where)
            merged = {**defaults, **spec, "set": [*defaults.get("set", []), *spec.get("set", [])]}
            algo = str(merged.get("algo", "td3"))
            if algo not in TEACH_ALGOS:
                raise DcurError(f"{where}: algo is one of {', '.join(TEACH_ALGOS)}, got {algo!r}")
            with _context(where):
                run = TeachRun.create(
                    env_id=_required(merged, "env", where), algo=algo,
                    epochs=_int(merged, "epochs", where),
                    seed=int(merged.get("seed", 0)), out=out / "teachers" / teacher_name,
                    steps_per_epoch=merged.get("steps_per_epoch"),
                    overrides=_strings(merged.get("set", []), where),
                    ros=bool(merged.get("ros", ros_default)))
            teacher_runs[teacher_name] = run
            runs.append(PlannedRun(f"teachers/{teacher_name}", run,
                                   labels={"experiment": name, "teacher": teacher_name}))
        blocks = document.get("students", [])
        if not isinstance(blocks, list):
            raise DcurError("students must be an array of tables ([[students]])")
        seen: set[str] = set()
        for number, block in enumerate(blocks, start=1):
            block = _table(block, f"[[students]] #{number}")
            block_name = str(block.get("name") or f"block{number}")
            _check_name(block_name, "student block")
            where = f"[[students]] {block_name!r}"
            if block_name in seen:
                raise DcurError(f"{where}: two student blocks have this name")
            seen.add(block_name)
            _check_keys(block, STUDENT_KEYS, where)
            merged = {**defaults, **block, "set": [*defaults.get("set", []), *block.get("set", [])]}
            runs.extend(_expand_block(name, block_name, merged, where, teacher_runs, out,
                                      bool(merged.get("ros", ros_default))))
        names = [r.name for r in runs]
        if len(set(names)) != len(names):
            duplicate = next(n for n in names if names.count(n) > 1)
            raise DcurError(f"the experiment names the run {duplicate} twice")
        if not runs:
            raise DcurError("the experiment has no runs: add [teachers.NAME] and [[students]] blocks")
        return cls(name=name, out=out, runs=tuple(runs), source=source)

    def run_named(self, name: str) -> PlannedRun:
        for planned in self.runs:
            if planned.name == name:
                return planned
        raise KeyError(name)


def _expand_block(experiment: str, block: str, spec: Mapping[str, Any], where: str,
                  teachers: Mapping[str, TeachRun], out: Path, ros: bool) -> list[PlannedRun]:
    teacher_names = _one_or_many(spec, "teacher", "teachers", where, str)
    algos = _one_or_many(spec, "algo", "algos", where, str, default=["td3"])
    curricula = [Curriculum.parse(c) for c in _one_or_many(spec, "curriculum", "curricula", where, str)]
    seeds = _seeds(spec.get("seeds", spec.get("seed")), where)
    online = spec.get("online_percent", [0])
    online = [float(x) for x in (online if isinstance(online, list) else [online])]
    epochs = _int(spec, "epochs", where)
    overrides = _strings(spec.get("set", []), where)
    live = spec.get("live", False)
    if not isinstance(live, bool):
        raise DcurError(f"{where}: live must be true or false, got {live!r}")
    if live and not ros:
        raise DcurError(f"{where}: live students follow their teacher over ROS; drop ros = false")
    planned = []
    for teacher in teacher_names:
        if teacher not in teachers:
            raise DcurError(f"{where}: no teacher named {teacher!r}; the teachers are "
                            f"{', '.join(teachers) or 'none'}")
        teacher_run = teachers[teacher]
        for algo in algos:
            if algo not in LEARN_ALGOS:
                raise DcurError(f"{where}: algo is one of {', '.join(LEARN_ALGOS)}, got {algo!r}")
            for curriculum in curricula:
                for percent in online:
                    for seed in seeds:
                        leaf = f"{teacher}-{algo}-{curriculum_slug(curriculum)}-on{percent:g}-s{seed}"
                        name = f"students/{block}/{leaf}"
                        labels = {"experiment": experiment, "block": block, "teacher": teacher}
                        # A live student follows its teacher's namespace and starts beside it.
                        follow = {"follow": teacher_run.namespace} if live else {}
                        with _context(f"{where} run {leaf}"):
                            run = LearnRun.create(
                                bag=teacher_run.bag_path, curriculum=curriculum, out=out / name,
                                epochs=epochs, seed=seed, algo=algo, online_percent=percent,
                                steps_per_epoch=spec.get("steps_per_epoch"), overrides=overrides,
                                env_id=spec.get("env"), ros=ros, **follow)
                        run = run.replace(labels={SWEEP_LABEL: labels})
                        waits = {"beside" if live else "after": (f"teachers/{teacher}",)}
                        planned.append(PlannedRun(name, run, labels=labels, **waits))
    return planned


@contextlib.contextmanager
def _context(where: str) -> Iterator[None]:
    """Prefix a DcurError raised inside with where in the file it comes from."""
    try:
        yield
    except DcurError as exc:
        raise DcurError(f"{where}: {exc}") from None


def _table(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise DcurError(f"{where} must be a table")
    return value


def _check_keys(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise DcurError(f"{where}: unknown key {unknown[0]!r}; known keys: {', '.join(sorted(allowed))}")


def _check_name(name: str, what: str) -> None:
    if not _NAME.fullmatch(name):
        raise DcurError(f"{what} name {name!r} must be letters, digits, '_', '-' or '.'")


def _required(table: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in table:
        raise DcurError(f"{where}: {key} is required")
    return table[key]


def _int(table: Mapping[str, Any], key: str, where: str) -> int:
    value = _required(table, key, where)
    if isinstance(value, bool) or not isinstance(value, int):
        raise DcurError(f"{where}: {key} must be an integer, got {value!r}")
    return value


def _strings(value: Any, where: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise DcurError(f"{where}: set must be a list of \"key=value\" strings")
    return list(value)


def _one_or_many(table: Mapping[str, Any], one: str, many: str, where: str, kind: type,
                 default: list | None = None) -> list:
    if one in table and many in table:
        raise DcurError(f"{where}: give {one} or {many}, not both")
    if many in table:
        values = table[many]
        if not isinstance(values, list) or not values:
            raise DcurError(f"{where}: {many} must be a non-empty list")
    elif one in table:
        values = [table[one]]
    elif default is not None:
        values = default
    else:
        raise DcurError(f"{where}: {one} (or {many}) is required")
    if not all(isinstance(v, kind) for v in values):
        raise DcurError(f"{where}: {many} must be {kind.__name__}s, got {values!r}")
    return list(values)


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    """Seeds as a list [90, 91], one integer, or a text "90-94", "90,91,95" (`parse_seeds`)."""
    if value is None:
        raise DcurError(f"{where}: seeds is required")
    with _context(where):
        return parse_seeds(value)

"""Which runs make one experiment: finding run directories, their teachers, and their groups.

A run directory is what `RunLog` writes: config.json and progress.csv (and
test_returns.csv). A run whose config says "command": "teach" is a teacher, "learn"
(or no command, as in older logs) a student. A student's teacher is the teacher run
whose bag the student learned from (the student's config "bag" is TEACHER_DIR/bag).

Every student run has its *experiment fields* (`experiment_fields`): everything that
defines the experiment it belongs to, so that runs are pooled over seeds only when
they are the same experiment:

- `env_id`, `bag` (the teacher data), `teacher_algo`, `teacher_size`;
- `algo_name` (the student's algorithm), `online_percent`;
- `train.<name>` and `algo.<name>`: every hyperparameter (`train.epochs`,
  `train.steps_per_epoch`, `algo.batch_size`, ...) except the seed;
- any other top-level config entry not known to be bookkeeping;
- `curriculum`, which becomes the table's rows.

Fields in `NON_DEFINING` never block pooling: where the run was written (out,
namespace, overwrite), how it ran (ros, producer: ROS and in-process give identical
results), versions, a sweep's bookkeeping ("sweep"), torch_threads, where the test
episodes ran ("evaluation": inline and concurrent give identical results), whether it
trained in a cohort ("cohort": on CPU a member equals its single run), checkpointing,
TensorBoard, and the seed.

`plan` splits students into tables: runs that would share a table must agree on every
field except curriculum and seed, unless `group_by` names the fields to split by.
`env_id` in `group_by` becomes the column groups (Table I of the paper),
`online_percent` the row blocks (the paper's online table), any other field one table
per distinct value (`teacher_algo`, `algo_name`: the cross-algorithm tables).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import CurriculumError, DcurError
from dcur_ros.results.runlog import (
    CONFIG_FILE,
    PROGRESS_FILE,
    TEST_RETURNS_FILE,
    read_config,
    read_progress,
    read_test_returns,
)
from dcur_ros.run import LearnRun, bookkeeping_keys

ENV = "env_id"
ONLINE = "online_percent"
CURRICULUM = "curriculum"
BAG = "bag"
TEACHER_ALGO = "teacher_algo"
STUDENT_ALGO = "algo_name"

POOLED = frozenset({"seed", "train.seed"})
"""What a table's cell pools over: the seeds (older logs record the seed at the top level)."""
NON_DEFINING = bookkeeping_keys(LearnRun) | POOLED
"""Config entries that never block pooling: a student's bookkeeping, as `LearnRun` declares it
(teacher_provenance is read into teacher_algo), and the seed."""

ALIASES = {
    "env": ENV, "online": ONLINE, "algo": STUDENT_ALGO, "student_algo": STUDENT_ALGO,
    "teacher": BAG, "epochs": "train.epochs", "steps_per_epoch": "train.steps_per_epoch",
}
"""Short names accepted by --group-by and --ignore."""

_SPLIT_ORDER = (ENV, ONLINE, TEACHER_ALGO, STUDENT_ALGO, BAG)
"""Fields tried first when suggesting a --group-by."""


@dataclass
class RunData:
    """One run: its config, per-epoch rows and every test episode return in order."""

    path: Path
    config: dict[str, Any]
    progress: list[dict[str, Any]]
    test_epochs: np.ndarray
    test_returns: np.ndarray
    role: str = "student"
    """'teacher' (command teach) or 'student' (command learn, or none)."""
    teacher: RunData | None = field(default=None, repr=False)
    """A student's teacher run, when it was found."""

    @property
    def seed(self) -> int | None:
        seed = self.config.get("seed", (self.config.get("train") or {}).get("seed"))
        return int(seed) if isinstance(seed, int) and not isinstance(seed, bool) else None

    @property
    def algo(self) -> str | None:
        algo = self.config.get("algo_name")
        return str(algo) if algo else None

    @property
    def env_id(self) -> str | None:
        env = self.config.get("env_id")
        return str(env) if env else None

    @property
    def curriculum_spec(self) -> str | None:
        value = self.config.get(CURRICULUM)
        return value if isinstance(value, str) else None

    @property
    def curriculum(self) -> Curriculum | None:
        spec = self.curriculum_spec
        if spec is None:
            return None
        try:
            return Curriculum.parse(spec)
        except CurriculumError:
            return None

    @property
    def label(self) -> str:
        """The curriculum in the paper's notation (the raw string, or the directory name)."""
        curriculum = self.curriculum
        if curriculum is not None:
            return curriculum.label
        return self.curriculum_spec or self.path.name

    @property
    def kind(self) -> str | None:
        curriculum = self.curriculum
        return None if curriculum is None else curriculum.kind

    @property
    def expected_epochs(self) -> int | None:
        epochs = (self.config.get("train") or {}).get("epochs")
        return int(epochs) if isinstance(epochs, int) and not isinstance(epochs, bool) else None

    @property
    def epochs_done(self) -> int:
        return int(np.unique(self.test_epochs).size)

    @property
    def complete(self) -> bool:
        expected = self.expected_epochs
        return expected is None or self.epochs_done >= expected

    def epoch_curve(self) -> tuple[np.ndarray, np.ndarray]:
        """(epochs, mean test return per epoch)."""
        epochs, inverse = np.unique(self.test_epochs, return_inverse=True)
        sums = np.bincount(inverse, weights=self.test_returns, minlength=epochs.size)
        counts = np.bincount(inverse, minlength=epochs.size)
        return epochs, sums / counts

    def column(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(epochs, values) of a progress.csv column, skipping empty cells (NaN kept)."""
        rows = [row for row in self.progress if isinstance(row.get(name), int | float)]
        return (
            np.array([row["epoch"] for row in rows], dtype=np.int64),
            np.array([row[name] for row in rows], dtype=np.float64),
        )

    def has_values(self, name: str) -> bool:
        """Whether progress.csv has at least one finite value in column `name`."""
        return bool(np.any(np.isfinite(self.column(name)[1])))


def is_run_dir(path: Path) -> bool:
    return (path / CONFIG_FILE).is_file() and (path / PROGRESS_FILE).is_file()


def load_run(run_dir: Path) -> RunData:
    """Read one run directory (config.json, progress.csv, test_returns.csv)."""
    run_dir = Path(run_dir)
    if not is_run_dir(run_dir):
        raise DcurError(f"not a run directory (needs config.json and progress.csv): {run_dir}")
    config = read_config(run_dir)
    if not isinstance(config, dict):
        raise DcurError(f"{run_dir / CONFIG_FILE}: not a JSON object")
    progress = read_progress(run_dir / PROGRESS_FILE)
    if progress and not isinstance(progress[0].get("epoch"), int):
        raise DcurError(f"{run_dir / PROGRESS_FILE}: no integer 'epoch' column")
    if (run_dir / TEST_RETURNS_FILE).is_file():
        epochs, returns, _ = read_test_returns(run_dir)
    else:
        # Older or foreign logs: one mean per epoch stands in for its test episodes.
        rows = [row for row in progress if isinstance(row.get("test_return_mean"), int | float)]
        epochs = np.array([row["epoch"] for row in rows], dtype=np.int64)
        returns = np.array([row["test_return_mean"] for row in rows], dtype=np.float64)
    command = config.get("command")
    if command not in (None, "teach", "learn"):
        raise DcurError(f"{run_dir}: config command is {command!r}, expected 'teach' or 'learn'")
    role = "teacher" if command == "teach" else "student"
    run = RunData(run_dir, config, progress, epochs, returns, role)
    if returns.size == 0 and not (run.expected_epochs or 0) > 0:
        # A run that has not finished an epoch yet counts as unfinished (collect_runs).
        raise DcurError(f"{run_dir}: no test episodes recorded")
    return run


def find_run_dirs(root: Path) -> list[Path]:
    """Every run directory at or below `root`, in sorted order."""
    found = []
    for current, dirs, _files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        if is_run_dir(Path(current)):
            found.append(Path(current))
    return found


@dataclass
class Runs:
    """Students and teachers found, each student linked to its teacher where known."""

    students: list[RunData]
    teachers: list[RunData]
    root: Path | None = None
    """The common directory of the sources, for short names in messages."""
    incomplete: list[RunData] = field(default_factory=list)
    """Runs left out because they have fewer epochs than their config asks for."""

    def name(self, run: RunData) -> str:
        return display_path(run.path, self.root)


def display_path(path: Path, root: Path | None) -> str:
    if root is not None:
        try:
            relative = Path(path).resolve().relative_to(root)
            return str(relative) if str(relative) != "." else Path(path).name
        except ValueError:
            pass
    return str(path)


def _common_root(paths: Sequence[Path]) -> Path | None:
    if not paths:
        return None
    try:
        return Path(os.path.commonpath([str(Path(p).resolve()) for p in paths]))
    except ValueError:
        return None


def collect_runs(sources: Path | Sequence[Path], teachers: Sequence[Path] = (),
                 skip_incomplete: bool = False) -> Runs:
    """Load every run in `sources` and link each student to its teacher.

    Each source is a run directory (a teacher if its command is 'teach', else a
    student) or a directory searched for run directories. `teachers` are more teacher
    runs (`--teacher`); a student that records no bag takes the one given there.
    Runs with fewer epochs than their config's train.epochs stop the report with a
    DcurError, unless `skip_incomplete` (then they are listed in `Runs.incomplete`).
    """
    sources = [Path(sources)] if isinstance(sources, str | Path) else [Path(s) for s in sources]
    if not sources:
        raise DcurError("no run directories given")
    run_dirs: list[Path] = []
    for source in sources:
        if not source.is_dir():
            raise DcurError(f"not a directory: {source}")
        found = [source] if is_run_dir(source) else find_run_dirs(source)
        if not found:
            raise DcurError(f"no run directories (config.json and progress.csv) in {source}")
        run_dirs.extend(found)
    explicit_teachers = []
    for teacher_dir in teachers:
        teacher = load_run(Path(teacher_dir))
        if teacher.config.get("command") == "learn":
            raise DcurError(f"--teacher {teacher_dir} is a student run (command 'learn')")
        teacher.role = "teacher"
        explicit_teachers.append(teacher)
    seen: set[Path] = {t.path.resolve() for t in explicit_teachers}
    loaded = []
    for run_dir in run_dirs:
        if run_dir.resolve() in seen:
            continue
        seen.add(run_dir.resolve())
        loaded.append(load_run(run_dir))
    all_teachers = explicit_teachers + [r for r in loaded if r.role == "teacher"]
    students = [r for r in loaded if r.role == "student"]
    root = _common_root([*sources, *teachers])
    runs = Runs(students, all_teachers, root)
    if not students:
        raise DcurError(f"no student runs found in {', '.join(map(str, sources))}")
    for student in students:
        student.teacher = _find_teacher(student, all_teachers, explicit_teachers, runs)
    incomplete = [r for r in [*students, *all_teachers] if not r.complete]
    if incomplete:
        if not skip_incomplete:
            shown = ", ".join(f"{runs.name(r)} ({r.epochs_done} of {r.expected_epochs} epochs)"
                              for r in incomplete[:3])
            more = f" and {len(incomplete) - 3} more" if len(incomplete) > 3 else ""
            raise DcurError(f"{len(incomplete)} runs are not finished: {shown}{more}; "
                            "pass --skip-incomplete to leave them out")
        runs.incomplete = incomplete
        runs.students = [r for r in students if r.complete]
        runs.teachers = [t for t in all_teachers if t.complete]
        for student in runs.students:
            if student.teacher is not None and not student.teacher.complete:
                student.teacher = None
        if not runs.students:
            raise DcurError("every student run is unfinished")
    return runs


def _bag_of_teacher(teacher: RunData) -> set[str]:
    names = {os.path.normpath(str(teacher.path / "bag"))}
    if isinstance(teacher.config.get(BAG), str):
        names.add(os.path.normpath(teacher.config[BAG]))
    return names


def _same_path(a: str, b: Path) -> bool:
    try:
        return Path(a).resolve() == b.resolve()
    except OSError:
        return False


def _find_teacher(student: RunData, teachers: list[RunData], explicit: list[RunData],
                  runs: Runs) -> RunData | None:
    bag = student.config.get(BAG)
    if not isinstance(bag, str) or not bag:
        if len(explicit) == 1:
            return explicit[0]
        if explicit:
            raise DcurError(f"{runs.name(student)} records no bag, and several --teacher runs are given")
        return None
    normal = os.path.normpath(bag)
    matches = [t for t in teachers
               if normal in _bag_of_teacher(t) or _same_path(bag, t.path / "bag") or _same_path(bag, t.path)]
    if len(matches) > 1:
        raise DcurError(f"{runs.name(student)} learned from {bag}, which is the bag of several teacher "
                        f"runs: {', '.join(runs.name(t) for t in matches)}")
    if matches:
        return matches[0]
    if explicit:
        raise DcurError(f"{runs.name(student)} learned from {bag}, not from the bag of --teacher "
                        f"{', '.join(runs.name(t) for t in explicit)}")
    return None


def _canonical(value: Any) -> Any:
    """A hashable form in which equal settings compare equal (1 == 1.0, lists as tuples)."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, list | tuple):
        return tuple(_canonical(v) for v in value)
    if isinstance(value, Mapping):
        return tuple(sorted((str(k), _canonical(v)) for k, v in value.items()))
    return json.dumps(value, sort_keys=True, default=str)


def _teacher_algo(run: RunData) -> str | None:
    provenance = run.config.get("teacher_provenance")
    if isinstance(provenance, Mapping) and provenance.get("dcur.algo"):
        return str(provenance["dcur.algo"])
    if run.teacher is not None and run.teacher.algo:
        return run.teacher.algo
    return None


def experiment_fields(run: RunData) -> dict[str, Any]:
    """Everything that defines the experiment of student `run` (see the module docstring).

    Values are as recorded (for display); `_canonical` makes them comparable.
    """
    config = run.config
    fields: dict[str, Any] = {}
    env = run.env_id or (run.teacher.env_id if run.teacher is not None else None)
    fields[ENV] = env
    bag = config.get(BAG)
    if run.teacher is not None:
        fields[BAG] = str(run.teacher.path.resolve() / "bag")
    else:
        fields[BAG] = os.path.normpath(bag) if isinstance(bag, str) and bag else None
    fields[TEACHER_ALGO] = _teacher_algo(run)
    fields["teacher_size"] = config.get("teacher_size")
    fields[STUDENT_ALGO] = config.get(STUDENT_ALGO)
    fields[ONLINE] = float(config.get(ONLINE) or 0.0)
    for section in ("train", "algo"):
        values = config.get(section)
        if isinstance(values, Mapping):
            for key, value in values.items():
                fields[f"{section}.{key}"] = value
    for key, value in config.items():
        if key in fields or key in ("train", "algo", CURRICULUM) or key in NON_DEFINING:
            continue
        fields[key] = value
    curriculum = run.curriculum
    fields[CURRICULUM] = curriculum.spec if curriculum is not None else run.curriculum_spec
    return {k: v for k, v in fields.items() if k not in NON_DEFINING}


def resolve_field(name: str, known: Iterable[str]) -> str:
    """A --group-by / --ignore name as an experiment field ('batch_size' -> 'algo.batch_size')."""
    known = sorted(set(known))
    name = name.strip()
    name = ALIASES.get(name, name)
    if name in known:
        return name
    if name in NON_DEFINING:
        raise DcurError(f"{name!r} never defines an experiment; runs are pooled over it")
    candidates = [k for k in known if k.split(".", 1)[-1] == name]
    if len(candidates) == 1:
        return candidates[0]
    if len(candidates) > 1:
        raise DcurError(f"{name!r} is ambiguous: {', '.join(candidates)}")
    raise DcurError(f"unknown field {name!r}; fields: {', '.join(known)}")


def _show(value: Any) -> str:
    if isinstance(value, float) and value.is_integer():
        return repr(value)
    if isinstance(value, str):
        return repr(value)
    return json.dumps(value, default=str) if isinstance(value, list | dict) else repr(value)


@dataclass
class Cell:
    """The runs of one curriculum within one column group and one row block: one per seed."""

    curriculum: str | None
    label: str
    kind: str | None
    runs: list[RunData]


@dataclass
class ColumnGroup:
    """One column group of a table (an environment): its cells and its teacher."""

    name: str
    value: Any
    blocks: dict[Any, list[Cell]]
    """Row block value (the online %, or None) -> cells in row order."""
    teacher: RunData | None


@dataclass
class TablePlan:
    """The runs of one table, arranged as in the paper."""

    title: str
    split: dict[str, Any]
    """The table's values of the fields that split tables."""
    columns: list[ColumnGroup]
    block_field: str | None
    """ONLINE when the online % makes row blocks (bolding is then per block), else None."""
    common: dict[str, Any]
    """Fields with one value in the whole table."""
    varying: dict[str, dict[str, Any]]
    """Fields that differ between column groups or blocks: field -> {group or block: value}."""
    runs: Runs = field(repr=False)

    @property
    def block_values(self) -> list[Any]:
        values = {v for c in self.columns for v in c.blocks}
        return sorted(values, key=_sort_key)

    def row_keys(self, block: Any) -> list[tuple[str | None, str, str | None]]:
        """(curriculum, label, kind) of the table's rows in `block`, in the paper's order."""
        seen: dict[Any, tuple[str | None, str, str | None]] = {}
        for column in self.columns:
            for cell in column.blocks.get(block, []):
                seen.setdefault(cell.curriculum, (cell.curriculum, cell.label, cell.kind))
        return sorted(seen.values(), key=lambda key: _curriculum_order(key[0]))


def _sort_key(value: Any) -> tuple[int, Any]:
    if value is None:
        return (0, "")
    if isinstance(value, int | float) and not isinstance(value, bool):
        return (1, float(value))
    return (2, str(value))


def _curriculum_order(spec: str | None) -> tuple:
    """Additive curricula by (p set, f), 'all' last among them, then scale by c, then others."""
    try:
        curriculum = Curriculum.parse(spec) if spec else None
    except CurriculumError:
        curriculum = None
    if curriculum is None:
        return (3, 0, 0.0, str(spec))
    if curriculum.kind == "add":
        return (0, int(curriculum.p is not None), float(curriculum.f), "")
    if curriculum.kind == "all":
        return (0, 0, math.inf, "")
    return (1, 0, float(curriculum.c), "")


def _where_value(name: str, text: str) -> Any:
    if name == CURRICULUM:
        try:
            return Curriculum.parse(text).spec
        except CurriculumError:
            return text
    try:
        return json.loads(text)
    except ValueError:
        return text


def select(runs: Runs, where: Sequence[str]) -> Runs:
    """The runs whose students match every "FIELD=VALUE[|VALUE...]" in `where` (--where).

    Values are read as JSON where they parse (10 matches 10.0), else as text;
    curriculum values as curriculum specs (add:f=1000K matches add:f=1M).
    """
    if not where:
        return runs
    students = runs.students
    fields = [experiment_fields(run) for run in students]
    known = {name for f in fields for name in f} | {ENV, ONLINE, TEACHER_ALGO, STUDENT_ALGO, BAG}
    keep = [True] * len(students)
    for condition in where:
        name, eq, values = condition.partition("=")
        if not eq or not name.strip():
            raise DcurError(f"--where needs FIELD=VALUE, got {condition!r}")
        resolved = resolve_field(name, known)
        wanted = {_canonical(_where_value(resolved, v.strip())) for v in values.split("|")}
        for index, f in enumerate(fields):
            keep[index] = keep[index] and _canonical(f.get(resolved)) in wanted
    chosen = [run for run, k in zip(students, keep, strict=True) if k]
    if not chosen:
        raise DcurError(f"no student run matches --where {' '.join(where)}")
    used = {id(run.teacher) for run in chosen if run.teacher is not None}
    return Runs(chosen, [t for t in runs.teachers if id(t) in used], runs.root, runs.incomplete)


TEACHER_DATA_FIELDS = frozenset({ENV, BAG, "teacher_size"})
"""What may differ between the column groups (environments) of one table: the teacher data."""


def _group_violations(fields: list[dict[str, Any]], keys: Sequence[str],
                      skip: set[str]) -> dict[str, dict[Any, int]]:
    """Fields (not in `skip`) that vary among runs with equal `keys`: field -> value -> a run index."""
    groups: dict[tuple, list[int]] = {}
    for index, f in enumerate(fields):
        groups.setdefault(tuple(_canonical(f.get(k)) for k in keys), []).append(index)
    varying: dict[str, dict[Any, int]] = {}
    for members in groups.values():
        names = {name for i in members for name in fields[i]}
        for name in sorted(names - skip):
            values: dict[Any, int] = {}
            for i in members:
                values.setdefault(_canonical(fields[i].get(name)), i)
            if len(values) > 1:
                merged = varying.setdefault(name, {})
                for value, i in values.items():
                    merged.setdefault(value, i)
    return varying


def _violations(fields: list[dict[str, Any]], keys: Sequence[str],
                skip: set[str]) -> dict[str, dict[Any, int]]:
    """What stops `keys` from arranging the runs into tables, as field -> value -> a run index.

    Within one table (equal values of the keys other than env_id and online_percent)
    every field must agree, except the teacher data between column groups when env_id
    is a key and the online % between row blocks when online_percent is; within one
    column group and block (equal values of all keys) everything but curriculum and
    seed must agree.
    """
    table_keys = [k for k in keys if k not in (ENV, ONLINE)]
    table_skip = set(skip) | set(keys)
    if ENV in keys:
        table_skip |= TEACHER_DATA_FIELDS
    varying = _group_violations(fields, table_keys, table_skip)
    for name, values in _group_violations(fields, keys, set(skip) | set(keys)).items():
        merged = varying.setdefault(name, {})
        for value, i in values.items():
            merged.setdefault(value, i)
    return varying


def _split_order(varying: Mapping[str, Any]) -> list[str]:
    return [f for f in _SPLIT_ORDER if f in varying] + sorted(f for f in varying if f not in _SPLIT_ORDER)


def _suggest(fields: list[dict[str, Any]], keys: list[str], skip: set[str]) -> list[str]:
    """Greedily add fields to `keys` until the runs arrange into tables."""
    suggestion = list(keys)
    while True:
        varying = _violations(fields, suggestion, skip)
        if not varying:
            return suggestion
        suggestion.append(_split_order(varying)[0])


def plan(runs: Runs, group_by: Sequence[str] = (), ignore: Sequence[str] = ()) -> list[TablePlan]:
    """Arrange the students of `runs` into tables; DcurError if runs that would share a table differ.

    Runs that would share a table must agree on every experiment field except
    curriculum and seed, the fields in `group_by` and those in `ignore`. `env_id` in
    `group_by` makes column groups, which may differ in their teacher data (env_id,
    bag, teacher_size) but nothing else; `online_percent` makes row blocks; any other
    field splits tables. Two runs of one experiment with the same seed are an error too.
    """
    students = runs.students
    fields = [experiment_fields(run) for run in students]
    known = {name for f in fields for name in f} | {ENV, ONLINE, TEACHER_ALGO, STUDENT_ALGO, BAG}
    keys: list[str] = []
    for name in group_by:
        resolved = resolve_field(name, known)
        if resolved == CURRICULUM:
            raise DcurError("curriculum is always the table's rows; it needs no --group-by")
        if resolved not in keys:
            keys.append(resolved)
    skip = {CURRICULUM, *(resolve_field(name, known) for name in ignore)}
    varying = _violations(fields, keys, skip)
    if varying:
        raise DcurError(_difference_message(varying, fields, students, runs, keys, skip))
    _check_seeds(students, fields, keys, skip, runs)

    split_keys = [k for k in keys if k not in (ENV, ONLINE)]
    by_table: dict[tuple, list[int]] = {}
    for index, f in enumerate(fields):
        by_table.setdefault(tuple(_canonical(f.get(k)) for k in split_keys), []).append(index)
    plans = []
    for table_key in sorted(by_table, key=lambda key: tuple(_sort_key(v) for v in key)):
        members = by_table[table_key]
        split = {k: fields[members[0]].get(k) for k in split_keys}
        plans.append(_table_plan(runs, [students[i] for i in members], [fields[i] for i in members],
                                 split, ENV in keys, ONLINE in keys, skip))
    return plans


def _difference_message(varying: dict[str, dict[Any, int]], fields: list[dict[str, Any]],
                        students: list[RunData], runs: Runs, keys: list[str], skip: set[str]) -> str:
    order = _split_order(varying)
    parts = []
    for name in order[:4]:
        examples = sorted(varying[name].items(), key=lambda item: _sort_key(item[0]))
        shown = ", ".join(f"{_show(fields[i].get(name))} in {runs.name(students[i])}"
                          for _, i in examples[:3])
        more = f", ... ({len(examples)} values)" if len(examples) > 3 else ""
        parts.append(f"{name} ({shown}{more})")
    more_fields = f" and {len(order) - 4} more fields" if len(order) > 4 else ""
    suggestion = _suggest(fields, keys, skip)
    return (f"runs that would share a table differ in {'; '.join(parts)}{more_fields}: pass "
            f"--group-by {','.join(suggestion)} to split them (or --ignore FIELD to pool over a field)")


def _check_seeds(students: list[RunData], fields: list[dict[str, Any]], keys: list[str], skip: set[str],
                 runs: Runs) -> None:
    seen: dict[tuple, RunData] = {}
    for run, f in zip(students, fields, strict=True):
        if run.seed is None:
            continue
        key = (*(_canonical(f.get(k)) for k in keys), _canonical(f.get(CURRICULUM)), run.seed)
        if key in seen:
            raise DcurError(f"two runs of one experiment have seed {run.seed}: {runs.name(seen[key])} and "
                            f"{runs.name(run)}; a seed counts once (remove one of them)")
        seen[key] = run


def _table_plan(runs: Runs, students: list[RunData], fields: list[dict[str, Any]], split: dict[str, Any],
                env_columns: bool, online_blocks: bool, skip: set[str]) -> TablePlan:
    columns: dict[Any, dict[Any, dict[Any, list[RunData]]]] = {}
    env_names: dict[Any, set[str]] = {}
    for run, f in zip(students, fields, strict=True):
        column = _canonical(f.get(ENV)) if env_columns else None
        env_names.setdefault(column, set()).add(str(f.get(ENV) or "?"))
        block = _canonical(f.get(ONLINE)) if online_blocks else None
        cells = columns.setdefault(column, {}).setdefault(block, {})
        cells.setdefault(_canonical(f.get(CURRICULUM)), []).append(run)
    column_groups = []
    for column_key in sorted(columns, key=_sort_key):
        blocks = columns[column_key]
        members = [run for cells in blocks.values() for cell in cells.values() for run in cell]
        teachers = {id(r.teacher): r.teacher for r in members if r.teacher is not None}
        env_name = " / ".join(sorted(env_names[column_key]))
        if len(teachers) > 1:
            raise DcurError(f"the {env_name} runs of one table learned from {len(teachers)} teachers: "
                            f"{', '.join(runs.name(t) for t in teachers.values())}; pass --group-by bag")
        if teachers and any(r.teacher is None for r in members):
            raise DcurError(f"some {env_name} runs have their teacher and some do not")
        cell_lists = {}
        for block_key in sorted(blocks, key=_sort_key):
            cells = [_cell(cell_runs) for cell_runs in blocks[block_key].values()]
            cell_lists[block_key] = sorted(cells, key=lambda c: _curriculum_order(c.curriculum))
        teacher = next(iter(teachers.values()), None)
        column_groups.append(ColumnGroup(env_name, column_key, cell_lists, teacher))
    common: dict[str, Any] = {}
    varying: dict[str, dict[str, Any]] = {}
    for name in sorted({name for f in fields for name in f} - skip):
        values = {_canonical(f.get(name)): f.get(name) for f in fields}
        if len(values) == 1:
            common[name] = next(iter(values.values()))
        elif name not in (ENV, BAG, ONLINE):
            varying[name] = {str(f.get(ENV) or "?"): f.get(name) for f in fields}
    block_field = ONLINE if online_blocks else None
    return TablePlan(_title(split, runs), split, column_groups, block_field, common, varying, runs)


def _cell(runs: list[RunData]) -> Cell:
    first = runs[0]
    spec = first.curriculum.spec if first.curriculum is not None else first.curriculum_spec
    return Cell(spec, first.label, first.kind, sorted(runs, key=lambda r: (r.seed is None, r.seed)))


def _plain(value: Any) -> str:
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def format_percent(value: Any) -> str:
    number = float(value or 0.0)
    return f"{number:g}%"


def _title(split: Mapping[str, Any], runs: Runs) -> str:
    parts = []
    teacher_algo, student_algo = split.get(TEACHER_ALGO), split.get(STUDENT_ALGO)
    if TEACHER_ALGO in split or STUDENT_ALGO in split:
        left = str(teacher_algo).upper() if teacher_algo else "?"
        right = str(student_algo).upper() if student_algo else "?"
        if TEACHER_ALGO in split and STUDENT_ALGO in split:
            parts.append(f"{left} to {right} teaching")
        elif TEACHER_ALGO in split:
            parts.append(f"{left} teacher data")
        else:
            parts.append(f"{right} students")
    for name, value in split.items():
        if name in (TEACHER_ALGO, STUDENT_ALGO):
            continue
        if name == BAG and value:
            shown = display_path(Path(value).parent if Path(value).name == "bag" else Path(value), runs.root)
            parts.append(f"teacher data {shown}")
        else:
            parts.append(f"{name}={_plain(value)}")
    return "; ".join(parts)

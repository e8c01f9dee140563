"""Run directories read back for a report: config, progress and test returns, teachers linked.

A run directory is what `RunLog` writes: config.json and progress.csv (and test_returns.csv).
A run whose config says "command": "teach" is a teacher, "learn" (or no command, as in older
logs) a student. A student's teacher is the teacher run whose bag the student learned from
(the student's config "bag" is TEACHER_DIR/bag).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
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

CURRICULUM = "curriculum"

BAG = "bag"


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
    def section(self) -> str | None:
        """The curriculum's table section ("Additive curricula", ...), None if it does not parse."""
        curriculum = self.curriculum
        return None if curriculum is None else curriculum.section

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

    def cut(self, epochs: int) -> None:
        """Keep epochs 1..`epochs` only: progress rows and test episodes."""
        self.progress = [row for row in self.progress if row["epoch"] <= epochs]
        kept = self.test_epochs <= epochs
        self.test_epochs, self.test_returns = self.test_epochs[kept], self.test_returns[kept]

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
    cut_at: int | None = None
    """Unfinished runs reported as they stand: every student cut to its first `cut_at` epochs."""

    def in_progress_note(self) -> str | None:
        """What a report of runs cut short says of them (None when none was cut)."""
        if self.cut_at is None:
            return None
        expected = sorted({r.expected_epochs for r in self.students if r.expected_epochs is not None})
        of = f" of {'/'.join(map(str, expected))}" if expected else ""
        teachers = [f"{self.name(t)} at {t.epochs_done} of {t.expected_epochs}"
                    for t in self.teachers if not t.complete]
        return (f"In progress: every student's first {self.cut_at}{of} epochs, the fewest any has finished; "
                "M1 and M2 are of those epochs, not of finished runs"
                + (f"; unfinished teachers as they stand: {', '.join(teachers)}" if teachers else "") + ".")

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


UNFINISHED = ("stop", "skip", "cut")
"""What a report does with runs that have fewer epochs than their config asks for: stop with an error,
skip them, or cut every student to the epochs all have finished (a long sweep's state)."""


def collect_runs(sources: Path | Sequence[Path], teachers: Sequence[Path] = (),
                 unfinished: str = "stop") -> Runs:
    """Load every run in `sources` and link each student to its teacher.

    Each source is a run directory (a teacher if its command is 'teach', else a
    student) or a directory searched for run directories. `teachers` are more teacher
    runs (`--teacher`); a student that records no bag takes the one given there.
    Runs with fewer epochs than their config's train.epochs stop the report with a
    DcurError (`unfinished` "stop"), are left out and listed in `Runs.incomplete` ("skip"), or
    are reported as they stand ("cut": every student cut to the fewest epochs any student has
    finished, `Runs.cut_at`, so that the rows compare the same stage of training).
    """
    if unfinished not in UNFINISHED:
        raise DcurError(f"unfinished runs: {' or '.join(UNFINISHED)}, got {unfinished!r}")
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
    if incomplete and unfinished == "cut":
        runs.cut_at = min(s.epochs_done for s in students)
        if runs.cut_at == 0:
            raise DcurError(f"{runs.name(min(students, key=lambda s: s.epochs_done))} has not finished "
                            "an epoch yet")
        for student in students:
            student.cut(runs.cut_at)
    elif incomplete:
        if unfinished == "stop":
            shown = ", ".join(f"{runs.name(r)} ({r.epochs_done} of {r.expected_epochs} epochs)"
                              for r in incomplete[:3])
            more = f" and {len(incomplete) - 3} more" if len(incomplete) > 3 else ""
            raise DcurError(f"{len(incomplete)} runs are not finished: {shown}{more}; "
                            "pass --skip-incomplete to leave them out, or --in-progress to report them "
                            "as they stand")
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

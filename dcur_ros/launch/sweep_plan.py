"""A sweep's plan: which runs are units of the schedule (alone or in cohorts), and what is left to do.

Students that share what `LearnRun` declares shared (`dcur_ros.run.cohort_key`) and the runs they
wait for train together as cohorts, cut so that every job slot has one (`plan_units`). An
interrupted cohort that left a checkpoint is planned again as it was, so that it resumes
(`interrupted_cohorts`). A run directory made from another description of the run (the
experiment file was edited) is refused by name (`check_recorded`), so a sweep directory never
mixes two settings.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dcur_ros.errors import DcurError
from dcur_ros.experiment import Experiment, PlannedRun
from dcur_ros.launch.worker import read_status
from dcur_ros.results.resume import CHECKPOINT_DIR, STATE_FILE, checkpoint_path
from dcur_ros.results.student_checkpoint import checkpoint_mismatch, recorded_cohort
from dcur_ros.run import LearnCohort, LearnRun, Run, cohort_key, run_identity

PLAN_FILE = "plan.json"

RUNS_DIR = "runs"

LOGS_DIR = "logs"

COHORTS_DIR = "cohorts"

DEFAULT_MAX_COHORT = 20
"""Members per cohort at most: about where a CPU core's gain from batching levels off."""


@dataclass(frozen=True)
class Unit:
    """What one worker process runs: one planned run, or a cohort of planned students."""

    name: str
    members: tuple[PlannedRun, ...]
    run: Run | LearnCohort
    after: tuple[str, ...] = ()
    beside: tuple[str, ...] = ()
    """Runs it starts beside, once they have started (live students' teacher)."""

    @property
    def out(self) -> Path:
        return self.run.out

    @property
    def is_cohort(self) -> bool:
        return isinstance(self.run, LearnCohort)

    @property
    def member_dirs(self) -> tuple[Path, ...]:
        """The members' run directories, when they are not the unit's own (a cohort's)."""
        return tuple(m.run.out for m in self.members) if self.is_cohort else ()


def plan_units(experiment: Experiment, runs: list[PlannedRun], slots: int, cohorts: bool = True,
               max_cohort: int = DEFAULT_MAX_COHORT, device: str = "cpu") -> list[Unit]:
    """`runs` as units of the schedule, in plan order: teachers alone, students in cohorts.

    An interrupted cohort that left a checkpoint (`interrupted_cohorts`) is planned again as
    it was, so that it resumes, with `cohorts` off too. The other students group by what a cohort shares
    (`dcur_ros.run.cohort_key`) and the runs they wait for (one with a checkpoint of its
    own resumes alone); a group of n is cut into ceil(n / size) cohorts of near-equal
    size, where size = min(max_cohort, ceil(n / slots)). A cohort of one is trained as its
    plain run.
    """
    if max_cohort < 1:
        raise DcurError(f"the largest cohort must have at least 1 member, got {max_cohort}")
    groups: dict[tuple, list[PlannedRun]] = {}
    order: list[tuple] = []
    # Even with cohorts off: its members' progress is in its checkpoint, which they alone would not continue.
    resumed = {unit.members[0].name: unit for unit in interrupted_cohorts(experiment, runs, device)}
    in_resumed = {planned.name for unit in resumed.values() for planned in unit.members}
    for planned in runs:
        if planned.name in in_resumed:
            if planned.name in resumed:  # where its first member is in the plan
                order.append(("resume", planned.name))
            continue
        if cohorts and isinstance(planned.run, LearnRun) and not resumable(planned.run.out):
            key: tuple = ("cohort", planned.after, planned.beside, cohort_key(planned.run))
        else:
            key = ("single", planned.name)
        if key not in groups:
            groups[key] = []
            order.append(key)
        groups[key].append(planned)
    units = []
    for key in order:
        if key[0] == "resume":
            units.append(resumed[key[1]])
            continue
        group = groups[key]
        if key[0] == "single":
            units.append(Unit(group[0].name, (group[0],), group[0].run, group[0].after, group[0].beside))
            continue
        size = min(max_cohort, -(-len(group) // max(1, slots)))
        count = -(-len(group) // size)
        for index in range(count):
            chunk = group[index * len(group) // count:(index + 1) * len(group) // count]
            if len(chunk) == 1:
                units.append(Unit(chunk[0].name, (chunk[0],), chunk[0].run, chunk[0].after, chunk[0].beside))
                continue
            units.append(_cohort_unit(experiment, tuple(chunk), device))
    return units


def _cohort_unit(experiment: Experiment, members: tuple[PlannedRun, ...], device: str) -> Unit:
    first = members[0]
    name = f"{COHORTS_DIR}/{first.name.removeprefix('students/')}+{len(members) - 1}"
    cohort = LearnCohort(members=tuple(m.run.replace(overwrite=True) for m in members),
                         out=experiment.out / name, ros=first.run.ros, device=device, overwrite=True,
                         checkpoint_every=first.run.checkpoint_every)
    return Unit(name, members, cohort, first.after, first.beside)


def interrupted_cohorts(experiment: Experiment, runs: list[PlannedRun], device: str = "cpu") -> list[Unit]:
    """The cohorts of an earlier attempt at this sweep that left a checkpoint and can continue it.

    Each is found by its checkpoint under OUT/cohorts, its members by its cohort.json. It is
    planned again as the same unit (same members in the same order, so the same name and
    directory) when every member is among `runs` (still to do) and the members still form one
    cohort; otherwise it is left alone, and its members are planned anew. A DcurError when such
    a cohort's checkpoint cannot be continued (`checkpoint_mismatch`: written by another
    version's format, or unreadable): starting its members again would delete the epochs it
    holds, so that is left to the user.
    """
    base = experiment.out / COHORTS_DIR
    if not base.is_dir():
        return []
    by_dir = {planned.run.out.resolve(): planned for planned in runs if isinstance(planned.run, LearnRun)}
    units = []
    for state in sorted(base.glob(f"**/{CHECKPOINT_DIR}/{STATE_FILE}")):
        recorded = recorded_cohort(state.parent.parent)
        if recorded is None:
            continue
        members = tuple(by_dir.get(m.out.resolve()) for m in recorded.members)
        if any(planned is None for planned in members) or \
                len({(planned.after, cohort_key(planned.run)) for planned in members}) != 1:
            continue
        unit = _cohort_unit(experiment, members, device)
        if unit.out.resolve() != state.parent.parent.resolve():
            continue
        why = checkpoint_mismatch(unit.run)
        if why is not None:
            raise DcurError(f"cohort {unit.name} in {experiment.out} cannot resume: {why}. Resume it with "
                            f"the dcur-ros that wrote it, or delete {unit.out} and its members' run "
                            "directories to train them again")
        units.append(unit)
        for planned in members:
            del by_dir[planned.run.out.resolve()]
    return units


def log_path(experiment: Experiment, planned: PlannedRun | Unit) -> Path:
    return experiment.out / LOGS_DIR / f"{planned.name.replace('/', '__')}.log"


def is_done(planned: PlannedRun) -> bool:
    """Whether `planned` has finished: its worker wrote status done and its files are there."""
    status = read_status(planned.run.out)
    done = status is not None and status.get("state") == "done"
    return done and (planned.run.out / "progress.csv").exists()


def resumable(run_dir: Path) -> bool:
    """Whether a run that is not done left a checkpoint to continue from."""
    return checkpoint_path(run_dir).exists()


def check_recorded(experiment: Experiment, planned: PlannedRun) -> None:
    """Refuse a run directory that was made from a different description of the run."""
    recorded = experiment.out / RUNS_DIR / f"{planned.name}.json"
    if not recorded.exists() or not planned.run.out.exists():
        return
    try:
        old = run_identity(json.loads(recorded.read_text()))
    except (OSError, json.JSONDecodeError, DcurError):
        return
    new = run_identity(json.loads(json.dumps(planned.run.to_dict())))
    if old != new:
        differing = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        detail = differing[0]
        old_part, new_part = old.get(detail), new.get(detail)
        if isinstance(old_part, dict) and isinstance(new_part, dict):
            inner = sorted(k for k in set(old_part) | set(new_part) if old_part.get(k) != new_part.get(k))
            detail = f"{detail}.{inner[0]}" if inner else detail
        raise DcurError(f"run {planned.name} in {experiment.out} was made with other settings "
                        f"({detail}: {_value(old, detail)} there, {_value(new, detail)} now); "
                        "use another --out, or delete that run's directory to redo it")


def _value(document: dict[str, Any], dotted: str) -> Any:
    value: Any = document
    for part in dotted.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    return value

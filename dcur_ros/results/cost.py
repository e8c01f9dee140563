"""What a report's runs took: each training process's wall time and its gradient steps per second.

A run records ``wall_time`` in every progress.csv row: seconds since it started, carried on
across resumes, so the last row is its whole running time. Time it spent stopped (SIGSTOP)
counts in; time between an interruption and its resume does not. The members of a cohort
share one process (their config's ``cohort.out``): that process took the longest member's
time, and did all the members' gradient steps in it.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from dcur_ros.results.run_dirs import RunData, Runs
from dcur_ros.results.runlog import epoch_increments


@dataclass(frozen=True)
class ProcessCost:
    """One training process: a teacher, a single student or a cohort."""

    name: str
    role: str
    """'teacher', 'student' or 'cohort'."""
    runs: int
    """Its runs in the report."""
    members: int
    """Its runs in all (a cohort may have members that the report left out)."""
    epochs: int
    env_steps: int
    gradient_steps: int
    wall_time: float
    median_epoch_time: float
    """The median of the longest member's epoch durations: an epoch, pauses and bursts of load aside."""

    @property
    def gradient_steps_per_second(self) -> float:
        return self.gradient_steps / self.wall_time if self.wall_time > 0 else math.nan


def _last(run: RunData, column: str) -> float | None:
    if not run.progress:
        return None
    value = run.progress[-1].get(column)
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


def _median_epoch_time(run: RunData) -> float:
    seconds = [wall for wall, _ in epoch_increments(run.progress)]
    return statistics.median(seconds) if seconds else math.nan


def _cost(name: str, role: str, runs: Sequence[RunData], members: int) -> ProcessCost | None:
    walls = [_last(r, "wall_time") for r in runs]
    steps = [_last(r, "gradient_steps") for r in runs]
    if any(w is None for w in walls) or any(s is None for s in steps):
        return None
    longest = runs[walls.index(max(walls))]
    return ProcessCost(name=name, role=role, runs=len(runs), members=members,
                       epochs=max(len(r.progress) for r in runs),
                       env_steps=int(sum(_last(r, "env_steps") or 0 for r in runs)),
                       gradient_steps=int(sum(steps)), wall_time=max(walls),
                       median_epoch_time=_median_epoch_time(longest))


def process_costs(runs: Runs) -> list[ProcessCost]:
    """The teachers, then the students grouped by process; runs that record no time or steps are left out."""
    costs = [_cost(runs.name(t), "teacher", [t], 1) for t in runs.teachers]
    cohorts: dict[str, list[RunData]] = {}
    for student in runs.students:
        cohort = student.config.get("cohort")
        if isinstance(cohort, dict) and isinstance(cohort.get("out"), str):
            cohorts.setdefault(cohort["out"], []).append(student)
        else:
            costs.append(_cost(runs.name(student), "student", [student], 1))
    for out, members in cohorts.items():
        size = members[0].config["cohort"].get("members")
        size = size if isinstance(size, int) else len(members)
        costs.append(_cost(Path(out).name, "cohort", members, size))
    return [c for c in costs if c is not None]


def _hours(seconds: float) -> str:
    return f"{seconds:,.0f} s ({seconds / 3600:.2f} h)"


def to_markdown(costs: Sequence[ProcessCost]) -> str:
    """A row per process and a total line."""
    lines = ["| process | kind | runs | epochs | env steps | gradient steps | wall time | gradient steps/s "
             "| median epoch |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for c in costs:
        runs = f"{c.runs}" if c.runs == c.members else f"{c.runs} of {c.members}"
        lines.append(f"| {c.name} | {c.role} | {runs} | {c.epochs} | {c.env_steps:,} | "
                     f"{c.gradient_steps:,} | {_hours(c.wall_time)} | {c.gradient_steps_per_second:.1f} | "
                     f"{c.median_epoch_time:.1f} s |")
    steps = sum(c.gradient_steps for c in costs)
    seconds = sum(c.wall_time for c in costs)
    rate = steps / seconds if seconds > 0 else math.nan
    return "\n".join([
        *lines, "",
        f"In all: {len(costs)} processes, {steps:,} gradient steps in {_hours(seconds)} of process time, "
        f"{rate:.1f} gradient steps per process-second.", "",
        "- Wall time: the last `wall_time` of each run's progress.csv, its own running time summed over "
        "resumes. Time stopped by SIGSTOP counts in; time between an interruption and its resume does not. "
        "It includes acting, test episodes and checkpoints.",
        "- A cohort's members share one process: its row sums their gradient steps over the longest "
        "member's time.",
        "- Median epoch: the median time between consecutive progress rows of that run, which a pause or "
        "a burst of other work on the machine moves far less than the total.", "",
    ])

"""The dry run of a sweep: its runs as a table, with their cost, status and grouping, and the wall time.

`plan_table` is what `dcur sweep --dry-run` prints; the last line estimates the wall time on
this machine (`dcur_ros.launch.estimate`): from the progress of runs started or done, else
from a probe of a few seconds.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from dcur_ros.experiment import Experiment, PlannedRun
from dcur_ros.launch.estimate import Estimate, Job, Shape, estimate, measured_rate
from dcur_ros.launch.sweep_plan import DEFAULT_MAX_COHORT, Unit, is_done, plan_units, resumable
from dcur_ros.results.student_checkpoint import checkpoint_epoch, checkpoint_matches
from dcur_ros.run import TeachRun


def plan_table(experiment: Experiment, slots: int = 1, cohorts: bool = True,
               max_cohort: int = DEFAULT_MAX_COHORT, estimate_wall: bool = True) -> str:
    """The runs of `experiment` with their cost and, for the runs to do, how they are grouped.

    A run's status is done, resume (it, or its cohort, continues from a checkpoint) or to do.
    With `estimate_wall`, the last line estimates the wall time on this machine
    (`dcur_ros.launch.estimate`): from the progress of runs started or done, else from a
    probe of a few seconds.
    """
    rows = [("run", "kind", "env / teacher", "algo", "curriculum", "online", "seed", "epochs",
             "grad steps", "status")]
    units = plan_units(experiment, [p for p in experiment.runs if not is_done(p)], slots, cohorts, max_cohort)
    resuming = {planned.name for unit in units if unit.is_cohort and checkpoint_matches(unit.run)
                for planned in unit.members}
    resuming |= {unit.name for unit in units if not unit.is_cohort and resumable(unit.out)}
    for planned in experiment.runs:
        run = planned.run
        status = "done" if is_done(planned) else "resume" if planned.name in resuming else "to do"
        if planned.kind == "teach":
            rows.append((planned.name, "teach", run.env_id, run.algo, "", "", str(run.seed),
                         str(run.config.train.epochs), f"{planned.gradient_steps:,}", status))
        else:
            rows.append((planned.name, "learn", planned.labels.get("teacher", ""), run.algo,
                         run.curriculum.spec, f"{run.online_percent:g}%", str(run.seed),
                         str(run.config.train.epochs), f"{planned.gradient_steps:,}", status))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)).rstrip()
             for row in rows]
    total = sum(p.gradient_steps for p in experiment.runs)
    todo = sum(p.gradient_steps for p in experiment.runs if not is_done(p))
    teachers = sum(1 for p in experiment.runs if p.kind == "teach")
    lines.append("")
    lines.append(f"{len(experiment.runs)} runs ({teachers} teachers, {len(experiment.runs) - teachers} "
                 f"students): {total:,} gradient steps, {todo:,} still to do; output {experiment.out}")
    sizes = [len(u.members) for u in units if u.is_cohort]
    if sizes:
        lines.append(f"{sum(sizes)} students to do train in {len(sizes)} cohorts of "
                     f"{', '.join(str(n) for n in sizes)}; --no-cohorts trains each alone")
    for unit in units:
        if unit.is_cohort and checkpoint_matches(unit.run):
            epoch = checkpoint_epoch(unit.out)
            lines.append(f"{unit.name} ({len(unit.members)} students) resumes from its checkpoint"
                         + ("" if epoch is None else f" after epoch {epoch}"))
    live: dict[str, int] = {}
    for planned in experiment.runs:
        for teacher in planned.beside:
            live[teacher] = live.get(teacher, 0) + (not is_done(planned))
    one_worker = ("" if slots >= 2 else "; with one worker they wait for its slot and learn from its "
                  "finished bag (--jobs 2 or more overlaps them)")
    for teacher, count in live.items():
        if count:
            lines.append(f"{count} live students start beside {teacher} and learn while it teaches "
                         f"(docs/live.md){one_worker}")
    overlap = sum(p.run.config.train.overlap_states * p.run.config.train.epochs
                  for p in experiment.runs if not is_done(p) and p.kind == "learn")
    if overlap:
        lines.append(f"the overlap diagnostic rolls out {overlap:,} student states to do, and trains a "
                     "classifier on them after every epoch")
    if estimate_wall:
        lines.append(wall_estimate(experiment, units, slots).summary(slots))
    return "\n".join(lines)


def estimate_jobs(experiment: Experiment, units: list[Unit]) -> list[Job]:
    """The units to do as the wall-time estimate sees them, after the finished runs (rates only)."""
    envs = {p.name: p.run.env_id for p in experiment.runs if isinstance(p.run, TeachRun)}
    jobs = []
    for planned in experiment.runs:
        if is_done(planned):
            config = _read_json(planned.run.out / "config.json")
            cohort = config.get("cohort") if isinstance(config.get("cohort"), dict) else {}
            jobs.append(_job(planned.name, (planned,), envs, 0, (), int(cohort.get("members", 1))))
    for unit in units:
        first = unit.members[0]
        done = _steps_done(first.run.out / "progress.csv")
        jobs.append(_job(unit.name, unit.members, envs, max(0, first.gradient_steps - done), unit.after,
                         len(unit.members), unit.beside))
    return jobs


def _job(name: str, members: tuple[PlannedRun, ...], envs: dict[str, str], gradient_steps: int,
         after: tuple[str, ...], size: int, beside: tuple[str, ...] = ()) -> Job:
    first = members[0]
    train = first.run.config.train
    teachers = first.after or first.beside
    env_id = envs.get(teachers[0], "") if teachers else first.run.env_id
    left = gradient_steps / first.gradient_steps if first.gradient_steps else 0.0
    test_episodes = left * train.epochs * train.num_test_episodes * len(members)
    return Job(name, Shape(first.kind, first.run.algo, first.run.env_id or env_id, size), gradient_steps,
               env_steps=round(first.env_steps * left), test_steps=round(test_episodes * train.max_ep_len),
               after=after, progress=first.run.out / "progress.csv", algo_config=first.run.config.algo,
               beside=beside)


def wall_estimate(experiment: Experiment, units: list[Unit], slots: int) -> Estimate:
    """How long `units` take on `slots` workers here (`dcur_ros.launch.estimate`)."""
    return estimate(estimate_jobs(experiment, units), slots)


def _steps_done(progress: Path) -> int:
    if measured_rate(progress) is None:
        return 0
    with progress.open(newline="") as handle:
        return int(float(list(csv.DictReader(handle))[-1]["gradient_steps"]))


def _read_json(path: Path) -> dict[str, Any]:
    try:
        document = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return document if isinstance(document, dict) else {}

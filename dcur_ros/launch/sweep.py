"""The local sweep engine: an experiment's runs, N at a time on this machine, resumable.

Each run goes to a worker process (`python -m dcur_ros.launch.worker`) with one torch
thread; over ROS each run has its own namespace, so runs side by side never meet.
A run starts once the runs it waits for (a student's teacher) are done. Every run
directory holds `status.json`: the engine writes "running" when it starts the worker
and "failed" when the worker fails; the worker itself writes "done" when the run has
finished, so a run is done exactly when its own process said so.

Re-running the same sweep skips the runs that are done, continues a run that left a
checkpoint (`--resume`: teachers and students checkpoint every epoch by default, and a
resumed run equals an uninterrupted one) and redoes every other one from a clean
directory (a failed run without a checkpoint, one never started). A run whose
recorded description differs from the experiment's (the file was edited) is refused
by name, so a sweep directory never mixes two settings.
Ctrl-C stops every running run (their nodes too) and leaves finished runs intact. A
failing run is reported with its log path and the others go on; the students of a
failed teacher are skipped.

Students that share a teacher, an algorithm, every hyperparameter but the seed, the
online percentage and the way of running train together as cohorts
(`dcur_ros.run.LearnCohort`: one process, networks batched over a member axis, each
member bit for bit its single run on CPU), unless `cohorts=False`. A group is split
into cohorts of at most `max_cohort` members, and into at least as many cohorts as
there are job slots, so every core has work. A cohort is one unit of the schedule:
its members' directories are where their single runs' would be, each with its own
status.json, and the worker marks each member done. A cohort checkpoints every epoch
as its students would (COHORT/checkpoint, `dcur_ros.results.cohort_resume`), and an
interrupted cohort continues from its checkpoint with `--resume`, its members'
directories kept: a re-run plans that very cohort again first (whatever `--jobs` is
now), as long as all its members are still to do and their settings unchanged, in-process
or over ROS alike. A cohort with no checkpoint (killed in its first epoch) is redone from
a clean directory, its members' too.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dcur_ros.errors import DcurError
from dcur_ros.experiment import Experiment, PlannedRun
from dcur_ros.launch.environment import die_with_parent, ros_environment
from dcur_ros.launch.estimate import Estimate, Job, Shape, estimate
from dcur_ros.launch.worker import STATUS_FILE, read_status, write_run_file, write_status
from dcur_ros.run import LearnCohort, LearnRun, Run, TeachRun, cohort_key, run_identity

PLAN_FILE = "plan.json"
RUNS_DIR = "runs"
LOGS_DIR = "logs"
STOP_GRACE_S = 20.0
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
    it was, so that it resumes. The other students group by what a cohort shares
    (`dcur_ros.run.cohort_key`) and the runs they wait for (one with a checkpoint of its
    own resumes alone); a group of n is cut into ceil(n / size) cohorts of near-equal
    size, where size = min(max_cohort, ceil(n / slots)). A cohort of one is trained as its
    plain run.
    """
    if max_cohort < 1:
        raise DcurError(f"the largest cohort must have at least 1 member, got {max_cohort}")
    groups: dict[tuple, list[PlannedRun]] = {}
    order: list[tuple] = []
    resumed = {unit.members[0].name: unit for unit in interrupted_cohorts(experiment, runs, device)} \
        if cohorts else {}
    in_resumed = {planned.name for unit in resumed.values() for planned in unit.members}
    for planned in runs:
        if planned.name in in_resumed:
            if planned.name in resumed:  # where its first member is in the plan
                order.append(("resume", planned.name))
            continue
        if cohorts and isinstance(planned.run, LearnRun) and not resumable(planned.run.out):
            key: tuple = ("cohort", planned.after, cohort_key(planned.run))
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
            units.append(Unit(group[0].name, (group[0],), group[0].run, group[0].after))
            continue
        size = min(max_cohort, -(-len(group) // max(1, slots)))
        count = -(-len(group) // size)
        for index in range(count):
            chunk = group[index * len(group) // count:(index + 1) * len(group) // count]
            if len(chunk) == 1:
                units.append(Unit(chunk[0].name, (chunk[0],), chunk[0].run, chunk[0].after))
                continue
            units.append(_cohort_unit(experiment, tuple(chunk), device))
    return units


def _cohort_unit(experiment: Experiment, members: tuple[PlannedRun, ...], device: str) -> Unit:
    first = members[0]
    name = f"{COHORTS_DIR}/{first.name.removeprefix('students/')}+{len(members) - 1}"
    cohort = LearnCohort(members=tuple(m.run.replace(overwrite=True) for m in members),
                         out=experiment.out / name, ros=first.run.ros, device=device, overwrite=True,
                         checkpoint_every=first.run.checkpoint_every)
    return Unit(name, members, cohort, first.after)


def interrupted_cohorts(experiment: Experiment, runs: list[PlannedRun], device: str = "cpu") -> list[Unit]:
    """The cohorts of an earlier attempt at this sweep that left a checkpoint and can continue it.

    Each is found by its checkpoint under OUT/cohorts, its members by its cohort.json. It is
    planned again as the same unit (same members in the same order, so the same name and
    directory) when every member is among `runs` (still to do), the members still form one
    cohort, and the experiment describes them as the checkpoint's cohort
    (`checkpoint_matches`). Otherwise it is left alone, and its members are planned anew.
    """
    from dcur_ros.results.cohort_resume import checkpoint_matches, recorded_cohort
    from dcur_ros.results.resume import CHECKPOINT_DIR, STATE_FILE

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
        if unit.out.resolve() == state.parent.parent.resolve() and checkpoint_matches(unit.run):
            units.append(unit)
            for planned in members:
                del by_dir[planned.run.out.resolve()]
    return units


@dataclass
class SweepResult:
    """What a sweep did: names of runs by outcome, and the logs of the failed ones."""

    done: list[str] = field(default_factory=list)
    already_done: list[str] = field(default_factory=list)
    failed: dict[str, Path] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    interrupted: bool = False

    @property
    def ok(self) -> bool:
        return not self.failed and not self.skipped and not self.interrupted


def log_path(experiment: Experiment, planned: PlannedRun | Unit) -> Path:
    return experiment.out / LOGS_DIR / f"{planned.name.replace('/', '__')}.log"



def is_done(planned: PlannedRun) -> bool:
    """Whether `planned` has finished: its worker wrote status done and its files are there."""
    status = read_status(planned.run.out)
    done = status is not None and status.get("state") == "done"
    return done and (planned.run.out / "progress.csv").exists()


def resumable(run_dir: Path) -> bool:
    """Whether a run that is not done left a checkpoint to continue from."""
    from dcur_ros.results.resume import checkpoint_path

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


def plan_table(experiment: Experiment, slots: int = 1, cohorts: bool = True,
               max_cohort: int = DEFAULT_MAX_COHORT, estimate_wall: bool = True) -> str:
    """The runs of `experiment` with their cost and, for the runs to do, how they are grouped.

    A run's status is done, resume (it, or its cohort, continues from a checkpoint) or to do.
    With `estimate_wall`, the last line estimates the wall time on this machine
    (`dcur_ros.launch.estimate`): from the progress of runs started or done, else from a
    probe of a few seconds.
    """
    from dcur_ros.results.cohort_resume import checkpoint_epoch, checkpoint_matches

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
                         len(unit.members)))
    return jobs


def _job(name: str, members: tuple[PlannedRun, ...], envs: dict[str, str], gradient_steps: int,
         after: tuple[str, ...], size: int) -> Job:
    first = members[0]
    train = first.run.config.train
    env_id = envs.get(first.after[0], "") if first.after else first.run.env_id
    left = gradient_steps / first.gradient_steps if first.gradient_steps else 0.0
    test_episodes = left * train.epochs * train.num_test_episodes * len(members)
    return Job(name, Shape(first.kind, first.run.algo, first.run.env_id or env_id, size), gradient_steps,
               env_steps=round(first.env_steps * left), test_steps=round(test_episodes * train.max_ep_len),
               after=after, progress=first.run.out / "progress.csv", algo_config=first.run.config.algo)


def wall_estimate(experiment: Experiment, units: list[Unit], slots: int) -> Estimate:
    """How long `units` take on `slots` workers here (`dcur_ros.launch.estimate`)."""
    return estimate(estimate_jobs(experiment, units), slots)


def _steps_done(progress: Path) -> int:
    from dcur_ros.launch.estimate import measured_rate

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


class Engine:
    """Runs an experiment's plan: scheduling, status files, resume, progress, Ctrl-C.

    Subclasses say how one run is launched, polled and stopped (`launch`, `poll`,
    `terminate`): `LocalEngine` with worker processes on this machine, the Ray engine
    (`dcur_ros.launch.ray_engine`) with Ray tasks on a cluster.
    """

    name = "engine"

    def __init__(self, experiment: Experiment, jobs: int | None = None, poll_s: float = 0.2,
                 report: Callable[[str], None] | None = None, show_progress: bool = True,
                 cohorts: bool = True, max_cohort: int = DEFAULT_MAX_COHORT, device: str = "cpu") -> None:
        self.experiment = experiment
        self.jobs = max(1, jobs or os.cpu_count() or 1)
        self.cohorts = cohorts
        self.max_cohort = max_cohort
        self.device = device
        self.poll_s = poll_s
        self.show_progress = show_progress
        self._report = report
        self._bar: Any = None
        self._stop_requested = False

    def report(self, line: str) -> None:
        if self._report is not None:
            self._report(line)
        elif self._bar is not None:
            self._bar.write(line)
        else:
            print(line, flush=True)

    def prepare(self) -> None:
        """Write the plan and check that every existing run directory matches it."""
        out = self.experiment.out
        for planned in self.experiment.runs:
            check_recorded(self.experiment, planned)
        out.mkdir(parents=True, exist_ok=True)
        if self.experiment.source is not None:
            shutil.copyfile(self.experiment.source, out / "experiment.toml")
        plan = {"experiment": self.experiment.name,
                "runs": [{"name": p.name, "kind": p.kind, "after": list(p.after), "dir": str(p.run.out)}
                         for p in self.experiment.runs]}
        (out / PLAN_FILE).write_text(json.dumps(plan, indent=2) + "\n")

    @property
    def slots(self) -> int:
        """How many units run at once (cohorts are cut so that each slot has one)."""
        return self.jobs

    def run(self) -> SweepResult:
        """Run every run that is not done; returns what happened (never raises for a failed run)."""
        self.prepare()
        result = SweepResult()
        todo: list[PlannedRun] = []
        for planned in self.experiment.runs:
            if is_done(planned):
                result.already_done.append(planned.name)
            else:
                todo.append(planned)
        pending = plan_units(self.experiment, todo, self.slots, self.cohorts, self.max_cohort, self.device)
        finished = set(result.already_done)
        running: dict[str, tuple[Unit, Any, float]] = {}
        self._open_bar(len(self.experiment.runs), len(result.already_done))
        previous = self._install_signal_handlers()
        try:
            while pending or running:
                if self._stop_requested:
                    raise KeyboardInterrupt
                self._start_ready(pending, running, finished, result)
                self._collect(running, finished, result)
                self._update_bar(running)
                if pending and not running and not any(self._ready(u, finished) for u in pending):
                    break  # what is left waits on runs that will never be done
                time.sleep(self.poll_s)
        except KeyboardInterrupt:
            result.interrupted = True
            self.report(f"sweep interrupted: stopping {len(running)} running run(s); finished runs are kept")
        finally:
            for unit, handle, _ in running.values():
                self.terminate(handle)
                if result.interrupted:
                    for planned in unit.members:
                        write_status(planned.run.out, "interrupted")
            self._restore_signal_handlers(previous)
            self._close_bar()
            self.close()
        return result

    # ------------------------------------------------------------------ how a run is launched

    def launch(self, unit: Unit, run_file: Path, log: Path) -> Any:
        """Start the worker of `unit` (its run file and log given); a handle for poll and terminate."""
        raise NotImplementedError

    def poll(self, handle: Any) -> int | None:
        """The worker's exit code once it has ended, else None."""
        raise NotImplementedError

    def terminate(self, handle: Any) -> None:
        """Stop the worker and everything it started."""
        raise NotImplementedError

    def close(self) -> None:
        """Release what the engine holds once the sweep ends."""

    # ------------------------------------------------------------------ scheduling

    def _ready(self, unit: Unit, finished: set[str]) -> bool:
        return all(name in finished for name in unit.after)

    def _start_ready(self, pending: list[Unit], running: dict, finished: set[str],
                     result: SweepResult) -> None:
        for unit in list(pending):
            blocked = [name for name in unit.after if name in result.failed or name in result.skipped]
            if blocked:
                pending.remove(unit)
                for planned in unit.members:
                    result.skipped.append(planned.name)
                    self.report(f"skipped {planned.name}: {blocked[0]} did not finish")
                    self._advance_bar()
        for unit in list(pending):
            if len(running) >= self.jobs:
                return
            if not self._ready(unit, finished):
                continue
            pending.remove(unit)
            running[unit.name] = (unit, self._start(unit), time.monotonic())
            what = f" ({len(unit.members)} students)" if unit.is_cohort else ""
            self.report(f"started {unit.name}{what}")

    def _start(self, unit: Unit) -> Any:
        runs_dir = self.experiment.out / RUNS_DIR
        for planned in unit.members:  # each run's own description, what a later sweep checks against
            write_run_file(runs_dir / f"{planned.name}.json", planned.run.replace(overwrite=True))
        run_file = runs_dir / f"{unit.name}.json"
        if unit.is_cohort:
            write_run_file(run_file, unit.run)
        log = log_path(self.experiment, unit)
        log.parent.mkdir(parents=True, exist_ok=True)
        return self.launch(unit, run_file, log)

    def _collect(self, running: dict, finished: set[str], result: SweepResult) -> None:
        for name, (unit, handle, started) in list(running.items()):
            code = self.poll(handle)
            if code is None:
                continue
            del running[name]
            elapsed = time.monotonic() - started
            log = log_path(self.experiment, unit)
            for planned in unit.members:
                if code == 0 and is_done(planned):
                    finished.add(planned.name)
                    result.done.append(planned.name)
                    self.report(f"done {planned.name} in {elapsed:.0f} s")
                else:
                    write_status(planned.run.out, "failed", exit_code=code, log=str(log))
                    result.failed[planned.name] = log
                    self.report(f"FAILED {planned.name} (exit code {code}) after {elapsed:.0f} s; log: {log}")
                self._advance_bar()

    # ------------------------------------------------------------------ signals and progress

    def _install_signal_handlers(self) -> dict:
        import threading

        if threading.current_thread() is not threading.main_thread():
            return {}
        previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

        def request_stop(*_: Any) -> None:
            self._stop_requested = True

        for sig in previous:
            signal.signal(sig, request_stop)
        return previous

    @staticmethod
    def _restore_signal_handlers(previous: dict) -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    def _open_bar(self, total: int, done: int) -> None:
        if not self.show_progress:
            return
        from tqdm import tqdm

        self._bar = tqdm(total=total, initial=done, desc=f"sweep {self.experiment.name}", unit="run",
                         disable=None)

    def _advance_bar(self) -> None:
        if self._bar is not None:
            self._bar.update(1)

    def _update_bar(self, running: dict) -> None:
        if self._bar is not None:
            names = ", ".join(name.rsplit("/", 1)[-1] for name in running)
            self._bar.set_postfix_str(f"running: {names}" if names else "", refresh=True)

    def _close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class LocalEngine(Engine):
    """Runs an experiment on this machine: each run a worker process, `jobs` at a time."""

    name = "local"

    def launch(self, unit: Unit, run_file: Path, log: Path) -> subprocess.Popen:
        return start_worker(run_file, log, unit.out, unit.member_dirs)

    def poll(self, handle: subprocess.Popen) -> int | None:
        return handle.poll()

    def terminate(self, handle: subprocess.Popen) -> None:
        stop_worker(handle)


def start_worker(run_file: Path, log: Path, run_dir: Path,
                 member_dirs: tuple[Path, ...] | list[Path] = ()) -> subprocess.Popen:
    """A fresh attempt at a run: clean its directory, mark it running, start its worker process.

    Whatever is left of an earlier attempt (a worker or nodes whose command line names the
    run's files) is killed first, so two attempts never write to one directory. A run with
    a checkpoint continues from it (`--resume`), and so does a cohort whose directory holds
    a checkpoint of this very cohort (`checkpoint_matches`); any other starts again from a
    clean directory. A cohort's member directories (`member_dirs`) are kept, or cleaned,
    with it, and marked too.
    """
    kill_leftovers(run_dir, run_file)
    resume = _resumable_cohort(run_file, run_dir) if member_dirs else resumable(run_dir)
    for directory in (run_dir, *member_dirs):
        if directory.exists() and not resume:
            shutil.rmtree(directory)  # a run that is not done and has no checkpoint starts again
        directory.mkdir(parents=True, exist_ok=True)
        write_status(directory, "running", resumed=resume)
    env = ros_environment()
    env.setdefault("OMP_NUM_THREADS", "1")
    with open(log, "w") as log_file:
        return subprocess.Popen([sys.executable, "-m", "dcur_ros.launch.worker", str(run_file),
                                 *(["--resume"] if resume else [])],
                                stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=env, start_new_session=True, preexec_fn=die_with_parent)


def _resumable_cohort(run_file: Path, cohort_dir: Path) -> bool:
    """Whether the cohort of `run_file` can continue the checkpoint in `cohort_dir`."""
    from dcur_ros.results.cohort_resume import checkpoint_matches
    from dcur_ros.run import run_from_dict

    try:
        cohort = run_from_dict(json.loads(run_file.read_text()))
    except (OSError, ValueError, DcurError):
        return False  # the worker says what is wrong with the file
    return isinstance(cohort, LearnCohort) and checkpoint_matches(cohort, cohort_dir)


def kill_leftovers(run_dir: Path, run_file: Path, timeout_s: float = 20.0) -> None:
    """SIGKILL every process of ours whose command line names `run_dir` or `run_file`; wait for them."""
    needles = (str(run_dir.resolve()), str(run_file.resolve()), str(run_file))
    deadline = time.monotonic() + timeout_s
    while True:
        found = [pid for pid, cmdline in _processes() if any(n in cmdline for n in needles)]
        if not found:
            return
        for pid in found:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
        if time.monotonic() > deadline:
            raise DcurError(f"processes {found} of an earlier attempt at {run_dir} do not stop")
        time.sleep(0.1)


def _processes() -> list[tuple[int, str]]:
    me = os.getpid()
    found = []
    for entry in Path("/proc").iterdir() if Path("/proc").is_dir() else ():
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        with contextlib.suppress(OSError):
            raw = (entry / "cmdline").read_bytes()
            if raw:
                found.append((int(entry.name), raw.replace(b"\0", b" ").decode(errors="replace")))
    return found


def run_sweep(experiment: Experiment, jobs: int | None = None, **options: Any) -> SweepResult:
    """Run `experiment` with the local engine (see `LocalEngine`)."""
    return LocalEngine(experiment, jobs, **options).run()


def summarize(experiment: Experiment, result: SweepResult) -> str:
    lines = [f"sweep {experiment.name}: {len(result.done)} run(s) done now, {len(result.already_done)} "
             f"already done, {len(result.failed)} failed, {len(result.skipped)} skipped; "
             f"output {experiment.out}"]
    for name, log in result.failed.items():
        lines.append(f"  failed: {name} (log: {log})")
    for name in result.skipped:
        lines.append(f"  skipped: {name}")
    return "\n".join(lines)


def stop_worker(process: subprocess.Popen) -> None:
    """SIGINT the worker's process group (its supervisor stops its nodes), SIGKILL after a grace time."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGINT)
    try:
        process.wait(timeout=STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait()


__all__ = ["STATUS_FILE", "Engine", "LocalEngine", "SweepResult", "Unit", "plan_table", "plan_units",
           "run_sweep", "summarize"]

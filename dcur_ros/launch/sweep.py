"""The local sweep engine: an experiment's runs, N at a time on this machine, resumable.

Each unit of the plan (`dcur_ros.launch.sweep_plan`: a run, or a cohort of students) goes
to a worker process (`python -m dcur_ros.launch.worker`) with one torch thread; over ROS
each run has its own namespace, so runs side by side never meet. A unit starts once the
runs it waits for (a student's teacher) are done. Every run directory holds `status.json`:
the engine writes "running" when it starts the worker and "failed" when the worker fails;
the worker itself writes "done", so a run is done exactly when its own process said so.
Re-running the same sweep skips the runs that are done and continues those that left a
checkpoint (`--resume`; a resumed run equals an uninterrupted one). Ctrl-C stops every
running run (their nodes too) and keeps finished runs; a failing run is reported with its
log path and the others go on; the students of a failed teacher are skipped.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from dcur_ros.atomic_file import write_json
from dcur_ros.experiment import Experiment, PlannedRun
from dcur_ros.launch.sweep_plan import (
    DEFAULT_MAX_COHORT,
    PLAN_FILE,
    RUNS_DIR,
    Unit,
    check_recorded,
    is_done,
    log_path,
    plan_units,
)
from dcur_ros.launch.worker import write_run_file, write_status
from dcur_ros.launch.worker_processes import start_worker, stop_worker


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
                "runs": [{"name": p.name, "kind": p.kind, "after": list(p.after), "beside": list(p.beside),
                          "dir": str(p.run.out)} for p in self.experiment.runs]}
        write_json(out / PLAN_FILE, plan, indent=2)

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
                if pending and not running and not any(self._ready(u, finished, running) for u in pending):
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

    def _ready(self, unit: Unit, finished: set[str], running: dict | None = None) -> bool:
        """Whether `unit` may start: what it comes after is done, and what it starts beside has begun
        (a teacher whose run directory has its config.json, which its live students read)."""
        def begun(name: str) -> bool:
            return name in finished or (name in (running or ()) and
                                        (self.experiment.run_named(name).run.out / "config.json").is_file())

        return all(name in finished for name in unit.after) and all(begun(name) for name in unit.beside)

    def _start_ready(self, pending: list[Unit], running: dict, finished: set[str],
                     result: SweepResult) -> None:
        for unit in list(pending):
            blocked = [name for name in (*unit.after, *unit.beside)
                       if name in result.failed or name in result.skipped]
            if blocked:
                pending.remove(unit)
                for planned in unit.members:
                    result.skipped.append(planned.name)
                    self.report(f"skipped {planned.name}: {blocked[0]} did not finish")
                    self._advance_bar()
        for unit in list(pending):
            if len(running) >= self.jobs:
                return
            if not self._ready(unit, finished, running):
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

"""A run's worker process: started on a clean (or resumable) directory, stopped, and reaped.

`start_worker` kills whatever is left of an earlier attempt at the run first (`kill_leftovers`:
every process of ours whose command line names the run's files), so two attempts never write
to one directory; `stop_worker` gives the worker's own supervisor the time to stop its nodes.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from dcur_ros.errors import DcurError
from dcur_ros.launch.environment import prepare_child_session, ros_environment
from dcur_ros.launch.supervisor import STOP_GRACE_S
from dcur_ros.launch.sweep_plan import resumable
from dcur_ros.launch.worker import write_status
from dcur_ros.results.student_checkpoint import checkpoint_matches
from dcur_ros.run import LearnCohort, run_from_dict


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
                                env=env, start_new_session=True, preexec_fn=prepare_child_session)


def _resumable_cohort(run_file: Path, cohort_dir: Path) -> bool:
    """Whether the cohort of `run_file` can continue the checkpoint in `cohort_dir`."""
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


def stop_worker(process: subprocess.Popen) -> None:
    """SIGINT the worker's process group (its supervisor stops its nodes), SIGKILL after a grace time."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGINT)
    try:
        # The worker's supervisor gives its nodes STOP_GRACE_S, then the worker itself must exit.
        process.wait(timeout=2 * STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait()

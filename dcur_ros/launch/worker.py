"""`python -m dcur_ros.launch.worker RUN.json [--resume]`: execute one run described in a file.

The sweep and the demo run many runs side by side, each in a process of its own; this
is that process. The file holds `run.to_dict()`. When the run has finished, the worker
writes `status.json` with state "done" into the run directory: the only sign a sweep
trusts that a run is complete (for a cohort, in every member's directory too). Errors
are one line and exit 2.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from dcur_ros.atomic_file import write_json
from dcur_ros.errors import DcurError
from dcur_ros.launch import execute
from dcur_ros.run import run_from_dict

STATUS_FILE = "status.json"


def write_run_file(path: Path, run: Any) -> Path:
    """Write `run` (a TeachRun or LearnRun) where a worker can read it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_json(path, run.to_dict(), indent=2)


def write_status(run_dir: Path, state: str, **details: Any) -> None:
    """Record a run's state (running, done, failed, interrupted) atomically in RUN_DIR/status.json."""
    run_dir.mkdir(parents=True, exist_ok=True)
    document = {"state": state, "time": time.time(), "pid": os.getpid(), **details}
    write_json(run_dir / STATUS_FILE, document)


def read_status(run_dir: Path) -> dict[str, Any] | None:
    try:
        document = json.loads((run_dir / STATUS_FILE).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return document if isinstance(document, dict) else None


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    resume = "--resume" in argv
    argv = [a for a in argv if a != "--resume"]
    if len(argv) != 1:
        print("usage: python -m dcur_ros.launch.worker RUN.json [--resume]", file=sys.stderr)
        return 2
    try:
        try:
            document = json.loads(Path(argv[0]).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DcurError(f"cannot read run file {argv[0]}: {exc}") from None
        run = run_from_dict(document)
        if resume:  # a teacher, a student, or a cohort (in-process or over ROS)
            run = run.replace(resume=True)
        code = execute(run, show_progress=False)
        if code == 0:
            for member in getattr(run, "members", ()):
                write_status(member.out, "done")
            write_status(run.out, "done")
        return code
    except DcurError as exc:
        print(f"dcur: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

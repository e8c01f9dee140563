"""`python -m dcur_ros.launch.worker RUN.json`: execute one run described in a file.

The demo (and a sweep) run many runs side by side, each in a process of its own; this
is that process. The file holds `run.to_dict()`; errors are one line and exit 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dcur_ros.errors import DcurError


def write_run_file(path: Path, run) -> Path:
    """Write `run` (a TeachRun or LearnRun) where a worker can read it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(run.to_dict(), indent=2) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    from dcur_ros.launch import execute
    from dcur_ros.run import run_from_dict

    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 1:
        print("usage: python -m dcur_ros.launch.worker RUN.json", file=sys.stderr)
        return 2
    try:
        try:
            document = json.loads(Path(argv[0]).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DcurError(f"cannot read run file {argv[0]}: {exc}") from None
        return execute(run_from_dict(document), show_progress=False)
    except DcurError as exc:
        print(f"dcur: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

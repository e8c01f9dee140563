"""JSON files that a reader sees whole or not at all."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def write_json(path: Path | str, document: Any, *, indent: int | None = None) -> Path:
    """Write `document` to PATH through a sibling temporary file and a rename.

    A run's files (config.json, status.json, cohort.json, ...) are polled by other processes while
    it runs, and a run may be killed at any moment: `os.replace` makes the new file appear at
    once, so a reader never meets an empty or half-written one, and a kill leaves the old file.
    """
    path = Path(path)
    temporary = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        temporary.write_text(json.dumps(document, indent=indent) + "\n")
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    return path

"""Comparing progress.csv rows of two runs: wall times aside, NaN equal to NaN."""

from __future__ import annotations

import csv
import math
from pathlib import Path

from dcur_ros.results.runlog import drop_wall_time


def without_wall_time(rows: list[dict]) -> list[dict]:
    """Parsed rows (`read_progress`) without the wall-time columns, NaN as "nan" so that it equals itself."""
    def comparable(value):
        return "nan" if isinstance(value, float) and math.isnan(value) else value
    return [{k: comparable(v) for k, v in row.items()} for row in drop_wall_time(rows)]


def progress_rows(path: Path) -> list[dict[str, str]]:
    """A progress.csv's cells as written, without the wall-time columns."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert rows
    return drop_wall_time(rows)

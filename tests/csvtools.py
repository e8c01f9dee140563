"""Comparing progress.csv rows of two runs: wall times aside, NaN equal to NaN."""

from __future__ import annotations

import math

from dcur_ros.results.runlog import WALL_TIME_COLUMNS


def without_wall_time(rows: list[dict]) -> list[dict]:
    def comparable(value):
        return "nan" if isinstance(value, float) and math.isnan(value) else value
    return [{k: comparable(v) for k, v in row.items() if k not in WALL_TIME_COLUMNS} for row in rows]

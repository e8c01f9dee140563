"""A report's videos: one per table row (and column group), its seeds' policies side by side.

`dcur report --video` calls `row_videos` after the tables are written. The teacher row shows the
teacher; a student row shows one tile per seed, all from the same start state. A run without a
policy.pt (not finished, or trained before policies were saved) is left out, and a row left
with none gets no video; each is said in the lines returned.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dcur_ros.deploy.metadata import POLICY_FILE
from dcur_ros.render.video import render_or_reason

VIDEO_DIR = "videos"


@dataclass(frozen=True)
class RowRuns:
    """The runs of one table row in one column group, and the video's name."""

    title: str
    runs: list[Any]
    """`RunData` of each seed (the teacher row: the teacher)."""


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.=]+", "_", text).strip("_") or "row"


def table_rows(report: Any) -> Iterator[RowRuns]:
    """Every row of every table of `report` (a `dcur_ros.results.report.Report`), per column group."""
    for table in report.tables:
        plan = table.plan
        for group in plan.columns:
            where = " - ".join(part for part in (table.title, group.name if len(plan.columns) > 1 else "")
                               if part)
            if group.teacher is not None:
                yield RowRuns(" - ".join(p for p in (where, "teacher") if p), [group.teacher])
            for block in plan.block_values:
                for curriculum, label, _ in plan.row_keys(block):
                    cells = [c for c in group.blocks.get(block, []) if c.curriculum == curriculum]
                    if not cells:
                        continue
                    name = label if block is None else f"{label}; {block}% online"
                    yield RowRuns(" - ".join(p for p in (where, name) if p), list(cells[0].runs))


def row_videos(report: Any, out: Path, fmt: str = "mp4", episodes: int = 1, seed: int = 0) -> list[str]:
    """Write one video per table row into `out`/videos; the lines that say what was written or skipped."""
    folder = Path(out) / VIDEO_DIR
    folder.mkdir(parents=True, exist_ok=True)
    lines = []
    for row in table_rows(report):
        with_policy = [run for run in row.runs if (Path(run.path) / POLICY_FILE).is_file()]
        missing = [Path(run.path).name for run in row.runs if run not in with_policy]
        if not with_policy:
            lines.append(f"no video for {row.title}: no {POLICY_FILE} in {', '.join(missing)}")
            continue
        if missing:
            lines.append(f"{row.title}: left out, no {POLICY_FILE}: {', '.join(missing)}")
        labels = [f"{row.title.rsplit(' - ', 1)[-1]}" + ("" if run.seed is None else f", seed {run.seed}")
                  for run in with_policy]
        lines.append(render_or_reason([run.path for run in with_policy], folder / f"{_slug(row.title)}.{fmt}",
                                      labels=labels, episodes=episodes, seed=seed))
    return lines

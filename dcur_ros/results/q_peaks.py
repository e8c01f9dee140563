"""Where the students' Q estimates peak, against where they end: the paper's Q "hump" in numbers.

The paper's "Investigation of Q-Values" finds that with all the teacher data available from
the start, the students' estimated Q-values first rise above their later level (a hump), while
a curriculum that restricts the data early gives Q-values that rise steadily. For each row of a
table this gives, per seed and for the mean over seeds (what the paper's figures plot), the
peak of the smoothed per-epoch batch-mean Q1, its epoch, the last epoch's value and their
ratio. The smoothing is the figures' (`figures.smooth`), so the numbers are those the curves
show. A peak well above the end, early in training, is a hump; a ratio near 1 at the last
epoch is a steady rise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dcur_ros.results.figures import labelled_cells, mean_and_se, seed_matrix, smooth
from dcur_ros.results.grouping import ColumnGroup, TablePlan

COLUMN = "q1_mean"


@dataclass(frozen=True)
class QPeak:
    row: str
    seed: int | None
    """None: the mean over the row's seeds."""
    peak: float
    peak_epoch: int
    last: float
    last_epoch: int

    @property
    def ratio(self) -> float:
        return self.peak / self.last if self.last > 0 else math.nan


def _peak(row: str, seed: int | None, epochs: np.ndarray, values: np.ndarray) -> QPeak | None:
    finite = np.isfinite(values)
    if not finite.any():
        return None
    peak_at = int(np.nanargmax(values))
    last_at = int(np.flatnonzero(finite)[-1])
    return QPeak(row, seed, float(values[peak_at]), int(epochs[peak_at]), float(values[last_at]),
                 int(epochs[last_at]))


def q_peaks(plan: TablePlan, group: ColumnGroup, smooth_window: int = 20) -> list[QPeak]:
    """Per row of `group`: each seed's peak and last Q1, then the mean curve's; rows without Q1 left out.

    The teacher's own estimates come last, for reference.
    """
    peaks = []
    for label, cell in labelled_cells(plan, group):
        curves = []
        for run in sorted(cell.runs, key=lambda r: r.seed or 0):
            epochs, values = run.column(COLUMN)
            values = smooth(values, smooth_window)
            found = _peak(label, run.seed, epochs, values)
            if found is not None:
                peaks.append(found)
                curves.append((epochs, values))
        if len(curves) > 1:
            epochs, matrix = seed_matrix(curves)
            mean = _peak(label, None, epochs, mean_and_se(matrix)[0])
            if mean is not None:
                peaks.append(mean)
    teacher = group.teacher
    if peaks and teacher is not None:
        epochs, values = teacher.column(COLUMN)
        found = _peak(f"{(teacher.algo or '').upper()} Teacher".strip(), teacher.seed, epochs,
                      smooth(values, smooth_window))
        if found is not None:
            peaks.append(found)
    return peaks


def to_markdown(peaks: Sequence[QPeak], smooth_window: int) -> str:
    lines = ["| row | seed | peak Q1 | at epoch | last Q1 | at epoch | peak / last |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for p in peaks:
        seed = "mean" if p.seed is None else str(p.seed)
        lines.append(f"| {p.row} | {seed} | {p.peak:.1f} | {p.peak_epoch} | {p.last:.1f} | {p.last_epoch} | "
                     f"{p.ratio:.2f} |")
    return "\n".join([
        *lines, "",
        f"Q1: the batch-mean estimate of the first critic in progress.csv, smoothed over {smooth_window} "
        "epochs as the figures are; \"mean\" is the mean over the row's seeds of the smoothed curves.", "",
    ])

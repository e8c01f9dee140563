"""The paper's outputs from run directories: the M1/M2 table and the learning-curve plots.

A run directory is what `RunLog` writes (config.json, progress.csv, test_returns.csv).
Runs are grouped by label (an explicit label, config["label"], or the label of
config["curriculum"]), one group per curriculum with one run per seed; M1 and M2 are
computed per run and then averaged over seeds with standard errors, and bolded as in
the paper's appendix.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import CurriculumError, DcurError
from dcur_ros.results import metrics
from dcur_ros.results.runlog import (
    PROGRESS_FILE,
    TEST_RETURNS_FILE,
    read_config,
    read_progress,
    read_test_returns,
)

TEACHER_LABEL = "Teacher (reference)"


@dataclass
class RunData:
    """One run: its config, per-epoch rows and every test episode return in order."""

    path: Path
    label: str
    seed: int | None
    kind: str | None  # curriculum kind ('add', 'scale', 'all') when known
    config: dict[str, Any]
    progress: list[dict[str, Any]]
    test_epochs: np.ndarray
    test_returns: np.ndarray

    @property
    def m1(self) -> float:
        return metrics.m1(self.test_returns)

    @property
    def m2(self) -> float:
        return metrics.m2(self.test_returns)

    def epoch_curve(self) -> tuple[np.ndarray, np.ndarray]:
        """(epochs, mean test return per epoch)."""
        epochs = np.unique(self.test_epochs)
        means = np.array([self.test_returns[self.test_epochs == e].mean() for e in epochs])
        return epochs, means

    def column(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(epochs, values) of a progress.csv column, skipping empty cells."""
        rows = [row for row in self.progress if row.get(name) is not None]
        return (
            np.array([row["epoch"] for row in rows], dtype=np.int64),
            np.array([row[name] for row in rows], dtype=np.float64),
        )


@dataclass
class Group:
    """The runs (seeds) of one curriculum or setting."""

    label: str
    kind: str | None
    runs: list[RunData] = field(default_factory=list)

    @property
    def m1(self) -> tuple[float, float]:
        """(mean, SE) of per-seed M1."""
        return metrics.summarize([run.m1 for run in self.runs])

    @property
    def m2(self) -> tuple[float, float]:
        """(mean, SE) of per-seed M2."""
        return metrics.summarize([run.m2 for run in self.runs])


@dataclass
class Results:
    """Groups in the order their first run was given, plus an optional teacher run."""

    groups: dict[str, Group]
    teacher: RunData | None = None


def _find_curriculum(config: Mapping[str, Any]) -> str | None:
    value = config.get("curriculum")
    if isinstance(value, str):
        return value
    for nested in config.values():
        if isinstance(nested, Mapping) and isinstance(nested.get("curriculum"), str):
            return nested["curriculum"]
    return None


def load_run(run_dir: Path, label: str | None = None) -> RunData:
    """Read one run directory; the label falls back to config label, curriculum, dir name."""
    run_dir = Path(run_dir)
    config = read_config(run_dir)
    progress = read_progress(run_dir / PROGRESS_FILE) if (run_dir / PROGRESS_FILE).is_file() else []
    if (run_dir / TEST_RETURNS_FILE).is_file():
        epochs, returns, _ = read_test_returns(run_dir)
    else:
        # Older or foreign logs: one mean per epoch stands in for its test episodes.
        rows = [row for row in progress if row.get("test_return_mean") is not None]
        epochs = np.array([row["epoch"] for row in rows], dtype=np.int64)
        returns = np.array([row["test_return_mean"] for row in rows], dtype=np.float64)
    if returns.size == 0:
        raise DcurError(f"{run_dir}: no test episodes recorded")
    kind = None
    spec = _find_curriculum(config)
    curriculum = None
    if spec is not None:
        try:
            curriculum = Curriculum.parse(spec)
            kind = curriculum.kind
        except CurriculumError:
            curriculum = None
    if label is None:
        if isinstance(config.get("label"), str):
            label = config["label"]
        elif curriculum is not None:
            label = curriculum.label
        else:
            label = run_dir.name
    seed = config.get("seed")
    return RunData(
        path=run_dir,
        label=label,
        seed=int(seed) if isinstance(seed, int) else None,
        kind=kind,
        config=config,
        progress=progress,
        test_epochs=epochs,
        test_returns=returns,
    )


def collect(
    run_dirs: Sequence[Path],
    labels: Sequence[str] | Mapping[Path, str] | None = None,
    teacher_dir: Path | None = None,
) -> Results:
    """Load runs and group them by label across seeds.

    `labels` overrides the label per run, as a list parallel to `run_dirs` or a
    mapping from run directory to label. `teacher_dir` is the teacher's run, shown as
    a reference row and curve.
    """
    if isinstance(labels, Mapping):
        given = [labels.get(Path(d), labels.get(str(d))) for d in run_dirs]
    elif labels is not None:
        if len(labels) != len(run_dirs):
            raise ValueError(f"{len(labels)} labels for {len(run_dirs)} run directories")
        given = list(labels)
    else:
        given = [None] * len(run_dirs)
    groups: dict[str, Group] = {}
    for run_dir, label in zip(run_dirs, given, strict=True):
        run = load_run(Path(run_dir), label)
        group = groups.setdefault(run.label, Group(run.label, run.kind))
        group.runs.append(run)
    teacher = None if teacher_dir is None else load_run(Path(teacher_dir), TEACHER_LABEL)
    return Results(groups=groups, teacher=teacher)


@dataclass(frozen=True)
class TableRow:
    label: str
    seeds: int
    m1_mean: float
    m1_se: float
    m1_bold: bool
    m2_mean: float
    m2_se: float
    m2_bold: bool
    is_teacher: bool


def table_rows(results: Results) -> list[TableRow]:
    """The teacher row (never bold) then one row per group, bolded as in the paper."""
    groups = list(results.groups.values())
    m1s = [g.m1 for g in groups]
    m2s = [g.m2 for g in groups]
    bold1 = metrics.bold_mask([m for m, _ in m1s], [s for _, s in m1s])
    bold2 = metrics.bold_mask([m for m, _ in m2s], [s for _, s in m2s])
    rows = []
    if results.teacher is not None:
        t = results.teacher
        rows.append(TableRow(TEACHER_LABEL, 1, t.m1, math.nan, False, t.m2, math.nan, False, True))
    for g, (a, sa), (b, sb), ba, bb in zip(groups, m1s, m2s, bold1, bold2, strict=True):
        rows.append(TableRow(g.label, len(g.runs), a, sa, ba, b, sb, bb, False))
    return rows


def _cell(mean: float, se: float, bold: bool, decimals: int) -> str:
    text = f"{mean:.{decimals}f}" if math.isnan(se) else f"{mean:.{decimals}f} ± {se:.{decimals}f}"
    return f"**{text}**" if bold else text


def metrics_table(results: Results, decimals: int = 1) -> str:
    """An aligned markdown table of M1 and M2 (mean ± SE over seeds) per curriculum.

    Bold (``**...**``) marks the best M1 / M2 and every entry whose standard error
    overlaps it (paper appendix). The teacher row is a reference and never bold.
    A single-seed entry has no standard error and shows no "±".
    """
    header = ["Curriculum", "Seeds", "M1 (Final)", "M2 (Average)"]
    body = [
        [
            row.label,
            str(row.seeds),
            _cell(row.m1_mean, row.m1_se, row.m1_bold, decimals),
            _cell(row.m2_mean, row.m2_se, row.m2_bold, decimals),
        ]
        for row in table_rows(results)
    ]
    widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        padded = [
            c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ]
        return "| " + " | ".join(padded) + " |"

    rule = "|" + "|".join(("-" * (w + 1)) + (":" if i else "-") for i, w in enumerate(widths)) + "|"
    return "\n".join([line(header), rule, *(line(r) for r in body)]) + "\n"


def write_table(results: Results, out_md: Path, out_csv: Path | None = None, decimals: int = 1) -> None:
    """Write the table as markdown (`out_md`) and as CSV (`out_csv`, default: same stem)."""
    out_md = Path(out_md)
    out_csv = out_md.with_suffix(".csv") if out_csv is None else Path(out_csv)
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text(metrics_table(results, decimals))
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    with open(out_csv, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            ["label", "seeds", "m1_mean", "m1_se", "m1_bold", "m2_mean", "m2_se", "m2_bold", "is_teacher"]
        )
        for row in table_rows(results):
            writer.writerow(
                [
                    row.label,
                    row.seeds,
                    row.m1_mean,
                    row.m1_se,
                    row.m1_bold,
                    row.m2_mean,
                    row.m2_se,
                    row.m2_bold,
                    row.is_teacher,
                ]
            )


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over `window` points; the window shrinks at the start (no padding)."""
    values = np.asarray(values, dtype=np.float64)
    if window <= 1 or values.size == 0:
        return values.copy()
    cumsum = np.concatenate([[0.0], np.cumsum(values)])
    ends = np.arange(1, values.size + 1)
    starts = np.maximum(0, ends - window)
    return (cumsum[ends] - cumsum[starts]) / (ends - starts)


def _seed_matrix(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Align per-seed (epochs, values) on the union of epochs, nan where a seed lacks one."""
    epochs = np.unique(np.concatenate([e for e, _ in curves]))
    matrix = np.full((len(curves), epochs.size), np.nan)
    for i, (e, v) in enumerate(curves):
        matrix[i, np.searchsorted(epochs, e)] = v
    return epochs, matrix


def _mean_and_se(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    count = np.sum(~np.isnan(matrix), axis=0)
    # Epochs without updates have NaN Q estimates in every run: their mean is NaN.
    mean = np.full(matrix.shape[1], np.nan)
    some = count >= 1
    mean[some] = np.nanmean(matrix[:, some], axis=0)
    se = np.zeros_like(mean)
    several = count >= 2
    if np.any(several):
        se[several] = np.nanstd(matrix[:, several], axis=0, ddof=1) / np.sqrt(count[several])
    return mean, se


def _panels(results: Results) -> list[tuple[str, list[Group]]]:
    """Additive and scale curricula in separate panels (as in the paper) when both occur
    with several curricula each; a few curricula read best side by side in one panel."""
    additive = [g for g in results.groups.values() if g.kind in ("add", "all")]
    scale = [g for g in results.groups.values() if g.kind == "scale"]
    other = [g for g in results.groups.values() if g.kind not in ("add", "all", "scale")]
    if len(additive) >= 2 and len(scale) >= 2 and not other:
        return [("Additive curricula", additive), ("Scale curricula", scale)]
    return [("", list(results.groups.values()))]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_learning_curves(
    results: Results,
    teacher_progress_csv: Path | None,
    out_png: Path,
    smooth: int = 20,
    title: str | None = None,
) -> None:
    """Test return vs epoch: mean over seeds with SE shading, teacher dashed black.

    Each seed's per-epoch mean test return is smoothed with a `smooth`-epoch trailing
    moving average before averaging over seeds. The teacher curve comes from
    `teacher_progress_csv` (column test_return_mean) or, if None, from the teacher
    run given to `collect`.
    """
    plt = _pyplot()
    panels = _panels(results)
    fig, axes = plt.subplots(1, len(panels), figsize=(6.4 * len(panels), 4.4), squeeze=False, sharey=True)
    teacher_curve = None
    if teacher_progress_csv is not None:
        rows = [r for r in read_progress(Path(teacher_progress_csv)) if r.get("test_return_mean") is not None]
        teacher_curve = (
            np.array([r["epoch"] for r in rows], dtype=np.float64),
            np.array([r["test_return_mean"] for r in rows], dtype=np.float64),
        )
    elif results.teacher is not None:
        teacher_curve = results.teacher.epoch_curve()
    for ax, (panel_title, groups) in zip(axes[0], panels, strict=True):
        for index, group in enumerate(groups):
            curves = [run.epoch_curve() for run in group.runs]
            epochs, matrix = _seed_matrix([(e, moving_average(v, smooth)) for e, v in curves])
            mean, se = _mean_and_se(matrix)
            color = plt.cm.tab10(index % 10)
            ax.plot(epochs, mean, color=color, lw=1.6, label=f"{group.label} (n={len(group.runs)})")
            ax.fill_between(epochs, mean - se, mean + se, color=color, alpha=0.2, lw=0)
        if teacher_curve is not None and teacher_curve[0].size:
            ax.plot(
                teacher_curve[0], moving_average(teacher_curve[1], smooth), "k--", lw=1.6, label="Teacher"
            )
        ax.set_xlabel("Epoch")
        ax.set_title(panel_title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[0][0].set_ylabel(f"Test return ({smooth}-epoch moving avg.)" if smooth > 1 else "Test return")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


COLUMN_LABELS = {
    "q1_mean": "Q1 estimate (batch mean)",
    "q2_mean": "Q2 estimate (batch mean)",
    "overlap": "overlap f_olap = 2 (1 - val. accuracy)",
}


def plot_q_values(results: Results, out_png: Path, column: str = "q1_mean", title: str | None = None) -> None:
    """Per-epoch Q estimates (mean over seeds, SE shading); symlog scale if they blow up.

    Offline students can overestimate Q by orders of magnitude (paper, "Investigation
    of Q-Values"), which a linear axis would flatten into one line.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    largest = 0.0
    groups = list(results.groups.values())
    for index, group in enumerate(groups):
        curves = [run.column(column) for run in group.runs]
        curves = [c for c in curves if c[0].size]
        if not curves:
            continue
        epochs, matrix = _seed_matrix(curves)
        mean, se = _mean_and_se(matrix)
        largest = max(largest, float(np.nanmax(np.abs(mean))))
        color = plt.cm.tab10(index % 10)
        ax.plot(epochs, mean, color=color, lw=1.6, marker="o" if len(epochs) < 8 else None,
                label=f"{group.label} (n={len(group.runs)})")
        ax.fill_between(epochs, mean - se, mean + se, color=color, alpha=0.2, lw=0)
    if results.teacher is not None:
        epochs, values = results.teacher.column(column)
        if epochs.size:
            largest = max(largest, float(np.nanmax(np.abs(values))))
            ax.plot(epochs, values, "k--", lw=1.6, label="Teacher")
    if largest > 1e4:
        ax.set_yscale("symlog", linthresh=100.0)
    ax.set_xlabel("Epoch")
    if not ax.lines:
        plt.close(fig)
        raise DcurError(f"no run has values in column {column!r}: nothing to plot")
    ax.set_ylabel(COLUMN_LABELS.get(column, column))
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=120)
    plt.close(fig)

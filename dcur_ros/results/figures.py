"""The paper's figures: learning curves, the teachers' curves, Q-values and overlap.

Curves are smoothed per seed before averaging, over a centred window as DCUR's plot
scripts did (`np.convolve(x, ones(w), 'same') / np.convolve(ones, ones(w), 'same')`,
the paper used w = 20); missing (NaN) epochs are left out of each window rather than
spreading NaN. The shading is the standard error over seeds (ddof of the conventions).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dcur_ros.results import metrics
from dcur_ros.results.grouping import Cell, ColumnGroup, TablePlan, format_percent
from dcur_ros.results.run_dirs import RunData

COLUMN_LABELS = {
    "test_return": "Test return",
    "q1_mean": "Q1 estimate (batch mean)",
    "q2_mean": "Q2 estimate (batch mean)",
    "overlap": "overlap f_olap = 2 (1 - val. accuracy)",
}


def smooth(values: np.ndarray | Sequence[float], window: int) -> np.ndarray:
    """Centred moving average over `window` points, shrinking at the ends; NaNs are skipped.

    Without NaNs this is DCUR's `smooth`: point i averages x[i - w//2 .. i + (w-1)//2]
    (for w = 20: 10 points before, itself, 9 after), fewer at the ends.
    """
    x = np.asarray(values, dtype=np.float64)
    if window <= 1 or x.size == 0:
        return x.copy()
    finite = np.isfinite(x)
    sums = np.concatenate([[0.0], np.cumsum(np.where(finite, x, 0.0))])
    counts = np.concatenate([[0], np.cumsum(finite)])
    index = np.arange(x.size)
    low = np.maximum(0, index - window // 2)
    high = np.minimum(x.size, index + (window - 1) // 2 + 1)
    total, count = sums[high] - sums[low], counts[high] - counts[low]
    out = np.full(x.shape, np.nan)
    np.divide(total, count, out=out, where=count > 0)
    return out


def seed_matrix(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Align per-seed (epochs, values) on the union of epochs, NaN where a seed lacks one."""
    epochs = np.unique(np.concatenate([e for e, _ in curves]))
    matrix = np.full((len(curves), epochs.size), np.nan)
    for i, (e, v) in enumerate(curves):
        matrix[i, np.searchsorted(epochs, e)] = v
    return epochs, matrix


def mean_and_se(matrix: np.ndarray, ddof: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Per column: mean over the finite values and SE = std(ddof) / sqrt(n) (0 where n < 2)."""
    finite = np.isfinite(matrix)
    count = finite.sum(axis=0)
    total = np.where(finite, matrix, 0.0).sum(axis=0)
    mean = np.full(matrix.shape[1], np.nan)
    np.divide(total, count, out=mean, where=count > 0)
    se = np.zeros_like(mean)
    several = count >= 2
    if np.any(several):
        deviations = np.where(finite[:, several], matrix[:, several] - mean[several], 0.0)
        variance = (deviations**2).sum(axis=0) / (count[several] - ddof)
        se[several] = np.sqrt(variance) / np.sqrt(count[several])
    return mean, se


def _curve(run: RunData, column: str, window: int) -> tuple[np.ndarray, np.ndarray]:
    epochs, values = run.epoch_curve() if column == "test_return" else run.column(column)
    return epochs, smooth(values, window)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_cells(ax, cells: list[tuple[str, Cell]], column: str, window: int, ddof: int) -> bool:
    plt = _pyplot()
    drew = False
    for index, (label, cell) in enumerate(cells):
        curves = [c for c in (_curve(run, column, window) for run in cell.runs) if c[0].size]
        if not curves or not any(np.isfinite(v).any() for _, v in curves):
            continue
        epochs, matrix = seed_matrix(curves)
        mean, se = mean_and_se(matrix, ddof)
        color = plt.cm.tab10(index % 10)
        ax.plot(epochs, mean, color=color, lw=1.6, marker="o" if epochs.size < 8 else None,
                label=f"{label} (n={len(cell.runs)})")
        ax.fill_between(epochs, mean - se, mean + se, color=color, alpha=0.2, lw=0)
        drew = True
    return drew


def _plot_teacher(ax, teacher: RunData | None, column: str, window: int) -> bool:
    if teacher is None:
        return False
    epochs, values = _curve(teacher, column, window)
    if not np.isfinite(values).any():
        return False
    ax.plot(epochs, values, "k--", lw=1.6, label=f"{(teacher.algo or '').upper()} Teacher".strip())
    return True


def _panels(plan: TablePlan, group: ColumnGroup) -> list[tuple[str, list[tuple[str, Cell]]]]:
    """One panel per curriculum section side by side (additive and scale, as in the paper) when
    more than one occurs; in the
    online layout, one panel per curriculum with a curve per online %."""
    if plan.block_field is not None:
        by_curriculum: dict[str | None, list[tuple[str, Cell]]] = {}
        titles: dict[str | None, str] = {}
        for block in plan.block_values:
            for cell in group.blocks.get(block, []):
                entry = (f"{format_percent(block)} online", cell)
                by_curriculum.setdefault(cell.curriculum, []).append(entry)
                titles[cell.curriculum] = cell.label
        return [(titles[key], cells) for key, cells in by_curriculum.items()]
    cells = [(cell.label, cell) for block in plan.block_values for cell in group.blocks.get(block, [])]
    by_section: dict[str | None, list[tuple[str, Cell]]] = {}
    for entry in cells:
        by_section.setdefault(entry[1].section, []).append(entry)
    if len(by_section) > 1 and None not in by_section:
        return [(str(section), entries) for section, entries in by_section.items()]
    return [("", cells)]


def _save(fig, out_png: Path) -> None:
    plt = _pyplot()
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


def plot_learning_curves(plan: TablePlan, group: ColumnGroup, out_png: Path, smooth_window: int = 20,
                         conventions: metrics.Conventions = metrics.PAPER, title: str | None = None) -> None:
    """Test return vs epoch for one column group (environment): mean over seeds, SE shading,
    the teacher dashed black."""
    plt = _pyplot()
    panels = _panels(plan, group)
    fig, axes = plt.subplots(1, len(panels), figsize=(6.4 * len(panels), 4.4), squeeze=False, sharey=True)
    for ax, (panel_title, cells) in zip(axes[0], panels, strict=True):
        _plot_cells(ax, cells, "test_return", smooth_window, conventions.ddof)
        _plot_teacher(ax, group.teacher, "test_return", smooth_window)
        ax.set_xlabel("Epoch")
        ax.set_title(panel_title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[0][0].set_ylabel(f"Test return ({smooth_window}-epoch centred avg.)" if smooth_window > 1
                          else "Test return")
    fig.suptitle(title or group.name)
    _save(fig, out_png)


def labelled_cells(plan: TablePlan, group: ColumnGroup) -> list[tuple[str, Cell]]:
    """Every row of `group` with its label (and its online percentage in the online layout)."""
    online = plan.block_field is not None
    return [((f"{cell.label}; {format_percent(block)}" if online else cell.label), cell)
            for block in plan.block_values for cell in group.blocks.get(block, [])]


def _symlog_if_large(ax) -> None:
    """Q estimates can grow by orders of magnitude offline: past 1e4, a symlog axis."""
    finite = [np.nanmax(np.abs(line.get_ydata())) for line in ax.lines
              if np.isfinite(np.asarray(line.get_ydata(), dtype=float)).any()]
    if finite and max(finite) > 1e4:
        ax.set_yscale("symlog", linthresh=100.0)


def plot_progress_column(plan: TablePlan, group: ColumnGroup, columns: Sequence[str], out_png: Path,
                         smooth_window: int = 20, conventions: metrics.Conventions = metrics.PAPER,
                         title: str | None = None) -> bool:
    """One panel per progress.csv column (q1_mean, q2_mean; overlap), a curve per table row.

    Q estimates can grow by orders of magnitude offline (the paper's "Investigation of
    Q-Values"), so a panel whose values pass 1e4 uses a symlog axis. Returns False (and
    writes nothing) when no run has a finite value in any of `columns`.
    """
    runs = [run for blocks in group.blocks.values() for cell in blocks for run in cell.runs]
    present = [c for c in columns if any(run.has_values(c) for run in runs)]
    if not present:
        return False
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(present), figsize=(6.4 * len(present), 4.4), squeeze=False)
    cells = labelled_cells(plan, group)
    for ax, column in zip(axes[0], present, strict=True):
        _plot_cells(ax, cells, column, smooth_window, conventions.ddof)
        _plot_teacher(ax, group.teacher, column, smooth_window)
        _symlog_if_large(ax)
        ax.set_xlabel("Epoch")
        ax.set_ylabel(COLUMN_LABELS.get(column, column))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(title or group.name)
    _save(fig, out_png)
    return True


def plot_by_seed(plan: TablePlan, group: ColumnGroup, column: str, out_png: Path, smooth_window: int = 20,
                 title: str | None = None) -> bool:
    """One panel per table row and a line per seed of `column` (q1_mean: where one seed's Q
    estimates run away, the mean over seeds shows a hump that the others lack), the teacher's
    beside them. Returns False (and writes nothing) when no run has a finite value there.
    """
    cells = [(label, cell) for label, cell in labelled_cells(plan, group)
             if any(run.has_values(column) for run in cell.runs)]
    if not cells:
        return False
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(cells), figsize=(4.8 * len(cells), 4.2), squeeze=False, sharey=True)
    for ax, (label, cell) in zip(axes[0], cells, strict=True):
        for index, run in enumerate(sorted(cell.runs, key=lambda r: r.seed or 0)):
            epochs, values = _curve(run, column, smooth_window)
            ax.plot(epochs, values, lw=1.2, color=plt.cm.tab10(index % 10), label=f"seed {run.seed}")
        _plot_teacher(ax, group.teacher, column, smooth_window)
        _symlog_if_large(ax)
        ax.set_title(label)
        ax.set_xlabel("Epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[0][0].set_ylabel(COLUMN_LABELS.get(column, column))
    fig.suptitle(title or group.name)
    _save(fig, out_png)
    return True


def plot_teachers(teachers: Sequence[RunData], out_png: Path, smooth_window: int = 20) -> bool:
    """The teachers' test returns: one panel per environment, one line per teacher run."""
    if not teachers:
        return False
    plt = _pyplot()
    envs = sorted({t.env_id or "?" for t in teachers})
    fig, axes = plt.subplots(1, len(envs), figsize=(5.6 * len(envs), 4.4), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for index, teacher in enumerate(t for t in teachers if (t.env_id or "?") == env):
            epochs, values = _curve(teacher, "test_return", smooth_window)
            seed = f", seed {teacher.seed}" if teacher.seed is not None else ""
            ax.plot(epochs, values, lw=1.8, color=plt.cm.tab10(index % 10),
                    label=f"{(teacher.algo or '?').upper()} teacher{seed} ({teacher.path.name})")
        ax.set_title(env)
        ax.set_xlabel("Train epochs")
        ax.set_ylabel("Test return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    _save(fig, out_png)
    return True

"""The paper's outputs from run directories or a sweep directory: tables and figures.

`build_report(sources, out)` finds the runs (`run_dirs.collect_runs`: teach runs are
teachers, learn runs students, each student's teacher found by its bag), arranges
them into tables (`grouping.plan`: runs are pooled over seeds only when everything
else that defines the experiment agrees, else a DcurError names the field), computes
M1/M2 with standard errors and the paper's bolding (`tables`), and writes:

- table.md, table.csv, table.tex (booktabs; every table), tables_document.tex (a
  minimal LaTeX document that holds them);
- learning_curves[_NAME].png per table and environment, teachers.png,
  q_values[_NAME].png, q_values_by_seed[_NAME].png (Q1, a line per seed) and
  overlap[_NAME].png where progress.csv has those values;
- paper_comparison.md where a table has rows of the paper's Table I (`paper_table`): our
  values beside the paper's, and whether each pair of curricula orders as in the paper;
- cost.md: each training process's wall time and gradient steps per second (`cost`);
- q_peaks.md where runs recorded Q estimates: per row and seed, where Q1 peaks and where it
  ends (`q_peaks`: the paper's Q "hump" in numbers).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dcur_ros.results import cost, figures, metrics, paper_table, q_peaks
from dcur_ros.results.grouping import TablePlan, plan
from dcur_ros.results.identity import select
from dcur_ros.results.run_dirs import RunData, Runs, collect_runs, load_run
from dcur_ros.results.tables import Table, build_table, latex_document, to_csv, to_latex, to_markdown

__all__ = ["Report", "RunData", "build_report", "load_report", "load_run", "write_report_files"]


@dataclass
class Report:
    """The tables of a set of runs, and (after `write_report_files`) the files written."""

    tables: list[Table]
    runs: Runs
    conventions: metrics.Conventions
    files: list[Path] = field(default_factory=list)

    @property
    def plans(self) -> list[TablePlan]:
        return [t.plan for t in self.tables if t.plan is not None]

    def markdown(self, decimals: int = 1, title: str | None = None) -> str:
        """Every table as markdown, each under a heading when there are several."""
        parts = [f"# {title}\n"] if title else []
        for table in self.tables:
            if len(self.tables) > 1 or table.title:
                parts.append(f"## {table.title or 'Results'}\n")
            parts.append(to_markdown(table, decimals))
        if self.runs.incomplete:
            names = ", ".join(self.runs.name(r) for r in self.runs.incomplete)
            parts.append(f"Left out, not finished: {names}\n")
        return "\n".join(parts)

    def q_peaks(self, smooth: int = 20, title: str | None = None) -> str | None:
        """Where each row's Q1 estimate peaks and where it ends (`q_peaks`); None if no run has Q1."""
        parts = []
        for table in self.tables:
            for group in table.plan.columns:
                peaks = q_peaks.q_peaks(table.plan, group, smooth)
                if peaks:
                    parts += [f"## {figure_heading(table.title, group.name)}\n",
                              q_peaks.to_markdown(peaks, smooth)]
        if not parts:
            return None
        return "\n".join([f"# {title}: Q1 peaks\n" if title else "# Q1 peaks\n", *parts])

    def against_paper(self, decimals: int = 1, title: str | None = None) -> str | None:
        """Each table's rows that the paper's Table I has, beside it (`paper_table`); None if none has any."""
        parts = []
        for table in self.tables:
            comparison = paper_table.compare(table)
            if comparison is not None:
                name = f" ({table.title})" if table.title else ""
                parts += [f"## Against the paper's Table I{name}, conventions {self.conventions.name}\n",
                          *([f"{note}\n"] if (note := self.runs.in_progress_note()) else []),
                          paper_table.to_markdown(comparison, decimals)]
        if not parts:
            return None
        heading = [f"# {title}\n"] if title else []
        return "\n".join([*heading, *parts])


def load_report(sources: Path | Sequence[Path], teachers: Sequence[Path] = (), group_by: Sequence[str] = (),
                ignore: Sequence[str] = (), conventions: str | metrics.Conventions = "paper",
                unfinished: str = "stop", where: Sequence[str] = ()) -> Report:
    """The tables of the runs in `sources` (run directories or directories of runs), nothing written.

    `where` keeps the students matching every "FIELD=VALUE[|VALUE]" (say
    "online_percent=0" for Table I of a sweep that also has online runs). DcurError if
    runs that would share a table differ in a field other than curriculum and seed (it
    names the field and suggests a `group_by`).
    """
    chosen = metrics.conventions(conventions)
    runs = select(collect_runs(sources, teachers, unfinished), where)
    tables = [build_table(p, chosen) for p in plan(runs, group_by, ignore)]
    return Report(tables, runs, chosen)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "_", text).strip("_") or "table"


def figure_heading(*parts: str | None) -> str:
    """The parts joined by " - ", leaving out any already said by an earlier one (the env in a title)."""
    said: list[str] = []
    for part in parts:
        if part and not any(part in earlier for earlier in said):
            said.append(part)
    return " - ".join(said)


def write_report_files(report: Report, out: Path, smooth: int = 20, title: str | None = None,
                       decimals: int = 1, figures_too: bool = True) -> list[Path]:
    """Write the tables (md, csv, tex) and the figures to `out`; return the paths written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in [
        ("table.md", report.markdown(decimals, title)),
        ("table.csv", to_csv(report.tables)),
        ("table.tex", "\n".join(to_latex(t, decimals, f"tab:dcur-{i + 1}")
                                 for i, t in enumerate(report.tables))),
        ("tables_document.tex", latex_document(report.tables, decimals)),
    ]:
        (out / name).write_text(text)
        written.append(out / name)
    against_paper = report.against_paper(decimals, title)
    if against_paper is not None:
        (out / "paper_comparison.md").write_text(against_paper)
        written.append(out / "paper_comparison.md")
    costs = cost.process_costs(report.runs)
    if costs:
        heading = f"# {title}: what the runs took\n\n" if title else "# What the runs took\n\n"
        (out / "cost.md").write_text(heading + cost.to_markdown(costs))
        written.append(out / "cost.md")
    peaks = report.q_peaks(smooth, title)
    if peaks is not None:
        (out / "q_peaks.md").write_text(peaks)
        written.append(out / "q_peaks.md")
    if figures_too:
        groups = [(table, group) for table in report.tables for group in table.plan.columns]
        for table, group in groups:
            suffix = "" if len(groups) == 1 else "_" + _slug(f"{table.title} {group.name}")
            heading = figure_heading(title, table.title, group.name)
            path = out / f"learning_curves{suffix}.png"
            figures.plot_learning_curves(table.plan, group, path, smooth, report.conventions, heading)
            written.append(path)
            for base, columns in (("q_values", ("q1_mean", "q2_mean")), ("overlap", ("overlap",))):
                path = out / f"{base}{suffix}.png"
                if figures.plot_progress_column(table.plan, group, columns, path, smooth, report.conventions,
                                                heading):
                    written.append(path)
            path = out / f"q_values_by_seed{suffix}.png"
            if figures.plot_by_seed(table.plan, group, "q1_mean", path, smooth, heading):
                written.append(path)
        if figures.plot_teachers(report.runs.teachers, out / "teachers.png", smooth):
            written.append(out / "teachers.png")
    report.files = written
    return written


def build_report(sources: Path | Sequence[Path], out: Path, *, teachers: Sequence[Path] = (),
                 group_by: Sequence[str] = (), ignore: Sequence[str] = (),
                 conventions: str | metrics.Conventions = "paper", smooth: int = 20, title: str | None = None,
                 decimals: int = 1, figures_too: bool = True, unfinished: str = "stop",
                 where: Sequence[str] = ()) -> Report:
    """`load_report` then `write_report_files`: the whole report of `sources` in `out`."""
    report = load_report(sources, teachers, group_by, ignore, conventions, unfinished, where)
    write_report_files(report, out, smooth, title, decimals, figures_too)
    return report

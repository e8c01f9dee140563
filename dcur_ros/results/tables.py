"""The paper's tables from planned groups of runs: M1/M2 per cell, bolding, markdown, CSV, LaTeX.

Layouts, as the paper prints them:

- Table I: curricula as rows (additive, then scale, a rule between), one column
  group per environment with M1 and M2, the teacher as a reference row at the bottom.
  Bolding is per column among all student rows.
- The online table: the same columns, one block of rows per online % ("C_add(t; f=1M);
  2.5%"); bolding is per column within each block (the paper compares "only the two
  curricula with the same X% online").
- The cross-algorithm tables: Table I's layout, one table per teacher algorithm ->
  student algorithm pair.

In LaTeX the standard error is printed beneath each value in a smaller font, as in
the paper's appendix tables, and bold follows the value.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import CurriculumError, DcurError
from dcur_ros.results import metrics
from dcur_ros.results.grouping import Cell, TablePlan, format_percent
from dcur_ros.results.identity import ENV, ONLINE, STUDENT_ALGO, TEACHER_ALGO
from dcur_ros.results.run_dirs import RunData


@dataclass(frozen=True)
class Stat:
    """A table entry: mean over seeds, its standard error (nan for one seed), seeds, bold."""

    mean: float
    se: float
    n: int
    bold: bool = False


@dataclass
class Row:
    label: str
    latex_label: str
    cells: list[tuple[Stat, Stat] | None]
    """(M1, M2) per column group; None where the column group has no such runs."""
    curriculum: str | None = None
    block: Any = None
    is_teacher: bool = False


@dataclass
class Table:
    title: str
    columns: list[str]
    sections: list[list[Row]]
    """Student rows; a rule between sections. Bolding is per section when `bold_per_section`."""
    teacher_row: Row | None
    bold_per_section: bool
    conventions: metrics.Conventions
    notes: list[str] = field(default_factory=list)
    plan: TablePlan | None = field(default=None, repr=False)

    @property
    def rows(self) -> list[Row]:
        return [row for section in self.sections for row in section]


def run_metrics(run: RunData, conventions: metrics.Conventions) -> tuple[float, float]:
    """(M1, M2) of one run under `conventions`."""
    try:
        return metrics.m1(run.test_returns), conventions.m2(run.test_returns, run.test_epochs)
    except DcurError as exc:
        raise DcurError(f"{run.path}: {exc} (conventions {conventions.name})") from None


def cell_stats(runs: Sequence[RunData], conventions: metrics.Conventions) -> tuple[Stat, Stat]:
    """(M1, M2) over seeds: the mean of the per-run values and its standard error."""
    values = [run_metrics(run, conventions) for run in runs]
    m1 = conventions.summarize([v[0] for v in values])
    m2 = conventions.summarize([v[1] for v in values])
    return Stat(*m1, len(runs)), Stat(*m2, len(runs))


def apply_bolding(rows: Sequence[Row], columns: int) -> None:
    """Bold, per column (and metric), the best entry and every entry whose SE overlaps it."""
    for column in range(columns):
        for metric in (0, 1):
            stats = [None if row.cells[column] is None else row.cells[column][metric] for row in rows]
            mask = metrics.bold_mask([math.nan if s is None else s.mean for s in stats],
                                     [math.nan if s is None else s.se for s in stats])
            for row, stat, bold in zip(rows, stats, mask, strict=True):
                if stat is None:
                    continue
                pair = list(row.cells[column])
                pair[metric] = Stat(stat.mean, stat.se, stat.n, bold)
                row.cells[column] = (pair[0], pair[1])


def latex_escape(text: str) -> str:
    out = []
    for char in str(text):
        if char in "&%$#_{}":
            out.append("\\" + char)
        elif char == "~":
            out.append(r"\textasciitilde{}")
        elif char == "^":
            out.append(r"\textasciicircum{}")
        elif char == "\\":
            out.append(r"\textbackslash{}")
        else:
            out.append(char)
    return "".join(out)


def latex_curriculum(spec: str | None, fallback: str) -> str:
    """The paper's notation: $C_{\\mathrm{add}}(t; f=50K)$, $C_{\\mathrm{scale}}(t; c=1.10)$."""
    try:
        curriculum = Curriculum.parse(spec) if spec else None
    except CurriculumError:
        curriculum = None
    if curriculum is None:
        return latex_escape(fallback)
    label = curriculum.label  # C_add(t; f=50K), C_scale(t; c=1.10), C_add(t; f=N)
    name, _, rest = label.partition("(")
    kind = name.split("_", 1)[1]
    return f"$C_{{\\mathrm{{{kind}}}}}({rest}$"


def _teacher_label(teachers: Sequence[RunData]) -> str:
    algos = {t.algo for t in teachers}
    if len(algos) == 1 and None not in algos:
        return f"{next(iter(algos)).upper()} Teacher"
    return "Teacher"


def _student_row(cells_by_column: list[Cell | None], block: Any, online_label: bool,
                 conventions: metrics.Conventions) -> Row:
    first = next(c for c in cells_by_column if c is not None)
    label, latex_label = first.label, latex_curriculum(first.curriculum, first.label)
    if online_label:
        label += f"; {format_percent(block)}"
        latex_label += f"; {latex_escape(format_percent(block))}"
    cells = [None if c is None else cell_stats(c.runs, conventions) for c in cells_by_column]
    return Row(label, latex_label, cells, first.curriculum, block)


def build_table(plan: TablePlan, conventions: metrics.Conventions | str = metrics.PAPER) -> Table:
    """The table of one plan: rows, (M1, M2) per column group, bolding, the teacher row."""
    conventions = metrics.conventions(conventions)
    online = plan.block_field == ONLINE
    sections: list[list[Row]] = []
    for block in plan.block_values:
        rows = []
        for curriculum, _, section in plan.row_keys(block):
            cells = []
            for column in plan.columns:
                match = [c for c in column.blocks.get(block, []) if c.curriculum == curriculum]
                cells.append(match[0] if match else None)
            rows.append((section, _student_row(cells, block, online, conventions)))
        if online:
            sections.append([row for _, row in rows])
        else:
            by_section: dict[str | None, list[Row]] = {}
            for section, row in rows:
                by_section.setdefault(section, []).append(row)
            sections.extend(by_section.values())
    if online:
        for section in sections:
            apply_bolding(section, len(plan.columns))
    else:
        apply_bolding([row for section in sections for row in section], len(plan.columns))
    teachers = [c.teacher for c in plan.columns if c.teacher is not None]
    teacher_row = None
    if teachers:
        cells: list[tuple[Stat, Stat] | None] = []
        for column in plan.columns:
            if column.teacher is None:
                cells.append(None)
            else:
                m1, m2 = run_metrics(column.teacher, conventions)
                cells.append((Stat(m1, math.nan, 1), Stat(m2, math.nan, 1)))
        label = _teacher_label(teachers)
        teacher_row = Row(label, latex_escape(label), cells, is_teacher=True)
    table = Table(plan.title, [c.name for c in plan.columns], sections, teacher_row, online, conventions,
                  plan=plan)
    table.notes = _notes(plan, table)
    return table


def _notes(plan: TablePlan, table: Table) -> list[str]:
    common = plan.common
    notes = []
    setting = []
    if common.get(STUDENT_ALGO):
        setting.append(f"{str(common[STUDENT_ALGO]).upper()} students")
    if common.get(TEACHER_ALGO):
        setting.append(f"{str(common[TEACHER_ALGO]).upper()} teacher data")
    if common.get("train.epochs") is not None:
        steps = common.get("train.steps_per_epoch")
        per_epoch = f" x {steps} steps" if steps is not None else ""
        setting.append(f"{common['train.epochs']} epochs{per_epoch}")
    if ONLINE in common:
        setting.append("offline" if not common[ONLINE] else f"{format_percent(common[ONLINE])} online")
    if ENV in common and len(plan.columns) == 1 and common[ENV]:
        setting.append(str(common[ENV]))
    if setting:
        notes.append("Setting: " + ", ".join(setting) + ".")
    in_progress = plan.runs.in_progress_note()
    if in_progress:
        notes.append(in_progress)
    seeds = sorted({s.n for row in table.rows for cell in row.cells if cell is not None for s in cell})
    notes.append(f"Each entry: mean ± standard error over seeds ({'/'.join(map(str, seeds))} per entry); "
                 f"{table.conventions.description} (conventions: {table.conventions.name}).")
    scope = "within each online block" if table.bold_per_section else "among all student rows"
    notes.append(f"Bold: per column {scope}, the best mean w ± y and every x ± z with not (w - y > x + z); "
                 "the teacher row is a reference, never bold; a single seed has no ±.")
    for name, where in plan.varying.items():
        shown = "; ".join(f"{place}: {value}" for place, value in where.items())
        notes.append(f"{name} differs between column groups or blocks ({shown}).")
    teachers = [(c.name, c.teacher) for c in plan.columns if c.teacher is not None]
    if teachers:
        shown = "; ".join(f"{name}: {plan.runs.name(t)}" for name, t in teachers)
        notes.append(f"Teacher runs: {shown}.")
    missing = [c.name for c in plan.columns if c.teacher is None]
    if missing:
        notes.append(f"No teacher run found for {', '.join(missing)}.")
    return notes


def _number(value: float, decimals: int) -> str:
    return "n/a" if math.isnan(value) else f"{value:.{decimals}f}"


def _md_cell(stat: Stat | None, decimals: int) -> str:
    if stat is None:
        return "—"
    text = _number(stat.mean, decimals)
    if not math.isnan(stat.se):
        text += f" ± {_number(stat.se, decimals)}"
    return f"**{text}**" if stat.bold else text


def _seeds(row: Row) -> str:
    counts = [("—" if cell is None else str(cell[0].n)) for cell in row.cells]
    return counts[0] if len(set(counts)) == 1 else "/".join(counts)


def to_markdown(table: Table, decimals: int = 1, notes: bool = True) -> str:
    """An aligned markdown table (bold as **...**), with the table's notes beneath."""
    header = ["Curriculum", "Seeds"]
    for name in table.columns:
        prefix = f"{name} " if len(table.columns) > 1 else ""
        header += [f"{prefix}M1 (Final)", f"{prefix}M2 (Average)"]
    rows = table.rows + ([table.teacher_row] if table.teacher_row is not None else [])
    body = []
    for row in rows:
        line = [row.label, _seeds(row)]
        for cell in row.cells:
            line += [_md_cell(None if cell is None else cell[0], decimals),
                     _md_cell(None if cell is None else cell[1], decimals)]
        body.append(line)
    widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        padded = [c.ljust(w) if i == 0 else c.rjust(w)
                  for i, (c, w) in enumerate(zip(cells, widths, strict=True))]
        return "| " + " | ".join(padded) + " |"

    rule = "|" + "|".join(("-" * (w + 1)) + (":" if i else "-") for i, w in enumerate(widths)) + "|"
    text = "\n".join([line(header), rule, *(line(r) for r in body)]) + "\n"
    if notes and table.notes:
        text += "\n" + "\n".join(f"- {note}" for note in table.notes) + "\n"
    return text


CSV_COLUMNS = ("table", "column_group", "block", "row", "curriculum", "is_teacher", "seeds",
               "m1_mean", "m1_se", "m1_bold", "m2_mean", "m2_se", "m2_bold", "conventions")


def csv_rows(table: Table) -> list[dict[str, Any]]:
    """One row per (table row, column group): the numbers behind the table, unrounded."""
    out = []
    rows = table.rows + ([table.teacher_row] if table.teacher_row is not None else [])
    for row in rows:
        for name, cell in zip(table.columns, row.cells, strict=True):
            if cell is None:
                continue
            m1, m2 = cell
            out.append({"table": table.title, "column_group": name,
                        "block": "" if row.block is None else row.block, "row": row.label,
                        "curriculum": row.curriculum or "", "is_teacher": row.is_teacher, "seeds": m1.n,
                        "m1_mean": m1.mean, "m1_se": m1.se, "m1_bold": m1.bold,
                        "m2_mean": m2.mean, "m2_se": m2.se, "m2_bold": m2.bold,
                        "conventions": table.conventions.name})
    return out


def to_csv(tables: Sequence[Table]) -> str:
    handle = io.StringIO()
    writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for table in tables:
        writer.writerows(csv_rows(table))
    return handle.getvalue()


def _tex_value(stat: Stat | None, decimals: int) -> str:
    if stat is None:
        return "--"
    text = _number(stat.mean, decimals)
    return f"\\textbf{{{text}}}" if stat.bold else text


def _tex_se(stat: Stat | None, decimals: int) -> str:
    if stat is None or math.isnan(stat.se):
        return ""
    text = f"$\\pm$ {_number(stat.se, decimals)}"
    return f"{{\\scriptsize\\textbf{{{text}}}}}" if stat.bold else f"{{\\scriptsize {text}}}"


def _caption(table: Table) -> str:
    setting = [n for n in table.notes if n.startswith("Setting: ")]
    parts = []
    if table.title:
        parts.append(f"\\textbf{{{latex_escape(table.title)}.}}")
    if setting:
        parts.append(latex_escape(setting[0][len("Setting: "):]))
    parts.append("M1 (mean of the last 100 test episodes) and M2 ("
                 + ("mean of all test episodes" if table.conventions.m2_skip_epochs == 0 else
                    f"mean of the test episodes after the first {table.conventions.m2_skip_epochs} epochs")
                 + f") per run, averaged over seeds; standard errors (ddof={table.conventions.ddof}) "
                 "beneath each value.")
    scope = "within each online block" if table.bold_per_section else "in each column"
    parts.append(f"Bold: the best value {scope} and every value whose standard error overlaps it; "
                 "the teacher row is a reference and never bold.")
    return " ".join(parts)


def to_latex(table: Table, decimals: int = 1, label: str | None = None) -> str:
    """The table as the paper prints it: booktabs, a column group per environment, SE beneath.

    Needs only \\usepackage{booktabs} (and a class with table*, e.g. article).
    """
    n = len(table.columns)
    lines = [
        "\\begin{table*}[t]",
        " \\setlength\\tabcolsep{5.0pt}",
        f" \\caption{{{_caption(table)}}}",
        " \\centering",
        " \\footnotesize",
        f" \\begin{{tabular}}{{@{{}}l{'r' * (2 * n)}@{{}}}}",
        " \\toprule",
        " & " + " & ".join(f"\\multicolumn{{2}}{{c}}{{{latex_escape(name)}}}" for name in table.columns)
        + " \\\\",
        " " + " ".join(f"\\cmidrule(lr){{{2 + 2 * i}-{3 + 2 * i}}}" for i in range(n)),
        " " + ("Curriculum; \\% Online" if table.bold_per_section else "Data Curriculum")
        + " & " + " & ".join(["M1 & M2"] * n) + " \\\\",
    ]
    for section in table.sections:
        lines.append(" \\midrule")
        for row in section:
            values = [_tex_value(None if c is None else c[m], decimals) for c in row.cells for m in (0, 1)]
            lines.append(f" {row.latex_label} & " + " & ".join(values) + " \\\\")
            ses = [_tex_se(None if c is None else c[m], decimals) for c in row.cells for m in (0, 1)]
            if any(ses):
                lines.append("  & " + " & ".join(ses) + " \\\\")
    if table.teacher_row is not None:
        lines.append(" \\midrule")
        values = [_tex_value(None if c is None else c[m], decimals)
                  for c in table.teacher_row.cells for m in (0, 1)]
        lines.append(f" {table.teacher_row.latex_label} & " + " & ".join(values) + " \\\\")
    lines += [" \\bottomrule", " \\end{tabular}"]
    if label:
        lines.append(f" \\label{{{label}}}")
    lines.append("\\end{table*}")
    return "\n".join(lines) + "\n"


LATEX_PREAMBLE = "\\documentclass{article}\n\\usepackage[margin=1.5cm,landscape]{geometry}\n" \
                 "\\usepackage{booktabs}\n\\begin{document}\n"


def latex_document(tables: Sequence[Table], decimals: int = 1) -> str:
    """A minimal document holding every table (pdflatex it to look at them)."""
    body = "\n".join(to_latex(t, decimals, f"tab:dcur-{i + 1}") for i, t in enumerate(tables))
    return LATEX_PREAMBLE + body + "\\end{document}\n"

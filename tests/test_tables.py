"""The tables against hand-computed numbers: both conventions, the bolding per column, LaTeX, smoothing."""

from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path

import numpy as np
import pytest

from dcur_ros.errors import DcurError
from dcur_ros.results import metrics, report
from dcur_ros.results.figures import mean_and_se, smooth
from dcur_ros.results.tables import latex_document, to_csv, to_latex, to_markdown
from tests.helpers import fake_runs


def test_both_conventions_against_hand_computed_numbers(tmp_path: Path) -> None:
    # 12 epochs x 10 episodes; seed s scores 10 e + 6 (s - 90) at epoch e = 1..12.
    teacher = fake_runs.teacher(tmp_path / "t", returns=[float(e) for e in range(1, 13)])
    for seed in (90, 91, 92):
        returns = [10.0 * e + 6 * (seed - 90) for e in range(1, 13)]
        fake_runs.student(tmp_path / f"s{seed}", teacher / "bag", returns, seed=seed)
    # Per run, seed 90: M1 = mean(30..120) = 75 (last 100 episodes = epochs 3..12), M2 = mean(10..120) = 65,
    # dcur-code M2 = mean(40..120) = 80 (epochs 4..12). Seeds 91, 92 add 6 and 12.
    (paper,) = report.load_report(tmp_path).tables
    m1, m2 = paper.rows[0].cells[0]
    assert (m1.mean, m2.mean) == pytest.approx((81.0, 71.0))
    # Sample std of (75, 81, 87) is 6: SE = 6 / sqrt(3).
    assert m1.se == pytest.approx(6 / math.sqrt(3)) and m2.se == pytest.approx(6 / math.sqrt(3))
    (code,) = report.load_report(tmp_path, conventions="dcur-code").tables
    m1, m2 = code.rows[0].cells[0]
    assert (m1.mean, m2.mean) == pytest.approx((81.0, 86.0))
    # Population std of (75, 81, 87) is sqrt(24): SE = sqrt(24) / sqrt(3) = sqrt(8).
    assert m1.se == pytest.approx(math.sqrt(8)) and m2.se == pytest.approx(math.sqrt(8))
    # The teacher row follows the same conventions: M1 = mean(3..12), M2 = mean(1..12) or mean(4..12).
    assert [s.mean for s in paper.teacher_row.cells[0]] == pytest.approx([7.5, 6.5])
    assert [s.mean for s in code.teacher_row.cells[0]] == pytest.approx([7.5, 8.0])
    assert metrics.DCUR_CODE.m2([1.0, 2.0, 3.0, 4.0], [1, 2, 3, 4]) == 4.0
    with pytest.raises(DcurError, match="only 3"):
        metrics.DCUR_CODE.m2([1.0, 2.0, 3.0], [1, 2, 3])
    with pytest.raises(DcurError, match="unknown conventions"):
        metrics.conventions("mine")


def _bold_case(root: Path) -> Path:
    """Two seeds per entry at mean m ± s (values m - s, m + s), so the paper's SE is exactly s."""
    cases = {
        # env: {curriculum: (mean, se)}
        "Reacher-v5": {"all": (10.0, 1.0), "scale:c=1.0": (8.0, 0.5), "scale:c=1.1": (8.5, 0.6)},
        "Hopper-v5": {"all": (5.0, 1.0), "scale:c=1.0": (20.0, 2.0), "scale:c=1.1": (17.0, 1.0)},
    }
    for env, rows in cases.items():
        teacher = fake_runs.teacher(root / f"teacher_{env}", env, returns=[100.0, 100.0, 100.0])
        for curriculum, (mean, se) in rows.items():
            for seed, value in ((90, mean - se), (91, mean + se)):
                fake_runs.student(root / f"{env}_{curriculum}_{seed}", teacher / "bag", [value] * 3,
                                  curriculum=curriculum, seed=seed, env=env)
    return root


def test_bolding_per_column_hand_computed(tmp_path: Path) -> None:
    (table,) = report.load_report(_bold_case(tmp_path), group_by=["env_id"]).tables
    assert table.columns == ["Hopper-v5", "Reacher-v5"]
    labels = [row.label for row in table.rows]
    assert labels == ["C_add(t; f=N)", "C_scale(t; c=1.00)", "C_scale(t; c=1.10)"]
    bold = {(row.label, env, metric): row.cells[i][metric].bold
            for row in table.rows for i, env in enumerate(table.columns) for metric in (0, 1)}
    # Reacher: best 10 ± 1, threshold 9: 8 ± 0.5 reaches 8.5 (not bold), 8.5 ± 0.6 reaches 9.1 (bold).
    # Hopper: best 20 ± 2, threshold 18: 17 ± 1 reaches exactly 18 (bold), 5 ± 1 does not.
    expected = {
        "Reacher-v5": [True, False, True],
        "Hopper-v5": [False, True, True],
    }
    for env, flags in expected.items():
        for label, flag in zip(labels, flags, strict=True):
            assert bold[(label, env, 0)] is flag and bold[(label, env, 1)] is flag, (label, env)
    stat = table.rows[2].cells[1][0]
    assert stat.mean == pytest.approx(8.5) and stat.se == pytest.approx(0.6)
    assert table.teacher_row.cells[0][0].mean == 100.0 and not table.teacher_row.cells[0][0].bold

    text = to_markdown(table)
    reacher_scale11 = next(line for line in text.splitlines() if line.startswith("| C_scale(t; c=1.10)"))
    cells = [c.strip() for c in reacher_scale11.strip("|").split("|")]
    assert cells == ["C_scale(t; c=1.10)", "2", "**17.0 ± 1.0**", "**17.0 ± 1.0**", "**8.5 ± 0.6**",
                     "**8.5 ± 0.6**"]
    rows = list(csv.DictReader(io.StringIO(to_csv([table]))))
    reacher = [r for r in rows if r["column_group"] == "Reacher-v5"]
    assert [(r["row"], r["m1_bold"], r["is_teacher"]) for r in reacher] == [
        ("C_add(t; f=N)", "True", "False"), ("C_scale(t; c=1.00)", "False", "False"),
        ("C_scale(t; c=1.10)", "True", "False"), ("TD3 Teacher", "False", "True")]
    assert float(reacher[1]["m1_mean"]) == pytest.approx(8.0)
    assert float(reacher[1]["m1_se"]) == pytest.approx(0.5)


def _latex_rows(tex: str) -> list[list[str]]:
    body = tex[tex.index("\\midrule"):tex.index("\\bottomrule")]
    return [[c.strip() for c in line.strip().rstrip("\\").split("&")]
            for line in body.splitlines() if "&" in line]


def test_latex_structure_and_bold_cells(tmp_path: Path) -> None:
    (table,) = report.load_report(_bold_case(tmp_path), group_by=["env"]).tables
    tex = to_latex(table, label="tab:x")
    lines = [line.strip() for line in tex.splitlines()]
    rules = [line for line in lines if line in ("\\toprule", "\\midrule", "\\bottomrule")]
    # top, then a rule before the additive rows, the scale rows and the teacher, then bottom.
    assert rules == ["\\toprule", "\\midrule", "\\midrule", "\\midrule", "\\bottomrule"]
    assert "\\begin{tabular}{@{}lrrrr@{}}" in lines
    assert "& \\multicolumn{2}{c}{Hopper-v5} & \\multicolumn{2}{c}{Reacher-v5} \\\\" in lines
    assert "\\cmidrule(lr){2-3} \\cmidrule(lr){4-5}" in lines
    assert "Data Curriculum & M1 & M2 & M1 & M2 \\\\" in lines
    rows = _latex_rows(tex)
    # Value rows, each followed by its SE row (empty first cell), then the teacher row.
    assert [r[0] for r in rows] == ["$C_{\\mathrm{add}}(t; f=N)$", "", "$C_{\\mathrm{scale}}(t; c=1.00)$", "",
                                    "$C_{\\mathrm{scale}}(t; c=1.10)$", "", "TD3 Teacher"]
    assert rows[0][1:] == ["5.0", "5.0", "\\textbf{10.0}", "\\textbf{10.0}"]
    assert rows[1][1:] == ["{\\scriptsize $\\pm$ 1.0}"] * 2 + ["{\\scriptsize\\textbf{$\\pm$ 1.0}}"] * 2
    assert rows[2][1:] == ["\\textbf{20.0}", "\\textbf{20.0}", "8.0", "8.0"]
    assert rows[4][1:] == ["\\textbf{17.0}", "\\textbf{17.0}", "\\textbf{8.5}", "\\textbf{8.5}"]
    assert rows[6][1:] == ["100.0"] * 4 and "textbf" not in " ".join(rows[6])
    # 8 bold entries (Reacher 2 + 2, Hopper 2 + 2), each bold in its value row and its SE row.
    assert tex.count("\\textbf{") == 2 * 8 and "\\label{tab:x}" in tex
    document = latex_document([table])
    assert document.startswith("\\documentclass{article}") and "\\usepackage{booktabs}" in document
    assert document.rstrip().endswith("\\end{document}")
    assert len(re.findall(r"\\begin\{table\*\}", document)) == 1


def test_online_table_bolds_within_each_block(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "t")
    values = {(0.0, "all"): 10.0, (0.0, "scale:c=1.0"): 5.0, (10.0, "all"): 1.0, (10.0, "scale:c=1.0"): 2.0}
    for (online, curriculum), value in values.items():
        for seed in (90, 91):
            fake_runs.student(tmp_path / f"{online:g}_{curriculum}_{seed}", teacher / "bag", [value] * 2,
                              curriculum=curriculum, seed=seed, online=online)
    (table,) = report.load_report(tmp_path, group_by=["online_percent"]).tables
    assert [[row.label for row in section] for section in table.sections] == [
        ["C_add(t; f=N); 0%", "C_scale(t; c=1.00); 0%"], ["C_add(t; f=N); 10%", "C_scale(t; c=1.00); 10%"]]
    # Within the 10% block, 2.0 is the best although 10.0 (0% block) is larger.
    assert [row.cells[0][0].bold for row in table.rows] == [True, False, False, True]
    tex = to_latex(table)
    assert "Curriculum; \\% Online & M1 & M2" in tex
    assert "$C_{\\mathrm{scale}}(t; c=1.00)$; 10\\% & \\textbf{2.0} & \\textbf{2.0}" in tex
    assert [line.strip() for line in tex.splitlines()].count("\\midrule") == 3  # 2 blocks + teacher


def test_single_seed_has_no_se(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "t")
    fake_runs.student(tmp_path / "a", teacher / "bag", [3.0] * 2, curriculum="all")
    fake_runs.student(tmp_path / "b", teacher / "bag", [1.0] * 2, curriculum="add:f=50K")
    (table,) = report.load_report(tmp_path).tables
    assert [row.label for row in table.rows] == ["C_add(t; f=50K)", "C_add(t; f=N)"]
    first, second = (row.cells[0][0] for row in table.rows)
    assert math.isnan(first.se) and not first.bold and second.bold  # nan SE counts as 0: 1 < 3
    assert "±" not in to_markdown(table, notes=False)
    assert "$\\pm$" not in to_latex(table)


def test_smoothing_is_centred_as_dcur_plots() -> None:
    x = np.arange(10, dtype=float) ** 2

    def dcur(data: np.ndarray, window: int) -> np.ndarray:  # spinup/teaching/plot_offline_rl.py smooth
        y = np.ones(window)
        return np.convolve(data, y, "same") / np.convolve(np.ones(len(data)), y, "same")

    for window in (2, 3, 4, 5, 20):
        if window <= x.size:
            assert smooth(x, window) == pytest.approx(dcur(x, window))
    # w = 3 at i = 4: mean of x[3], x[4], x[5]; at i = 0 only x[0], x[1].
    assert smooth(x, 3)[4] == pytest.approx((9 + 16 + 25) / 3) and smooth(x, 3)[0] == pytest.approx(0.5)
    # w = 4 at i = 4: x[2..5] (2 before, 1 after), as np.convolve 'same' aligns an even window.
    assert smooth(x, 4)[4] == pytest.approx((4 + 9 + 16 + 25) / 4)
    # A window longer than the run averages what there is; NaN epochs are skipped.
    assert smooth([1.0, 3.0], 20).tolist() == [2.0, 2.0]
    assert smooth([np.nan, 2.0, 4.0], 3).tolist() == [2.0, 3.0, 3.0]
    assert smooth(x, 1).tolist() == x.tolist()


def test_curve_standard_error_follows_ddof() -> None:
    matrix = np.array([[1.0, 2.0], [3.0, np.nan], [5.0, np.nan]])
    mean, se = mean_and_se(matrix, ddof=1)
    assert mean.tolist() == [3.0, 2.0] and se[0] == pytest.approx(2 / math.sqrt(3)) and se[1] == 0.0
    _, se0 = mean_and_se(matrix, ddof=0)
    assert se0[0] == pytest.approx(math.sqrt(8 / 3) / math.sqrt(3))

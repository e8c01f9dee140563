"""`dcur report`: the paper's M1/M2 table and learning curves from run directories."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from dcur_ros.errors import DcurError


def add_report_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "report", help="M1/M2 table (mean ± SE, paper's bolding) and learning-curve PNGs",
        description="Group student runs by curriculum across seeds; write table.md, table.csv, "
                    "learning_curves.png and q_values.png to --out.",
    )
    parser.add_argument("runs", nargs="+", type=Path, help="student run directories")
    parser.add_argument("--teacher", type=Path, default=None, help="the teacher's run directory")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--smooth", type=int, default=20, help="moving-average window in epochs")
    parser.add_argument("--title", default=None)
    parser.set_defaults(func=cmd_report)
    return parser


def write_report(runs: list[Path], teacher: Path | None, out: Path, smooth: int = 20,
                 title: str | None = None) -> str:
    """Write the table and the plots to `out`; return the table text."""
    from dcur_ros.results import report

    missing = [str(run) for run in runs if not (run / "progress.csv").exists()]
    if missing:
        raise DcurError(f"not a run directory (no progress.csv): {', '.join(missing)}")
    out.mkdir(parents=True, exist_ok=True)
    results = report.collect(runs, teacher_dir=teacher)
    report.write_table(results, out / "table.md", out / "table.csv")
    report.plot_learning_curves(results, None, out / "learning_curves.png", smooth=smooth, title=title)
    report.plot_q_values(results, out / "q_values.png", column="q1_mean")
    if any(math.isfinite(value) for group in results.groups.values() for run in group.runs
           for value in run.column("overlap")[1]):
        report.plot_q_values(results, out / "overlap.png", column="overlap")
    return report.metrics_table(results)


def cmd_report(args: argparse.Namespace) -> int:
    table = write_report(list(args.runs), args.teacher, args.out, args.smooth, args.title)
    print(table)
    print(f"\nwrote {args.out / 'table.md'}, {args.out / 'learning_curves.png'}, {args.out / 'q_values.png'}")
    return 0

"""`dcur report`: the paper's M1/M2 tables and figures from run directories or a sweep directory."""

from __future__ import annotations

import argparse
from pathlib import Path

from dcur_ros.errors import DcurError

DESCRIPTION = """\
Find every run below the given directories (a run directory holds config.json and
progress.csv; "command": "teach" runs are teachers, "learn" runs students, each
student's teacher is the run whose bag it learned from) and write the paper's
tables and figures to --out: table.md, table.csv, table.tex (booktabs),
tables_document.tex, learning_curves*.png, teachers.png, q_values*.png (the mean over
seeds, and q_values_by_seed*.png a line per seed), overlap*.png,
cost.md (each training process's wall time and gradient steps per second, a cohort
counted as one process), q_peaks.md (per row and seed, where the Q1 estimate peaks and
where it ends: the paper's Q "hump" in numbers), and paper_comparison.md where TD3 students of a TD3 teacher,
offline, have rows and environments of the paper's Table I (ours beside the paper's,
and whether each pair of curricula orders as in the paper by its overlapping-SE rule).

Runs are pooled over seeds only when they agree on everything else that defines an
experiment: env_id, bag (teacher data), teacher_algo, teacher_size, algo_name,
online_percent and every hyperparameter (train.*, algo.*) but the seed. If runs
that would share a table differ in one of these, the report names it and stops,
unless --group-by says how to split them:

  --group-by env_id           one column group per environment (Table I)
  --group-by online_percent   one block of rows per online % (the online table)
  --group-by teacher_algo,algo_name
                              one table per teacher -> student algorithm pair
  --group-by FIELD            one table per value of any other field

--where FIELD=VALUE keeps only some students (e.g. online_percent=0 for Table I of
a sweep that also has online runs).

Never blocking: out, namespace, overwrite, ros, producer, versions, sweep,
train.torch_threads and the seed.
"""


def add_report_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "report", help="the paper's M1/M2 tables (md, csv, LaTeX) and figures from runs or a sweep",
        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("runs", nargs="+", type=Path, metavar="DIR",
                        help="run directories, or directories searched for runs (a sweep's output)")
    parser.add_argument("--teacher", type=Path, action="append", default=[], metavar="DIR",
                        help="a teacher's run directory outside DIR (may repeat)")
    parser.add_argument("--out", type=Path, default=None,
                        help="where to write (default: DIR/report for one directory of runs)")
    parser.add_argument("--group-by", default="", metavar="FIELD[,FIELD]",
                        help="fields to split by: env_id (column groups), online_percent (row blocks), "
                             "any other (one table per value)")
    parser.add_argument("--where", action="append", default=[], metavar="FIELD=VALUE[|VALUE]",
                        help="keep only the students with these values (may repeat), e.g. online_percent=0")
    parser.add_argument("--ignore", default="", metavar="FIELD[,FIELD]",
                        help="fields to pool over although they differ (use with care)")
    parser.add_argument("--conventions", choices=("paper", "dcur-code"), default="paper",
                        help="paper: M2 over all test episodes, SE with ddof=1; dcur-code: as DCUR's plot "
                             "scripts, M2 without the first 3 epochs, SE with ddof=0 (default: paper)")
    parser.add_argument("--smooth", type=int, default=20,
                        help="centred moving-average window of the curves, in epochs (default: 20)")
    parser.add_argument("--decimals", type=int, default=1)
    parser.add_argument("--title", default=None)
    unfinished = parser.add_mutually_exclusive_group()
    unfinished.add_argument("--skip-incomplete", dest="unfinished", action="store_const", const="skip",
                            default="stop",
                            help="leave out runs with fewer epochs than their config asks for "
                                 "(default: stop)")
    unfinished.add_argument("--in-progress", dest="unfinished", action="store_const", const="cut",
                            help="report unfinished runs as they stand: every student cut to the epochs all "
                                 "students have finished, said in every table (a long sweep's state)")
    parser.add_argument("--no-figures", action="store_true", help="write the tables only")
    parser.add_argument("--video", nargs="?", const="mp4", default=None, choices=("mp4", "gif"),
                        help="also write OUT/videos/ROW.mp4 (or .gif) per table row: each seed's policy "
                             "side by side from the same start state (`dcur render`; runs without policy.pt "
                             "are left out, and said)")
    parser.set_defaults(func=cmd_report)
    return parser


def _fields(text: str) -> list[str]:
    return [name.strip() for name in text.split(",") if name.strip()]


def write_report(runs: list[Path], teacher: Path | None, out: Path, smooth: int = 20,
                 title: str | None = None) -> str:
    """Write the tables and the figures of `runs` (and `teacher`) to `out`; return the tables' text."""
    from dcur_ros.results.report import build_report  # loaded when used: `dcur --help` stays fast

    report = build_report(runs, out, teachers=[teacher] if teacher is not None else [], smooth=smooth,
                          title=title)
    return report.markdown()


def cmd_report(args: argparse.Namespace) -> int:
    if args.smooth < 1:
        raise DcurError(f"--smooth must be at least 1, got {args.smooth}")
    if args.decimals < 0:
        raise DcurError(f"--decimals must be at least 0, got {args.decimals}")
    out = args.out
    if out is None:
        if len(args.runs) != 1 or (args.runs[0] / "config.json").is_file():
            raise DcurError("--out is needed unless one directory of runs is given (then DIR/report)")
        out = args.runs[0] / "report"
    from dcur_ros.results.report import build_report  # as in write_report

    report = build_report(list(args.runs), out, teachers=args.teacher, group_by=_fields(args.group_by),
                          ignore=_fields(args.ignore), conventions=args.conventions, smooth=args.smooth,
                          title=args.title, decimals=args.decimals, figures_too=not args.no_figures,
                          unfinished=args.unfinished, where=args.where)
    print(report.markdown(args.decimals, args.title))
    print(f"wrote {len(report.files)} files to {out}: " + ", ".join(p.name for p in report.files))
    if args.video:
        from dcur_ros.render.rows import row_videos

        for line in row_videos(report, out, args.video):
            print(line, flush=True)
    return 0

"""`dcur demo` (the README's main job): a short end-to-end DCUR experiment over ROS.

1. A TD3 teacher learns Reacher-v5 (a small MuJoCo task) over ROS: simulator,
   teacher and logger as three processes; the logger records its bag.
2. TD3 students learn offline from that bag over ROS (player, student and the
   student's own simulator as processes), once per curriculum and seed.
3. The M1/M2 table (mean ± SE over seeds, the paper's bolding) is printed and
   written with a PNG of the learning curves, the teacher's curve for reference.
4. policies.gif shows the teacher and one student of each curriculum acting
   (their deterministic policies, side by side from the same start state).
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from dcur_ros.cli.report import write_report
from dcur_ros.errors import DcurError
from dcur_ros.experiment import Experiment, PlannedRun
from dcur_ros.launch.sweep import LocalEngine, summarize

DEFAULT_CURRICULA = ("all", "scale:c=1.0", "scale:c=1.1")
POLICIES_GIF = "policies.gif"
DEMO_SETTINGS = (
    "start_steps=2000",
    "update_after=1000",
)


def add_demo_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "demo", help="short end-to-end DCUR experiment over ROS (teacher, bag, students, table, plot)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("demo_output"))
    parser.add_argument("--env", default="Reacher-v5")
    parser.add_argument("--teacher-epochs", type=int, default=15)
    parser.add_argument("--student-epochs", type=int, default=15)
    parser.add_argument("--steps-per-epoch", type=int, default=1000)
    parser.add_argument("--curricula", nargs="+", default=list(DEFAULT_CURRICULA))
    parser.add_argument("--seeds", type=int, nargs="+", default=[90, 91])
    parser.add_argument("--teacher-seed", type=int, default=40)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="extra hyperparameter overrides for teacher and students")
    parser.add_argument("--in-process", action="store_true", help="run the same experiment without ROS")
    parser.add_argument("--jobs", type=int, default=2, help="students trained at the same time")
    parser.set_defaults(func=cmd_demo)
    return parser


def demo_experiment(args: argparse.Namespace) -> dict:
    """The demo as an experiment file's contents: one TD3 teacher, students per curriculum and seed."""
    overrides = [*DEMO_SETTINGS, *args.overrides]
    return {
        "name": "demo",
        "ros": not args.in_process,
        "defaults": {"steps_per_epoch": args.steps_per_epoch, "set": overrides},
        "teachers": {"teacher": {"env": args.env, "algo": "td3", "seed": args.teacher_seed,
                                 "epochs": args.teacher_epochs}},
        "students": [{"name": "offline", "teacher": "teacher", "algo": "td3",
                      "curricula": list(args.curricula), "seeds": list(args.seeds),
                      "epochs": args.student_epochs}],
    }


def cmd_demo(args: argparse.Namespace) -> int:
    experiment = Experiment.from_dict(demo_experiment(args), args.out)
    if args.out.exists():
        if not (args.out / "DEMO").exists():
            raise DcurError(f"{args.out} exists and is not a demo output directory")
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    (args.out / "DEMO").write_text("written by dcur demo; safe to delete\n")
    mode = "in-process" if args.in_process else "over ROS"
    teacher = experiment.run_named("teachers/teacher").run
    students = [planned for planned in experiment.runs if planned.kind == "learn"]
    start = time.monotonic()
    print(f"[demo] 1/3 teacher: TD3 on {args.env}, {args.teacher_epochs} epochs x "
          f"{args.steps_per_epoch} steps, {mode}", flush=True)
    print(f"[demo] 2/3 students: {len(students)} TD3 students ({', '.join(args.curricula)}; "
          f"seeds {', '.join(map(str, args.seeds))}), offline, {mode}, {args.jobs} at a time", flush=True)
    result = LocalEngine(experiment, args.jobs, report=lambda line: print(f"[demo]   {line}", flush=True),
                         show_progress=False).run()
    if result.interrupted:
        return 130
    if not result.ok:
        raise DcurError(summarize(experiment, result).replace("\n", "; "))
    print("[demo] 3/3 report", flush=True)
    table = write_report([planned.run.out for planned in students], teacher.out, args.out,
                         smooth=min(20, max(1, args.student_epochs // 3)),
                         title=f"TD3 students on {args.env} ({mode})")
    print()
    print(table)
    print()
    print(f"[demo] video: {policies_video(teacher.out, students, args.out)}", flush=True)
    print(f"[demo] done in {time.monotonic() - start:.0f} s")
    print(f"[demo] teacher bag: {teacher.bag_path}")
    print(f"[demo] table: {args.out / 'table.md'}; curves: {args.out / 'learning_curves.png'}")
    return 0


def policies_video(teacher: Path, students: list[PlannedRun], out: Path) -> str:
    """OUT/policies.gif: the teacher and one student (the first seed) of each curriculum, side by side from
    the same start state; the line that says what was written, or why not (the demo goes on without it)."""
    from dcur_ros.render.video import render_or_reason  # loaded when used: `dcur --help` stays fast

    first_of: dict[str, Path] = {}
    for planned in students:
        first_of.setdefault(planned.run.curriculum.label, planned.run.out)
    return render_or_reason([teacher, *first_of.values()], out / POLICIES_GIF,
                            labels=["teacher", *first_of])

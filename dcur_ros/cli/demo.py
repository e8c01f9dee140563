"""`dcur demo` (the README's main job): a short end-to-end DCUR experiment over ROS.

1. A TD3 teacher learns Reacher-v5 (a small MuJoCo task) over ROS: simulator,
   teacher and logger as three processes; the logger records its bag.
2. TD3 students learn offline from that bag over ROS (player, student and the
   student's own simulator as processes), once per curriculum and seed.
3. The M1/M2 table (mean ± SE over seeds, the paper's bolding) is printed and
   written with a PNG of the learning curves, the teacher's curve for reference.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from dcur_ros.errors import DcurError

DEFAULT_CURRICULA = ("all", "scale:c=1.0", "scale:c=1.1")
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


def cmd_demo(args: argparse.Namespace) -> int:
    from dcur_ros.cli.report import write_report
    from dcur_ros.curriculum import Curriculum
    from dcur_ros.launch import execute
    from dcur_ros.launch.parallel import NamedRun, run_parallel
    from dcur_ros.run import LearnRun, TeachRun

    curricula = [Curriculum.parse(spec) for spec in args.curricula]
    if args.out.exists():
        if not (args.out / "DEMO").exists():
            raise DcurError(f"{args.out} exists and is not a demo output directory")
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    (args.out / "DEMO").write_text("written by dcur demo; safe to delete\n")
    overrides = [*DEMO_SETTINGS, *args.overrides]
    mode = "in-process" if args.in_process else "over ROS"
    ros = not args.in_process
    teacher = TeachRun.create(env_id=args.env, algo="td3", epochs=args.teacher_epochs, seed=args.teacher_seed,
                              out=args.out / "teacher", steps_per_epoch=args.steps_per_epoch,
                              overrides=overrides, ros=ros)
    students = [
        NamedRun(name, LearnRun.create(
            bag=teacher.bag_path, curriculum=curriculum, out=args.out / "students" / name,
            epochs=args.student_epochs, seed=seed, algo="td3", steps_per_epoch=args.steps_per_epoch,
            overrides=overrides, ros=ros))
        for curriculum in curricula for seed in args.seeds
        for name in [f"{curriculum.spec.replace(':', '_').replace('=', '')}_s{seed}"]
    ]
    start = time.monotonic()
    print(f"[demo] 1/3 teacher: TD3 on {args.env}, {args.teacher_epochs} epochs x "
          f"{args.steps_per_epoch} steps, {mode}", flush=True)
    if execute(teacher) != 0:
        return 130
    print(f"[demo] 2/3 students: {len(students)} TD3 students ({', '.join(c.spec for c in curricula)}; "
          f"seeds {', '.join(map(str, args.seeds))}), offline, {mode}, {args.jobs} at a time", flush=True)
    run_parallel(students, args.jobs, args.out, report=lambda line: print(f"[demo]   {line}", flush=True))
    print("[demo] 3/3 report", flush=True)
    table = write_report([item.run.out for item in students], teacher.out, args.out,
                         smooth=min(20, max(1, args.student_epochs // 3)),
                         title=f"TD3 students on {args.env} ({mode})")
    print()
    print(table)
    print()
    print(f"[demo] done in {time.monotonic() - start:.0f} s")
    print(f"[demo] teacher bag: {teacher.bag_path}")
    print(f"[demo] table: {args.out / 'table.md'}; curves: {args.out / 'learning_curves.png'}")
    return 0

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


def _namespace(**values) -> argparse.Namespace:
    return argparse.Namespace(**values)


def run_students(jobs: list[tuple[str, Path, list[str]]], parallel: int, logs: Path) -> None:
    """Run `dcur learn` launches, `parallel` at a time; each uses its own topic prefix."""
    import subprocess
    import sys

    from dcur_ros.launch.environment import ros_environment

    logs.mkdir(parents=True, exist_ok=True)
    pending = list(jobs)
    running: list[tuple[str, subprocess.Popen, float]] = []
    failed: list[str] = []
    try:
        while pending or running:
            while pending and len(running) < max(1, parallel):
                name, _, argv = pending.pop(0)
                with open(logs / f"student_{name}.log", "w") as log:
                    process = subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", *argv],
                                               stdout=log, stderr=subprocess.STDOUT, env=ros_environment())
                running.append((name, process, time.monotonic()))
                print(f"[demo]   started student {name}", flush=True)
            for entry in list(running):
                name, process, started = entry
                if process.poll() is None:
                    continue
                running.remove(entry)
                status = "done" if process.returncode == 0 else f"FAILED (exit {process.returncode})"
                print(f"[demo]   student {name} {status} in {time.monotonic() - started:.0f} s", flush=True)
                if process.returncode != 0:
                    failed.append(name)
            time.sleep(0.2)
    finally:
        for _, process, _ in running:
            process.terminate()
            process.wait()
    if failed:
        raise DcurError(f"students failed: {', '.join(failed)}; see {logs}")


def cmd_demo(args: argparse.Namespace) -> int:
    from dcur_ros.cli.report import write_report
    from dcur_ros.cli.train import cmd_teach
    from dcur_ros.curriculum import Curriculum

    curricula = [Curriculum.parse(spec) for spec in args.curricula]
    if args.out.exists():
        if not (args.out / "DEMO").exists():
            raise DcurError(f"{args.out} exists and is not a demo output directory")
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    (args.out / "DEMO").write_text("written by dcur demo; safe to delete\n")
    overrides = [*DEMO_SETTINGS, *args.overrides]
    mode = "in-process" if args.in_process else "over ROS"
    start = time.monotonic()
    n_students = len(curricula) * len(args.seeds)
    print(f"[demo] 1/3 teacher: TD3 on {args.env}, {args.teacher_epochs} epochs x "
          f"{args.steps_per_epoch} steps, {mode}", flush=True)
    teacher_dir = args.out / "teacher"
    cmd_teach(_namespace(
        in_process=args.in_process, env=args.env, algo="td3", epochs=args.teacher_epochs,
        seed=args.teacher_seed, out=teacher_dir, steps_per_epoch=args.steps_per_epoch,
        overrides=overrides, overwrite=False))
    print(f"[demo] 2/3 students: {n_students} TD3 students ({', '.join(c.spec for c in curricula)}; "
          f"seeds {', '.join(map(str, args.seeds))}), offline, {mode}, {args.jobs} at a time", flush=True)
    jobs = []
    for curriculum in curricula:
        for seed in args.seeds:
            name = f"{curriculum.spec.replace(':', '_').replace('=', '')}_s{seed}"
            run_dir = args.out / "students" / name
            argv = ["learn", "--bag", str(teacher_dir), "--algo", "td3", "--curriculum", curriculum.spec,
                    "--epochs", str(args.student_epochs), "--seed", str(seed), "--out", str(run_dir),
                    "--steps-per-epoch", str(args.steps_per_epoch),
                    "--prefix", f"/dcur/demo/{name.replace('.', '_')}"]
            if args.in_process:
                argv.append("--in-process")
            for override in overrides:
                argv += ["--set", override]
            jobs.append((name, run_dir, argv))
    run_students(jobs, args.jobs, args.out / "logs")
    student_dirs = [run_dir for _, run_dir, _ in jobs]
    print("[demo] 3/3 report", flush=True)
    table = write_report(student_dirs, teacher_dir, args.out,
                         smooth=min(20, max(1, args.student_epochs // 3)),
                         title=f"TD3 students on {args.env} ({mode})")
    print()
    print(table)
    print()
    print(f"[demo] done in {time.monotonic() - start:.0f} s")
    print(f"[demo] teacher bag: {teacher_dir / 'bag'}")
    print(f"[demo] table: {args.out / 'table.md'}; curves: {args.out / 'learning_curves.png'}")
    return 0

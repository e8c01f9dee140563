"""Benchmark: a teacher with a live cohort beside it, against the same teacher and then the same cohort.

Live: `dcur teach --students CURRICULA --student-seeds SEEDS` (docs/live.md), one command, the
cohort following the teacher over ROS. Sequential: `dcur teach` and then `dcur learn --bag` of
the same cohort (over ROS too), on the finished bag. Both give the same students, to the bit
(the benchmark checks every member's progress.csv but wall_time); what differs is the wall time
until the last student is done. Repeats alternate which side goes first, since the machine is
shared. It prints each side's wall time and their ratio, sequential / live (> 1: live is faster).

    .venv/bin/python benchmarks/bench_live.py [--env Hopper-v5] [--epochs 3] [--steps-per-epoch 2000] \\
        [--curricula scale:c=1.0,add:p=800K,f=0] [--seeds 90] [--repeats 2]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
from pathlib import Path

from benchkit import bench_environment, comparable_rows, run_dcur

MEASURES = "wall time of a teacher then its cohort / the teacher with the cohort live beside it"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--steps-per-epoch", type=int, default=2000)
    parser.add_argument("--curricula", default="scale:c=1.0,add:p=800K,f=0")
    parser.add_argument("--seeds", default="90")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--set", action="append", default=["update_after=500", "start_steps=1000"],
                        metavar="KEY=VALUE", help="hyperparameters of teacher and students (repeatable)")
    args = parser.parse_args()

    env = bench_environment()
    common = ["--epochs", str(args.epochs), "--steps-per-epoch", str(args.steps_per_epoch),
              "--no-tensorboard", *[item for kv in args.set for item in ("--set", kv)]]
    teach = ["--env", args.env, "--seed", "40", *common]
    students = ["--students", args.curricula, "--student-seeds", args.seeds]
    print(f"{MEASURES}\n{args.env}, {args.epochs} epochs of {args.steps_per_epoch} steps; students "
          f"{args.curricula}, seeds {args.seeds}; {args.repeats} repeats")
    ratios = []
    with tempfile.TemporaryDirectory(prefix="bench_live_") as tmp:
        work = Path(tmp)
        for repeat in range(args.repeats):
            live, sequential = work / f"live_{repeat}", work / f"seq_{repeat}"
            order = ["live", "sequential"] if repeat % 2 == 0 else ["sequential", "live"]
            walls = {}
            for side in order:
                if side == "live":
                    walls[side] = run_dcur("teach", [*teach, *students], live, env)
                else:
                    walls[side] = run_dcur("teach", teach, sequential / "teacher", env)
                    walls[side] += run_dcur("learn", ["--bag", str(sequential / "teacher"), *common,
                                                      "--curriculum", args.curricula, "--seeds", args.seeds],
                                            sequential / "students", env)
            members = sorted(p.name for p in (live / "students").iterdir() if (p / "progress.csv").is_file())
            identical = all(comparable_rows(live / "students" / m)
                            == comparable_rows(sequential / "students" / m) for m in members)
            ratio = walls["sequential"] / walls["live"]
            ratios.append(ratio)
            print(f"repeat {repeat} ({' first, '.join(order)} second): sequential "
                  f"{walls['sequential']:.1f} s, live {walls['live']:.1f} s, ratio {ratio:.2f}; "
                  f"{len(members)} students identical: {identical}")
            shutil.rmtree(live)
            shutil.rmtree(sequential)
    print(f"median ratio sequential / live: {statistics.median(ratios):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""`dcur sweep EXPERIMENT.toml`: run an experiment's grid, N runs at a time, resumably."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from dcur_ros.errors import DcurError
from dcur_ros.experiment import Experiment
from dcur_ros.launch.dry_run import plan_table
from dcur_ros.launch.ray_engine import RayEngine
from dcur_ros.launch.sweep import run_sweep, summarize


def add_sweep_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "sweep", help="expand an experiment file into runs and run them (resumable)",
        description="Expand EXPERIMENT.toml (teachers and student blocks; see dcur_ros/experiment.py and "
                    "experiments/) into runs and run them, teachers before their students, N at a time. "
                    "Re-running the same command skips finished runs and redoes unfinished ones.")
    parser.add_argument("experiment", type=Path, help="the experiment file (TOML)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output directory (default: runs/<experiment name>)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="runs at a time (default: the number of cores, %(default)s here)")
    parser.add_argument("--dry-run", action="store_true",
                        help="print the runs and their cost in gradient steps; run nothing")
    parser.add_argument("--engine", choices=("local", "ray"), default="local",
                        help="local: worker processes on this machine; ray: Ray tasks on a cluster")
    parser.add_argument("--address", default=None,
                        help="with --engine ray: the Ray cluster (default: a local Ray on loopback)")
    parser.add_argument("--no-cohorts", action="store_true",
                        help="train every student alone (default: students that differ only in curriculum "
                             "and seed train together as cohorts, with identical results); a cohort that "
                             "an earlier attempt interrupted still resumes as the cohort it was")
    parser.add_argument("--max-cohort", type=int, default=20, metavar="N",
                        help="students per cohort at most (default %(default)s)")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda", "auto"),
                        help="where cohorts keep their networks (default %(default)s)")
    parser.add_argument("--max-retries", type=int, default=3,
                        help="with --engine ray: attempts after a Ray worker dies (default %(default)s)")
    parser.set_defaults(func=cmd_sweep)
    return parser


def cmd_sweep(args: argparse.Namespace) -> int:
    if args.jobs < 1:
        raise DcurError(f"--jobs must be at least 1, got {args.jobs}")
    if args.max_cohort < 1:
        raise DcurError(f"--max-cohort must be at least 1, got {args.max_cohort}")
    experiment = Experiment.load(args.experiment, args.out)
    grouping = {"cohorts": not args.no_cohorts, "max_cohort": args.max_cohort}
    if args.dry_run:
        print(plan_table(experiment, args.jobs, **grouping))
        return 0
    if args.engine == "ray":
        result = RayEngine(experiment, address=args.address, max_retries=args.max_retries,
                           num_cpus=args.jobs, device=args.device, **grouping).run()
    else:
        result = run_sweep(experiment, args.jobs, device=args.device, **grouping)
    print(summarize(experiment, result))
    if result.interrupted:
        return 130
    return 0 if result.ok else 1

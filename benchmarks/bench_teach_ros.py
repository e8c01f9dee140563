"""Benchmark: `dcur teach` over ROS (simulator, teacher, logger processes) against `--in-process`.

Both runs get the same seed, env and hyperparameters (SpinningUp defaults unless
`--set` says otherwise). Rates come from each run's progress.csv: env_steps and
gradient_steps over wall_time, which the teacher loop measures from its first reset,
so process start-up, imports, model building and service discovery are left out
(the total wall time of each command is printed too). Evaluation (test episodes
through the simulator's eval service over ROS) is inside wall_time for both.

Over ROS the teacher hands the simulator one segment (the steps between two updates) per
`sim/act` call (`dcur_ros.acting`); `--step-by-step` measures one `sim/step` call per step
instead (what a driver without `sim/act` gets).

Scenarios (one epoch of --steps-per-epoch each, default 4000):
  random  the defaults: start_steps 10000, so every step of the first epoch is a uniform
          random action; 3000 gradient updates (update_after 1000, update_every 50)
  policy  `--set start_steps=1000`: steps 1000.. act with the policy (TD3 + noise)

The two bags' transitions must be identical (dcur_ros.bag.reader.load_transitions),
and so must the progress rows (without wall_time). Runs alternate ROS-first and
in-process-first over --repeats, since the machine is shared; the ratio printed is
ROS rate / in-process rate from the same repeat.

    .venv/bin/python benchmarks/bench_teach_ros.py [--scenarios random policy] [--repeats 2] \
        [--env Hopper-v5] [--epochs 1] [--steps-per-epoch 4000] [--seed 0] [--set KEY=VALUE ...] \
        [--step-by-step]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from benchkit import (
    bench_environment,
    comparable_rows,
    epoch_walls,
    print_summary,
    print_table_row,
    run_side_by_side,
)
from dcur_ros.bag.reader import load_transitions
from dcur_ros.results.runlog import read_progress

SCENARIOS = {
    "random": [],
    "policy": ["--set", "start_steps=1000"],
}
FIELDS = ("episode", "step", "observations", "actions", "rewards", "next_observations",
          "terminated", "truncated")
GOAL = 0.97
"""Issue 11: the teacher over ROS at 0.97 of in-process or better, in both scenarios."""
MEASURES = "a teacher's steps/s over ROS / in-process, Hopper-v5 defaults"
SCENARIO_NAMES = {"random": "random actions", "policy": "policy acting"}


def rates(out: Path) -> dict[str, float]:
    rows = read_progress(out)
    last = rows[-1]
    wall = float(last["wall_time"])
    return {"wall": wall, "env_steps": last["env_steps"], "grads": last["gradient_steps"],
            "env_s": last["env_steps"] / wall, "grad_s": last["gradient_steps"] / wall,
            "epoch_walls": epoch_walls(rows)}


def same_data(ros_out: Path, local_out: Path) -> tuple[bool, int, str]:
    ros_bag, local_bag = load_transitions(ros_out / "bag"), load_transitions(local_out / "bag")
    if (len(ros_bag), ros_bag.first_index) != (len(local_bag), local_bag.first_index):
        return False, len(ros_bag), f"lengths {len(ros_bag)} != {len(local_bag)}"
    for name in FIELDS:
        if not np.array_equal(getattr(ros_bag, name), getattr(local_bag, name)):
            return False, len(ros_bag), f"field {name} differs"
    ros_rows, local_rows = comparable_rows(ros_out), comparable_rows(local_out)
    if ros_rows != local_rows:
        diffs = [f"epoch {a.get('epoch')} {k}: {a.get(k)} vs {b.get(k)}"
                 for a, b in zip(ros_rows, local_rows, strict=False) for k in a if a.get(k) != b.get(k)]
        return False, len(ros_bag), f"progress.csv rows differ ({'; '.join(diffs) or 'row counts'})"
    return True, len(ros_bag), "transitions and progress rows identical"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", choices=sorted(SCENARIOS), default=["random", "policy"])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--algo", default="td3", choices=("td3", "sac"))
    parser.add_argument("--epochs", type=int, default=1)
    parser.add_argument("--steps-per-epoch", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE",
                        help="extra hyperparameter overrides for both runs")
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs under this directory")
    parser.add_argument("--step-by-step", action="store_true",
                        help="the ROS runs make one sim/step call per step, not one sim/act per segment")
    args = parser.parse_args()

    env = bench_environment()
    domain = env["ROS_DOMAIN_ID"]
    prefix = f"/bench_teach_{os.getpid()}"
    work = Path(tempfile.mkdtemp(prefix="bench_teach_")) if args.keep is None else args.keep
    work.mkdir(parents=True, exist_ok=True)
    print(f"{args.env} {args.algo}, {args.epochs} epoch(s) x {args.steps_per_epoch} steps, seed {args.seed}, "
          f"ROS_DOMAIN_ID {domain}, {os.cpu_count()} CPUs; rates from progress.csv (wall_time from the "
          f"teacher loop's start: no process start-up); ratio = ROS / in-process; ROS steps: "
          f"{'a sim/step call per step' if args.step_by_step else 'a sim/act call per segment'}", flush=True)
    all_ok = True
    summary: list[tuple[str, float]] = []
    repeat_ratios: dict[str, list[float]] = {}
    try:
        for scenario in args.scenarios:
            base = ["--env", args.env, "--algo", args.algo, "--epochs", str(args.epochs),
                    "--steps-per-epoch", str(args.steps_per_epoch), "--seed", str(args.seed),
                    *SCENARIOS[scenario], *[x for o in args.overrides for x in ("--set", o)]]
            print(f"\nscenario {scenario}: dcur teach {' '.join(base)}", flush=True)
            ratios = []
            for rep in range(args.repeats):
                stepping = ["--step-by-step"] if args.step_by_step else []
                runs = run_side_by_side("teach", [*base, *stepping, "--namespace", prefix],
                                        ["--in-process", *base], work, scenario, rep, env)
                ros_out, local_out, totals = runs.ros_out, runs.local_out, runs.command_s
                ros, local = rates(ros_out), rates(local_out)
                ok, n, verdict = same_data(ros_out, local_out)
                all_ok &= ok
                ratio = ros["env_s"] / local["env_s"]
                ratios.append(ratio)
                print(f"  repeat {rep + 1} ({runs.ran()}):")
                for name, r, label in (("ROS", ros, "ros"), ("in-process", local, "local")):
                    epochs = " ".join(f"{w:.1f}" for w in r["epoch_walls"])
                    print(f"    {name:<10}: {r['env_s']:7.1f} env steps/s {r['grad_s']:7.1f} grad steps/s "
                          f"({r['env_steps']} steps, {r['grads']} updates in {r['wall']:.1f} s; "
                          f"per-epoch s: {epochs}; command {totals[label]:.1f} s)")
                print(f"    ratio ROS / in-process: env steps/s {ratio:.3f}, grad steps/s "
                      f"{ros['grad_s'] / local['grad_s']:.3f}  (goal >= {GOAL})")
                print(f"    bags: {n} transitions each; {verdict}: {'OK' if ok else 'MISMATCH'}", flush=True)
            summary.append((scenario, float(np.median(ratios))))
            repeat_ratios[scenario] = ratios
        print_summary(summary, GOAL, all_ok, "data")
        print_table_row("bench_teach_ros", MEASURES,
                        "; ".join(f"{SCENARIO_NAMES[s]} {np.median(r):.3f} "
                                  f"(repeats {min(r):.2f}-{max(r):.2f})" for s, r in repeat_ratios.items())
                        + f"; {args.env} {args.algo}; data " + ("identical" if all_ok else "MISMATCH"))
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: `dcur learn` over ROS (player, student, simulator processes) against `--in-process`.

The teacher bag is N transitions of Hopper-v5 under uniform random actions (real
physics, episodes written too, provenance env_id Hopper-v5 with its dims), made
once with `dcur_ros.bag.writer.BagWriter` and cached under bags/. Both runs use the
default student hyperparameters (TD3, 256x256, batch 100, update_after 1000,
update_every 50, 10 test episodes per epoch) and the same seed.

Rates come from each run's progress.csv: gradient_steps over wall_time, which the
student loop measures from just before its first curriculum window, so process
start-up, bag loading, player discovery and model building are left out (the total
wall time of each command is printed too). Evaluation (10 test episodes per epoch, on a
local copy of the student simulator's test environment over ROS) is inside wall_time
for both.

Per epoch it prints each run's wall-time delta and their difference; per ROS run, how
long the student waited for the player's windows (the student node's log line), the
part of the difference that window gating costs. The rest is the other processes'
share of the CPUs, and the machine's noise.

    .venv/bin/python benchmarks/bench_learn_ros.py [--curricula scale:c=1.1 all] [--repeats 2] \
        [--epochs 2] [--steps-per-epoch 4000] [--n 50000] [--seed 90] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchkit import (
    ROOT,
    bench_environment,
    comparable_rows,
    epoch_walls,
    print_summary,
    print_table_row,
    run_side_by_side,
)
from dcur_ros.bag.writer import BagWriter
from dcur_ros.results.runlog import read_progress
from dcur_ros.sim import Simulator
from dcur_ros.transitions import EpisodeResult

ENV_ID = "Hopper-v5"
GOAL = 0.99
"""Issue 11: the student over ROS at 0.99 of in-process or better, for scale:c=1.1 and all."""
MEASURES = "a student's gradient steps/s over ROS / in-process"


def write_random_bag(path: Path, n: int, seed: int = 0) -> None:
    """n Hopper-v5 transitions under uniform random actions, with their episodes."""
    sim = Simulator(ENV_ID, seed)
    spec = sim.spec
    rng = np.random.default_rng(seed)
    low, high = np.asarray(spec.action_low), np.asarray(spec.action_high)
    provenance = {
        "dcur.env_id": ENV_ID, "dcur.observation_dim": spec.observation_dim,
        "dcur.action_dim": spec.action_dim, "dcur.action_low": list(spec.action_low),
        "dcur.action_high": list(spec.action_high), "dcur.seed": seed, "dcur.algo": "random",
        "dcur.producer": "bench_learn_ros",
    }
    try:
        with BagWriter(path, provenance, overwrite=True) as writer:
            sim.reset()
            ep_ret, first = 0.0, 0
            for _ in range(n):
                t = sim.step(rng.uniform(low, high))
                writer.write_transition(t)
                ep_ret += t.reward
                if t.done:
                    writer.write_episode(EpisodeResult(
                        episode=t.episode, episode_return=ep_ret, length=t.index + 1 - first,
                        first_index=first, end_index=t.index + 1, terminated=t.terminated,
                        truncated=t.truncated, wall_time=0.0))
                    sim.reset()
                    ep_ret, first = 0.0, t.index + 1
    finally:
        sim.close()


WAITED = re.compile(r"waited ([0-9.]+) s in all for the player's windows of ([0-9]+) refresh steps")


def student_wait(out: Path) -> str:
    """What the ROS run's student node logged of its waiting for the player."""
    log = out / "logs" / "student.log"
    found = WAITED.findall(log.read_text()) if log.is_file() else []
    if not found:
        return "no wait logged"
    seconds, steps = found[-1]
    return f"the student waited {float(seconds):.2f} s for the player's windows of {steps} refresh steps"


def summary(out: Path) -> dict:
    rows = read_progress(out)
    wall = float(rows[-1]["wall_time"])
    test_steps: dict[int, int] = {}
    with open(out / "test_returns.csv") as f:
        for row in csv.DictReader(f):
            test_steps[int(row["epoch"])] = test_steps.get(int(row["epoch"]), 0) + int(row["length"])
    last = rows[-1]
    return {"wall": wall, "grads": last["gradient_steps"], "grad_s": last["gradient_steps"] / wall,
            "deltas": epoch_walls(rows),
            "grads_per_epoch": [b["gradient_steps"] - a for a, b in
                                zip([0, *[r["gradient_steps"] for r in rows[:-1]]], rows, strict=True)],
            "test_steps": [test_steps.get(int(r["epoch"]), 0) for r in rows],
            "rows": comparable_rows(out)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--curricula", nargs="+", default=["scale:c=1.1", "all"])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--algo", default="td3", choices=("td3", "sac", "bcq"))
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--steps-per-epoch", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=90)
    parser.add_argument("--n", type=int, default=50_000, help="transitions in the random teacher bag")
    parser.add_argument("--bag", type=Path, default=None, help="default: bags/bench_learn_hopper_<n>")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs under this directory")
    args = parser.parse_args()

    bag = args.bag or ROOT / "bags" / f"bench_learn_hopper_{args.n}"
    if not (bag / "metadata.yaml").is_file():
        start = time.perf_counter()
        write_random_bag(bag, args.n)
        print(f"wrote {bag} ({args.n} random-action {ENV_ID} transitions) in "
              f"{time.perf_counter() - start:.1f} s", flush=True)

    env = bench_environment()
    domain = env["ROS_DOMAIN_ID"]
    prefix = f"/bench_learn_{os.getpid()}"
    work = Path(tempfile.mkdtemp(prefix="bench_learn_")) if args.keep is None else args.keep
    work.mkdir(parents=True, exist_ok=True)

    print(f"{ENV_ID} student {args.algo}, bag {bag.name}, {args.epochs} epoch(s) x {args.steps_per_epoch} "
          f"steps, seed {args.seed}, ROS_DOMAIN_ID {domain}, {os.cpu_count()} CPUs; rates from progress.csv "
          f"(wall_time from the student loop's start: no process start-up); ratio = ROS / in-process")
    all_same = True
    results: list[tuple[str, float]] = []
    repeat_ratios: dict[str, list[float]] = {}
    try:
        for curriculum in args.curricula:
            base = ["--bag", str(bag), "--algo", args.algo, "--curriculum", curriculum,
                    "--epochs", str(args.epochs), "--steps-per-epoch", str(args.steps_per_epoch),
                    "--seed", str(args.seed), *[x for o in args.overrides for x in ("--set", o)]]
            print(f"\ncurriculum {curriculum}: dcur learn {' '.join(base)}", flush=True)
            ratios = []
            for rep in range(args.repeats):
                safe = curriculum.replace(":", "_").replace("=", "").replace(",", "_")
                runs = run_side_by_side("learn", [*base, "--namespace", prefix], [*base, "--in-process"],
                                        work, safe, rep, env)
                ros_out, totals = runs.ros_out, runs.command_s
                ros, local = summary(ros_out), summary(runs.local_out)
                same = ros["rows"] == local["rows"]
                all_same &= same
                ratio = ros["grad_s"] / local["grad_s"]
                ratios.append(ratio)
                print(f"  repeat {rep + 1} ({runs.ran()}):")
                for name, r, label in (("ROS", ros, "ros"), ("in-process", local, "local")):
                    print(f"    {name:<10}: {r['grad_s']:7.1f} grad steps/s ({r['grads']} updates in "
                          f"{r['wall']:.1f} s; command {totals[label]:.1f} s)")
                print(f"    ratio ROS / in-process: {ratio:.3f}  (goal >= {GOAL})")
                print(f"    over ROS, {student_wait(ros_out)}")
                print("    per epoch: grads, test steps, wall ROS / in-process, difference")
                for e, (g, ts, dr, dl) in enumerate(zip(ros["grads_per_epoch"], ros["test_steps"],
                                                        ros["deltas"], local["deltas"], strict=True)):
                    print(f"      epoch {e + 1}: {g:5d} grads, {ts:5d} test steps, {dr:6.2f} / {dl:6.2f} s, "
                          f"diff {dr - dl:+6.2f} s")
                print(f"    progress rows (without wall_time) identical: {same}", flush=True)
            results.append((curriculum, float(np.median(ratios))))
            repeat_ratios[curriculum] = ratios
        print_summary(results, GOAL, all_same, "progress")
        print_table_row("bench_learn_ros", MEASURES,
                        ", ".join(f"`{c}` " + " and ".join(f"{r:.3f}" for r in ratios)
                                  for c, ratios in repeat_ratios.items())
                        + f" ({args.algo}, {args.epochs} x {args.steps_per_epoch} steps; progress rows "
                        + ("identical)" if all_same else "DIFFERENT)"))
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0 if all_same else 1


if __name__ == "__main__":
    sys.exit(main())

"""Student cohorts against single runs: aggregate gradient updates per second, on one thread.

For each cohort size M (default 1, 5, 10, 20) this times M single students (agents of one
member) trained one after another, each doing what a single run (a cohort of one) does per
gradient step (its curriculum window, a minibatch from `MixedSampler`, `agent.update`),
against one cohort of the same M members doing the same steps together (`CohortSampler`,
one `update` of the agent of M members). Same teacher data (Hopper-sized random
transitions), same seeds and curricula, SpinningUp's TD3 by default (256x256 networks,
batch 100), torch on one thread.
Test episodes are left out: only the training step is timed.

Rounds interleave all sizes and both kinds, so a machine loaded by other work slows both
alike; the ratio is each round's single-run time over its cohort time, median over
rounds. Times are this process's CPU time (`time.process_time`, what the work itself
cost even when other processes take turns on the core); wall-clock ratios are printed too.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_cohort.py [--algo td3] [--sizes 1,5,10,20]
        [--rounds 5] [--steps 20]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchkit import print_table_row  # noqa: E402
from dcur_ros.algos import make_agent  # noqa: E402
from dcur_ros.algos.agent import one_member  # noqa: E402
from dcur_ros.buffers import MixedSampler, TeacherData  # noqa: E402
from dcur_ros.cohort.data import CohortSampler, InProcessCohortData  # noqa: E402
from dcur_ros.config import default_algo_config  # noqa: E402
from dcur_ros.curriculum import Curriculum, CurriculumSchedule  # noqa: E402
from dcur_ros.transitions import EnvSpec, random_arrays  # noqa: E402

OBS, ACT, N, START = 11, 3, 100_000, 1000  # Hopper's dims; the student clock starts at update_after
CURRICULA = ("all", "scale:c=1.1")
MEASURES = "aggregate updates/s of a cohort / the same single runs one after another, 1 thread"


class Singles:
    """M single students, trained one after another."""

    def __init__(self, algo: str, spec: EnvSpec, teacher: TeacherData, seeds: list[int]) -> None:
        self.agents = [make_agent(algo, spec, None, [seed]) for seed in seeds]
        self.samplers = [MixedSampler(teacher, None, np.random.default_rng(seed)) for seed in seeds]
        self.schedules = [CurriculumSchedule(Curriculum.parse(CURRICULA[i % 2]), teacher.n, START, 50)
                          for i in range(len(seeds))]

    def train(self, t0: int, steps: int) -> None:
        for agent, sampler, schedule in zip(self.agents, self.samplers, self.schedules, strict=True):
            for t in range(t0, t0 + steps):
                batch, _ = sampler.sample(agent.batch_size, *schedule.window_at(t))
                agent.update(one_member(batch), t)


class Cohort:
    """The same M students as one cohort."""

    def __init__(self, algo: str, spec: EnvSpec, teacher: TeacherData, seeds: list[int]) -> None:
        self.agent = make_agent(algo, spec, None, seeds, "cpu")
        schedules = [CurriculumSchedule(Curriculum.parse(CURRICULA[i % 2]), teacher.n, START, 50)
                     for i in range(len(seeds))]
        self.data = InProcessCohortData(teacher, schedules)
        self.sampler = CohortSampler(teacher, [None] * len(seeds), [np.random.default_rng(s) for s in seeds],
                                     self.agent.batch_size, self.agent.device)

    def train(self, t0: int, steps: int) -> None:
        for t in range(t0, t0 + steps):
            self.agent.update(self.sampler.upload(self.sampler.draw(self.data.windows(t))), t)


def timed(fn, *args) -> tuple[float, float]:
    cpu, wall = time.process_time(), time.perf_counter()
    fn(*args)
    return time.process_time() - cpu, time.perf_counter() - wall


def cohort_figures(algo: str, medians: dict[int, tuple[float, float, float]]) -> str:
    """"TD3: 1.32x at 5 and 1.32x at 20 members (single runs 200 updates/s, cohorts 264 and 246)", from
    each size's (single runs' updates/s, cohort's updates/s, CPU-time ratio)."""
    shown = [m for m in medians if m > 1] or list(medians)
    single = statistics.median(medians[m][0] for m in medians)
    return (f"{algo.upper()}: " + " and ".join(f"{medians[m][2]:.2f}x at {m}" for m in shown)
            + f" members (single runs {single:.0f} updates/s, cohorts "
            + " and ".join(f"{medians[m][1]:.0f}" for m in shown) + ")")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="td3", choices=("td3", "sac", "bcq"))
    parser.add_argument("--sizes", default="1,5,10,20", help="cohort sizes, comma-separated")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20, help="gradient steps per member per round")
    args = parser.parse_args()
    torch.set_num_threads(1)
    sizes = [int(s) for s in args.sizes.split(",")]
    spec = EnvSpec("Hopper-like", OBS, ACT, (-1.0,) * ACT, (1.0,) * ACT, 1000)
    teacher = TeacherData.from_arrays(random_arrays(N, OBS, ACT, seed=0, episode_length=1000))
    runs = {m: (Singles(args.algo, spec, teacher, list(range(90, 90 + m))),
                Cohort(args.algo, spec, teacher, list(range(90, 90 + m)))) for m in sizes}
    cfg = default_algo_config(args.algo)
    sizes_text = getattr(cfg, "hidden_sizes", None) or getattr(cfg, "critic_hidden_sizes", None)
    print(f"{args.algo} (hidden {sizes_text}, batch {cfg.batch_size}), obs {OBS}, act {ACT}, 1 torch thread, "
          f"{args.rounds} rounds of {args.steps} steps per member (+1 warm-up round)")
    results: dict[int, list[tuple[float, float, float, float]]] = {m: [] for m in sizes}
    t = 50_000  # mid-run: C_scale(t; 1.1)'s window covers most of the data
    for round_ in range(args.rounds + 1):
        for m in sizes:
            singles, cohort = runs[m]
            s_cpu, s_wall = timed(singles.train, t, args.steps)
            c_cpu, c_wall = timed(cohort.train, t, args.steps)
            if round_ > 0:
                results[m].append((s_cpu, s_wall, c_cpu, c_wall))
        t += args.steps
    print(f"{'members':>7}  {'single runs, upd/s':>18}  {'cohort, upd/s':>13}  {'ratio (CPU time)':>16}  "
          f"{'ratio (wall)':>12}")
    medians = {}
    for m in sizes:
        updates = m * args.steps
        rows = results[m]
        single = statistics.median(updates / r[0] for r in rows)
        cohort = statistics.median(updates / r[2] for r in rows)
        ratio = statistics.median(r[0] / r[2] for r in rows)
        wall = statistics.median(r[1] / r[3] for r in rows)
        print(f"{m:>7}  {single:>18.0f}  {cohort:>13.0f}  {ratio:>15.2f}x  {wall:>11.2f}x")
        medians[m] = (single, cohort, ratio)
    print_table_row("bench_cohort", MEASURES, cohort_figures(args.algo, medians))


if __name__ == "__main__":
    main()

"""Benchmark: gradient updates with subnormal numbers kept against flushed to zero.

Two agents start from the same seed and train on the same minibatches, drawn from one
buffer of random-action transitions of the environment; one computes with subnormals
kept (IEEE, torch's default), the other with them flushed to zero, which is how every
run of dcur_ros computes (`dcur_ros.algos.numerics`). They take turns, a round of
`--updates` each, in one process, the order alternating every round; each round prints
both rates, their ratio, and how many of the kept agent's Adam moments are subnormal.
Subnormals appear as units of the networks go inactive, so the first rounds differ little.

    .venv/bin/python benchmarks/bench_subnormals.py [--algo td3] [--env Hopper-v5] \
        [--updates 500] [--rounds 6] [--transitions 5000]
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
from dcur_ros.algos.nets import MemberAdam  # noqa: E402
from dcur_ros.buffers import ReplayBuffer  # noqa: E402
from dcur_ros.sim import Simulator  # noqa: E402

SMALLEST_NORMAL = torch.finfo(torch.float32).tiny
MEASURES = "TD3 updates/s, subnormals flushed to zero against kept, Hopper-v5 data"


def random_buffer(env_id: str, transitions: int, seed: int) -> ReplayBuffer:
    env = Simulator(env_id, seed, None, True)
    spec = env.spec
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer(spec.observation_dim, spec.action_dim, transitions)
    env.reset()
    for _ in range(transitions):
        t = env.step(rng.uniform(spec.action_low, spec.action_high))
        buffer.add(t.observation, t.action, t.reward, t.next_observation, t.terminated)
        if t.done:
            env.reset()
    env.close()
    return buffer


def subnormal_moments(agent) -> tuple[int, int]:
    """(subnormal, all) entries of the agent's optimizers' state tensors."""
    subnormal = total = 0
    for optimizer in vars(agent).values():
        if not isinstance(optimizer, torch.optim.Optimizer | MemberAdam):
            continue
        for state in optimizer.state.values():
            for value in state.values():
                if torch.is_tensor(value) and value.is_floating_point() and value.numel() > 1:
                    subnormal += int(((value != 0) & (value.abs() < SMALLEST_NORMAL)).sum())
                    total += value.numel()
    return subnormal, total


def timed_updates(agent, buffer: ReplayBuffer, rng: np.random.Generator, updates: int, first: int,
                  flush: bool) -> float:
    """Updates per second over `updates` updates, with subnormals flushed or kept."""
    torch.set_flush_denormal(flush)
    start = time.perf_counter()
    for j in range(first, first + updates):
        agent.update(one_member(buffer.sample(agent.batch_size, rng)), j % 50)
    return updates / (time.perf_counter() - start)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="td3", choices=("td3", "sac", "bcq"))
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--updates", type=int, default=500)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--transitions", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.set_num_threads(1)
    buffer = random_buffer(args.env, args.transitions, args.seed)
    spec = Simulator(args.env, args.seed, None, True).spec
    agents = {flush: make_agent(args.algo, spec, None, [args.seed]) for flush in (False, True)}
    rngs = {flush: np.random.default_rng(args.seed) for flush in (False, True)}
    print(f"{args.env} {args.algo}, torch {torch.__version__}, 1 thread, {args.transitions} random-action "
          f"transitions, {args.rounds} rounds x {args.updates} updates per agent; ratio = flushed / kept")
    ratios = []
    for round_index in range(args.rounds):
        order = (False, True) if round_index % 2 == 0 else (True, False)
        rates = {flush: timed_updates(agents[flush], buffer, rngs[flush], args.updates,
                                      round_index * args.updates, flush) for flush in order}
        torch.set_flush_denormal(False)
        subnormal, total = subnormal_moments(agents[False])
        ratio = rates[True] / rates[False]
        ratios.append(ratio)
        done = (round_index + 1) * args.updates
        print(f"  after {done:5d} updates: kept {rates[False]:6.1f}/s, flushed {rates[True]:6.1f}/s, ratio "
              f"{ratio:.2f}; kept agent: {subnormal} of {total} optimizer state entries subnormal",
              flush=True)
    print(f"median ratio flushed / kept: {statistics.median(ratios):.2f} "
          f"(last half of the rounds: {statistics.median(ratios[len(ratios) // 2:]):.2f})")
    print_table_row("bench_subnormals", MEASURES,
                    f"flushed / kept: median {statistics.median(ratios):.2f} over {args.rounds} rounds of "
                    f"{args.updates} updates ({args.algo}, {args.env}; last half of the rounds: "
                    f"{statistics.median(ratios[len(ratios) // 2:]):.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

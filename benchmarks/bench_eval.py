"""Wall time of a teacher with inline against concurrent evaluation (dcur_ros.evaluation.scheduler).

The same small but real Hopper-v5 TD3 teacher (one torch thread) runs twice in this
process, once with its test episodes inline at each epoch's end and once on the
evaluator's thread beside the next epoch's training; the ratio is concurrent / inline
(below 1: concurrent is faster). The two runs must also agree on every test return.
Concurrency can only help with a free core: on a machine whose cores are busy the
ratio is about 1 or above.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_eval.py [--epochs 3] [--steps-per-epoch 1000]
"""

from __future__ import annotations

import argparse
import time

from benchkit import print_table_row
from dcur_ros.algos import make_agent
from dcur_ros.config import build_config
from dcur_ros.evaluation.scheduler import usable_cores
from dcur_ros.sim import make_envs
from dcur_ros.teach import run_teacher

MEASURES = "a teacher's wall time with test episodes concurrent / inline"


def timed_teacher(evaluation: str, args: argparse.Namespace) -> tuple[float, list[tuple[float, ...]]]:
    """Seconds of one teacher run and its test returns per epoch."""
    config = build_config("td3", args.epochs, 0, args.steps_per_epoch,
                          [f"hidden_sizes={args.hidden}", "start_steps=1000", "update_after=500",
                           f"num_test_episodes={args.test_episodes}", "torch_threads=1"])
    env, test_env = make_envs("Hopper-v5", 0, config.train.max_ep_len)
    agent = make_agent("td3", env.spec, config.algo, [0])
    evaluations = []
    try:
        start = time.perf_counter()
        run_teacher(agent, config.train, env, test_env,
                    on_epoch=lambda _record, evaluation: evaluations.append(evaluation.episode_returns),
                    evaluation=evaluation)
        return time.perf_counter() - start, evaluations
    finally:
        env.close()
        test_env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--steps-per-epoch", type=int, default=1000)
    parser.add_argument("--hidden", default="256,256")
    parser.add_argument("--test-episodes", type=int, default=10)
    args = parser.parse_args()
    print(f"Hopper-v5 TD3 teacher, {args.epochs} x {args.steps_per_epoch} steps, hidden {args.hidden}, "
          f"{args.test_episodes} test episodes per epoch, 1 torch thread, {usable_cores()} usable cores")
    inline_s, inline_returns = timed_teacher("inline", args)
    concurrent_s, concurrent_returns = timed_teacher("concurrent", args)
    same = "identical" if inline_returns == concurrent_returns else "DIFFERENT"
    print(f"{'evaluation':<12}{'wall s':>10}")
    print(f"{'inline':<12}{inline_s:>10.2f}")
    print(f"{'concurrent':<12}{concurrent_s:>10.2f}")
    print(f"ratio concurrent / inline: {concurrent_s / inline_s:.3f}; test returns {same}")
    print_table_row("bench_eval", MEASURES,
                    f"{concurrent_s / inline_s:.2f} with {usable_cores()} usable cores (above 1: concurrent "
                    f"is slower; {inline_s:.1f} s inline); test returns {same}")


if __name__ == "__main__":
    main()

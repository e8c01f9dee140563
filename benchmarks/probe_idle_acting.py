"""Probe: what 50 steps of teacher acting cost right after work, and right after an idle pause.

Over ROS the simulator node acts a segment (`dcur_ros.acting.take_steps`, 50 steps with
the policy) after idling while the teacher updates; in-process the same steps follow the
updates at once. This probe runs that very function in one
process, with one agent and one environment, after three kinds of pause, interleaved:

  none   no pause: segments back to back
  sleep  time.sleep(--pause): the thread, and maybe its CPU, idle
  busy   a Python loop for --pause: the thread keeps its CPU busy

If `sleep` costs more than `busy` and `none`, the extra is what idling costs the next piece
of work on this machine (caches and clock), not anything the ROS path does.

    .venv/bin/python benchmarks/probe_idle_acting.py [--env Hopper-v5] [--rounds 3] [--segments 30] \
        [--pause 0.1]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchkit import print_table_row  # noqa: E402
from dcur_ros.acting import Segment, take_steps  # noqa: E402
from dcur_ros.algos import make_agent  # noqa: E402
from dcur_ros.algos.numerics import use_run_numerics  # noqa: E402
from dcur_ros.sim import Simulator  # noqa: E402

STEPS = 50


def pause(mode: str, seconds: float) -> None:
    if mode == "sleep":
        time.sleep(seconds)
    elif mode == "busy":
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            pass


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--segments", type=int, default=30, help="segments per mode and round")
    parser.add_argument("--pause", type=float, default=0.1, help="seconds of each pause")
    args = parser.parse_args()

    use_run_numerics(1)
    env = Simulator(args.env, 0, None, True)
    agent = make_agent("td3", env.spec, None, [0])
    rng = np.random.default_rng(0)
    observation, t, episode_length = env.reset(), 0, 0
    times: dict[str, list[float]] = {"none": [], "sleep": [], "busy": []}
    print(f"{args.env} TD3 actor (256x256), 1 thread: {STEPS} policy steps per segment, pauses of "
          f"{args.pause:g} s, {args.rounds} rounds x {args.segments} segments per mode")
    for round_index in range(args.rounds):
        for mode in times:
            spent = []
            for _ in range(args.segments):
                pause(mode, args.pause)
                segment = Segment(first_step=t, steps=STEPS, start_steps=0, episode_length=episode_length,
                                  max_episode_length=env.spec.max_episode_steps)
                start = time.perf_counter()
                result = take_steps(env, segment, observation, agent, rng)
                spent.append(time.perf_counter() - start)
                observation, episode_length = result.observation, result.episode_lengths[-1]
                t += STEPS
            times[mode].extend(spent)
            median_ms = statistics.median(spent) * 1e3
            print(f"  round {round_index + 1}, after {mode:<5}: median {median_ms:6.2f} ms per segment",
                  flush=True)
    medians = {mode: statistics.median(spent) for mode, spent in times.items()}
    print("medians over all rounds: " + ", ".join(f"{mode} {m * 1e3:.2f} ms" for mode, m in medians.items())
          + f"; sleep / none = {medians['sleep'] / medians['none']:.2f}, "
          f"busy / none = {medians['busy'] / medians['none']:.2f}")
    ms = " / ".join(f"{medians[mode] * 1e3:.1f}" for mode in ("none", "sleep", "busy"))
    print_table_row("probe_idle_acting",
                    f"one {STEPS}-step teacher segment after no pause / a {args.pause:g} s sleep / "
                    f"{args.pause:g} s busy",
                    f"{ms} ms (medians of {len(times['none'])}; sleep / none = "
                    f"{medians['sleep'] / medians['none']:.2f})")
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

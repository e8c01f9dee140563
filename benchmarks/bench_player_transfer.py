"""Benchmark: teacher data from a player node to a student's PlayerFeed, against in-process.

Writes (once, cached under bags/) a bag of N Hopper-sized random transitions
(observation_dim 11, action_dim 3), starts `dcur node player` on it in a separate
process, and in this process times a `PlayerFeed` from its first progress message to
holding all N transitions for curriculum `all` (target: 1M in under 15 s), next to the
in-process baseline `TeacherData.from_arrays` on the same arrays. Then, for
`scale:c=1.1`, it reports the time the student spends waiting on windows per 1000 steps.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_player_transfer.py [--n 1000000] \
        [--chunk-size 20000 50000 ...]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from benchkit import ROOT, bench_environment, print_table_row, write_synthetic_bag
from dcur_ros.bag import load_teacher_bag
from dcur_ros.buffers import TeacherData

if TYPE_CHECKING:
    from rclpy.executors import Executor
    from rclpy.node import Node

OBS, ACT = 11, 3
TARGET_S = 15.0
MEASURES = "a player node's transitions into a student's feed, against in-process"


START_STEP, REFRESH_EVERY = 1000, 50
"""The player's schedule, which its feed must share."""


def start_player(bag: Path, curriculum: str, chunk_size: int, env: dict[str, str]) -> subprocess.Popen:
    argv = [sys.executable, "-m", "dcur_ros.cli", "node", "player", "--bag", str(bag),
            "--curriculum", curriculum, "--start-step", str(START_STEP),
            "--refresh-every", str(REFRESH_EVERY),
            "--namespace", "/bench", "--chunk-size", str(chunk_size)]
    return subprocess.Popen(argv, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, start_new_session=True)


def stop_player(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(2)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def fresh_student(executor: Executor, old: Node | None) -> Node:
    """A new student node on `executor`, in place of `old`: each PlayerFeed gets a node of its own, since
    a closed feed's publishers stay on its node and the player takes a second writer for an intruder."""
    import rclpy

    if old is not None:
        executor.remove_node(old)
        old.destroy_node()
    node = rclpy.create_node("bench_student", namespace="/bench")
    executor.add_node(node)
    return node


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000)
    parser.add_argument("--chunk-size", type=int, nargs="+", default=[20_000],
                        help="transitions per message; several values are timed one after another")
    parser.add_argument("--scale-steps", type=int, default=5_000, help="student steps timed for scale:c=1.1")
    parser.add_argument("--bag", type=Path, default=None, help="default: bags/bench_player_hopper_<n>")
    args = parser.parse_args()

    bag = args.bag or ROOT / "bags" / f"bench_player_hopper_{args.n}"
    if not (bag / "metadata.yaml").is_file():
        start = time.perf_counter()
        write_synthetic_bag(bag, args.n, OBS, ACT)
        print(f"wrote {bag} ({args.n} transitions) in {time.perf_counter() - start:.1f} s")
    arrays = load_teacher_bag(bag).arrays

    start = time.perf_counter()
    baseline = TeacherData.from_arrays(arrays)
    in_process_s = time.perf_counter() - start

    env = bench_environment()
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                           "RMW_IMPLEMENTATION")})
    import rclpy
    from dcur_nodes.transport.feed import PlayerFeed
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init()
    executor = SingleThreadedExecutor()
    node = None
    try:
        lossless = True
        n = args.n
        transfer_s = []
        for chunk_size in args.chunk_size:
            player = start_player(bag, "all", chunk_size, env)
            node = fresh_student(executor, node)
            try:
                feed = PlayerFeed(node, executor, (OBS, ACT), startup_timeout_s=120, start_step=START_STEP,
                                  refresh_every=REFRESH_EVERY)
                start = time.perf_counter()
                low, high = feed.window(1000)
                ros_s = time.perf_counter() - start
                transfer_s.append(ros_s)
                feed.close()
            finally:
                stop_player(player)
            teacher = feed.teacher
            same = (teacher.size == n and (low, high) == (0, n)
                    and all(np.array_equal(getattr(teacher, c), getattr(baseline, c))
                            for c in ("obs_buf", "act_buf", "rew_buf", "obs2_buf", "done_buf")))
            lossless = lossless and same
            verdict = "ok" if ros_s * 1e6 / n < TARGET_S else "MISSED"
            print(f"curriculum all, N={n}, chunk {chunk_size}:")
            print(f"  player -> PlayerFeed  : {ros_s:7.3f} s {n / ros_s:12,.0f} transitions/s "
                  f"(target < {TARGET_S:g} s per 1M: {verdict})")
            print(f"  in-process from_arrays: {in_process_s:7.3f} s {n / in_process_s:12,.0f} transitions/s")
            print(f"  ratio ROS / in-process: {ros_s / in_process_s:7.1f}x   lossless: {same}")

        player = start_player(bag, "scale:c=1.1", args.chunk_size[0], env)
        node = fresh_student(executor, node)
        try:
            feed = PlayerFeed(node, executor, (OBS, ACT), startup_timeout_s=120, start_step=START_STEP,
                                  refresh_every=REFRESH_EVERY)
            steps = range(1000, 1000 + args.scale_steps)
            start = time.perf_counter()
            for t in steps:
                feed.window(t)
            loop_s = time.perf_counter() - start
            feed.close()
        finally:
            stop_player(player)
        per_1000 = feed.wait_s / len(steps) * 1000
        print(f"curriculum scale:c=1.1, steps {steps.start}..{steps.stop - 1} "
              f"({len(steps) // 50} refreshes, {feed.teacher.size} transitions):")
        print(f"  waiting on windows: {per_1000 * 1000:.1f} ms per 1000 steps "
              f"({feed.wait_s / (len(steps) // 50) * 1000:.2f} ms per refresh; loop {loop_s:.2f} s)")
        chunks = ", ".join(f"{s:.2f} s (chunk {c})" for s, c in zip(transfer_s, args.chunk_size, strict=True))
        print_table_row("bench_player_transfer", MEASURES,
                        f"{n:,} Hopper-sized transitions, curriculum `all`: {chunks}, in-process "
                        f"{in_process_s:.2f} s, {'lossless' if lossless else 'NOT lossless'} (target: under "
                        f"{TARGET_S:g} s per 1M); `scale:c=1.1` waits {per_1000 * 1000:.1f} ms per 1000 "
                        "steps")
        return 0 if lossless else 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: dcur's bulk loader against rosbags' per-message deserialize.

Writes a bag of N Hopper-sized transitions (observation_dim 11, action_dim 3), then
times `load_transitions` (target >= 100k transitions/s) and rosbags' Reader +
`deserialize_cdr` per message, and prints both rates and their ratio.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_bag_loader.py [--n 200000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader

from benchkit import print_table_row, write_synthetic_bag
from dcur_ros.bag import TRANSITIONS_TOPIC, load_transitions
from dcur_ros.messages import TRANSITION_TYPE, get_typestore

OBS, ACT = 11, 3
TARGET = 100_000
MEASURES = "bag to numpy: `load_transitions` against rosbags' per-message deserialize"


def time_loader(path: Path, repeats: int) -> tuple[float, int]:
    best, n = float("inf"), 0
    for _ in range(repeats):
        start = time.perf_counter()
        arrays = load_transitions(path)
        best = min(best, time.perf_counter() - start)
        n = len(arrays)
    return best, n


def time_rosbags(path: Path) -> tuple[float, int]:
    typestore = get_typestore()
    start = time.perf_counter()
    obs = []
    with Reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == TRANSITIONS_TOPIC]
        for _, _, raw in reader.messages(connections=conns):
            msg = typestore.deserialize_cdr(raw, TRANSITION_TYPE)
            obs.append(msg.observation)
    np.stack(obs)
    return time.perf_counter() - start, len(obs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200_000, help="transitions to write")
    parser.add_argument("--repeats", type=int, default=3, help="loader runs (best is reported)")
    parser.add_argument("--keep", type=Path, default=None, help="write the bag here and keep it")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.keep or Path(tmp) / "bench_bag"
        write_s = write_synthetic_bag(path, args.n, OBS, ACT)
        size_mb = sum(f.stat().st_size for f in path.iterdir()) / 1e6
        print(f"wrote {args.n} transitions ({size_mb:.1f} MB) in {write_s:.2f} s: {args.n / write_s:,.0f}/s")
        load_s, n = time_loader(path, args.repeats)
        ros_s, m = time_rosbags(path)
        assert n == m == args.n
        ours, theirs = n / load_s, m / ros_s
        best = f"best of {args.repeats}"
        print(f"load_transitions:           {ours:>12,.0f} transitions/s ({load_s:.3f} s, {best})")
        print(f"rosbags Reader+deserialize: {theirs:>12,.0f} transitions/s ({ros_s:.3f} s)")
        print(f"ratio:                      {ours / theirs:>12.1f}x")
        print(f"target >= {TARGET:,}/s: {'met' if ours >= TARGET else 'NOT met'}")
    print_table_row("bench_bag_loader", MEASURES,
                    f"{ours / 1e3:.0f}k transitions/s (rosbags: {theirs / 1e3:.0f}k/s), {args.n} transitions")


if __name__ == "__main__":
    main()

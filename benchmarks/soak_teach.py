"""Soak test: a long `dcur teach` over ROS with the logger recording; nothing may be lost.

Runs a teacher of `--steps` transitions (default 1,000,000) over ROS with cheap learner
settings (Pendulum-v1, uniform random actions throughout, a small network, one test
episode per epoch, updates only in the last block), samples the resident memory (RSS)
of every node once a second, and prints at the end:

* transitions lost: the run's steps minus the transitions in the bag (must be 0), and
  whether `dcur bag verify` passes (episodes and evaluations are checked too);
* peak RSS per node and RSS over time (every tenth of the run);
* the bag's size on disk, the wall time and the steps per second.

    python benchmarks/soak_teach.py                       # 1M transitions
    python benchmarks/soak_teach.py --steps 100000 --compression zstd --json soak.json
    python benchmarks/soak_teach.py --out DIR --resume    # continue an interrupted soak (same --steps)

Exit code 1 when anything was lost or the bag does not verify.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchkit import ROOT, bench_domain_id, child_pid, print_table_row

NODES = ("simulator", "logger", "teacher")
MEASURES = "a 1M-transition teacher over ROS: transitions lost, peak RSS per node, bag size"


def rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def main() -> int:
    from dcur_ros.bag import open_bag, verify_bag
    from dcur_ros.bag.reader import chunk_compression

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--steps-per-epoch", type=int, default=10_000)
    parser.add_argument("--compression", choices=("none", "zstd"), default="none")
    parser.add_argument("--max-bag-size", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="run directory (default: a temporary one)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--resume", action="store_true",
                        help="continue the interrupted soak in --out from its last checkpoint")
    args = parser.parse_args()
    if args.steps % args.steps_per_epoch:
        parser.error("--steps must be a multiple of --steps-per-epoch")
    epochs = args.steps // args.steps_per_epoch
    out = args.out or Path(tempfile.mkdtemp(prefix="dcur_soak_")) / "teacher"
    command = [sys.executable, "-m", "dcur_ros.cli", "teach", "--env", "Pendulum-v1", "--algo", "td3",
               "--seed", "0", "--epochs", str(epochs), "--steps-per-epoch", str(args.steps_per_epoch),
               "--set", f"start_steps={args.steps}", "--set", f"update_after={args.steps - 50}",
               "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=1", "--no-tensorboard",
               "--checkpoint-every", "10", "--compression", args.compression,
               "--max-bag-size", str(args.max_bag_size), "--out", str(out), "--overwrite"]
    if args.resume:
        if args.out is None:
            parser.error("--resume needs --out")
        command = [sys.executable, "-m", "dcur_ros.cli", "teach", "--resume", str(out)]
    env = dict(os.environ, ROS_DOMAIN_ID=str(bench_domain_id()))
    print(f"soak: {args.steps} transitions in {epochs} epochs over ROS; run directory {out}", flush=True)
    start = time.monotonic()
    process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, start_new_session=True)
    samples: list[tuple[float, dict[str, float]]] = []
    peaks = dict.fromkeys(NODES, 0.0)
    try:
        while process.poll() is None:
            sample = {}
            for node in NODES:
                pid = child_pid(process.pid, f"dcur_nodes.{node}")
                value = rss_mib(pid) if pid else None
                if value is not None:
                    sample[node] = value
                    peaks[node] = max(peaks[node], value)
            if sample:
                samples.append((time.monotonic() - start, sample))
            time.sleep(1.0)
        output = process.stdout.read() if process.stdout else ""
    except KeyboardInterrupt:
        os.killpg(process.pid, signal.SIGINT)
        process.wait(30)
        raise
    elapsed = time.monotonic() - start
    if process.returncode != 0:
        print(output[-3000:])
        print(f"soak: dcur teach failed (exit code {process.returncode})")
        return 1

    bag = out / "bag"
    first = 0
    restore = out / "checkpoint" / "restore.json"
    if args.resume and restore.exists():
        first = int(json.loads(restore.read_text())["epoch"]) * args.steps_per_epoch
    info = open_bag(bag)
    report = verify_bag(bag)
    recorded = info.transition_count
    lost = args.steps - recorded
    size = sum(f.stat().st_size for f in bag.iterdir() if f.is_file())
    print(f"transitions lost: {lost} (recorded {recorded} of {args.steps}); bag verify: "
          f"{'OK' if report.ok else 'FAILED ' + '; '.join(report.problems[:3])}")
    compression = chunk_compression(info.storage_files[0])
    print(f"bag: {size / 2**20:.1f} MiB in {len(info.storage_files)} file(s), "
          f"chunk compression {compression}")
    resumed = f", resumed at step {first}" if first else ""
    print(f"wall time {elapsed:.0f} s for {args.steps - first} steps, {(args.steps - first) / elapsed:.0f} "
          f"steps/s (start-up included{resumed})")
    print("peak RSS (MiB): " + ", ".join(f"{node} {peaks[node]:.0f}" for node in NODES))
    print("RSS over time (MiB):")
    print(f"  {'t (s)':>7}  " + "  ".join(f"{node:>9}" for node in NODES))
    if samples:
        picks = sorted({round(i * (len(samples) - 1) / 10) for i in range(11)})
        for i in picks:
            t, sample = samples[i]
            print(f"  {t:7.0f}  " + "  ".join(f"{sample.get(node, float('nan')):9.0f}" for node in NODES))
    if args.json is not None:
        args.json.write_text(json.dumps({
            "steps": args.steps, "recorded": recorded, "lost": lost, "verify_ok": report.ok,
            "bag_bytes": size, "bag_files": len(info.storage_files), "compression": compression,
            "resumed_at": first,
            "wall_s": elapsed, "peak_rss_mib": peaks, "rss_samples": samples}, indent=1))
    print_table_row("soak_teach", MEASURES,
                    f"{args.steps:,} transitions: {lost} lost, bag verify {'OK' if report.ok else 'FAILED'}; "
                    "peak RSS " + ", ".join(f"{node} {peaks[node]:.0f}" for node in NODES) + " MiB; "
                    f"bag {size / 2**20:.0f} MiB ({compression}); "
                    f"{(args.steps - first) / elapsed:.0f} steps/s{resumed}")
    return 0 if lost == 0 and report.ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""What the benchmarks share: their ROS domain, `dcur` commands timed, synthetic bags, side-by-side runs,
and the row each prints for docs/benchmarks.md.

A benchmark compares two ways of doing the same work in one run (ROS against in-process,
flushed against kept, ...), so the machine's noise hits both. The ROS benchmarks alternate
which side goes first over their repeats, check that both sides produced the same data,
and print the median ratio.

The benchmarks import this module by its plain name: `python benchmarks/X.py` puts this
folder first on `sys.path`.
"""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from dcur_ros.bag import TRANSITIONS_TOPIC, BagWriter  # noqa: E402
from dcur_ros.launch.environment import ros_environment  # noqa: E402
from dcur_ros.messages import transition_dtype  # noqa: E402
from dcur_ros.results.runlog import drop_wall_time, read_progress  # noqa: E402

BENCH_DOMAINS = range(201, 232)
"""ROS domains of the benchmarks: the test suite uses 1..150 and ROS allows up to 232."""


def bench_domain_id() -> int:
    """The user's ROS_DOMAIN_ID if set, else one of `BENCH_DOMAINS` by process id."""
    if os.environ.get("ROS_DOMAIN_ID"):
        return int(os.environ["ROS_DOMAIN_ID"])
    return BENCH_DOMAINS[os.getpid() % len(BENCH_DOMAINS)]


def bench_environment(domain_id: int | None = None) -> dict[str, str]:
    """The environment of the processes a benchmark starts: local DDS, this checkout importable, no tqdm."""
    env = ros_environment(domain_id=bench_domain_id() if domain_id is None else domain_id)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["TQDM_DISABLE"] = "1"
    return env


def run_dcur(subcommand: str, extra: list[str], out: Path, env: dict[str, str]) -> float:
    """Runs `dcur SUBCOMMAND EXTRA --out OUT`; returns the command's wall time (exits with its output
    if it fails)."""
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "dcur_ros.cli", subcommand, *extra, "--out", str(out)],
                            env=env, cwd=ROOT, capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    if result.returncode != 0:
        raise SystemExit(f"dcur {subcommand} {' '.join(extra)} failed ({result.returncode}):\n"
                         f"{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    return elapsed


def comparable_rows(out: Path) -> list[dict]:
    """A run's progress rows without wall_time, NaN made comparable (NaN != NaN)."""
    return [{k: "nan" if isinstance(v, float) and v != v else v for k, v in row.items()}
            for row in drop_wall_time(read_progress(out))]


def epoch_walls(rows: list[dict]) -> list[float]:
    """Each epoch's wall time, from the cumulative wall_time of progress rows."""
    walls = [float(r["wall_time"]) for r in rows]
    return [b - a for a, b in zip([0.0, *walls[:-1]], walls, strict=True)]


@dataclass
class SideBySide:
    """One repeat of a ROS run and an in-process run of the same `dcur` command."""

    ros_out: Path
    local_out: Path
    order: list[str]
    """Which ran first: ["ros", "local"] or ["local", "ros"]."""
    command_s: dict[str, float]
    """Each command's wall time, by side."""

    def ran(self) -> str:
        return f"{' first, '.join(self.order)} second"


def run_side_by_side(subcommand: str, ros_args: list[str], local_args: list[str], work: Path, name: str,
                     repeat: int, env: dict[str, str]) -> SideBySide:
    """Runs `dcur SUBCOMMAND` over ROS and in-process into WORK/NAME_REPEAT_{ros,local}: ROS first in
    even repeats, in-process first in odd ones, since the machine is shared."""
    runs = SideBySide(work / f"{name}_{repeat}_ros", work / f"{name}_{repeat}_local",
                      ["ros", "local"] if repeat % 2 == 0 else ["local", "ros"], {})
    for out in (runs.ros_out, runs.local_out):
        shutil.rmtree(out, ignore_errors=True)
    for side in runs.order:
        args, out = (ros_args, runs.ros_out) if side == "ros" else (local_args, runs.local_out)
        runs.command_s[side] = run_dcur(subcommand, args, out, env)
    return runs


def print_summary(results: list[tuple[str, float]], goal: float, identical: bool, what: str) -> None:
    """The median ratio of each case against its goal, and whether `what` was identical in every repeat."""
    print("\nsummary (median ratio over repeats):")
    width = max(len(name) for name, _ in results) if results else 0
    for name, ratio in results:
        print(f"  {name:<{width}} ROS / in-process = {ratio:.3f}  {'meets' if ratio >= goal else 'misses'} "
              f"goal {goal}")
    print(f"  {what} identical in every repeat: {identical}")


def child_pid(parent: int, needle: str) -> int | None:
    """The process id of a live child of `parent` whose command line contains `needle`, or None."""
    found = subprocess.run(["pgrep", "-P", str(parent), "-f", needle], capture_output=True, text=True).stdout
    return int(found.split()[0]) if found.split() else None


def write_synthetic_bag(path: Path, n: int, obs_dim: int = 11, act_dim: int = 3,
                        env_id: str = "Hopper-v5") -> float:
    """n random transitions in episodes of 1000, pre-encoded and written through `write_raw` (as the
    ROS logger writes); returns the seconds the writing took (without making the records)."""
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((n + 1, obs_dim))
    provenance = {"env_id": env_id, "observation_dim": obs_dim, "action_dim": act_dim, "producer": "bench"}
    records = np.zeros(n, dtype=transition_dtype(obs_dim, act_dim))
    records["header"], records["obs_len"], records["act_len"] = 0x0100, obs_dim, act_dim
    records["next_len"] = obs_dim
    index = np.arange(n)
    records["index"], records["episode"], records["step"] = index, index // 1000, index % 1000
    records["observation"], records["action"] = obs[:n], np.tanh(obs[:n, :act_dim])
    records["reward"], records["next_observation"] = obs[:n, 0], obs[1:]
    records["truncated"] = index % 1000 == 999
    payloads = [r.tobytes() for r in records]
    start = time.perf_counter()
    with BagWriter(path, provenance, overwrite=True) as writer:
        for i, data in enumerate(payloads):
            writer.write_raw(TRANSITIONS_TOPIC, data, 1_000_000 + i)
    return time.perf_counter() - start


MEASURED_PATHS = ("dcur_ros", "nodes", "benchmarks")
"""Where an uncommitted change makes a figure not the commit's: the code a benchmark runs."""


def commit() -> str:
    """HEAD's short hash, with `+dirty` when `MEASURED_PATHS` have uncommitted changes; "?" outside git."""
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout.strip()
        changes = subprocess.run(["git", "status", "--porcelain", "--", *MEASURED_PATHS], cwd=ROOT,
                                 capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"
    return sha + "+dirty" if changes else sha


def cpu_model() -> str:
    """`lscpu`'s model name of this machine's CPU."""
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def _from_root(path: str) -> str:
    """PATH relative to the repository root when it lies inside it, else as given."""
    try:
        return str(Path(path).absolute().relative_to(ROOT))
    except ValueError:
        return path


def command_as_run() -> str:
    """This process's command line as typed from the repository root: interpreter, script and arguments,
    with `PYTHONPATH=.` when this checkout was on PYTHONPATH."""
    interpreter = _from_root(sys.executable) if Path(sys.executable).absolute().is_relative_to(ROOT) \
        else "python"
    paths = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    prefix = "PYTHONPATH=. " if any(Path(p).absolute() == ROOT for p in paths) else ""
    return prefix + shlex.join([interpreter, _from_root(sys.argv[0]), *sys.argv[1:]])


def table_row(benchmark: str, measures: str, figures: str) -> str:
    """This run's row of the table in docs/benchmarks.md: benchmark, measures, command, latest figures,
    date, machine, commit."""
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    machine = f"{cpu_model()}, {os.cpu_count()} cores"
    cells = [f"[{benchmark}](#{benchmark})", measures, f"`{command_as_run()}`", figures,
             datetime.date.today().isoformat(), machine, f"`{commit()}`"]
    return "| " + " | ".join(cell(c) for c in cells) + " |"


def print_table_row(benchmark: str, measures: str, figures: str) -> None:
    """Prints `table_row` under a header line, so updating docs/benchmarks.md is a paste."""
    print(f"\n# row for docs/benchmarks.md:\n{table_row(benchmark, measures, figures)}", flush=True)

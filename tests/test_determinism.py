"""Same seed, same run: in-process teachers and students write identical logs (wall times aside)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from dcur_ros.cli import main
from dcur_ros.results.runlog import WALL_TIME_COLUMNS

torch.set_num_threads(1)

TINY = ["--epochs", "2", "--steps-per-epoch", "300",
        "--set", "update_after=100", "--set", "num_test_episodes=2"]
TINY_TEACHER = [*TINY, "--set", "start_steps=200", "--set", "hidden_sizes=32,32"]
TINY_STUDENT = {
    "td3": [*TINY, "--set", "hidden_sizes=32,32", "--online", "10"],
    "sac": [*TINY, "--set", "hidden_sizes=32,32"],
    "bcq": [*TINY, "--set", "actor_hidden_sizes=32,32", "--set", "critic_hidden_sizes=32,32",
            "--set", "vae_hidden_sizes=32,32", "--set", "n_act_samples=10"],
}


def rows_without_wall_time(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert rows, f"{path} has no rows"
    return [{k: v for k, v in row.items() if k not in WALL_TIME_COLUMNS} for row in rows]


def teach(out: Path, algo: str = "td3", seed: int = 3) -> Path:
    argv = ["teach", "--in-process", "--env", "Pendulum-v1", "--algo", algo, "--seed", str(seed),
            "--out", str(out), *TINY_TEACHER]
    assert main(argv) == 0
    return out


@pytest.fixture(scope="module")
def teacher_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("determinism")
    return teach(root / "a"), teach(root / "b")


def test_teacher_runs_are_identical(teacher_runs: tuple[Path, Path]) -> None:
    from dcur_ros.bag.reader import load_transitions

    a, b = teacher_runs
    rows = rows_without_wall_time(a / "progress.csv")
    assert rows == rows_without_wall_time(b / "progress.csv")
    assert len(rows) == 2 and rows[-1]["env_steps"] == "600"
    assert (a / "test_returns.csv").read_text() == (b / "test_returns.csv").read_text()
    ta, tb = load_transitions(a / "bag"), load_transitions(b / "bag")
    assert len(ta) == 600
    for name in ("observations", "actions", "rewards", "next_observations", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(ta, name), getattr(tb, name))


def test_different_seed_differs(teacher_runs: tuple[Path, Path], tmp_path: Path) -> None:
    other = teach(tmp_path / "c", seed=4)
    assert rows_without_wall_time(other / "progress.csv") != rows_without_wall_time(
        teacher_runs[0] / "progress.csv")


@pytest.mark.parametrize("algo", ["td3", "sac", "bcq"])
def test_student_runs_are_identical(teacher_runs: tuple[Path, Path], tmp_path: Path, algo: str) -> None:
    bag = teacher_runs[0]
    runs = []
    for name in ("x", "y"):
        out = tmp_path / name
        argv = ["learn", "--in-process", "--bag", str(bag), "--algo", algo, "--curriculum", "scale:c=1",
                "--seed", "5", "--out", str(out), *TINY_STUDENT[algo]]
        assert main(argv) == 0
        runs.append(rows_without_wall_time(out / "progress.csv"))
    assert runs[0] == runs[1]
    assert [int(r["gradient_steps"]) for r in runs[0]] == [200, 500]
    # C_scale(t; c=1) with the window refreshed every 50 steps: last update t=599 uses r=550.
    assert (runs[0][-1]["window_low"], runs[0][-1]["window_high"]) == ("0", "550")
    expected_online = "50" if algo == "td3" else "0"  # one online step every 10 updates
    assert runs[0][-1]["student_buffer_size"] == expected_online

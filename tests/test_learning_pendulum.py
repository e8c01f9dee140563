"""End-to-end learning on Pendulum-v1: teachers learn online, students learn from the teacher's bag.

Criterion (for every run): the mean of the test-return means of the last two epochs
(2 x 10 deterministic episodes) reaches the threshold. Using two epochs rather than
the best epoch keeps the check honest; using two rather than one averages over more
start states of the test environment. Seeds are fixed, so each run is reproducible.

Teachers: SpinningUp defaults (256x256 nets) with 15 epochs of 1,000 steps and
start_steps = 1,000: 15,000 environment steps, 14,000 updates. Students: 15 epochs of
1,000 clock steps from t = 1,000 (14,000 updates) on the TD3 teacher's bag with the
curriculum `all`. The BCQ student uses 256x256 networks everywhere instead of
Fujimoto's 400x300 / 750x750, and 10 decoded actions when acting, only to keep this
CPU test to a few minutes; the algorithm is otherwise unchanged.

This module takes several minutes on a 2-core CPU.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from dcur_ros.cli import main
from dcur_ros.runlog import read_progress

torch.set_num_threads(1)

EPOCHS = ["--epochs", "15", "--steps-per-epoch", "1000"]
TEACHER_THRESHOLD = -300.0
STUDENT_THRESHOLD = -400.0
BCQ_FOR_CPU = ["--set", "actor_hidden_sizes=256,256", "--set", "critic_hidden_sizes=256,256",
               "--set", "vae_hidden_sizes=256,256", "--set", "n_act_samples=10"]


def final_return(run_dir: Path) -> float:
    rows = read_progress(run_dir)
    assert len(rows) == 15
    return sum(row["test_return_mean"] for row in rows[-2:]) / 2


def teach(out: Path, algo: str) -> Path:
    argv = ["teach", "--in-process", "--env", "Pendulum-v1", "--algo", algo, "--seed", "0",
            "--out", str(out), *EPOCHS, "--set", "start_steps=1000"]
    assert main(argv) == 0
    return out


@pytest.fixture(scope="module")
def td3_teacher(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return teach(tmp_path_factory.mktemp("pendulum") / "td3_teacher", "td3")


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_teacher_learns(algo: str, td3_teacher: Path, tmp_path: Path) -> None:
    run = td3_teacher if algo == "td3" else teach(tmp_path / "sac_teacher", "sac")
    rows = read_progress(run)
    assert rows[-1]["env_steps"] == 15_000 and rows[-1]["gradient_steps"] == 14_000
    score = final_return(run)
    assert score >= TEACHER_THRESHOLD, f"{algo} teacher: mean test return of the last 2 epochs {score:.1f}"


@pytest.mark.parametrize("algo", ["td3", "bcq"])
def test_student_learns_offline(algo: str, td3_teacher: Path, tmp_path: Path) -> None:
    out = tmp_path / f"{algo}_student"
    argv = ["learn", "--in-process", "--bag", str(td3_teacher), "--algo", algo, "--curriculum", "all",
            "--seed", "1", "--out", str(out), *EPOCHS]
    if algo == "bcq":
        argv += BCQ_FOR_CPU
    assert main(argv) == 0
    rows = read_progress(out)
    assert rows[-1]["gradient_steps"] == 14_000 and rows[-1]["student_buffer_size"] == 0
    assert (rows[-1]["window_low"], rows[-1]["window_high"]) == (0, 15_000)
    score = final_return(out)
    assert score >= STUDENT_THRESHOLD, f"{algo} student: mean test return of the last 2 epochs {score:.1f}"

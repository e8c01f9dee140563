"""End-to-end learning on Pendulum-v1: teachers learn online, students learn from the teacher's bag.

Criterion (for every run): the mean of the test-return means of the last two epochs
(2 x 10 deterministic episodes) reaches the threshold. Using two epochs rather than
the best epoch keeps the check honest; using two rather than one averages over more
start states of the test environment. Seeds are fixed, so each run is reproducible.

Teachers: SpinningUp's loop and hyperparameters except 64x64 networks (SpinningUp uses
256x256), with 10 epochs of 1,000 steps and start_steps = 1,000: 10,000 environment
steps, 9,000 updates. TD3 student: 10 epochs of 1,000 clock steps from t = 1,000 (9,000
updates) on the TD3 teacher's bag with the curriculum `all`. BCQ student: the same, with
64x64 networks everywhere instead of Fujimoto's 400x300 / 750x750 and 10 decoded actions
when acting. The small networks only keep this CPU test
to a minute or two; the algorithms are otherwise unchanged (the paper-sized networks are
what the experiments in experiments/ use).

BCQ's threshold is lower. On Pendulum its test return swings from epoch to epoch: in a
25-epoch trial on this bag (seed 1) the epoch means went between -250 and -740 from
epoch 5 on, with every two-epoch mean above -700 (in a 15-epoch run on 2026-12-23, -549.7
over epochs 9-10). A random policy scores about -1,300. So the check for BCQ is that it
has clearly learned from the bag (above -800), not that it matches TD3. Ten epochs, not
more: BCQ's update costs about three of TD3's, and this file is the suite's longest.

The runs go two at a time, one per core.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dcur_ros.results.runlog import read_progress
from tests.helpers.project import ROOT

pytestmark = pytest.mark.timeout(900)

EPOCHS = 10
SMALL = ["--set", "hidden_sizes=64,64"]
TEACHER_THRESHOLD = -300.0
STUDENT_THRESHOLD = {"td3": -400.0, "bcq": -800.0}
BCQ_FOR_CPU = ["--set", "actor_hidden_sizes=64,64", "--set", "critic_hidden_sizes=64,64",
               "--set", "vae_hidden_sizes=64,64", "--set", "n_act_samples=10"]


def final_return(run_dir: Path) -> float:
    rows = read_progress(run_dir)
    assert len(rows) == EPOCHS
    return sum(row["test_return_mean"] for row in rows[-2:]) / 2


def start(argv: list[str], log: Path) -> subprocess.Popen:
    with open(log, "w") as out:
        return subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", *argv], cwd=ROOT,
                                stdout=out, stderr=subprocess.STDOUT)


def finish(process: subprocess.Popen, log: Path) -> None:
    assert process.wait(timeout=1100) == 0, log.read_text()[-2000:]


def teach_argv(out: Path, algo: str) -> list[str]:
    return ["teach", "--in-process", "--env", "Pendulum-v1", "--algo", algo, "--seed", "0",
            "--out", str(out), "--epochs", str(EPOCHS), "--steps-per-epoch", "1000", *SMALL,
            "--set", "start_steps=1000"]


def learn_argv(bag: Path, out: Path, algo: str) -> list[str]:
    argv = ["learn", "--in-process", "--bag", str(bag), "--algo", algo, "--curriculum", "all",
            "--seed", "1", "--out", str(out), "--epochs", str(EPOCHS), "--steps-per-epoch", "1000"]
    return argv + (BCQ_FOR_CPU if algo == "bcq" else SMALL)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The four runs, two at a time on the two cores: both teachers, then both students
    of the TD3 teacher (started as soon as that teacher is done)."""
    base = tmp_path_factory.mktemp("pendulum")
    dirs = {name: base / name for name in ("td3_teacher", "sac_teacher", "td3_student", "bcq_student")}
    logs = {name: base / f"{name}.log" for name in dirs}
    started: list[subprocess.Popen] = []

    def launch(argv: list[str], name: str) -> subprocess.Popen:
        started.append(start(argv, logs[name]))
        return started[-1]

    try:
        td3 = launch(teach_argv(dirs["td3_teacher"], "td3"), "td3_teacher")
        sac = launch(teach_argv(dirs["sac_teacher"], "sac"), "sac_teacher")
        finish(td3, logs["td3_teacher"])
        bcq = launch(learn_argv(dirs["td3_teacher"], dirs["bcq_student"], "bcq"), "bcq_student")
        finish(sac, logs["sac_teacher"])
        student = launch(learn_argv(dirs["td3_teacher"], dirs["td3_student"], "td3"), "td3_student")
        finish(student, logs["td3_student"])
        finish(bcq, logs["bcq_student"])
    finally:
        for process in started:  # a failed run must not leave the others running
            if process.poll() is None:
                process.kill()
                process.wait()
    return dirs


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_teacher_learns(algo: str, runs: dict[str, Path]) -> None:
    run = runs[f"{algo}_teacher"]
    rows = read_progress(run)
    assert rows[-1]["env_steps"] == 10_000 and rows[-1]["gradient_steps"] == 9_000
    score = final_return(run)
    assert score >= TEACHER_THRESHOLD, f"{algo} teacher: mean test return of the last 2 epochs {score:.1f}"


@pytest.mark.parametrize("algo", ["td3", "bcq"])
def test_student_learns_offline(algo: str, runs: dict[str, Path]) -> None:
    out = runs[f"{algo}_student"]
    rows = read_progress(out)
    assert rows[-1]["gradient_steps"] == EPOCHS * 1000 - 1000 and rows[-1]["student_buffer_size"] == 0
    assert (rows[-1]["window_low"], rows[-1]["window_high"]) == (0, 10_000)
    score = final_return(out)
    assert score >= STUDENT_THRESHOLD[algo], (
        f"{algo} student: mean test return of the last 2 epochs {score:.1f}")

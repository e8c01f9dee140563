"""Tiny real runs whose policies the export and policy-node tests deploy, made once per session.

A TD3 and a SAC teacher on Pendulum-v1 (one epoch of 300 steps, 16x16 networks, one test
episode), and a BCQ cohort of two students (all_s1, all_s2) on the TD3 teacher's bag. They run
through `dcur teach/learn --in-process` inside the test process, which has torch imported
already, so the four runs take seconds. With one epoch and one test episode, a run's
test_returns.csv holds exactly one deterministic episode of its final policy, from the test
env's first reset (seed + 10000).
"""

from __future__ import annotations

from pathlib import Path

from dcur_ros.cli import main as dcur
from dcur_ros.sim import EVAL_SEED_OFFSET

ENV = "Pendulum-v1"
TEACHER_SEED = 0
TEST_ENV_SEED = TEACHER_SEED + EVAL_SEED_OFFSET
"""The seed of a teacher's test env: the seed of its one recorded test episode."""
SHORT = ["--epochs", "1", "--steps-per-epoch", "300", "--set", "update_after=100", "--set",
         "num_test_episodes=1", "--no-tensorboard"]
BCQ_SMALL = ["--set", "actor_hidden_sizes=16,16", "--set", "critic_hidden_sizes=16,16", "--set",
             "vae_hidden_sizes=16,16", "--set", "n_act_samples=10"]


def _teach(out: Path, algo: str) -> None:
    argv = ["teach", "--in-process", "--env", ENV, "--algo", algo, "--seed", str(TEACHER_SEED), "--out",
            str(out), *SHORT, "--set", "hidden_sizes=16,16", "--set", "start_steps=100"]
    assert dcur(argv) == 0, f"dcur {' '.join(argv)} failed"


def tiny_runs(root: Path) -> dict[str, Path]:
    """{"td3": teacher, "sac": teacher, "bcq": cohort member all_s1, "bcq_cohort": the cohort}."""
    runs = {"td3": root / "td3", "sac": root / "sac", "bcq_cohort": root / "bcq"}
    runs["bcq"] = runs["bcq_cohort"] / "all_s1"
    if (root / "done").exists():
        return runs
    _teach(runs["td3"], "td3")
    _teach(runs["sac"], "sac")
    argv = ["learn", "--in-process", "--bag", str(runs["td3"]), "--algo", "bcq", "--curriculum", "all",
            "--seeds", "1-2", "--out", str(runs["bcq_cohort"]), *SHORT, *BCQ_SMALL]
    assert dcur(argv) == 0, f"dcur {' '.join(argv)} failed"
    (root / "done").touch()
    return runs

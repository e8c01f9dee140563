"""A tiny Pendulum-v1 teacher made once per test session, and the student command that learns from it."""

from __future__ import annotations

from pathlib import Path

import pytest

from dcur_ros.cli import main

TEACH = ["teach", "--in-process", "--env", "Pendulum-v1", "--epochs", "1", "--steps-per-epoch", "300",
         "--set", "start_steps=100", "--set", "update_after=100", "--set", "hidden_sizes=16,16",
         "--seed", "0"]
LEARN = ["learn", "--in-process", "--curriculum", "add:f=100", "--epochs", "1", "--steps-per-epoch", "200",
         "--set", "update_after=100", "--set", "num_test_episodes=1", "--set", "hidden_sizes=16,16",
         "--seed", "1"]
_TEACHER: dict[str, Path] = {}


def tiny_teacher(factory: pytest.TempPathFactory) -> Path:
    """A 300-step Pendulum-v1 teacher run directory (made once per test session)."""
    if "run" not in _TEACHER:
        out = factory.mktemp("tiny_teacher") / "T"
        assert main([*TEACH, "--out", str(out)]) == 0
        _TEACHER["run"] = out
    return _TEACHER["run"]

"""Two runs compared: their CSVs and their agents' states, equal to the bit."""

from __future__ import annotations

from pathlib import Path

import torch

from dcur_ros.results.policy_file import load_policy
from dcur_ros.results.runlog import read_progress
from tests.helpers.csvtools import without_wall_time


def same_run(a: Path, b: Path) -> None:
    """Two run directories with the same progress.csv (wall times aside), test_returns.csv and policy."""
    rows = read_progress(a)
    assert rows and without_wall_time(rows) == without_wall_time(read_progress(b)), (a, b)
    assert (a / "test_returns.csv").read_text() == (b / "test_returns.csv").read_text()
    policy_a, _, _ = load_policy(a)
    policy_b, _, _ = load_policy(b)
    same_state(policy_a.agent.state_dict(), policy_b.agent.state_dict(), "agent")


def same_state(a: object, b: object, where: str) -> None:
    """Networks, optimizer moments and streams, equal to the bit."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            same_state(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, list | tuple):
        assert isinstance(b, list | tuple) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            same_state(x, y, f"{where}[{i}]")
    else:
        assert a == b, where

"""The student's per-epoch overlap diagnostic, f_olap = 2 (1 - validation accuracy)."""

from __future__ import annotations

import math

import pytest

from dcur_ros.cli import main
from dcur_ros.config import TrainConfig
from dcur_ros.results.runlog import read_config, read_progress

pytestmark = pytest.mark.timeout(300)

SMALL = ["--steps-per-epoch", "400", "--set", "update_after=200", "--set", "hidden_sizes=32,32",
         "--set", "num_test_episodes=2", "--seed", "2"]


def test_overlap_is_logged_per_epoch_only_when_asked(tmp_path):
    teacher = tmp_path / "teacher"
    assert main(["teach", "--in-process", "--env", "Pendulum-v1", "--algo", "td3", "--epochs", "2",
                 "--out", str(teacher), *SMALL, "--set", "start_steps=200"]) == 0
    with_overlap, without = tmp_path / "with", tmp_path / "without"
    common = ["learn", "--in-process", "--bag", str(teacher), "--algo", "td3", "--curriculum", "scale:c=1.0",
              "--epochs", "2", *SMALL]
    assert main([*common, "--out", str(with_overlap), "--set", "overlap_states=400",
                 "--set", "overlap_epochs=30"]) == 0
    assert main([*common, "--out", str(without)]) == 0
    rows = read_progress(with_overlap)
    assert len(rows) == 2
    for row in rows:
        assert 0.0 <= row["overlap"] <= 1.0
    assert all(math.isnan(row["overlap"]) for row in read_progress(without))
    recorded = read_config(with_overlap)["train"]  # the classifier's settings are in config.json
    assert recorded["overlap_epochs"] == 30 and recorded["overlap_lr"] == TrainConfig.overlap_lr
    assert recorded["overlap_hidden_sizes"] == list(TrainConfig.overlap_hidden_sizes)
    # The original DCUR code's classifier settings are the defaults (see dcur_ros.appendix.overlap).
    assert (recorded["overlap_weight_decay"], recorded["overlap_patience"], recorded["overlap_standardize"],
            recorded["overlap_balanced_batches"]) == (1e-6, 0, False, True)
    assert read_config(without)["train"]["overlap_epochs"] == TrainConfig.overlap_epochs
    assert all(math.isnan(row["overlap"]) for row in read_progress(teacher)), "teachers have no overlap"

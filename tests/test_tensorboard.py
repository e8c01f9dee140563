"""TensorBoard scalars of every run (OUT/tensorboard/): the values of progress.csv, and `--no-tensorboard`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
import yaml

from dcur_ros.cli import main
from dcur_ros.results.runlog import read_progress
from dcur_ros.results.tensorboard import TENSORBOARD_DIR, read_scalars, scalar_tag
from dcur_ros.run import LearnRun, TeachRun
from tests.helpers.csvtools import progress_rows

torch.set_num_threads(1)

TEACH = ["teach", "--in-process", "--env", "Pendulum-v1", "--epochs", "2", "--steps-per-epoch", "150",
         "--set", "start_steps=100", "--set", "update_after=100", "--set", "hidden_sizes=16,16",
         "--set", "num_test_episodes=1", "--seed", "0"]
LEARN = ["learn", "--in-process", "--curriculum", "scale:c=1.1", "--epochs", "2", "--steps-per-epoch", "150",
         "--set", "update_after=100", "--set", "num_test_episodes=1", "--set", "hidden_sizes=16,16",
         "--set", "overlap_states=50", "--seed", "1"]


def event_scalars(run_dir: Path) -> dict[str, dict[int, float]]:
    """{tag: {step: value}} of the run's one event file, read back with `read_scalars`."""
    files = list((run_dir / TENSORBOARD_DIR).glob("events.out.tfevents.*"))
    assert len(files) == 1, files
    return {tag: dict(points) for tag, points in read_scalars(run_dir).items()}


def assert_scalars_equal_progress(run_dir: Path, teacher: bool) -> None:
    rows = read_progress(run_dir)
    scalars = event_scalars(run_dir)
    columns = [c for c in rows[0] if c != "epoch"]
    assert set(scalars) <= {scalar_tag(c) for c in columns}
    for row in rows:
        for column in columns:
            value = float(row[column])
            points = scalars.get(scalar_tag(column), {})
            not_applicable = math.isnan(value) or (
                value == -1 and column in ("window_low", "window_high", "student_buffer_size"))
            if not_applicable:
                assert row["epoch"] not in points, column
            else:
                assert points[row["epoch"]] == value, (column, row["epoch"])  # exactly: double precision
    # what a teacher has and a student has
    assert scalar_tag("test_return_mean") in scalars and scalar_tag("loss_q") in scalars
    assert scalar_tag("q1_mean") in scalars
    assert (scalar_tag("window_high") in scalars) is not teacher


def test_runs_write_the_progress_columns_to_tensorboard_and_no_tensorboard_changes_nothing(
        tmp_path: Path) -> None:
    teacher = tmp_path / "T"
    assert main([*TEACH, "--out", str(teacher)]) == 0
    assert_scalars_equal_progress(teacher, teacher=True)
    assert json.loads((teacher / "config.json").read_text())["tensorboard"] is True

    student = tmp_path / "S"
    assert main([*LEARN, "--bag", str(teacher), "--out", str(student)]) == 0
    assert_scalars_equal_progress(student, teacher=False)
    assert scalar_tag("overlap") in event_scalars(student)

    quiet = tmp_path / "S_quiet"
    assert main([*LEARN, "--bag", str(teacher), "--out", str(quiet), "--no-tensorboard"]) == 0
    assert not (quiet / TENSORBOARD_DIR).exists()
    assert json.loads((quiet / "config.json").read_text())["tensorboard"] is False
    assert progress_rows(quiet / "progress.csv") == progress_rows(student / "progress.csv")  # NaN included


def test_the_flag_travels_with_the_run_and_to_the_nodes(tmp_path: Path) -> None:
    from dcur_ros.launch.nodes import STUDENT, TEACHER
    from dcur_ros.launch.ros import teach_nodes

    teach = TeachRun.create(env_id="Pendulum-v1", out=tmp_path / "t", epochs=1, seed=0, tensorboard=False)
    again = TeachRun.from_dict(teach.to_dict())
    assert again == teach and not again.tensorboard
    assert TeachRun.from_dict({k: v for k, v in teach.to_dict().items() if k != "tensorboard"}).tensorboard
    (tmp_path / "bag").mkdir()
    learn = LearnRun.create(bag=tmp_path / "bag", curriculum="all", out=tmp_path / "s", epochs=1, seed=0,
                            tensorboard=False, ros=False)
    assert not LearnRun.from_dict(learn.to_dict()).tensorboard
    assert "tensorboard" not in LearnRun.from_dict(learn.to_dict()).labels
    for kind in (TEACHER, STUDENT):
        (param,) = [p for p in kind.parameters if p.name == "tensorboard"]
        assert param.type == "bool" and param.default is True
    teach_nodes(teach)
    params = yaml.safe_load((tmp_path / "t" / "ros" / "params.yaml").read_text())
    assert params["/**/teacher"]["ros__parameters"]["tensorboard"] is False


@pytest.mark.parametrize("enabled", [True, False])
def test_open_tensorboard_writes_only_when_enabled(tmp_path: Path, enabled: bool) -> None:
    import dataclasses
    import math as m

    from dcur_ros.evaluation.episodes import EpochRecord
    from dcur_ros.results.tensorboard import open_tensorboard

    record = EpochRecord(epoch=3, env_steps=30, gradient_steps=20, test_return_mean=1.5, test_return_std=0.0,
                         test_return_min=1.5, test_return_max=1.5, test_length_mean=10.0, q1_mean=m.nan,
                         q2_mean=m.nan, loss_q=m.nan, loss_pi=m.nan, window_low=-1, window_high=-1,
                         student_buffer_size=-1, train_return_mean=0.25, overlap=m.nan, wall_time=1.0)
    with open_tensorboard(tmp_path, enabled) as board:
        board.write_epoch(record)
    if not enabled:
        assert not (tmp_path / TENSORBOARD_DIR).exists()
        return
    scalars = event_scalars(tmp_path)
    assert scalars[scalar_tag("test_return_mean")] == {3: 1.5}
    assert scalar_tag("q1_mean") not in scalars and scalar_tag("window_low") not in scalars
    # overwrite (a run's --overwrite) replaces the event file instead of adding a second curve
    with open_tensorboard(tmp_path, enabled, overwrite=True) as board:
        board.write_epoch(dataclasses.replace(record, test_return_mean=2.5))
    assert event_scalars(tmp_path)[scalar_tag("test_return_mean")] == {3: 2.5}

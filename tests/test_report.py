"""RunLog files and overwrite rules; report tables with bolding and the PNG plots."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import DcurError
from dcur_ros.results import report
from dcur_ros.results.runlog import (
    WALL_TIME_COLUMNS,
    RunLog,
    drop_wall_time,
    read_config,
    read_progress,
    read_test_returns,
)


@dataclass
class Record:
    """A stand-in for evaluation.EpochRecord (RunLog works on any dataclass)."""

    epoch: int
    env_steps: int
    test_return_mean: float
    q1_mean: float
    loss_pi: float | None
    window_high: int
    wall_time: float


def write_run(
    out: Path, curriculum: str, seed: int, level: float, epochs: int = 30, q_scale: float = 1.0, **config
) -> Path:
    rng = np.random.default_rng(seed)
    with RunLog(out, {"curriculum": curriculum, "seed": seed, **config}, overwrite=False) as log:
        for epoch in range(epochs):
            returns = level * (epoch + 1) / epochs + rng.normal(0, 5, size=10)
            log.write_test_episodes(epoch, returns.tolist(), [1000] * 10)
            log.write(
                Record(
                    epoch,
                    4000 * (epoch + 1),
                    float(returns.mean()),
                    q_scale * (epoch + 1) ** 2,
                    None if epoch == 0 else 0.5,
                    1000 + epoch,
                    0.1 * epoch,
                )
            )
    return out


def test_runlog_files(tmp_path: Path) -> None:
    out = tmp_path / "run"
    log = RunLog(out, {"curriculum": "add:f=50K", "seed": 90, "path": tmp_path, "arr": np.arange(2)}, False)
    assert (out / "config.json").is_file() and (out / "progress.csv").is_file()
    log.write(Record(0, 4000, 12.5, 1.0, None, 1000, 3.25))
    # Flushed per row: readable before close (as after a crash).
    assert read_progress(out) == [
        {
            "epoch": 0,
            "env_steps": 4000,
            "test_return_mean": 12.5,
            "q1_mean": 1.0,
            "loss_pi": None,
            "window_high": 1000,
            "wall_time": 3.25,
        }
    ]
    log.write(Record(1, 8000, 0.1 + 0.2, float("nan"), 0.25, 1050, 4.0))
    log.write_test_episodes(0, [1.5, 2.5], [10, 20])
    with pytest.raises(ValueError):
        log.write({"other": 1})
    log.close()
    rows = read_progress(out / "progress.csv")
    assert rows[1]["test_return_mean"] == 0.1 + 0.2  # floats round-trip exactly
    assert np.isnan(rows[1]["q1_mean"])
    with open(out / "progress.csv") as handle:
        assert next(csv.reader(handle)) == [
            "epoch",
            "env_steps",
            "test_return_mean",
            "q1_mean",
            "loss_pi",
            "window_high",
            "wall_time",
        ]
    epochs, returns, lengths = read_test_returns(out)
    assert epochs.tolist() == [0, 0] and returns.tolist() == [1.5, 2.5] and lengths.tolist() == [10, 20]
    config = read_config(out)
    assert config["curriculum"] == "add:f=50K" and config["path"] == str(tmp_path)
    assert config["arr"] == [0, 1]
    assert set(config["versions"]) == {
        "python",
        "torch",
        "numpy",
        "gymnasium",
        "mujoco",
        "dcur_ros",
        "platform",
    }
    assert json.loads((out / "config.json").read_text())["versions"]["numpy"] == np.__version__
    assert WALL_TIME_COLUMNS == ("wall_time",)
    assert "wall_time" not in drop_wall_time(rows)[0]


def test_runlog_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "run"
    RunLog(out, {"seed": 1}, overwrite=False).close()
    with pytest.raises(DcurError, match="exists; pass --overwrite"):
        RunLog(out, {"seed": 2}, overwrite=False)
    with RunLog(out, {"seed": 2}, overwrite=True) as log:
        log.write(Record(0, 1, 1.0, 1.0, 1.0, 1, 0.0))
    assert read_config(out)["seed"] == 2
    assert len(read_progress(out)) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    RunLog(empty, {}, overwrite=False).close()  # an empty existing dir is fine
    (tmp_path / "file").write_text("x")
    with pytest.raises(DcurError):
        RunLog(tmp_path / "file", {}, overwrite=True)


def test_runlog_dataclass_config(tmp_path: Path) -> None:
    @dataclass
    class Config:
        curriculum: Curriculum
        seed: int
        hidden: tuple[int, int]

    RunLog(tmp_path / "run", Config(Curriculum.parse("scale:c=1.1"), 90, (256, 256))).close()
    config = read_config(tmp_path / "run")
    assert config["curriculum"] == "scale:c=1.1" and config["hidden"] == [256, 256]
    with RunLog(tmp_path / "run", Config(Curriculum.parse("scale:c=1.1"), 90, (1, 1)), True) as log:
        log.write_test_episodes(0, [1.0], [5])
    assert report.load_run(tmp_path / "run").label == "C_scale(t; c=1.10)"


def test_read_progress_drops_torn_last_row(tmp_path: Path) -> None:
    path = tmp_path / "progress.csv"
    path.write_text("epoch,a,b\n0,1.0,2.0\n1,3.0")
    assert read_progress(path) == [{"epoch": 0, "a": 1.0, "b": 2.0}]
    with pytest.raises(DcurError):
        read_progress(tmp_path / "missing.csv")


@pytest.fixture
def runs(tmp_path: Path) -> tuple[list[Path], Path]:
    dirs = []
    for spec, level in [("add:f=50K", 1000.0), ("scale:c=1.1", 980.0), ("add:f=1M", 500.0)]:
        for seed in (90, 91, 92):
            dirs.append(write_run(tmp_path / f"{spec.replace(':', '_')}_{seed}", spec, seed, level))
    teacher = write_run(tmp_path / "teacher", "all", 0, 1200.0, q_scale=0.5)
    return dirs, teacher


def test_collect_and_table(runs: tuple[list[Path], Path], tmp_path: Path) -> None:
    dirs, teacher = runs
    results = report.collect(dirs, teacher_dir=teacher)
    assert list(results.groups) == ["C_add(t; f=50K)", "C_scale(t; c=1.10)", "C_add(t; f=1M)"]
    group = results.groups["C_add(t; f=50K)"]
    assert [r.seed for r in group.runs] == [90, 91, 92]
    # M1 per run = mean of the last 100 episodes = last 10 epochs.
    run = group.runs[0]
    assert run.m1 == pytest.approx(run.test_returns[-100:].mean())
    assert group.m1[0] == pytest.approx(np.mean([r.m1 for r in group.runs]))

    text = report.metrics_table(results)
    lines = text.strip().splitlines()
    assert lines[0].startswith("| Curriculum")
    assert len({len(line) for line in lines}) == 1  # aligned columns
    teacher_line, add50, _scale, add1m = lines[2:]
    assert "Teacher" in teacher_line and "**" not in teacher_line and "±" not in teacher_line
    assert add50.count("**") == 4  # best M1 and M2 bold
    assert "**" not in add1m  # far below: not bold
    m1_mean, m1_se = results.groups["C_add(t; f=50K)"].m1
    assert f"**{m1_mean:.1f} ± {m1_se:.1f}**" in add50
    rows = report.table_rows(results)
    best = rows[1]
    for row in rows[2:]:
        expected = not (best.m1_mean - best.m1_se > row.m1_mean + row.m1_se)
        assert row.m1_bold == expected
        assert (f"**{row.m1_mean:.1f}" in text) == expected

    md = tmp_path / "out" / "table.md"
    report.write_table(results, md)
    assert md.read_text() == text
    with open(md.with_suffix(".csv")) as handle:
        table = list(csv.DictReader(handle))
    assert [r["label"] for r in table] == [report.TEACHER_LABEL, *results.groups]
    assert table[0]["is_teacher"] == "True" and table[1]["m1_bold"] == "True"


def test_labels_override(runs: tuple[list[Path], Path]) -> None:
    dirs, _ = runs
    results = report.collect(dirs[:2], labels=["mine", "mine"])
    assert list(results.groups) == ["mine"] and len(results.groups["mine"].runs) == 2
    with pytest.raises(ValueError):
        report.collect(dirs[:2], labels=["one"])


def test_moving_average_shrinks_at_start() -> None:
    out = report.moving_average(np.array([1.0, 2.0, 3.0, 4.0, 5.0]), 3)
    assert out.tolist() == pytest.approx([1.0, 1.5, 2.0, 3.0, 4.0])
    assert report.moving_average(np.array([1.0, 2.0]), 1).tolist() == [1.0, 2.0]


def test_plots_written(runs: tuple[list[Path], Path], tmp_path: Path) -> None:
    dirs, teacher = runs
    results = report.collect(dirs, teacher_dir=teacher)
    curves = tmp_path / "plots" / "curves.png"
    report.plot_learning_curves(results, teacher / "progress.csv", curves, smooth=5, title="HalfCheetah")
    assert curves.stat().st_size > 10_000
    assert curves.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    q = tmp_path / "plots" / "q.png"
    report.plot_q_values(results, q)
    assert q.stat().st_size > 10_000
    # Single-kind results and no teacher: one panel.
    only = report.collect(dirs[:3])
    report.plot_learning_curves(only, None, tmp_path / "one.png")
    assert (tmp_path / "one.png").stat().st_size > 5_000

"""A setting keeps its name from the CLI to the run: --online-percent is online_percent, labels are labels."""

from __future__ import annotations

from pathlib import Path

import pytest

from dcur_ros.cli import build_parser
from dcur_ros.cli.train import build_learn_run
from dcur_ros.launch.nodes import STUDENT, TEACHER, run_parameters
from dcur_ros.run import LearnRun


@pytest.mark.parametrize("flag", ["--online-percent", "--online"])
def test_the_online_percentage_is_online_percent(flag: str, tmp_path: Path) -> None:
    argv = ["learn", "--in-process", "--bag", str(tmp_path), "--curriculum", "all", "--epochs", "1",
            "--seed", "0", "--out", str(tmp_path / "o"), flag, "10"]
    args = build_parser().parse_args(argv)
    assert build_learn_run(args).online_percent == 10.0


def test_labels_are_labels_on_the_run_and_the_node(tmp_path: Path) -> None:
    run = LearnRun.create(bag=tmp_path, curriculum="all", out=tmp_path / "o", epochs=1, seed=0, ros=False,
                          labels={"sweep": {"experiment": "x"}})
    assert run.to_dict()["sweep"] == {"experiment": "x"}
    assert run_parameters(STUDENT, run)["labels"] == '{"sweep": {"experiment": "x"}}'


def test_a_carried_run_field_is_described_by_its_docstring() -> None:
    for kind in (TEACHER, STUDENT):
        described = {p.name: p.description for p in kind.parameters}
        assert described["tensorboard"] == ("Also write the progress.csv columns as TensorBoard scalars to "
                                            "OUT/tensorboard/.")

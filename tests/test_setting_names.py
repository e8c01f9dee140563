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



def test_every_run_field_a_node_carries_has_the_fields_name_there_on_the_cli_and_in_config_json(
        tmp_path: Path) -> None:
    from dcur_ros.launch.nodes import NODES
    from dcur_ros.run import TeachRun

    carried = [p for kind in NODES.values() for p in kind.parameters if p.field]
    assert {p.field for p in carried} >= {"online_percent", "step_by_step", "labels", "tensorboard"}
    for param in carried:
        assert param.name == param.field, f"parameter {param.name} carries the run field {param.field}"
    teach = TeachRun.create(env_id="Pendulum-v1", out=tmp_path / "t", epochs=1, seed=0, ros=False)
    learn = LearnRun.create(bag=tmp_path, curriculum="all", out=tmp_path / "l", epochs=1, seed=0, ros=False)
    for run, command, options in ((teach, "teach", ("step_by_step", "robot", "evaluation", "tensorboard")),
                                  (learn, "learn", ("online_percent", "evaluation", "tensorboard"))):
        recorded = run.to_dict()
        parser = build_parser()
        dests = {action.dest for sub in parser._subparsers._group_actions[0].choices.values()
                 if sub.prog.endswith(f" {command}") for action in sub._actions}
        for name in options:
            assert name in recorded, f"{command}: config.json records {name} under another name"
            assert name in dests or f"no_{name}" in dests, f"dcur {command} has no option for {name}"

"""A curriculum, an algorithm: each added from inside a test, without touching any other file."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
import torch

from dcur_ros.algos.td3 import TD3
from dcur_ros.cli import main
from dcur_ros.config import ALGORITHMS, LEARN_ALGOS, TEACH_ALGOS, Algorithm, TD3Config, algorithm
from dcur_ros.curriculum import CURRICULA, Curriculum, _counts
from dcur_ros.deploy.policy import load_policy, torch_actions
from dcur_ros.errors import CurriculumError, DcurError
from dcur_ros.results.policy_file import load_policy as load_saved_policy
from dcur_ros.results.runlog import read_progress
from tests.helpers.compare import same_run, same_state
from tests.helpers.csvtools import without_wall_time

torch.set_num_threads(1)

TINY = ["--epochs", "2", "--steps-per-epoch", "200", "--set", "update_after=100",
        "--set", "num_test_episodes=2", "--set", "max_ep_len=100", "--set", "hidden_sizes=32,32"]


@dataclass(frozen=True)
class Lagging(Curriculum):
    """C_lag(t; d) = [0, min(N, max(0, t - d))): the teacher's data up to d steps behind the student."""

    kind: ClassVar[str] = "lag"
    keys: ClassVar[tuple[str, ...]] = ("d",)

    d: int

    @classmethod
    def from_values(cls, spec: str, values: Mapping[str, Fraction]) -> Lagging:
        if "d" not in values:
            raise CurriculumError(f"curriculum {spec!r} needs d (e.g. lag:d=100)")
        return cls(d=_counts(spec, values)["d"])

    @property
    def spec(self) -> str:
        return f"lag:d={self.d}"

    @property
    def label(self) -> str:
        return f"C_lag(t; d={self.d})"

    def bounds(self, t: int, n: int) -> tuple[int, int]:
        return 0, min(n, max(0, t - self.d))


@pytest.fixture
def lagging(monkeypatch: pytest.MonkeyPatch) -> type[Lagging]:
    monkeypatch.setitem(CURRICULA, Lagging.kind, Lagging)
    return Lagging


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("registry") / "teacher"
    assert main(["teach", "--in-process", "--env", "Pendulum-v1", "--seed", "3", "--out", str(out), *TINY,
                 "--set", "start_steps=200"]) == 0
    return out


def test_a_registered_curriculum_parses_and_windows(lagging: type[Lagging]) -> None:
    lag = Curriculum.parse(" LAG: d = 2K ")
    assert lag == Lagging(d=2000) and Curriculum.parse(lag.spec) == lag and lag.spec == "lag:d=2000"
    assert [lag.window(t, 5000) for t in (0, 2000, 2500, 9000)] == [(0, 0), (0, 0), (0, 500), (0, 5000)]
    assert Curriculum.parse("lag:d=0").window(70, 100) == Curriculum.parse("scale:c=1").window(70, 100)
    with pytest.raises(CurriculumError, match="unknown key 'f' for curriculum 'lag'"):
        Curriculum.parse("lag:f=3")
    with pytest.raises(CurriculumError, match="needs d"):
        Curriculum.parse("lag")


def test_an_unregistered_curriculum_is_one_line_error() -> None:
    with pytest.raises(CurriculumError, match=r"kind 'lag' .*expected add, scale or all"):
        Curriculum.parse("lag:d=3")


def test_a_registered_curriculum_trains_through_the_cli(lagging: type[Lagging], bag: Path,
                                                         tmp_path: Path) -> None:
    common = ["learn", "--in-process", "--bag", str(bag), "--seed", "5", *TINY]
    # C_lag(t; d=0) = C_scale(t; c=1): the same windows give the same run, bit for bit.
    assert main([*common, "--curriculum", "lag:d=0", "--out", str(tmp_path / "lag0")]) == 0
    assert main([*common, "--curriculum", "scale:c=1", "--out", str(tmp_path / "scale1")]) == 0
    same_run(tmp_path / "lag0", tmp_path / "scale1")
    assert main([*common, "--curriculum", "lag:d=50", "--out", str(tmp_path / "lag50")]) == 0
    # Each epoch's last window is the lag's: 50 below the concurrent one.
    highs = [(row["window_low"], row["window_high"]) for row in read_progress(tmp_path / "lag50")]
    assert highs == [(0, row["window_high"] - 50) for row in read_progress(tmp_path / "lag0")]
    assert highs[0][1] > 0


@dataclass(frozen=True)
class TwinDelayedConfig(TD3Config):
    """TD3's hyperparameters, under another algorithm's name."""


class TwinDelayed(TD3):
    """TD3 registered as another algorithm: its update, its acting and its export are TD3's."""

    algo = "twin"


@pytest.fixture
def twin(monkeypatch: pytest.MonkeyPatch) -> Algorithm:
    entry = Algorithm("twin", TwinDelayedConfig, TwinDelayed, "a copy of TD3 under another name")
    monkeypatch.setitem(ALGORITHMS, entry.name, entry)
    return entry


def _same_history(a: Path, b: Path) -> None:
    """The same progress.csv (wall times aside), test returns and networks; the algorithm's name aside."""
    assert without_wall_time(read_progress(a)) == without_wall_time(read_progress(b))
    assert (a / "test_returns.csv").read_text() == (b / "test_returns.csv").read_text()
    state_a, state_b = (load_saved_policy(run)[0].agent.state_dict() for run in (a, b))
    assert (state_a.pop("algo"), state_b.pop("algo")) == ("twin", "td3")
    same_state(state_a, state_b, "agent")


def test_a_registered_algorithm_is_known_to_every_layer(twin: Algorithm) -> None:
    assert "twin" in TEACH_ALGOS and "twin" in LEARN_ALGOS and str(LEARN_ALGOS).endswith("bcq or twin")
    assert main(["config", "show", "--algo", "twin", "--brief"]) == 0
    assert twin.agent_class() is TwinDelayed


def test_an_unregistered_algorithm_is_one_line_error(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(["learn", "--in-process", "--algo", "twin", "--bag", "b", "--curriculum", "all",
              "--epochs", "1", "--seed", "0", "--out", "o"])
    assert "invalid choice: 'twin'" in capsys.readouterr().err
    with pytest.raises(DcurError, match="unknown algorithm 'twin'"):
        algorithm("twin")


def test_a_registered_algorithm_teaches_learns_and_exports_through_the_cli(
        twin: Algorithm, bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    teach = ["teach", "--in-process", "--env", "Pendulum-v1", "--seed", "3", *TINY,
             "--set", "start_steps=200"]
    assert main([*teach, "--algo", "twin", "--out", str(tmp_path / "twin_teacher")]) == 0
    # The module's `bag` fixture is this teacher as td3: a copy of TD3 computes what TD3 does.
    _same_history(tmp_path / "twin_teacher", bag)
    learn = ["learn", "--in-process", "--bag", str(bag), "--seed", "5", "--curriculum", "add:f=100", *TINY]
    assert main([*learn, "--algo", "twin", "--out", str(tmp_path / "twin")]) == 0
    assert main([*learn, "--algo", "td3", "--out", str(tmp_path / "td3")]) == 0
    _same_history(tmp_path / "twin", tmp_path / "td3")

    capsys.readouterr()
    assert main(["export", str(tmp_path / "twin"), "--out", str(tmp_path / "twin.onnx")]) == 0
    assert "(onnx: twin on Pendulum-v1" in capsys.readouterr().out
    exported, reference = load_policy(tmp_path / "twin"), load_policy(tmp_path / "td3")
    assert exported.algo == "twin" and exported.metadata["dcur.algo"] == "twin"
    observations = np.random.default_rng(0).standard_normal((50, 3)).astype(np.float32)
    assert np.array_equal(torch_actions(exported.module, observations),
                          torch_actions(reference.module, observations))

"""Time-predictor reward shaping: the predictor, the shaping formula, and the student hook."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from dcur_ros.appendix.shaping import RewardShaper, make_time_shaper, train_time_predictor
from dcur_ros.buffers import Batch, TeacherData
from dcur_ros.config import RunConfig, TrainConfig, apply_overrides, default_algo_config
from dcur_ros.errors import DcurError
from dcur_ros.transitions import TransitionArrays
from tests.helpers.csvtools import progress_rows
from tests.helpers.pendulum_runs import LEARN, tiny_teacher

torch.set_num_threads(1)


def timed_teacher(n: int, seed: int = 0, size: int | None = None) -> TeacherData:
    """Teacher data whose state is [i/n + noise, distractor]; the first `size` rows are filled."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / n
    obs = np.stack([t + rng.normal(0, 0.01, n), rng.normal(0, 1, n)], axis=1)
    arrays = TransitionArrays(
        first_index=0, episode=np.zeros(n, dtype=np.uint32), step=np.arange(n, dtype=np.uint32),
        observations=obs, actions=rng.uniform(-1, 1, (n, 1)), rewards=rng.normal(size=n),
        next_observations=obs + 1.0 / n, terminated=np.zeros(n, dtype=bool),
        truncated=np.zeros(n, dtype=bool),
    )
    data = TeacherData(n, 2, 1)
    if size is None:
        data.append(arrays)
    else:
        data.append(TransitionArrays(arrays.first_index, *(getattr(arrays, f)[:size] for f in (
            "episode", "step", "observations", "actions", "rewards", "next_observations",
            "terminated", "truncated"))))
    return data


def test_time_predictor_learns_time_and_is_deterministic() -> None:
    teacher = timed_teacher(2000)
    before = torch.get_rng_state()
    h = train_time_predictor(teacher, epochs=15, batch_size=128, lr=1e-3, seed=3, val_fraction=0.2,
                             hidden_sizes=(32, 32))
    assert torch.equal(torch.get_rng_state(), before)  # the global torch stream is untouched
    assert h.val_mse < 2e-3 and h.train_mse < 2e-3
    grid = np.stack([np.linspace(0.0, 1.0, 11), np.zeros(11)], axis=1)
    pred = h.predict(grid)
    assert np.all((pred >= 0) & (pred <= 1))
    assert np.all(np.diff(pred) > 0), pred
    again = train_time_predictor(teacher, epochs=15, batch_size=128, lr=1e-3, seed=3, val_fraction=0.2,
                                 hidden_sizes=(32, 32))
    for (name, a), (_, b) in zip(h.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.equal(a, b), name
    assert again.val_mse == h.val_mse


class FirstCoordinate(nn.Module):
    """A stand-in predictor: h(s) = s[0]."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs[:, 0]


def tiny_batch() -> Batch:
    return Batch(obs=torch.tensor([[0.1], [0.5]]), act=torch.tensor([[0.0], [1.0]]),
                 rew=torch.tensor([1.0, 2.0]), obs2=torch.tensor([[0.3], [0.4]]),
                 done=torch.tensor([0.0, 1.0]))


@pytest.mark.parametrize(("baseline", "sparse", "expected"), [
    (True, False, [1.0 + 2 * 0.2, 2.0 + 2 * -0.1]),  # r + alpha (h(s') - h(s))
    (False, False, [1.0 + 2 * 0.3, 2.0 + 2 * 0.4]),  # r + alpha h(s')
    (True, True, [2 * 0.2, 2 * -0.1]),  # 0 + alpha (h(s') - h(s))
    (False, True, [2 * 0.3, 2 * 0.4]),  # 0 + alpha h(s')
])
def test_shaping_formula(baseline: bool, sparse: bool, expected: list[float]) -> None:
    # zero_terminal=False: the formula on every row, the terminal second row included.
    batch = tiny_batch()
    shaper = RewardShaper(FirstCoordinate(), alpha=2.0, baseline=baseline, sparse=sparse, zero_terminal=False)
    shaped = shaper.shape(batch)
    torch.testing.assert_close(shaped.rew, torch.tensor(expected))
    assert shaped.rew.dtype == torch.float32
    assert torch.equal(batch.rew, torch.tensor([1.0, 2.0]))  # the input batch is not modified
    assert shaped.obs is batch.obs and shaped.obs2 is batch.obs2 and shaped.done is batch.done


@pytest.mark.parametrize(("baseline", "sparse", "expected"), [
    (True, False, [1.0 + 2 * 0.2, 2.0]),  # the terminal row keeps r, no bonus
    (False, False, [1.0 + 2 * 0.3, 2.0]),
    (True, True, [2 * 0.2, 0.0]),  # sparse: the terminal row's reward is 0
    (False, True, [2 * 0.3, 0.0]),
])
def test_terminal_rows_get_no_bonus_by_default(baseline: bool, sparse: bool, expected: list[float]) -> None:
    # The original's get_revised_reward: r_extra[d == 1] = 0.0, d the (terminated) done flag.
    assert TrainConfig().time_shaping_zero_terminal
    batch = tiny_batch()  # row 0 is not done, row 1 terminated
    shaper = RewardShaper(FirstCoordinate(), alpha=2.0, baseline=baseline, sparse=sparse)
    assert shaper.zero_terminal
    torch.testing.assert_close(shaper.shape(batch).rew, torch.tensor(expected))
    # A (B, 1) done column is read the same way.
    column = Batch(batch.obs, batch.act, batch.rew, batch.obs2, batch.done.reshape(-1, 1))
    torch.testing.assert_close(shaper.shape(column).rew, torch.tensor(expected))


def test_time_predictor_defaults_are_the_originals() -> None:
    # DCUR's bash/train_predictor_time.sh (EP=80) and noise_predictor.py's Adam(lr=1e-4).
    train = TrainConfig()
    assert (train.time_predictor_epochs, train.time_predictor_lr) == (80, 1e-4)


def test_shaping_errors() -> None:
    with pytest.raises(DcurError, match="alpha"):
        RewardShaper(FirstCoordinate(), alpha=0.0)
    with pytest.raises(DcurError, match=r"whole teacher data up front.*--in-process"):
        make_time_shaper(timed_teacher(100, size=40), TrainConfig(time_shaping_alpha=1.0,
                                                                  time_predictor_epochs=1))
    cfg = RunConfig("td3", TrainConfig(), default_algo_config("td3"))
    for override, match in (("time_shaping_alpha=-1", "time_shaping_alpha"),
                            ("time_predictor_epochs=0", "time_predictor_epochs"),
                            ("time_shaping_sparse=true", "time_shaping_sparse needs")):
        with pytest.raises(DcurError, match=match):
            apply_overrides(cfg, [override])
    cfg = apply_overrides(cfg, ["time_shaping_alpha=0.5", "time_shaping_sparse=true",
                                "time_shaping_baseline=false", "time_predictor_epochs=3"])
    assert (cfg.train.time_shaping_alpha, cfg.train.time_shaping_sparse, cfg.train.time_shaping_baseline,
            cfg.train.time_predictor_epochs) == (0.5, True, False, 3)


def test_time_predictor_settings_come_from_the_config() -> None:
    teacher = timed_teacher(300)
    cfg = apply_overrides(RunConfig("td3", TrainConfig(), default_algo_config("td3")), [
        "time_shaping_alpha=0.5", "time_shaping_baseline=false", "time_predictor_epochs=2",
        "time_predictor_hidden_sizes=8,4", "time_predictor_lr=3e-3", "time_predictor_batch_size=32",
        "time_predictor_val_fraction=0", "seed=4",
    ])
    shaper = make_time_shaper(teacher, cfg.train)
    assert (shaper.alpha, shaper.baseline, shaper.sparse, shaper.zero_terminal) == (0.5, False, False, True)
    old_way = apply_overrides(cfg, ["time_shaping_zero_terminal=false", "time_predictor_epochs=1"])
    assert not make_time_shaper(teacher, old_way.train).zero_terminal
    widths = [m.out_features for m in shaper.predictor.net if isinstance(m, nn.Linear)]
    assert widths == [8, 4, 1]
    assert np.isnan(shaper.predictor.val_mse)  # time_predictor_val_fraction=0 holds nothing out
    again = train_time_predictor(teacher, epochs=2, batch_size=32, lr=3e-3, seed=4, val_fraction=0.0,
                                 hidden_sizes=(8, 4))
    for (name, a), (_, b) in zip(shaper.predictor.state_dict().items(), again.state_dict().items(),
                                 strict=True):
        assert torch.equal(a, b), name
    # The defaults of train_time_predictor are TrainConfig's.
    default = make_time_shaper(teacher, TrainConfig(time_shaping_alpha=1.0, time_predictor_epochs=1))
    plain = train_time_predictor(teacher, epochs=1)
    for (name, a), (_, b) in zip(default.predictor.state_dict().items(), plain.state_dict().items(),
                                 strict=True):
        assert torch.equal(a, b), name
    assert [m.out_features for m in plain.net if isinstance(m, nn.Linear)] == [256, 256, 1]


def test_student_with_time_shaping(tmp_path_factory: pytest.TempPathFactory, tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from dcur_ros.cli import main

    bag = tiny_teacher(tmp_path_factory)
    shaped = tmp_path / "shaped"
    assert main([*LEARN, "--bag", str(bag), "--out", str(shaped), "--online", "10",
                 "--set", "time_shaping_alpha=1.0", "--set", "time_predictor_epochs=2"]) == 0

    # With alpha 0 (the default) the shaping code is never entered, so the run is the old one.
    import dcur_ros.appendix.shaping

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("time shaper built with time_shaping_alpha=0")

    monkeypatch.setattr(dcur_ros.appendix.shaping, "make_time_shaper", forbidden)
    plain, explicit = tmp_path / "plain", tmp_path / "explicit"
    assert main([*LEARN, "--bag", str(bag), "--out", str(plain), "--online", "10"]) == 0
    assert main([*LEARN, "--bag", str(bag), "--out", str(explicit), "--online", "10",
                 "--set", "time_shaping_alpha=0", "--set", "time_shaping_baseline=false"]) == 0
    assert progress_rows(plain / "progress.csv") == progress_rows(explicit / "progress.csv")
    assert (plain / "test_returns.csv").read_bytes() == (explicit / "test_returns.csv").read_bytes()

    shaped_rows = progress_rows(shaped / "progress.csv")
    plain_rows = progress_rows(plain / "progress.csv")
    assert [r["gradient_steps"] for r in shaped_rows] == [r["gradient_steps"] for r in plain_rows]
    assert shaped_rows != plain_rows
    assert shaped_rows[0]["loss_q"] != plain_rows[0]["loss_q"]

"""Reordering teacher data by reward / episode return, and `dcur data reorder`."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
import torch

from dcur_ros.appendix.reorder import reorder
from dcur_ros.cli.data import add_data_parser, reorder_bag
from dcur_ros.errors import DcurError
from dcur_ros.transitions import TransitionArrays
from tests.helpers.csvtools import progress_rows
from tests.helpers.pendulum_runs import LEARN, tiny_teacher

torch.set_num_threads(1)


def synthetic(episodes: list[list[float]]) -> TransitionArrays:
    """Transitions of the given episodes' rewards; observation[0] is the original index."""
    rewards = np.array([r for ep in episodes for r in ep], dtype=np.float64)
    n = rewards.shape[0]
    episode = np.concatenate([np.full(len(ep), k, dtype=np.uint32) for k, ep in enumerate(episodes)])
    step = np.concatenate([np.arange(len(ep), dtype=np.uint32) for ep in episodes])
    ends = np.cumsum([len(ep) for ep in episodes]) - 1
    truncated = np.zeros(n, dtype=bool)
    truncated[ends] = True
    obs = np.stack([np.arange(n, dtype=np.float64), rewards], axis=1)
    return TransitionArrays(
        first_index=0, episode=episode, step=step, observations=obs,
        actions=np.arange(n, dtype=np.float64)[:, None] * 0.5, rewards=rewards,
        next_observations=obs + 1.0, terminated=np.zeros(n, dtype=bool), truncated=truncated,
    )


def test_reorder_by_reward_is_a_stable_sort() -> None:
    arrays = synthetic([[3.0, -1.0, 2.0, -1.0], [0.0, 2.0], [-5.0, 3.0, 0.0]])
    out = reorder(arrays, "reward")
    assert out.first_index == 0 and len(out) == len(arrays)
    assert np.all(np.diff(out.rewards) >= 0)
    order = out.observations[:, 0].astype(int)
    assert sorted(order.tolist()) == list(range(len(arrays)))  # a permutation of the rows
    for name in ("episode", "step", "actions", "rewards", "next_observations", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(out, name), getattr(arrays, name)[order])
    # ties keep time order
    for value in (-1.0, 0.0, 2.0, 3.0):
        tied = order[out.rewards == value]
        assert np.all(np.diff(tied) > 0), value


def test_reorder_by_episode_return_keeps_episodes_contiguous() -> None:
    # returns: ep0 = 4, ep1 = -2, ep2 = 4 (tie with ep0), ep3 = 1
    arrays = synthetic([[3.0, 1.0], [-1.0, -1.0, 0.0], [1.0, 1.0, 1.0, 1.0], [1.0]])
    out = reorder(arrays, "episode_return")
    assert out.episode.tolist() == [1, 1, 1, 3, 0, 0, 2, 2, 2, 2]
    # each episode contiguous and in its own time order
    assert out.step.tolist() == [0, 1, 2, 0, 0, 1, 0, 1, 2, 3]
    order = out.observations[:, 0].astype(int)
    assert order.tolist() == [2, 3, 4, 9, 0, 1, 5, 6, 7, 8]
    np.testing.assert_array_equal(out.rewards, arrays.rewards[order])


def test_reorder_rejects_unknown_key_and_bad_rewards() -> None:
    arrays = synthetic([[1.0, 2.0]])
    with pytest.raises(DcurError, match="unknown reorder key 'return'"):
        reorder(arrays, "return")
    arrays.rewards[1] = np.nan
    with pytest.raises(DcurError, match="not finite"):
        reorder(arrays, "reward")


def test_data_reorder_writes_a_verified_bag_students_learn_from(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path
) -> None:
    from dcur_ros.bag.reader import load_teacher_bag
    from dcur_ros.bag.verify import verify_bag
    from dcur_ros.cli import main

    run = tiny_teacher(tmp_path_factory)
    parser = argparse.ArgumentParser(prog="dcur")
    add_data_parser(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "sorted"
    args = parser.parse_args(["data", "reorder", "--by", "reward", str(run), "--out", str(out)])
    assert args.func(args) == 0

    report = verify_bag(out / "bag")
    assert report.ok, report.problems
    source = load_teacher_bag(run / "bag")
    new = load_teacher_bag(out / "bag")
    assert new.provenance["dcur.reordered_by"] == "reward"
    assert new.provenance["dcur.source_bag"] == str((run / "bag").resolve())
    for key in ("dcur.env_id", "dcur.seed", "dcur.algo", "dcur.hyperparameters", "dcur.observation_dim"):
        assert new.provenance[key] == source.provenance[key]
    expected = reorder(source.arrays, "reward")
    assert new.arrays.first_index == 0 and len(new.arrays) == 300
    for name in ("episode", "step", "observations", "actions", "rewards", "next_observations",
                 "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(new.arrays, name), getattr(expected, name))
    assert new.episodes == []
    assert new.evaluations == source.evaluations

    with pytest.raises(DcurError, match="exists"):
        reorder_bag(run, out, "reward")
    reorder_bag(run / "bag", out, "episode_return", overwrite=True)
    again = load_teacher_bag(out / "bag")
    assert again.provenance["dcur.reordered_by"] == "episode_return"
    np.testing.assert_array_equal(again.arrays.rewards, reorder(source.arrays, "episode_return").rewards)
    with pytest.raises(DcurError, match="overwrite the source bag"):
        reorder_bag(run, run, "reward", overwrite=True)

    student = tmp_path / "student"
    assert main([*LEARN, "--bag", str(out), "--out", str(student)]) == 0
    rows = progress_rows(student / "progress.csv")
    assert [r["gradient_steps"] for r in rows] == ["100"]

"""`dcur data export|import`: bags to Minari datasets and D4RL-style HDF5 files and back."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from dcur_ros.bag.reader import load_transitions, read_custom_data
from dcur_ros.cli import main
from dcur_ros.datasets import export_bag, import_dataset
from dcur_ros.errors import DcurError

torch.set_num_threads(1)

ENV = "InvertedPendulum-v5"
# Random actions (start_steps = all of them) and 6-step episodes: the bag has terminated,
# truncated and, because 300 steps do not end on an episode's end, an unfinished last episode.
TEACH = ["teach", "--in-process", "--env", ENV, "--epochs", "1", "--steps-per-epoch", "300",
         "--set", "start_steps=300", "--set", "update_after=100", "--set", "hidden_sizes=16,16",
         "--set", "num_test_episodes=1", "--set", "max_ep_len=6", "--seed", "0", "--no-tensorboard"]
LEARN = ["learn", "--in-process", "--curriculum", "scale:c=1.1", "--epochs", "1", "--steps-per-epoch", "300",
         "--set", "update_after=100", "--set", "num_test_episodes=1", "--set", "hidden_sizes=16,16",
         "--seed", "1"]
FIELDS = ("episode", "step", "observations", "actions", "rewards", "next_observations", "terminated",
          "truncated")
_CACHE: dict[str, Path] = {}


@pytest.fixture
def teacher_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bag of a 300-step InvertedPendulum-v5 teacher (made once per test session)."""
    if "bag" not in _CACHE:
        out = tmp_path_factory.mktemp("datasets_teacher") / "T"
        assert main([*TEACH, "--out", str(out)]) == 0
        _CACHE["bag"] = out / "bag"
    return _CACHE["bag"]


def assert_same_bag(a: Path, b: Path) -> None:
    first, second = load_transitions(a), load_transitions(b)
    assert first.first_index == second.first_index == 0 and len(first) == len(second)
    for name in FIELDS:
        x, y = getattr(first, name), getattr(second, name)
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert read_custom_data(Path(a)) == read_custom_data(Path(b))


def test_the_teacher_bag_has_every_kind_of_episode_end(teacher_bag: Path) -> None:
    arrays = load_transitions(teacher_bag)
    assert arrays.terminated.any() and arrays.truncated.any()
    assert not (arrays.terminated[-1] or arrays.truncated[-1])  # the last episode is unfinished


def test_minari_round_trip_is_exact_and_loads_with_minari(teacher_bag: Path, tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    import minari

    out = tmp_path / "datasets" / "pendulum-teacher-v0"
    assert main(["data", "export", str(teacher_bag.parent), "--format", "minari", "--out", str(out)]) == 0
    assert main(["data", "import", str(out), "--out", str(tmp_path / "back"), "--env", ENV]) == 0
    assert_same_bag(teacher_bag, tmp_path / "back")

    # minari itself, from a local data path, offline
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    dataset = minari.load_dataset("pendulum-teacher-v0")
    arrays = load_transitions(teacher_bag)
    ends = np.flatnonzero(arrays.terminated | arrays.truncated)
    assert dataset.total_steps == len(arrays) and dataset.total_episodes == ends.size + 1
    episodes = list(dataset.iterate_episodes())
    np.testing.assert_array_equal(np.concatenate([e.rewards for e in episodes]), arrays.rewards)
    first = episodes[0]
    assert first.observations.shape == (len(first) + 1, arrays.observation_dim)
    np.testing.assert_array_equal(first.observations[:-1], arrays.observations[:len(first)])
    np.testing.assert_array_equal(first.observations[-1], arrays.next_observations[len(first) - 1])
    assert all(e.terminations[-1] or e.truncations[-1] for e in episodes)  # Minari episodes all end
    metas = list(dataset.storage.get_episode_metadata(range(dataset.total_episodes)))
    assert [bool(m["dcur_unfinished"]) for m in metas] == [False] * ends.size + [True]
    assert [int(m["dcur_episode"]) for m in metas] == sorted(set(arrays.episode.tolist()))
    metadata = dataset.storage.metadata
    assert metadata["dcur_provenance"] == read_custom_data(teacher_bag)
    assert metadata["dcur_provenance"]["dcur.env_id"] == ENV
    assert metadata["dcur_export"]["unfinished_episodes"] == 1
    assert dataset.spec.env_spec.id == ENV and dataset.spec.env_spec.max_episode_steps == 6
    # and the id works for import too
    assert main(["data", "import", "pendulum-teacher-v0", "--minari-path", str(tmp_path / "datasets"),
                 "--out", str(tmp_path / "by_id")]) == 0
    assert_same_bag(teacher_bag, tmp_path / "by_id")


def test_hdf5_round_trip_is_exact_and_reads_with_plain_h5py(teacher_bag: Path, tmp_path: Path) -> None:
    out = tmp_path / "teacher.hdf5"
    assert main(["data", "export", str(teacher_bag), "--format", "hdf5", "--out", str(out)]) == 0
    arrays = load_transitions(teacher_bag)
    custom = read_custom_data(teacher_bag)
    with h5py.File(out, "r") as file:
        assert {"observations", "actions", "rewards", "next_observations", "terminals", "timeouts", "index",
                "episode", "step"} <= set(file)
        n = len(arrays)
        assert file["observations"].shape == (n, arrays.observation_dim)
        assert file["actions"].shape == (n, arrays.action_dim)
        np.testing.assert_array_equal(file["rewards"][()], arrays.rewards)
        np.testing.assert_array_equal(file["next_observations"][()], arrays.next_observations)
        np.testing.assert_array_equal(file["terminals"][()], arrays.terminated)
        np.testing.assert_array_equal(file["timeouts"][()], arrays.truncated)
        np.testing.assert_array_equal(file["index"][()], np.arange(n))
        np.testing.assert_array_equal(file["episode"][()], arrays.episode)
        np.testing.assert_array_equal(file["step"][()], arrays.step)
        assert file.attrs["dcur.env_id"] == ENV and file.attrs["dcur.algo"] == "td3"
        assert file.attrs["dcur.seed"] == "0"
        assert json.loads(file.attrs["dcur.hyperparameters"])["train"]["max_ep_len"] == 6
        assert {k: v for k, v in file.attrs.items() if not k.startswith("dcur_export.")} == custom
    assert main(["data", "import", str(out), "--out", str(tmp_path / "back")]) == 0
    assert_same_bag(teacher_bag, tmp_path / "back")


def test_a_reordered_bag_round_trips_through_both_formats(teacher_bag: Path, tmp_path: Path) -> None:
    """Tuples out of time order (as `dcur data reorder --by reward` makes): runs of one step, mostly."""
    from dcur_ros.datasets.common import write_bag

    arrays = load_transitions(teacher_bag)
    custom = {**read_custom_data(teacher_bag), "dcur.reordered_by": "reward"}
    reordered = write_bag(tmp_path / "R", custom, arrays.take(np.random.default_rng(0).permutation(60), 0))
    summary = export_bag(reordered, "minari", tmp_path / "r-v0")
    assert summary.transitions == 60 and 40 < summary.episodes <= 60
    export_bag(reordered, "hdf5", tmp_path / "r.hdf5")
    import_dataset(tmp_path / "r-v0", tmp_path / "from_minari")
    import_dataset(tmp_path / "r.hdf5", tmp_path / "from_hdf5")
    assert_same_bag(reordered, tmp_path / "from_minari")
    assert_same_bag(reordered, tmp_path / "from_hdf5")


def _foreign_minari(root: Path, monkeypatch: pytest.MonkeyPatch, steps: int = 300) -> str:
    """A Minari dataset made with minari's own API from random InvertedPendulum-v5 episodes (float32)."""
    import gymnasium as gym
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    env = gym.make(ENV)
    env.action_space.seed(0)
    buffers, total = [], 0
    obs, _ = env.reset(seed=0)
    while total < steps:
        observations, actions, rewards, terms, truncs = [obs], [], [], [], []
        while True:
            action = env.action_space.sample()
            obs, reward, terminated, truncated, _ = env.step(action)
            total += 1
            truncated = truncated or total == steps
            observations.append(obs)
            actions.append(action)
            rewards.append(float(reward))
            terms.append(terminated)
            truncs.append(truncated)
            if terminated or truncated:
                break
        buffers.append(EpisodeBuffer(observations=np.stack(observations), actions=np.stack(actions),
                                     rewards=rewards, terminations=terms, truncations=truncs, infos={}))
        obs, _ = env.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # minari asks for an author, a description, ...
        minari.create_dataset_from_buffers("foreign/random-v0", buffers, env=env, algorithm_name="random")
    env.close()
    return "foreign/random-v0"


def test_a_foreign_minari_dataset_imports_and_a_student_learns_from_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from dcur_ros.results.runlog import read_progress

    dataset_id = _foreign_minari(tmp_path / "minari", monkeypatch)
    bag = tmp_path / "bag"
    assert main(["data", "import", dataset_id, "--out", str(bag), "--env", ENV]) == 0
    arrays = load_transitions(bag)
    custom = read_custom_data(bag)
    assert len(arrays) == 300 and arrays.observations.dtype == np.float64
    assert custom["dcur.env_id"] == ENV and custom["dcur.producer"] == "minari import"
    assert json.loads(custom["dcur.action_high"]) == [3.0] and custom["dcur.max_episode_steps"] == "1000"
    assert custom["dcur.source_dataset"] == dataset_id and custom["dcur.source_algorithm"] == "random"
    done = arrays.terminated | arrays.truncated
    assert done[-1] and arrays.episode[-1] == done[:-1].sum()  # episodes numbered 0, 1, ... in order
    going_on = ~done[:-1]
    np.testing.assert_array_equal(arrays.observations[1:][going_on], arrays.next_observations[:-1][going_on])

    student = tmp_path / "student"
    assert main([*LEARN, "--bag", str(bag), "--out", str(student)]) == 0
    rows = read_progress(student)
    assert len(rows) == 1 and rows[0]["window_high"] > 0 and np.isfinite(rows[0]["test_return_mean"])


def test_a_plain_d4rl_style_file_imports_with_env(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 7
    path = tmp_path / "plain.hdf5"
    with h5py.File(path, "w") as file:
        file["observations"] = rng.normal(size=(n, 4)).astype(np.float32)
        file["next_observations"] = rng.normal(size=(n, 4)).astype(np.float32)
        file["actions"] = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
        file["rewards"] = np.ones(n, dtype=np.float32)
        file["terminals"] = np.array([0, 0, 1, 0, 0, 0, 0], dtype=np.float32)
        file["timeouts"] = np.array([0, 0, 0, 0, 0, 1, 0], dtype=bool)
    with pytest.raises(DcurError, match="does not name its environment; pass --env"):
        import_dataset(path, tmp_path / "no_env")
    summary = import_dataset(path, tmp_path / "bag", env=ENV)
    assert (summary.transitions, summary.episodes, summary.unfinished) == (7, 3, 1)
    arrays = load_transitions(tmp_path / "bag")
    assert arrays.episode.tolist() == [0, 0, 0, 1, 1, 1, 2] and arrays.step.tolist() == [0, 1, 2, 0, 1, 2, 0]
    assert read_custom_data(tmp_path / "bag")["dcur.producer"] == "hdf5 import"


# --------------------------------------------------------------------------- bad input


def _exported_hdf5(teacher_bag: Path, path: Path) -> Path:
    export_bag(teacher_bag, "hdf5", path)
    return path


def _one_line_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dcur: error: ") and "\n" not in err, err
    return err


def test_hdf5_import_errors_are_one_line(teacher_bag: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    good = _exported_hdf5(teacher_bag, tmp_path / "good.hdf5")
    arrays = load_transitions(teacher_bag)

    def broken(name: str, change) -> str:
        path = tmp_path / name
        path.write_bytes(good.read_bytes())
        with h5py.File(path, "a") as file:
            change(file)
        return str(path)

    def set_column(key: str, values: np.ndarray):
        def change(file: h5py.File) -> None:
            del file[key]
            file[key] = values
        return change

    missing = broken("missing.hdf5", lambda f: f.__delitem__("rewards"))
    assert "lacks the field rewards" in _one_line_error(
        ["data", "import", missing, "--out", str(tmp_path / "a")], capsys)
    assert "is data of InvertedPendulum-v5, not of --env Hopper-v5" in _one_line_error(
        ["data", "import", str(good), "--out", str(tmp_path / "b"), "--env", "Hopper-v5"], capsys)
    first_end = int(np.flatnonzero(arrays.terminated | arrays.truncated)[0])
    timeouts = arrays.truncated.copy()
    timeouts[first_end - 1] = True  # an episode "ends" one step before it does
    early = broken("early.hdf5", set_column("timeouts", timeouts))
    assert "episode split does not add up: row" in _one_line_error(
        ["data", "import", early, "--out", str(tmp_path / "c")], capsys)
    terminals = arrays.terminated.copy()
    terminals[arrays.terminated] = False
    unended = broken("unended.hdf5", set_column("terminals", terminals))
    assert "with neither a terminal nor a timeout" in _one_line_error(
        ["data", "import", unended, "--out", str(tmp_path / "d")], capsys)
    index = np.arange(len(arrays), dtype=np.uint64)[::-1].copy()
    shuffled = broken("index.hdf5", set_column("index", index))
    assert "index must be 0..N-1" in _one_line_error(
        ["data", "import", shuffled, "--out", str(tmp_path / "e")], capsys)
    short = broken("short.hdf5", set_column("actions", arrays.actions[:-1]))
    assert "actions has shape" in _one_line_error(
        ["data", "import", short, "--out", str(tmp_path / "f")], capsys)
    assert not any((tmp_path / name).exists() for name in "abcdef")


def test_minari_import_errors_are_one_line(teacher_bag: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    good = tmp_path / "good-v0"
    export_bag(teacher_bag, "minari", good)

    def broken(name: str) -> Path:
        path = tmp_path / name
        shutil.copytree(good, path)
        return path

    steps = broken("steps-v0")
    meta_path = steps / "data" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["total_steps"] += 5
    meta_path.write_text(json.dumps(meta))
    assert "the episode lengths do not add up" in _one_line_error(
        ["data", "import", str(steps), "--out", str(tmp_path / "a")], capsys)

    field = broken("field-v0")
    with h5py.File(field / "data" / "main_data.hdf5", "a") as file:
        del file["episode_2"]["rewards"]
    assert "episode 2 lacks the field rewards" in _one_line_error(
        ["data", "import", str(field), "--out", str(tmp_path / "b")], capsys)

    observations = broken("obs-v0")
    with h5py.File(observations / "data" / "main_data.hdf5", "a") as file:
        values = file["episode_1"]["observations"][()]
        del file["episode_1"]["observations"]
        file["episode_1"]["observations"] = values[:-1]
    assert "episode 1 has" in _one_line_error(
        ["data", "import", str(observations), "--out", str(tmp_path / "c")], capsys)

    assert "not of --env Hopper-v5" in _one_line_error(
        ["data", "import", str(good), "--out", str(tmp_path / "d"), "--env", "Hopper-v5"], capsys)
    assert "no Minari dataset nothing-v0" in _one_line_error(
        ["data", "import", "nothing-v0", "--minari-path", str(tmp_path), "--out", str(tmp_path / "e")],
        capsys)
    assert not any((tmp_path / name).exists() for name in "abcde")


def test_outputs_are_never_half_written_or_silently_replaced(teacher_bag: Path, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    dataset = tmp_path / "keep-v0"
    export_bag(teacher_bag, "minari", dataset)
    assert "exists; pass --overwrite" in _one_line_error(
        ["data", "export", str(teacher_bag), "--format", "minari", "--out", str(dataset)], capsys)
    assert "not a Minari dataset id" in _one_line_error(
        ["data", "export", str(teacher_bag), "--format", "minari", "--out", str(tmp_path / "noversion")],
        capsys)
    # a failing export (no such bag) leaves the dataset it would have replaced as it was
    assert "does not exist" in _one_line_error(
        ["data", "export", str(tmp_path / "nobag"), "--format", "minari", "--out", str(dataset),
         "--overwrite"], capsys)
    import_dataset(dataset, tmp_path / "bag")
    # a failing import (env mismatch) leaves the bag it would have replaced readable
    assert "not of --env Hopper-v5" in _one_line_error(
        ["data", "import", str(dataset), "--out", str(tmp_path / "bag"), "--env", "Hopper-v5", "--overwrite"],
        capsys)
    assert_same_bag(teacher_bag, tmp_path / "bag")
    assert not list(tmp_path.glob(".*partial*"))

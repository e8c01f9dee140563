"""Minari datasets: a dcur bag out to one, and a Minari dataset (dcur's or anyone's) into a bag.

Export writes a Minari dataset directory `PATH/data/` (`metadata.json`,
`main_data.hdf5`) with the `minari` package's own storage (`MinariStorage`, data
format "hdf5"), offline: no environment is made and nothing is downloaded. The
directory's name is the dataset id (Minari ids end in `-vN`), so with
`MINARI_DATASETS_PATH` set to PATH's parent `minari.load_dataset(PATH.name)` loads it.

* **Episodes.** One Minari episode per maximal run of consecutive steps of one teacher
  episode (`dcur_ros.datasets.common.segment_starts`); for a teacher's bag in time
  order that is exactly the teacher's episodes, in the teacher's order. Each holds
  `observations` (T+1: the T observations, then the last next observation),
  `actions`, `rewards`, `terminations`, `truncations` (T each), all float64 / bool,
  bit for bit the bag's. The spaces are float64 `Box`es (bounds from the provenance).
* **The unfinished final episode.** A bag is one continuous history, so its last
  episode may have stopped with neither flag. Minari episodes end with one, and
  Minari's own `DataCollector` truncates such an episode; so does the export: its last
  `truncations` entry is set True and the episode's metadata says
  `dcur_unfinished = True`, which the import undoes (exact round trip). The same holds
  for any run that stops without a flag (a reordered bag's runs).
* **Per-episode metadata** (HDF5 attributes of `episode_K`, `storage.get_episode_metadata`):
  `dcur_episode` (the teacher's episode number), `dcur_first_step`, `dcur_first_index`
  (the bag index of its first step) and `dcur_unfinished`.
* **Dataset metadata** (`metadata.json`): Minari's keys (`dataset_id`, `minari_version`,
  `algorithm_name`, `description`, `env_spec` when gymnasium knows the env id, spaces,
  totals), plus `dcur_provenance`, the bag's custom metadata exactly (env id, dims,
  bounds, algo, seed, hyperparameters, version, ...), and `dcur_export`
  (`format_version`, `source_bag`, `transitions`, `episodes`, `unfinished_episodes`).

Import reads a dataset directory, or a dataset id in a local data path (`--minari-path`,
else `MINARI_DATASETS_PATH`, else `~/.minari/datasets`), never downloading. The bag gets
the transitions in the stored order (episode by episode, step by step) with indices
0..N-1; a dcur export gets back its episode numbers, steps, flags and provenance
exactly. Any other dataset must have `Box` spaces; its episodes are numbered 0, 1, ...
in the stored order, and its provenance is made from its env spec and spaces.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from dcur_ros.bag.schema import decode_provenance
from dcur_ros.datasets.common import (
    REORDERED_KEY,
    DatasetSummary,
    check_env,
    check_finite,
    check_provenance_dims,
    load_source_bag,
    replacing,
    segment_starts,
    spec_custom_data,
    write_bag,
)
from dcur_ros.errors import DcurError, one_line
from dcur_ros.transitions import TransitionArrays

FORMAT_VERSION = 1
PROVENANCE_KEY = "dcur_provenance"
EXPORT_KEY = "dcur_export"
EPISODE_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")
METADATA_FILE = "metadata.json"


# --------------------------------------------------------------------------- export


def check_dataset_id(dataset_id: str, out: Path) -> str:
    """`dataset_id` if it is a Minari id (`(namespace/)name-vN`) that `out` ends with."""
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):
        raise DcurError(f"{dataset_id!r} is not a Minari dataset id ((namespace/)name-vN): name the output "
                        f"directory like {out.name}-v0, or pass --dataset-id") from None
    parts = Path(dataset_id).parts
    if Path(os.path.abspath(out)).parts[-len(parts):] != parts:
        raise DcurError(f"--out {out} must end with the dataset id {dataset_id}, so that minari.load_dataset "
                        "finds it in a local data path")
    return dataset_id


def _spaces(custom_data: dict[str, str], observation_dim: int, action_dim: int) -> tuple[Any, Any]:
    from gymnasium.spaces import Box

    provenance = decode_provenance(custom_data)
    low, high = provenance.get("dcur.action_low"), provenance.get("dcur.action_high")
    if not (isinstance(low, tuple) and isinstance(high, tuple) and len(low) == len(high) == action_dim):
        low, high = (-np.inf,) * action_dim, (np.inf,) * action_dim
    observation_space = Box(-np.inf, np.inf, shape=(observation_dim,), dtype=np.float64)
    action_space = Box(np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64),
                       dtype=np.float64)
    return observation_space, action_space


def _env_spec(custom_data: dict[str, str]) -> Any:
    """gymnasium's spec of the bag's env (with the bag's episode limit), or None if it is not registered."""
    import dataclasses

    import gymnasium as gym

    env_id = custom_data.get("dcur.env_id", "")
    if not env_id:
        return None
    try:
        spec = gym.spec(env_id)
    except Exception:  # not registered here (a robot's env id, say): the dataset just has no env spec
        return None
    limit = custom_data.get("dcur.max_episode_steps", "")
    if limit.strip().isdigit() and int(limit) > 0:
        spec = dataclasses.replace(spec, max_episode_steps=int(limit))
    return spec


def export_minari(source: Path | str, out: Path | str, dataset_id: str | None = None,
                  overwrite: bool = False) -> DatasetSummary:
    """Write the bag `source` as the Minari dataset directory `out` (see the module docstring)."""
    import warnings

    from minari import MinariDataset
    from minari import __version__ as minari_version
    from minari.data_collector.episode_buffer import EpisodeBuffer
    from minari.dataset.minari_storage import MinariStorage

    out = Path(out)
    dataset_id = check_dataset_id(dataset_id or out.name, out)
    if out.exists() and overwrite and not (out / "data" / METADATA_FILE).is_file():
        raise DcurError(f"refusing to overwrite {out}: it is not a Minari dataset directory")
    bag = load_source_bag(source)
    arrays = bag.arrays
    n = len(arrays)
    starts = segment_starts(arrays)
    ends = np.append(starts[1:], n)
    obs = np.ascontiguousarray(arrays.observations, dtype=np.float64)
    nxt = np.ascontiguousarray(arrays.next_observations, dtype=np.float64)
    actions = np.ascontiguousarray(arrays.actions, dtype=np.float64)
    rewards = np.ascontiguousarray(arrays.rewards, dtype=np.float64)
    buffers, episode_metadata = [], []
    for start, end in zip(starts.tolist(), ends.tolist(), strict=True):
        terminations = np.asarray(arrays.terminated[start:end], dtype=bool).copy()
        truncations = np.asarray(arrays.truncated[start:end], dtype=bool).copy()
        unfinished = not (terminations[-1] or truncations[-1])
        if unfinished:
            truncations[-1] = True  # as Minari's DataCollector does; dcur_unfinished lets import undo it
        buffers.append(EpisodeBuffer(
            observations=np.concatenate([obs[start:end], nxt[end - 1:end]]), actions=actions[start:end],
            rewards=rewards[start:end], terminations=terminations, truncations=truncations, infos={}))
        episode_metadata.append({"dcur_episode": int(arrays.episode[start]),
                                 "dcur_first_step": int(arrays.step[start]),
                                 "dcur_first_index": int(start), "dcur_unfinished": bool(unfinished)})
    unfinished_count = sum(m["dcur_unfinished"] for m in episode_metadata)
    custom = dict(bag.custom_data)
    observation_space, action_space = _spaces(custom, arrays.observation_dim, arrays.action_dim)
    algo = custom.get("dcur.algo", "")
    env_id = custom.get("dcur.env_id", "?")
    reordered = custom.get(REORDERED_KEY)
    description = (f"dcur-ros teacher data: {n} transitions of {env_id} from bag {bag.path.resolve()}"
                   + (f", reordered by {reordered}" if reordered else ", in the teacher's time order"))
    metadata: dict[str, Any] = {
        "dataset_id": dataset_id,
        "minari_version": minari_version,
        "algorithm_name": f"dcur {algo} teacher" if algo else "dcur teacher",
        "description": description,
        PROVENANCE_KEY: custom,
        EXPORT_KEY: {"format_version": FORMAT_VERSION, "source_bag": str(bag.path.resolve()),
                     "transitions": n, "episodes": len(buffers), "unfinished_episodes": unfinished_count},
    }
    with replacing(out, overwrite) as tmp:
        data_path = tmp.resolve() / "data"  # absolute: Minari's dataset_size sums a glob of it
        try:
            data_path.mkdir(parents=True)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                storage = MinariStorage.new(data_path, observation_space=observation_space,
                                            action_space=action_space, env_spec=_env_spec(custom),
                                            data_format="hdf5", jpeg_encoding=False)
            storage.update_metadata(metadata)
            storage.update_episodes(buffers)
            storage.update_episode_metadata(episode_metadata, range(len(buffers)))
            MinariDataset(data_path)  # it loads as Minari reads it
        except OSError as exc:
            raise DcurError(f"cannot write Minari dataset {out}: {one_line(exc)}") from None
    return DatasetSummary(path=out, transitions=n, episodes=len(buffers), unfinished=unfinished_count,
                          dataset_id=dataset_id)


# --------------------------------------------------------------------------- import


def local_data_path(data_path: Path | str | None = None) -> Path:
    """Where Minari keeps local datasets: `data_path`, else MINARI_DATASETS_PATH, else ~/.minari/datasets."""
    if data_path:
        return Path(data_path)
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def find_minari_dataset(dataset: Path | str, data_path: Path | str | None = None) -> Path:
    """The data directory (holding metadata.json) of a dataset directory or of an id in a local data path."""
    path = Path(dataset)
    if path.is_dir():
        for candidate in (path, path / "data"):
            if (candidate / METADATA_FILE).is_file():
                return candidate
        raise DcurError(f"{path} is not a Minari dataset directory (it has no data/{METADATA_FILE})")
    if path.exists():
        raise DcurError(f"{path} is a file, not a Minari dataset directory")
    root = local_data_path(data_path)
    candidate = root / str(dataset) / "data"
    if (candidate / METADATA_FILE).is_file():
        return candidate
    raise DcurError(f"no Minari dataset {dataset}: not a directory, and not in the local data path {root} "
                    "(dcur never downloads datasets)")


def _precheck_hdf5(data_path: Path, where: str, total_episodes: int) -> None:
    """Name a missing episode or field before Minari trips over it (its HDF5 storage)."""
    import h5py

    main = data_path / "main_data.hdf5"
    if not main.is_file():
        raise DcurError(f"{where} has no main_data.hdf5")
    try:
        with h5py.File(main, "r") as file:
            groups = [key for key in file if key.startswith("episode_")]
            if len(groups) != total_episodes:
                raise DcurError(f"{where}: the episodes do not add up: it holds {len(groups)} episodes, its "
                                f"metadata says total_episodes {total_episodes}")
            for k in range(total_episodes):
                group = file.get(f"episode_{k}")
                if not isinstance(group, h5py.Group):
                    raise DcurError(f"{where} lacks episode_{k} (total_episodes is {total_episodes})")
                for key in EPISODE_KEYS:
                    if key not in group:
                        raise DcurError(f"{where}: episode {k} lacks the field {key}")
    except OSError as exc:
        raise DcurError(f"{where}: cannot read main_data.hdf5: {one_line(exc)}") from None


def _box(space: Any, what: str, where: str) -> int:
    from gymnasium.spaces import Box

    if not isinstance(space, Box):
        raise DcurError(f"{where}: its {what} space is {type(space).__name__}; dcur needs a Box")
    return int(np.prod(space.shape))


def _foreign_custom_data(metadata: dict[str, Any], where: str, env: str | None, source: str,
                         observation_dim: int, action_dim: int, action_space: Any) -> dict[str, str]:
    env_spec: dict[str, Any] = {}
    text = metadata.get("env_spec")
    if isinstance(text, str):
        try:
            env_spec = dict(json.loads(text))
        except (ValueError, TypeError):
            env_spec = {}
    env_id = check_env(where, str(env_spec.get("id") or ""), env)
    low, high = np.ravel(action_space.low), np.ravel(action_space.high)
    finite = bool(np.all(np.isfinite(low)) and np.all(np.isfinite(high)))
    custom = spec_custom_data(env_id, observation_dim, action_dim, low if finite else None,
                              high if finite else None, env_spec.get("max_episode_steps"))
    custom["dcur.producer"] = "minari import"
    custom["dcur.source_dataset"] = source
    if isinstance(metadata.get("algorithm_name"), str):
        custom["dcur.source_algorithm"] = metadata["algorithm_name"]
    return custom


def import_minari(dataset: Path | str, out: Path | str, env: str | None = None,
                  data_path: Path | str | None = None, overwrite: bool = False) -> DatasetSummary:
    """Write the Minari dataset `dataset` as the bag `out` (see the module docstring)."""
    from minari import MinariDataset

    data_dir = find_minari_dataset(dataset, data_path)
    where = f"Minari dataset {dataset}"
    try:
        minari_dataset = MinariDataset(data_dir)
        metadata = minari_dataset.storage.metadata
    except DcurError:
        raise
    except Exception as exc:
        raise DcurError(f"{where} is unreadable: {one_line(exc)}") from None
    for key in ("total_episodes", "total_steps"):
        if not isinstance(metadata.get(key), int):
            raise DcurError(f"{where}: its metadata lacks {key}")
    total_episodes, total_steps = int(metadata["total_episodes"]), int(metadata["total_steps"])
    if total_episodes == 0:
        raise DcurError(f"{where} has no episodes")
    observation_dim = _box(minari_dataset.observation_space, "observation", where)
    action_dim = _box(minari_dataset.action_space, "action", where)
    if metadata.get("data_format", "hdf5") == "hdf5":
        _precheck_hdf5(data_dir, where, total_episodes)

    provenance = metadata.get(PROVENANCE_KEY)
    if isinstance(provenance, dict):
        custom = {str(k): str(v) for k, v in provenance.items()}
        env_id = check_env(where, custom.get("dcur.env_id", ""), env)
        custom.setdefault("dcur.env_id", env_id)
        check_provenance_dims(where, custom, observation_dim, action_dim)
    else:
        custom = _foreign_custom_data(metadata, where, env, str(metadata.get("dataset_id") or dataset),
                                      observation_dim, action_dim, minari_dataset.action_space)

    parts = _read_episodes(minari_dataset, where, total_episodes, observation_dim, action_dim)
    steps = sum(len(p["rewards"]) for p in parts)
    if steps != total_steps:
        raise DcurError(f"{where}: the episode lengths do not add up: its episodes hold {steps} steps, its "
                        f"metadata says total_steps {total_steps}")
    export = metadata.get(EXPORT_KEY)
    if isinstance(export, dict) and export.get("transitions") not in (None, steps):
        raise DcurError(f"{where}: the episode lengths do not add up: its episodes hold {steps} steps, "
                        f"{EXPORT_KEY} says {export.get('transitions')} transitions")
    arrays = TransitionArrays(
        first_index=0,
        episode=np.concatenate([p["episode"] for p in parts]).astype(np.uint32),
        step=np.concatenate([p["step"] for p in parts]).astype(np.uint32),
        observations=np.concatenate([p["observations"][:-1] for p in parts]),
        actions=np.concatenate([p["actions"] for p in parts]),
        rewards=np.concatenate([p["rewards"] for p in parts]),
        next_observations=np.concatenate([p["observations"][1:] for p in parts]),
        terminated=np.concatenate([p["terminations"] for p in parts]),
        truncated=np.concatenate([p["truncations"] for p in parts]),
    )
    write_bag(out, custom, arrays, overwrite=overwrite)
    unfinished = sum(not (p["terminations"][-1] or p["truncations"][-1]) for p in parts)
    return DatasetSummary(path=Path(out), transitions=steps, episodes=len(parts), unfinished=unfinished,
                          dataset_id=str(metadata.get("dataset_id") or ""))


def _read_episodes(minari_dataset: Any, where: str, total_episodes: int, observation_dim: int,
                   action_dim: int) -> list[dict[str, Any]]:
    """Every episode as float64/bool arrays with its episode numbers and steps, checked."""
    storage = minari_dataset.storage
    indices = range(total_episodes)
    parts: list[dict[str, Any]] = []
    index = 0
    k = 0
    try:
        metas = [dict(meta) for meta in storage.get_episode_metadata(indices)]
        for k, episode in enumerate(storage.get_episodes(indices)):
            parts.append(_episode(episode, metas[k], k, index, where, observation_dim, action_dim))
            index += len(parts[-1]["rewards"])
    except DcurError:
        raise
    except Exception as exc:
        raise DcurError(f"{where}: episode {k} is unreadable: {one_line(exc)}") from None
    return parts


def _episode(episode: dict[str, Any], meta: dict[str, Any], k: int, index: int, where: str,
             observation_dim: int, action_dim: int) -> dict[str, Any]:
    here = f"{where}: episode {k}"
    for key in EPISODE_KEYS:
        if episode.get(key) is None:
            raise DcurError(f"{here} lacks the field {key}")
    rewards = np.asarray(episode["rewards"], dtype=np.float64).reshape(-1)
    steps = rewards.shape[0]
    if steps == 0:
        raise DcurError(f"{here} has no steps")
    observations = np.asarray(episode["observations"], dtype=np.float64)
    actions = np.asarray(episode["actions"], dtype=np.float64)
    terminations = np.asarray(episode["terminations"]).reshape(-1)
    truncations = np.asarray(episode["truncations"]).reshape(-1)
    if observations.shape[0] != steps + 1:
        raise DcurError(f"{here} has {observations.shape[0]} observations for {steps} rewards "
                        f"(a Minari episode has one more observation than steps)")
    for name, values in (("actions", actions), ("terminations", terminations), ("truncations", truncations)):
        if values.shape[0] != steps:
            raise DcurError(f"{here} has {values.shape[0]} {name} for {steps} rewards")
    observations = observations.reshape(steps + 1, -1)
    actions = actions.reshape(steps, -1)
    if observations.shape[1] != observation_dim or actions.shape[1] != action_dim:
        raise DcurError(f"{here} has observations of {observations.shape[1]} and actions of "
                        f"{actions.shape[1]} values; its spaces say {observation_dim} and {action_dim}")
    for name, values in (("observations", observations), ("actions", actions), ("rewards", rewards)):
        check_finite(here, name, values)
    terminations, truncations = terminations.astype(bool), truncations.astype(bool)
    early = np.flatnonzero((terminations | truncations)[:-1])
    if early.size:
        kind = "terminated" if terminations[early[0]] else "truncated"
        raise DcurError(f"{here} ends at step {int(early[0])} ({kind}) but goes on to {steps} steps")
    unfinished = False
    if "dcur_first_index" in meta:
        if int(meta["dcur_first_index"]) != index:
            raise DcurError(f"{where}: the episode lengths do not add up: episode {k} starts at index "
                            f"{index}, its metadata says {int(meta['dcur_first_index'])}")
        number = int(meta.get("dcur_episode", k))
        first_step = int(meta.get("dcur_first_step", 0))
        unfinished = bool(meta.get("dcur_unfinished", False))
        if unfinished:
            if not truncations[-1] or terminations[-1]:
                raise DcurError(f"{here} is flagged dcur_unfinished but its last step is not a truncation")
            truncations[-1] = False
    else:
        number, first_step = k, 0
    return {"observations": observations, "actions": actions, "rewards": rewards,
            "terminations": terminations, "truncations": truncations,
            "episode": np.full(steps, number, dtype=np.int64),
            "step": first_step + np.arange(steps, dtype=np.int64)}

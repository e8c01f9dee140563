"""D4RL-style HDF5: a dcur bag out to one flat file, and such a file into a bag.

The file (plain h5py reads it; one row per transition, in the bag's order, row i is
bag index i):

| dataset | shape, dtype | what |
|---|---|---|
| `observations` | (N, obs_dim) float64 | the observation |
| `actions` | (N, act_dim) float64 | the action |
| `rewards` | (N,) float64 | the reward |
| `next_observations` | (N, obs_dim) float64 | the next observation |
| `terminals` | (N,) bool | terminated (D4RL's name) |
| `timeouts` | (N,) bool | truncated, by a time limit (D4RL's name) |
| `index` | (N,) uint64 | the bag index, 0..N-1 |
| `episode` | (N,) uint32 | the teacher's episode number |
| `step` | (N,) uint32 | the step within that episode |

The root attributes are the bag's provenance, its custom metadata key by key exactly
(`dcur.env_id`, `dcur.observation_dim`, `dcur.action_dim`, `dcur.action_low`,
`dcur.action_high`, `dcur.seed`, `dcur.algo`, `dcur.hyperparameters` (JSON),
`dcur.version`, ...), plus `dcur_export.format` ("d4rl"), `dcur_export.format_version`
and `dcur_export.source_bag`. Values are float64, not D4RL's float32, so nothing is
rounded. An unfinished final episode (the teacher stopped mid-episode) ends with
`terminals` and `timeouts` both False, as in the bag: the file simply ends there,
and `episode` says which episode its rows belong to.

Import needs `observations`, `actions`, `rewards`, `next_observations` and
`terminals`; `timeouts` (default all False), `index` (must be 0..N-1: rows are taken
in the stored order), `episode` and `step` are optional. Without `episode`, a new
episode starts after each terminal or timeout. With it, the split is checked (unless
the provenance says the bag was reordered): an episode is one run of rows whose steps
count up by one, ending exactly at a terminal or timeout (only the last may stop
without one). The env id is `dcur.env_id`, or `--env` for a file without one; other
root attributes are kept as provenance.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dcur_ros.datasets.common import (
    REORDERED_KEY,
    DatasetSummary,
    check_env,
    check_episode_split,
    check_finite,
    check_provenance_dims,
    check_unsigned,
    episodes_from_done,
    load_source_bag,
    replacing,
    steps_within,
    write_bag,
)
from dcur_ros.errors import DcurError, one_line
from dcur_ros.transitions import TransitionArrays

FORMAT = "d4rl"
FORMAT_VERSION = 1
EXPORT_PREFIX = "dcur_export."
REQUIRED = ("observations", "actions", "rewards", "next_observations", "terminals")


def export_hdf5(source: Path | str, out: Path | str, overwrite: bool = False) -> DatasetSummary:
    """Write the bag `source` as the D4RL-style HDF5 file `out` (see the module docstring)."""
    import h5py

    out = Path(out)
    if out.exists() and overwrite and not out.is_file():
        raise DcurError(f"refusing to overwrite {out}: it is not a file")
    bag = load_source_bag(source)
    a = bag.arrays
    n = len(a)
    columns: dict[str, np.ndarray] = {
        "observations": np.asarray(a.observations, dtype=np.float64),
        "actions": np.asarray(a.actions, dtype=np.float64),
        "rewards": np.asarray(a.rewards, dtype=np.float64),
        "next_observations": np.asarray(a.next_observations, dtype=np.float64),
        "terminals": np.asarray(a.terminated, dtype=bool),
        "timeouts": np.asarray(a.truncated, dtype=bool),
        "index": np.arange(n, dtype=np.uint64),
        "episode": np.asarray(a.episode, dtype=np.uint32),
        "step": np.asarray(a.step, dtype=np.uint32),
    }
    with replacing(out, overwrite) as tmp, h5py.File(tmp, "w") as file:
        for key, values in columns.items():
            file.create_dataset(key, data=values)
        for key, value in bag.custom_data.items():
            file.attrs[key] = value
        file.attrs[EXPORT_PREFIX + "format"] = FORMAT
        file.attrs[EXPORT_PREFIX + "format_version"] = FORMAT_VERSION
        file.attrs[EXPORT_PREFIX + "source_bag"] = str(bag.path.resolve())
    episodes = np.concatenate([[True], a.episode[1:] != a.episode[:-1]]).sum() if n else 0
    done = np.asarray(a.terminated, dtype=bool) | np.asarray(a.truncated, dtype=bool)
    return DatasetSummary(path=out, transitions=n, episodes=int(episodes),
                          unfinished=int(n > 0 and not done[-1]))


def _attr_text(value: Any) -> str:
    import json

    if isinstance(value, bytes):
        return value.decode("utf8", errors="replace")
    if isinstance(value, str):
        return value
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    try:
        return json.dumps(value, sort_keys=True)
    except (TypeError, ValueError):
        return str(value)


def _flag(where: str, name: str, values: np.ndarray, n: int) -> np.ndarray:
    values = values.reshape(-1) if values.ndim == 2 and values.shape[1] == 1 else values
    if values.shape != (n,):
        raise DcurError(f"{where}: {name} has shape {values.shape}, expected ({n},)")
    if values.dtype != bool and not np.all((values == 0) | (values == 1)):
        raise DcurError(f"{where}: {name} holds values other than 0 and 1")
    return values.astype(bool)


def read_hdf5(path: Path | str, env: str | None = None) -> tuple[dict[str, str], TransitionArrays]:
    """(provenance strings, transitions) of a D4RL-style HDF5 file, checked (see the module docstring)."""
    import h5py

    path = Path(path)
    where = f"HDF5 file {path}"
    if not path.is_file():
        raise DcurError(f"{where} does not exist" if not path.exists() else f"{path} is not a file")
    try:
        file = h5py.File(path, "r")
    except OSError as exc:
        raise DcurError(f"{path} is not a readable HDF5 file: {one_line(exc)}") from None
    with file:
        if "observations" not in file and any(key.startswith("episode_") for key in file):
            raise DcurError(f"{path} looks like a Minari dataset's data file: import its dataset directory")
        for key in REQUIRED:
            if key not in file:
                raise DcurError(f"{where} lacks the field {key} (a D4RL-style file has "
                                f"{', '.join(REQUIRED)} and optionally timeouts, index, episode, step)")
        data: dict[str, np.ndarray] = {}
        for key in (*REQUIRED, "timeouts", "index", "episode", "step"):
            if key in file:
                item = file[key]
                if not isinstance(item, h5py.Dataset):
                    raise DcurError(f"{where}: {key} is not a dataset")
                try:
                    data[key] = np.asarray(item[()])
                except (OSError, ValueError, TypeError) as exc:
                    raise DcurError(f"{where}: cannot read {key}: {one_line(exc)}") from None
        attrs = {str(k): _attr_text(v) for k, v in file.attrs.items()}

    for key, values in data.items():
        if values.dtype.kind not in "biuf":
            raise DcurError(f"{where}: {key} holds {values.dtype} values, not numbers")
    observations, next_observations = data["observations"], data["next_observations"]
    if observations.ndim != 2:
        raise DcurError(f"{where}: observations has shape {observations.shape}, expected (N, obs_dim)")
    n, observation_dim = observations.shape
    if n == 0:
        raise DcurError(f"{where} has no transitions")
    if next_observations.shape != observations.shape:
        raise DcurError(f"{where}: next_observations has shape {next_observations.shape}, observations "
                        f"{observations.shape}")
    actions = data["actions"]
    if actions.ndim == 1:
        actions = actions.reshape(-1, 1)
    if actions.ndim != 2 or actions.shape[0] != n:
        raise DcurError(f"{where}: actions has shape {data['actions'].shape}, expected ({n}, act_dim)")
    rewards = data["rewards"]
    rewards = rewards.reshape(-1) if rewards.ndim == 2 and rewards.shape[1] == 1 else rewards
    if rewards.shape != (n,):
        raise DcurError(f"{where}: rewards has shape {data['rewards'].shape}, expected ({n},)")
    terminals = _flag(where, "terminals", data["terminals"], n)
    timeouts = _flag(where, "timeouts", data["timeouts"], n) if "timeouts" in data else np.zeros(n, bool)
    observations, next_observations = observations.astype(np.float64), next_observations.astype(np.float64)
    actions, rewards = actions.astype(np.float64), rewards.astype(np.float64)
    for name, values in (("observations", observations), ("actions", actions), ("rewards", rewards),
                         ("next_observations", next_observations)):
        check_finite(where, name, values)
    if "index" in data:
        index = check_unsigned(where, "index", data["index"].reshape(-1), 2**63)
        if index.shape != (n,):
            raise DcurError(f"{where}: index has {index.shape[0]} rows, observations {n}")
        bad = np.flatnonzero(index != np.arange(n))
        if bad.size:
            row = int(bad[0])
            raise DcurError(f"{where}: index of row {row} is {int(index[row])}; rows are imported in their "
                            "stored order, so index must be 0..N-1")

    custom = {k: v for k, v in attrs.items() if not k.startswith(EXPORT_PREFIX)}
    reordered = REORDERED_KEY in custom
    if "episode" in data:
        episode = check_unsigned(where, "episode", data["episode"].reshape(-1))
        if episode.shape != (n,):
            raise DcurError(f"{where}: episode has {episode.shape[0]} rows, observations {n}")
        if "step" in data:
            step = check_unsigned(where, "step", data["step"].reshape(-1))
        else:
            step = steps_within(episode)
        if step.shape != (n,):
            raise DcurError(f"{where}: step has {step.shape[0]} rows, observations {n}")
        if not reordered:
            check_episode_split(where, episode, step, terminals, timeouts)
    elif "step" in data:
        raise DcurError(f"{where} has step but no episode")
    else:
        episode, step = episodes_from_done(terminals, timeouts)

    ours = EXPORT_PREFIX + "format" in attrs
    env_id = check_env(where, custom.get("dcur.env_id", ""), env)
    custom.setdefault("dcur.env_id", env_id)
    if not ours:
        custom.setdefault("dcur.observation_dim", str(observation_dim))
        custom.setdefault("dcur.action_dim", str(actions.shape[1]))
        custom.setdefault("dcur.producer", "hdf5 import")
        custom.setdefault("dcur.source_dataset", str(path.resolve()))
    check_provenance_dims(where, custom, observation_dim, actions.shape[1])
    arrays = TransitionArrays(first_index=0, episode=episode.astype(np.uint32), step=step.astype(np.uint32),
                              observations=observations, actions=actions, rewards=rewards,
                              next_observations=next_observations, terminated=terminals, truncated=timeouts)
    return custom, arrays


def import_hdf5(path: Path | str, out: Path | str, env: str | None = None,
                overwrite: bool = False) -> DatasetSummary:
    """Write the D4RL-style HDF5 file `path` as the bag `out`, rows in their stored order."""
    custom, arrays = read_hdf5(path, env)
    write_bag(out, custom, arrays, overwrite=overwrite)
    n = len(arrays)
    episodes = int(np.concatenate([[True], arrays.episode[1:] != arrays.episode[:-1]]).sum())
    unfinished = int(not (arrays.terminated[-1] or arrays.truncated[-1]))
    return DatasetSummary(path=Path(out), transitions=n, episodes=episodes, unfinished=unfinished)

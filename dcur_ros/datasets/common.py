"""What both dataset formats share: the source bag, the episode split, the new bag, safe outputs.

A dcur bag is one continuous history in the teacher's time order: transition i has
index i, the `episode` it belongs to and its `step` in that episode. Every episode
but the last ends with `terminated` or `truncated` set; the last one may be
unfinished (neither), because the teacher stopped mid-episode.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dcur_ros.bag.reader import load_transitions, read_custom_data
from dcur_ros.bag.schema import decode_provenance, encode_provenance
from dcur_ros.bag.writer import BagWriter
from dcur_ros.errors import DcurError
from dcur_ros.run import resolve_bag_path
from dcur_ros.transitions import TransitionArrays

REORDERED_KEY = "dcur.reordered_by"
"""Provenance key of a bag written by `dcur data reorder`: its episode/step fields are not a time order."""


@dataclass(frozen=True)
class DatasetSummary:
    """What an export or import wrote."""

    path: Path
    transitions: int
    episodes: int
    unfinished: int
    """Episodes that stop with neither terminated nor truncated (in the bag's terms)."""
    dataset_id: str = ""


@dataclass
class SourceBag:
    """A bag to export: its transitions and its provenance exactly as stored (custom_data strings)."""

    path: Path
    arrays: TransitionArrays
    custom_data: dict[str, str]

    @property
    def provenance(self) -> dict[str, object]:
        return decode_provenance(self.custom_data)

    @property
    def env_id(self) -> str:
        return self.custom_data.get("dcur.env_id", "")


def load_source_bag(source: Path | str) -> SourceBag:
    """The bag at `source` (a bag directory or a `dcur teach` run directory), checked whole."""
    path = resolve_bag_path(Path(source))
    arrays = load_transitions(path).check_from_zero(f"bag {path}")
    return SourceBag(path=path, arrays=arrays, custom_data=read_custom_data(path))


def done_flags(arrays: TransitionArrays) -> np.ndarray:
    return np.asarray(arrays.terminated, dtype=bool) | np.asarray(arrays.truncated, dtype=bool)


def segment_starts(arrays: TransitionArrays) -> np.ndarray:
    """Rows that start a Minari episode: a maximal run of consecutive steps of one episode.

    A run ends after a terminated or truncated row, and before a row whose episode,
    step (not previous + 1) or observation (not, bit for bit, the previous row's
    next observation) does not continue it. For a teacher's bag in time order these
    runs are exactly the teacher's episodes.
    """
    n = len(arrays)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    episode = np.asarray(arrays.episode, dtype=np.int64)
    step = np.asarray(arrays.step, dtype=np.int64)
    obs = np.ascontiguousarray(arrays.observations, dtype=np.float64)
    nxt = np.ascontiguousarray(arrays.next_observations, dtype=np.float64)
    breaks = done_flags(arrays)[:-1].copy()
    breaks |= episode[1:] != episode[:-1]
    breaks |= step[1:] != step[:-1] + 1
    breaks |= (obs[1:].view(np.uint64) != nxt[:-1].view(np.uint64)).any(axis=1)
    return np.concatenate([[0], np.flatnonzero(breaks) + 1]).astype(np.int64)


def check_episode_split(where: str, episode: np.ndarray, step: np.ndarray, terminated: np.ndarray,
                        truncated: np.ndarray) -> None:
    """DcurError unless the episode ids, steps and done flags tell the same story, in time order.

    An episode is a run of rows with one id, its steps counting up by one; it ends
    exactly at a terminated/truncated row (only the last episode may stop without one),
    and its id does not come back later.
    """
    n = episode.shape[0]
    if n < 2:
        return
    episode = episode.astype(np.int64)
    step = step.astype(np.int64)
    done = terminated.astype(bool) | truncated.astype(bool)
    changes = episode[1:] != episode[:-1]
    ended = np.flatnonzero(done[:-1] & ~changes)
    if ended.size:
        row = int(ended[0])
        kind = "terminal" if terminated[row] else "timeout"
        raise DcurError(f"{where}: the episode split does not add up: row {row} is a {kind} but row "
                        f"{row + 1} continues episode {int(episode[row])}")
    unended = np.flatnonzero(changes & ~done[:-1])
    if unended.size:
        row = int(unended[0])
        raise DcurError(f"{where}: the episode split does not add up: episode {int(episode[row])} ends at "
                        f"row {row} with neither a terminal nor a timeout (row {row + 1} is episode "
                        f"{int(episode[row + 1])})")
    skipped = np.flatnonzero(~changes & (step[1:] != step[:-1] + 1))
    if skipped.size:
        row = int(skipped[0]) + 1
        raise DcurError(f"{where}: the episode split does not add up: row {row} is step {int(step[row])} of "
                        f"episode {int(episode[row])}, but the previous row is step {int(step[row - 1])}")
    starts = np.concatenate([[0], np.flatnonzero(changes) + 1])
    ids, counts = np.unique(episode[starts], return_counts=True)
    if np.any(counts > 1):
        again = int(ids[np.argmax(counts > 1)])
        raise DcurError(f"{where}: the episode split does not add up: episode {again} is not one run of "
                        "consecutive rows")


def episodes_from_done(terminated: np.ndarray, truncated: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(episode, step) of each row when only the done flags split the data: a new episode after each."""
    n = terminated.shape[0]
    done = terminated.astype(bool) | truncated.astype(bool)
    episode = np.zeros(n, dtype=np.int64)
    episode[1:] = np.cumsum(done[:-1])
    starts = np.concatenate([[0], np.flatnonzero(done[:-1]) + 1])
    step = np.arange(n, dtype=np.int64) - np.repeat(starts, np.diff(np.append(starts, n)))
    return episode, step


def steps_within(episode: np.ndarray) -> np.ndarray:
    """Each row's step in its run of equal episode ids (0, 1, ... from the run's first row)."""
    n = episode.shape[0]
    starts = np.concatenate([[0], np.flatnonzero(episode[1:] != episode[:-1]) + 1]) if n else np.zeros(0, int)
    return np.arange(n, dtype=np.int64) - np.repeat(starts, np.diff(np.append(starts, n)))


def check_unsigned(where: str, name: str, values: np.ndarray, limit: int = 2**32) -> np.ndarray:
    """`values` as int64 if they are integers in [0, limit); DcurError otherwise."""
    whole_floats = values.dtype.kind == "f" and bool(np.all(np.isfinite(values))) and bool(
        np.all(values == np.round(values)))
    integral = values.dtype.kind in "iu" or whole_floats
    if not integral:
        raise DcurError(f"{where}: {name} holds {values.dtype} values, not integers")
    as_int = values.astype(np.int64)
    bad = np.flatnonzero((as_int < 0) | (as_int >= limit))
    if bad.size:
        row = int(bad[0])
        raise DcurError(f"{where}: {name} of row {row} is {int(as_int[row])}, outside [0, {limit})")
    return as_int


def check_finite(where: str, name: str, values: np.ndarray) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.argmax(bad.reshape(bad.shape[0], -1).any(axis=1)))
        raise DcurError(f"{where}: {name} of row {row} is not finite")


def check_env(where: str, dataset_env: str, env: str | None) -> str:
    """The env id of the imported bag: the dataset's, which `--env` (if given) must match."""
    if env and dataset_env and env != dataset_env:
        raise DcurError(f"{where} is data of {dataset_env}, not of --env {env}")
    chosen = dataset_env or env or ""
    if not chosen:
        raise DcurError(f"{where} does not name its environment; pass --env ENV")
    return chosen


def spec_custom_data(env_id: str, observation_dim: int, action_dim: int,
                     action_low: np.ndarray | None = None, action_high: np.ndarray | None = None,
                     max_episode_steps: int | None = None) -> dict[str, str]:
    """Provenance strings of data that came without dcur provenance (a foreign dataset)."""
    record: dict[str, object] = {"dcur.env_id": env_id, "dcur.observation_dim": int(observation_dim),
                                 "dcur.action_dim": int(action_dim)}
    if action_low is not None and action_high is not None:
        record["dcur.action_low"] = [float(x) for x in np.ravel(action_low)]
        record["dcur.action_high"] = [float(x) for x in np.ravel(action_high)]
    if max_episode_steps:
        record["dcur.max_episode_steps"] = int(max_episode_steps)
    return encode_provenance(record)


def check_provenance_dims(where: str, custom_data: dict[str, str], observation_dim: int,
                          action_dim: int) -> None:
    for key, got in (("dcur.observation_dim", observation_dim), ("dcur.action_dim", action_dim)):
        text = custom_data.get(key)
        if text is None:
            raise DcurError(f"{where}: its provenance lacks {key}")
        if text.strip() != str(got):
            raise DcurError(f"{where}: the data has {key.split('.')[1]} {got}, its provenance says {text}")


def write_bag(out: Path | str, custom_data: dict[str, str], arrays: TransitionArrays,
              overwrite: bool = False) -> Path:
    """A new dcur bag at `out` holding `arrays` (indices 0..N-1) with exactly this provenance."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise DcurError(f"--out {out} exists; pass --overwrite to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    with BagWriter(out, dict(custom_data), overwrite=overwrite) as writer:
        for transition in arrays.transitions():
            writer.write_transition(transition)
    return out


@contextlib.contextmanager
def replacing(out: Path, overwrite: bool) -> Iterator[Path]:
    """A temporary path beside `out`; on success it replaces `out`, on failure it is removed.

    So a failed export never leaves a half-written dataset at `out`, and an existing
    `out` survives until the new one is complete. `out` existing without `overwrite`
    is an error (the caller checks that an existing `out` is of its own kind).
    """
    if (out.exists() or out.is_symlink()) and not overwrite:
        raise DcurError(f"--out {out} exists; pass --overwrite to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    _remove(tmp)
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    if out.exists() or out.is_symlink():
        _remove(out)
    os.replace(tmp, out)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()

"""Per-run output: `config.json`, `progress.csv` (one row per epoch), `test_returns.csv`.

Each CSV row is flushed as it is written, so a run that crashes still leaves readable
files up to its last finished epoch. `read_progress` reads either CSV back.
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.metadata
import itertools
import json
import math
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

import dcur_ros
from dcur_ros.atomic_file import write_json
from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import DcurError

CONFIG_FILE = "config.json"
PROGRESS_FILE = "progress.csv"
TEST_RETURNS_FILE = "test_returns.csv"
TEST_RETURNS_COLUMNS = ("epoch", "episode", "return", "length")

WALL_TIME_COLUMNS = ("wall_time",)
"""Columns that differ between otherwise identical runs; drop them to compare runs."""


def _package_version(name: str) -> str | None:
    # importlib.metadata reads installed metadata without importing (torch is slow to import).
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def software_versions() -> dict[str, str | None]:
    """Versions of what determines a run's numbers, recorded in config.json."""
    return {
        "python": platform.python_version(),
        "torch": _package_version("torch"),
        "numpy": _package_version("numpy"),
        "gymnasium": _package_version("gymnasium"),
        "mujoco": _package_version("mujoco"),
        "dcur_ros": dcur_ros.__version__,
        "platform": platform.platform(),
    }


def _jsonable(value: Any) -> Any:
    """Config values as JSON types; a Curriculum is stored as its spec string."""
    if isinstance(value, Curriculum):
        return value.spec
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, set | frozenset):
        return sorted(_jsonable(v) for v in value)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, str | int | float | bool):
        return value
    return str(value)


def _record_items(record: Any) -> list[tuple[str, Any]]:
    if dataclasses.is_dataclass(record) and not isinstance(record, type):
        return [(f.name, getattr(record, f.name)) for f in dataclasses.fields(record)]
    if isinstance(record, Mapping):
        return list(record.items())
    raise TypeError(f"RunLog.write needs a dataclass instance or a mapping, got {type(record).__name__}")


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, np.generic):
        return value.item()
    return value


class RunLog:
    """Creates `out_dir` and writes one run's config, per-epoch records and test episodes."""

    def __init__(self, out_dir: Path, config: Mapping[str, Any] | Any, overwrite: bool = False) -> None:
        """`config` is a mapping or a dataclass; non-JSON values (Path, numpy) are converted."""
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise DcurError(f"{self.out_dir} exists and is not a directory")
        if self.out_dir.is_dir() and any(self.out_dir.iterdir()) and not overwrite:
            raise DcurError(f"{self.out_dir} exists; pass --overwrite")
        config = _jsonable(config)
        if not isinstance(config, dict):
            raise TypeError("RunLog config must be a mapping or a dataclass")
        if "versions" in config:
            raise ValueError("config must not have a 'versions' key: RunLog adds it")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        # Overwrite truncates the files this class owns; other files in the
        # directory belong to their writers (who must honour --overwrite themselves).
        document = {**config, "versions": software_versions()}
        write_json(self.out_dir / CONFIG_FILE, document, indent=2)
        self._progress_file = open(self.out_dir / PROGRESS_FILE, "w", newline="")  # noqa: SIM115
        self._progress = csv.writer(self._progress_file)
        self._columns: tuple[str, ...] | None = None
        self._tests_file = open(self.out_dir / TEST_RETURNS_FILE, "w", newline="")  # noqa: SIM115
        self._tests = csv.writer(self._tests_file)
        self._tests.writerow(TEST_RETURNS_COLUMNS)
        self._tests_file.flush()
        self.closed = False

    def write(self, record: Any) -> None:
        """Append one row (a dataclass such as EpochRecord, or a mapping) to progress.csv."""
        items = _record_items(record)
        columns = tuple(name for name, _ in items)
        if self._columns is None:
            self._columns = columns
            self._progress.writerow(columns)
        elif columns != self._columns:
            raise ValueError(f"record columns {columns} differ from the first row's {self._columns}")
        self._progress.writerow([_cell(value) for _, value in items])
        self._progress_file.flush()

    def write_epoch(self, record: Any, evaluation: Any) -> None:
        """One epoch: its row in progress.csv and its test episodes (an EvaluationResult)."""
        self.write(record)
        self.write_test_episodes(evaluation.epoch, evaluation.episode_returns, evaluation.episode_lengths)

    def write_test_episodes(self, epoch: int, returns: Sequence[float], lengths: Sequence[int]) -> None:
        """Append the epoch's test episodes (episode = 0, 1, ...) to test_returns.csv."""
        if len(returns) != len(lengths):
            raise ValueError(f"{len(returns)} test returns but {len(lengths)} lengths")
        for episode, (ret, length) in enumerate(zip(returns, lengths, strict=True)):
            self._tests.writerow([int(epoch), episode, float(ret), int(length)])
        self._tests_file.flush()

    def close(self) -> None:
        if not self.closed:
            self._progress_file.close()
            self._tests_file.close()
            self.closed = True

    def __enter__(self) -> RunLog:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _parse_cell(text: str) -> Any:
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def read_progress(path: Path) -> list[dict[str, Any]]:
    """Rows of a RunLog CSV as dicts with ints/floats/bools parsed (empty cell = None).

    `path` may be a CSV file or a run directory (then its progress.csv). A last row
    cut short by a crash mid-write is dropped.
    """
    path = Path(path)
    if path.is_dir():
        path = path / PROGRESS_FILE
    if not path.is_file():
        raise DcurError(f"{path} not found")
    with open(path, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            return []
        rows = [row for row in reader if row]
    if rows and len(rows[-1]) != len(header):
        rows = rows[:-1]
    for number, row in enumerate(rows, start=2):
        if len(row) != len(header):
            raise DcurError(f"{path}: line {number} has {len(row)} fields, expected {len(header)}")
    return [dict(zip(header, map(_parse_cell, row), strict=True)) for row in rows]


def read_test_returns(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(epochs, returns, lengths) of every test episode, ordered by (epoch, episode).

    `path` may be test_returns.csv or a run directory.
    """
    path = Path(path)
    if path.is_dir():
        path = path / TEST_RETURNS_FILE
    rows = read_progress(path)
    rows.sort(key=lambda row: (row["epoch"], row["episode"]))
    epochs = np.array([row["epoch"] for row in rows], dtype=np.int64)
    returns = np.array([row["return"] for row in rows], dtype=np.float64)
    lengths = np.array([row["length"] for row in rows], dtype=np.int64)
    return epochs, returns, lengths


def read_config(path: Path) -> dict[str, Any]:
    """config.json of a run (a path to the file or to the run directory)."""
    path = Path(path)
    if path.is_dir():
        path = path / CONFIG_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DcurError(f"{path} not found") from None
    except json.JSONDecodeError as exc:
        raise DcurError(f"{path} is not valid JSON: {exc}") from None


def epoch_increments(rows: Sequence[Mapping[str, Any]]) -> list[tuple[float, float]]:
    """(seconds, gradient steps) each epoch added, from progress rows' running totals.

    The first epoch counts from zero. Rows without a finite ``wall_time`` are passed over,
    so their epochs fold into the next timed one; a row without ``gradient_steps`` adds nan steps.
    """
    totals = [(0.0, 0.0)]
    for row in rows:
        wall, steps = row.get("wall_time"), row.get("gradient_steps")
        if isinstance(wall, int | float) and math.isfinite(wall):
            totals.append((float(wall), float(steps) if isinstance(steps, int | float) else math.nan))
    return [(wall - wall_before, steps - steps_before)
            for (wall_before, steps_before), (wall, steps) in itertools.pairwise(totals)]


def drop_wall_time(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows without WALL_TIME_COLUMNS, for comparing two runs for determinism."""
    return [{k: v for k, v in row.items() if k not in WALL_TIME_COLUMNS} for row in rows]

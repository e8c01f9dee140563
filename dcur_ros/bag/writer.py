"""`BagWriter`: a producer's history to a rosbag2 directory (MCAP storage), checked and crash-robust.

Layout: `PATH/metadata.yaml` and `PATH/<name>.mcap`, written with rosbags; the MCAP
schemas are `ros2msg` with the full definition text, so `mcap_ros2`, Foxglove and
`ros2 bag` decode it without this package.

Crash robustness (rosbags writes the MCAP summary and metadata.yaml only on close):

* At open, the provenance is written as an MCAP *Metadata* record named
  `dcur.provenance` right after the MCAP header and flushed to the OS, so it survives
  any later death of the process (metadata.yaml's `custom_data` gets the same keys on
  close).
* The pending MCAP chunk is closed and flushed every `flush_every` messages and every
  `flush_interval_s` seconds (and after each evaluation), so a killed writer loses at
  most that much; `dcur bag recover PATH` (`dcur_ros.bag.recover`) rebuilds the bag from
  the complete chunks.
"""

from __future__ import annotations

import shutil
import struct
import time
import warnings
from io import BytesIO
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

import dcur_ros
from dcur_ros.bag.schema import (
    EPISODES_TOPIC,
    EVALUATIONS_TOPIC,
    PROVENANCE_RECORD,
    TOPIC_TYPES,
    TRANSITIONS_TOPIC,
    encode_provenance,
)
from dcur_ros.errors import BagError, ContinuityError, DcurError
from dcur_ros.messages import (
    encode_episode,
    encode_evaluation,
    encode_transition,
    get_typestore,
    peek_transition,
)
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition

ROSBAG2_VERSION = 9
DEFAULT_FLUSH_EVERY = 1000
DEFAULT_FLUSH_INTERVAL_S = 1.0


def _mcap_string(bio: BytesIO, text: str) -> None:
    raw = text.encode("utf8")
    bio.write(struct.pack("<I", len(raw)))
    bio.write(raw)


def mcap_metadata_record(name: str, data: dict[str, str]) -> bytes:
    """An MCAP Metadata record (opcode 0x0C) holding a string map."""
    entries = BytesIO()
    for key, value in data.items():
        _mcap_string(entries, key)
        _mcap_string(entries, value)
    content = BytesIO()
    _mcap_string(content, name)
    content.write(struct.pack("<I", entries.tell()))
    content.write(entries.getbuffer())
    return b"\x0c" + struct.pack("<Q", content.tell()) + content.getvalue()


def _check_dim(provenance: dict[str, str], key: str) -> int:
    text = provenance.get(key)
    if text is None:
        raise DcurError(f"provenance lacks {key}")
    try:
        value = int(text)
    except ValueError:
        raise DcurError(f"provenance {key} = {text!r} is not an integer") from None
    if value <= 0:
        raise DcurError(f"provenance {key} = {value} must be positive")
    return value


class BagWriter:
    """A `TransitionSink` that records to a rosbag2 MCAP bag and checks continuity.

    Every transition (typed or raw CDR) must have `index == previous + 1` starting at 0
    and the observation/action dimensions of the provenance; otherwise `ContinuityError`
    is raised and nothing is written. Timestamps default to the wall clock, made
    strictly increasing.
    """

    def __init__(
        self,
        path: Path | str,
        provenance: dict[str, object],
        overwrite: bool = False,
        *,
        flush_every: int = DEFAULT_FLUSH_EVERY,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
    ) -> None:
        """Create the bag directory `path` and open it for writing.

        `provenance` keys may be given with or without the `dcur.` prefix;
        `dcur.observation_dim` and `dcur.action_dim` are required; `dcur.version`
        defaults to this package's version. Raises DcurError if `path` exists and
        `overwrite` is false (or it is not a bag directory).
        """
        self.path = Path(path)
        custom = encode_provenance(provenance)
        custom.setdefault("dcur.version", dcur_ros.__version__)
        self.observation_dim = _check_dim(custom, "dcur.observation_dim")
        self.action_dim = _check_dim(custom, "dcur.action_dim")
        self.custom_data = custom
        self.flush_every = max(1, int(flush_every))
        self.flush_interval_s = float(flush_interval_s)

        self._prepare_path(overwrite)
        self._writer = Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP)
        for key, value in custom.items():
            self._writer.set_custom_data(key, value)
        typestore = get_typestore()
        try:
            self._writer.open()
            self._write_provenance_record()
            self._connections = {
                topic: self._writer.add_connection(topic, msgtype, typestore=typestore)
                for topic, msgtype in TOPIC_TYPES.items()
            }
        except (WriterError, OSError) as exc:
            self._writer.abort()
            raise BagError(f"cannot create bag {self.path}: {exc}") from None

        self.next_index = 0
        self.counts: dict[str, int] = dict.fromkeys(TOPIC_TYPES, 0)
        self._last_timestamp = 0
        self._unflushed = 0
        self._last_flush = time.monotonic()
        self._closed = False

    # ------------------------------------------------------------------ setup

    def _prepare_path(self, overwrite: bool) -> None:
        if not self.path.exists() and not self.path.is_symlink():
            return
        if not overwrite:
            raise DcurError(f"bag {self.path} exists already (use overwrite to replace it)")
        if not self.path.is_dir():
            raise DcurError(f"cannot overwrite {self.path}: it is not a bag directory")
        entries = list(self.path.iterdir())
        looks_like_bag = any(e.name == "metadata.yaml" or e.suffix == ".mcap" for e in entries)
        if entries and not looks_like_bag:
            raise DcurError(f"refusing to overwrite {self.path}: it is a non-empty directory, not a bag")
        shutil.rmtree(self.path)

    def _storage(self) -> Any | None:
        """rosbags' McapWriter when it has the attributes the periodic flush relies on."""
        storage = self._writer.storage
        if all(hasattr(storage, name) for name in ("bio", "chunk", "close_chunk")):
            return storage
        return None

    def _write_provenance_record(self) -> None:
        storage = self._storage()
        if storage is None:
            warnings.warn(
                "rosbags' MCAP writer internals changed: provenance record and periodic flush disabled; "
                "a killed writer may lose its whole bag",
                RuntimeWarning,
                stacklevel=3,
            )
            return
        storage.bio.write(mcap_metadata_record(PROVENANCE_RECORD, self.custom_data))
        storage.bio.flush()

    # ------------------------------------------------------------------ TransitionSink

    def write_transition(self, transition: Transition, timestamp_ns: int | None = None) -> None:
        """Record one transition; raises ContinuityError on a gap, duplicate or wrong dims."""
        obs_dim = int(np.size(transition.observation))
        act_dim = int(np.size(transition.action))
        next_dim = int(np.size(transition.next_observation))
        self._check_transition(int(transition.index), obs_dim, act_dim, next_dim)
        self._write(TRANSITIONS_TOPIC, encode_transition(transition), timestamp_ns)
        self.next_index += 1

    def write_episode(self, episode: EpisodeResult, timestamp_ns: int | None = None) -> None:
        """Record a finished episode."""
        self._write(EPISODES_TOPIC, encode_episode(episode), timestamp_ns)

    def write_evaluation(self, evaluation: EvaluationResult, timestamp_ns: int | None = None) -> None:
        """Record an evaluation and flush it to disk at once (evaluations are rare and precious)."""
        self._write(EVALUATIONS_TOPIC, encode_evaluation(evaluation), timestamp_ns)
        self.flush()

    def write_raw(self, topic: str, data: bytes | memoryview, timestamp_ns: int | None = None) -> None:
        """Record CDR bytes received from ROS on one of the three dcur topics.

        Transitions are checked like `write_transition` (index read from bytes 4..12).
        """
        if topic not in TOPIC_TYPES:
            raise DcurError(f"unknown topic {topic!r}; a dcur bag records {', '.join(TOPIC_TYPES)}")
        data = bytes(data)
        if topic == TRANSITIONS_TOPIC:
            try:
                index, obs_dim, act_dim = peek_transition(data)
            except BagError as exc:
                raise ContinuityError(f"raw transition rejected: {exc}") from None
            self._check_transition(index, obs_dim, act_dim, obs_dim)
            self._write(topic, data, timestamp_ns)
            self.next_index += 1
        else:
            if len(data) < 4 or data[:2] != b"\x00\x01":
                raise DcurError(f"raw {topic} message is not little-endian CDR")
            self._write(topic, data, timestamp_ns)
            if topic == EVALUATIONS_TOPIC:
                self.flush()

    # ------------------------------------------------------------------ internals

    def _check_transition(self, index: int, obs_dim: int, act_dim: int, next_dim: int) -> None:
        if self._closed:
            raise DcurError(f"bag {self.path} is closed")
        if index != self.next_index:
            kind = "duplicate" if index < self.next_index else "gap"
            raise ContinuityError(f"transition index {kind}: expected {self.next_index}, got {index}")
        if obs_dim != self.observation_dim or next_dim != self.observation_dim:
            raise ContinuityError(
                f"transition {index}: observation_dim {obs_dim} (next {next_dim}) "
                f"differs from provenance {self.observation_dim}"
            )
        if act_dim != self.action_dim:
            raise ContinuityError(
                f"transition {index}: action_dim {act_dim} differs from provenance {self.action_dim}"
            )

    def _write(self, topic: str, data: bytes, timestamp_ns: int | None) -> None:
        if self._closed:
            raise DcurError(f"bag {self.path} is closed")
        if timestamp_ns is None:
            timestamp_ns = max(time.time_ns(), self._last_timestamp + 1)
        elif timestamp_ns < 0:
            raise DcurError(f"negative timestamp {timestamp_ns}")
        self._last_timestamp = max(self._last_timestamp, int(timestamp_ns))
        self._writer.write(self._connections[topic], int(timestamp_ns), data)
        self.counts[topic] += 1
        self._unflushed += 1
        if self._unflushed >= self.flush_every or (
            time.monotonic() - self._last_flush >= self.flush_interval_s
        ):
            self.flush()

    def flush(self) -> None:
        """Close the pending MCAP chunk and hand it to the OS (survives a killed process)."""
        storage = self._storage()
        if self._closed or storage is None:
            return
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()
        self._unflushed = 0
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the MCAP summary and metadata.yaml; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
        except (WriterError, OSError) as exc:
            raise BagError(f"cannot finish bag {self.path}: {exc}") from None

    @property
    def closed(self) -> bool:
        """Whether `close` has run."""
        return self._closed

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # Close even on an error: everything written so far is valid and stays readable.
        self.close()

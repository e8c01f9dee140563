"""`BagWriter`: a producer's history to a rosbag2 directory (MCAP storage), checked and crash-robust.

Layout, as `ros2 bag record -s mcap` makes it: `PATH/metadata.yaml` and the storage
files `PATH/<name>_0.mcap`, `PATH/<name>_1.mcap`, ... (one unless the bag is split).
The MCAP files are written with rosbags' MCAP storage writer; their schemas are
`ros2msg` with the full definition text, so `mcap_ros2`, Foxglove and `ros2 bag`
decode them without this package. metadata.yaml (rosbag2 version 9) lists every
file with its own message count and time span.

Compression and splitting, as rosbag2's MCAP storage does them:

* `compression="zstd"`: every MCAP chunk is zstd-compressed (rosbag2's
  `--storage-preset-profile zstd_fast`; metadata.yaml's `compression_mode` stays empty,
  because the compression is the storage's own, not rosbag2's file or message mode).
* `max_bag_size=B` (bytes, 0: never): once a file reaches B bytes it is finished
  (summary, footer) and the next file begins; every file is a complete MCAP with its
  own schemas and channels, readable alone.
* `append=True` continues a closed bag (a resumed run): the messages already there
  stay, the next transition must carry the next index, and new messages go to a new
  storage file.

Crash robustness (an MCAP summary and metadata.yaml are written only on close):

* At the start of every file the provenance is written as an MCAP *Metadata* record
  named `dcur.provenance` and flushed to the OS, so it survives any later death of
  the process (metadata.yaml's `custom_data` gets the same keys on close).
* The pending MCAP chunk is closed and flushed every `flush_every` messages and every
  `flush_interval_s` seconds (and after each evaluation), so a killed writer loses at
  most that much; `dcur bag recover PATH` (`dcur_ros.bag.recover`) rebuilds the bag from
  the complete chunks of every file.
"""

from __future__ import annotations

import re
import shutil
import struct
import time
from collections import defaultdict
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import yaml

import dcur_ros
from dcur_ros.atomic_file import replacing
from dcur_ros.bag.reader import check_bag_dir, open_bag, read_metadata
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
    is_little_endian_cdr,
    peek_transition,
)
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition

ROSBAG2_VERSION = 9
DEFAULT_FLUSH_EVERY = 1000
DEFAULT_FLUSH_INTERVAL_S = 1.0
COMPRESSIONS = ("none", "zstd")
"""Chunk compressions a bag can be written with ("" means none)."""
MIN_BAG_SIZE = 64 * 1024
"""The smallest `max_bag_size` accepted (a split file still holds its schemas and a chunk)."""
_SPLIT_NAME = re.compile(r"_(\d+)\.mcap$")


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


def check_compression(compression: str | None) -> str:
    """`compression` as "none" or "zstd"; DcurError for anything else."""
    value = (compression or "none").strip().lower()
    if value not in COMPRESSIONS:
        raise DcurError(f"bag compression is one of {', '.join(COMPRESSIONS)}, got {compression!r}")
    return value


def check_max_bag_size(max_bag_size: int | None) -> int:
    """`max_bag_size` in bytes (0: never split); DcurError when negative or too small."""
    value = int(max_bag_size or 0)
    if value < 0 or 0 < value < MIN_BAG_SIZE:
        raise DcurError(f"max bag size must be 0 (no splitting) or at least {MIN_BAG_SIZE} bytes, "
                        f"got {max_bag_size}")
    return value


# --------------------------------------------------------------------------- one storage file


def _mcap_storage_class() -> Any:
    """rosbags' MCAP storage writer, checked for what this module relies on."""
    from rosbags.rosbag2 import storage_mcap

    needed = ("McapWriter", "PendingChunk", "write_record", "write_string")
    methods = ("add_msgtype", "add_connection", "write", "close_chunk", "close")
    if not all(hasattr(storage_mcap, name) for name in needed) or not all(
        hasattr(storage_mcap.McapWriter, name) for name in methods
    ):
        raise BagError("this rosbags version's MCAP storage writer is not the one dcur-ros was written "
                       "for (rosbags 0.11); cannot write bags")
    return storage_mcap


def _open_storage_file(file: Path, compression: str) -> Any:
    """A rosbags `McapWriter` writing `file` (any name) with chunk compression `compression`."""
    storage_mcap = _mcap_storage_class()

    class McapFile(storage_mcap.McapWriter):
        def __init__(self) -> None:  # the parent's, at a file of our choosing
            from importlib.metadata import version

            self.path = file
            self.bio = file.open("xb")
            self.bio.write(b"\x89MCAP\x30\r\n")
            header = BytesIO()
            storage_mcap.write_string(header, "ros2")
            storage_mcap.write_string(header, f"rosbags-{version('rosbags')}")
            storage_mcap.write_record(self.bio, 0x01, header)
            self.schemas = []
            self.channels = []
            self.chunks = []
            self.chunk = storage_mcap.PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
            if compression == "zstd":
                self.compression = "zstd"
                self.compressor = storage_mcap.zstd.compress
            else:
                self.compression = ""
                self.compressor = lambda data: data
            self.message_start_time = 2**63 - 1
            self.message_end_time = 0
            self.channel_stats = {}

    return McapFile()


@dataclass
class StorageFile:
    """One storage file of a bag, as metadata.yaml's `files` lists it."""

    name: str
    start_ns: int = 2**63 - 1
    end_ns: int = 0
    count: int = 0

    def add(self, timestamp_ns: int) -> None:
        self.start_ns = min(self.start_ns, timestamp_ns)
        self.end_ns = max(self.end_ns, timestamp_ns)
        self.count += 1

    def entry(self) -> dict[str, Any]:
        start = self.start_ns if self.count else 0
        return {"path": self.name, "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": max(0, self.end_ns - start) if self.count else 0},
                "message_count": self.count}


def _connections() -> list[Any]:
    """rosbags `Connection`s of the three dcur topics, with their definitions and type hashes."""
    from rosbags.interfaces import (
        Connection,
        ConnectionExtRosbag2,
        MessageDefinition,
        MessageDefinitionFormat,
    )

    typestore = get_typestore()
    connections = []
    for number, (topic, msgtype) in enumerate(TOPIC_TYPES.items(), start=1):
        msgdef, _ = typestore.generate_msgdef(msgtype, ros_version=2)
        connections.append(Connection(
            id=number, topic=topic, msgtype=msgtype,
            msgdef=MessageDefinition(MessageDefinitionFormat.MSG, msgdef),
            digest=typestore.hash_rihs01(msgtype), msgcount=0,
            ext=ConnectionExtRosbag2(serialization_format="cdr", offered_qos_profiles=[]), owner=None,
        ))
    return connections


# --------------------------------------------------------------------------- the writer


class BagWriter:
    """A `TransitionSink` that records to a rosbag2 MCAP bag and checks continuity.

    Every transition (typed or raw CDR) must have `index == previous + 1` starting at 0
    (at the bag's transition count when appending) and the observation/action
    dimensions of the provenance; otherwise `ContinuityError` is raised and nothing is
    written. Timestamps default to the wall clock, made strictly increasing.
    """

    def __init__(
        self,
        path: Path | str,
        provenance: dict[str, object],
        overwrite: bool = False,
        *,
        flush_every: int = DEFAULT_FLUSH_EVERY,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        compression: str = "none",
        max_bag_size: int = 0,
        append: bool = False,
    ) -> None:
        """Create the bag directory `path` and open it for writing (or continue it: `append`).

        `provenance` keys may be given with or without the `dcur.` prefix;
        `dcur.observation_dim` and `dcur.action_dim` are required; `dcur.version`
        defaults to this package's version. When appending, the bag's own provenance is
        kept and `provenance` only adds keys it lacks. Raises DcurError if `path` exists
        and neither `overwrite` nor `append` is given (or it is not a bag directory).
        """
        self.path = Path(path)
        self.compression = check_compression(compression)
        self.max_bag_size = check_max_bag_size(max_bag_size)
        self.flush_every = max(1, int(flush_every))
        self.flush_interval_s = float(flush_interval_s)
        self.next_index = 0
        self.counts: dict[str, int] = dict.fromkeys(TOPIC_TYPES, 0)
        self.files: list[StorageFile] = []
        self._last_timestamp = 0
        custom = encode_provenance(provenance)
        if append:
            custom = self._continue_existing(custom)
        else:
            self._prepare_path(overwrite)
        custom.setdefault("dcur.version", dcur_ros.__version__)
        self.observation_dim = _check_dim(custom, "dcur.observation_dim")
        self.action_dim = _check_dim(custom, "dcur.action_dim")
        self.custom_data = custom
        self._connections = {c.topic: c for c in _connections()}
        self._storage: Any = None
        try:
            self.path.mkdir(parents=True, exist_ok=append)
            self._start_file()
        except (OSError, BagError) as exc:
            self._abort()
            raise BagError(f"cannot create bag {self.path}: {exc}") from None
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

    def _continue_existing(self, given: dict[str, str]) -> dict[str, str]:
        """Take over a closed bag's files, counts and provenance; returns the provenance."""
        path = check_bag_dir(self.path)
        info = open_bag(path)
        meta = read_metadata(path)
        custom = {str(k): str(v) for k, v in (meta.get("custom_data") or {}).items()}
        for key, value in given.items():
            custom.setdefault(key, value)
        entries = {str(e.get("path")): e for e in (meta.get("files") or []) if isinstance(e, dict)}
        for file in info.storage_files:
            entry = entries.get(file.name, {})
            stats = StorageFile(file.name)
            stats.count = int(entry.get("message_count") or 0)
            if stats.count:
                stats.start_ns = int((entry.get("starting_time") or {}).get("nanoseconds_since_epoch") or 0)
                stats.end_ns = stats.start_ns + int((entry.get("duration") or {}).get("nanoseconds") or 0)
            self.files.append(stats)
        for topic, topic_info in info.topics.items():
            if topic in self.counts:
                self.counts[topic] = topic_info.count
        transitions = self.counts[TRANSITIONS_TOPIC]
        if transitions and (info.first_index, info.last_index) != (0, transitions - 1):
            raise ContinuityError(f"bag {path}: its {transitions} transitions are not indices "
                                  f"0..{transitions - 1}; cannot continue it")
        self.next_index = transitions
        self._last_timestamp = info.end_ns
        return custom

    def _next_file_name(self) -> str:
        numbers = [int(m.group(1)) for f in self.files if (m := _SPLIT_NAME.search(f.name))]
        number = max(numbers, default=len(self.files) - 1) + 1 if self.files else 0
        while (self.path / f"{self.path.name}_{number}.mcap").exists():
            number += 1
        return f"{self.path.name}_{number}.mcap"

    def _start_file(self) -> None:
        name = self._next_file_name()
        storage = _open_storage_file(self.path / name, self.compression)
        self._storage = storage
        self.files.append(StorageFile(name))
        storage.bio.write(mcap_metadata_record(PROVENANCE_RECORD, self.custom_data))
        for connection in self._connections.values():
            storage.add_msgtype(connection)
            storage.add_connection(connection, "[]")
        storage.bio.flush()

    def _finish_file(self) -> None:
        storage, self._storage = self._storage, None
        if storage is not None:
            storage.close(ROSBAG2_VERSION, yaml.safe_dump(self._metadata()["rosbag2_bagfile_information"],
                                                          sort_keys=False).strip())

    def _abort(self) -> None:
        storage, self._storage = self._storage, None
        if storage is not None:
            storage.bio.close()

    def split(self) -> None:
        """Finish the current storage file now and continue in a new one."""
        if self._closed:
            raise DcurError(f"bag {self.path} is closed")
        self._finish_file()
        self._start_file()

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
            if not is_little_endian_cdr(data):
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
        timestamp_ns = int(timestamp_ns)
        self._last_timestamp = max(self._last_timestamp, timestamp_ns)
        storage = self._storage
        if self.max_bag_size and self.files[-1].count and (
            storage.bio.tell() + storage.chunk.bio.tell() + len(data) > self.max_bag_size
        ):
            self._finish_file()
            self._start_file()
            storage = self._storage
        storage.write(self._connections[topic], timestamp_ns, data)
        self.files[-1].add(timestamp_ns)
        self.counts[topic] += 1
        self._unflushed += 1
        if self._unflushed >= self.flush_every or (
            time.monotonic() - self._last_flush >= self.flush_interval_s
        ):
            self.flush()

    def flush(self) -> None:
        """Close the pending MCAP chunk and hand it to the OS (survives a killed process)."""
        storage = self._storage
        if self._closed or storage is None:
            return
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()
        self._unflushed = 0
        self._last_flush = time.monotonic()

    def _metadata(self) -> dict[str, Any]:
        """metadata.yaml as rosbag2 (version 9) writes it, for the files so far."""
        counted = [f for f in self.files if f.count]
        start = min((f.start_ns for f in counted), default=0)
        end = max((f.end_ns for f in counted), default=0)
        total = sum(self.counts.values())
        return {"rosbag2_bagfile_information": {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "relative_file_paths": [f.name for f in self.files],
            "duration": {"nanoseconds": max(0, end - start)},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {"topic_metadata": {"name": c.topic, "type": c.msgtype, "serialization_format": "cdr",
                                    "offered_qos_profiles": [], "type_description_hash": c.digest},
                 "message_count": self.counts[c.topic]}
                for c in self._connections.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [f.entry() for f in self.files],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": "rosbags",
        }}

    def close(self) -> None:
        """Finish the storage file (MCAP summary) and write metadata.yaml; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._finish_file()
            text = yaml.safe_dump(self._metadata(), sort_keys=False)
            with replacing(self.path / "metadata.yaml") as handle:
                handle.write(text.encode("utf8"))
        except (OSError, BagError) as exc:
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

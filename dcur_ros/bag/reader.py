"""Reading dcur bags: info, the fast transition loader, episodes, evaluations.

`open_bag` validates the rosbag2 directory with rosbags (metadata.yaml, MCAP summary and
footer). Bulk data is then read by a linear scan of the MCAP data section
(`scan_mcap`, plain `struct` over the chunk bytes) and decoded with one numpy
structured view (`dcur_ros.messages.decode_transitions`) rather than rosbags'
per-message iterator (benchmarks/bench_bag_loader.py compares the two).

Every problem is a `BagError` (or `ContinuityError`) with a one-line message.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np
import yaml
from rosbags.rosbag2 import Reader

from dcur_ros.bag.schema import EPISODES_TOPIC, EVALUATIONS_TOPIC, TRANSITIONS_TOPIC, decode_provenance
from dcur_ros.errors import BagError, ContinuityError, one_line
from dcur_ros.messages import (
    TRANSITION_TYPE,
    decode_episode,
    decode_evaluation,
    decode_transitions_with_index,
    sequence_number,
)
from dcur_ros.transitions import EpisodeResult, EvaluationResult, TransitionArrays

T = TypeVar("T")
MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_FOOTER, _OP_DATA_END = 0x02, 0x0F
CHUNK_COMPRESSION_AT = 28
"""Where a Chunk record's compression name starts: after its start and end times, size and CRC."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    msgtype: str
    count: int


@dataclass(frozen=True)
class BagInfo:
    """What `dcur bag info` shows: topics, counts, time span, provenance, index range."""

    path: Path
    storage_files: tuple[Path, ...]
    topics: dict[str, TopicInfo]
    message_count: int
    start_ns: int
    end_ns: int
    provenance: dict[str, object]
    first_index: int | None
    last_index: int | None

    @property
    def duration_s(self) -> float:
        """Seconds between the first and the last message."""
        return max(0, self.end_ns - self.start_ns) / 1e9

    @property
    def transition_count(self) -> int:
        """Messages on the transitions topic (0 if it is absent)."""
        info = self.topics.get(TRANSITIONS_TOPIC)
        return info.count if info else 0


@dataclass
class TeacherBag:
    """A teacher's recorded history, loaded whole."""

    path: Path
    provenance: dict[str, object]
    arrays: TransitionArrays
    episodes: list[EpisodeResult] = field(default_factory=list)
    evaluations: list[EvaluationResult] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.arrays)


@dataclass
class RawTopic:
    """The raw messages of one topic, in file order."""

    msgtype: str
    log_times: list[int] = field(default_factory=list)
    data: list[bytes | memoryview] = field(default_factory=list)  # views into the file's bytes


# --------------------------------------------------------------------------- validation


def check_bag_dir(path: Path | str) -> Path:
    """Raise BagError unless `path` is a directory with metadata.yaml; returns it as Path."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if not path.is_dir():
        hint = f" (a bag is the directory {path.parent})" if path.suffix == ".mcap" else ""
        raise BagError(f"bag {path} is not a directory{hint}")
    if not any(path.iterdir()):
        raise BagError(f"bag {path} is an empty directory")
    if not (path / "metadata.yaml").is_file():
        if any(path.glob("*.mcap")):
            raise BagError(
                f"bag {path} has no metadata.yaml (its writer did not close?); run `dcur bag recover {path}`"
            )
        raise BagError(f"{path} has no metadata.yaml and no .mcap file; it is not a bag")
    return path


def read_metadata(path: Path) -> dict[str, object]:
    """metadata.yaml's `rosbag2_bagfile_information`; BagError if the YAML is unreadable."""
    try:
        meta = yaml.safe_load((path / "metadata.yaml").read_text(encoding="utf8"))
        info = meta["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("rosbag2_bagfile_information is not a mapping")
    except (OSError, UnicodeError, yaml.YAMLError, TypeError, KeyError) as exc:
        raise BagError(
            f"bag {path} has an unreadable metadata.yaml ({one_line(exc)}); try `dcur bag recover {path}`"
        ) from None
    return info


def read_custom_data(path: Path) -> dict[str, str]:
    """metadata.yaml's `custom_data` (empty if absent)."""
    custom = read_metadata(path).get("custom_data") or {}
    if not isinstance(custom, dict):
        raise BagError(f"bag {path}: metadata.yaml custom_data is not a mapping")
    return {str(k): str(v) for k, v in custom.items()}


def read_provenance(path: Path | str) -> dict[str, object]:
    """The teacher data's provenance from the bag's metadata.yaml, no storage file opened."""
    return decode_provenance(read_custom_data(check_bag_dir(path)))


def storage_files(path: Path) -> list[Path]:
    """The storage files that metadata.yaml lists."""
    names = read_metadata(path).get("relative_file_paths") or []
    if not isinstance(names, list) or not names:
        raise BagError(f"bag {path}: metadata.yaml lists no storage files")
    return [path / Path(str(name)).name for name in names]


def _open_reader(path: Path) -> tuple[Reader, list[Path]]:
    """rosbags' Reader, opened; any failure becomes a one-line BagError."""
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises ReaderError, FileNotFoundError, struct/zstd errors, ...
        raise BagError(
            f"bag {path} is unreadable (truncated or corrupt?): {one_line(exc)}; "
            f"try `dcur bag recover {path}`"
        ) from None
    files = storage_files(path)
    if any(f.suffix != ".mcap" for f in files):
        reader.close()
        raise BagError(f"bag {path} is not MCAP storage ({', '.join(f.name for f in files)})")
    return reader, files


# --------------------------------------------------------------------------- MCAP scan


def _decompress(data: bytes | memoryview, compression: str, size: int, where: str) -> bytes | memoryview:
    if compression == "":
        return data
    try:
        if compression == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
        if compression == "lz4":
            import lz4.frame

            return lz4.frame.decompress(bytes(data))
    except Exception as exc:
        raise BagError(f"{where}: cannot decompress {compression} chunk: {one_line(exc)}") from None
    raise BagError(f"{where}: unsupported chunk compression {compression!r}")


def _string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4 : pos + 4 + n]).decode("utf8"), pos + 4 + n


def _message_dtype(length: int) -> np.dtype:
    """Structured dtype of one MCAP Message record whose content has `length` bytes."""
    return np.dtype(
        {
            "names": ["op", "length", "channel", "log_time"],
            "formats": ["u1", "<u8", "<u2", "<u8"],
            "offsets": [0, 1, 9, 15],
            "itemsize": 9 + length,
        }
    )


def _bulk_messages(data: bytes | memoryview, pos: int, length: int, cid: int, dest: RawTopic | None) -> bool:
    """Fast path: if `data[pos:]` is only Message records of one channel and size, take them all.

    This is what a dcur chunk is (one topic, fixed dimensions), so one numpy view replaces
    a Python loop over records. Returns False (nothing taken) when the tail is not uniform.
    """
    stride = 9 + length
    remaining = len(data) - pos
    if remaining % stride or remaining // stride < 2:
        return False
    count = remaining // stride
    recs = np.frombuffer(data, dtype=_message_dtype(length), count=count, offset=pos)
    if not (
        bool(np.all(recs["op"] == _OP_MESSAGE))
        and bool(np.all(recs["length"] == length))
        and bool(np.all(recs["channel"] == cid))
    ):
        return False
    if dest is not None:
        dest.log_times.extend(recs["log_time"].tolist())
        first = pos + 31
        dest.data.extend(data[first + i * stride : pos + (i + 1) * stride] for i in range(count))
    return True


def scan_mcap(file: Path, topics: Iterable[str] | None = None) -> dict[str, RawTopic]:
    """All messages of an MCAP file (optionally only `topics`), grouped by topic, in file order.

    Reads the data section linearly (chunks decompressed in memory); BagError when a
    record runs past the end of the file or the magic is wrong.
    """
    wanted = set(topics) if topics is not None else None
    try:
        buf = file.read_bytes()
    except OSError as exc:
        raise BagError(f"cannot read {file}: {one_line(exc)}") from None
    if buf[:8] != MCAP_MAGIC:
        raise BagError(f"{file} is not an MCAP file (bad magic)")
    schemas: dict[int, str] = {}
    channels: dict[int, RawTopic | None] = {}
    out: dict[str, RawTopic] = {}

    def records(data: bytes | memoryview, start: int, where: str) -> bool:
        """Walk records of `data` from `start`; False when DataEnd/Footer is reached."""
        end = len(data)
        pos = start
        unpack = struct.unpack_from
        while pos < end:
            if pos + 9 > end:
                raise BagError(f"{where} is truncated at byte {pos}")
            op, length = unpack("<BQ", data, pos)
            body = pos + 9
            nxt = body + length
            if nxt > end:
                raise BagError(f"{where} is truncated: record at byte {pos} runs past the end")
            if op == _OP_MESSAGE:
                (cid,) = unpack("<H", data, body)
                dest = channels.get(cid)
                if _bulk_messages(data, pos, length, cid, dest):
                    return True
                if dest is not None:
                    dest.log_times.append(unpack("<Q", data, body + 6)[0])
                    dest.data.append(data[body + 22 : nxt])
            elif op == _OP_CHUNK:
                _, _, usize, _ = unpack("<QQQI", data, body)
                compression, p = _string(data, body + CHUNK_COMPRESSION_AT)
                (csize,) = unpack("<Q", data, p)
                inner = _decompress(data[p + 8 : p + 8 + csize], compression, usize, where)
                records(inner, 0, f"{where} (chunk at byte {pos})")
            elif op == _OP_SCHEMA:
                (sid,) = unpack("<H", data, body)
                schemas[sid], _ = _string(data, body + 2)
            elif op == _OP_CHANNEL:
                cid, sid = unpack("<HH", data, body)
                topic, _ = _string(data, body + 4)
                if wanted is None or topic in wanted:
                    channels[cid] = out.setdefault(topic, RawTopic(schemas.get(sid, "")))
                else:
                    channels[cid] = None
            elif op in (_OP_DATA_END, _OP_FOOTER):
                return False
            pos = nxt
        return True

    try:
        records(memoryview(buf), 8, str(file))
    except struct.error as exc:
        raise BagError(f"{file} is corrupt: {one_line(exc)}") from None
    return out


def chunk_compression(file: Path) -> str:
    """The compression of the first chunk of an MCAP file ("none" when uncompressed or none found)."""
    try:
        with file.open("rb") as stream:
            if stream.read(8) != MCAP_MAGIC:
                return "none"
            while True:
                head = stream.read(9)
                if len(head) < 9:
                    return "none"
                op, length = struct.unpack("<BQ", head)
                if op != _OP_CHUNK:
                    stream.seek(length, 1)
                    continue
                body = stream.read(min(length, 4096))
                name, _ = _string(body, CHUNK_COMPRESSION_AT)
                return name or "none"
    except (OSError, struct.error, UnicodeDecodeError):
        return "none"


def _scan_bag(files: list[Path], topics: Iterable[str] | None = None) -> dict[str, RawTopic]:
    merged: dict[str, RawTopic] = {}
    for file in files:
        for topic, raw in scan_mcap(file, topics).items():
            dest = merged.setdefault(topic, RawTopic(raw.msgtype))
            dest.log_times.extend(raw.log_times)
            dest.data.extend(raw.data)
    return merged


# --------------------------------------------------------------------------- public API


def open_bag(path: Path | str) -> BagInfo:
    """Validate a bag and describe it (topics, counts, time span, provenance, index range)."""
    path = check_bag_dir(path)
    provenance = read_provenance(path)
    reader, files = _open_reader(path)
    try:
        topics = {name: TopicInfo(t.msgtype or "", int(t.msgcount)) for name, t in reader.topics.items()}
        count, start, end = reader.message_count, reader.start_time, reader.end_time
    except Exception as exc:
        raise BagError(f"bag {path} is unreadable: {one_line(exc)}") from None
    finally:
        reader.close()
    first = last = None
    if topics.get(TRANSITIONS_TOPIC, TopicInfo("", 0)).count:
        raw = _scan_bag(files, [TRANSITIONS_TOPIC]).get(TRANSITIONS_TOPIC)
        if raw and raw.data:
            indices = (sequence_number(TRANSITION_TYPE, d) for d in raw.data)
            idx = np.fromiter(indices, np.uint64, len(raw.data))
            first, last = int(idx.min()), int(idx.max())
    return BagInfo(
        path=path,
        storage_files=tuple(files),
        topics=topics,
        message_count=int(count),
        start_ns=int(start) if count else 0,
        end_ns=int(end) if count else 0,
        provenance=provenance,
        first_index=first,
        last_index=last,
    )


def check_continuity(index: np.ndarray, where: str) -> None:
    """Raise ContinuityError unless `index` (sorted) is exactly 0, 1, 2, ...; names the first break."""
    expected = np.arange(index.shape[0], dtype=np.uint64)
    bad = index != expected
    if bad.any():
        row = int(np.argmax(bad))
        got = int(index[row])
        if row > 0 and got == int(index[row - 1]):
            raise ContinuityError(f"{where}: duplicate transition index {got} (row {row})")
        raise ContinuityError(f"{where}: transition index gap at row {row}: expected {row}, got {got}")


def arrays_from_raw(raw: RawTopic, where: str) -> TransitionArrays:
    """Decode, order by index and check continuity of a bag's raw transitions."""
    try:
        index, arrays = decode_transitions_with_index(raw.data)
    except BagError as exc:
        raise BagError(f"{where}: {exc}") from None
    if index.shape[0] > 1 and bool(np.any(index[1:] < index[:-1])):
        order = np.argsort(index, kind="stable")
        index = index[order]
        arrays = arrays.take(order, int(index[0]))
    check_continuity(index, where)
    return arrays


def check_dims(arrays: TransitionArrays, provenance: dict[str, object], where: str) -> None:
    """ContinuityError if the arrays' dimensions differ from the provenance's."""
    for key, got in (
        ("dcur.observation_dim", arrays.observation_dim),
        ("dcur.action_dim", arrays.action_dim),
    ):
        want = provenance.get(key)
        if want is not None and want != got:
            raise ContinuityError(
                f"{where}: transitions have {key.split('.')[1]} {got}, provenance says {want}"
            )


def _load(path: Path | str) -> tuple[Path, dict[str, object], dict[str, RawTopic]]:
    path = check_bag_dir(path)
    provenance = read_provenance(path)
    reader, files = _open_reader(path)
    reader.close()
    return path, provenance, _scan_bag(files)


def _transitions(path: Path, provenance: dict[str, object], raw: dict[str, RawTopic]) -> TransitionArrays:
    topic = raw.get(TRANSITIONS_TOPIC)
    if topic is None:
        raise BagError(f"bag {path} has no {TRANSITIONS_TOPIC} topic")
    if not topic.data:
        raise BagError(f"bag {path} has no transitions ({TRANSITIONS_TOPIC} is empty)")
    arrays = arrays_from_raw(topic, f"bag {path}")
    check_dims(arrays, provenance, f"bag {path}")
    return arrays


def _decode_sorted(raw: RawTopic | None, decode: Callable[[bytes | memoryview], T], path: Path) -> list[T]:
    """Decode a topic's messages in time order."""
    if raw is None:
        return []
    order = np.argsort(np.asarray(raw.log_times, dtype=np.uint64), kind="stable")
    try:
        return [decode(raw.data[i]) for i in order]
    except BagError as exc:
        raise BagError(f"bag {path}: {exc}") from None


def load_transitions(path: Path | str) -> TransitionArrays:
    """Every transition of a bag as arrays (row i is index i); checks continuity and dims."""
    path = check_bag_dir(path)
    provenance = read_provenance(path)
    reader, files = _open_reader(path)
    reader.close()
    return _transitions(path, provenance, _scan_bag(files, [TRANSITIONS_TOPIC]))


def read_episodes(path: Path | str) -> list[EpisodeResult]:
    """The bag's episode results, in time order (empty if it has none)."""
    path = check_bag_dir(path)
    reader, files = _open_reader(path)
    reader.close()
    return _decode_sorted(_scan_bag(files, [EPISODES_TOPIC]).get(EPISODES_TOPIC), decode_episode, path)


def read_evaluations(path: Path | str) -> list[EvaluationResult]:
    """The bag's evaluation results, in time order (empty if it has none)."""
    path = check_bag_dir(path)
    reader, files = _open_reader(path)
    reader.close()
    raw = _scan_bag(files, [EVALUATIONS_TOPIC]).get(EVALUATIONS_TOPIC)
    return _decode_sorted(raw, decode_evaluation, path)


def load_teacher_bag(path: Path | str) -> TeacherBag:
    """Transitions, provenance, episodes and evaluations of a bag, read in one pass."""
    path, provenance, raw = _load(path)
    return TeacherBag(
        path=path,
        provenance=provenance,
        arrays=_transitions(path, provenance, raw),
        episodes=_decode_sorted(raw.get(EPISODES_TOPIC), decode_episode, path),
        evaluations=_decode_sorted(raw.get(EVALUATIONS_TOPIC), decode_evaluation, path),
    )

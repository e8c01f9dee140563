"""`recover_bag`: rebuild a bag whose writer died (no metadata.yaml, no MCAP summary, cut tail);
`truncate_bag`: cut a bag back to a checkpoint's position (a resumed run continues from there).

How recovery works:

1. Every storage file (those metadata.yaml lists, else every `*.mcap` in split order)
   is read with mcap's non-seeking `StreamReader`, record by record, until its data
   section ends or a record is truncated/corrupt (the tail is dropped; a chunk counts
   only if it is complete, which `BagWriter`'s periodic flush makes likely for
   everything older than `flush_interval_s`). zstd chunks are decompressed as read.
2. The provenance comes from the `dcur.provenance` MCAP Metadata record that
   `BagWriter` writes at the start of every file; failing that, from an old
   metadata.yaml's `custom_data`; failing that, the dimensions are inferred from the
   first transition.
3. The messages of the three dcur topics are written, in file order and with their
   original timestamps, through a new `BagWriter` into `PATH/.dcur-recover/<name>`,
   which re-checks continuity (a break ends the recovered transitions). Each original
   file becomes one new file, with the chunk compression it had, so a split or
   compressed bag stays split and compressed.
4. Only when that bag is complete and opens cleanly are the original files renamed to
   `*.mcap.orig` (and an old metadata.yaml to `metadata.yaml.orig`) and the new files
   moved into `PATH`. `keep_backup=False` then deletes the backups.

`truncate_bag` is the same rebuild of an intact (or recovered) bag that keeps only
the first N transitions, E episodes and V evaluations; the files it replaces are
deleted.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from dcur_ros.bag.reader import (
    _scan_bag,
    chunk_compression,
    open_bag,
    read_custom_data,
    storage_files,
)
from dcur_ros.bag.schema import (
    EPISODES_TOPIC,
    EVALUATIONS_TOPIC,
    PROVENANCE_RECORD,
    TOPIC_TYPES,
    TRANSITIONS_TOPIC,
)
from dcur_ros.bag.writer import BagWriter
from dcur_ros.errors import BagError, DcurError, one_line
from dcur_ros.messages import peek_transition

WORK_DIR = ".dcur-recover"
BACKUP_SUFFIX = ".orig"
_SPLIT_NUMBER = re.compile(r"_(\d+)\.mcap$")


@dataclass
class RecoverReport:
    """What `recover_bag` (or `truncate_bag`) did."""

    path: Path
    needed: bool
    kept: dict[str, int] = field(default_factory=dict)
    last_index: int | None = None
    notes: list[str] = field(default_factory=list)
    backups: list[Path] = field(default_factory=list)
    provenance_source: str = ""


@dataclass
class _Salvage:
    messages: list[tuple[str, int, bytes]] = field(default_factory=list)  # topic, log_time, data
    provenance: dict[str, str] | None = None
    complete: bool = False
    stop_reason: str = ""
    other_topics: set[str] = field(default_factory=set)
    compression: str = "none"


def salvage_mcap(file: Path) -> _Salvage:
    """Every complete message of an MCAP file, read as a stream (tolerates a cut tail)."""
    out = _Salvage(compression=chunk_compression(file))
    schemas: dict[int, str] = {}
    channels: dict[int, str] = {}
    size = file.stat().st_size
    with file.open("rb") as stream:
        reader = StreamReader(stream, validate_crcs=True, record_size_limit=max(size, 1))
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic in TOPIC_TYPES:
                        out.messages.append((topic, record.log_time, bytes(record.data)))
                    elif topic is not None:
                        out.other_topics.add(topic)
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Metadata) and record.name == PROVENANCE_RECORD:
                    out.provenance = dict(record.metadata)
                elif isinstance(record, DataEnd | Footer):
                    out.complete = True
                    break
        except Exception as exc:  # the truncated/corrupt tail: keep what came before it
            out.stop_reason = one_line(exc, max_chars=200)
    return out


def _unlisted(path: Path, listed: list[Path]) -> list[Path]:
    """Storage files in `path` that metadata.yaml does not list (a continued bag whose writer died)."""
    names = {f.name for f in listed}
    return sorted((f for f in path.glob("*.mcap") if f.is_file() and f.name not in names), key=_split_order)


def _is_intact(path: Path) -> bool:
    """Whether the bag opens and scans cleanly as it is (nothing to recover)."""
    try:
        info = open_bag(path)
        _scan_bag(list(info.storage_files))
    except DcurError:
        return False
    return not _unlisted(path, list(info.storage_files))


def _split_order(file: Path) -> tuple[int, str]:
    match = _SPLIT_NUMBER.search(file.name)
    return (int(match.group(1)) if match else -1, file.name)


def _find_mcaps(path: Path) -> list[Path]:
    """The bag's storage files in order: metadata.yaml's list when it is usable, else every .mcap."""
    if (path / "metadata.yaml").is_file():
        try:
            files = storage_files(path)
            if files and all(f.is_file() for f in files):
                return files + _unlisted(path, files)
        except DcurError:
            pass
    files = sorted((f for f in path.glob("*.mcap") if f.is_file()), key=_split_order)
    if not files:
        raise BagError(f"{path} has no .mcap file to recover")
    return files


def _provenance(path: Path, salvages: list[_Salvage], report: RecoverReport) -> dict[str, object]:
    for salvage in salvages:
        if salvage.provenance:
            report.provenance_source = f"MCAP metadata record {PROVENANCE_RECORD}"
            return dict(salvage.provenance)
    if (path / "metadata.yaml").is_file():
        try:
            custom = read_custom_data(path)
        except DcurError:
            custom = {}
        if "dcur.observation_dim" in custom and "dcur.action_dim" in custom:
            report.provenance_source = "old metadata.yaml"
            return dict(custom)
    first = next((d for s in salvages for t, _, d in s.messages if t == TRANSITIONS_TOPIC), None)
    if first is None:
        raise BagError(f"{path}: no provenance and no complete transition; nothing to recover")
    _, obs_dim, act_dim = peek_transition(first)
    report.provenance_source = "inferred from the first transition (provenance lost)"
    report.notes.append("provenance was lost; only observation_dim and action_dim are known")
    return {"dcur.observation_dim": obs_dim, "dcur.action_dim": act_dim, "dcur.recovered": "no provenance"}


def _rewrite(target: Path, provenance: dict[str, object], salvages: list[_Salvage], report: RecoverReport,
             limits: dict[str, int] | None = None) -> None:
    """The salvaged messages into a new bag at `target`, one file per salvaged file with messages.

    `limits` keeps at most that many messages of a topic (transitions: the first N indices).
    """
    compression = next((s.compression for s in salvages if s.compression != "none"), "none")
    with BagWriter(target, provenance, overwrite=False, compression=compression) as writer:
        transitions_done = False
        started = False
        for salvage in salvages:
            need_split = started
            for topic, log_time, data in salvage.messages:
                if topic == TRANSITIONS_TOPIC and transitions_done:
                    continue
                if limits is not None and writer.counts[topic] >= limits.get(topic, 0):
                    continue
                if need_split:
                    writer.split()  # the original file boundaries are kept
                    need_split = False
                started = True
                try:
                    writer.write_raw(topic, data, log_time)
                except DcurError as exc:
                    if topic != TRANSITIONS_TOPIC:
                        report.notes.append(f"dropped a {topic} message: {exc}")
                        continue
                    transitions_done = True
                    report.notes.append(f"transitions end at index {writer.next_index - 1}: {exc}")
        report.kept = {topic: count for topic, count in writer.counts.items()}
        report.last_index = writer.next_index - 1 if writer.next_index else None


REPLACED_SUFFIX = ".dcur-replaced"
"""Originals that are deleted once the rebuilt bag is in place (no backup wanted)."""


def _backup_name(file: Path, keep: bool = True) -> Path:
    if not keep:
        replaced = file.with_name(file.name + REPLACED_SUFFIX)
        replaced.unlink(missing_ok=True)  # a leftover of an interrupted rebuild
        return replaced
    backup = file.with_name(file.name + BACKUP_SUFFIX)
    if backup.exists():
        raise BagError(f"backup {backup} exists already; move it away and run recover again")
    return backup


def _rebuild(path: Path, report: RecoverReport, limits: dict[str, int] | None, keep_backup: bool,
             check: Callable[[RecoverReport], None] | None = None) -> None:
    originals = _find_mcaps(path)
    salvages = [salvage_mcap(file) for file in originals]
    for file, salvage in zip(originals, salvages, strict=True):
        if not salvage.complete:
            report.notes.append(f"{file.name}: MCAP data section cut short "
                                f"({salvage.stop_reason or 'no DataEnd record'})")
        for topic in sorted(salvage.other_topics):
            report.notes.append(f"{file.name}: dropped messages of foreign topic {topic}")
    provenance = _provenance(path, salvages, report)

    work = path / WORK_DIR
    if work.exists():
        shutil.rmtree(work)
    target = work / path.name
    try:
        _rewrite(target, provenance, salvages, report, limits)
        if check is not None:
            check(report)
        open_bag(target)  # the rebuilt bag must open cleanly before anything is replaced
        new_files = [target / "metadata.yaml", *storage_files(target)]
        moves = [(file, _backup_name(file, keep_backup)) for file in originals]
        if (path / "metadata.yaml").exists():
            moves.append((path / "metadata.yaml", _backup_name(path / "metadata.yaml", keep_backup)))
        for src, dst in moves:
            src.rename(dst)
            report.backups.append(dst)
        for new in new_files:
            new.replace(path / new.name)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if not keep_backup:
        for backup in report.backups:
            backup.unlink(missing_ok=True)
        report.backups = []


def _check_dir(path: Path) -> None:
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if not path.is_dir():
        raise BagError(f"bag {path} is not a directory")


def recover_bag(path: Path | str, keep_backup: bool = True) -> RecoverReport:
    """Rebuild a bag whose writer died; the original files are kept as `*.mcap.orig`.

    Returns a report with `needed=False` (and changes nothing) when the bag is intact.
    """
    path = Path(path)
    _check_dir(path)
    report = RecoverReport(path=path, needed=True)
    if (path / "metadata.yaml").is_file() and _is_intact(path):
        info = open_bag(path)
        report.needed = False
        report.kept = {topic: t.count for topic, t in info.topics.items()}
        report.last_index = info.last_index
        report.notes.append("bag is intact; nothing to recover")
        return report
    _rebuild(path, report, None, keep_backup)
    return report


def truncate_bag(path: Path | str, transitions: int, episodes: int, evaluations: int) -> RecoverReport:
    """Keep only transitions [0, transitions), the first `episodes` episodes and `evaluations` evaluations.

    The bag may be one whose writer died (it is recovered on the way). DcurError when
    it holds fewer than that: a checkpoint must never point past what was recorded.
    Returns a report with `needed=False` when the bag already ends there.
    """
    path = Path(path)
    _check_dir(path)
    limits = {TRANSITIONS_TOPIC: int(transitions), EPISODES_TOPIC: int(episodes),
              EVALUATIONS_TOPIC: int(evaluations)}
    report = RecoverReport(path=path, needed=True)
    if (path / "metadata.yaml").is_file() and _is_intact(path):
        info = open_bag(path)
        counts = {topic: info.topics[topic].count if topic in info.topics else 0 for topic in TOPIC_TYPES}
        if counts == limits:
            report.needed = False
            report.kept = counts
            report.last_index = info.last_index
            return report

    def enough(rebuilt: RecoverReport) -> None:
        short = {topic: (rebuilt.kept.get(topic, 0), n) for topic, n in limits.items()
                 if rebuilt.kept.get(topic, 0) < n}
        if short:
            detail = ", ".join(f"{topic} {have} of {want}" for topic, (have, want) in short.items())
            raise BagError(f"bag {path} holds less than the checkpoint needs: {detail}")

    _rebuild(path, report, limits, keep_backup=False, check=enough)
    return report

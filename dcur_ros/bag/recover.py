"""`recover_bag`: rebuild a bag whose writer died (no metadata.yaml, no MCAP summary, cut tail).

How it works:

1. The MCAP file is read with mcap's non-seeking `StreamReader`, record by record,
   until the data section ends or a record is truncated/corrupt (the tail is dropped;
   a chunk counts only if it is complete, which `BagWriter`'s periodic flush makes
   likely for everything older than `flush_interval_s`).
2. The provenance comes from the `dcur.provenance` MCAP Metadata record that
   `BagWriter` writes at open; failing that, from an old metadata.yaml's `custom_data`;
   failing that, the dimensions are inferred from the first transition.
3. The messages of the three dcur topics are written, in file order and with their
   original timestamps, through a new `BagWriter` into `PATH/.dcur-recover/<name>`,
   which re-checks continuity (a break ends the recovered transitions).
4. Only when that bag is complete and opens cleanly is the original `.mcap` renamed to
   `*.mcap.orig` (and an old metadata.yaml to `metadata.yaml.orig`) and the new files
   moved into `PATH`. `keep_backup=False` then deletes the backups.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from dcur_ros.bag.reader import _scan_bag, open_bag, read_custom_data, storage_files
from dcur_ros.bag.schema import PROVENANCE_RECORD, TOPIC_TYPES, TRANSITIONS_TOPIC
from dcur_ros.bag.writer import BagWriter
from dcur_ros.errors import BagError, DcurError
from dcur_ros.messages import peek_transition

WORK_DIR = ".dcur-recover"
BACKUP_SUFFIX = ".orig"


@dataclass
class RecoverReport:
    """What `recover_bag` did."""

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


def salvage_mcap(file: Path) -> _Salvage:
    """Every complete message of an MCAP file, read as a stream (tolerates a cut tail)."""
    out = _Salvage()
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
            text = " ".join(str(exc).split())[:200]
            out.stop_reason = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return out


def _is_intact(path: Path) -> bool:
    """Whether the bag opens and scans cleanly as it is (nothing to recover)."""
    try:
        info = open_bag(path)
        _scan_bag(list(info.storage_files))
    except DcurError:
        return False
    return True


def _find_mcap(path: Path) -> Path:
    if (path / "metadata.yaml").is_file():
        try:
            files = [f for f in storage_files(path) if f.is_file()]
            if len(files) == 1:
                return files[0]
        except DcurError:
            pass
    files = sorted(f for f in path.glob("*.mcap") if f.is_file())
    if not files:
        raise BagError(f"{path} has no .mcap file to recover")
    if len(files) > 1:
        raise BagError(f"{path} has {len(files)} .mcap files; recover handles single-file bags only")
    return files[0]


def _provenance(path: Path, salvage: _Salvage, report: RecoverReport) -> dict[str, object]:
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
    first = next((d for t, _, d in salvage.messages if t == TRANSITIONS_TOPIC), None)
    if first is None:
        raise BagError(f"{path}: no provenance and no complete transition; nothing to recover")
    _, obs_dim, act_dim = peek_transition(first)
    report.provenance_source = "inferred from the first transition (provenance lost)"
    report.notes.append("provenance was lost; only observation_dim and action_dim are known")
    return {"dcur.observation_dim": obs_dim, "dcur.action_dim": act_dim, "dcur.recovered": "no provenance"}


def _rewrite(target: Path, provenance: dict[str, object], salvage: _Salvage, report: RecoverReport) -> None:
    with BagWriter(target, provenance, overwrite=False) as writer:
        transitions_done = False
        for topic, log_time, data in salvage.messages:
            if topic == TRANSITIONS_TOPIC and transitions_done:
                continue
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


def _backup_name(file: Path) -> Path:
    backup = file.with_name(file.name + BACKUP_SUFFIX)
    if backup.exists():
        raise BagError(f"backup {backup} exists already; move it away and run recover again")
    return backup


def recover_bag(path: Path | str, keep_backup: bool = True) -> RecoverReport:
    """Rebuild a bag whose writer died; the original file is kept as `*.mcap.orig`.

    Returns a report with `needed=False` (and changes nothing) when the bag is intact.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if not path.is_dir():
        raise BagError(f"bag {path} is not a directory")
    report = RecoverReport(path=path, needed=True)
    if (path / "metadata.yaml").is_file() and _is_intact(path):
        info = open_bag(path)
        report.needed = False
        report.kept = {topic: t.count for topic, t in info.topics.items()}
        report.last_index = info.last_index
        report.notes.append("bag is intact; nothing to recover")
        return report

    original = _find_mcap(path)
    salvage = salvage_mcap(original)
    if not salvage.complete:
        report.notes.append(f"MCAP data section cut short ({salvage.stop_reason or 'no DataEnd record'})")
    for topic in sorted(salvage.other_topics):
        report.notes.append(f"dropped messages of foreign topic {topic}")
    provenance = _provenance(path, salvage, report)

    work = path / WORK_DIR
    if work.exists():
        shutil.rmtree(work)
    target = work / path.name
    try:
        _rewrite(target, provenance, salvage, report)
        open_bag(target)  # the rebuilt bag must open cleanly before anything is replaced
        new_files = [target / "metadata.yaml", *storage_files(target)]
        moves = [(original, _backup_name(original))]
        if (path / "metadata.yaml").exists():
            moves.append((path / "metadata.yaml", _backup_name(path / "metadata.yaml")))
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
    return report

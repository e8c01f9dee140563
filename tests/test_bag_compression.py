"""Bags as rosbag2 makes them: zstd chunk compression, split files, continued and truncated bags.

Every bag is read back by this project's loader and, independently, by rosbags' Reader
and by `mcap` + `mcap_ros2` (file by file, from the schemas inside each file).
"""

from __future__ import annotations

import io
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader

from dcur_ros.bag import (
    EPISODES_TOPIC,
    EVALUATIONS_TOPIC,
    TRANSITIONS_TOPIC,
    BagWriter,
    load_teacher_bag,
    open_bag,
    recover_bag,
    verify_bag,
)
from dcur_ros.bag.reader import chunk_compression
from dcur_ros.bag.recover import truncate_bag
from dcur_ros.cli import bag as bag_cli
from dcur_ros.errors import BagError, DcurError
from dcur_ros.transitions import EvaluationResult
from tests.helpers.bags import PROVENANCE, make_history

N = 3000


def _write(path: Path, n: int = N, start: int = 0, append: bool = False, evaluations: int = 1,
           **kwargs) -> None:
    transitions, episodes = make_history(n)
    by_end = {e.end_index: e for e in episodes}
    with BagWriter(path, PROVENANCE, append=append, **kwargs) as writer:
        for t in transitions[start:]:
            writer.write_transition(t)
            if t.index + 1 in by_end:
                writer.write_episode(by_end[t.index + 1])
        for epoch in range(1, evaluations + 1):
            writer.write_evaluation(EvaluationResult(epoch, 100 * epoch, 50, (1.5, 2.5), (10, 12), 3.0))


def _read_with_mcap(path: Path) -> dict[str, list]:
    seen: dict[str, list] = {TRANSITIONS_TOPIC: [], EPISODES_TOPIC: [], EVALUATIONS_TOPIC: []}
    for file in open_bag(path).storage_files:
        with file.open("rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _, channel, _, msg in reader.iter_decoded_messages():
                seen[channel.topic].append(msg)
    return seen


def _read_with_rosbags(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    with Reader(path) as reader:
        for connection, _, _ in reader.messages():
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
    return counts


def _check_complete(path: Path, n: int = N, evaluations: int = 1) -> None:
    transitions, episodes = make_history(n)
    teacher = load_teacher_bag(path)
    assert len(teacher) == n and teacher.arrays.first_index == 0
    np.testing.assert_array_equal(teacher.arrays.observations, np.stack([t.observation for t in transitions]))
    assert teacher.episodes == episodes
    assert [e.epoch for e in teacher.evaluations] == list(range(1, evaluations + 1))
    seen = _read_with_mcap(path)
    assert [m.index for m in seen[TRANSITIONS_TOPIC]] == list(range(n))
    np.testing.assert_array_equal(np.array([m.action for m in seen[TRANSITIONS_TOPIC]]),
                                  np.stack([t.action for t in transitions]))
    assert [m.episode for m in seen[EPISODES_TOPIC]] == [e.episode for e in episodes]
    assert len(seen[EVALUATIONS_TOPIC]) == evaluations
    assert _read_with_rosbags(path) == {TRANSITIONS_TOPIC: n, EPISODES_TOPIC: len(episodes),
                                        EVALUATIONS_TOPIC: evaluations}
    report = verify_bag(path)
    assert report.ok, report.problems
    assert (report.first_index, report.last_index) == (0, n - 1)


def test_compressed_split_bag_reads_back_with_every_reader(tmp_path: Path) -> None:
    plain, packed = tmp_path / "plain", tmp_path / "packed"
    _write(plain)
    _write(packed, compression="zstd", max_bag_size=100_000, flush_every=200)
    files = open_bag(packed).storage_files
    assert len(files) >= 3 and [f.name for f in files] == [f"packed_{i}.mcap" for i in range(len(files))]
    assert all(chunk_compression(f) == "zstd" for f in files)
    assert chunk_compression(open_bag(plain).storage_files[0]) == "none"
    assert all(f.stat().st_size < 100_000 + 20_000 for f in files[:-1])
    with files[0].open("rb") as stream:  # mcap's own index says zstd too
        summary = make_reader(stream).get_summary()
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    meta = yaml.safe_load((packed / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == [f.name for f in files]
    assert sum(f["message_count"] for f in meta["files"]) == meta["message_count"]
    assert (meta["compression_mode"], meta["storage_identifier"]) == ("", "mcap")
    _check_complete(packed)
    _check_complete(plain)
    out = io.StringIO()
    assert bag_cli.run_info(packed, out=out) == 0
    assert "packed_0.mcap, packed_1.mcap" in out.getvalue()


def test_bad_settings_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(DcurError, match="compression is one of none, zstd"):
        BagWriter(tmp_path / "a", PROVENANCE, compression="lz5")
    with pytest.raises(DcurError, match="at least 65536 bytes"):
        BagWriter(tmp_path / "b", PROVENANCE, max_bag_size=100)
    with pytest.raises(BagError, match="does not exist"):
        BagWriter(tmp_path / "c", PROVENANCE, append=True)


def test_killed_split_compressed_writer_is_recovered_split_and_compressed(tmp_path: Path) -> None:
    transitions, episodes = make_history(N)
    by_end = {e.end_index: e for e in episodes}
    path = tmp_path / "open"
    writer = BagWriter(path, PROVENANCE, compression="zstd", max_bag_size=100_000, flush_every=100,
                       flush_interval_s=3600)
    for t in transitions[:2550]:
        writer.write_transition(t)
        if t.index + 1 in by_end:
            writer.write_episode(by_end[t.index + 1])
    killed = tmp_path / "killed"
    shutil.copytree(path, killed)  # what a SIGKILL would leave: no metadata.yaml, last file unfinished
    writer.close()
    assert not (killed / "metadata.yaml").exists() and len(list(killed.glob("*.mcap"))) >= 3
    out = io.StringIO()
    assert bag_cli.run_recover(killed, out=out) == 0, out.getvalue()
    files = open_bag(killed).storage_files
    assert len(files) == len(list(path.glob("*.mcap")))
    assert all(chunk_compression(f) == "zstd" for f in files)
    teacher = load_teacher_bag(killed)
    assert 2400 <= len(teacher) <= 2550  # flush_every=100: at most the last 100 messages are lost
    seen = _read_with_mcap(killed)
    assert [m.index for m in seen[TRANSITIONS_TOPIC]] == list(range(len(teacher)))
    assert not recover_bag(killed).needed


def test_truncate_then_append_equals_one_writer(tmp_path: Path) -> None:
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    _write(whole, evaluations=3, compression="zstd", max_bag_size=100_000)
    # A bag that ran past its checkpoint (2000 transitions, 200 episodes, 2 evaluations) ...
    _write(resumed, n=2500, evaluations=3, compression="zstd", max_bag_size=100_000)
    with pytest.raises(BagError, match="less than the checkpoint needs"):
        truncate_bag(resumed, 2600, 260, 3)
    report = truncate_bag(resumed, 2000, 200, 2)
    assert report.kept == {TRANSITIONS_TOPIC: 2000, EPISODES_TOPIC: 200, EVALUATIONS_TOPIC: 2}
    assert not truncate_bag(resumed, 2000, 200, 2).needed
    # ... continued from there by a new writer gives the same messages as one writer.
    transitions, episodes = make_history(N)
    by_end = {e.end_index: e for e in episodes}
    with BagWriter(resumed, PROVENANCE, append=True, compression="zstd", max_bag_size=100_000) as writer:
        assert writer.next_index == 2000
        with pytest.raises(DcurError, match="expected 2000, got 1999"):
            writer.write_transition(transitions[1999])
        for t in transitions[2000:]:
            writer.write_transition(t)
            if t.index + 1 in by_end:
                writer.write_episode(by_end[t.index + 1])
        writer.write_evaluation(EvaluationResult(3, 300, 50, (1.5, 2.5), (10, 12), 3.0))
    _check_complete(resumed, evaluations=3)
    a, b = load_teacher_bag(whole), load_teacher_bag(resumed)
    for name in ("observations", "actions", "rewards", "terminated", "truncated", "episode", "step"):
        np.testing.assert_array_equal(getattr(a.arrays, name), getattr(b.arrays, name), err_msg=name)
    assert a.episodes == b.episodes and a.evaluations == b.evaluations


def test_the_player_plays_a_compressed_split_bag(processes, tmp_path: Path) -> None:
    from tests.helpers.player import EVERY, START, make_feed
    from tests.helpers.rosclient import ros_client

    path = tmp_path / "packed"
    _write(path, compression="zstd", max_bag_size=100_000)
    assert len(open_bag(path).storage_files) >= 3
    processes.dcur("player", "node", "player", "--bag", str(path), "--curriculum", "all", "--start-step",
                   str(START), "--refresh-every", str(EVERY), "--chunk-size", "700")
    transitions, _ = make_history(N)
    with ros_client("student_of_a_split_bag") as (node, executor):
        feed = make_feed(node, executor, curriculum="all")
        assert feed.window(START) == (0, N)
        np.testing.assert_array_equal(feed.teacher.obs_buf[:N],
                                      np.stack([t.observation for t in transitions]).astype(np.float32))
        np.testing.assert_array_equal(feed.teacher.act_buf[:N],
                                      np.stack([t.action for t in transitions]).astype(np.float32))


def test_a_continued_bag_whose_writer_died_is_recovered_whole(tmp_path: Path) -> None:
    """metadata.yaml lists only the first run's file; the continued run's file is found too."""
    path = tmp_path / "bag"
    _write(path, n=1000, evaluations=0)
    transitions, episodes = make_history(N)
    by_end = {e.end_index: e for e in episodes}
    writer = BagWriter(path, PROVENANCE, append=True, flush_every=100, flush_interval_s=3600)
    for t in transitions[1000:2500]:
        writer.write_transition(t)
        if t.index + 1 in by_end:
            writer.write_episode(by_end[t.index + 1])
    killed = tmp_path / "killed"
    shutil.copytree(path, killed)
    writer.close()
    assert open_bag(killed).transition_count == 1000, "metadata.yaml still describes the first run"
    report = recover_bag(killed)
    assert report.needed and 2400 <= report.kept[TRANSITIONS_TOPIC] <= 2500
    assert [f.name for f in open_bag(killed).storage_files] == ["killed_0.mcap", "killed_1.mcap"]
    assert truncate_bag(killed, 2000, 200, 0).kept[TRANSITIONS_TOPIC] == 2000

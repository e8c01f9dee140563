"""Tests of dcur_ros.bag: round trips, independent decoding, errors, CLI, crash recovery."""

from __future__ import annotations

import dataclasses
import io
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from dcur_ros.bag import (
    EPISODES_TOPIC,
    EVALUATIONS_TOPIC,
    TRANSITIONS_TOPIC,
    BagWriter,
    load_teacher_bag,
    load_transitions,
    open_bag,
    read_episodes,
    read_evaluations,
    recover_bag,
    verify_bag,
)
from dcur_ros.bag.reader import scan_mcap
from dcur_ros.cli import bag as bag_cli
from dcur_ros.errors import BagError, ContinuityError, DcurError
from dcur_ros.messages import encode_transition
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition
from tests.helpers.bags import ACT, OBS, PROVENANCE, make_history

REPO = Path(__file__).resolve().parents[1]
EVALUATION = EvaluationResult(
    epoch=1,
    env_steps=100,
    gradient_steps=50,
    episode_returns=(1.5, 2.5),
    episode_lengths=(10, 12),
    wall_time=3.0,
)


def write_bag(path: Path, n: int = 95, **kwargs) -> tuple[list[Transition], list[EpisodeResult]]:
    transitions, episodes = make_history(n)
    by_end = {e.end_index: e for e in episodes}
    with BagWriter(path, PROVENANCE, **kwargs) as writer:
        for t in transitions:
            writer.write_transition(t)
            if t.index + 1 in by_end:
                writer.write_episode(by_end[t.index + 1])
        writer.write_evaluation(EVALUATION)
    return transitions, episodes


@pytest.fixture
def bag(tmp_path: Path) -> tuple[Path, list[Transition], list[EpisodeResult]]:
    path = tmp_path / "bag"
    transitions, episodes = write_bag(path)
    return path, transitions, episodes


# --------------------------------------------------------------------------- round trips


def test_load_round_trip(bag) -> None:
    path, transitions, episodes = bag
    arrays = load_transitions(path)
    assert len(arrays) == len(transitions) and arrays.first_index == 0
    expected = type(arrays).from_transitions(transitions)
    for name in ("episode", "step", "observations", "actions", "rewards", "next_observations"):
        np.testing.assert_array_equal(getattr(arrays, name), getattr(expected, name), err_msg=name)
    np.testing.assert_array_equal(arrays.terminated, expected.terminated)
    np.testing.assert_array_equal(arrays.truncated, expected.truncated)
    assert arrays.observations.dtype == np.float64 and arrays.episode.dtype == np.uint32
    assert read_episodes(path) == episodes
    assert read_evaluations(path) == [EVALUATION]
    teacher = load_teacher_bag(path)
    assert len(teacher) == len(transitions) and teacher.episodes == episodes
    assert teacher.evaluations == [EVALUATION] and teacher.path == path


def test_independent_mcap_decoding(bag) -> None:
    """The bag decodes with mcap + mcap_ros2 alone, from the schemas inside the MCAP."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, transitions, episodes = bag
    (mcap_file,) = path.glob("*.mcap")
    seen: dict[str, list] = {TRANSITIONS_TOPIC: [], EPISODES_TOPIC: [], EVALUATIONS_TOPIC: []}
    with mcap_file.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        schemas = {s.name: s for s in reader.get_summary().schemas.values()}
        assert schemas["dcur_interfaces/msg/Transition"].encoding == "ros2msg"
        assert b"float64[] next_observation" in schemas["dcur_interfaces/msg/Transition"].data
        for _, channel, _, msg in reader.iter_decoded_messages():
            seen[channel.topic].append(msg)
    assert len(seen[TRANSITIONS_TOPIC]) == len(transitions)
    for t, m in zip(transitions, seen[TRANSITIONS_TOPIC], strict=True):
        assert (m.index, m.episode, m.step) == (t.index, t.episode, t.step)
        np.testing.assert_array_equal(np.asarray(m.observation), t.observation)
        np.testing.assert_array_equal(np.asarray(m.action), t.action)
        np.testing.assert_array_equal(np.asarray(m.next_observation), t.next_observation)
        assert m.reward == t.reward and m.terminated == t.terminated and m.truncated == t.truncated
    for e, m in zip(episodes, seen[EPISODES_TOPIC], strict=True):
        assert (m.episode, m.length, m.first_index, m.end_index) == (
            e.episode,
            e.length,
            e.first_index,
            e.end_index,
        )
        assert m.episode_return == e.episode_return and m.terminated == e.terminated
    (ev,) = seen[EVALUATIONS_TOPIC]
    assert list(ev.episode_returns) == [1.5, 2.5] and list(ev.episode_lengths) == [10, 12]
    assert ev.mean_return == pytest.approx(2.0) and ev.epoch == 1


def test_provenance_round_trip(bag) -> None:
    path, transitions, _ = bag
    info = open_bag(path)
    prov = info.provenance
    assert prov["dcur.env_id"] == "Hopper-v4"
    assert prov["dcur.observation_dim"] == OBS and prov["dcur.action_dim"] == ACT
    assert prov["dcur.action_low"] == (-1.0, -1.0, -1.0) and prov["dcur.action_high"] == (1.0, 1.0, 1.0)
    assert prov["dcur.seed"] == 7 and prov["dcur.algo"] == "td3"
    assert prov["dcur.hyperparameters"] == {"lr": 0.001, "hidden": [256, 256]}
    assert prov["dcur.producer"] == "in-process" and prov["team.note"] == "passed through"
    import dcur_ros

    assert prov["dcur.version"] == dcur_ros.__version__
    assert info.first_index == 0 and info.last_index == len(transitions) - 1
    assert info.topics[TRANSITIONS_TOPIC].count == len(transitions)
    assert info.topics[TRANSITIONS_TOPIC].msgtype == "dcur_interfaces/msg/Transition"


def test_write_raw_equals_typed(tmp_path: Path) -> None:
    transitions, _ = make_history(30)
    from dcur_ros.messages.reference import encode_transition as handwritten

    assert encode_transition(transitions[3]) == handwritten(transitions[3])
    for name, raw in (("typed", False), ("raw", True)):
        with BagWriter(tmp_path / name, PROVENANCE) as writer:
            for t in transitions:
                if raw:
                    writer.write_raw(TRANSITIONS_TOPIC, encode_transition(t), 1000 + t.index)
                else:
                    writer.write_transition(t, 1000 + t.index)
    a, b = load_transitions(tmp_path / "typed"), load_transitions(tmp_path / "raw")
    for name in ("episode", "step", "observations", "actions", "rewards", "next_observations", "terminated"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    (fa,), (fb,) = (tmp_path / "typed").glob("*.mcap"), (tmp_path / "raw").glob("*.mcap")
    ra, rb = scan_mcap(fa)[TRANSITIONS_TOPIC], scan_mcap(fb)[TRANSITIONS_TOPIC]
    assert ra.log_times == rb.log_times == [1000 + t.index for t in transitions]
    assert [bytes(d) for d in ra.data] == [bytes(d) for d in rb.data]


# --------------------------------------------------------------------------- writer checks


def test_gap_duplicate_dimension_errors(tmp_path: Path) -> None:
    transitions, _ = make_history(5)
    with BagWriter(tmp_path / "b", PROVENANCE) as writer:
        writer.write_transition(transitions[0])
        writer.write_transition(transitions[1])
        with pytest.raises(ContinuityError, match="expected 2, got 1"):
            writer.write_transition(transitions[1])
        with pytest.raises(ContinuityError, match="expected 2, got 3"):
            writer.write_transition(transitions[3])
        with pytest.raises(ContinuityError, match="expected 2, got 4"):
            writer.write_raw(TRANSITIONS_TOPIC, encode_transition(transitions[4]))
        t2 = transitions[2]
        short = Transition(2, 0, 2, t2.observation[:5], t2.action, 0.0, t2.next_observation[:5], False, False)
        with pytest.raises(ContinuityError, match="observation_dim 5"):
            writer.write_transition(short)
        with pytest.raises(ContinuityError, match="observation_dim 5"):
            writer.write_raw(TRANSITIONS_TOPIC, encode_transition(short))
        wide = Transition(2, 0, 2, t2.observation, np.zeros(4), 0.0, t2.next_observation, False, False)
        with pytest.raises(ContinuityError, match="action_dim 4"):
            writer.write_transition(wide)
        with pytest.raises(ContinuityError, match="not a little-endian CDR"):
            writer.write_raw(TRANSITIONS_TOPIC, b"\x01\x00\x00\x00" + bytes(60))
        writer.write_transition(t2)  # the writer is still usable after rejected input
    assert len(load_transitions(tmp_path / "b")) == 3


def test_existing_path_and_bad_provenance(bag, tmp_path: Path) -> None:
    path, _, _ = bag
    with pytest.raises(DcurError, match="exists already"):
        BagWriter(path, PROVENANCE)
    BagWriter(path, PROVENANCE, overwrite=True).close()
    with pytest.raises(BagError, match="no transitions"):
        load_transitions(path)
    other = tmp_path / "not_a_bag"
    other.mkdir()
    (other / "precious.txt").write_text("x")
    with pytest.raises(DcurError, match="refusing to overwrite"):
        BagWriter(other, PROVENANCE, overwrite=True)
    with pytest.raises(DcurError, match=r"lacks dcur\.action_dim"):
        BagWriter(tmp_path / "x", {"env_id": "E", "observation_dim": 3})


# --------------------------------------------------------------------------- reader errors


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, env=env, cwd=REPO, timeout=60, check=False
    )


def _broken_bags(tmp_path: Path, good: Path) -> dict[str, tuple[Path, str]]:
    cases: dict[str, tuple[Path, str]] = {"missing": (tmp_path / "nope", "does not exist")}
    empty = tmp_path / "empty"
    empty.mkdir()
    cases["empty"] = (empty, "empty directory")
    not_dir = tmp_path / "file.txt"
    not_dir.write_text("x")
    cases["not a directory"] = (not_dir, "not a directory")
    truncated = tmp_path / "truncated"
    shutil.copytree(good, truncated)
    (mcap_file,) = truncated.glob("*.mcap")
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) // 2])
    cases["truncated"] = (truncated, "unreadable")
    no_meta = tmp_path / "no_meta"
    shutil.copytree(good, no_meta)
    (no_meta / "metadata.yaml").unlink()
    cases["no metadata"] = (no_meta, "dcur bag recover")
    return cases


def test_reader_errors_are_one_line(bag, tmp_path: Path) -> None:
    good, _, _ = bag
    for name, (path, needle) in _broken_bags(tmp_path, good).items():
        for func in (open_bag, load_transitions, load_teacher_bag):
            with pytest.raises(BagError) as info:
                func(path)
            message = str(info.value)
            assert needle in message, (name, message)
            assert "\n" not in message and str(path) in message, (name, message)


def test_bag_without_transitions_topic(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    msg = store.types["std_msgs/msg/String"](data="hi")
    with Writer(tmp_path / "other", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        writer.write(conn, 1, store.serialize_cdr(msg, "std_msgs/msg/String"))
    with pytest.raises(BagError, match=f"no {TRANSITIONS_TOPIC} topic"):
        load_transitions(tmp_path / "other")
    report = verify_bag(tmp_path / "other")
    assert not report.ok and any("no transitions" in p for p in report.problems)


def test_cli_functions(bag, tmp_path: Path) -> None:
    good, transitions, _ = bag
    out = io.StringIO()
    assert bag_cli.run_info(good, out=out) == 0
    text = out.getvalue()
    assert f"indices 0..{len(transitions) - 1}" in text and "dcur.env_id: Hopper-v4" in text
    out = io.StringIO()
    assert bag_cli.run_verify(good, out=out) == 0 and out.getvalue().startswith("OK")
    cases = _broken_bags(tmp_path, good)
    for name, (path, _) in cases.items():
        if name in ("missing", "not a directory"):
            with pytest.raises(DcurError):
                bag_cli.run_verify(path, out=io.StringIO())
        else:
            out = io.StringIO()
            assert bag_cli.run_verify(path, out=out) == 1, name
            assert "FAILED" in out.getvalue()
        with pytest.raises(DcurError):
            bag_cli.run_info(path, out=io.StringIO())
    # stand-alone entry point: error line and exit 2, never a traceback
    proc = _cli("-m", "dcur_ros.cli.bag", "bag", "info", str(cases["truncated"][0]))
    assert proc.returncode == 2 and proc.stderr.startswith("dcur: error: ") and "Traceback" not in proc.stderr
    proc = _cli("-m", "dcur_ros.cli.bag", "bag", "verify", str(cases["empty"][0]))
    assert proc.returncode == 1 and "empty directory" in proc.stdout


def test_main_cli(bag, tmp_path: Path) -> None:
    good, _, _ = bag
    proc = _cli("-m", "dcur_ros.cli", "bag", "verify", str(good))
    assert proc.returncode == 0, proc.stderr
    proc = _cli("-m", "dcur_ros.cli", "bag", "info", str(tmp_path / "missing"))
    assert proc.returncode == 2 and "dcur: error:" in proc.stderr and "Traceback" not in proc.stderr


# --------------------------------------------------------------------------- verify and recover


def test_verify_reports_inconsistent_episodes(tmp_path: Path) -> None:
    transitions, episodes = make_history(30)
    with BagWriter(tmp_path / "b", PROVENANCE) as writer:
        for t in transitions:
            writer.write_transition(t)
        writer.write_episode(episodes[0])
        bad = episodes[1]
        writer.write_episode(
            EpisodeResult(
                bad.episode,
                bad.episode_return + 1.0,
                bad.length,
                bad.first_index,
                bad.end_index,
                bad.terminated,
                bad.truncated,
                bad.wall_time,
            )
        )
    report = verify_bag(tmp_path / "b")
    assert not report.ok
    assert any("episode_return" in p for p in report.problems), report.problems
    assert report.counts[TRANSITIONS_TOPIC] == 30


def test_verify_audits_the_teacher_data_a_student_learns_from(tmp_path: Path) -> None:
    transitions, _ = make_history(30)
    good = tmp_path / "good"
    with BagWriter(good, {**PROVENANCE, "dcur.max_episode_steps": 10}) as writer:
        for t in transitions:
            writer.write_transition(t)
    assert verify_bag(good).ok, verify_bag(good).problems

    moved = transitions[3].next_observation + 1.0
    transitions[3] = dataclasses.replace(transitions[3], next_observation=moved)
    transitions[5] = dataclasses.replace(transitions[5], action=np.array([1.5, 0.0, 0.0]))
    transitions[14] = dataclasses.replace(transitions[14], truncated=True)
    transitions[29] = dataclasses.replace(transitions[29], terminated=False, truncated=False)
    with BagWriter(tmp_path / "bad", {**PROVENANCE, "dcur.max_episode_steps": 10}) as writer:
        for t in transitions:
            writer.write_transition(t)
    problems = verify_bag(tmp_path / "bad").problems
    assert any("observation[i+1]" in p and "(first at: 3)" in p for p in problems), problems
    assert any("1 actions outside the action bounds (first at: 5)" in p for p in problems), problems
    assert any("truncated before the time limit" in p and "first at: 14" in p for p in problems), problems
    assert any("without ending their episode (first at: 29)" in p for p in problems), problems


WRITER_SCRIPT = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {repo!r})
    from tests.helpers.bags import PROVENANCE, make_history
    from dcur_ros.bag import BagWriter
    transitions, episodes = make_history({n})
    by_end = {{e.end_index: e for e in episodes}}
    writer = BagWriter({path!r}, PROVENANCE, flush_every=50)
    for t in transitions:
        writer.write_transition(t)
        if t.index + 1 in by_end:
            writer.write_episode(by_end[t.index + 1])
    print("written", flush=True)
    time.sleep(60)
    """
)


def test_recover_killed_writer(tmp_path: Path) -> None:
    path, n = tmp_path / "killed", 400
    script = WRITER_SCRIPT.format(repo=str(REPO), n=n, path=str(path))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "written"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (path / "metadata.yaml").exists()
    with pytest.raises(BagError, match="dcur bag recover"):
        load_transitions(path)

    # A writer that died mid-write also leaves a cut record at the end of the file.
    (mcap_file,) = path.glob("*.mcap")
    with mcap_file.open("ab") as f:
        f.write(b"\x06" + (10_000).to_bytes(8, "little") + b"partial chunk")

    out = io.StringIO()
    assert bag_cli.run_recover(path, out=out) == 0, out.getvalue()
    report = verify_bag(path)
    assert report.ok, report.problems
    # flush_every=50 and 400 transitions: everything up to the last flush survives.
    assert report.last_index is not None and report.last_index >= 349
    arrays = load_transitions(path)
    expected, episodes = make_history(report.last_index + 1)
    np.testing.assert_array_equal(arrays.observations, np.stack([t.observation for t in expected]))
    teacher = load_teacher_bag(path)
    assert teacher.provenance["dcur.env_id"] == "Hopper-v4"
    assert teacher.provenance["dcur.hyperparameters"] == {"lr": 0.001, "hidden": [256, 256]}
    assert teacher.episodes == [e for e in episodes if e.end_index <= len(arrays)]
    assert (path / f"{mcap_file.name}.orig").exists()
    # A second recover finds nothing to do.
    assert not recover_bag(path).needed


def test_recover_truncated_copy_without_metadata(tmp_path: Path) -> None:
    """A copy cut at an arbitrary byte, with metadata.yaml missing: keep the complete chunks."""
    n = 3000
    path = tmp_path / "cut"
    write_bag(path, n=n, flush_every=200)
    (mcap_file,) = path.glob("*.mcap")
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: int(len(data) * 0.6)])
    (path / "metadata.yaml").unlink()
    report = recover_bag(path, keep_backup=False)
    assert report.needed and report.backups == []
    assert report.last_index is not None and 1000 < report.last_index < n - 1
    assert report.kept[TRANSITIONS_TOPIC] == report.last_index + 1
    assert "MCAP metadata record" in report.provenance_source
    verified = verify_bag(path)
    assert verified.ok, verified.problems
    assert not list(path.glob("*.orig")) and not (path / ".dcur-recover").exists()


def test_periodic_flush_keeps_data_on_disk(tmp_path: Path) -> None:
    """Without close, all but the last unflushed messages are already in the file."""
    transitions, _ = make_history(120)
    writer = BagWriter(tmp_path / "open", PROVENANCE, flush_every=50, flush_interval_s=3600)
    for t in transitions:
        writer.write_transition(t)
    snapshot = tmp_path / "snapshot"
    shutil.copytree(tmp_path / "open", snapshot)
    writer.close()
    report = recover_bag(snapshot)
    assert report.last_index == 99  # two flushes of 50; the last 20 were still in memory

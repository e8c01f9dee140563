"""The player node and PlayerFeed: curriculum-gated, lossless, in order; faults end clearly."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from dcur_nodes.common import StopFlag, spin_until
from dcur_nodes.transport.feed import PlayerFeed
from rosbags.rosbag2 import StoragePlugin, Writer

from dcur_ros.bag import BagWriter
from dcur_ros.bag.schema import TOPIC_TYPES, TRANSITIONS_TOPIC, encode_provenance
from dcur_ros.curriculum import Curriculum, CurriculumSchedule
from dcur_ros.errors import ContinuityError, DcurError, NodeDied
from dcur_ros.messages import encode_transition, get_typestore
from dcur_ros.transitions import Transition, TransitionArrays, random_arrays
from tests.helpers.player import (
    ACT,
    EVERY,
    OBS,
    START,
    N,
    assert_same_rows,
    make_feed,
    start_player,
    write_bag,
)
from tests.helpers.project import run_dcur
from tests.helpers.rosclient import ros_client, spin_for

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def teacher_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, TransitionArrays]:
    arrays = random_arrays(N)
    return write_bag(tmp_path_factory.mktemp("player") / "teacher", arrays), arrays


# --------------------------------------------------------------------------- wire format


# --------------------------------------------------------------------------- protocol


@pytest.mark.parametrize(("spec", "t_end"), [("add:p=2K,f=1K", 2700), ("scale:c=1.0", 3200), ("all", 400)])
def test_player_feeds_curriculum_windows_losslessly(processes, teacher_bag, spec, t_end):
    bag, arrays = teacher_bag
    start_player(processes, bag, spec)
    schedule = CurriculumSchedule(Curriculum.parse(spec), N, START, EVERY)
    with ros_client("student_feed") as (node, executor):
        feed = make_feed(node, executor, curriculum=spec)
        assert (feed.total, feed.curriculum) == (N, Curriculum.parse(spec).spec)
        assert feed.teacher.size == 0, "nothing may arrive before the first progress"
        lows, max_high = [], 0
        for t in range(START, t_end):
            window = feed.window(t)
            assert window == schedule.window_at(t), t
            if t == schedule.refresh_step(t):
                max_high = max(max_high, window[1])
                assert feed.teacher.size == max_high, f"step {t}: released beyond or short of the gate"
                lows.append(window[0])
                if t - START < 3 * EVERY:
                    # The feed has announced the next step, whose data comes while this block trains
                    # (in its own time on a loaded machine); nothing beyond that step's gate may follow.
                    ahead = max(max_high, schedule.window_at(t + EVERY)[1])
                    spin_until(node, lambda a=ahead: feed.teacher.size >= a, StopFlag(), 60.0,
                               f"the look-ahead's data of step {t + EVERY}", executor=executor)
                    spin_for(executor, 0.2)
                    assert feed.teacher.size == ahead, f"step {t}: the look-ahead sent beyond its gate"
        assert_same_rows(feed, arrays)
        if spec.startswith("add"):
            assert lows[0] == 0 and lows[-1] > 0, "the window's low must move with p > 0"
        if spec == "all":
            assert feed.teacher.full
        assert processes.processes[0][1].poll() is None, "the player must stay up"
    assert processes.stop("player", signal.SIGINT) == 0, processes.log("player")


def test_the_feed_looks_no_further_ahead_than_the_students_last_step(processes, teacher_bag):
    bag, arrays = teacher_bag
    start_player(processes, bag, "scale:c=1.0")
    end = START + 2 * EVERY
    with ros_client("student_last_steps") as (node, executor):
        feed = make_feed(node, executor, end_step=end)
        for t in range(START, end):
            assert feed.window(t) == (0, t - (t - START) % EVERY)
        spin_for(executor, 1.0)
        # Without end_step the feed would announce step `end`, and the player would send up to it.
        assert feed.teacher.size == end - EVERY, "data released past the student's last step"
        assert_same_rows(feed, arrays)


def test_a_second_student_is_refused(processes, teacher_bag):
    """The student refuses a player that has released data to another. (The player, in warn mode here,
    would otherwise stop on the second student's publishers as intruders, in a race with that refusal:
    tests/test_stream_integrity.py checks that rule.)"""
    bag, _ = teacher_bag
    start_player(processes, bag, "all", "player", "--intruders", "warn")
    with ros_client("student_first") as (node, executor):
        assert make_feed(node, executor).window(START) == (0, N)
    with ros_client("student_second") as (node, executor), pytest.raises(DcurError, match="already released"):
        make_feed(node, executor)


def test_bag_dims_differing_from_the_env_are_refused(processes, teacher_bag):
    bag, _ = teacher_bag
    start_player(processes, bag, "scale:c=1.0")
    with ros_client("student_dims") as (node, executor), \
            pytest.raises(ContinuityError, match=r"obs_dim=11, act_dim=3.*obs_dim=17, act_dim=6"):
        PlayerFeed(node, executor, (17, 6), start_step=START, refresh_every=EVERY, startup_timeout_s=60.0)


# --------------------------------------------------------------------------- faults


def _one_line_error(result) -> str:
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("dcur player: error: "), lines[0]
    return lines[0]


def test_missing_bag_exits_with_one_line_error(ros_env, tmp_path):
    result = run_dcur(["node", "player", "--bag", str(tmp_path / "nope")], env=ros_env, timeout=60)
    assert "does not exist" in _one_line_error(result)


def test_empty_bag_exits_with_one_line_error(ros_env, tmp_path):
    with BagWriter(tmp_path / "empty", {"env_id": "Hopper-v5", "observation_dim": OBS, "action_dim": ACT}):
        pass
    result = run_dcur(["node", "player", "--bag", str(tmp_path / "empty")], env=ros_env, timeout=60)
    assert "no transitions" in _one_line_error(result)


def test_bag_with_a_gap_exits_with_one_line_error(ros_env, tmp_path):
    # BagWriter refuses gaps, so this bag is written with rosbags directly.
    path = tmp_path / "gap"
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    for key, value in encode_provenance({"env_id": "Hopper-v5", "observation_dim": OBS,
                                         "action_dim": ACT}).items():
        writer.set_custom_data(key, value)
    writer.open()
    connection = writer.add_connection(TRANSITIONS_TOPIC, TOPIC_TYPES[TRANSITIONS_TOPIC],
                                       typestore=get_typestore())
    for i in (0, 1, 3):
        writer.write(connection, 1000 + i, encode_transition(Transition(
            i, 0, i, np.zeros(OBS), np.zeros(ACT), 0.0, np.zeros(OBS), False, False)))
    writer.close()
    result = run_dcur(["node", "player", "--bag", str(path)], env=ros_env, timeout=60)
    assert "gap" in _one_line_error(result)


def test_killed_player_raises_node_died(processes, teacher_bag):
    bag, _ = teacher_bag
    player = start_player(processes, bag, "scale:c=1.0")
    with ros_client("student_orphan") as (node, executor):
        feed = make_feed(node, executor)
        for t in range(START, START + 4 * EVERY):
            feed.window(t)
        os.killpg(player.pid, signal.SIGKILL)
        player.wait()
        start = time.monotonic()
        with pytest.raises(NodeDied, match="player"):
            # The feed announced START + 4 * EVERY before the kill, so that window may have arrived;
            # the next one is announced only now, to a player that is gone.
            feed.window(START + 4 * EVERY)
            feed.window(START + 5 * EVERY)
        # Not a speed check: without liveliness the feed would wait forever (slow under load).
        assert time.monotonic() - start < 60.0

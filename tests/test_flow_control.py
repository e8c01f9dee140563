"""Nothing is lost when a node stalls: the logger or the student stopped (SIGSTOP) for 30 s.

30 s is longer than Fast DDS's participant lease (20 s), after which the transport
drops the stalled reader and, before this flow control, lost what it held (see
dcur_nodes.logger). The runs must finish with every transition, episode and
evaluation, equal to the same run in-process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dcur_ros.bag import load_teacher_bag, verify_bag
from dcur_ros.bag.reader import load_transitions, read_episodes
from dcur_ros.results.runlog import read_progress, read_test_returns
from tests.helpers.csvtools import without_wall_time
from tests.helpers.proctools import child_running, start_logger
from tests.helpers.project import ROOT, run_dcur
from tests.helpers.rosclient import ros_client, spin_for, wait_for

pytestmark = pytest.mark.timeout(600)

PAUSE_S = 30.0
TEACH = ["--env", "Pendulum-v1", "--algo", "td3", "--seed", "12", "--steps-per-epoch", "500",
         "--set", "start_steps=300", "--set", "update_after=200", "--set", "hidden_sizes=32,32",
         "--set", "num_test_episodes=2", "--no-tensorboard", "--epochs", "4"]
LEARN = ["--algo", "td3", "--steps-per-epoch", "400", "--set", "update_after=200",
         "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=2", "--seed", "94",
         "--curriculum", "scale:c=1.0", "--online", "10", "--no-tensorboard", "--epochs", "4"]
FIELDS = ("episode", "step", "observations", "actions", "rewards", "next_observations",
          "terminated", "truncated")


def _run_with_a_pause(args: list[str], out: Path, env: dict[str, str], node: str) -> str:
    """`dcur ARGS --out OUT` over ROS; once its first epoch is logged, `node` is stopped for PAUSE_S."""
    process = subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", *args, "--out", str(out)], env=env,
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    try:
        progress = out / "progress.csv"
        deadline = time.monotonic() + 300
        while not (progress.exists() and len(progress.read_text().splitlines()) >= 2):
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        pid = child_running(process.pid, f"dcur_nodes.{node}")
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(PAUSE_S)
        finally:
            os.kill(pid, signal.SIGCONT)
        stdout, stderr = process.communicate(timeout=400)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == 0, stdout + stderr
    return stdout


@pytest.fixture(scope="module")
def teacher(tmp_path_factory) -> Path:
    """The in-process teacher: the reference of the logger test, the bag of the student test."""
    out = tmp_path_factory.mktemp("local") / "teacher"
    result = run_dcur(["teach", "--in-process", *TEACH, "--out", str(out)])
    assert result.returncode == 0, result.stderr
    return out


def test_logger_stopped_for_30_s_loses_nothing(teacher, tmp_path, ros_env):
    ros, local = tmp_path / "ros", teacher
    _run_with_a_pause(["teach", *TEACH], ros, ros_env, "logger")
    report = verify_bag(ros / "bag")
    assert report.ok, report.problems
    a, b = load_teacher_bag(local / "bag"), load_teacher_bag(ros / "bag")
    assert len(b) == 2000
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a.arrays, name), getattr(b.arrays, name), err_msg=name)
    assert [e.episode for e in b.episodes] == list(range(10))
    assert [e.episode_returns for e in a.evaluations] == [e.episode_returns for e in b.evaluations]
    assert without_wall_time(read_progress(ros)) == without_wall_time(read_progress(local))
    teacher_log = (ros / "logs" / "teacher.log").read_text()
    assert "waiting" in teacher_log, "the teacher must have held back while the logger was stopped"


def test_student_stopped_for_30_s_gets_everything_from_the_player(teacher, tmp_path, ros_env):
    teacher_bag = teacher
    ros, local = tmp_path / "ros", tmp_path / "local"
    _run_with_a_pause(["learn", "--bag", str(teacher_bag), *LEARN], ros, ros_env, "student")
    result = run_dcur(["learn", "--in-process", "--bag", str(teacher_bag), *LEARN, "--out", str(local)])
    assert result.returncode == 0, result.stderr
    assert without_wall_time(read_progress(ros)) == without_wall_time(read_progress(local))
    for x, y in zip(read_test_returns(ros), read_test_returns(local), strict=True):
        np.testing.assert_array_equal(x, y)
    assert "this process did not run for" in (ros / "logs" / "student.log").read_text()


def test_a_gap_is_seen_at_once_and_repaired_from_the_producers_window(processes, tmp_path):
    """A producer whose transport lost transition 3 and episode 1: the logger asks, the producer re-sends."""
    from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
    from dcur_interfaces.msg import Transition as TransitionMsg
    from dcur_nodes.transport.flow import RetainedPublisher

    bag = tmp_path / "bag"
    logger = start_logger(processes, bag)
    with ros_client("lossy_producer") as (node, executor):
        transitions = RetainedPublisher(node, TransitionMsg, "transitions", "transitions")
        episodes = RetainedPublisher(node, EpisodeResultMsg, "episodes", "episodes")
        wait_for(lambda: transitions.get_subscription_count() >= 1 and episodes.get_subscription_count() >= 1,
                 60, "the logger to subscribe")
        time.sleep(0.5)  # the logger's resend publishers must match ours too
        for index in range(6):
            msg = TransitionMsg(index=index, episode=index // 2, step=index % 2, observation=[0.0, 1.0],
                                action=[0.5], next_observation=[1.0, 2.0], reward=1.0,
                                truncated=index % 2 == 1)
            if index == 3:
                transitions.retained.append((index, msg))  # kept for re-sending, but lost on the way
            else:
                transitions.publish(index, msg)
        for number in range(3):
            msg = EpisodeResultMsg(episode=number, episode_return=2.0, length=2, first_index=2 * number,
                                   end_index=2 * number + 2, truncated=True)
            if number == 1:
                episodes.retained.append((number, msg))
            else:
                episodes.publish(number, msg)

        def acknowledged() -> bool:
            executor.spin_once(timeout_sec=0.05)
            return transitions.acknowledged == 6 and episodes.acknowledged == 3
        wait_for(acknowledged, 30, "the logger to acknowledge everything")
        assert transitions.resent >= 2 and episodes.resent >= 1
        assert not transitions.retained and not episodes.retained, "acknowledged messages are let go"
    assert processes.stop("logger", signal.SIGINT) == 0
    log = processes.log("logger")
    assert "transition index gap: expected 3, got 4; asking the producer to send again from 3" in log, log
    assert "episode number gap: expected 1, got 2" in log, log
    assert list(load_transitions(bag).episode) == [0, 0, 1, 1, 2, 2]
    assert [e.episode for e in read_episodes(bag)] == [0, 1, 2]
    assert verify_bag(bag).ok
    assert logger.returncode == 0


def test_a_lost_tail_is_probed_and_then_repaired(processes, tmp_path):
    """The transport lost a stream's last messages, so no later one shows a gap, and the producer saw
    no rematch: once acknowledgements stall, its tail probe shows the logger the gap, and the logger
    asks for the rest."""
    from dcur_interfaces.msg import Transition as TransitionMsg
    from dcur_nodes.transport.flow import RetainedPublisher

    bag = tmp_path / "bag"
    logger = start_logger(processes, bag)
    with ros_client("tail_losing_producer") as (node, executor):
        transitions = RetainedPublisher(node, TransitionMsg, "transitions", "transitions")
        wait_for(lambda: transitions.get_subscription_count() >= 1, 60, "the logger to subscribe")
        time.sleep(0.5)  # the logger's resend publisher must match ours too
        for index in range(6):
            msg = TransitionMsg(index=index, episode=index // 2, step=index % 2, observation=[0.0, 1.0],
                                action=[0.5], next_observation=[1.0, 2.0], reward=1.0,
                                truncated=index % 2 == 1)
            if index >= 4:
                transitions.retained.append((index, msg))  # kept for re-sending, but lost on the way
            else:
                transitions.publish(index, msg)

        def acknowledged() -> bool:
            executor.spin_once(timeout_sec=0.05)
            return transitions.acknowledged == 6
        wait_for(acknowledged, 30, "the logger to acknowledge the whole stream")
        assert transitions.probes >= 1 and transitions.resent >= 2
    assert processes.stop("logger", signal.SIGINT) == 0
    log = processes.log("logger")
    assert "transition index gap: expected 4, got 5; asking the producer to send again from 4" in log, log
    assert list(load_transitions(bag).episode) == [0, 0, 1, 1, 2, 2]
    assert verify_bag(bag).ok
    assert logger.returncode == 0


def test_what_was_published_before_the_logger_matched_is_sent_again_when_it_does(processes, tmp_path):
    """A stream's last messages, published while no reader was there, leave no gap for the logger to
    see (as the teacher's first evaluation did when discovery was slow): the producer sends them again
    once the logger matches."""
    from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
    from dcur_interfaces.msg import Transition as TransitionMsg
    from dcur_nodes.transport.flow import RetainedPublisher

    bag = tmp_path / "bag"
    with ros_client("early_producer") as (node, executor):
        transitions = RetainedPublisher(node, TransitionMsg, "transitions", "transitions")
        episodes = RetainedPublisher(node, EpisodeResultMsg, "episodes", "episodes")
        for index in range(2):
            transitions.publish(index, TransitionMsg(index=index, episode=0, step=index,
                                                     observation=[0.0, 1.0], action=[0.5],
                                                     next_observation=[1.0, 2.0], reward=1.0,
                                                     truncated=index == 1))
        episodes.publish(0, EpisodeResultMsg(episode=0, episode_return=2.0, length=2, first_index=0,
                                             end_index=2, truncated=True))
        start_logger(processes, bag)

        def acknowledged() -> bool:
            executor.spin_once(timeout_sec=0.05)
            return transitions.acknowledged == 2 and episodes.acknowledged == 1
        wait_for(acknowledged, 60, "the logger to acknowledge what was published before it matched")
        assert transitions.resent == 2 and episodes.resent == 1
    assert processes.stop("logger", signal.SIGINT) == 0
    recorded = load_transitions(bag)
    assert (recorded.first_index, list(recorded.step)) == (0, [0, 1])
    assert [e.episode for e in read_episodes(bag)] == [0]


def test_player_repairs_a_lost_batch_and_a_lost_answer(processes, tmp_path, monkeypatch):
    """The student's transport loses one batch and one window answer; the player sends them again."""
    from dcur_nodes.transport.feed import PlayerFeed

    from dcur_ros.transitions import random_arrays
    from tests.helpers.player import ACT, EVERY, OBS, START, N, assert_same_rows, make_feed, write_bag

    arrays = random_arrays(N)
    bag = write_bag(tmp_path / "teacher", arrays)
    processes.dcur("player", "node", "player", "--bag", str(bag), "--curriculum", "all", "--start-step",
                   str(START), "--refresh-every", str(EVERY), "--chunk-size", "700", "--window", "1400")
    lost = {"batches": 0, "windows": 0}
    on_batch, on_window = PlayerFeed._on_batch, PlayerFeed._on_window

    def lossy_batch(self, data):
        if self.teacher is not None and self.teacher.size == 700 and lost["batches"] == 0:
            lost["batches"] += 1  # the batch [700, 1400) never arrives
            return None
        return on_batch(self, data)

    def lossy_window(self, msg):
        if lost["windows"] == 0:
            lost["windows"] += 1
            return None
        return on_window(self, msg)

    monkeypatch.setattr(PlayerFeed, "_on_batch", lossy_batch)
    monkeypatch.setattr(PlayerFeed, "_on_window", lossy_window)
    with ros_client("lossy_student") as (node, executor):
        feed = make_feed(node, executor, curriculum="all")
        assert (feed.obs_dim, feed.act_dim) == (OBS, ACT)
        assert feed.window(START) == (0, N)
        assert feed.teacher.size == N and lost == {"batches": 1, "windows": 1}
        assert_same_rows(feed, arrays)
    log = processes.log("player")
    assert "releasing again from index 700" in log, log


def test_player_never_runs_more_than_its_window_ahead_of_the_students_acknowledgement(processes, tmp_path):
    from dcur_interfaces.msg import CurriculumWindow, PlayerInfo, StudentProgress, TransitionBatch
    from dcur_nodes.common import LATCHED_QOS, LOSSLESS_QOS
    from dcur_nodes.player import INFO_QOS, WINDOW_QOS
    from std_msgs.msg import UInt64

    from dcur_ros.transitions import random_arrays
    from tests.helpers.player import EVERY, START, N, write_bag

    bag = write_bag(tmp_path / "teacher", random_arrays(N))
    processes.dcur("player", "node", "player", "--bag", str(bag), "--curriculum", "all", "--start-step",
                   str(START), "--refresh-every", str(EVERY), "--chunk-size", "500", "--window", "1000")
    with ros_client("silent_student") as (node, executor):
        got: dict[str, list] = {"info": [], "batches": [], "windows": []}
        node.create_subscription(PlayerInfo, "player/info", got["info"].append, INFO_QOS)
        node.create_subscription(TransitionBatch, "player/batches", got["batches"].append, LOSSLESS_QOS)
        node.create_subscription(CurriculumWindow, "player/window", got["windows"].append, WINDOW_QOS)
        progress = node.create_publisher(StudentProgress, "student/progress", LOSSLESS_QOS)
        received = node.create_publisher(UInt64, "student/received", LATCHED_QOS)

        def spin_until(condition, what, timeout=30.0):
            def step():
                executor.spin_once(timeout_sec=0.05)
                return condition()
            wait_for(step, timeout, what)

        spin_until(lambda: got["info"] and progress.get_subscription_count() > 0, "the player")
        progress.publish(StudentProgress(step=START))
        spin_until(lambda: len(got["batches"]) >= 2, "the first batches")
        spin_for(executor, 1.5)
        assert [b.first_index for b in got["batches"]] == [0, 500], "2 x 500 = the window, no more"
        assert not got["windows"]
        for count in range(500, N, 500):  # acknowledging 500 more lets exactly 500 more go
            received.publish(UInt64(data=count))
            allowed = min(count + 1000, N) // 500
            spin_until(lambda a=allowed: len(got["batches"]) >= a, f"the batches after acknowledging {count}")
            assert len(got["batches"]) == allowed
        spin_until(lambda: got["windows"], "the window answer")
        assert [b.first_index for b in got["batches"]] == list(range(0, N, 500))
        assert (got["windows"][0].high, got["windows"][0].released) == (N, N)

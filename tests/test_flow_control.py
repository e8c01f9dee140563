"""Nothing is lost when a node stalls or a reply is lost: faults injected, not hoped for.

The logger or the student is stopped (SIGSTOP) for 30 s, longer than Fast DDS's participant
lease (20 s), after which the transport drops the stalled side's endpoints: the runs must
finish with every transition, episode and evaluation, equal to the same run in-process. And
a harness wrapped around a client's `call_async` drops replies and sends requests twice: the
client asks again, the server answers from what it has, and nothing is applied twice.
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
from tests.helpers.rosclient import ros_client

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


class LossyCalls:
    """Fault injection around `client.call_async`: the first copy of every request reaches the server,
    but its reply is lost (the future returned never completes); with `twice`, that copy is sent twice."""

    def __init__(self, client, twice: bool = False) -> None:
        self.real = client.call_async
        self.twice = twice
        self.seen: list = []  # the requests themselves: an id is reused once its object is freed
        self.lost = 0
        client.call_async = self

    def __call__(self, request):
        from rclpy.task import Future

        future = self.real(request)
        if any(seen is request for seen in self.seen):
            return future
        self.seen.append(request)
        self.lost += 1
        if self.twice:
            self.real(request)
        return Future()


def test_lost_logger_replies_are_asked_again_and_nothing_is_written_twice(processes, tmp_path):
    from dcur_nodes.common import StopFlag
    from dcur_nodes.transport.recording import LoggerClient

    from dcur_ros.transitions import EpisodeResult
    from tests.helpers.proctools import fake_transition

    bag = tmp_path / "bag"
    logger = start_logger(processes, bag)
    with ros_client("lossy_producer") as (node, executor):
        client = LoggerClient(node, executor, StopFlag(), batch=2, timeout_s=60.0)
        lossy = LossyCalls(client.client, twice=True)
        for index in range(10):
            client.write_transition(fake_transition(index))
            if index % 2 == 1:
                client.write_episode(EpisodeResult(
                    episode=index // 2, episode_return=2.0, length=2, first_index=index - 1,
                    end_index=index + 1, terminated=False, truncated=True, wall_time=0.0))
        reply = client.flush()
        assert (reply.transitions, reply.episodes) == (10, 5)
        assert lossy.lost >= 5, "every request's first reply was lost"
    assert processes.stop("logger", signal.SIGINT) == 0
    log = processes.log("logger")
    assert "10 transitions, 5 episodes" in log and "sent again" in log, log
    assert list(load_transitions(bag).step) == [0, 1] * 5
    assert [e.episode for e in read_episodes(bag)] == list(range(5))
    assert verify_bag(bag).ok
    assert logger.returncode == 0


def test_a_lost_step_reply_is_answered_from_the_cache_never_stepped_twice(processes):
    from dcur_nodes.common import StopFlag
    from dcur_nodes.transport.clients import SimulatorClient

    from dcur_ros.sim import Simulator

    processes.dcur("simulator", "node", "simulator", "--env", "Pendulum-v1", "--seed", "5")
    local = Simulator("Pendulum-v1", 5, None, False)
    rng = np.random.default_rng(0)
    with ros_client("lossy_driver") as (node, executor):
        env = SimulatorClient(node, executor, StopFlag())
        lossy = [LossyCalls(env._reset), LossyCalls(env._step, twice=True)]
        np.testing.assert_array_equal(env.reset(), local.reset())
        for _ in range(8):
            action = rng.uniform(-2.0, 2.0, size=1)
            ours, theirs = env.step(action), local.step(action)
            assert ours.index == theirs.index
            np.testing.assert_array_equal(ours.next_observation, theirs.next_observation)
            assert ours.reward == theirs.reward
        assert [x.lost for x in lossy] == [1, 8]
    local.close()


def test_lost_fetch_replies_are_asked_again_and_the_student_gets_every_row_once(processes, tmp_path):
    from dcur_ros.transitions import random_arrays
    from tests.helpers.player import START, N, assert_same_rows, make_feed, start_player, write_bag

    arrays = random_arrays(N)
    start_player(processes, write_bag(tmp_path / "teacher", arrays), "all")
    with ros_client("lossy_student") as (node, executor):
        feed = make_feed(node, executor, curriculum="all")
        lossy = LossyCalls(feed.client, twice=True)
        assert feed.window(START) == (0, N)
        assert feed.teacher.size == N and lossy.lost >= N // 700
        assert_same_rows(feed, arrays)

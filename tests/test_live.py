"""Live students (`dcur learn --follow`): learning from a teacher over ROS while it still teaches.

A live student's progress.csv (but wall_time), test_returns.csv and policy equal those of the
same student trained afterwards on the finished bag: a TD3 cohort started with its teacher, and
a SAC student that joined when half the data was recorded, waited for its paused teacher, was
interrupted and resumed. A curriculum that looks ahead is refused at once.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from dcur_ros.results.runlog import read_progress
from tests.helpers.compare import same_run
from tests.helpers.experiments import LIVE_BLOCK, tiny_experiment
from tests.helpers.proctools import child_running
from tests.helpers.project import run_dcur

pytestmark = pytest.mark.timeout(600)

EPOCHS = 4
TEACH = ["teach", "--env", "InvertedPendulum-v5", "--algo", "td3", "--seed", "5", "--steps-per-epoch", "500",
         "--epochs", str(EPOCHS), "--set", "start_steps=300", "--set", "update_after=200",
         "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=2"]
LEARN = ["learn", "--steps-per-epoch", "500", "--epochs", str(EPOCHS), "--set", "update_after=200",
         "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=2", "--no-tensorboard"]


def _wait_for(condition, what: str, timeout: float = 240.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


def _same_results(live, offline) -> None:
    assert len(read_progress(live)) == EPOCHS
    same_run(live, offline)


def test_a_live_cohort_started_with_its_teacher_learns_what_it_would_from_the_finished_bag(
        processes, tmp_path, ros_env):
    """`dcur teach --students`: one command, the teacher and a cohort that follows it."""
    teacher = tmp_path / "teacher"
    both = run_dcur([*TEACH, "--no-tensorboard", "--out", str(teacher),
                     "--students", "scale:c=1.0,add:p=1K,f=0", "--student-seeds", "90-91"], env=ros_env)
    assert both.returncode == 0, both.stdout + both.stderr
    assert "4 live student(s)" in both.stdout
    offline = run_dcur([*LEARN, "--bag", str(teacher), "--curriculum", "scale:c=1.0,add:p=1K,f=0",
                        "--seeds", "90-91", "--in-process", "--out", str(tmp_path / "offline")], env=ros_env)
    assert offline.returncode == 0, offline.stdout + offline.stderr
    members = sorted(p.name for p in (tmp_path / "offline").iterdir() if (p / "progress.csv").is_file())
    assert len(members) == 4
    for member in members:
        _same_results(teacher / "students" / member, tmp_path / "offline" / member)
    player_log = (teacher / "students" / "logs" / "player.log").read_text()
    assert "the teacher in" in player_log, "the students followed the running teacher, not its closed bag"


def test_a_student_that_joins_half_way_waits_for_a_stopped_teacher_is_killed_resumed_and_goes_on(
        processes, tmp_path, ros_env):
    """A SAC student joins once half the data is recorded; the teacher node is then paused (SIGSTOP;
    its logger still answers). The student catches up and waits, is interrupted, resumes, and goes
    on when the teacher does."""
    teacher = tmp_path / "teacher"
    teaching = processes.dcur("teach", *TEACH, "--out", str(teacher))
    _wait_for(lambda: (teacher / "progress.csv").is_file() and len(read_progress(teacher)) >= EPOCHS // 2,
              "half the teacher's epochs")
    teacher_node = child_running(teaching.pid, "dcur_nodes.teacher")
    assert teacher_node is not None
    os.kill(teacher_node, signal.SIGSTOP)
    student = ["--algo", "sac", "--curriculum", "scale:c=1.0", "--seed", "90"]
    live = tmp_path / "live"
    try:
        follow = [*LEARN, "--follow", str(teacher), *student]
        impatient = run_dcur([*follow, "--follow-timeout", "3", "--out", str(tmp_path / "impatient")],
                             env=ros_env)
        assert impatient.returncode != 0 and "Traceback" not in impatient.stderr
        assert "recorded nothing new for" in impatient.stderr and "gave up" in impatient.stderr, \
            impatient.stderr
        processes.dcur("live", *follow, "--out", str(live))
        student_log = live / "logs" / "student.log"
        _wait_for(lambda: student_log.is_file() and "waiting for the teacher" in student_log.read_text(),
                  "the student to say that it waits")
        assert processes.stop("live", signal.SIGINT) == 130
        assert 0 < len(read_progress(live)) < EPOCHS
        player_log = live / "logs" / "player.log"
        player_log.unlink()  # the interrupted player's, which said it waited too
        resumed = processes.dcur("resumed", "learn", "--resume", str(live))
        _wait_for(lambda: player_log.is_file() and "transitions recorded, the student's window needs" in
                  player_log.read_text(), "the resumed student to wait for the teacher")
    finally:
        os.kill(teacher_node, signal.SIGCONT)
    assert teaching.wait(timeout=240) == 0, processes.log("teach")
    assert resumed.wait(timeout=240) == 0, processes.log("resumed")
    assert "has ended" not in player_log.read_text(), "it followed the running teacher"
    offline = run_dcur([*LEARN, "--bag", str(teacher), *student, "--in-process",
                        "--out", str(tmp_path / "offline")], env=ros_env)
    assert offline.returncode == 0, offline.stdout + offline.stderr
    _same_results(live, tmp_path / "offline")


def test_a_sweep_starts_a_live_block_beside_its_teacher(tmp_path, ros_env):
    """`live = true` in an experiment file: the block's cohort starts once its teacher has, and follows it."""
    text = tiny_experiment(ros=True, teacher_epochs=4)
    text = text[:text.index("[[students]]")] + LIVE_BLOCK
    (tmp_path / "live.toml").write_text(text)
    sweep = run_dcur(["sweep", str(tmp_path / "live.toml"), "--out", str(tmp_path / "out"), "--jobs", "2"],
                     env=ros_env)
    assert sweep.returncode == 0, sweep.stdout + sweep.stderr
    players = list((tmp_path / "out").rglob("player.log"))
    assert players and all("the teacher in /dcur/" in p.read_text() for p in players), players
    for member in ("ip-td3-scale_c1.0-on0-s90", "ip-td3-add_p1K_f0-on0-s90"):
        assert len(read_progress(tmp_path / "out" / "students" / "live" / member)) == 2


@pytest.mark.parametrize("curriculum", ["all", "scale:c=1.1", "add:f=1K"])
def test_a_curriculum_that_looks_ahead_cannot_follow(tmp_path, ros_env, curriculum):
    result = run_dcur([*LEARN, "--follow", "/dcur/some_teacher", "--env", "InvertedPendulum-v5",
                       "--bag", str(tmp_path / "bag"), "--curriculum", curriculum, "--seed", "1",
                       "--out", str(tmp_path / "s")], env=ros_env)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "looks ahead" in lines[0], result.stderr
    assert not (tmp_path / "s").exists()

"""Runs that resume: kill -9 at epoch 2 of 4, `--resume OUT`, and the result equals an uninterrupted run.

Teachers are compared on everything the bag and the run files hold (every transition
field, the episodes and evaluations but their wall times, progress.csv and
test_returns.csv but wall times); students on progress.csv and test_returns.csv.
An uninterrupted in-process run is the reference for both the in-process and the ROS
resumptions (tests/test_teach_ros.py and tests/test_learn_ros.py show that ROS and
in-process runs are equal). A student's checkpoint is a cohort of one's
(`dcur_ros.results.student_checkpoint`); one of an older format, a teacher's or another run's is
refused in one line.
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

from dcur_ros.bag import load_teacher_bag, open_bag, verify_bag
from dcur_ros.bag.reader import chunk_compression
from dcur_ros.results.resume import checkpoint_path, save_atomically
from dcur_ros.results.runlog import read_progress, read_test_returns
from tests.helpers.csvtools import without_wall_time
from tests.helpers.proctools import child_running
from tests.helpers.project import ROOT, run_dcur

pytestmark = pytest.mark.timeout(600)

EPOCHS = 4
TEACH = ["--env", "Pendulum-v1", "--algo", "td3", "--seed", "11", "--steps-per-epoch", "400",
         "--set", "start_steps=300", "--set", "update_after=200", "--set", "hidden_sizes=32,32",
         "--set", "num_test_episodes=2", "--no-tensorboard", "--epochs", str(EPOCHS)]
LEARN = ["--algo", "td3", "--steps-per-epoch", "400", "--set", "update_after=200",
         "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=2", "--seed", "93",
         "--curriculum", "scale:c=1.0", "--online", "10", "--no-tensorboard", "--epochs", str(EPOCHS)]
FIELDS = ("episode", "step", "observations", "actions", "rewards", "next_observations",
          "terminated", "truncated")


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted in-process teacher."""
    out = tmp_path_factory.mktemp("reference") / "teacher"
    result = run_dcur(["teach", "--in-process", *TEACH, "--out", str(out)])
    assert result.returncode == 0, result.stderr
    return out


@pytest.fixture(scope="module")
def reference_student(reference, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference") / "student"
    result = run_dcur(["learn", "--in-process", "--bag", str(reference), *LEARN, "--out", str(out)])
    assert result.returncode == 0, result.stderr
    return out


def _kill_at_epoch(args: list[str], out: Path, env: dict[str, str] | None, node: str | None,
                   epoch: int = 2) -> str:
    """Start `dcur ARGS`; once progress.csv has `epoch` rows, SIGKILL it (or its node `node`); its stderr."""
    process = subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", *args, "--out", str(out)], env=env,
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    progress = out / "progress.csv"
    deadline = time.monotonic() + 300
    try:
        while not (progress.exists() and len(progress.read_text().splitlines()) > epoch):
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "the run never reached its epoch"
            time.sleep(0.02)
        if node is None:
            os.killpg(process.pid, signal.SIGKILL)
        else:
            pid = child_running(process.pid, f"dcur_nodes.{node}")
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
        _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode != 0
    assert len(read_progress(out)) < EPOCHS, "killed before the end"
    return stderr


def _resume(out: Path, command: str, env: dict[str, str] | None) -> str:
    result = run_dcur([command, "--resume", str(out)], env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "resuming" in result.stdout and "after epoch" in result.stdout, result.stdout
    return result.stdout


def _same_run_files(a: Path, b: Path) -> None:
    assert without_wall_time(read_progress(a)) == without_wall_time(read_progress(b))
    for x, y in zip(read_test_returns(a), read_test_returns(b), strict=True):
        np.testing.assert_array_equal(x, y)
    assert len(read_progress(b)) == EPOCHS


def _same_teacher(reference: Path, resumed: Path) -> None:
    _same_run_files(reference, resumed)
    report = verify_bag(resumed / "bag")
    assert report.ok, report.problems
    a, b = load_teacher_bag(reference / "bag"), load_teacher_bag(resumed / "bag")
    assert len(a) == len(b) == EPOCHS * 400
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a.arrays, name), getattr(b.arrays, name), err_msg=name)

    def episodes(bag):
        return [(e.episode, e.episode_return, e.length, e.first_index, e.end_index) for e in bag.episodes]

    assert episodes(a) == episodes(b)
    assert [e.episode_returns for e in a.evaluations] == [e.episode_returns for e in b.evaluations]
    assert [e.epoch for e in b.evaluations] == list(range(1, EPOCHS + 1))
    assert len(open_bag(resumed / "bag").storage_files) >= 2, "the resumed run continues in a new file"


def test_in_process_teacher_killed_at_epoch_2_resumes_to_the_same_result(reference, tmp_path):
    out = tmp_path / "teacher"
    _kill_at_epoch(["teach", "--in-process", *TEACH, "--compression", "zstd"], out, None, node=None)
    assert checkpoint_path(out).exists()
    assert not (out / "bag" / "metadata.yaml").exists(), "a killed writer leaves no metadata.yaml"
    _resume(out, "teach", None)
    _same_teacher(reference, out)
    again = run_dcur(["teach", "--resume", str(out)])
    assert again.returncode == 0 and "is complete (4 epochs); nothing to resume" in again.stdout, again.stdout
    _same_teacher(reference, out)


def test_ros_teacher_killed_at_epoch_2_resumes_to_the_same_result(reference, tmp_path, ros_env):
    out = tmp_path / "teacher"
    stderr = _kill_at_epoch(["teach", *TEACH, "--compression", "zstd", "--max-bag-size", "65536"], out,
                            ros_env, node="teacher")
    assert "node 'teacher' died" in stderr, stderr
    assert checkpoint_path(out).exists()
    _resume(out, "teach", ros_env)
    _same_teacher(reference, out)
    assert "continuing" in (out / "logs" / "logger.log").read_text()
    files = open_bag(out / "bag").storage_files
    assert all(chunk_compression(f) == "zstd" for f in files) and len(files) >= 2
    assert all(f.stat().st_size < 65536 + 20_000 for f in files[:-1]), "split at --max-bag-size"


def test_resume_without_a_checkpoint_starts_again_and_bad_input_is_one_line(tmp_path):
    out = tmp_path / "teacher"
    result = run_dcur(["teach", "--in-process", *TEACH, "--checkpoint-every", "0", "--out", str(out)])
    assert result.returncode == 0, result.stderr
    assert not checkpoint_path(out).exists()
    again = run_dcur(["teach", "--resume", str(out)])
    assert again.returncode == 0, again.stderr
    assert "no checkpoint" in again.stdout and len(read_progress(out)) == EPOCHS
    for args, needle in ((["teach", "--resume", str(tmp_path / "nothing")], "no config.json"),
                         (["teach", "--resume", str(out), "--epochs", "3"], "do not also give --epochs"),
                         (["learn", "--resume", str(out)], "is a `dcur teach` run"),
                         (["teach", "--env", "Pendulum-v1"], "required: --epochs, --seed, --out")):
        bad = run_dcur(args)
        assert bad.returncode == 2 and needle in bad.stderr, (args, bad.stderr)
        assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr


@pytest.mark.parametrize("over_ros", [False, True], ids=["in-process", "ros"])
def test_student_killed_at_epoch_2_resumes_to_the_same_result(reference, reference_student, tmp_path,
                                                               ros_env, over_ros):
    out = tmp_path / "student"
    args = ["learn", "--bag", str(reference), *LEARN]
    if over_ros:
        _kill_at_epoch(args, out, ros_env, node="student")
    else:
        _kill_at_epoch([*args, "--in-process"], out, None, node=None)
    assert checkpoint_path(out).exists()
    _resume(out, "learn", ros_env)
    _same_run_files(reference_student, out)


def test_a_students_checkpoint_is_a_cohort_of_ones_and_a_foreign_one_is_refused_in_one_line(
        reference, reference_student, tmp_path):
    """An older format's checkpoint, a teacher's, and another student's in a student's directory."""
    import copy
    import shutil

    import torch

    out = tmp_path / "student"
    shutil.copytree(reference_student, out)
    state = checkpoint_path(out)
    assert sorted(p.name for p in state.parent.iterdir()) == ["buffer_m0.f32", "state.pt"]
    current = torch.load(state, weights_only=False)
    assert current["kind"] == "students" and len(current["identity"]["members"]) == 1
    other = copy.deepcopy(current)
    other["identity"]["members"][0]["train"]["seed"] = 94
    teacher = torch.load(checkpoint_path(reference), weights_only=False)
    for payload, needle in (
            ({**current, "format": 1, "kind": "student"}, "was written by an older checkpoint format"),
            (teacher, "is a teacher checkpoint, not a students'"),
            (other, "is the checkpoint of another run: its members are scale_c1.0_s94, this run's "
                    "scale_c1.0_s93")):
        save_atomically(state, payload)
        result = run_dcur(["learn", "--resume", str(out)])
        stderr = result.stderr
        assert result.returncode == 2 and needle in stderr, stderr
        assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr, stderr


def test_a_run_killed_after_its_last_checkpoint_is_finished_on_resume(reference, reference_student, tmp_path):
    """A kill between the last checkpoint and the end leaves an open bag and no policy.pt: resume
    closes the one and writes the other, from the checkpoint."""
    import shutil

    import torch

    for source, command in ((reference, "teach"), (reference_student, "learn")):
        out = tmp_path / command
        shutil.copytree(source, out)
        (out / "policy.pt").unlink()
        if command == "teach":
            (out / "bag" / "metadata.yaml").unlink()  # as a writer killed before closing leaves it
        result = run_dcur([command, "--resume", str(out)])
        assert result.returncode == 0, result.stdout + result.stderr
        assert "is complete (4 epochs)" in result.stdout and "wrote" in result.stdout, result.stdout
        written = torch.load(out / "policy.pt", weights_only=False)["state_dict"]["parts"]
        original = torch.load(source / "policy.pt", weights_only=False)["state_dict"]["parts"]
        assert written.keys() == original.keys()
        for part in ("actor", "critic"):
            assert written[part].keys() == original[part].keys()
            for key in original[part]:
                assert torch.equal(written[part][key], original[part][key]), (part, key)
        _same_run_files(source, out)
        if command == "teach":
            assert verify_bag(out / "bag").ok
            a, b = load_teacher_bag(source / "bag"), load_teacher_bag(out / "bag")
            for name in FIELDS:
                np.testing.assert_array_equal(getattr(a.arrays, name), getattr(b.arrays, name), err_msg=name)

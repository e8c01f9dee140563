"""Cohorts that resume: SIGKILL mid-run, `--resume`, and every member equals an uninterrupted cohort's.

A cohort checkpoints every member at once to COHORT/checkpoint
(`dcur_ros.results.student_checkpoint`). These tests kill a cohort's process with SIGKILL at
epoch 2 or 3 of 4 and resume it: each member's progress.csv (wall times aside),
test_returns.csv and policy.pt (weights and optimizer moments) equal those of the same
cohort run without interruption, offline and with online steps (the members' own
buffers and environments mid-episode). A sweep whose cohort was killed plans that very
cohort again and continues it, keeping its members' rows. Bad input is a one-line error.
SAC (a learned temperature) and BCQ (its acting latents, the overlap measurement) are
resumed in this process after an interruption between two checkpoints. A cohort over ROS
(its student node writes the same checkpoint) killed as a whole after epoch 2's
checkpoint resumes over ROS to the CSVs of the same cohort uninterrupted.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from dcur_ros.cli import main
from dcur_ros.launch import execute
from dcur_ros.launch.resuming import write_cohort_file
from dcur_ros.results import student_checkpoint
from dcur_ros.results.policy_file import POLICY_FILE
from dcur_ros.results.resume import checkpoint_path, save_atomically
from dcur_ros.results.runlog import read_progress
from dcur_ros.run import LearnCohort
from tests.helpers.compare import same_run
from tests.helpers.csvtools import without_wall_time
from tests.helpers.experiments import tiny_experiment
from tests.helpers.proctools import children_of, gone, wait_gone
from tests.helpers.project import ROOT, run_dcur

pytestmark = pytest.mark.timeout(300)
torch.set_num_threads(1)

EPOCHS = 4
TEACH = ["teach", "--in-process", "--env", "Pendulum-v1", "--algo", "td3", "--seed", "11", "--epochs", "2",
         "--steps-per-epoch", "400", "--set", "start_steps=300", "--set", "update_after=200",
         "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=2", "--no-tensorboard"]
LEARN = ["--algo", "td3", "--steps-per-epoch", "400", "--set", "update_after=200",
         "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=2", "--no-tensorboard",
         "--epochs", str(EPOCHS), "--in-process"]
OFFLINE = ["--curriculum", "all,scale:c=1.1", "--seeds", "90"]
ONLINE = ["--curriculum", "scale:c=1.0", "--seeds", "90-91", "--online", "10", "--checkpoint-every", "2"]


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("student_checkpoint") / "teacher"
    assert main([*TEACH, "--out", str(out)]) == 0
    return out


def _learn(bag: Path, options: list[str]) -> list[str]:
    return ["learn", "--bag", str(bag), *LEARN, *options]


@pytest.fixture(scope="module")
def offline_reference(bag: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted offline cohort (checkpointed every epoch, the default)."""
    out = tmp_path_factory.mktemp("reference") / "offline"
    assert main([*_learn(bag, OFFLINE), "--out", str(out)]) == 0
    return out


def _members(cohort_dir: Path) -> list[Path]:
    """The members' directories, as the cohort's cohort.json records them (all absolute here)."""
    document = json.loads((cohort_dir / "cohort.json").read_text())
    return [Path(m["out"]) for m in document["members"]]


def _kill_at_epoch(args: list[str], out: Path, epoch: int) -> None:
    """Start `dcur ARGS --out OUT`; once its last member has `epoch` rows, SIGKILL the process."""
    process = subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", *args, "--out", str(out)], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    deadline = time.monotonic() + 200
    try:
        while True:
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "the cohort never reached its epoch"
            if (out / "cohort.json").exists():
                progress = _members(out)[-1] / "progress.csv"
                if progress.exists() and len(progress.read_text().splitlines()) > epoch:
                    break
            time.sleep(0.02)
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == -signal.SIGKILL
    assert all(len(read_progress(m)) < EPOCHS for m in _members(out)), "killed before the end"


def _resume(out: Path) -> str:
    result = run_dcur(["learn", "--resume", str(out)])
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def _same_cohort(reference: Path, resumed: Path) -> None:
    members = _members(reference)
    assert [m.name for m in members] == [m.name for m in _members(resumed)] and len(members) == 2
    for a, b in zip(members, _members(resumed), strict=True):
        assert len(read_progress(b)) == EPOCHS
        same_run(a, b)  # progress.csv without wall times, test_returns.csv, policy.pt


def test_an_offline_cohort_killed_at_epoch_2_resumes_to_the_same_result(bag, offline_reference, tmp_path):
    out = tmp_path / "cohort"
    _kill_at_epoch(_learn(bag, OFFLINE), out, epoch=2)
    assert checkpoint_path(out).exists()
    assert not any(checkpoint_path(m).exists() for m in _members(out)), "one checkpoint, the cohort's"
    stdout = _resume(out)
    # Killed as its epoch-2 checkpoint was being written, or just after: it left epoch 1's or 2's.
    resumed_after = int(stdout.split("after epoch ")[1].split()[0])
    assert 1 <= resumed_after < EPOCHS, stdout
    _same_cohort(offline_reference, out)
    again = _resume(out)
    assert "is complete (4 epochs); nothing to resume" in again, again
    _same_cohort(offline_reference, out)


def test_an_online_cohort_killed_between_checkpoints_resumes_to_the_same_result(bag, tmp_path):
    """Checkpoints every 2 epochs, killed after epoch 3: the members' epoch-3 rows are dropped and
    redone; the online buffers, environments mid-episode and streams continue exactly."""
    reference = tmp_path / "reference"
    assert main([*_learn(bag, ONLINE), "--out", str(reference)]) == 0
    out = tmp_path / "cohort"
    _kill_at_epoch(_learn(bag, ONLINE), out, epoch=3)
    assert {len(read_progress(m)) for m in _members(out)} == {3}
    files = sorted(p.name for p in (out / "checkpoint").iterdir())
    assert files == ["buffer_m0.f32", "buffer_m1.f32", "state.pt"], files
    assert "after epoch 2" in _resume(out)
    _same_cohort(reference, out)
    assert {read_progress(m)[-1]["student_buffer_size"] for m in _members(out)} == {(1600 - 200) // 10}


def _one_line_error(args: list[str], needle: str) -> None:
    result = run_dcur(args)
    assert result.returncode == 2 and needle in result.stderr, (args, result.stderr)
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr, result.stderr


def test_bad_input_is_a_one_line_error_and_a_complete_cohort_restores_its_policies(bag, offline_reference,
                                                                                  tmp_path):
    reference = _members(offline_reference)
    empty = tmp_path / "empty"
    empty.mkdir()
    _one_line_error(["learn", "--resume", str(empty)], "no config.json there; it is not a run directory "
                    "(nor a cohort's: no cohort.json)")
    _one_line_error(["learn", "--resume", str(reference[0])],
                    f"resume the whole cohort: dcur learn --resume {offline_reference}")
    _one_line_error(["learn", "--resume", str(offline_reference), "--epochs", "5"],
                    "do not also give --epochs")

    # The checkpoint of another cohort's members (other seeds), copied into this cohort's directory.
    other = LearnCohort.create(bag=bag, curricula=["all", "scale:c=1.1"], seeds=[91], out=tmp_path / "other",
                               epochs=EPOCHS, overrides=["steps_per_epoch=400", "update_after=200",
                                                         "hidden_sizes=32,32", "num_test_episodes=2"],
                               ros=False, tensorboard=False)
    write_cohort_file(other)
    shutil.copytree(offline_reference / "checkpoint", other.out / "checkpoint")
    _one_line_error(["learn", "--resume", str(other.out)], "is the checkpoint of another cohort: its members "
                    "are all_s90, scale_c1.1_s90, this cohort's all_s91, scale_c1.1_s91")
    assert not student_checkpoint.checkpoint_matches(other)
    # The same members with another hyperparameter.
    changed = json.loads((other.out / "cohort.json").read_text())
    for index, member in enumerate(changed["members"]):
        member["train"]["seed"] = 90
        member["out"] = str(other.out / _members(offline_reference)[index].name)
        member["algo"]["gamma"] = 0.9
    (other.out / "cohort.json").write_text(json.dumps(changed))
    _one_line_error(["learn", "--resume", str(other.out)], "its settings differ (algo.gamma)")
    # A cohort's checkpoint of the format before a single student's was a cohort of one's.
    state = checkpoint_path(other.out)
    save_atomically(state, {**torch.load(state, weights_only=False), "format": 1, "kind": "cohort"})
    _one_line_error(["learn", "--resume", str(other.out)], "was written by an older checkpoint format")
    assert not student_checkpoint.checkpoint_matches(LearnCohort.from_dict(changed), other.out)

    # A cohort over ROS checkpoints as in-process: its student node is told how often.
    ros = other.replace(ros=True, namespace="", out=tmp_path / "ros",
                        members=tuple(m.replace(out=tmp_path / "ros" / m.out.name) for m in other.members))
    assert ros.checkpoint_every == 1 and {m.checkpoint_every for m in ros.members} == {1}
    # ... with the same checkpoint, so the sweep continues a ROS cohort's as an in-process one's.
    twin = LearnCohort.create(bag=bag, curricula=["all", "scale:c=1.1"], seeds=[90], out=tmp_path / "twin",
                              epochs=EPOCHS, overrides=["steps_per_epoch=400", "update_after=200",
                                                        "hidden_sizes=32,32", "num_test_episodes=2"],
                              ros=True, tensorboard=False)
    assert student_checkpoint.checkpoint_matches(twin, offline_reference)
    assert not student_checkpoint.checkpoint_matches(ros, offline_reference)
    printed = run_dcur(["learn", "--bag", str(bag), "--epochs", "4", *OFFLINE, "--checkpoint-every", "2",
                        "--out", str(tmp_path / "r"), "--print-nodes"])
    assert printed.returncode == 0, printed.stderr
    params = (tmp_path / "r" / "ros" / "params.yaml").read_text()
    assert "checkpoint_every: 2" in params and "resume: false" in params, params

    # Killed after its last checkpoint but before its policies: resuming writes them, the same. (Moved
    # elsewhere, too: its members are found in the directory resumed, not where cohort.json says.)
    complete = tmp_path / "complete"
    shutil.copytree(offline_reference, complete)
    copied = [complete / member.name for member in reference]
    for member in copied:
        (member / POLICY_FILE).unlink()
    assert "is complete (4 epochs); nothing to resume" in _resume(complete)
    for member, twin in zip(copied, reference, strict=True):
        assert (member / POLICY_FILE).exists()
        same_run(twin, member)


@pytest.mark.parametrize(("algo", "online", "settings"), [
    ("sac", 10.0, ["learn_alpha=true", "hidden_sizes=32,32"]),
    ("bcq", 0.0, ["actor_hidden_sizes=32,32", "critic_hidden_sizes=32,32", "vae_hidden_sizes=32,32",
                  "n_act_samples=10", "overlap_states=100", "overlap_epochs=2"]),
])
def test_sac_and_bcq_cohorts_resume_exactly(bag, tmp_path, monkeypatch, algo, online, settings):
    """Stopped at epoch 3 before its checkpoint (a checkpoint that raises), resumed from epoch 2's."""
    def cohort(out: Path) -> LearnCohort:
        return LearnCohort.create(bag=bag, curricula=["all", "scale:c=1.1"], seeds=[90], out=out,
                                  epochs=EPOCHS, algo=algo, online_percent=online, ros=False,
                                  tensorboard=False, overrides=["steps_per_epoch=200", "update_after=100",
                                                                "num_test_episodes=2", *settings])

    reference = cohort(tmp_path / "reference")
    assert execute(reference, show_progress=False) == 0

    class Stopped(Exception):
        pass

    write = student_checkpoint.StudentCheckpointer.__call__

    def stop_at_epoch_3(self, state):
        if state.epoch == 3:
            raise Stopped
        write(self, state)

    stopped = cohort(tmp_path / "stopped")
    monkeypatch.setattr(student_checkpoint.StudentCheckpointer, "__call__", stop_at_epoch_3)
    with pytest.raises(Stopped):
        execute(stopped, show_progress=False)
    monkeypatch.setattr(student_checkpoint.StudentCheckpointer, "__call__", write)
    assert {len(read_progress(m.out)) for m in stopped.members} == {3}
    assert execute(stopped.replace(resume=True), show_progress=False) == 0
    for a, b in zip(reference.members, stopped.members, strict=True):
        assert len(read_progress(b.out)) == EPOCHS
        same_run(a.out, b.out)


ROS_LEARN = ["--algo", "td3", "--steps-per-epoch", "300", "--set", "update_after=100",
             "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=2", "--no-tensorboard",
             "--epochs", str(EPOCHS), "--curriculum", "scale:c=1.0", "--seeds", "90-91", "--online", "10",
             "--checkpoint-every", "2"]


def test_a_ros_cohort_killed_after_epoch_2_resumes_over_ros_to_the_same_result(bag, tmp_path, ros_env):
    """Two members online over ROS (a simulator each, one student node); the whole run SIGKILLed
    once epoch 2's checkpoint is written; `--resume` restores each member's simulator and local
    test environment, and every member's CSVs equal the cohort's uninterrupted (in-process, which
    equals it over ROS: tests/test_cohort_ros.py)."""
    args = ["learn", "--bag", str(bag), *ROS_LEARN]
    reference = tmp_path / "reference"
    assert main([*args, "--in-process", "--out", str(reference)]) == 0
    out = tmp_path / "ros"
    process = subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", *args, "--out", str(out)], env=ros_env,
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    nodes: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while not checkpoint_path(out).exists():  # every 2 epochs: the first is epoch 2's
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "the cohort never checkpointed"
            time.sleep(0.02)
        nodes = [pid for pid, _ in children_of(process.pid)]
        os.killpg(process.pid, signal.SIGKILL)  # the nodes, in sessions of their own, are told and stop
        process.communicate(timeout=30)
        assert not wait_gone(nodes, 20), "a node outlived its launcher"
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
        for pid in nodes:
            if not gone(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
    assert len(nodes) == 4  # player, two simulators, student
    assert student_checkpoint.checkpoint_epoch(out) == 2
    assert {len(read_progress(m)) for m in _members(out)} <= {2, 3}
    assert sorted(p.name for p in (out / "checkpoint").iterdir()) == ["buffer_m0.f32", "buffer_m1.f32",
                                                                       "state.pt"]
    result = run_dcur(["learn", "--resume", str(out)], env=ros_env, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "after epoch 2" in result.stdout, result.stdout
    assert sorted(p.name for p in (out / "checkpoint").iterdir()) == [
        "buffer_m0.f32", "buffer_m1.f32", "restore_m0.json", "restore_m1.json", "state.pt"]
    assert [m.name for m in _members(out)] == [m.name for m in _members(reference)] == ["scale_c1.0_s90",
                                                                                          "scale_c1.0_s91"]
    for a, b in zip(_members(reference), _members(out), strict=True):
        rows = read_progress(b)
        assert len(rows) == EPOCHS and rows[-1]["student_buffer_size"] == (1200 - 100) // 10
        same_run(a, b)  # progress.csv without wall times, test_returns.csv, policy.pt
    for m in range(2):
        assert "restored from" in (out / "logs" / f"simulator_m{m}.log").read_text()


COHORT = "cohorts/offline/ip-td3-all-on0-s90+3"


def _comparable(rows: list[dict]) -> list[dict]:
    """Rows with NaN as "nan" (NaN equals nothing), wall times kept."""
    return [{key: "nan" if isinstance(value, float) and math.isnan(value) else value
             for key, value in row.items()} for row in rows]


def _status(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "status.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


@pytest.mark.parametrize("ros", [pytest.param(False, id="in-process"),
                                 pytest.param(True, id="ros", marks=pytest.mark.timeout(480))])
def test_a_sweep_resumes_its_interrupted_cohort(tmp_path, ros_env, ros):
    """A cohort of 4 killed after its first checkpoint; the sweep run again with another --jobs
    (which alone would cut 2 cohorts of 2) continues that cohort, its members' rows kept.
    Over ROS the killed worker's nodes go with it, and the resumed cohort runs over ROS too."""
    experiment = tmp_path / "resumable.toml"
    experiment.write_text(tiny_experiment("resumable", ros=ros, student_epochs=3))
    out = tmp_path / "out"
    sweep = subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", "sweep", str(experiment), "--out",
                              str(out), "--jobs", "1"], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    cohort_dir = out / COHORT
    try:
        deadline = time.monotonic() + 200
        while not (checkpoint_path(cohort_dir).exists() and _status(cohort_dir).get("state") == "running"):
            assert time.monotonic() < deadline, "the cohort never checkpointed"
            assert sweep.poll() is None, sweep.communicate()
            time.sleep(0.02)
        pattern = f"dcur_ros.launch.worker {out}/runs/{COHORT}".replace("+", ".")  # pgrep takes a regex
        worker = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout.split()
        os.killpg(sweep.pid, signal.SIGKILL)
        for pid in worker:
            os.kill(int(pid), signal.SIGKILL)
        sweep.wait(timeout=30)
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
            sweep.wait()
    members = _members(cohort_dir)
    assert len(members) == 4 and all(_status(m).get("state") == "running" for m in members)
    before = {m.name: read_progress(m) for m in members}
    assert all(0 < len(rows) < 3 for rows in before.values()), before

    dry = run_dcur(["sweep", str(experiment), "--out", str(out), "--jobs", "2", "--dry-run"])
    assert dry.returncode == 0, dry.stderr
    assert f"{COHORT} (4 students) resumes from its checkpoint after epoch" in dry.stdout, dry.stdout
    assert dry.stdout.count(" resume\n") == 4, dry.stdout

    again = run_dcur(["sweep", str(experiment), "--out", str(out), "--jobs", "2"])
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"started {COHORT} (4 students)" in again.stdout, again.stdout
    log = (out / "logs" / f"{COHORT.replace('/', '__')}.log").read_text()
    assert "resuming" in log and "after epoch" in log, log
    assert (cohort_dir / "logs" / "student.log").is_file() == ros, "over ROS exactly when asked"
    epoch = int(log.split("after epoch ")[1].split()[0])
    for member in members:
        assert _status(member)["state"] == "done"
        rows = read_progress(member)
        assert len(rows) == 3
        assert _comparable(rows[:epoch]) == _comparable(before[member.name][:epoch]), \
            "the rows up to the checkpoint are kept, wall times too"

    # The same cohort uninterrupted, from the sweep's own description of it.
    recorded = LearnCohort.from_dict(json.loads((out / "runs" / f"{COHORT}.json").read_text()))
    reference = recorded.replace(out=tmp_path / "reference", overwrite=False, members=tuple(
        m.replace(out=tmp_path / "reference" / m.out.name, overwrite=False) for m in recorded.members))
    assert execute(reference, show_progress=False) == 0
    for member, twin in zip(members, reference.members, strict=True):
        assert without_wall_time(read_progress(member)) == without_wall_time(read_progress(twin.out))
        same_run(twin.out, member)
    leftover = subprocess.run(["pgrep", "-f", f"dcur_ros.launch.worker .*{out}"], capture_output=True)
    assert leftover.returncode == 1, "no worker outlives its sweep"
    nodes = subprocess.run(["pgrep", "-f", f"dcur_nodes.* .*{out}"], capture_output=True, text=True)
    assert nodes.returncode == 1, f"no node outlives its run: {nodes.stdout}"

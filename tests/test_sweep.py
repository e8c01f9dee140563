"""`dcur sweep`: the grid's expansion, resume after SIGKILL, failures that do not stop the others."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dcur_ros.errors import DcurError
from dcur_ros.experiment import Experiment
from dcur_ros.grid import parse_seeds
from dcur_ros.launch.sweep_plan import RUNS_DIR, check_recorded, interrupted_cohorts, plan_units
from dcur_ros.launch.worker import write_run_file
from dcur_ros.results.runlog import read_progress
from tests.helpers.csvtools import without_wall_time
from tests.helpers.experiments import LIVE_BLOCK, tiny_experiment
from tests.helpers.project import ROOT, run_dcur

pytestmark = pytest.mark.timeout(400)

TINY = tiny_experiment()


def _experiment(tmp_path: Path, text: str = TINY, name: str = "tiny.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_grid_expands_into_named_runs_teachers_first(tmp_path):
    text = TINY + """
[teachers.ip_sac]
env = "InvertedPendulum-v5"
algo = "sac"
epochs = 3
[[students]]
name = "cross"
teachers = ["ip", "ip_sac"]
algos = ["td3", "sac", "bcq"]
curriculum = "scale:c=1.0"
seeds = [90, 91]
online_percent = [0, 2.5, 10]
epochs = 4
set = ["batch_size=64"]
"""
    experiment = Experiment.load(_experiment(tmp_path, text), tmp_path / "out")
    names = [planned.name for planned in experiment.runs]
    assert names[:2] == ["teachers/ip", "teachers/ip_sac"]
    assert len(names) == 2 + 2 * 2 + 2 * 3 * 1 * 3 * 2
    assert "students/offline/ip-td3-scale_c1.1-on0-s91" in names
    assert "students/cross/ip_sac-bcq-scale_c1.0-on2.5-s91" in names
    run = experiment.run_named("students/cross/ip_sac-bcq-scale_c1.0-on2.5-s91").run
    assert run.bag == tmp_path / "out" / "teachers" / "ip_sac" / "bag"
    assert (run.algo, run.online_percent, run.seed, run.config.train.epochs) == ("bcq", 2.5, 91, 4)
    assert run.config.train.steps_per_epoch == 500 and run.config.algo.batch_size == 64
    assert run.config.train.update_after == 200, "[defaults] set applies to students too"
    assert not run.ros
    assert run.labels["sweep"] == {"experiment": "tiny", "block": "cross", "teacher": "ip_sac"}
    assert experiment.run_named("students/cross/ip-td3-scale_c1.0-on0-s90").after == ("teachers/ip",)
    teacher = experiment.run_named("teachers/ip_sac").run
    assert (teacher.algo, teacher.config.train.epochs, teacher.seed) == ("sac", 3, 0)

    dry = run_dcur(["sweep", str(tmp_path / "tiny.toml"), "--out", str(tmp_path / "out"), "--dry-run"])
    assert dry.returncode == 0, dry.stderr
    assert "42 runs (2 teachers, 40 students)" in dry.stdout
    assert not (tmp_path / "out").exists(), "a dry run writes nothing"


@pytest.mark.parametrize(("text", "message"), [
    ("[teachers.a]\nenv = 'Pendulum-v1'\nepochs = 1\nsed = 3\n", "unknown key 'sed'"),
    ("[teachers.a]\nepochs = 1\n", "env is required"),
    ("[teachers.a]\nenv = 'Pendulum-v1'\nepochs = 1\n[[students]]\nteacher = 'b'\ncurriculum = 'all'\n"
     "seeds = 1\nepochs = 1\n", "no teacher named 'b'"),
    ("[teachers.a]\nenv = 'Pendulum-v1'\nepochs = 1\n[[students]]\nteacher = 'a'\ncurriculum = 'scale:c=0'\n"
     "seeds = 1\nepochs = 1\n", "c"),
    ("[teachers.a]\nenv = 'Pendulum-v1'\nepochs = 1\nset = ['gamma=3']\n", "gamma"),
    ("name = 'x'\n[teachers", "not valid TOML"),
])
def test_bad_experiment_files_are_one_line_errors(tmp_path, text, message):
    path = _experiment(tmp_path, text, "bad.toml")
    with pytest.raises(DcurError, match=message):
        Experiment.load(path)
    result = run_dcur(["sweep", str(path), "--dry-run"])
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr


def test_a_run_directory_made_with_other_settings_is_refused_and_bookkeeping_never_is(tmp_path):
    experiment = Experiment.load(_experiment(tmp_path), tmp_path / "out")
    planned = next(p for p in experiment.runs if p.kind == "learn")
    planned.run.out.mkdir(parents=True)
    recorded = experiment.out / RUNS_DIR / f"{planned.name}.json"
    write_run_file(recorded, planned.run.replace(overwrite=True, checkpoint_every=7, tensorboard=False,
                                                 evaluation="concurrent", ros=not planned.run.ros))
    check_recorded(experiment, planned)  # how a run is logged, checkpointed or run changes no result
    write_run_file(recorded, planned.run.replace(online_percent=5.0))
    with pytest.raises(DcurError, match=r"made with other settings \(online_percent: 5.0 there, 0.0 now\)"):
        check_recorded(experiment, planned)


def test_seed_lists():
    assert parse_seeds("90-94") == (90, 91, 92, 93, 94)
    assert parse_seeds("1,3-4") == (1, 3, 4)
    assert parse_seeds(7) == (7,) and parse_seeds([2, 1]) == (2, 1)
    for bad in ("9-1", "x", [], [1.5], True):
        with pytest.raises(DcurError):
            parse_seeds(bad)


def _status(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "status.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _student_dirs(out: Path) -> list[Path]:
    return sorted((out / "students" / "offline").iterdir())


def test_students_are_grouped_into_cohorts_by_what_they_share(tmp_path):
    text = TINY + """
[[students]]
name = "wide"
teacher = "ip"
algos = ["td3", "sac"]
curricula = ["all", "scale:c=1.0", "scale:c=1.1"]
seeds = "90-93"
epochs = 2
"""
    experiment = Experiment.load(_experiment(tmp_path, text), tmp_path / "out")
    units = plan_units(experiment, list(experiment.runs), slots=2, max_cohort=5)
    assert [u.name for u in units[:1]] == ["teachers/ip"] and not units[0].is_cohort
    cohorts = [u for u in units if u.is_cohort]
    # offline: 4 students, 2 slots -> 2 cohorts of 2; wide: 12 per algo, size min(5, 6) -> 3 cohorts of 4
    assert [len(u.members) for u in cohorts] == [2, 2, 4, 4, 4, 4, 4, 4]
    assert sum(len(u.members) for u in units) == len(experiment.runs)
    for unit in cohorts:
        assert len({m.run.algo for m in unit.members}) == 1 and unit.after == ("teachers/ip",)
        assert unit.out.parent.parent == tmp_path / "out" / "cohorts"
        assert [m.out for m in unit.run.members] == [p.run.out for p in unit.members]
    assert cohorts[0].name == "cohorts/offline/ip-td3-all-on0-s90+1"
    singles = plan_units(experiment, list(experiment.runs), slots=2, cohorts=False)
    assert len(singles) == len(experiment.runs) and not any(u.is_cohort for u in singles)
    assert [len(u.members) for u in plan_units(experiment, list(experiment.runs[:3]), slots=2)] == [1, 1, 1]


def test_an_interrupted_cohort_resumes_and_one_this_version_cannot_continue_is_refused(tmp_path):
    """Planning it anew would delete the epochs its checkpoint holds: the sweep says so and stops."""
    import torch

    from dcur_ros.launch.resuming import write_cohort_file
    from dcur_ros.results.resume import checkpoint_path
    from dcur_ros.results.student_checkpoint import cohort_identity

    experiment = Experiment.load(_experiment(tmp_path), tmp_path / "out")
    students = [p for p in experiment.runs if p.kind == "learn"]
    (cohort,) = [u for u in plan_units(experiment, students, slots=1) if u.is_cohort]
    write_cohort_file(cohort.run)
    path = checkpoint_path(cohort.out)
    path.parent.mkdir(parents=True)
    identity = cohort_identity(cohort.run.members)
    torch.save({"kind": "students", "format": 2, "epoch": 1, "identity": identity}, path)
    assert [u.name for u in interrupted_cohorts(experiment, students)] == [cohort.name]
    # With cohorts off too: alone, its members would start again and their epochs so far be lost.
    assert [u.name for u in plan_units(experiment, students, slots=1, cohorts=False) if u.is_cohort] == \
        [cohort.name]
    torch.save({"kind": "cohort", "format": 1, "epoch": 1, "identity": identity}, path)
    with pytest.raises(DcurError, match=r"cannot resume: its checkpoint has kind 'cohort' and format 1.*"
                                        r"or delete .*ip-td3-all-on0-s90\+3"):
        plan_units(experiment, students, slots=1)
    result = run_dcur(["sweep", str(tmp_path / "tiny.toml"), "--out", str(tmp_path / "out"), "--dry-run"])
    assert result.returncode == 2 and "cannot resume" in result.stderr and "Traceback" not in result.stderr
    assert path.exists(), "nothing is deleted"


def test_a_sweep_killed_with_one_of_its_runs_resumes_and_equals_an_uninterrupted_one(tmp_path):
    """The uninterrupted sweep trains its students as cohorts, the killed one each alone, and
    its killed run resumes from its checkpoint: the results are the same, bit for bit."""
    path = _experiment(tmp_path)
    whole = run_dcur(["sweep", str(path), "--out", str(tmp_path / "whole"), "--jobs", "1"])
    assert whole.returncode == 0, whole.stdout + whole.stderr
    assert "started cohorts/offline/ip-td3-all-on0-s90+3 (4 students)" in whole.stdout
    cohort_file = tmp_path / "whole" / "cohorts" / "offline" / "ip-td3-all-on0-s90+3" / "cohort.json"
    assert len(json.loads(cohort_file.read_text())["members"]) == 4

    out = tmp_path / "killed"
    sweep = subprocess.Popen([sys.executable, "-m", "dcur_ros.cli", "sweep", str(path), "--out", str(out),
                              "--jobs", "1", "--no-cohorts"], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        victim = None
        while victim is None:
            assert time.monotonic() < deadline, "no student ran"
            assert sweep.poll() is None, sweep.communicate()
            students = _student_dirs(out) if (out / "students" / "offline").exists() else []
            done = [d for d in students if _status(d).get("state") == "done"]
            running = [d for d in students if _status(d).get("state") == "running"]
            if done and running and (running[0] / "checkpoint" / "state.pt").exists():
                victim = running[0]
            time.sleep(0.05)
        worker = subprocess.run(["pgrep", "-f", f"dcur_ros.launch.worker {out}/.*{victim.name}"],
                                capture_output=True, text=True).stdout.split()
        os.killpg(sweep.pid, signal.SIGKILL)
        for pid in worker:
            os.kill(int(pid), signal.SIGKILL)
        sweep.wait(timeout=30)
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
            sweep.wait()
    first_done = {d.name: _status(d)["pid"] for d in _student_dirs(out)
                  if _status(d).get("state") == "done"}
    assert victim.name not in first_done and first_done

    again = run_dcur(["sweep", str(path), "--out", str(out), "--jobs", "2"])
    assert again.returncode == 0, again.stdout + again.stderr
    total = 1 + 4
    assert "already done" in again.stdout
    done_now = int(again.stdout.split("sweep tiny: ")[1].split(" run(s) done now")[0])
    already = int(again.stdout.split("done now, ")[1].split(" already done")[0])
    assert done_now + already == total and already == len(first_done) + 1  # + the teacher
    for run_dir in _student_dirs(out):
        assert _status(run_dir)["state"] == "done"
        if run_dir.name in first_done:
            assert _status(run_dir)["pid"] == first_done[run_dir.name], f"{run_dir.name} ran twice"
        twin = tmp_path / "whole" / "students" / "offline" / run_dir.name
        assert without_wall_time(read_progress(run_dir)) == without_wall_time(read_progress(twin))
        assert len(read_progress(run_dir)) == 2
    resumed_log = (out / "logs" / f"students__offline__{victim.name}.log").read_text()
    assert "resuming" in resumed_log or "nothing to resume" in resumed_log, "the killed run continues"
    leftover = subprocess.run(["pgrep", "-f", f"dcur_ros.launch.worker .*{out}"], capture_output=True)
    assert leftover.returncode == 1, "no worker outlives its sweep"


def test_a_failing_run_is_reported_and_the_others_go_on(tmp_path):
    text = TINY.replace('curricula = ["all", "scale:c=1.1"]\nseeds = "90-91"',
                        'curriculum = "all"\nseeds = 90')
    assert text != TINY
    text += """
[[students]]
name = "wrong_env"
teacher = "ip"
curriculum = "all"
seeds = 91
epochs = 1
env = "Hopper-v5"
"""
    out = tmp_path / "out"
    result = run_dcur(["sweep", str(_experiment(tmp_path, text)), "--out", str(out), "--jobs", "2"])
    assert result.returncode == 1, result.stdout + result.stderr
    assert "FAILED students/wrong_env/ip-td3-all-on0-s91" in result.stdout
    log = out / "logs" / "students__wrong_env__ip-td3-all-on0-s91.log"
    assert f"log: {log}" in result.stdout and "obs_dim" in log.read_text()
    assert _status(out / "students" / "offline" / "ip-td3-all-on0-s90")["state"] == "done"
    assert _status(out / "students" / "wrong_env" / "ip-td3-all-on0-s91")["state"] == "failed"
    assert "1 run(s) failed" not in result.stdout and "1 failed" in result.stdout


@pytest.mark.parametrize("path", sorted((ROOT / "experiments").glob("*.toml")), ids=lambda p: p.name)
def test_every_experiment_file_expands(path, tmp_path):
    experiment = Experiment.load(path, tmp_path / "out")
    teachers = [p for p in experiment.runs if p.kind == "teach"]
    students = [p for p in experiment.runs if p.kind == "learn"]
    assert teachers and students
    assert all(s.after[0] in {t.name for t in teachers} for s in students)
    if path.stem == "paper_td3":
        assert len(students) == 4 * 11 * 5
        assert sum(p.gradient_steps for p in students) == 220 * (250 * 4000 - 1000)
    if path.stem == "paper_bcq":
        # The paper: "we use 2 random seeds ... and we test 2 curricula" for every TD3 teacher.
        for teacher in teachers:
            mine = [s for s in students if s.after[0] == teacher.name]
            assert teacher.run.algo == "td3" and {s.run.algo for s in mine} == {"bcq"}
            assert sorted((s.run.curriculum.spec, s.run.seed) for s in mine) == [
                ("add:f=1M", 90), ("add:f=1M", 91), ("add:f=50K", 90), ("add:f=50K", 91)]
    # The original measured the overlap diagnostic only for TD3 students of TD3 teachers.
    algo_of = {t.name: t.run.algo for t in teachers}
    for student in students:
        if student.run.config.train.overlap_states:
            assert (algo_of[student.after[0]], student.run.algo) == ("td3", "td3"), student.name




def test_a_live_block_starts_beside_its_teacher_and_follows_it(tmp_path):
    text = tiny_experiment(ros=True) + LIVE_BLOCK
    experiment = Experiment.load(_experiment(tmp_path, text), tmp_path / "out")
    teacher = experiment.run_named("teachers/ip").run
    live = experiment.run_named("students/live/ip-td3-scale_c1.0-on0-s90")
    assert (live.after, live.beside) == ((), ("teachers/ip",))
    assert live.run.follow == teacher.namespace and live.run.bag == teacher.bag_path
    offline = experiment.run_named("students/offline/ip-td3-all-on0-s90")
    assert (offline.after, offline.beside, offline.run.follow) == (("teachers/ip",), (), "")
    units = plan_units(experiment, list(experiment.runs), slots=2)
    live_units = [u for u in units if u.members[0].name.startswith("students/live")]
    assert live_units and all(u.beside == ("teachers/ip",) and not u.after for u in live_units)

    dry = run_dcur(["sweep", str(tmp_path / "tiny.toml"), "--out", str(tmp_path / "out"), "--dry-run",
                    "--jobs", "1"])
    assert dry.returncode == 0, dry.stderr
    assert "2 live students start beside teachers/ip" in dry.stdout and "--jobs 2" in dry.stdout


@pytest.mark.parametrize(("block", "message"), [
    (LIVE_BLOCK.replace('"add:p=1K,f=0"', '"all"'), "looks ahead"),
    (LIVE_BLOCK + "ros = false\n", "over ROS"),
    (LIVE_BLOCK.replace("live = true", 'live = "yes"'), "live must be true or false")])
def test_a_live_block_that_cannot_follow_is_refused(tmp_path, block, message):
    with pytest.raises(DcurError, match=message):
        Experiment.load(_experiment(tmp_path, tiny_experiment(ros=True) + block), tmp_path / "out")


def test_a_live_student_is_scheduled_beside_its_teacher_and_ends_after_it():
    from dcur_ros.launch.estimate import Job, Shape, schedule

    def job(name, steps, after=(), beside=()):
        return Job(name, Shape("learn", "td3", "Hopper-v5", 1), steps, 0, 0, after, None, beside=beside)

    jobs = [job("teacher", 100), job("live", 50, beside=("teacher",)), job("offline", 50, after=("teacher",))]
    rates = {"teacher": 1.0, "live": 1.0, "offline": 1.0}
    assert schedule(jobs, rates, slots=3) == 150  # live: from 0, ends with the teacher at 100
    assert schedule(jobs[:2], rates, slots=2) == 100
    assert schedule(jobs[:2], rates, slots=1) == 150  # one worker: it waits for the teacher's slot

"""Results that move: a run's identity names no path, so a bag or a sweep moved elsewhere is the same."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from dcur_ros.experiment import Experiment
from dcur_ros.launch.sweep_plan import RUNS_DIR, check_recorded
from dcur_ros.launch.worker import write_run_file
from dcur_ros.results.student_checkpoint import cohort_identity
from dcur_ros.run import LearnCohort, LearnRun, run_identity
from tests.helpers.experiments import tiny_experiment
from tests.helpers.project import ROOT, run_dcur


def _student(bag: Path, out: Path, curriculum: str = "all") -> LearnRun:
    return LearnRun.create(bag=bag, curriculum=curriculum, out=out, epochs=2, seed=90, ros=False,
                           overrides=["hidden_sizes=16,16"])


def _teacher_dir(where: Path) -> Path:
    """A directory laid out as a teach run's, for LearnRun to resolve to its bag."""
    (where / "bag").mkdir(parents=True)
    (where / "bag" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    return where


def test_a_moved_bag_keeps_its_runs_and_cohorts_identity(tmp_path: Path) -> None:
    here, there = _teacher_dir(tmp_path / "a" / "teacher"), _teacher_dir(tmp_path / "elsewhere" / "t")
    run_here, run_there = _student(here, tmp_path / "s"), _student(there, tmp_path / "s")
    # Where the bag was is recorded, as bookkeeping.
    assert (run_here.to_dict()["bag"], run_there.to_dict()["bag"]) == (str(here / "bag"), str(there / "bag"))
    assert run_identity(run_here.to_dict()) == run_identity(run_there.to_dict())
    assert "bag" not in run_identity(run_here.to_dict())
    cohorts = [LearnCohort.create(bag=bag, curricula=["all", "scale:c=1.1"], seeds=[90, 91],
                                  out=tmp_path / "c", epochs=2, ros=False) for bag in (here, there)]
    assert run_identity(cohorts[0].to_dict()) == run_identity(cohorts[1].to_dict())
    assert cohort_identity(cohorts[0].members) == cohort_identity(cohorts[1].members)
    # What the run computes still is its identity.
    other = _student(here, tmp_path / "s", "scale:c=1.1")
    assert run_identity(run_here.to_dict()) != run_identity(other.to_dict())


def test_a_sweep_moved_elsewhere_with_its_teachers_is_the_same_sweep(tmp_path: Path) -> None:
    path = tmp_path / "tiny.toml"
    path.write_text(tiny_experiment())
    first = Experiment.load(path, tmp_path / "here")
    for planned in first.runs:
        planned.run.out.mkdir(parents=True)
        write_run_file(first.out / RUNS_DIR / f"{planned.name}.json", planned.run)
    shutil.move(tmp_path / "here", tmp_path / "moved" / "there")
    moved = Experiment.load(path, tmp_path / "moved" / "there")
    students = [planned for planned in moved.runs if planned.kind == "learn"]
    assert students and all(str(tmp_path / "moved") in str(p.run.bag) for p in students)
    for planned in moved.runs:
        check_recorded(moved, planned)  # no "made with other settings (bag: ...)"


@pytest.mark.timeout(600)
def test_a_trained_sweep_moved_elsewhere_is_done_there_and_reports_the_same_tables(tmp_path: Path) -> None:
    path = tmp_path / "tiny.toml"
    path.write_text(tiny_experiment(seeds="90", student_epochs=1, teacher_epochs=1))
    here, there = tmp_path / "here", tmp_path / "moved" / "there"
    trained = run_dcur(["sweep", str(path), "--out", str(here), "--jobs", "1"])
    assert trained.returncode == 0, trained.stdout + trained.stderr
    assert run_dcur(["report", str(here), "--out", str(tmp_path / "before"), "--no-figures"]).returncode == 0
    shutil.move(here, there)
    again = run_dcur(["sweep", str(path), "--out", str(there), "--jobs", "1"])
    assert again.returncode == 0, again.stdout + again.stderr
    assert "0 run(s) done now, 3 already done" in again.stdout, again.stdout
    report = run_dcur(["report", str(there), "--out", str(tmp_path / "after"), "--no-figures"])
    assert report.returncode == 0, report.stderr
    tables = sorted(p.name for p in (tmp_path / "before").glob("*.md"))
    assert tables
    for name in tables:
        assert (tmp_path / "after" / name).read_text() == (tmp_path / "before" / name).read_text(), name


def _strings(value: Any) -> Iterator[str]:
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for item in value.values():
            yield from _strings(item)
    elif isinstance(value, list):
        for item in value:
            yield from _strings(item)


COMMITTED = sorted((ROOT / "docs" / "results").rglob("config.json"))


@pytest.mark.parametrize("config", COMMITTED, ids=lambda p: str(p.relative_to(ROOT / "docs" / "results")))
def test_committed_results_identify_their_runs_without_paths(config: Path) -> None:
    identity = run_identity(json.loads(config.read_text()))
    paths = [text for text in _strings(identity) if text.startswith("/") or "dcur-runs" in text]
    assert not paths, f"{config} identifies its run by {paths}"


def test_there_are_committed_results_to_check() -> None:
    assert len(COMMITTED) >= 10

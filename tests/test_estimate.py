"""The sweep's wall-time estimate: measured rates first, one probe per shape, the sweep's own schedule."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from dcur_ros.launch.estimate import Job, Shape, estimate, format_duration, measured_rate, schedule
from dcur_ros.results.runlog import epoch_increments

TEACHER = Shape("teach", "td3", "Hopper-v5", 1)
COHORT = Shape("learn", "td3", "Hopper-v5", 5)


def job(name: str, shape: Shape, steps: int, after: tuple[str, ...] = (),
        progress: Path | None = None) -> Job:
    return Job(name, shape, steps, env_steps=0, test_steps=0, after=after, progress=progress)


def write_progress(path: Path, rows: list[tuple[int, float]]) -> Path:
    path.write_text("epoch,gradient_steps,test_return_mean,wall_time\n"
                    + "".join(f"{i + 1},{steps},1.0,{wall}\n" for i, (steps, wall) in enumerate(rows)))
    return path


def test_students_wait_for_their_teacher_and_share_the_workers() -> None:
    jobs = [job("t", TEACHER, 100), job("a", COHORT, 50, ("t",)), job("b", COHORT, 50, ("t",)),
            job("c", COHORT, 50, ("t",))]
    rates = {"t": 1.0, "a": 2.0, "b": 2.0, "c": 2.0}
    # Two workers: the teacher takes 100 s, then a and b run side by side (100 s), then c.
    assert schedule(jobs, rates, 2) == 300
    assert schedule(jobs, rates, 3) == 200
    assert schedule(jobs, rates, 1) == 400


def test_a_units_own_progress_beats_a_probe_and_one_probe_serves_a_shape(tmp_path: Path) -> None:
    progress = write_progress(tmp_path / "progress.csv", [(3000, 30.0), (7000, 70.0)])
    assert measured_rate(progress) == pytest.approx(0.01)
    probed: list[Shape] = []

    def probe(j: Job) -> float:
        probed.append(j.shape)
        return 0.04

    jobs = [job("t", TEACHER, 993_000, progress=progress), job("a", COHORT, 1000, ("t",)),
            job("b", COHORT, 1000, ("t",))]
    result = estimate(jobs, 2, probe)
    assert probed == [COHORT]
    assert result.rates["t"].source == "measured" and result.rates["a"].source == "probe"
    assert result.seconds == pytest.approx(9930 + 40)
    assert "about 2.8 h" in result.summary(2)


def test_the_measured_rate_is_the_median_epochs_so_a_pause_does_not_count(tmp_path: Path) -> None:
    rows = [(4000, 40.0), (8000, 80.0), (12000, 1000.0), (16000, 1040.0)]
    paused = write_progress(tmp_path / "paused.csv", rows)
    assert measured_rate(paused) == pytest.approx(0.01)  # the whole run's average: 0.065
    slower = write_progress(tmp_path / "slower.csv", [(4000, 40.0), (8000, 120.0), (12000, 200.0)])
    assert measured_rate(slower) == pytest.approx(0.02)


def test_an_untimed_row_folds_its_epoch_into_the_next_timed_one() -> None:
    rows = [{"wall_time": 10.0, "gradient_steps": 100}, {"wall_time": None, "gradient_steps": 200},
            {"wall_time": 40.0, "gradient_steps": 300}, {"wall_time": 50.0}]
    increments = epoch_increments(rows)
    assert increments[:2] == [(10.0, 100.0), (30.0, 200.0)]
    assert increments[2][0] == 10.0 and math.isnan(increments[2][1])


def test_unreadable_progress_counts_as_unmeasured(tmp_path: Path) -> None:
    assert measured_rate(tmp_path / "missing.csv") is None
    assert measured_rate(write_progress(tmp_path / "empty.csv", [])) is None
    bad = tmp_path / "bad.csv"
    bad.write_text("epoch,gradient_steps,wall_time\n1,x,3\n")
    assert measured_rate(bad) is None


def test_durations_read_in_the_unit_that_fits() -> None:
    assert [format_duration(s) for s in (30, 600, 7200, 86400 * 3)] == ["30 s", "10 min", "2.0 h", "3.0 days"]


def test_dry_run_estimates_from_a_timed_probe(tmp_path: Path) -> None:
    from dcur_ros.experiment import Experiment
    from dcur_ros.launch.dry_run import plan_table

    path = tmp_path / "e.toml"
    path.write_text('name = "e"\nros = false\n[defaults]\nsteps_per_epoch = 200\nset = ["hidden_sizes=8,8"]\n'
                    '[teachers.t]\nenv = "Pendulum-v1"\nalgo = "td3"\nseed = 0\nepochs = 6\n'
                    '[[students]]\nteacher = "t"\nalgo = "td3"\ncurricula = ["all", "scale:c=1.1"]\n'
                    'seeds = "90-91"\nepochs = 6\n')
    table = plan_table(Experiment.load(path, tmp_path / "out"), 2)
    last = table.splitlines()[-1]
    assert last.startswith("estimated wall time on this machine with 2 worker(s): about ")
    assert last.endswith("(rates: probe)")

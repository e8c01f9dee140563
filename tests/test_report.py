"""RunLog files; reports over run trees: teachers found by bag, refusals, --group-by, files written."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from dcur_ros import cli
from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import DcurError
from dcur_ros.results import cost, q_peaks, report, run_dirs
from dcur_ros.results.runlog import (
    WALL_TIME_COLUMNS,
    RunLog,
    drop_wall_time,
    read_config,
    read_progress,
    read_test_returns,
)
from tests.helpers import fake_runs


@dataclass
class Record:
    """A stand-in for evaluation.EpochRecord (RunLog works on any dataclass)."""

    epoch: int
    env_steps: int
    test_return_mean: float
    q1_mean: float
    loss_pi: float | None
    window_high: int
    wall_time: float


def test_runlog_files(tmp_path: Path) -> None:
    out = tmp_path / "run"
    log = RunLog(out, {"curriculum": "add:f=50K", "seed": 90, "path": tmp_path, "arr": np.arange(2)}, False)
    assert (out / "config.json").is_file() and (out / "progress.csv").is_file()
    log.write(Record(0, 4000, 12.5, 1.0, None, 1000, 3.25))
    # Flushed per row: readable before close (as after a crash).
    assert read_progress(out) == [
        {
            "epoch": 0,
            "env_steps": 4000,
            "test_return_mean": 12.5,
            "q1_mean": 1.0,
            "loss_pi": None,
            "window_high": 1000,
            "wall_time": 3.25,
        }
    ]
    log.write(Record(1, 8000, 0.1 + 0.2, float("nan"), 0.25, 1050, 4.0))
    log.write_test_episodes(0, [1.5, 2.5], [10, 20])
    with pytest.raises(ValueError):
        log.write({"other": 1})
    log.close()
    rows = read_progress(out / "progress.csv")
    assert rows[1]["test_return_mean"] == 0.1 + 0.2  # floats round-trip exactly
    assert np.isnan(rows[1]["q1_mean"])
    with open(out / "progress.csv") as handle:
        assert next(csv.reader(handle)) == [
            "epoch",
            "env_steps",
            "test_return_mean",
            "q1_mean",
            "loss_pi",
            "window_high",
            "wall_time",
        ]
    epochs, returns, lengths = read_test_returns(out)
    assert epochs.tolist() == [0, 0] and returns.tolist() == [1.5, 2.5] and lengths.tolist() == [10, 20]
    config = read_config(out)
    assert config["curriculum"] == "add:f=50K" and config["path"] == str(tmp_path)
    assert config["arr"] == [0, 1]
    assert set(config["versions"]) == {
        "python",
        "torch",
        "numpy",
        "gymnasium",
        "mujoco",
        "dcur_ros",
        "platform",
    }
    assert json.loads((out / "config.json").read_text())["versions"]["numpy"] == np.__version__
    assert WALL_TIME_COLUMNS == ("wall_time",)
    assert "wall_time" not in drop_wall_time(rows)[0]


def test_runlog_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "run"
    RunLog(out, {"seed": 1}, overwrite=False).close()
    with pytest.raises(DcurError, match="exists; pass --overwrite"):
        RunLog(out, {"seed": 2}, overwrite=False)
    with RunLog(out, {"seed": 2}, overwrite=True) as log:
        log.write(Record(0, 1, 1.0, 1.0, 1.0, 1, 0.0))
    assert read_config(out)["seed"] == 2
    assert len(read_progress(out)) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    RunLog(empty, {}, overwrite=False).close()  # an empty existing dir is fine
    (tmp_path / "file").write_text("x")
    with pytest.raises(DcurError):
        RunLog(tmp_path / "file", {}, overwrite=True)


def test_runlog_dataclass_config(tmp_path: Path) -> None:
    @dataclass
    class Config:
        curriculum: Curriculum
        seed: int
        hidden: tuple[int, int]

    RunLog(tmp_path / "run", Config(Curriculum.parse("scale:c=1.1"), 90, (256, 256))).close()
    config = read_config(tmp_path / "run")
    assert config["curriculum"] == "scale:c=1.1" and config["hidden"] == [256, 256]
    with RunLog(tmp_path / "run", Config(Curriculum.parse("scale:c=1.1"), 90, (1, 1)), True) as log:
        log.write_test_episodes(0, [1.0], [5])
    assert report.load_run(tmp_path / "run").label == "C_scale(t; c=1.10)"


def test_read_progress_drops_torn_last_row(tmp_path: Path) -> None:
    path = tmp_path / "progress.csv"
    path.write_text("epoch,a,b\n0,1.0,2.0\n1,3.0")
    assert read_progress(path) == [{"epoch": 0, "a": 1.0, "b": 2.0}]
    with pytest.raises(DcurError):
        read_progress(tmp_path / "missing.csv")


# ---------------------------------------------------------------- reports over run trees


def _tree(root: Path) -> dict[str, Path]:
    """Two teachers (Reacher, Hopper) and their students, laid out as a sweep might."""
    reacher = fake_runs.teacher(root / "teachers" / "reacher", "Reacher-v5", [-30.0, -20.0, -10.0])
    hopper = fake_runs.teacher(root / "teachers" / "hopper", "Hopper-v5", [100.0, 300.0, 500.0], seed=41)
    paths = {"reacher": reacher, "hopper": hopper}
    for env, teacher, base in (("Reacher-v5", reacher, -20.0), ("Hopper-v5", hopper, 200.0)):
        for curriculum, shift in (("all", 0.0), ("scale:c=1.1", 5.0)):
            for seed in (90, 91):
                name = f"{env[:3].lower()}_{curriculum.replace(':', '_')}_s{seed}"
                paths[name] = fake_runs.student(root / "students" / name, teacher / "bag",
                                                [base + shift + seed - 90] * 3, curriculum=curriculum,
                                                seed=seed, env=env)
    return paths


def test_tree_finds_teachers_and_students(tmp_path: Path) -> None:
    _tree(tmp_path)
    runs = run_dirs.collect_runs(tmp_path)
    assert len(runs.teachers) == 2 and len(runs.students) == 8
    for student in runs.students:
        assert student.teacher is not None and student.teacher.env_id == student.env_id
    # Different environments never pool silently; the error names the field and values.
    with pytest.raises(DcurError, match=r"env_id \('Hopper-v5' in students/hop_all_s90, 'Reacher-v5'") as err:
        report.load_report(tmp_path)
    assert "--group-by env_id" in str(err.value) and "\n" not in str(err.value)
    built = report.load_report(tmp_path, group_by=["env"])
    (table,) = built.tables
    assert table.columns == ["Hopper-v5", "Reacher-v5"]
    assert [row.label for row in table.rows] == ["C_add(t; f=N)", "C_scale(t; c=1.10)"]
    hopper_all, reacher_all = table.rows[0].cells
    assert hopper_all[0].mean == pytest.approx(200.5) and hopper_all[0].n == 2
    assert reacher_all[0].mean == pytest.approx(-19.5)
    teacher_hopper, teacher_reacher = table.teacher_row.cells
    assert table.teacher_row.label == "TD3 Teacher"
    assert teacher_hopper[1].mean == pytest.approx(300.0) and teacher_reacher[1].mean == pytest.approx(-20.0)
    assert math.isnan(teacher_hopper[0].se) and not teacher_hopper[0].bold


def test_explicit_run_dirs_and_teacher(tmp_path: Path) -> None:
    paths = _tree(tmp_path)
    students = [paths["rea_all_s90"], paths["rea_all_s91"]]
    built = report.load_report(students, teachers=[paths["reacher"]])
    (table,) = built.tables
    assert table.teacher_row.cells[0][0].mean == pytest.approx(-20.0)
    # A teacher whose bag the students did not learn from is refused.
    with pytest.raises(DcurError, match="not from the bag of --teacher"):
        report.load_report(students, teachers=[paths["hopper"]])
    # A teach run given as a run directory is a teacher, not a student row.
    built = report.load_report([*students, paths["reacher"]])
    assert [row.label for row in built.tables[0].rows] == ["C_add(t; f=N)"]
    assert built.tables[0].teacher_row is not None


def test_the_issue_case_env_and_online_refused(tmp_path: Path) -> None:
    """A Reacher offline student and a copy whose config says Hopper-v5 and 10% online."""
    teacher = fake_runs.teacher(tmp_path / "t")
    fake_runs.student(tmp_path / "a", teacher / "bag", [1.0, 2.0])
    fake_runs.student(tmp_path / "b", teacher / "bag", [1.0, 2.0], seed=91, env="Hopper-v5", online=10.0)
    with pytest.raises(DcurError) as err:
        report.load_report(tmp_path)
    message = str(err.value)
    assert "env_id ('Hopper-v5' in b, 'Reacher-v5' in a)" in message, message
    assert "online_percent (0.0 in a, 10.0 in b)" in message
    assert "--group-by env_id,online_percent" in message


def test_online_refused_then_split_into_blocks(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "t")
    for online in (0.0, 5.0):
        for seed in (90, 91):
            fake_runs.student(tmp_path / f"o{online:g}_s{seed}", teacher / "bag", [online + seed] * 2,
                              seed=seed, online=online)
    with pytest.raises(DcurError, match=r"online_percent \(0.0 in o0_s90, 5.0 in o5_s90\)"):
        report.load_report(tmp_path)
    (table,) = report.load_report(tmp_path, group_by=["online"]).tables
    assert [row.label for row in table.rows] == ["C_add(t; f=N); 0%", "C_add(t; f=N); 5%"]
    assert len(table.sections) == 2 and table.bold_per_section
    assert table.rows[1].cells[0][0].mean == pytest.approx(95.5)


def test_cohort_members_pool_with_single_runs(tmp_path: Path) -> None:
    """How a run trained (in a cohort, checkpointed, with TensorBoard, evaluation thread) splits nothing."""
    teacher = fake_runs.teacher(tmp_path / "t")
    fake_runs.student(tmp_path / "alone", teacher / "bag", [1.0] * 2, seed=90, checkpoint_every=1,
                      tensorboard=True, evaluation="inline")
    fake_runs.student(tmp_path / "member", teacher / "bag", [3.0] * 2, seed=91, checkpoint_every=0,
                      tensorboard=False, evaluation="concurrent",
                      cohort={"out": str(tmp_path / "c"), "members": 2, "index": 1, "device": "cpu"})
    (table,) = report.load_report(tmp_path).tables
    assert len(table.rows) == 1 and table.rows[0].cells[0][0].mean == pytest.approx(2.0)
    # A field that does define the experiment still refuses.
    fake_runs.student(tmp_path / "other", teacher / "bag", [5.0] * 2, seed=92, algo_config={"gamma": 0.9})
    with pytest.raises(DcurError, match=r"algo\.gamma"):
        report.load_report(tmp_path)


def test_hyperparameter_refused_then_one_table_per_value(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "t")
    for batch in (100, 256):
        for seed in (90, 91):
            fake_runs.student(tmp_path / f"b{batch}_s{seed}", teacher / "bag", [batch + seed] * 2, seed=seed,
                              algo_config={"batch_size": batch})
    with pytest.raises(DcurError, match=r"algo.batch_size \(100 in b100_s90, 256 in b256_s90\)"):
        report.load_report(tmp_path)
    for name in ("batch_size", "algo.batch_size"):
        tables = report.load_report(tmp_path, group_by=[name]).tables
        assert [t.title for t in tables] == ["algo.batch_size=100", "algo.batch_size=256"]
        assert [t.rows[0].cells[0][0].mean for t in tables] == pytest.approx([190.5, 346.5])
    # A train.* hyperparameter and the epochs are refused the same way.
    fake_runs.student(tmp_path / "lr", teacher / "bag", [1.0] * 3, seed=95, algo_config={"batch_size": 100})
    with pytest.raises(DcurError, match=r"train.epochs \(2 in b100_s90, 3 in lr\)"):
        report.load_report(tmp_path, group_by=["batch_size"])
    with pytest.raises(DcurError, match="unknown field 'nonsense'"):
        report.load_report(tmp_path, group_by=["nonsense"])
    with pytest.raises(DcurError, match="never defines an experiment"):
        report.load_report(tmp_path, group_by=["seed"])


def test_bookkeeping_fields_never_block(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "t")
    a = fake_runs.student(tmp_path / "a", teacher / "bag", [1.0] * 2, seed=90, producer="ros",
                          sweep={"name": "s", "block": 1})
    b = fake_runs.student(tmp_path / "b", teacher / "bag", [3.0] * 2, seed=91, ros=False,
                          producer="in-process", namespace="", overwrite=True, train={"torch_threads": 4},
                          sweep={"name": "t"})
    config = json.loads((b / "config.json").read_text())
    config["versions"]["torch"] = "0.0-other"
    (b / "config.json").write_text(json.dumps(config))
    (table,) = report.load_report([a, b]).tables
    (row,) = table.rows
    assert row.cells[0][0].n == 2 and row.cells[0][0].mean == pytest.approx(2.0)
    # An unknown top-level entry does define the experiment, unless ignored.
    fake_runs.student(tmp_path / "c", teacher / "bag", [1.0] * 2, seed=92, cell="x")
    with pytest.raises(DcurError, match=r"cell \(None in a, 'x' in c\)"):
        report.load_report(tmp_path)
    assert report.load_report(tmp_path, ignore=["cell"]).tables[0].rows[0].cells[0][0].n == 3


def test_same_seed_twice_is_refused(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "t")
    fake_runs.student(tmp_path / "a", teacher / "bag", [1.0] * 2)
    fake_runs.student(tmp_path / "copy", teacher / "bag", [1.0] * 2)
    with pytest.raises(DcurError, match="two runs of one experiment have seed 90: a and copy"):
        report.load_report(tmp_path)


def test_unfinished_runs_stop_the_report_unless_skipped(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "t")
    fake_runs.student(tmp_path / "done", teacher / "bag", [1.0] * 3, epochs=3)
    fake_runs.student(tmp_path / "running", teacher / "bag", [5.0], seed=91, epochs=3)
    with pytest.raises(DcurError, match=r"1 runs are not finished: running \(1 of 3 epochs\)"):
        report.load_report(tmp_path)
    built = report.load_report(tmp_path, unfinished="skip")
    assert built.tables[0].rows[0].cells[0][0].n == 1
    assert "Left out, not finished: running" in built.markdown()


def test_a_sweep_in_progress_is_reported_at_the_epochs_every_student_has_finished(tmp_path: Path,
                                                                                 capsys) -> None:
    teacher = fake_runs.teacher(tmp_path / "t")
    fake_runs.student(tmp_path / "ahead", teacher / "bag", [1.0, 2.0, 3.0, 4.0], epochs=6)
    fake_runs.student(tmp_path / "behind", teacher / "bag", [10.0, 20.0], seed=91, epochs=6)
    built = report.load_report(tmp_path, unfinished="cut")
    m1, m2 = built.tables[0].rows[0].cells[0]
    assert (m1.n, m1.mean, m2.mean) == (2, pytest.approx((1.5 + 15.0) / 2), pytest.approx((1.5 + 15.0) / 2))
    assert built.runs.cut_at == 2 and not built.runs.incomplete
    assert "In progress: every student's first 2 of 6 epochs" in built.markdown()
    cut = built.runs.students[0]
    assert [row["epoch"] for row in cut.progress] == [1, 2] and set(cut.test_epochs) == {1, 2}
    out = str(tmp_path / "r")
    assert cli.main(["report", str(tmp_path), "--out", out, "--in-progress", "--no-figures"]) == 0
    assert "first 2 of 6 epochs" in (tmp_path / "r" / "table.md").read_text()
    with pytest.raises(SystemExit) as refused:
        cli.main(["report", str(tmp_path), "--out", out, "--in-progress", "--skip-incomplete"])
    assert refused.value.code == 2 and "not allowed with argument" in capsys.readouterr().err


def test_cross_algorithm_tables(tmp_path: Path) -> None:
    td3 = fake_runs.teacher(tmp_path / "td3_teacher", algo="td3")
    sac = fake_runs.teacher(tmp_path / "sac_teacher", algo="sac", seed=41)
    for teacher, teacher_algo in ((td3, "td3"), (sac, "sac")):
        for algo in ("td3", "sac"):
            fake_runs.student(tmp_path / f"{teacher_algo}_to_{algo}", teacher / "bag", [1.0] * 2, algo=algo,
                              teacher_algo=teacher_algo)
    with pytest.raises(DcurError, match="--group-by teacher_algo,algo_name"):
        report.load_report(tmp_path)
    tables = report.load_report(tmp_path, group_by=["teacher_algo", "algo"]).tables
    assert [t.title for t in tables] == ["SAC to SAC teaching", "SAC to TD3 teaching",
                                         "TD3 to SAC teaching", "TD3 to TD3 teaching"]
    assert [t.teacher_row.label for t in tables] == ["SAC Teacher"] * 2 + ["TD3 Teacher"] * 2


def test_build_report_writes_tables_and_figures(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "runs" / "t", returns=[float(e) for e in range(30)])
    for curriculum, level in (("add:f=50K", 10.0), ("scale:c=1.1", 8.0)):
        for seed in (90, 91, 92):
            returns = [level * e / 30 + seed - 91 for e in range(30)]
            fake_runs.student(tmp_path / "runs" / f"{curriculum.replace(':', '_')}_{seed}", teacher / "bag",
                              returns, curriculum=curriculum, seed=seed,
                              q1=[float("nan")] + [float(e) ** 2 for e in range(1, 30)])
    out = tmp_path / "report"
    built = report.build_report(tmp_path / "runs", out, smooth=5, title="Reacher")
    names = sorted(p.name for p in built.files)
    # overlap is NaN throughout: no overlap.png
    assert names == ["cost.md", "learning_curves.png", "q_peaks.md", "q_values.png", "q_values_by_seed.png",
                     "table.csv", "table.md", "table.tex", "tables_document.tex", "teachers.png"]
    for name in ("learning_curves.png", "q_values.png", "q_values_by_seed.png", "teachers.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (out / name).stat().st_size > 10_000
    text = (out / "table.md").read_text()
    assert text.startswith("# Reacher") and "| C_add(t; f=50K)" in text
    with open(out / "table.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [r["row"] for r in rows] == ["C_add(t; f=50K)", "C_scale(t; c=1.10)", "TD3 Teacher"]
    assert rows[2]["is_teacher"] == "True" and rows[2]["m1_se"] == "nan"
    # Overlap measured on some epochs: the figure appears.
    fake_runs.student(tmp_path / "runs" / "olap", teacher / "bag", [1.0] * 30, curriculum="all",
                      overlap=[float("nan")] * 29 + [0.5])
    built = report.build_report(tmp_path / "runs", tmp_path / "r2", smooth=5)
    assert (tmp_path / "r2" / "overlap.png").stat().st_size > 5_000


def test_cli_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _tree(tmp_path / "sweep")
    assert cli.main(["report", str(tmp_path / "sweep"), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dcur: error: runs that would share a table differ in env_id") and "\n" not in err
    assert cli.main(["report", str(tmp_path / "sweep"), "--group-by", "env", "--conventions", "dcur-code",
                     "--no-figures"]) == 2
    assert "M2 skips the first 3 epochs, but the run has only 3" in capsys.readouterr().err
    assert cli.main(["report", str(tmp_path / "sweep"), "--group-by", "env", "--no-figures"]) == 0
    printed = capsys.readouterr().out
    assert "Hopper-v5 M1 (Final)" in printed and (tmp_path / "sweep" / "report" / "table.tex").is_file()
    assert cli.main(["report", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    assert "not a directory" in capsys.readouterr().err


def test_demo_write_report_keeps_working(tmp_path: Path) -> None:
    from dcur_ros.cli.report import write_report

    paths = _tree(tmp_path)
    students = [paths[f"rea_{c}_s{s}"] for c in ("all", "scale_c=1.1") for s in (90, 91)]
    text = write_report(students, paths["reacher"], tmp_path / "out", smooth=2, title="demo")
    assert "C_scale(t; c=1.10)" in text and "TD3 Teacher" in text
    assert (tmp_path / "out" / "learning_curves.png").is_file()


def test_where_keeps_some_students(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "t")
    for online in (0.0, 10.0):
        for curriculum in ("all", "add:f=1000K"):
            fake_runs.student(tmp_path / f"{online:g}_{curriculum}", teacher / "bag", [online + 1] * 2,
                              curriculum=curriculum, online=online)
    (table,) = report.load_report(tmp_path, where=["online_percent=0"]).tables
    assert [row.label for row in table.rows] == ["C_add(t; f=1M)", "C_add(t; f=N)"]
    assert table.rows[0].cells[0][0].mean == 1.0 and table.teacher_row is not None
    (table,) = report.load_report(tmp_path, where=["online=10", "curriculum=add:f=1M"]).tables
    assert [row.label for row in table.rows] == ["C_add(t; f=1M)"] and table.rows[0].cells[0][0].mean == 11.0
    with pytest.raises(DcurError, match="no student run matches"):
        report.load_report(tmp_path, where=["env=Hopper-v5"])
    with pytest.raises(DcurError, match="needs FIELD=VALUE"):
        report.load_report(tmp_path, where=["online"])


def test_a_run_without_epochs_yet_is_unfinished(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "t")
    fake_runs.student(tmp_path / "done", teacher / "bag", [1.0] * 2)
    fake_runs.student(tmp_path / "started", teacher / "bag", [], seed=91, epochs=2)
    with pytest.raises(DcurError, match=r"started \(0 of 2 epochs\)"):
        report.load_report(tmp_path)
    assert report.load_report(tmp_path, unfinished="skip").tables[0].rows[0].cells[0][0].n == 1
    legacy = tmp_path / "legacy"
    RunLog(legacy, {"curriculum": "all"}).close()
    with pytest.raises(DcurError, match="no test episodes recorded"):
        report.load_report([legacy])


def test_a_figure_heading_says_each_part_once():
    figure_heading = report.figure_heading
    assert figure_heading("TD3 students on Reacher-v5 (over ROS)", "", "Reacher-v5") == \
        "TD3 students on Reacher-v5 (over ROS)"
    assert figure_heading("pilot", "Hopper-v5 td3 data", "Hopper-v5") == "pilot - Hopper-v5 td3 data"
    assert figure_heading(None, "offline", "Walker2d-v5") == "offline - Walker2d-v5"


def test_hopper_students_are_set_beside_the_papers_table_i(tmp_path: Path) -> None:
    from dcur_ros.results import paper_table

    teacher = fake_runs.teacher(tmp_path / "teacher", "Hopper-v5", [3000.0] * 3, seed=50)
    # 12 epochs: M1 is the last 10, M2 all 12. scale:c=1.1 is clearly above `all` (f=1M) in M1,
    # and the two have the same M2.
    for seed in range(90, 95):
        fake_runs.student(tmp_path / f"all_s{seed}", teacher / "bag", [2000.0] * 2 + [1000.0 + seed] * 10,
                          curriculum="all", seed=seed, env="Hopper-v5")
        fake_runs.student(tmp_path / f"scale_s{seed}", teacher / "bag", [0.0] * 2 + [1400.0 + seed] * 10,
                          curriculum="scale:c=1.1", seed=seed, env="Hopper-v5")
    built = report.build_report([tmp_path], tmp_path / "report", figures_too=False)
    text = (tmp_path / "report" / "paper_comparison.md").read_text()
    all_row = "C_add(t; f=N) (paper: C_add(t; f=1M))"
    assert f"| {all_row} | Hopper-v5 (Hopper-v3) | 1092.0 ± 0.7 | 2323.0 ± 323.0 |" in text
    assert "| TD3 Teacher | Hopper-v5 (Hopper-v3) | 3000.0 | 3635.2 | 3000.0 | 2791.9 |" in text
    orders = {(o.metric, o.first): (o.ours, o.paper, o.agrees)
              for o in paper_table.compare(built.tables[0]).orders}
    assert orders[("M1", all_row)] == ("below", "below", True)
    assert orders[("M2", all_row)] == ("tie", "below", False)
    assert f"| {all_row} | C_scale(t; c=1.10) | Hopper-v5 | M2 | tie | below | no |" in text


def test_tables_outside_the_papers_setting_get_no_comparison(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "teacher", "Hopper-v5", [3000.0] * 2)
    for seed in (90, 91):  # SAC students of a TD3 teacher: not the setting of Table I
        fake_runs.student(tmp_path / f"sac_s{seed}", teacher / "bag", [1.0, 2.0], seed=seed, env="Hopper-v5",
                          algo="sac")
    report.build_report([tmp_path], tmp_path / "report", figures_too=False)
    assert not (tmp_path / "report" / "paper_comparison.md").exists()


# The paper's bold entries of Table I, per environment: (M1 rows, M2 rows).
PAPER_BOLD = {
    "Ant-v3": ({"scale:c=1.1"}, {"scale:c=1.1"}),
    "HalfCheetah-v3": ({"add:f=50K", "add:f=200K", "add:p=800K,f=0", "scale:c=1.0", "scale:c=1.1"},
                       {"add:f=50K", "add:f=100K", "scale:c=1.1", "scale:c=1.25"}),
    "Hopper-v3": ({"scale:c=0.75", "scale:c=1.1"}, {"scale:c=1.1"}),
    "Walker2d-v3": ({"add:f=50K", "add:f=100K", "add:f=200K", "scale:c=1.25"},
                    {"add:f=50K", "add:f=100K", "add:f=200K", "scale:c=1.1", "scale:c=1.25"}),
}


def test_the_transcribed_table_i_gives_the_papers_own_bolding() -> None:
    from dcur_ros.results import metrics, paper_table

    keys = list(paper_table.TABLE_I)
    for index, environment in enumerate(paper_table.ENVIRONMENTS):
        for metric in (0, 1):
            means = [paper_table.TABLE_I[key][index][2 * metric] for key in keys]
            ses = [paper_table.TABLE_I[key][index][2 * metric + 1] for key in keys]
            bold = {key for key, is_bold in zip(keys, metrics.bold_mask(means, ses), strict=True) if is_bold}
            assert bold == PAPER_BOLD[environment][metric], (environment, metric)
    assert paper_table.paper_key("all") == paper_table.paper_key("add:f=1000000") == "add:f=1M"
    assert paper_table.paper_key("scale:c=1.10") == "scale:c=1.1" and paper_table.paper_key("add:f=7") is None
    assert paper_table.paper_environment("Hopper-v5") == 2
    assert paper_table.paper_environment("Reacher-v5") is None


def test_cost_counts_a_cohort_as_one_process(tmp_path: Path) -> None:
    """A cohort's members share a process: their steps add up over the longest member's time."""
    teacher = fake_runs.teacher(tmp_path / "t", returns=[1.0] * 4, epoch_seconds=[2.0, 2.0, 50.0, 2.0])
    fake_runs.student(tmp_path / "alone", teacher / "bag", [1.0] * 3, seed=90, epoch_seconds=[4.0, 6.0, 5.0])
    for index, seed in enumerate((91, 92)):
        fake_runs.student(tmp_path / f"m{index}", teacher / "bag", [1.0] * 3, seed=seed,
                          epoch_seconds=[10.0, 10.0, 10.0 + index],
                          cohort={"out": str(tmp_path / "cohorts" / "c"), "members": 3, "index": index,
                                  "device": "cpu"})
    costs = {c.name: c for c in cost.process_costs(report.load_report(tmp_path).runs)}
    assert sorted(costs) == ["alone", "c", "t"]
    assert (costs["t"].role, costs["t"].env_steps, costs["t"].gradient_steps) == ("teacher", 4000, 4000)
    assert costs["t"].wall_time == pytest.approx(56.0) and costs["t"].median_epoch_time == pytest.approx(2.0)
    assert costs["alone"].gradient_steps_per_second == pytest.approx(3000 / 15.0)
    cohort = costs["c"]
    assert (cohort.role, cohort.runs, cohort.members, cohort.gradient_steps) == ("cohort", 2, 3, 6000)
    assert cohort.wall_time == pytest.approx(31.0) and cohort.median_epoch_time == pytest.approx(10.0)
    text = cost.to_markdown(list(costs.values()))
    assert "| c | cohort | 2 of 3 | 3 | 0 | 6,000 | 31 s (0.01 h) | 193.5 | 10.0 s |" in text
    assert "3 processes, 13,000 gradient steps in 102 s (0.03 h) of process time, 127.5 gradient" in text


def test_q_peaks_find_the_hump_per_seed_and_in_the_mean(tmp_path: Path) -> None:
    teacher = fake_runs.teacher(tmp_path / "t", returns=[1.0] * 5)
    hump = {90: [1.0, 9.0, 4.0, 3.0, 2.0], 91: [1.0, 2.0, 3.0, 5.0, 4.0]}
    for seed, q1 in hump.items():
        fake_runs.student(tmp_path / f"all{seed}", teacher / "bag", [1.0] * 5, seed=seed, q1=q1)
        fake_runs.student(tmp_path / f"scale{seed}", teacher / "bag", [1.0] * 5, seed=seed,
                          curriculum="scale:c=1.1", q1=[1.0, 2.0, 3.0, 4.0, float("nan")])
    built = report.build_report(tmp_path, tmp_path / "report", smooth=1, figures_too=False)
    (table,) = built.tables
    (group,) = table.plan.columns
    peaks = {(p.row, p.seed): p for p in q_peaks.q_peaks(table.plan, group, smooth_window=1)}
    assert (peaks["C_add(t; f=N)", 90].peak, peaks["C_add(t; f=N)", 90].peak_epoch) == (9.0, 2)
    assert peaks["C_add(t; f=N)", 90].ratio == pytest.approx(4.5)
    assert (peaks["C_add(t; f=N)", 91].peak_epoch, peaks["C_add(t; f=N)", 91].last) == (4, 4.0)
    mean = peaks["C_add(t; f=N)", None]
    assert (mean.peak, mean.peak_epoch, mean.last, mean.last_epoch) == (5.5, 2, 3.0, 5)
    steady = peaks["C_scale(t; c=1.10)", None]
    assert (steady.peak, steady.peak_epoch, steady.last_epoch, steady.ratio) == (4.0, 4, 4, 1.0)
    text = (tmp_path / "report" / "q_peaks.md").read_text()
    assert "| C_add(t; f=N) | mean | 5.5 | 2 | 3.0 | 5 | 1.83 |" in text
    # Without Q estimates there is nothing to say, and no file.
    other = tmp_path / "noq"
    fake_runs.student(other / "s", teacher / "bag", [1.0] * 5)
    built = report.build_report([other, teacher], tmp_path / "r2", figures_too=False)
    assert not (tmp_path / "r2" / "q_peaks.md").exists()

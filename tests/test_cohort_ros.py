"""A cohort over ROS: one player, one student node hosting every member, one simulator each.

The player plays the members' curricula and releases by their union (never past the
largest high); each member samples only its own window and steps online and tests on
its own simulator. The same seeds give the same CSVs as the cohort in-process, which
equal the members' single runs (tests/test_cohort.py).
"""

from __future__ import annotations

import json

import pytest
import yaml

from dcur_ros.results.runlog import read_config, read_progress
from dcur_ros.results.student_checkpoint import checkpoint_epoch
from tests.helpers.csvtools import without_wall_time
from tests.helpers.project import run_dcur

pytestmark = pytest.mark.timeout(400)

STEPS = ["--steps-per-epoch", "300", "--set", "update_after=100", "--set", "hidden_sizes=32,32",
         "--set", "num_test_episodes=2"]
CURRICULA = "scale:c=1.0,add:p=300,f=100"
MEMBERS = ("scale_c1.0_s91", "add_p300_f100_s91", "scale_c1.0_s92", "add_p300_f100_s92")


@pytest.fixture(scope="module")
def teacher_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cohort_teacher") / "run"
    result = run_dcur(["teach", "--in-process", "--env", "InvertedPendulum-v5", "--seed", "5", *STEPS,
                       "--set", "start_steps=200", "--epochs", "2", "--out", str(out)])
    assert result.returncode == 0, result.stderr
    return out


def test_ros_cohort_equals_in_process(teacher_dir, tmp_path, ros_env):
    common = ["learn", "--bag", str(teacher_dir), "--algo", "td3", *STEPS, "--epochs", "2",
              "--curriculum", CURRICULA, "--seeds", "91,92", "--online", "10"]
    ros = run_dcur([*common, "--out", str(tmp_path / "ros")], env=ros_env)
    assert ros.returncode == 0, ros.stdout + ros.stderr
    local = run_dcur([*common, "--in-process", "--out", str(tmp_path / "local")], env=ros_env)
    assert local.returncode == 0, local.stdout + local.stderr
    for name in MEMBERS:
        ros_rows = read_progress(tmp_path / "ros" / name)
        local_rows = read_progress(tmp_path / "local" / name)
        assert len(ros_rows) == 2
        assert without_wall_time(ros_rows) == without_wall_time(local_rows), name
        assert ((tmp_path / "ros" / name / "test_returns.csv").read_text()
                == (tmp_path / "local" / name / "test_returns.csv").read_text())
        assert ros_rows[-1]["student_buffer_size"] == (600 - 100) // 10
        config = read_config(tmp_path / "ros" / name)
        assert config["producer"] == "ros" and config["cohort"]["members"] == 4
        local_config = read_config(tmp_path / "local" / name)
        differ = {key for key in {*config, *local_config} if config.get(key) != local_config.get(key)}
        # How it ran and where.
        assert differ == {"producer", "ros", "namespace", "out", "cohort"}, differ
    # Each member sampled its own window: C_add with p drops old indices, C_scale does not.
    assert read_progress(tmp_path / "ros" / MEMBERS[1])[-1]["window_low"] > 0
    assert read_progress(tmp_path / "ros" / MEMBERS[0])[-1]["window_low"] == 0
    logs = sorted(p.name for p in (tmp_path / "ros" / "logs").iterdir())
    assert logs == ["player.log", "simulator_m0.log", "simulator_m1.log", "simulator_m2.log",
                    "simulator_m3.log", "student.log"]
    # Over ROS the student node checkpoints all members in the cohort's directory, as in-process
    # (tests/test_student_checkpoint.py resumes one); resuming a complete cohort has nothing to do.
    for where in ("ros", "local"):
        files = sorted(p.name for p in (tmp_path / where / "checkpoint").iterdir())
        assert files == [f"buffer_m{i}.f32" for i in range(4)] + ["state.pt"], (where, files)
    assert checkpoint_epoch(tmp_path / "ros") == 2
    complete = run_dcur(["learn", "--resume", str(tmp_path / "ros")], env=ros_env)
    assert complete.returncode == 0, complete.stdout + complete.stderr
    assert "is complete (2 epochs); nothing to resume" in complete.stdout, complete.stdout


def test_print_nodes_of_a_cohort(teacher_dir, tmp_path):
    out = tmp_path / "c"
    result = run_dcur(["learn", "--bag", str(teacher_dir), *STEPS, "--epochs", "2", "--curriculum", "all",
                       "--seeds", "90-91", "--out", str(out), "--namespace", "/lab/c", "--print-nodes"])
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert [line.split()[2] for line in lines] == ["dcur_nodes.player", "dcur_nodes.simulator",
                                                   "dcur_nodes.simulator", "dcur_nodes.student"]
    assert "__ns:=/lab/c/m0" in lines[1] and "__ns:=/lab/c/m1" in lines[2] and "__ns:=/lab/c" in lines[3]
    params = yaml.safe_load((out / "ros" / "params.yaml").read_text())
    student = params["/**/student"]["ros__parameters"]
    assert student["curriculum"] == "all"
    members = json.loads(student["cohort"])
    assert [(m["curriculum"], m["seed"], m["out"], m["labels"]) for m in members] == \
        [("all", seed, str((out / f"all_s{seed}").resolve()), "{}") for seed in (90, 91)]
    assert "seed: 91" in (out / "ros" / "simulator_m1.yaml").read_text()

"""`--write-launch FILE`: a ROS 2 XML launch file that states exactly the nodes `--print-nodes` prints.

`ros2 launch` is not on PyPI, so the file is read back with xml.etree, not launched.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml

from dcur_ros.bag import BagWriter
from dcur_ros.transitions import Transition

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.timeout(180)

NodeView = tuple[str, str, dict]
"""(executable, namespace, its section of the parameters file) of one node."""


def _dcur(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dcur_ros.cli", *args], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


def _section(path: Path, node: str) -> dict:
    document = yaml.safe_load(path.read_text())
    return document[f"/**/{node}"]["ros__parameters"]


def _printed_nodes(stdout: str) -> list[NodeView]:
    nodes = []
    for line in stdout.strip().splitlines():
        argv = shlex.split(line)
        module = argv[argv.index("-m") + 1]
        assert module.startswith("dcur_nodes."), line
        name = module.removeprefix("dcur_nodes.")
        namespace = argv[argv.index("-r") + 1].removeprefix("__ns:=")
        params = Path(argv[argv.index("--params-file") + 1])
        nodes.append((name, namespace, _section(ROOT / params, name)))
    return nodes


def _launched_nodes(launch_file: Path) -> list[NodeView]:
    root = ET.parse(launch_file).getroot()
    assert root.tag == "launch"
    nodes = []
    for element in root:
        assert element.tag == "node", element.tag
        assert element.get("pkg") == "dcur_nodes"
        name = element.get("exec")
        assert element.get("name") == name
        files = [param.get("from") for param in element.findall("param") if param.get("from")]
        assert len(files) == 1 and files[0].startswith("$(dirname)/"), files
        tokens = [p.get("value") for p in element.findall("param") if p.get("name") == "run_token"]
        assert len(tokens) == 1 and tokens[0].startswith("dcur-"), "the run's token, as --print-nodes has it"
        params = launch_file.parent / files[0].removeprefix("$(dirname)/")
        nodes.append((name, element.get("namespace"), _section(params, name)))
    return nodes


def _plan(*args: str, launch_file: Path) -> tuple[list[NodeView], list[NodeView]]:
    """One `dcur ... --print-nodes --write-launch FILE`: both views come from the same node list."""
    result = _dcur(*args, "--print-nodes", "--write-launch", str(launch_file))
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"launch file: {launch_file}" in result.stderr
    return _printed_nodes(result.stdout), _launched_nodes(launch_file)


@pytest.fixture(scope="module")
def teacher_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("teacher") / "bag"
    rng = np.random.default_rng(0)
    provenance = {"env_id": "Pendulum-v1", "observation_dim": 3, "action_dim": 1, "producer": "in-process"}
    with BagWriter(path, provenance) as writer:
        for i in range(300):
            episode, step = divmod(i, 100)
            action = rng.uniform(-1, 1, 1)
            writer.write_transition(Transition(i, episode, step, rng.standard_normal(3), action,
                                               float(i), rng.standard_normal(3), False, step == 99))
    return path


def test_teach_launch_file_states_the_printed_nodes(tmp_path: Path):
    printed, launched = _plan("teach", "--env", "Pendulum-v1", "--epochs", "1", "--seed", "4", "--out",
                              str(tmp_path / "run"), launch_file=tmp_path / "launch" / "t.launch.xml")
    assert launched == printed
    assert [name for name, _, _ in launched] == ["simulator", "logger", "teacher"]
    namespace = launched[0][1]
    assert namespace.startswith("/dcur/run_"), "without --namespace the run gets one of its own"
    assert {ns for _, ns, _ in launched} == {namespace}
    params = {name: values for name, _, values in launched}
    assert params["simulator"]["env_id"] == "Pendulum-v1" and params["simulator"]["seed"] == 4
    assert params["teacher"]["train"]["epochs"] == 1
    assert sorted(p.name for p in (tmp_path / "launch").iterdir()) == ["t.launch.xml", "t_params.yaml"]


def test_learn_launch_file_states_the_printed_nodes(tmp_path: Path, teacher_bag: Path):
    printed, launched = _plan("learn", "--bag", str(teacher_bag), "--epochs", "1", "--curriculum", "all",
                              "--seed", "5", "--out", str(tmp_path / "s"), "--namespace", "/lab/s5",
                              launch_file=tmp_path / "learn.launch.xml")
    assert launched == printed
    assert [(name, ns) for name, ns, _ in launched] == [
        ("player", "/lab/s5"), ("simulator", "/lab/s5"), ("student", "/lab/s5")]
    assert launched[0][2]["bag"] == str(teacher_bag.resolve())


def test_cohort_launch_file_gives_each_member_simulator_its_namespace(tmp_path: Path, teacher_bag: Path):
    printed, launched = _plan("learn", "--bag", str(teacher_bag), "--epochs", "1", "--curriculum", "all",
                              "--seeds", "90-91", "--out", str(tmp_path / "c"), "--namespace", "/lab/c",
                              launch_file=tmp_path / "cohort.launch.xml")
    assert launched == printed
    assert [(name, ns) for name, ns, _ in launched] == [
        ("player", "/lab/c"), ("simulator", "/lab/c/m0"), ("simulator", "/lab/c/m1"), ("student", "/lab/c")]
    assert [values["seed"] for name, _, values in launched if name == "simulator"] == [90, 91]
    assert sorted(p.name for p in tmp_path.glob("cohort_*.yaml")) == [
        "cohort_params.yaml", "cohort_simulator_m0.yaml", "cohort_simulator_m1.yaml"]


def test_write_launch_refuses_an_in_process_run(tmp_path: Path):
    result = _dcur("teach", "--env", "Pendulum-v1", "--epochs", "1", "--seed", "0", "--out",
                   str(tmp_path / "r"), "--in-process", "--write-launch", str(tmp_path / "x.launch.xml"))
    assert result.returncode != 0
    assert result.stderr.strip().splitlines() == [
        "dcur: error: --write-launch describes the nodes of a run over ROS; drop --in-process"]
    assert not (tmp_path / "x.launch.xml").exists()

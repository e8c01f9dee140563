"""The colcon/ament_python package in nodes/: its files checked directly, and a real colcon build run."""

from __future__ import annotations

import ast
import configparser
import os
import runpy
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import setuptools
from catkin_pkg.package import parse_package
from dcur_interfaces.srv import DescribeEnv

from tests.helpers.proctools import ProcessGroup
from tests.helpers.project import ROOT
from tests.helpers.rosclient import call, ros_client

NODES_DIR = ROOT / "nodes"
PACKAGE_DIR = NODES_DIR / "dcur_nodes"
NODES = {"simulator", "logger", "teacher", "player", "student", "policy"}
TRANSPORT = {"clients", "exchange", "feed", "follow", "recording"}
COLCON = Path(sys.executable).parent / "colcon"


def _setup_kwargs() -> dict | None:
    """The keyword arguments nodes/setup.py hands to setup(), run from nodes/ as colcon runs it."""
    captured: list[dict] = []
    real = setuptools.setup
    setuptools.setup = lambda **kwargs: captured.append(kwargs)
    cwd = Path.cwd()
    os.chdir(NODES_DIR)
    try:
        runpy.run_path(str(NODES_DIR / "setup.py"), run_name="__main__")
    finally:
        os.chdir(cwd)
        setuptools.setup = real
    return captured[0] if captured else None


@pytest.fixture(scope="module")
def setup_kwargs() -> dict:
    kwargs = _setup_kwargs()
    assert kwargs is not None, "nodes/setup.py did not call setup()"
    return kwargs


@pytest.fixture(scope="module")
def package():
    return parse_package(str(NODES_DIR / "package.xml"))


def _console_scripts(setup_kwargs: dict) -> dict[str, str]:
    scripts = {}
    for line in setup_kwargs["entry_points"]["console_scripts"]:
        name, target = (part.strip() for part in line.split("="))
        scripts[name] = target
    return scripts


def _main_def(module: str) -> ast.FunctionDef:
    package, _, name = module.partition(".")
    assert package == "dcur_nodes", module
    path = PACKAGE_DIR / f"{name}.py"
    assert path.is_file(), f"{module} has no file {path}"
    tree = ast.parse(path.read_text(), filename=str(path))
    mains = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "main"]
    assert mains, f"{path} defines no top-level main()"
    return mains[-1]


def test_package_xml_is_a_valid_ament_python_package(package):
    package.validate()
    assert package.name == "dcur_nodes"
    assert package.package_format == 3
    assert package.get_build_type() == "ament_python"
    assert {d.name for d in package.exec_depends} == {"rclpy", "std_msgs", "std_srvs", "sensor_msgs",
                                                      "dcur_interfaces", "python3-numpy"}
    assert {d.name for d in package.test_depends} == {"ament_flake8", "ament_pep257", "python3-pytest"}
    # dcur_ros has no rosdep key; the package says it is installed with pip instead.
    assert "pip" in package.description and "dcur_ros" in package.description


def test_interface_package_name_matches_the_dependency():
    interfaces = parse_package(str(ROOT / "msg_defs" / "dcur_interfaces" / "package.xml"))
    assert interfaces.name == "dcur_interfaces"
    assert interfaces.get_build_type() == "ament_cmake"


def test_console_scripts_are_the_nodes(setup_kwargs):
    scripts = _console_scripts(setup_kwargs)
    assert set(scripts) == NODES
    for name, target in scripts.items():
        module, _, func = target.partition(":")
        assert module == f"dcur_nodes.{name}" and func == "main", target
        _main_def(module)


def test_node_mains_run_without_arguments(setup_kwargs):
    """A console script calls main() with nothing, so every parameter of main needs a default."""
    for target in _console_scripts(setup_kwargs).values():
        fn = _main_def(target.partition(":")[0])
        args = fn.args
        required = len(args.posonlyargs) + len(args.args) - len(args.defaults)
        required_kw = sum(default is None for default in args.kw_defaults)
        assert required == 0 and required_kw == 0, f"{target}: main() has required parameters"


def test_setup_py_is_ament_python_style(setup_kwargs):
    assert setup_kwargs["name"] == "dcur_nodes"
    assert "package_dir" not in setup_kwargs, "the package folder is nodes/dcur_nodes, found by find_packages"
    assert sorted(setup_kwargs["packages"]) == ["dcur_nodes", "dcur_nodes.transport"]
    assert "cmdclass" not in setup_kwargs
    assert setup_kwargs["extras_require"] == {"test": ["pytest"]}, "colcon test runs pytest only if told"
    data_files = dict(setup_kwargs["data_files"])
    assert data_files["share/ament_index/resource_index/packages"] == ["resource/dcur_nodes"]
    assert data_files["share/dcur_nodes"] == ["package.xml"]
    for files in data_files.values():
        for rel in files:
            assert (NODES_DIR / rel).is_file(), rel


def test_layout_is_that_of_ros2_examples():
    """Nodes in nodes/dcur_nodes/, transport helpers in their own subpackage, linters in nodes/test/."""
    assert {p.stem for p in PACKAGE_DIR.glob("*.py")} == NODES | {"__init__", "common", "robot_env"}
    assert {p.stem for p in (PACKAGE_DIR / "transport").glob("*.py")} == TRANSPORT | {"__init__"}
    assert {p.name for p in NODES_DIR.glob("*.py")} == {"setup.py"}
    assert {p.name for p in (NODES_DIR / "test").glob("test_*.py")} == {"test_flake8.py", "test_pep257.py"}


def test_root_pyproject_maps_the_same_package_folder():
    """`pip install -e .` and colcon must import the same files as `dcur_nodes`."""
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert tool["package-dir"]["dcur_nodes"] == "nodes/dcur_nodes"
    assert {"dcur_nodes", "dcur_nodes.transport"} <= set(tool["packages"])


def test_setup_cfg_puts_scripts_where_ros2_run_looks():
    cfg = configparser.ConfigParser()
    cfg.read(NODES_DIR / "setup.cfg")
    assert cfg["develop"]["script_dir"] == "$base/lib/dcur_nodes"
    assert cfg["install"]["install_scripts"] == "$base/lib/dcur_nodes"


def test_versions_agree(setup_kwargs, package):
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert package.version == setup_kwargs["version"] == pyproject["project"]["version"]
    interfaces = parse_package(str(ROOT / "msg_defs" / "dcur_interfaces" / "package.xml"))
    assert interfaces.version == package.version


def test_built_package_has_every_module_and_nothing_else(tmp_path: Path):
    """What a plain colcon build installs: setup.py's build_py, run from inside nodes/."""
    out = tmp_path / "lib"
    result = subprocess.run(
        [sys.executable, "setup.py", "-q", "build_py", "--build-lib", str(out)],
        cwd=NODES_DIR,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    built = {str(p.relative_to(out)) for p in out.rglob("*.py")}
    expected = {str(p.relative_to(NODES_DIR)) for p in PACKAGE_DIR.rglob("*.py")}
    assert built == expected
    assert {f"dcur_nodes/{name}.py" for name in NODES} <= built


def _sourced(workspace: Path, command: str) -> list[str]:
    """`command` run as a user runs it: in bash, after sourcing the workspace's local_setup.bash."""
    return ["bash", "-c", f'source "{workspace}/install/local_setup.bash" && {command}']


@pytest.mark.timeout(120)
def test_colcon_symlink_install_runs_the_simulator_in_a_namespace(tmp_path: Path, processes: ProcessGroup):
    """colcon build --symlink-install and colcon test, then the installed simulator under -r __ns:=..."""
    workspace = tmp_path / "ws"
    workspace.mkdir()
    build = subprocess.run(
        [str(COLCON), "--log-base", "log", "build", "--symlink-install", "--base-paths", str(NODES_DIR)],
        cwd=workspace, env=processes.env, capture_output=True, text=True, timeout=90,
    )
    assert build.returncode == 0, build.stdout + build.stderr
    assert "1 package finished" in build.stdout, build.stdout
    tested = subprocess.run(
        [str(COLCON), "--log-base", "log", "test", "--base-paths", str(NODES_DIR)],
        cwd=workspace, env=processes.env, capture_output=True, text=True, timeout=90,
    )
    assert tested.returncode == 0, tested.stdout + tested.stderr
    results = (workspace / "build" / "dcur_nodes" / "pytest.xml").read_text()
    assert 'tests="2"' in results and 'failures="0"' in results and 'errors="0"' in results, results
    executable = workspace / "install" / "dcur_nodes" / "lib" / "dcur_nodes" / "simulator"
    assert os.access(executable, os.X_OK), sorted(p.name for p in executable.parent.iterdir())

    imported = subprocess.run(
        _sourced(workspace, f'"{sys.executable}" -c "import dcur_nodes; print(dcur_nodes.__file__)"'),
        env=processes.env, capture_output=True, text=True, timeout=30,
    )
    module = Path(imported.stdout.strip())
    assert module.is_relative_to(workspace), f"dcur_nodes came from {module}, not the workspace"
    assert module.resolve() == PACKAGE_DIR / "__init__.py", "a symlink install links back to the sources"

    processes.start("installed_simulator", _sourced(
        workspace, f'exec "{executable}" --ros-args -r __ns:=/colcon_ws/run1 -p env_id:=Pendulum-v1'))
    with ros_client("colcon_client") as (node, executor):
        describe = node.create_client(DescribeEnv, "/colcon_ws/run1/sim/describe")
        spec = call(node, executor, describe, DescribeEnv.Request(), timeout=60, resend_every=5)
        assert (spec.env_id, spec.observation_dim, spec.action_dim) == ("Pendulum-v1", 3, 1)
        assert not node.create_client(DescribeEnv, "/sim/describe").wait_for_service(timeout_sec=1.0), \
            "the simulator must serve only in the namespace it was given"

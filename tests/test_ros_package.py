"""The colcon/ament_python packaging of nodes/ (package.xml, setup.py, setup.cfg), checked without colcon."""

from __future__ import annotations

import ast
import configparser
import runpy
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import setuptools
from catkin_pkg.package import parse_package

from tests.conftest import ROOT

NODES_DIR = ROOT / "nodes"
NODES = {"simulator", "logger", "teacher", "player", "student", "policy"}


def _setup_kwargs(run_name: str = "__main__") -> dict | None:
    """The keyword arguments nodes/setup.py hands to setup(), captured as colcon does; None if not called."""
    captured: list[dict] = []
    real = setuptools.setup
    setuptools.setup = lambda **kwargs: captured.append(kwargs)
    try:
        runpy.run_path(str(NODES_DIR / "setup.py"), run_name=run_name)
    finally:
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
    path = NODES_DIR / f"{name}.py"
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
    assert {d.name for d in package.exec_depends} == {"rclpy", "std_msgs", "dcur_interfaces", "python3-numpy"}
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
    assert setup_kwargs["package_dir"] == {"dcur_nodes": "."}
    assert setup_kwargs["packages"] == ["dcur_nodes"]
    data_files = dict(setup_kwargs["data_files"])
    assert data_files["share/ament_index/resource_index/packages"] == ["resource/dcur_nodes"]
    assert data_files["share/dcur_nodes"] == ["package.xml"]
    for files in data_files.values():
        for rel in files:
            assert (NODES_DIR / rel).is_file(), rel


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


def test_built_package_has_every_node_module_and_not_setup_py(tmp_path: Path):
    """What colcon installs: setup.py's build_py, run as colcon runs it, from inside nodes/."""
    out = tmp_path / "lib"
    result = subprocess.run(
        [sys.executable, "setup.py", "-q", "build_py", "--build-lib", str(out)],
        cwd=NODES_DIR,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    built = {p.name for p in (out / "dcur_nodes").glob("*.py")}
    expected = {p.name for p in NODES_DIR.glob("*.py")} - {"setup.py"}
    assert built == expected
    assert {f"{name}.py" for name in NODES} <= built


def test_importing_setup_as_a_module_does_nothing():
    """The root wheel maps nodes/ to dcur_nodes, so it ships dcur_nodes/setup.py: its import must be inert."""
    assert _setup_kwargs(run_name="dcur_nodes.setup") is None

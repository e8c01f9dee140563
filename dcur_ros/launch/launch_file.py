"""ROS 2 XML launch files of a run's nodes, made from the node descriptions `--print-nodes` prints.

A run over ROS is a list of `NodeSpec`s whose command lines read
`python -m dcur_nodes.NAME --ros-args -r __ns:=NS --params-file FILE`. `write_launch_file`
turns each into `<node pkg="dcur_nodes" exec="NAME" namespace="NS">` with
`<param from="$(dirname)/..."/>`, and copies each parameters file (a ROS 2 params YAML with
`/**/<node>` sections) beside the launch file, so the two move together to a machine with
`ros2 launch` and a colcon workspace holding dcur_nodes (docs/ROS.md). Nothing here imports rclpy.
"""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dcur_ros.errors import DcurError
from dcur_ros.launch.supervisor import NodeSpec

PACKAGE = "dcur_nodes"


@dataclass(frozen=True)
class LaunchNode:
    """One node as a launch file states it: executable, namespace, parameters files, extra arguments."""

    executable: str
    namespace: str
    parameters_files: tuple[Path, ...]
    remaps: tuple[tuple[str, str], ...] = ()
    parameters: tuple[tuple[str, str], ...] = ()
    """`-p name:=value` arguments, the value as rcl reads it (YAML text)."""
    env: dict[str, str] = field(default_factory=dict)


def launch_node(spec: NodeSpec) -> LaunchNode:
    """Read a node's command line (`python -m dcur_nodes.NAME --ros-args ...`) as launch file terms."""
    argv = list(spec.argv)
    try:
        module = argv[argv.index("-m") + 1]
        ros_args = argv[argv.index("--ros-args") + 1:]
    except (ValueError, IndexError):
        raise DcurError(f"node {spec.name}: command line {argv} is not "
                        f"`-m {PACKAGE}.NAME --ros-args ...`") from None
    package, _, executable = module.partition(".")
    if package != PACKAGE or not executable:
        raise DcurError(f"node {spec.name}: module {module} is not a node of {PACKAGE}")
    namespace = "/"
    files: list[Path] = []
    remaps: list[tuple[str, str]] = []
    parameters: list[tuple[str, str]] = []
    pairs = iter(ros_args)
    for flag in pairs:
        value = next(pairs, None)
        if value is None:
            raise DcurError(f"node {spec.name}: {flag} has no value")
        if flag in ("-r", "--remap"):
            source, _, target = value.partition(":=")
            if source == "__ns":
                namespace = target
            else:
                remaps.append((source, target))
        elif flag == "--params-file":
            files.append(Path(value))
        elif flag in ("-p", "--param"):
            name, _, text = value.partition(":=")
            parameters.append((name, text))
        else:
            raise DcurError(f"node {spec.name}: a launch file cannot state the ROS argument {flag}")
    return LaunchNode(executable, namespace, tuple(files), tuple(remaps), tuple(parameters), dict(spec.env))


def _base_name(path: Path) -> str:
    name = path.name
    for suffix in (".launch.xml", ".xml"):
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def launch_document(nodes: Sequence[LaunchNode], file_names: dict[Path, str]) -> ET.Element:
    """The `<launch>` element: one `<node>` per node, its parameters files named by `file_names`."""
    root = ET.Element("launch")
    for node in nodes:
        attributes = {"pkg": PACKAGE, "exec": node.executable, "name": node.executable,
                      "namespace": node.namespace, "output": "screen"}
        element = ET.SubElement(root, "node", attributes)
        for path in node.parameters_files:
            ET.SubElement(element, "param", {"from": f"$(dirname)/{file_names[path]}"})
        for name, value in node.parameters:
            ET.SubElement(element, "param", {"name": name, "value": value})
        for source, target in node.remaps:
            ET.SubElement(element, "remap", {"from": source, "to": target})
        for name, value in node.env.items():
            ET.SubElement(element, "env", {"name": name, "value": value})
    ET.indent(root)
    return root


def write_launch_file(path: Path, specs: Sequence[NodeSpec]) -> list[Path]:
    """Write the launch file of `specs` to `path` and their parameters files beside it; return all paths.

    Parameters file OUT/ros/F is copied to `<base>_F` beside the launch file, `<base>` being the
    launch file's name without `.launch.xml` (or `.xml`).
    """
    nodes = [launch_node(spec) for spec in specs]
    path = Path(path)
    if path.is_dir():
        raise DcurError(f"--write-launch {path} is a directory; give a file name such as teach.launch.xml")
    path.parent.mkdir(parents=True, exist_ok=True)
    base = _base_name(path)
    file_names: dict[Path, str] = {}
    for node in nodes:
        for source in node.parameters_files:
            if source not in file_names:
                file_names[source] = f"{base}_{source.name}"
    if len(set(file_names.values())) != len(file_names):
        raise DcurError(f"the run's parameters files {sorted(map(str, file_names))} share a name")
    written = []
    for source, name in file_names.items():
        if not source.is_file():
            raise DcurError(f"parameters file {source} was not written")
        shutil.copyfile(source, path.parent / name)
        written.append(path.parent / name)
    document = launch_document(nodes, file_names)
    path.write_text('<?xml version="1.0"?>\n' + ET.tostring(document, encoding="unicode") + "\n")
    return [path, *written]

"""`dcur node NAME [OPTIONS] [--ros-args ...]`: run one node in this process.

A thin front-end: its options fill the node's ROS parameters (`--env X` becomes
`-p env_id:=X`, `--set gamma=0.98` becomes `-p td3.gamma:=0.98`, `--namespace NS`
becomes `-r __ns:=NS`) and it then becomes `python -m dcur_nodes.NAME --ros-args ...`,
so what runs is exactly what `ros2 run dcur_nodes NAME` runs. Anything after
`--ros-args` goes to rclpy unchanged.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import Any

from dcur_ros.config import RunConfig, TrainConfig, apply_overrides, default_algo_config
from dcur_ros.errors import DcurError
from dcur_ros.launch.nodes import (
    BOOL,
    DOUBLE,
    INTEGER,
    NODES,
    NodeKind,
    NodeParameter,
    describe_parameters,
    hyperparameter_values,
    node_kind,
    parameter_arguments,
)
from dcur_ros.namespaces import check_namespace


def nodes_help() -> str:
    width = max(len(name) for name in NODES)
    lines = ["usage: dcur node NAME [OPTIONS] [--ros-args ...]", "", "Run one dcur-ros node. The nodes:"]
    lines += [f"  {kind.name:<{width}}  {kind.summary}" for kind in NODES.values()]
    lines += ["", "`dcur node NAME --help` lists a node's options and ROS parameters.",
              "The same node runs as `python -m dcur_nodes.NAME --ros-args ...`, as the console script "
              "`dcur-NAME`, or with a full ROS 2 install as `ros2 run dcur_nodes NAME`."]
    return "\n".join(lines)


def _parser(kind: NodeKind) -> argparse.ArgumentParser:
    epilog = f"ROS parameters of the {kind.name} (all read-only):\n{describe_parameters(kind.parameters)}"
    if kind.hyperparameters:
        epilog += ("\n\nIt also has one parameter per hyperparameter of its run: train.<field> and "
                   "<algo>.<field> (e.g. td3.gamma); `dcur config show --algo ALGO` lists them.")
    parser = argparse.ArgumentParser(
        prog=f"dcur node {kind.name}", description=f"The {kind.name} node: {kind.summary}.",
        epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--namespace", default=None, help="ROS namespace of the node (-r __ns:=NS)")
    for param in kind.parameters:
        text = param.description.replace("%", "%%")  # argparse %-formats help ("X% online")
        if param.type == BOOL:
            # --x sets true and --no-x false, whatever the default: a true default can be turned off.
            parser.add_argument(param.option, dest=param.name, action=argparse.BooleanOptionalAction,
                                default=None, help=f"{text} (default {str(param.default).lower()})")
        elif param.type.endswith("_array"):
            parser.add_argument(param.option, dest=param.name, nargs="+", default=None,
                                type=_scalar(param.type.removesuffix("_array")), help=text)
        else:
            parser.add_argument(param.option, dest=param.name, default=None, type=_scalar(param.type),
                                help=text)
    if kind.hyperparameters:
        parser.add_argument("--epochs", type=int, default=None, help="train.epochs")
        parser.add_argument("--seed", type=int, default=None, help="train.seed")
        parser.add_argument("--steps-per-epoch", type=int, default=None, help="train.steps_per_epoch")
        parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                            help="a hyperparameter (repeatable), e.g. --set start_steps=1000")
    return parser


def _scalar(kind: str) -> Any:
    return {INTEGER: int, DOUBLE: float}.get(kind, str)


def _hyperparameter_values(kind: NodeKind, args: argparse.Namespace) -> dict[str, Any]:
    """The hyperparameters the options change, as {parameter name: value}."""
    algo = args.algo or next(p.default for p in kind.parameters if p.name == "algo")
    overrides = [f"train.{name}={value}" for name, value in
                 (("epochs", args.epochs), ("seed", args.seed), ("steps_per_epoch", args.steps_per_epoch))
                 if value is not None]
    base = RunConfig(algo_name=algo, train=TrainConfig(), algo=default_algo_config(algo))
    changed = hyperparameter_values(apply_overrides(base, [*overrides, *args.overrides]))
    defaults = hyperparameter_values(base)
    return {name: value for name, value in changed.items() if value != defaults[name]}


def node_ros_arguments(name: str, argv: Sequence[str]) -> list[str]:
    """The --ros-args that `dcur node NAME ARGV` runs the node with."""
    kind = node_kind(name)
    own, ros_args = list(argv), []
    if "--ros-args" in own:
        cut = own.index("--ros-args")
        own, ros_args = own[:cut], own[cut:]
    args = _parser(kind).parse_args(own)
    values: dict[str, Any] = {}
    for param in kind.parameters:
        value = getattr(args, param.name)
        if value is not None:
            values[param.name] = value
    if kind.hyperparameters:
        values.update(_hyperparameter_values(kind, args))
    generated = ["--ros-args"]
    if args.namespace:
        generated += ["-r", f"__ns:={check_namespace(args.namespace)}"]
    generated += parameter_arguments(values)
    return [*(generated if len(generated) > 1 else []), *ros_args]


def run_node(argv: Sequence[str]) -> int:
    """`dcur node ARGV`: list the nodes, or become the named node."""
    argv = list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(nodes_help())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in NODES:
        raise DcurError(f"unknown node {name!r}; the nodes are {', '.join(NODES)} (dcur node --help)")
    command = [sys.executable, "-m", f"dcur_nodes.{name}", *node_ros_arguments(name, rest)]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, command)
    return 0  # not reached


__all__ = ["NodeParameter", "node_ros_arguments", "nodes_help", "run_node"]

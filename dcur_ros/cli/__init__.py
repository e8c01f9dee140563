"""The `dcur` command: nodes, bags, teachers, students, reports, the demo, policy export and videos."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from dcur_ros.cli.node import run_node
from dcur_ros.errors import DcurError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dcur",
        description="DCUR (data curricula for RL students) over ROS 2 and in-process.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    node = sub.add_parser("node", help="run one node (simulator, logger, teacher, player, student)",
                          add_help=False)
    node.add_argument("rest", nargs=argparse.REMAINDER)
    node.set_defaults(func=lambda args: run_node(args.rest))
    for module_name, adder in (
        ("dcur_ros.cli.bag", "add_bag_parser"),
        ("dcur_ros.cli.train", "add_teach_parser"),
        ("dcur_ros.cli.train", "add_learn_parser"),
        ("dcur_ros.cli.report", "add_report_parser"),
        ("dcur_ros.cli.rollout", "add_rollout_parser"),
        ("dcur_ros.cli.data", "add_data_parser"),
        ("dcur_ros.cli.config", "add_config_parser"),
        ("dcur_ros.cli.sweep", "add_sweep_parser"),
        ("dcur_ros.cli.demo", "add_demo_parser"),
        ("dcur_ros.cli.export", "add_export_parser"),
        ("dcur_ros.cli.render", "add_render_parser"),
    ):
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue
        getattr(module, adder)(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["node"]:
        try:
            return run_node(argv[1:])
        except DcurError as exc:
            print(f"dcur: error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            return 130
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except DcurError as exc:
        print(f"dcur: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dcur: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""The student node: the student loop of `dcur_ros.learn`, fed by a player node.

Teacher data arrives from the curriculum-gated player (`nodes.feed.PlayerFeed`);
online steps (with `--online X`) and the test episodes go to the student's own
simulator node, never the teacher's. It writes the same progress CSV and config
JSON as `dcur learn --in-process`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import rclpy
from dcur_nodes.clients import SimulatorClient
from dcur_nodes.common import DEFAULT_PREFIX, init_ros, shutdown_ros
from dcur_nodes.feed import PlayerFeed
from rclpy.node import Node

from dcur_ros.algos import make_agent
from dcur_ros.cli.train import build_run_config
from dcur_ros.config import to_dict
from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import DcurError
from dcur_ros.evaluation import EpochRecord
from dcur_ros.learn import online_interval, run_student
from dcur_ros.results.checkpoint import POLICY_FILE, save_agent
from dcur_ros.results.runlog import RunLog
from dcur_ros.transitions import EvaluationResult

STUDENT_SIM_PREFIX = f"{DEFAULT_PREFIX}/student"


class StudentNode(Node):
    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__("student")
        self.declare_parameter("algo", args.algo)
        self.declare_parameter("curriculum", args.curriculum)
        self.declare_parameter("online", float(args.online))
        self.declare_parameter("prefix", args.prefix)
        self.declare_parameter("sim_prefix", args.sim_prefix)
        self.curriculum = Curriculum.parse(str(self.get_parameter("curriculum").value))
        self.online = float(self.get_parameter("online").value)
        self.prefix = str(self.get_parameter("prefix").value).rstrip("/")
        self.sim_prefix = str(self.get_parameter("sim_prefix").value).rstrip("/")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--algo", choices=("td3", "sac", "bcq"), default="td3")
    parser.add_argument("--curriculum", required=True)
    parser.add_argument("--online", type=float, default=0.0)
    parser.add_argument("--epochs", type=int, required=True)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--steps-per-epoch", type=int, default=None)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides")
    parser.add_argument("--out", type=Path, default=None,
                        help="run directory for progress.csv and config.json")
    parser.add_argument("--prefix", default=DEFAULT_PREFIX, help="prefix of the player's topics")
    parser.add_argument("--sim-prefix", default=STUDENT_SIM_PREFIX, help="prefix of the student's simulator")
    parser.add_argument("--bag", default="", help="the bag the player plays (recorded in config.json)")


def main(args: argparse.Namespace, ros_args: list[str]) -> int:
    cfg = build_run_config(args)
    stop = init_ros(ros_args)
    node = None
    runlog = None
    try:
        node = StudentNode(args)
        if node.online:
            online_interval(node.online)
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        test_env = SimulatorClient(node, executor, stop, node.sim_prefix, evaluation=True)
        online_env = SimulatorClient(node, executor, stop, node.sim_prefix) if node.online else None
        spec = test_env.spec
        feed = PlayerFeed(node, executor, node.prefix, (spec.observation_dim, spec.action_dim), stop,
                          start_step=cfg.train.update_after, refresh_every=cfg.train.update_every,
                          curriculum=node.curriculum.spec)
        agent = make_agent(cfg.algo_name, spec, cfg.algo, cfg.train.seed)
        run_config = {
            "command": "learn", "producer": "ros", "env_id": spec.env_id, "bag": args.bag,
            "teacher_size": feed.teacher.n, "curriculum": node.curriculum.spec,
            "online_percent": node.online, **to_dict(cfg),
        }
        if args.out is not None:
            runlog = RunLog(args.out, run_config, overwrite=True)

        def on_epoch(record: EpochRecord, evaluation: EvaluationResult) -> None:
            if runlog is not None:
                runlog.write_epoch(record, evaluation)
            node.get_logger().info(
                f"epoch {record.epoch}: window [{record.window_low}, {record.window_high}), "
                f"test return {record.test_return_mean:.1f}"
            )

        run_student(agent, cfg.train, feed, online_env, node.online, test_env, on_epoch=on_epoch)
        if args.out is not None:
            save_agent(args.out / POLICY_FILE, agent, cfg, spec)
        return 0
    except DcurError as exc:
        print(f"dcur student: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        if runlog is not None:
            runlog.close()
        shutdown_ros(node)

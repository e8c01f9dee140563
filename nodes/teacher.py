"""The teacher node: the TD3/SAC online loop of `dcur_ros.teach`, driving a simulator.

It steps the simulator node's training environment and tests on its evaluation
environment, both through `SimulatorClient`, so a real robot's driver could stand in.
The simulator publishes every transition (the logger records them); this node
publishes the per-epoch evaluations, and writes the same progress CSV and config
JSON as `dcur teach --in-process`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import rclpy
from dcur_interfaces.msg import EvaluationResult as EvaluationResultMsg
from dcur_nodes.clients import SimulatorClient
from dcur_nodes.common import (
    DEFAULT_PREFIX,
    LATCHED_QOS,
    LOSSLESS_QOS,
    evaluation_to_msg,
    init_ros,
    shutdown_ros,
)
from rclpy.node import Node
from std_msgs.msg import UInt64

from dcur_ros.algos import make_agent
from dcur_ros.cli.train import build_run_config
from dcur_ros.config import to_dict
from dcur_ros.errors import DcurError, NodeDied
from dcur_ros.evaluation import EpochRecord
from dcur_ros.results.checkpoint import POLICY_FILE, save_agent
from dcur_ros.results.runlog import RunLog
from dcur_ros.teach import run_teacher
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition

LOGGER_WAIT_S = 60.0


class EvaluationPublisher:
    """The teacher's `TransitionSink` over ROS: transitions and episodes are already
    published by the simulator, so only evaluations go out from here."""

    def __init__(self, node: Node, prefix: str) -> None:
        self.publisher = node.create_publisher(EvaluationResultMsg, f"{prefix}/evaluations", LOSSLESS_QOS)

    def write_transition(self, transition: Transition) -> None:
        pass

    def write_episode(self, episode: EpisodeResult) -> None:
        pass

    def write_evaluation(self, evaluation: EvaluationResult) -> None:
        self.publisher.publish(evaluation_to_msg(evaluation))


class TeacherNode(Node):
    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__("teacher")
        self.declare_parameter("algo", args.algo)
        self.declare_parameter("prefix", args.prefix)
        self.declare_parameter("wait_for_logger", args.wait_for_logger)
        self.algo = str(self.get_parameter("algo").value)
        self.prefix = str(self.get_parameter("prefix").value).rstrip("/")
        self.wait_for_logger = bool(self.get_parameter("wait_for_logger").value)
        self.recorded = -1
        self.evaluations_recorded = -1
        self.create_subscription(UInt64, f"{self.prefix}/logger/recorded", self._on_recorded, LATCHED_QOS)
        self.create_subscription(UInt64, f"{self.prefix}/logger/evaluations_recorded",
                                 self._on_evaluations_recorded, LATCHED_QOS)

    def _on_recorded(self, msg: UInt64) -> None:
        self.recorded = int(msg.data)

    def _on_evaluations_recorded(self, msg: UInt64) -> None:
        self.evaluations_recorded = int(msg.data)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--algo", choices=("td3", "sac"), default="td3")
    parser.add_argument("--epochs", type=int, required=True)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--steps-per-epoch", type=int, default=None)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides")
    parser.add_argument("--out", type=Path, default=None,
                        help="run directory for progress.csv and config.json")
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--prefix", default=DEFAULT_PREFIX)
    parser.add_argument("--wait-for-logger", action="store_true",
                        help="start only once a logger records the transitions, and finish only "
                             "once it has recorded all of them")


def main(args: argparse.Namespace, ros_args: list[str]) -> int:
    cfg = build_run_config(args)
    stop = init_ros(ros_args)
    node = None
    try:
        node = TeacherNode(args)
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        env = SimulatorClient(node, executor, stop, node.prefix)
        test_env = SimulatorClient(node, executor, stop, node.prefix, evaluation=True)
        if node.wait_for_logger:
            env.wait_for_transition_subscribers(1, LOGGER_WAIT_S)
        agent = make_agent(cfg.algo_name, env.spec, cfg.algo, cfg.train.seed)
        sink = EvaluationPublisher(node, node.prefix)
        run_config = {"command": "teach", "producer": "ros", "env_id": env.spec.env_id, **to_dict(cfg)}
        runlog = RunLog(args.out, run_config, overwrite=True) if args.out is not None else None

        def on_epoch(record: EpochRecord, evaluation: EvaluationResult) -> None:
            if runlog is not None:
                runlog.write_epoch(record, evaluation)
            node.get_logger().info(
                f"epoch {record.epoch}: {record.env_steps} steps, test return {record.test_return_mean:.1f}"
            )

        try:
            run_teacher(agent, cfg.train, env, test_env, sink=sink, on_epoch=on_epoch)
        finally:
            if runlog is not None:
                runlog.close()
        if args.out is not None:
            save_agent(args.out / POLICY_FILE, agent, cfg, env.spec)
        total = cfg.train.epochs * cfg.train.steps_per_epoch
        if node.wait_for_logger:
            deadline = time.monotonic() + LOGGER_WAIT_S
            while node.recorded < total or node.evaluations_recorded < cfg.train.epochs:
                if stop:
                    raise KeyboardInterrupt
                if time.monotonic() > deadline:
                    raise NodeDied(f"logger recorded {node.recorded} of {total} transitions and "
                                   f"{node.evaluations_recorded} of {cfg.train.epochs} evaluations")
                executor.spin_once(timeout_sec=0.05)
        return 0
    except DcurError as exc:
        print(f"dcur teacher: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        shutdown_ros(node)

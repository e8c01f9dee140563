"""The student node: the student loop of `dcur_ros.learn`, fed by a player node.

Teacher data arrives from the curriculum-gated player (`dcur_nodes.feed.PlayerFeed`);
online steps (parameter `online` > 0) and the test episodes go to the student's own
simulator (`sim/...` in the node's namespace), never the teacher's. It rebuilds the
run (`dcur_ros.run.LearnRun`) from its parameters and writes the same run files as
`dcur learn --in-process`. Parameters: see `dcur node student --help`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import rclpy
from dcur_nodes.clients import SimulatorClient
from dcur_nodes.common import StopFlag, declare_run_parameters, require, run_node, shutdown_ros
from dcur_nodes.feed import PlayerFeed
from rclpy.node import Node

from dcur_ros.curriculum import Curriculum
from dcur_ros.evaluation import EpochRecord
from dcur_ros.launch.nodes import STUDENT
from dcur_ros.launch.runs import execute_learn
from dcur_ros.run import LEARN_ALGOS, LearnRun
from dcur_ros.transitions import EvaluationResult


class StudentNode(Node):
    def __init__(self) -> None:
        super().__init__("student")
        self.values, self.config = declare_run_parameters(self, STUDENT, LEARN_ALGOS)
        self.curriculum = Curriculum.parse(str(require(self.values, "curriculum", "student")))
        self.online = float(self.values["online"])
        self.out = Path(require(self.values, "out", "student"))

    def run_for(self, env_id: str, bag: str) -> LearnRun:
        """The run these parameters describe, on `env_id`, from the player's `bag`."""
        return LearnRun(bag=Path(str(self.values["bag"]) or bag), curriculum=self.curriculum,
                        config=self.config, out=self.out, online_percent=self.online, env_id=env_id,
                        ros=True, namespace=self.get_namespace(), overwrite=bool(self.values["overwrite"]))


def main(args: list[str] | None = None) -> int:
    """`python -m dcur_nodes.student --ros-args ...` (or `ros2 run dcur_nodes student`)."""
    return run_node("student", _learn, args)


def _learn(stop: StopFlag) -> int:
    node = None
    try:
        node = StudentNode()
        # Validates the online percentage and the rest before any ROS traffic.
        LearnRun(bag=Path("."), curriculum=node.curriculum, config=node.config, out=node.out,
                 online_percent=node.online)
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        test_env = SimulatorClient(node, executor, stop, evaluation=True)
        online_env = SimulatorClient(node, executor, stop) if node.online else None
        spec = test_env.spec
        train = node.config.train
        feed = PlayerFeed(node, executor, (spec.observation_dim, spec.action_dim), stop,
                          start_step=train.update_after, refresh_every=train.update_every,
                          curriculum=node.curriculum.spec)
        run = node.run_for(spec.env_id, feed.bag)

        def on_epoch(record: EpochRecord, _evaluation: EvaluationResult) -> None:
            node.get_logger().info(
                f"epoch {record.epoch}: window [{record.window_low}, {record.window_high}), "
                f"test return {record.test_return_mean:.1f}"
            )

        execute_learn(run, feed, online_env, test_env, on_epoch=on_epoch)
        return 0
    finally:
        shutdown_ros(node)


if __name__ == "__main__":
    sys.exit(main())

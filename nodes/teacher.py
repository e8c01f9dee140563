"""The teacher node: the TD3/SAC online loop of `dcur_ros.teach`, driving a simulator.

It steps the simulator node's training environment (`sim/step`) and tests on its
evaluation environment (`sim/eval/step`), both through `SimulatorClient`, so a real
robot's driver could stand in. The simulator publishes every transition (the logger
records them); this node publishes the per-epoch evaluations on `evaluations`, and
writes the same run files as `dcur teach --in-process`: it rebuilds the run
(`dcur_ros.run.TeachRun`) from its parameters and hands it to the shared loop.
Parameters (algo, out, train.*, td3.* or sac.*): see `dcur node teacher --help`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import rclpy
from dcur_interfaces.msg import EvaluationResult as EvaluationResultMsg
from dcur_nodes.clients import SimulatorClient
from dcur_nodes.common import (
    LATCHED_QOS,
    LOSSLESS_QOS,
    StopFlag,
    declare_run_parameters,
    evaluation_to_msg,
    require,
    run_node,
    shutdown_ros,
)
from rclpy.node import Node
from std_msgs.msg import UInt64

from dcur_ros.errors import DcurError, NodeDied
from dcur_ros.evaluation import EpochRecord
from dcur_ros.launch.nodes import TEACHER
from dcur_ros.launch.runs import execute_teach
from dcur_ros.run import TEACH_ALGOS, TeachRun
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition

LOGGER_WAIT_S = 60.0


class EvaluationPublisher:
    """The teacher's `TransitionSink` over ROS: transitions and episodes are already
    published by the simulator, so only evaluations go out from here."""

    def __init__(self, node: Node) -> None:
        self.publisher = node.create_publisher(EvaluationResultMsg, "evaluations", LOSSLESS_QOS)

    def write_transition(self, transition: Transition) -> None:
        pass

    def write_episode(self, episode: EpisodeResult) -> None:
        pass

    def write_evaluation(self, evaluation: EvaluationResult) -> None:
        self.publisher.publish(evaluation_to_msg(evaluation))


class TeacherNode(Node):
    def __init__(self) -> None:
        super().__init__("teacher")
        self.values, self.config = declare_run_parameters(self, TEACHER, TEACH_ALGOS)
        self.out = Path(require(self.values, "out", "teacher"))
        self.wait_for_logger = bool(self.values["wait_for_logger"])
        self.recorded = -1
        self.evaluations_recorded = -1
        self.create_subscription(UInt64, "logger/recorded", self._on_recorded, LATCHED_QOS)
        self.create_subscription(UInt64, "logger/evaluations_recorded", self._on_evaluations_recorded,
                                 LATCHED_QOS)

    def run_for(self, env_id: str) -> TeachRun:
        """The run these parameters describe, on the simulator's environment `env_id`."""
        expected = str(self.values["env_id"])
        if expected and expected != env_id:
            raise DcurError(f"parameter env_id is {expected}, but the simulator runs {env_id}")
        return TeachRun(env_id=env_id, config=self.config, out=self.out, ros=True,
                        namespace=self.get_namespace(), overwrite=bool(self.values["overwrite"]))

    def _on_recorded(self, msg: UInt64) -> None:
        self.recorded = int(msg.data)

    def _on_evaluations_recorded(self, msg: UInt64) -> None:
        self.evaluations_recorded = int(msg.data)


def main(args: list[str] | None = None) -> int:
    """`python -m dcur_nodes.teacher --ros-args ...` (or `ros2 run dcur_nodes teacher`)."""
    return run_node("teacher", _teach, args)


def _teach(stop: StopFlag) -> int:
    node = None
    try:
        node = TeacherNode()
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        env = SimulatorClient(node, executor, stop)
        test_env = SimulatorClient(node, executor, stop, evaluation=True)
        run = node.run_for(env.spec.env_id)
        if node.wait_for_logger:
            env.wait_for_transition_subscribers(1, LOGGER_WAIT_S)

        def on_epoch(record: EpochRecord, _evaluation: EvaluationResult) -> None:
            node.get_logger().info(
                f"epoch {record.epoch}: {record.env_steps} steps, test return {record.test_return_mean:.1f}"
            )

        execute_teach(run, env, test_env, sink=EvaluationPublisher(node), on_epoch=on_epoch)
        if node.wait_for_logger:
            _wait_until_recorded(node, executor, stop, run)
        return 0
    finally:
        shutdown_ros(node)


def _wait_until_recorded(node: TeacherNode, executor, stop: StopFlag, run: TeachRun) -> None:
    """Return once the logger has every transition and evaluation of the run on disk."""
    train = run.config.train
    total = train.epochs * train.steps_per_epoch
    deadline = time.monotonic() + LOGGER_WAIT_S
    while node.recorded < total or node.evaluations_recorded < train.epochs:
        if stop:
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            raise NodeDied(f"logger recorded {node.recorded} of {total} transitions and "
                           f"{node.evaluations_recorded} of {train.epochs} evaluations")
        executor.spin_once(timeout_sec=0.05)


if __name__ == "__main__":
    sys.exit(main())

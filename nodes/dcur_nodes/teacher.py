"""The teacher node: the TD3/SAC online loop of `dcur_ros.teach`, driving a simulator node.

The steps between two updates go to the simulator in one `sim/act` call, acted there with a
copy of the policy and the loop's random streams (`dcur_ros.acting`: the same transitions
as step by step). With `step_by_step: true`, or a simulator without `sim/act` (a robot's
driver), each step is a `sim/step` call. Test episodes run on a local copy of the
simulator's test environment (`test_env: local`) or on its `sim/eval/*` services
(`test_env: simulator`), with the same results. It rebuilds the `TeachRun` from its
parameters, publishes the per-epoch evaluations on `evaluations` for anyone watching, and
writes the same run files as `dcur teach --in-process`. With `wait_for_logger` it hands every
transition, episode and evaluation to the logger (`logger/record`,
`dcur_nodes.transport.recording`), at most `logger_window` transitions a request, and ends
only when everything is on disk (docs/reliability.md). Parameters (algo, out, train.*, td3.* or sac.*): see
`dcur node teacher --help`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import rclpy
from dcur_interfaces.msg import EvaluationResult as EvaluationResultMsg
from rclpy.node import Node

from dcur_nodes.common import (
    OBSERVER_QOS,
    StopFlag,
    declare_run_parameters,
    evaluation_to_msg,
    require,
    run_node,
    shutdown_ros,
)
from dcur_nodes.transport.clients import (
    ActingSimulatorClient,
    SimulatorClient,
    make_test_env,
    services_evaluate_inline,
)
from dcur_nodes.transport.recording import LoggerClient
from dcur_ros.errors import DcurError
from dcur_ros.evaluation.episodes import EpochRecord
from dcur_ros.launch.nodes import TEACHER, run_arguments
from dcur_ros.launch.training import execute_teach
from dcur_ros.run import TEACH_ALGOS, TeachRun
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition


class TeacherSink:
    """The teacher's `TransitionSink` over ROS: all to the logger (if any); evaluations also published."""

    def __init__(self, node: Node, logger: LoggerClient | None) -> None:
        self.logger = logger
        self.publisher = node.create_publisher(EvaluationResultMsg, "evaluations", OBSERVER_QOS)

    def write_transition(self, transition: Transition) -> None:
        if self.logger is not None:
            self.logger.write_transition(transition)

    def write_episode(self, episode: EpisodeResult) -> None:
        if self.logger is not None:
            self.logger.write_episode(episode)

    def write_evaluation(self, evaluation: EvaluationResult) -> None:
        self.publisher.publish(evaluation_to_msg(evaluation))
        if self.logger is not None:
            self.logger.write_evaluation(evaluation)


class TeacherNode(Node):
    def __init__(self) -> None:
        super().__init__("teacher")
        self.values, self.config = declare_run_parameters(self, TEACHER, TEACH_ALGOS)
        self.out = Path(require(self.values, "out", "teacher"))
        self.wait_for_logger = bool(self.values["wait_for_logger"])
        self.resume = bool(self.values["resume"])

    def run_for(self, env_id: str) -> TeachRun:
        """Return the run these parameters describe, on the simulator's environment `env_id`."""
        expected = str(self.values["env_id"])
        if expected and expected != env_id:
            raise DcurError(f"parameter env_id is {expected}, but the simulator runs {env_id}")
        carried = run_arguments(TEACHER, TeachRun, self.values)
        return TeachRun(**{**carried, "env_id": env_id}, config=self.config, ros=True,
                        namespace=self.get_namespace())


def main(args: list[str] | None = None) -> int:
    """`python -m dcur_nodes.teacher --ros-args ...` (or `ros2 run dcur_nodes teacher`)."""
    return run_node("teacher", _teach, args)


def _teach(stop: StopFlag) -> int:
    from dcur_ros.results.resume import load_teacher_checkpoint

    node = None
    try:
        node = TeacherNode()
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        if not node.values["step_by_step"]:
            env = ActingSimulatorClient(node, executor, stop)
            if env.acting:
                node.get_logger().info("training steps: one sim/act call per segment between two updates")
            else:
                node.get_logger().info(f"training steps: {env.name} offers no sim/act; one sim/step call "
                                       "per step (the same transitions)")
        else:
            env = SimulatorClient(node, executor, stop)
            node.get_logger().info("training steps: one sim/step call per step")
        test_env = make_test_env(node, executor, stop, str(node.values["test_env"]))
        run = services_evaluate_inline(node.run_for(env.spec.env_id), [test_env])
        loaded = load_teacher_checkpoint(run.out) if node.resume else None
        if loaded is not None and not isinstance(test_env, SimulatorClient):
            from dcur_ros.envstate import restore_simulator

            restore_simulator(test_env, loaded.loop.test_env, "test environment")
        logger = None
        if node.wait_for_logger:
            logger = LoggerClient(node, executor, stop, batch=int(node.values["logger_window"]),
                                  timeout_s=float(node.values["logger_timeout"]))
            start = loaded.bag["transitions"] if loaded is not None else 0
            if logger.recorded.transitions != start:
                raise DcurError(f"the logger's bag holds {logger.recorded.transitions} transitions, the "
                                f"teacher starts at {start}")

        def on_epoch(record: EpochRecord, _evaluation: EvaluationResult) -> None:
            node.get_logger().info(
                f"epoch {record.epoch}: {record.env_steps} steps, test return {record.test_return_mean:.1f}"
            )

        def before_checkpoint(_state) -> None:
            # A checkpoint may only point at what the logger has on disk.
            if logger is not None:
                logger.flush()

        stop.defer()
        execute_teach(run, env, test_env, sink=TeacherSink(node, logger), on_epoch=on_epoch, resume=loaded,
                      before_checkpoint=before_checkpoint,
                      overwrite=run.overwrite or bool(node.values["prepared"]))
        if logger is not None:
            logger.flush()
        return 0
    finally:
        shutdown_ros(node)


if __name__ == "__main__":
    sys.exit(main())

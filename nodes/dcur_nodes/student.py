"""The student node: the student loop of `dcur_ros.learn`, fed by a player node.

Teacher data comes from the curriculum-gated player (`dcur_nodes.transport.feed.PlayerFeed`);
online steps (`online` > 0) go to the student's own simulator (`sim/...` in the node's
namespace), and test episodes run on a local copy of its test environment (`evaluator:
local`) or on its `sim/eval/*` services. It rebuilds the `LearnRun` from its parameters and
writes the same run files as `dcur learn --in-process`. With the `cohort` parameter (its
members as JSON) one node hosts a whole `LearnCohort`: member i steps on its own simulator
under `m<i>/`, samples its own window of the player's union, and the node checkpoints the
cohort as in-process does (`dcur_ros.results.student_checkpoint`). Parameters: see
`dcur node student --help`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import rclpy
from rclpy.node import Node

from dcur_nodes.common import StopFlag, declare_run_parameters, require, run_node, shutdown_ros
from dcur_nodes.transport.clients import SimulatorClient, make_test_env, services_evaluate_inline
from dcur_nodes.transport.feed import PlayerFeed
from dcur_ros.cohort.schedule import parse_curricula
from dcur_ros.envstate import restore_simulator
from dcur_ros.errors import DcurError
from dcur_ros.evaluation.episodes import EpochRecord
from dcur_ros.launch.nodes import STUDENT
from dcur_ros.launch.training import execute_learn
from dcur_ros.results.student_checkpoint import load_student_checkpoint
from dcur_ros.run import LEARN_ALGOS, LearnCohort, LearnRun
from dcur_ros.transitions import EvaluationResult


class StudentNode(Node):
    def __init__(self) -> None:
        super().__init__("student")
        self.values, self.config = declare_run_parameters(self, STUDENT, LEARN_ALGOS)
        # One curriculum, or a cohort's joined by ';' (with the cohort parameter).
        self.curriculum_text = str(require(self.values, "curriculum", "student"))
        self.curricula = parse_curricula(self.curriculum_text)
        self.curriculum = self.curricula[0]
        self.is_cohort = bool(str(self.values.get("cohort") or "").strip())
        if len(self.curricula) > 1 and not self.is_cohort:
            raise DcurError(f"curriculum {self.curriculum_text!r} names several curricula: that is a cohort, "
                            "which needs the cohort parameter (its members)")
        self.online = float(self.values["online"])
        self.out = Path(require(self.values, "out", "student"))
        self.env_id = str(self.values["env_id"])

    def check_env(self, env_id: str) -> None:
        """Refuse a simulator with another environment than the env_id parameter (when given)."""
        if self.env_id and env_id != self.env_id:
            raise DcurError(f"the simulator has {env_id}, the student's parameter env_id is {self.env_id}")

    def run_for(self, env_id: str, bag: str) -> LearnRun:
        """Return the run these parameters describe, on `env_id`, from the player's `bag`."""
        return LearnRun(bag=Path(str(self.values["bag"]) or bag), curriculum=self.curriculum,
                        config=self.config, out=self.out, online_percent=self.online, env_id=env_id,
                        ros=True, namespace=self.get_namespace(), overwrite=bool(self.values["overwrite"]),
                        tensorboard=bool(self.values["tensorboard"]),
                        checkpoint_every=int(self.values["checkpoint_every"]),
                        resume=bool(self.values["resume"]), evaluation=str(self.values["evaluation"]))

    def cohort_for(self, env_id: str, bag: str) -> LearnCohort:
        """Return the cohort these parameters describe (member i: the i-th entry of `cohort`)."""
        try:
            entries = json.loads(str(self.values["cohort"]))
            curricula = [str(e["curriculum"]) for e in entries]
            seeds = [int(e["seed"]) for e in entries]
            outs = [str(e["out"]) for e in entries]
        except (ValueError, TypeError, KeyError):
            raise DcurError("parameter cohort must be a JSON list of members, each with curriculum, seed "
                            f"and out; got {self.values['cohort']!r}") from None
        if not entries:
            raise DcurError("parameter cohort names no members")
        if set(parse_curricula(";".join(curricula))) != set(self.curricula):
            raise DcurError(f"curriculum {self.curriculum_text!r} is not the union of the cohort's "
                            f"curricula {curricula}")
        members = tuple(
            LearnRun(bag=Path(str(self.values["bag"]) or bag or "."), curriculum=curriculum,
                     config=dataclasses.replace(self.config, train=dataclasses.replace(self.config.train,
                                                                                       seed=int(seed))),
                     out=Path(out), online_percent=self.online, env_id=env_id, ros=True,
                     namespace=self.get_namespace(), overwrite=True,
                     tensorboard=bool(self.values["tensorboard"]), checkpoint_every=0)
            for curriculum, seed, out in zip(curricula, seeds, outs, strict=True))
        return LearnCohort(members=members, out=self.out, ros=True, namespace=self.get_namespace(),
                           device=str(self.values["device"]), overwrite=True,
                           checkpoint_every=int(self.values["checkpoint_every"]),
                           resume=bool(self.values["resume"]))


def _learn_cohort(node: StudentNode, stop: StopFlag) -> int:
    """Every member of the cohort in this node; member i uses the simulator in namespace m<i>."""
    from dcur_ros.cohort.data import GatedCohortData
    from dcur_ros.launch.cohort import execute_cohort

    cohort = node.cohort_for(node.env_id, "")  # validates before any ROS traffic
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    count = len(cohort.members)
    evaluator = str(node.values["evaluator"])
    test_envs = [make_test_env(node, executor, stop, evaluator, prefix=f"m{i}") for i in range(count)]
    online_envs = [SimulatorClient(node, executor, stop, prefix=f"m{i}") for i in range(count)] \
        if node.online else None
    spec = test_envs[0].spec
    node.check_env(spec.env_id)
    train = node.config.train
    feed = PlayerFeed(node, executor, (spec.observation_dim, spec.action_dim), stop,
                      start_step=train.update_after, refresh_every=train.update_every,
                      curriculum=node.curriculum_text, end_step=train.epochs * train.steps_per_epoch)
    # The env_id as the launcher gave it (maybe empty: the bag's), as the checkpoint's identity records it.
    cohort = node.cohort_for(node.env_id, feed.bag)
    data = GatedCohortData(feed, cohort.curricula, train.update_after, train.update_every)

    def on_epoch(m: int, record: EpochRecord, _evaluation: EvaluationResult) -> None:
        node.get_logger().info(
            f"member {m} ({cohort.members[m].curriculum.spec}, seed {cohort.members[m].seed}) epoch "
            f"{record.epoch}: window [{record.window_low}, {record.window_high}), test return "
            f"{record.test_return_mean:.1f}")

    # A resumed cohort continues COHORT/checkpoint (its members' simulators were restored from it).
    loaded = load_student_checkpoint(cohort.out, cohort.members) if cohort.resume else None
    if loaded is not None:
        for m, test_env in enumerate(test_envs):
            if not isinstance(test_env, SimulatorClient):
                restore_simulator(test_env, loaded.loop.test_envs[m], f"member {m}'s test environment")
    stop.defer()
    execute_cohort(cohort, data, online_envs, test_envs, on_epoch=on_epoch, resume=loaded)
    node.get_logger().info(feed.waited())
    return 0


def main(args: list[str] | None = None) -> int:
    """`python -m dcur_nodes.student --ros-args ...` (or `ros2 run dcur_nodes student`)."""
    return run_node("student", _learn, args)


def _learn(stop: StopFlag) -> int:
    node = None
    try:
        node = StudentNode()
        if node.is_cohort:
            return _learn_cohort(node, stop)
        # Validates the online percentage and the rest before any ROS traffic.
        LearnRun(bag=Path("."), curriculum=node.curriculum, config=node.config, out=node.out,
                 online_percent=node.online)
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        test_env = make_test_env(node, executor, stop, str(node.values["evaluator"]))
        online_env = SimulatorClient(node, executor, stop) if node.online else None
        spec = test_env.spec
        node.check_env(spec.env_id)
        train = node.config.train
        feed = PlayerFeed(node, executor, (spec.observation_dim, spec.action_dim), stop,
                          start_step=train.update_after, refresh_every=train.update_every,
                          curriculum=node.curriculum.spec, end_step=train.epochs * train.steps_per_epoch)
        run = services_evaluate_inline(node.run_for(spec.env_id, feed.bag), [test_env])

        def on_epoch(record: EpochRecord, _evaluation: EvaluationResult) -> None:
            node.get_logger().info(
                f"epoch {record.epoch}: window [{record.window_low}, {record.window_high}), "
                f"test return {record.test_return_mean:.1f}"
            )

        # A resumed student continues OUT/checkpoint, a cohort of one's (its simulator was restored from it).
        loaded = load_student_checkpoint(run.out, [run]) if run.resume else None
        if loaded is not None and not isinstance(test_env, SimulatorClient):
            restore_simulator(test_env, loaded.loop.test_envs[0], "test environment")
        stop.defer()
        execute_learn(run, feed, online_env, test_env, on_epoch=on_epoch, resume=loaded)
        node.get_logger().info(feed.waited())
        return 0
    finally:
        shutdown_ros(node)


if __name__ == "__main__":
    sys.exit(main())

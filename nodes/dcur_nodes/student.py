"""The student node: the student loop of `dcur_ros.learn`, fed by a player node.

Teacher data comes from the curriculum-gated player (`dcur_nodes.transport.feed.PlayerFeed`);
online steps (`online_percent` > 0) go to the student's own simulator (`sim/...` in the node's
namespace), and test episodes run on a local copy of its test environment (`test_env:
local`) or on its `sim/eval/*` services. It rebuilds the `LearnRun` from its parameters and
writes the same run files as `dcur learn --in-process`: it trains as a cohort of one. With
the `cohort` parameter (its members as JSON) one node hosts a whole `LearnCohort`: member i
steps on its own simulator under `m<i>/`, samples its own window of the player's union, and
the node checkpoints the cohort as in-process does (`dcur_ros.results.student_checkpoint`).
Parameters: see `dcur node student --help`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import rclpy
from rclpy.node import Node

from dcur_nodes.common import StopFlag, declare_run_parameters, require, run_node, shutdown_ros
from dcur_nodes.transport.clients import SimulatorClient, make_test_env, services_evaluate_inline
from dcur_nodes.transport.feed import PlayerFeed
from dcur_ros.cohort.data import GatedCohortData
from dcur_ros.cohort.schedule import parse_curricula, unique_curricula
from dcur_ros.envstate import restore_simulator
from dcur_ros.errors import DcurError
from dcur_ros.evaluation.episodes import EpochRecord
from dcur_ros.launch.nodes import COHORT_MEMBER_PARAMETERS, STUDENT, run_arguments
from dcur_ros.launch.training import execute_learn
from dcur_ros.namespaces import member_namespace
from dcur_ros.results.student_checkpoint import load_student_checkpoint
from dcur_ros.run import LEARN_ALGOS, LearnCohort, LearnRun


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
        self.online = float(self.values["online_percent"])
        self.out = Path(require(self.values, "out", "student"))
        self.env_id = str(self.values["env_id"])
        self.resume = bool(self.values["resume"])

    def validate(self) -> LearnCohort:
        """Return the cohort these parameters describe, having checked the online percentage and the rest."""
        if self.is_cohort:
            return self.cohort_for(self.env_id, "")
        return LearnCohort.of_run(LearnRun(bag=Path("."), curriculum=self.curriculum, config=self.config,
                                           out=self.out, online_percent=self.online))

    def check_env(self, env_id: str) -> None:
        """Refuse a simulator with another environment than the env_id parameter (when given)."""
        if self.env_id and env_id != self.env_id:
            raise DcurError(f"the simulator has {env_id}, the student's parameter env_id is {self.env_id}")

    def run_for(self, env_id: str, bag: str, member: dict[str, Any] | None = None) -> LearnRun:
        """Return the run these parameters describe, on `env_id`, from the player's `bag`.

        A cohort's `member` (an entry of `cohort`) has its own seed, curriculum, out and labels.
        """
        values = {**self.values, **(member or {})}
        config = self.config
        if member is not None:
            seeded = dataclasses.replace(config.train, seed=int(member["seed"]))
            config = dataclasses.replace(config, train=seeded)
            values["resume"] = False  # the cohort resumes its members
        carried = run_arguments(STUDENT, LearnRun, values)
        return LearnRun(**{**carried, "bag": Path(str(values["bag"]) or bag or "."), "env_id": env_id},
                        config=config, ros=True, namespace=self.get_namespace())

    def cohort_for(self, env_id: str, bag: str) -> LearnCohort:
        """Return the cohort these parameters describe (member i: the i-th entry of `cohort`)."""
        try:
            entries = json.loads(str(self.values["cohort"]))
            members = [{"seed": int(e["seed"]), "curriculum": str(e["curriculum"]), "out": str(e["out"]),
                        **{k: e[k] for k in COHORT_MEMBER_PARAMETERS if k in e}} for e in entries]
        except (ValueError, TypeError, KeyError):
            raise DcurError("parameter cohort must be a JSON list of members, each with curriculum, seed "
                            f"and out; got {self.values['cohort']!r}") from None
        if not members:
            raise DcurError("parameter cohort names no members")
        curricula = [m["curriculum"] for m in members]
        if set(unique_curricula(curricula)) != set(self.curricula):
            raise DcurError(f"curriculum {self.curriculum_text!r} is not the union of the cohort's "
                            f"curricula {curricula}")
        return LearnCohort(**run_arguments(STUDENT, LearnCohort, self.values),
                           members=tuple(self.run_for(env_id, bag, m) for m in members), ros=True,
                           namespace=self.get_namespace())


def main(args: list[str] | None = None) -> int:
    """`python -m dcur_nodes.student --ros-args ...` (or `ros2 run dcur_nodes student`)."""
    return run_node("student", _learn, args)


def _learn(stop: StopFlag) -> int:
    """Train a cohort's members (member i on the simulator in namespace m<i>), or one student."""
    node = None
    try:
        node = StudentNode()
        described = node.validate()  # before any ROS traffic
        # Each member's simulators: under m<i> in a cohort, in the node's own namespace for one student.
        prefixes = [""] if described.single else [member_namespace(i) for i in range(len(described.members))]
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        evaluator = str(node.values["test_env"])
        test_envs = [make_test_env(node, executor, stop, evaluator, prefix=p) for p in prefixes]
        online_envs = [SimulatorClient(node, executor, stop, prefix=p) for p in prefixes] \
            if node.online else None
        spec = test_envs[0].spec
        node.check_env(spec.env_id)
        train = node.config.train
        # A live player serves once its teacher's logger has answered, which it may wait for.
        follow_timeout = float(node.values["follow_timeout"]) if node.values["follow"] else 0.0
        startup_s = None if node.values["follow"] and follow_timeout == 0 else 60.0 + follow_timeout
        feed = PlayerFeed(node, executor, (spec.observation_dim, spec.action_dim), stop,
                          start_step=train.update_after, refresh_every=train.update_every,
                          startup_timeout_s=startup_s,
                          curriculum=node.curriculum_text, end_step=train.epochs * train.steps_per_epoch)
        if node.is_cohort:
            # The env_id as the launcher gave it (maybe empty: the bag's), as the checkpoint records it.
            cohort = node.cohort_for(node.env_id, feed.bag)
        else:
            run = services_evaluate_inline(node.run_for(spec.env_id, feed.bag), test_envs)
            cohort = LearnCohort.of_run(run)
        members = cohort.members
        # A resumed cohort continues COHORT/checkpoint (a single student's OUT/checkpoint); the simulators
        # were restored from it, a local test environment is restored here.
        loaded = load_student_checkpoint(cohort.out, members) if node.resume else None
        if loaded is not None:
            for m, test_env in enumerate(test_envs):
                if not isinstance(test_env, SimulatorClient):
                    restore_simulator(test_env, loaded.loop.test_envs[m], f"member {m}'s test environment")

        def log_epoch(m: int, record: EpochRecord) -> None:
            member = members[m]
            who = "" if cohort.single else f"member {m} ({member.curriculum.spec}, seed {member.seed}) "
            node.get_logger().info(f"{who}epoch {record.epoch}: window [{record.window_low}, "
                                   f"{record.window_high}), test return {record.test_return_mean:.1f}")

        stop.defer()
        data = GatedCohortData(feed, cohort.curricula, train.update_after, train.update_every)
        # The teacher data's provenance as its player announces it: the bag may be on another machine,
        # or (a followed teacher's) not closed yet.
        execute_learn(cohort, data, online_envs, test_envs, resume=loaded, teacher_provenance=feed.provenance,
                      on_epoch=lambda m, record, _evaluation: log_epoch(m, record),
                      overwrite=bool(node.values["overwrite"] or node.values["prepared"]))
        node.get_logger().info(feed.waited())
        return 0
    finally:
        shutdown_ros(node)


if __name__ == "__main__":
    sys.exit(main())
